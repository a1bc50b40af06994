"""Run the spatial stage: capture -> focal volume and lights -> geometry -> reprojected
textures -> far field -> ``OUT/spatial.usda``.

``run_spatial(capture, OUT)`` writes (Unger et al. 2013, section 4, as USD):

- ``volume.vdb``, ``volume.usda``, ``lights.usda``, ``lights/`` from the focal stage
  (:func:`usdibl.spatial.focal_stage.run_focal`: focal volume, extracted area lights);
- ``pointcloud.usdc``: the surface points (SfM at the known poses, and depth from focus);
- ``geometry.usdc``: the meshes (room box, furniture boxes, remainder hulls, user meshes) with
  their emissive radiance textures ``textures/<mesh>.exr`` and confidence textures
  ``textures/<mesh>.confidence.exr``;
- ``farfield.usda`` and ``textures/farfield.exr``: the dome for directions that leave the room;
- ``capture.usda``: probe positions and cameras;
- ``spatial.usda``: the root, sublayering all of them (point cloud as a payload);
- ``report.json``: every measurement and decision (also in the root's provenance).

The run is a sequence of phases, each a function with a typed (frozen) result that can be run
and tested alone: :func:`samples_phase` (every radiance sample, built once), :func:`volume_phase`
(the focal volume and extracted lights, in memory: :func:`usdibl.spatial.focal_stage.compute_focal`),
:func:`lights_phase`, :func:`point_cloud_phase`, :func:`geometry_phase`,
:func:`reprojection_phase` (lights seated, texel size, atlases, reprojection, openings and
emitters), :func:`far_field_phase` and :func:`layers_phase` (every file, written once into the
staging folder). :func:`run_spatial` only composes them.

Outputs are staged beside OUT (:func:`usdibl.io.staging.staged_output`) and moved into place
only when every layer exists and the composed root passes UsdValidation: a failure leaves OUT
as it was. Inputs are only read.

``from_stage``: rerun the later stages (reprojection, far field, layers) on a user-edited
stage (meshes corrected or added, lights deleted, moved or added): its meshes and lights are
used as they are, and the focal volume and point cloud it references are copied, not
recomputed.

References
----------
Unger, J., Kronander, J., Larsson, P., Gustavson, S., Ynnerman, A. (2013). Temporally and
spatially varying image based lighting using HDR-video. EUSIPCO 2013, section 5.
"""
from __future__ import annotations

import json
import logging
import math
import os
import shutil
import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from ..capture.colour import WORKING_SPACE, luminance_weights
from ..capture.manifest import Capture
from ..errors import GeometryError, SettingsError, StageError
from ..resources import available_memory_bytes
from .farfield import FarField, far_field_dome
from .focal.reach import FALLBACK_M, room_reach
from .focal_stage import (
    LIGHT_ENCODINGS,
    LIGHTS_DIR,
    LIGHTS_LAYER,
    VOLUME_LAYER,
    VOLUME_PRIM,
    VOLUME_VDB,
    FocalComputation,
    FocalSettings,
    check_stage_inputs,
    compute_focal,
    focal_description,
    write_focal_outputs,
)
from .focal_volume import FocalVolume, read_focal_volume_vdb
from .reflectance import HALO_TEXELS, SURFACE_MODES, ReflectanceResult, estimate_reflectance
from .geom.emitter_faces import faces_behind_emitters
from .geom.face_sweep import probe_views
from .geometry import (
    PointCloud,
    SceneGeometry,
    SurfaceMesh,
    fit_geometry,
    focal_point_cloud,
    merge_point_clouds,
    sfm_point_cloud,
    user_geometry,
    with_openings,
)
from .light import AreaLight, light_from_record
from .light_extraction.room import FACE_SNAP_DEG, lights_inside_room
from .lights import LightSettings
from .radiance_samples import RadianceSamples, radiance_samples
from .reprojection import seating
from .reprojection.openings import detect_openings, far_source_lights, unsure_summary
from .reproject import (
    HIT_MESH,
    HIT_NONE,
    Caster,
    MeshAtlas,
    Reprojection,
    build_atlas,
    clear_lines_of_sight,
    lights_from_textures,
    reproject,
    seat_lights,
    texel_size_from_footprint,
    write_surface_texture,
)

__all__ = ["SpatialSettings", "SpatialResult", "run_spatial", "ROOT_LAYER", "STAGES", "EditedInputs",
           "SamplesPhase", "VolumePhase", "LightsPhase", "PointCloudPhase", "GeometryPhase", "ReprojectionPhase",
           "FarFieldPhase", "read_inputs", "samples_phase", "volume_phase", "lights_phase", "point_cloud_phase",
           "geometry_phase", "reprojection_phase", "far_field_phase", "layers_phase", "check_atlas_budget"]

log = logging.getLogger(__name__)

ROOT_LAYER = "spatial.usda"
CAPTURE_LAYER = "capture.usda"
GEOMETRY_LAYER = "geometry.usdc"
POINTS_LAYER = "pointcloud.usdc"
FARFIELD_LAYER = "farfield.usda"
#: an extracted light's custom facts that a rewritten lights layer keeps (usdibl.usd.lights_layer)
CARRIED_LIGHT_FLAGS = ("unsure", "unsure_reason", "threshold_provenance")
REPORT = "report.json"
TEXTURES = "textures"
#: timed steps, in order
STAGES = ("focal", "samples", "point_cloud", "geometry", "atlas", "reproject", "openings", "far_field", "write")
#: Top-level names the spatial stage writes in OUT besides the root layer (its claims on OUT).
OUTPUT_NAMES = (CAPTURE_LAYER, GEOMETRY_LAYER, POINTS_LAYER, FARFIELD_LAYER, REPORT, TEXTURES, VOLUME_VDB,
                VOLUME_LAYER, LIGHTS_LAYER, LIGHTS_DIR, "preview.png")

#: Texel edge (m) of the coarse atlases that seat the lights on their surfaces and measure the
#: samples' footprint: a quarter metre charts a room in milliseconds and is still finer than
#: the surfaces the lights sit on.
COARSE_TEXEL_M = 0.25
#: Largest atlas side (texels) :func:`usdibl.spatial.reproject.build_atlas` accepts (its
#: ``max_size``); a mesh whose area needs more than its square is refused before xatlas.
MAX_ATLAS_SIDE = 8192
#: Largest coordinate (m) of a mesh handed to xatlas: beyond 1000 km no room is meant, and
#: float32 (xatlas' type) steps there are 6 cm, coarser than a texel.
MAX_COORDINATE_M = 1.0e6
#: Peak bytes per far-field texel (float64 directions 24, robust means and counts 32, the
#: pull-push pyramid ~43, the filled image and temporaries 48, the float32 image and its
#: confidence 24, rounded up): the estimate a far-field width is refused by.
FAR_FIELD_BYTES_PER_TEXEL = 176


def _far_field_bytes(width: int) -> int:
    return int(width) * (int(width) // 2) * FAR_FIELD_BYTES_PER_TEXEL


@dataclass(frozen=True)
class SpatialSettings:
    """Parameters of :func:`run_spatial`.

    Attributes
    ----------
    texel_size : float, optional
        Texel edge (m); default the samples' median footprint on the surfaces times
        ``texel_factor``.
    texel_factor : float
    stride : int
        Use every stride-th panorama pixel in each axis (focal volume and reprojection).
    tolerance : float
        Geometry tolerance (m): RANSAC inlier distance, box explanation, simplification.
    voxel_size : float, optional
        Focal volume (see :class:`usdibl.spatial.focal_stage.FocalSettings`).
    max_distance : float, optional
        How far along each ray the focal volume reaches (metres); default None: from the data,
        out to where the bright rays meet (:func:`usdibl.spatial.focal.reach.room_reach`).
    lights : LightSettings
        Light extraction (threshold or its method, user seeds; see
        :class:`usdibl.spatial.lights.LightSettings`).
    far_field_width : int
        Width of the far-field dome (even, >= 8, and its estimated memory,
        :data:`FAR_FIELD_BYTES_PER_TEXEL` per texel, within half the available memory).
    focal_rays : int
        Rays searched for depth from focus.
    use_frames : bool
        Triangulate the ordinary HDR frames (when the capture has them).
    user_geometry : str, optional
        A USD layer whose meshes replace (``user_geometry_mode`` "replace") or join ("add")
        the automatic geometry.
    reject_k : float
        Per-texel outlier threshold (robust standard deviations).
    light_encoding : {"normalized", "radiance"}
        RectLight textures (see :class:`usdibl.spatial.focal_stage.FocalSettings`).
    surfaces : {"emissive", "reflectance", "both"}
        The meshes' materials: emitted radiance, the reflectance estimated by
        :mod:`usdibl.spatial.reflectance`, or both in a ``surfaces`` variant set.
    analysis_tolerance : float, optional
        In (0, 1). Run :func:`usdibl.analyze.analyze_capture` first; when one dome reproduces
        every position's irradiance within it (and no geometry was given), ``spatial.usda`` is
        that one dome and nothing else is built. The decision is recorded either way.

    Raises
    ------
    SettingsError
        A setting out of range (the message names its flag).
    """

    texel_size: float | None = None
    texel_factor: float = 1.0
    stride: int = 1
    tolerance: float = 0.05
    analysis_tolerance: float | None = None   # usdibl.analyze: model only what the scene requires
    voxel_size: float | None = None
    max_distance: float | None = None
    lights: LightSettings = field(default_factory=LightSettings)
    far_field_width: int = 256
    focal_rays: int = 40000
    use_frames: bool = True
    user_geometry: str | None = None
    user_geometry_mode: str = "replace"
    reject_k: float = 3.0
    threads: int | None = None
    working_space: str = WORKING_SPACE
    pixel_policy: str = "keep-negative"
    seed: int = 0
    light_encoding: str = "normalized"
    surfaces: str = "emissive"
    dome_schema: str = "DomeLight_1"   # --dome-schema: DomeLight_1 or DomeLight (docs/method.md 4.1)

    def __post_init__(self) -> None:
        if self.dome_schema not in ("DomeLight_1", "DomeLight"):
            raise SettingsError(f"--dome-schema must be DomeLight_1 or DomeLight, got {self.dome_schema!r}")
        if self.surfaces not in SURFACE_MODES:
            raise SettingsError(f"--surfaces must be one of {', '.join(SURFACE_MODES)}, got {self.surfaces!r}")
        if self.texel_size is not None and not (math.isfinite(self.texel_size) and self.texel_size > 0):
            raise SettingsError(f"--texel-size must be a positive length in metres, got {self.texel_size!r}")
        if int(self.stride) < 1:
            raise SettingsError(f"--stride must be >= 1, got {self.stride!r}")
        if not (math.isfinite(self.tolerance) and self.tolerance > 0):
            raise SettingsError(f"--geometry-tolerance must be a positive length in metres, got {self.tolerance!r}")
        if self.analysis_tolerance is not None and not 0 < float(self.analysis_tolerance) < 1:
            raise SettingsError(f"--tolerance must be a relative error in (0, 1), got {self.analysis_tolerance!r}")
        if self.light_encoding not in LIGHT_ENCODINGS:
            raise SettingsError(f"--light-encoding must be one of {', '.join(LIGHT_ENCODINGS)}, got "
                                f"{self.light_encoding!r}")
        if self.user_geometry_mode not in ("replace", "add"):
            raise SettingsError(f"--user-geometry-mode must be 'replace' or 'add', got {self.user_geometry_mode!r}")
        self._check_far_field_width()

    def _check_far_field_width(self) -> None:
        w = self.far_field_width
        if not isinstance(w, (int, np.integer)) or isinstance(w, bool) or w < 8 or w % 2:
            raise SettingsError(f"--far-field-width must be an even whole number >= 8, got {w!r}")
        need, budget = _far_field_bytes(w), available_memory_bytes() // 2
        if need > budget:
            raise SettingsError(f"--far-field-width {w}: the {w}x{w // 2} far-field dome needs about "
                                f"{need / 2**30:.3g} GiB, over the budget of {budget / 2**30:.3g} GiB (half the "
                                "available memory); give a smaller width")

    def as_dict(self) -> dict[str, Any]:
        d = {**self.__dict__, "lights": self.lights.as_dict()}
        if d["dome_schema"] == "DomeLight_1":   # recorded only when chosen: default layers unchanged
            del d["dome_schema"]
        return d


@dataclass(frozen=True)
class SpatialResult:
    out: Path
    layer: Path
    geometry: SceneGeometry
    lights: tuple[AreaLight, ...]
    textures: Mapping[str, Mapping[str, Any]]
    far_field: Mapping[str, Any]
    report: Mapping[str, Any]
    timings: Mapping[str, float]
    wall_seconds: float
    summary: str


# ---------------------------------------------------------------------------------------------
# phase results


@dataclass(frozen=True, eq=False)
class EditedInputs:
    """What :func:`read_inputs` read before any expensive work: the user's meshes
    (``user_geometry``) and an edited stage's meshes, lights and referenced files."""

    user_meshes: tuple[SurfaceMesh, ...] = ()
    edited: Path | None = None
    edited_meshes: tuple[SurfaceMesh, ...] = ()
    edited_lights: tuple[AreaLight, ...] = ()
    refs: Mapping[str, Path] = field(default_factory=dict)
    #: The edited stage's openings (its PortalLights: ``corners``, ``normal_out``): its meshes
    #: already have them cut, and the far field is masked to them as in the first run.
    edited_openings: tuple[Mapping[str, Any], ...] = ()


@dataclass(frozen=True, eq=False)
class SamplesPhase:
    """Every radiance sample of the capture (built once, used by every later phase)."""

    samples: RadianceSamples
    seconds: float


@dataclass(frozen=True, eq=False)
class VolumePhase:
    """The focal volume: computed here (``focal``, with the extracted lights) or, for an edited
    stage, the one it references (``focal`` None)."""

    volume: FocalVolume
    focal: FocalComputation | None
    focal_settings: FocalSettings | None
    seconds: float


@dataclass(frozen=True, eq=False)
class LightsPhase:
    """The lights the later phases cast against: extracted, or the edited stage's."""

    lights: tuple[AreaLight, ...]
    decisions: Mapping[str, Any]


@dataclass(frozen=True, eq=False)
class PointCloudPhase:
    """The surface points fitted (``cloud``; None for an edited stage) and those the point-cloud
    layer stores (``saved``: also SfM points excluded from fitting)."""

    cloud: PointCloud | None
    saved: PointCloud | None
    report: Mapping[str, Any]
    decisions: Mapping[str, Any]
    seconds: float


@dataclass(frozen=True, eq=False)
class GeometryPhase:
    geometry: SceneGeometry
    seconds: float


@dataclass(frozen=True, eq=False)
class ReprojectionPhase:
    """Meshes (openings cut), lights (seated, emitters added), atlases at ``texel`` and the
    final reprojection of every sample onto them."""

    geometry: SceneGeometry
    lights: tuple[AreaLight, ...]
    atlases: tuple[MeshAtlas, ...]
    reprojection: Reprojection
    texel: float
    emitters: tuple[AreaLight, ...]
    decisions: Mapping[str, Any]
    timings: Mapping[str, float]


@dataclass(frozen=True, eq=False)
class FarFieldPhase:
    far_field: FarField
    openings: tuple[Mapping[str, Any], ...]
    seconds: float


# ---------------------------------------------------------------------------------------------
# helpers


#: The extraction's view statistics (the views' centroid and median depth from the light's plane)
#: each light carries into the room step: a light put on its face is then moved along the line of
#: sight with its extent scaled by the distance, keeping its solid angle
#: (:func:`.light_extraction.room._along_views`; until the ninth session the stage dropped them and
#: the room step never scaled). OFF: on the take of tests/evaluation/test_spatiotemporal.py (128 px)
#: it moved the four lights 0.3 - 2.1 cm onto the fitted ceiling, their centres 0.2 - 0.5 cm off
#: the truth (was 0.3 - 1.1) but areas 0.988 - 1.010 (was 0.991 - 1.010), and the ratio where the
#: lights change 0.227 -> 0.371 (the target, 1/3, lost: 1004 near_lamp), worst error 4.4 -> 5.1 %
#: (H1). Seating's own scale (``seating.KEEP_SOLID_ANGLE``) reads the depth under its own key.
ROOM_STEP_KEEPS_SOLID_ANGLE = False
VIEW_STATS = ("view_centroid", "view_depth_m")


def _lights_from_extraction(extraction, texture_scales: Sequence[Any]) -> list[AreaLight]:
    """The extracted lights as the spatial stage casts and writes them: named ``Light_<n>``,
    provenance "focal volume", radiance float32 (as the report records it) and, for a rect, the
    texture file the focal stage wrote into ``lights/`` and the scale its prim carries."""
    out = []
    for i, (x, scale) in enumerate(zip(extraction.lights, texture_scales), start=1):
        st: dict[str, Any] = {"energy_share": float(x.energy_share), "flags": list(x.flags)}
        if "disk_alternative" in x.stats:   # where a ball's rays agree: the room step's disk lies there
            st["disk_alternative"] = x.stats["disk_alternative"]
        for k in VIEW_STATS if ROOM_STEP_KEEPS_SOLID_ANGLE else ():   # a light put on its face keeps its
            if k in x.stats:                                                # solid angle (off: see the switch)
                st[k] = x.stats[k]
        if "view_depth_m" in x.stats:     # a light seated along its emission keeps its solid angle
            st[seating.VIEW_DEPTH_KEY] = x.stats["view_depth_m"]
        if x.shape == "rect":
            st["texture_file"] = f"Light_{i}.exr"  # written by the focal stage into lights/
            st["texture_scale"] = scale           # and the scale its prim carries
        out.append(replace(x, name=f"Light_{i}", provenance="focal volume",
                           world_from_light=np.asarray(x.world_from_light, dtype=np.float64),
                           width=float(x.width), height=float(x.height), radius=float(x.radius),
                           radiance=np.asarray(x.radiance, dtype=np.float32), stats=st))
    return out


def _probe_positions(capture: Capture) -> np.ndarray:
    return np.asarray(capture.probe.world_from_probe(), dtype=np.float64)[:, :3, 3]


def _camera_specs(capture: Capture):
    from ..usd.spatial_layer import CameraSpec

    return [CameraSpec(f"cam_{i + 1:04d}", c.width, c.height, c.fx, c.fy, c.cx, c.cy,
                       np.asarray(c.world_from_camera, dtype=np.float64)) for i, c in enumerate(capture.cameras)]


def _json_safe(v: Any) -> Any:
    if isinstance(v, Mapping):
        return {str(k): _json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_json_safe(x) for x in v]
    if isinstance(v, np.ndarray):
        return _json_safe(v.tolist())
    if isinstance(v, (np.floating, float)):
        f = float(v)
        return f if math.isfinite(f) else None
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (bool, int, str)) or v is None:
        return v
    return str(v)


def _timed(fn: Callable[..., Any], *args: Any, **kwargs: Any) -> tuple[Any, float]:
    t = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - t


def check_atlas_budget(meshes: Sequence[SurfaceMesh], texel: float, *, flag: str | None = None) -> None:
    """Refuse, before xatlas, meshes whose atlases at ``texel`` cannot exist.

    A mesh's atlas holds at least its area / texel^2 texels (charts are packed with gaps, never
    overlapping), so a mesh needing more than :data:`MAX_ATLAS_SIDE` squared is refused with
    that estimate; so is one with a coordinate beyond :data:`MAX_COORDINATE_M` or not finite.
    xatlas crashes (segfault, assert then hang) on such input instead of failing.

    Raises
    ------
    SettingsError
        ``flag`` given (the texel came from that flag): the flag is named.
    GeometryError
        Otherwise: the mesh (and its source) is named.
    """
    for m in meshes:
        pts = np.asarray(m.points, dtype=np.float64)
        reach = float(np.abs(pts).max(initial=0.0)) if pts.size else 0.0
        if not math.isfinite(reach) or reach > MAX_COORDINATE_M:
            raise GeometryError(f"mesh {m.name!r} ({m.source}): coordinates reach {reach:.3g} m (beyond "
                                f"{MAX_COORDINATE_M:g} m, or not finite): not a scene usdibl can texture")
        tri = pts[np.asarray(m.faces, dtype=np.int64)]
        area = float(0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum())
        need = area / (float(texel) ** 2)
        if not math.isfinite(need) or need > MAX_ATLAS_SIDE ** 2:
            what = (f"{flag} {texel:g}" if flag else f"texel {texel:g} m")
            msg = (f"{what}: mesh {m.name!r} ({area:.3g} m^2) needs at least {need:.3g} texels, over the "
                   f"{MAX_ATLAS_SIDE}x{MAX_ATLAS_SIDE} atlas limit; ")
            if flag:
                raise SettingsError(msg + f"give a larger {flag}")
            raise GeometryError(msg + f"the mesh ({m.source}) is too large for a texture atlas")


# ---------------------------------------------------------------------------------------------
# phases


def read_inputs(settings: SpatialSettings, from_stage: str | os.PathLike | None) -> EditedInputs:
    """Read and validate the user's geometry and an edited stage, before any expensive work.

    Raises
    ------
    StageError, GeometryError, SettingsError
        The layer is missing or unreadable, a mesh is broken, or too large for an atlas.
    """
    from ..usd.read import read_lights, read_meshes, read_portals, referenced_files

    edited = Path(from_stage).resolve() if from_stage is not None else None
    if edited is not None and not edited.is_file():
        raise StageError(f"{edited}: no such USD layer (--from-stage)")
    user_meshes: list[SurfaceMesh] = []
    if settings.user_geometry and edited is None:
        ug = Path(settings.user_geometry).resolve()
        user_meshes = user_geometry(read_meshes(ug), ug)
    if edited is None:
        _check_given_meshes(user_meshes, settings)
        return EditedInputs(tuple(user_meshes))
    recs = read_meshes(edited)
    meshes = [replace(m, kind=("room" if r["kind"] == "room" else m.kind))
              for m, r in zip(user_geometry(recs, edited), recs)]
    _check_given_meshes(meshes, settings)
    return EditedInputs((), edited, tuple(meshes), tuple(light_from_record(r) for r in read_lights(edited)),
                        referenced_files(edited, volume_layer=VOLUME_LAYER, points_layer=POINTS_LAYER),
                        tuple(read_portals(edited)))


def _check_given_meshes(meshes: Sequence[SurfaceMesh], settings: SpatialSettings) -> None:
    check_atlas_budget(meshes, COARSE_TEXEL_M)
    if settings.texel_size is not None:
        check_atlas_budget(meshes, settings.texel_size, flag="--texel-size")


def _focal_settings(settings: SpatialSettings) -> FocalSettings:
    return FocalSettings(voxel_size=settings.voxel_size, max_distance=settings.max_distance or FALLBACK_M,
                         lights=settings.lights, stride=settings.stride,
                         threads=settings.threads, pixel_policy=settings.pixel_policy,
                         working_space=settings.working_space, light_encoding=settings.light_encoding)


def samples_phase(capture: Capture, settings: SpatialSettings) -> SamplesPhase:
    """Every radiance sample of the capture (frames read once)."""
    samples, seconds = _timed(radiance_samples, capture, stride=settings.stride, pixel_policy=settings.pixel_policy,
                              working_space=settings.working_space)
    return SamplesPhase(samples, seconds)


def volume_phase(capture: Capture, samples: RadianceSamples, settings: SpatialSettings, inputs: EditedInputs, *,
                 scheduler: Any = None, frames_per_task: int | None = None) -> VolumePhase:
    """The focal volume and extracted lights, in memory; for an edited stage, its volume.

    Raises
    ------
    StageError
        The edited stage references no focal volume.
    VolumeError
        The volume cannot be built, or the referenced .vdb cannot be read.
    """
    t = time.perf_counter()
    if inputs.edited is None:
        fs, reach = _focal_settings(settings), None
        if settings.max_distance is None:   # the reach from the data: where the bright rays meet
            reach = room_reach(samples.origins, samples.dirs, samples.radiance @ luminance_weights(settings.working_space),
                               samples.solid_angle, frames=samples.frame)
            fs = replace(fs, bounds=reach.bounds)
        focal = compute_focal(capture, fs, samples=samples, scheduler=scheduler, frames_per_task=frames_per_task)
        if reach is not None:
            focal.plan.decisions["bounds_from"] = f"focal reach: {reach.method}"   # type: ignore[index]
            focal.plan.decisions["reach"] = _json_safe(reach.as_dict())          # type: ignore[index]
        return VolumePhase(focal.volume, focal, fs, time.perf_counter() - t)
    if "volume_vdb" not in inputs.refs or "volume_layer" not in inputs.refs:
        raise StageError(f"{inputs.edited}: the edited stage references no focal volume (volume.usda / .vdb); "
                         "rerun without --from-stage")
    volume = read_focal_volume_vdb(inputs.refs["volume_vdb"])   # an input: checked readable before use
    return VolumePhase(volume, None, None, time.perf_counter() - t)


def lights_phase(vol: VolumePhase, inputs: EditedInputs) -> LightsPhase:
    """The extracted lights (as the reprojection casts them), or the edited stage's."""
    if vol.focal is None:
        return LightsPhase(inputs.edited_lights, {"from_stage": {
            "stage": str(inputs.edited), "meshes": len(inputs.edited_meshes), "lights": len(inputs.edited_lights)}})
    lights = _lights_from_extraction(vol.focal.extraction, vol.focal.light_texture_scales)
    return LightsPhase(tuple(lights), {})


def point_cloud_phase(capture: Capture, samples: RadianceSamples, volume: FocalVolume, settings: SpatialSettings,
                      work_dir: Path | None = None) -> PointCloudPhase:
    """Surface points: SfM at the known poses (when the capture has frames) and depth from focus.

    ``work_dir`` is SfM's scratch folder (removed here; default a temporary folder). SfM points
    are kept out of fitting (but stored) when the camera poses disagree with the images.
    """
    t = time.perf_counter()
    clouds, evidence = [], []   # evidence: every point found, for the point-cloud layer
    decisions: dict[str, Any] = {}
    report: dict[str, Any] = {}
    if capture.cameras and settings.use_frames:
        scratch = Path(work_dir) if work_dir is not None else Path(tempfile.mkdtemp(prefix="usdibl-sfm-"))
        try:
            sfm = sfm_point_cloud(capture, scratch, working_space=settings.working_space, seed=settings.seed,
                                  threads=settings.threads or 2)
        finally:
            shutil.rmtree(scratch, ignore_errors=True)
        pc = sfm.stats["sfm"]["pose_check"]
        if not pc["ok"]:
            decisions["sfm_points_excluded"] = ("the camera poses disagree with the images (median "
                                                f"epipolar error {pc['median_epipolar_px']:.2f} px): "
                                                "SfM points are not used for fitting")
            report["sfm_excluded_points"] = len(sfm)
            evidence.append(sfm)
            sfm = PointCloud.empty(sfm.stats)
        clouds.append(sfm)
    clouds.append(focal_point_cloud(volume, samples.origins, samples.dirs, max_rays=settings.focal_rays,
                                    seed=settings.seed, threads=settings.threads))
    cloud = merge_point_clouds(clouds)
    report["point_cloud"] = {**_json_safe(cloud.stats), "points": len(cloud),
                             "sfm_points": int(np.sum(cloud.source == 0)),
                             "focal_points": int(np.sum(cloud.source == 1))}
    saved = merge_point_clouds(evidence + clouds) if evidence else cloud
    return PointCloudPhase(cloud, saved, report, decisions, time.perf_counter() - t)


def geometry_phase(capture: Capture, cloud: PointCloud | None, volume: FocalVolume, settings: SpatialSettings,
                   inputs: EditedInputs, samples: RadianceSamples | None = None) -> GeometryPhase:
    """The meshes: the edited stage's, the user's (replace), or fitted (plus the user's: add); with
    ``samples``, the room sides the points leave unsure are swept on the probe images."""
    t = time.perf_counter()
    up = (0.0, 1.0, 0.0) if capture.up_axis == "Y" else (0.0, 0.0, 1.0)
    if inputs.edited is not None:
        geometry = SceneGeometry(tuple(inputs.edited_meshes), stats={"source": str(inputs.edited)},
                                 openings=tuple(inputs.edited_openings))
    elif inputs.user_meshes and settings.user_geometry_mode == "replace":
        geometry = SceneGeometry(tuple(inputs.user_meshes), stats={"source": str(settings.user_geometry)})
    else:
        geometry = fit_geometry(cloud, tolerance=settings.tolerance, up=up, volume=volume, seed=settings.seed,
                                threads=settings.threads, source_name=str(capture.path),
                                viewpoints=_probe_positions(capture) if samples is None else probe_views(
                                    samples.origins, samples.dirs, samples.radiance, samples.frame,
                                    working_space=settings.working_space, frame_positions=_probe_positions(capture)))
        if inputs.user_meshes:
            names = {m.name for m in inputs.user_meshes}
            kept = [m for m in geometry.meshes if m.name not in names]
            geometry = replace(geometry, meshes=tuple(kept) + tuple(inputs.user_meshes))
    return GeometryPhase(geometry, time.perf_counter() - t)


def faces_from_lights(gp: GeometryPhase, lights: Sequence[AreaLight], inputs: EditedInputs, settings: SpatialSettings,
                      decisions: dict[str, Any]) -> GeometryPhase:
    """A weak room face fitted in front of agreeing flush panels moved out to them
    (:func:`.geom.emitter_faces.faces_behind_emitters`); fitted geometry only."""
    if inputs.edited is not None or (inputs.user_meshes and settings.user_geometry_mode == "replace") or not lights:
        return gp
    g, moves = faces_behind_emitters(gp.geometry, [x.centre for x in lights],
                                     [x.emission_direction for x in lights],
                                     [x.shape in ("rect", "disk") for x in lights], [x.name for x in lights],
                                     max_tilt_deg=FACE_SNAP_DEG)
    if not moves:
        return gp
    decisions["room_faces_from_lights"] = [
        f"{m['face']} moved out {m['moved_m'] * 100:.1f} cm ({m['from_m']:.3f} -> {m['to_m']:.3f} m, room frame) to the "
        f"plane of {', '.join(m['emitters'])} (its plane held {m['density_share']:.2f} of the room's points per m^2)"
        for m in moves]
    for line in decisions["room_faces_from_lights"]:
        log.info("spatial: room face %s", line)
    return replace(gp, geometry=g)


def _atlases(meshes: Sequence[SurfaceMesh], texel: float, flag: str | None = None) -> list[MeshAtlas]:
    check_atlas_budget(meshes, texel, flag=flag)
    return [build_atlas(m, texel) for m in meshes]


def _seat_and_size(capture: Capture, samples: RadianceSamples, geometry: SceneGeometry, lights: Sequence[AreaLight],
                   settings: SpatialSettings, edited: bool, decisions: dict[str, Any]):
    """Clear the probes' lines of sight, seat the lights on their surfaces, choose the texel."""
    if not edited:
        w = luminance_weights(settings.working_space)   # only the lines each probe saw the light along
        kept, dropped = clear_lines_of_sight(geometry.meshes, lights, _probe_positions(capture),
                                             sight=(samples.dirs, samples.radiance @ w, samples.frame, w))
        if dropped:
            geometry = replace(geometry, meshes=tuple(kept))
            decisions["meshes_dropped"] = dropped
        lights, moves = seat_lights(lights, _atlases(geometry.meshes, COARSE_TEXEL_M), tolerance=settings.tolerance)
        if moves:
            decisions["lights_seated"] = moves
    if settings.texel_size is not None:
        texel = float(settings.texel_size)
        decisions["texel_size"] = {"value": texel, "from": "given"}
    else:
        h0 = Caster(_atlases(geometry.meshes, COARSE_TEXEL_M), lights).cast(samples.origins, samples.dirs)
        on = h0.kind == HIT_MESH
        texel = texel_size_from_footprint(samples.solid_angle[on], h0.distance[on], factor=settings.texel_factor)
        decisions["texel_size"] = {"value": texel, "from": f"median sample footprint x {settings.texel_factor:g}"}
    return geometry, list(lights), texel


def reprojection_phase(capture: Capture, samples: RadianceSamples, geometry: SceneGeometry,
                       lights: Sequence[AreaLight], settings: SpatialSettings, *,
                       edited: bool = False, far_rays: Any = None) -> ReprojectionPhase:
    """Lights seated, texel size, atlases; every sample reprojected; openings and emitters
    found (not for an edited stage), and the reprojection redone on the final model.

    Raises
    ------
    SettingsError, GeometryError
        A mesh too large for an atlas at the texel size (refused before xatlas).
    """
    decisions: dict[str, Any] = {}
    timings: dict[str, float] = {}
    t = time.perf_counter()
    geometry, lights, texel = _seat_and_size(capture, samples, geometry, lights, settings, edited, decisions)
    flag = "--texel-size" if settings.texel_size is not None else None
    atlases = _atlases(geometry.meshes, texel, flag)
    timings["atlas"] = time.perf_counter() - t

    luminance = luminance_weights(settings.working_space)

    def cast(atl: Sequence[MeshAtlas], lts: Sequence[AreaLight]) -> Reprojection:
        # the halo test's pixel width is a pixel's long side (a mirror-ball rim pixel's radial length)
        return reproject(atl, lts, samples.origins, samples.dirs, samples.radiance, samples.frame,
                         reject_k=settings.reject_k, solid_angle=samples.footprint_solid_angle, luminance=luminance)

    rep, timings["reproject"] = _timed(cast, atlases, lights)
    t = time.perf_counter()
    found = None if edited else detect_openings(geometry, atlases, rep.textures, samples=samples, hits=rep.hits,
                                                luminance=luminance, far_rays=far_rays)
    openings = found.openings if found is not None else {}
    if found is not None and found.unsure:
        decisions["unsure_openings"] = list(found.unsure)
    emitters: list[AreaLight] = []
    if not lights and not edited:
        emitters, _ = lights_from_textures(atlases, rep.textures, luminance=luminance)
        if emitters:
            decisions["lights_from_textures"] = (f"the focal stage found no light; {len(emitters)} emitter(s) "
                                                 "found on the reprojected textures")
    if openings or emitters:
        geometry = with_openings(geometry, openings)
        lights = list(lights) + emitters
        atlases = _atlases(geometry.meshes, texel, flag)
        rep = cast(atlases, lights)
    far = far_source_lights(lights, atlases, samples, rep.hits) if openings else []
    if far:  # parallel rays through an opening: the far field's, never a local light's
        decisions["far_sources"] = [{**f, "light": lights[f["index"]].name} for f in far]
        lights = [lt for i, lt in enumerate(lights) if i not in {f["index"] for f in far}]
        rep = cast(atlases, lights)
    timings["openings"] = time.perf_counter() - t
    return ReprojectionPhase(geometry, tuple(lights), tuple(atlases), rep, texel, tuple(emitters), decisions,
                             timings)


def far_field_phase(samples: RadianceSamples, rep: Reprojection, geometry: SceneGeometry,
                    settings: SpatialSettings) -> FarFieldPhase:
    """The dome for the samples that left the model, masked to the openings' half-spaces."""
    t = time.perf_counter()
    esc = rep.hits.kind == HIT_NONE
    openings = tuple(o for o in geometry.openings if "normal_out" in o)
    ff = far_field_dome(samples.dirs[esc], samples.radiance[esc], width=settings.far_field_width,
                        openings=list(openings), frames=samples.frame[esc], reject_k=settings.reject_k,
                        luminance=luminance_weights(settings.working_space))
    return FarFieldPhase(ff, openings, time.perf_counter() - t)


@dataclass(frozen=True)
class ReflectancePhase:
    """Every mesh's estimated reflectance (:mod:`usdibl.spatial.reflectance`)."""

    reflectance: ReflectanceResult
    seconds: float


def reflectance_phase(capture: Capture, rp: ReprojectionPhase, ffp: FarFieldPhase,
                      settings: SpatialSettings) -> ReflectancePhase:
    """rho = pi L / E on every texel: L the reprojected textures, E traced from the lights (their
    radiance, else the samples' measurement), the far field and the other meshes' radiance."""
    t = time.perf_counter()
    lights = [lt if lt.radiance is not None else replace(lt, radiance=np.asarray(st["measured_radiance"], np.float32))
              for lt, st in zip(rp.lights, rp.reprojection.light_stats)]
    tex = rp.reprojection.textures
    ff = ffp.far_field
    res = estimate_reflectance(rp.atlases, [t_.radiance for t_ in tex], lights,
                               variance=[t_.variance for t_ in tex], count=[t_.count for t_ in tex],
                               far_field=ff.image, far_field_mask=ff.mask, viewpoints=_probe_positions(capture),
                               seed=settings.seed, halo_margin=HALO_TEXELS * rp.texel,
                               luminance=luminance_weights(settings.working_space))
    return ReflectancePhase(res, time.perf_counter() - t)


# ---------------------------------------------------------------------------------------------
# the layers (everything written, once, into the staging folder)


def _publish_volume(staging: Path, capture: Capture, vol: VolumePhase, inputs: EditedInputs,
                    command: str) -> dict[str, Any]:
    """volume.vdb, volume.usda, lights.usda and lights/ (the focal stage's outputs, or the edited
    stage's volume copied); returns the decisions to record."""
    if vol.focal is None:
        shutil.copyfile(inputs.refs["volume_vdb"], staging / VOLUME_VDB)
        shutil.copyfile(inputs.refs["volume_layer"], staging / VOLUME_LAYER)
        if "points_layer" in inputs.refs:
            shutil.copyfile(inputs.refs["points_layer"], staging / POINTS_LAYER)
        return {}
    write_focal_outputs(staging, vol.focal, capture, vol.focal_settings, command=command)
    # recorded in the layers: what was found, never the staging path or the time (reruns stay byte-identical)
    return {"focal": {"summary": focal_description(vol.focal), "voxel_size": vol.focal.plan.grid.voxel_size,
                      "volume_built": vol.focal.volume_built,
                      "lights": [x.describe() for x in vol.focal.extraction.lights]}}


def _write_point_cloud(staging: Path, capture: Capture, pc: PointCloudPhase, settings: SpatialSettings,
                       command: str) -> None:
    from ..usd.geometry_layer import write_point_cloud_layer
    from ..usd.stage import Provenance, file_digest

    saved = pc.saved
    write_point_cloud_layer(staging / POINTS_LAYER, saved.points, saved.colors, saved.source, saved.error,
                            Provenance(command=command, parameters=settings.as_dict(),
                                       inputs={"manifest": f"{capture.path.name} {file_digest(capture.path)}"},
                                       decisions={"points": len(saved), "used_for_fitting": len(pc.cloud)}),
                            up_axis=capture.up_axis, meters_per_unit=capture.meters_per_unit)


def _write_meshes(staging: Path, capture: Capture, rp: ReprojectionPhase, settings: SpatialSettings,
                  prov, rfp: ReflectancePhase | None = None) -> dict[str, Any]:
    """Each mesh's radiance and confidence textures (and reflectance ones) and geometry.usdc;
    returns the texture report."""
    from ..usd.geometry_layer import TexturedMeshSpec, write_geometry_layer

    tex_dir = staging / TEXTURES
    specs, tex_report = [], {}
    refl = {r.name: r for r in rfp.reflectance.textures} if rfp is not None else {}
    for a, tx in zip(rp.atlases, rp.reprojection.textures):
        write_surface_texture(tex_dir / f"{a.name}.exr", tx.radiance)
        write_surface_texture(tex_dir / f"{a.name}.confidence.exr", tx.confidence(),
                              channel_names=tx.CONFIDENCE_CHANNELS)
        mesh_stats = next(m for m in rp.geometry.meshes if m.name == a.name).stats
        specs.append(TexturedMeshSpec(a.name, a.points, a.faces, a.st, f"./{TEXTURES}/{a.name}.exr",
                                      f"./{TEXTURES}/{a.name}.confidence.exr", a.texel_size,
                                      int(tx.stats.get("samples", 0)), a.kind,
                                      _json_safe({**dict(tx.stats), **{k: v for k, v in mesh_stats.items()}})))
        tex_report[a.name] = _json_safe(tx.stats)
        if a.name in refl:
            specs[-1] = _with_reflectance(tex_dir, specs[-1], refl[a.name])
    write_geometry_layer(staging / GEOMETRY_LAYER, specs, prov, up_axis=capture.up_axis,
                         meters_per_unit=capture.meters_per_unit, color_space=settings.working_space,
                         surfaces=settings.surfaces if refl else "emissive")
    return tex_report


def _with_reflectance(tex_dir: Path, spec, rt) -> Any:
    """The mesh spec with its reflectance and reflectance-confidence textures (written here)."""
    from .reflectance import CONFIDENCE_CHANNELS

    write_surface_texture(tex_dir / f"{spec.name}.reflectance.exr", rt.reflectance)
    write_surface_texture(tex_dir / f"{spec.name}.reflectance_confidence.exr", rt.confidence(),
                          channel_names=CONFIDENCE_CHANNELS)
    emission = None
    if rt.emission is not None and np.any(rt.emission > 0):   # a light nobody modelled, kept as emission
        write_surface_texture(tex_dir / f"{spec.name}.residual_emission.exr", rt.emission)
        emission = f"./{TEXTURES}/{spec.name}.residual_emission.exr"
    return replace(spec, reflectance=f"./{TEXTURES}/{spec.name}.reflectance.exr",
                   reflectance_confidence=f"./{TEXTURES}/{spec.name}.reflectance_confidence.exr",
                   reflectance_stats=_json_safe(rt.stats), reflectance_emission=emission)


def _write_far_field_and_capture(staging: Path, capture: Capture, ffp: FarFieldPhase, settings: SpatialSettings,
                                 prov, unsure: Sequence[Mapping[str, Any]] = ()) -> None:
    from ..usd.spatial_layer import write_capture_layer, write_farfield_layer

    ff = ffp.far_field
    write_surface_texture(staging / TEXTURES / "farfield.exr", ff.image)
    write_surface_texture(staging / TEXTURES / "farfield.confidence.exr", ff.confidence(),
                          channel_names=ff.CONFIDENCE_CHANNELS)
    write_farfield_layer(staging / FARFIELD_LAYER, f"./{TEXTURES}/farfield.exr", list(ffp.openings), prov,
                         confidence=f"./{TEXTURES}/farfield.confidence.exr", up_axis=capture.up_axis,
                         meters_per_unit=capture.meters_per_unit, color_space=settings.working_space,
                         stats=_json_safe(ff.stats), unsure=_json_safe(list(unsure)), dome_schema=settings.dome_schema)
    write_capture_layer(staging / CAPTURE_LAYER, _probe_positions(capture), capture.probe.frames,
                        _camera_specs(capture), prov, up_axis=capture.up_axis,
                        meters_per_unit=capture.meters_per_unit)


def _inputs_record(capture: Capture, settings: SpatialSettings, edited: Path | None) -> dict[str, str]:
    from ..usd.stage import file_digest

    inputs = {"manifest": f"{capture.path.name} {file_digest(capture.path)}"}
    if edited is not None:
        inputs["from_stage"] = f"{edited.name} {file_digest(edited)}"
    if settings.user_geometry:
        inputs["user_geometry"] = f"{Path(settings.user_geometry).name} {file_digest(settings.user_geometry)}"
    return inputs


def layers_phase(staging: Path, out: Path, capture: Capture, settings: SpatialSettings, command: str,
                 inputs: EditedInputs, vol: VolumePhase, pc: PointCloudPhase | None, rp: ReprojectionPhase,
                 ffp: FarFieldPhase, decisions: dict[str, Any], report: dict[str, Any],
                 timings: dict[str, float], rfp: ReflectancePhase | None = None) -> dict[str, Any]:
    """Write every layer, texture and report.json into ``staging`` (the root last, validated as
    ``out``'s); ``decisions``, ``report`` and ``timings`` are completed in place. Returns the
    per-mesh texture report."""
    from ..usd.read import layer_has_prim, require_valid_layer
    from ..usd.spatial_layer import write_root_layer
    from ..usd.stage import Provenance

    t = time.perf_counter()
    decisions.update(_publish_volume(staging, capture, vol, inputs, command))
    if pc is not None and pc.cloud is not None:
        _write_point_cloud(staging, capture, pc, settings, command)
    (staging / TEXTURES).mkdir(exist_ok=True)
    rec = _inputs_record(capture, settings, inputs.edited)
    prov = Provenance(command=command, parameters=settings.as_dict(), inputs=rec, decisions=_json_safe(decisions))
    report["textures"] = tex_report = _write_meshes(staging, capture, rp, settings, prov, rfp)
    _write_far_field_and_capture(staging, capture, ffp, settings, prov, decisions.get("unsure_openings", ()))
    # the lights layer: the focal stage's, unless lights changed (edited stage, emitters, far sources)
    if inputs.edited is not None or rp.emitters or decisions.get("lights_seated") or decisions.get("far_sources"):
        _write_lights(staging, rp.lights, rp.reprojection, prov, capture, settings,
                      threshold_provenance=_threshold_words(vol))
    sublayers = [f"./{GEOMETRY_LAYER}", f"./{LIGHTS_LAYER}", f"./{FARFIELD_LAYER}", f"./{CAPTURE_LAYER}",
                 f"./{VOLUME_LAYER}"]
    payloads = {"PointCloud": f"./{POINTS_LAYER}"} if (staging / POINTS_LAYER).exists() else {}
    guide = [VOLUME_PRIM] if layer_has_prim(staging / VOLUME_LAYER, VOLUME_PRIM) else []
    report["decisions"] = _json_safe(decisions)
    root_prov = Provenance(command=command, parameters=settings.as_dict(), inputs=rec,
                           decisions=_json_safe({**decisions, "geometry": rp.geometry.stats,
                                                 "openings": len(rp.geometry.openings), "lights": len(rp.lights),
                                                 "far_field": ffp.far_field.stats}))
    write_root_layer(staging / ROOT_LAYER, sublayers, root_prov, payloads=payloads, guide_prims=guide,
                     up_axis=capture.up_axis, meters_per_unit=capture.meters_per_unit)
    require_valid_layer(staging / ROOT_LAYER, str(out / ROOT_LAYER))
    timings["write"] = time.perf_counter() - t
    report["timings"] = timings
    (staging / REPORT).write_text(json.dumps(_json_safe(report), indent=1, sort_keys=True) + "\n")
    shutil.rmtree(staging / ".sfm", ignore_errors=True)
    from ..preview import PREVIEW_NAME, write_spatial_preview  # OUT/preview.png: lights, far field, volume slice

    write_spatial_preview(staging / PREVIEW_NAME, staging, vol.volume, capture.up_axis, settings.working_space)
    return tex_report


def _threshold_words(vol: VolumePhase) -> str:
    """How the light threshold was chosen, in words ("" for an edited stage)."""
    from ..usd.lights_layer import threshold_provenance_words

    ext = getattr(vol.focal, "extraction", None)
    choice = getattr(ext, "threshold_choice", None)  # a property of LightExtraction (a dict)
    return threshold_provenance_words(choice)


def _write_lights(staging: Path, lights: Sequence[AreaLight], rep: Reprojection, prov, capture: Capture,
                  settings: SpatialSettings, threshold_provenance: str = "") -> None:
    """A lights layer for lights that changed: radiance textures for rect lights.

    Each light is written with its own extraction facts (seed, threshold, eigenvalues, energy
    share, fit residual: an extracted light's, zero for an edited stage's or a texture
    emitter), the radiance it was given (or, for a light added with default radiometry, the
    samples' measurement) and the samples that hit it.
    """
    from ..usd.lights_layer import write_lights_layer

    d = staging / LIGHTS_DIR
    d.mkdir(exist_ok=True)
    specs = []
    for i, (light, st) in enumerate(zip(lights, rep.light_stats), start=1):
        rad = light.radiance
        if rad is None:  # a light added with default radiometry: the samples that hit it tell
            rad = np.asarray(st["measured_radiance"], dtype=np.float32)
            if st["samples"] == 0:
                log.warning("light %s: no radiance sample hits it and it has no radiance; written dark", light.name)
        rad = np.maximum(np.asarray(rad, dtype=np.float32), 0.0)
        custom = {"source": light.provenance, "measured_radiance": st["measured_radiance"], "samples": st["samples"],
                  "seated_shift_m": light.stats.get("seated_shift_m", 0.0),
                  **{k: v for k, v in dict(light.custom or {}).items() if k in CARRIED_LIGHT_FLAGS}}
        texture, scale = None, None
        if light.shape == "rect":
            texture, scale = _rect_light_texture(d, i, light, rad, settings)
        specs.append(replace(light, radiance=rad, sample_count=int(st["samples"]), custom=custom,
                             texture_file=texture, texture_scale=scale))
    write_lights_layer(staging / LIGHTS_LAYER, specs, prov, up_axis=capture.up_axis,
                       meters_per_unit=capture.meters_per_unit, color_space=settings.working_space,
                       threshold_provenance=threshold_provenance)


def _rect_light_texture(d: Path, index: int, light: AreaLight, rad: np.ndarray,
                        settings: SpatialSettings) -> tuple[str, Any]:
    """A rect light's texture asset path and prim scale: the focal stage's file (already
    encoded) where it is there, else the edited stage's texture times its prim's scale, or the
    flat radiance, encoded and written into ``d``."""
    from ..capture.frames import read_image, write_exr
    from ..usd.lights_layer import encode_light_texture

    name = f"Light_{index}.exr"
    if light.stats.get("texture_file") and (d / light.stats["texture_file"]).is_file():
        name = light.stats["texture_file"]   # the focal stage's, already encoded
        scale = light.stats.get("texture_scale")
    else:
        if light.stats.get("texture_source"):   # the edited stage's texture, times its prim's scale
            pixels = read_image(light.stats["texture_source"]) * np.asarray(
                light.stats.get("texture_source_scale", (1.0, 1.0, 1.0)), dtype=np.float32)
        else:
            pixels = np.broadcast_to(rad, (4, 4, 3)).astype(np.float32)
        pixels, scale = encode_light_texture(np.maximum(pixels, 0.0), settings.light_encoding)
        write_exr(d / name, pixels, attributes={"DateTime": ""})
    return f"./{LIGHTS_DIR}/{name}", scale


# ---------------------------------------------------------------------------------------------
# the run


def _staged(out: Path, capture: Capture, settings: SpatialSettings, edited: Path | None, claims: Sequence[str]):
    from ..io.staging import staged_output

    inputs = [capture.path.parent, *capture.probe.images]
    inputs += [edited] if edited is not None else []
    inputs += [Path(settings.user_geometry).resolve()] if settings.user_geometry else []
    return staged_output(out, stage="spatial", root=ROOT_LAYER, claims=tuple(claims), inputs=inputs)


def _analysis_decision(capture: Capture, settings: SpatialSettings, decisions: dict[str, Any],
                       geometry_given: bool):
    """Run the analysis when asked; the loaded centre panorama's analysis when one dome does."""
    from ..analyze import analyze_capture_frames

    if settings.analysis_tolerance is None:
        return None
    # model only what the scene requires: the same decision as `usdibl analyze`, recorded
    analysis = analyze_capture_frames(capture, settings.analysis_tolerance)
    decisions["analysis"] = analysis.analysis.as_dict()
    if analysis.analysis.spatial_model_needed:
        return None
    if geometry_given:
        log.warning("analysis at tolerance %g: one dome would do (spatial error %.4f), but geometry was given; "
                    "building the spatial model", settings.analysis_tolerance, analysis.analysis.errors["spatial"])
        return None
    log.info("analysis at tolerance %g: one dome does (spatial error %.4f); writing one dome",
             settings.analysis_tolerance, analysis.analysis.errors["spatial"])
    return analysis


#: The spatial stage's phases in the order its ``progress`` callback counts them (one unit each;
#: a phase that does not apply, e.g. the point cloud of an edited stage, counts when skipped).
SPATIAL_PHASES = ("samples", "focal volume", "lights", "point cloud", "geometry", "reprojection", "far field",
                  "reflectance", "layers")


def run_spatial(capture: Capture, out_dir: str | os.PathLike, settings: SpatialSettings = SpatialSettings(), *,
                from_stage: str | os.PathLike | None = None, command: str = "usdibl spatial",
                scheduler: Any = None, frames_per_task: int | None = None, progress: Any = None) -> SpatialResult:
    """Run the spatial stage and write ``OUT/spatial.usda`` and its layers (see the module notes).

    Parameters
    ----------
    capture : Capture
        A static capture (probe frames = positions) with optional ordinary HDR ``cameras``.
    out_dir : path-like
    settings : SpatialSettings
    from_stage : path-like, optional
        A user-edited stage (typically a layer over a previous ``spatial.usda``): its meshes and
        lights replace the automatic ones; the focal volume and point cloud it references are
        reused.
    command : str
        Recorded in the provenance.
    scheduler : str or distributed.Client, optional
        ``tcp://HOST:PORT`` of a dask.distributed scheduler: the focal volume is built on its
        workers as a reduction (see :func:`usdibl.spatial.focal_stage.run_focal`); the workers
        read the probe frames from the capture's paths. Everything after it (lights, point cloud,
        geometry, reprojection) runs here: those steps need every sample against the whole
        volume or scene, and the reprojection's per-texel medians do not split into partial sums.
    frames_per_task : int, optional
        Probe frames per focal-volume task (default: all, up to
        :data:`usdibl.spatial.focal_stage.RAYS_PER_TASK` rays per task).
    progress : callable, optional
        ``progress(1)`` after each of :data:`SPATIAL_PHASES` (:mod:`usdibl.progress`); not
        called when the analysis decides one dome is enough.

    Returns
    -------
    SpatialResult

    Raises
    ------
    CaptureError, FrameError, GeometryError, StageError, VolumeError, SettingsError, OutputError
        Bad input (the message names the file and the problem); OUT is left as it was.
    """
    if scheduler is not None and isinstance(scheduler, str):
        from ..executor import scheduler_client

        with scheduler_client(scheduler) as client:  # fails fast, before any work
            return run_spatial(capture, out_dir, settings, from_stage=from_stage, command=command, scheduler=client,
                               frames_per_task=frames_per_task, progress=progress)
    from ..io.staging import check_output

    t_start = time.perf_counter()
    out = check_stage_inputs(capture, out_dir)
    edited = Path(from_stage).resolve() if from_stage is not None else None
    check_output(out, stage="spatial", claims=(ROOT_LAYER, *OUTPUT_NAMES),
                 inputs=[capture.path.parent, *capture.probe.images, *([edited] if edited else [])])
    decisions: dict[str, Any] = {}
    report: dict[str, Any] = {"settings": settings.as_dict(), "capture": str(capture.path)}
    dome = _analysis_decision(capture, settings, decisions, edited is not None or bool(settings.user_geometry))
    if dome is not None:
        return _write_single_dome(capture, out, settings, dome, decisions, report, command, t_start)
    # everything that can fail on bad user geometry fails before the expensive stages
    inputs = read_inputs(settings, from_stage)
    with _staged(out, capture, settings, edited, OUTPUT_NAMES) as st:
        return _run_phases(st.path, out, capture, settings, inputs, decisions, report, command, t_start,
                           scheduler=scheduler, frames_per_task=frames_per_task, install=st.install,
                           step=progress if progress is not None else (lambda n=1: None))


def _run_phases(staging: Path, out: Path, capture: Capture, settings: SpatialSettings, inputs: EditedInputs,
                decisions: dict[str, Any], report: dict[str, Any], command: str, t_start: float, *,
                scheduler: Any, frames_per_task: int | None, install: Callable[[], Any],
                step: Callable[[int], None]) -> SpatialResult:
    """The phases in order (``step(1)`` after each: SPATIAL_PHASES), then the layers into ``staging``,
    installed into ``out``."""
    timings: dict[str, float] = {}
    sp = samples_phase(capture, settings)
    samples, timings["samples"] = sp.samples, sp.seconds
    step(1)
    vol = volume_phase(capture, samples, settings, inputs, scheduler=scheduler, frames_per_task=frames_per_task)
    timings["focal"] = vol.seconds
    step(1)
    lp = lights_phase(vol, inputs)
    decisions.update(lp.decisions)
    step(1)
    pc = None
    if inputs.edited is None:
        pc = point_cloud_phase(capture, samples, vol.volume, settings, staging / ".sfm")
        decisions.update(pc.decisions)
        report.update(pc.report)
    timings["point_cloud"] = pc.seconds if pc is not None else 0.0
    step(1)
    gp = geometry_phase(capture, pc.cloud if pc is not None else None, vol.volume, settings, inputs, samples)
    gp = faces_from_lights(gp, lp.lights, inputs, settings, decisions)
    step(1)
    report["geometry"] = _json_safe(gp.geometry.stats)
    if gp.geometry.stats.get("room", {}).get("unsure"):   # room sides no plane the capture saw supports
        decisions["geometry_unsure"] = list(gp.geometry.stats["room"]["unsure"])
    timings["geometry"] = gp.seconds
    g = gp.geometry   # no extracted light outside the reconstructed room (an edited stage's are the user's)
    room_lights, dropped = (lights_inside_room(lp.lights, g.world_from_room, g.room_min, g.room_max)
                            if inputs.edited is None else (list(lp.lights), []))
    if dropped:
        decisions["lights_outside_room"] = dropped
    rp = reprojection_phase(capture, samples, gp.geometry, room_lights, settings, edited=inputs.edited is not None,
                            far_rays=getattr(getattr(vol.focal, "extraction", None), "far_field", None))
    decisions.update(rp.decisions)
    timings.update(rp.timings)
    report["reprojection"] = _json_safe(rp.reprojection.stats)
    report["lights"] = _json_safe(rp.reprojection.light_stats)
    report["openings"] = _json_safe(list(rp.geometry.openings))
    step(1)
    ffp = far_field_phase(samples, rp.reprojection, rp.geometry, settings)
    report["far_field"] = _json_safe(ffp.far_field.stats)
    timings["far_field"] = ffp.seconds
    step(1)
    rfp = reflectance_phase(capture, rp, ffp, settings) if settings.surfaces != "emissive" else None
    if rfp is not None:
        report["reflectance"], timings["reflectance"] = _json_safe(rfp.reflectance.stats), rfp.seconds
    step(1)
    tex_report = layers_phase(staging, out, capture, settings, command, inputs, vol, pc, rp, ffp, decisions,
                              report, timings, rfp)
    install()
    step(1)
    wall = time.perf_counter() - t_start
    rep, geometry = rp.reprojection, rp.geometry
    summary = (f"wrote {out / ROOT_LAYER} ({len(geometry.meshes)} meshes, {len(rp.lights)} light(s), "
               f"{len(geometry.openings)} opening(s), texel {rp.texel * 100:.1f} cm, {len(samples)} samples "
               f"({rep.stats['on_meshes']} on meshes, {rep.stats['on_lights']} on lights, {rep.stats['escaped']} "
               f"to the far field); {wall:.1f} s)"
               + unsure_summary(decisions.get("unsure_openings", ()), decisions.get("far_sources", ()), rp.lights))
    log.info("spatial: %s", summary)
    return SpatialResult(out, out / ROOT_LAYER, geometry, tuple(rp.lights), tex_report, _json_safe(ffp.far_field.stats),
                         _json_safe(report), timings, wall, summary)


def _write_single_dome(capture: Capture, out: Path, settings: SpatialSettings, analysis, decisions: dict,
                       report: dict, command: str, t_start: float) -> SpatialResult:
    """What a scene that needs no spatial model gets: one DomeLight_1 (``spatial.usda``).

    The panorama of the probe nearest the positions' centroid (the one ``usdibl analyze``
    measured every other position against, as the analysis read it), world-aligned at the
    capture's resolution, as a float32 lat-long texture; no volume, geometry or lights. The
    decision and its measured error are in the provenance and ``report.json``.
    """
    from ..analyze import world_panorama_from_image
    from ..capture.frames import write_latlong_texture
    from ..usd.read import require_valid_layer
    from ..usd.spatial_layer import write_single_probe_layer
    from ..usd.stage import Provenance
    from .focal_stage import panorama_width

    centre = int(decisions["analysis"]["details"]["centre_position"])   # analysed over every frame
    width = max(8, 2 * int(round(panorama_width(capture) / 2)))
    pano = world_panorama_from_image(capture, analysis.centre_image, capture.probe.world_from_probe()[centre], width)
    decisions["model"] = (f"one dome: the panorama of frame {capture.probe.frames[centre]} (nearest the probe "
                          f"positions' centroid), world-aligned, {width} x {width // 2}")
    with _staged(out, capture, settings, None, (TEXTURES, REPORT)) as st:
        staging = st.path
        (staging / TEXTURES).mkdir()
        write_latlong_texture(staging / TEXTURES / "dome.exr", pano, attributes={"DateTime": ""})
        prov = Provenance(command=command, parameters=settings.as_dict(),
                          inputs=_inputs_record(capture, settings, None), decisions=_json_safe(decisions))
        root = staging / ROOT_LAYER
        write_single_probe_layer(root, f"./{TEXTURES}/dome.exr", np.eye(4), prov, up_axis=capture.up_axis,
                                 meters_per_unit=capture.meters_per_unit, dome_schema=settings.dome_schema)
        require_valid_layer(root, str(out / ROOT_LAYER))
        report["decisions"] = _json_safe(decisions)
        report["timings"] = {"total": time.perf_counter() - t_start}
        (staging / REPORT).write_text(json.dumps(_json_safe(report), indent=1, sort_keys=True) + "\n")
    wall = time.perf_counter() - t_start
    summary = (f"wrote {out / ROOT_LAYER} (one dome: the scene needs no spatial model at tolerance "
               f"{settings.analysis_tolerance:g}, measured spatial error "
               f"{decisions['analysis']['errors']['spatial']:.4f}; {wall:.1f} s)")
    log.info("spatial: %s", summary)
    return SpatialResult(out, out / ROOT_LAYER, SceneGeometry((), stats={"model": "one dome"}), (), {}, {},
                         _json_safe(report), report["timings"], wall, summary)
