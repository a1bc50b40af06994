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

Outputs are staged in a hidden folder beside OUT and moved into place only when every layer
exists and the composed root passes UsdValidation: a failure leaves OUT as it was. Inputs are
only read.

``from_stage``: rerun the later stages (reprojection, far field, layers) on a user-edited
stage (meshes corrected or added, lights deleted, moved or added): its meshes and lights are
used as they are, and the focal volume and point cloud it references are copied, not
recomputed.

References
----------
Unger, J., Kronander, J., Larsson, P., Gustavson, S., Löw, J., Ynnerman, A. (2013). Spatially
varying image based lighting using HDR-video. Computers & Graphics 37(7), 923-934.
"""
from __future__ import annotations

import json
import logging
import math
import os
import shutil
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from ..capture.manifest import Capture
from ..errors import StageError
from .farfield import far_field_dome
from .geometry import (GeometryError, PointCloud, SceneGeometry, SurfaceMesh, fit_geometry, focal_point_cloud,
                       merge_point_clouds, sfm_point_cloud, user_geometry, with_openings)
from .reproject import (HIT_MESH, HIT_NONE, Caster, LightRect, Reprojection, build_atlas, find_openings,
                        clear_lines_of_sight, lights_from_textures, reproject, seat_lights,
                        texel_size_from_footprint,
                        write_surface_texture)

__all__ = ["SpatialSettings", "SpatialResult", "run_spatial", "ROOT_LAYER", "STAGES"]

log = logging.getLogger(__name__)

ROOT_LAYER = "spatial.usda"
CAPTURE_LAYER = "capture.usda"
GEOMETRY_LAYER = "geometry.usdc"
POINTS_LAYER = "pointcloud.usdc"
FARFIELD_LAYER = "farfield.usda"
REPORT = "report.json"
TEXTURES = "textures"
#: timed steps, in order
STAGES = ("focal", "samples", "point_cloud", "geometry", "atlas", "reproject", "openings", "far_field", "write")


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
    voxel_size, max_distance : float
        Focal volume (see :class:`usdibl.spatial.focal_stage.FocalSettings`).
    far_field_width : int
        Width of the far-field dome.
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
    analysis_tolerance : float, optional
        Run :func:`usdibl.analyze.analyze_capture` first; when one dome reproduces every
        position's irradiance within it (and no geometry was given), ``spatial.usda`` is that
        one dome and nothing else is built. The decision is recorded either way.
    """

    texel_size: float | None = None
    texel_factor: float = 1.0
    stride: int = 1
    tolerance: float = 0.05
    analysis_tolerance: float | None = None   # usdibl.analyze: model only what the scene requires
    voxel_size: float | None = None
    max_distance: float = 3.0
    far_field_width: int = 256
    focal_rays: int = 40000
    use_frames: bool = True
    user_geometry: str | None = None
    user_geometry_mode: str = "replace"
    reject_k: float = 3.0
    threads: int | None = None
    working_space: str = "lin_rec709_scene"
    pixel_policy: str = "keep-negative"
    seed: int = 0
    light_encoding: str = "normalized"

    def __post_init__(self) -> None:
        if self.texel_size is not None and not (math.isfinite(self.texel_size) and self.texel_size > 0):
            raise GeometryError(f"--texel-size must be a positive length in metres, got {self.texel_size!r}")
        if int(self.stride) < 1:
            raise GeometryError(f"--stride must be >= 1, got {self.stride!r}")
        if not (math.isfinite(self.tolerance) and self.tolerance > 0):
            raise GeometryError(f"--tolerance must be a positive length in metres, got {self.tolerance!r}")
        from .focal_stage import LIGHT_ENCODINGS

        if self.light_encoding not in LIGHT_ENCODINGS:
            raise GeometryError(f"light encoding must be one of {', '.join(LIGHT_ENCODINGS)}, got "
                                f"{self.light_encoding!r}")
        if self.user_geometry_mode not in ("replace", "add"):
            raise GeometryError(f"user geometry mode must be 'replace' or 'add', got {self.user_geometry_mode!r}")
        if int(self.far_field_width) < 8 or int(self.far_field_width) % 2:
            raise GeometryError(f"far-field width must be even and >= 8, got {self.far_field_width!r}")

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass(frozen=True)
class SpatialResult:
    out: Path
    layer: Path
    geometry: SceneGeometry
    lights: tuple[LightRect, ...]
    textures: Mapping[str, Mapping[str, Any]]
    far_field: Mapping[str, Any]
    report: Mapping[str, Any]
    timings: Mapping[str, float]
    wall_seconds: float
    summary: str


# ---------------------------------------------------------------------------------------------
# helpers


def _clean_stale(out: Path) -> None:
    for p in out.parent.glob(f".{out.name}.partial-*"):
        shutil.rmtree(p, ignore_errors=True)


def _install(staging: Path, out: Path) -> None:
    """Move staged outputs into OUT: folders and data first, the root layer last."""
    out.mkdir(parents=True, exist_ok=True)
    entries = sorted(p.name for p in staging.iterdir())
    for name in entries:
        if name == ROOT_LAYER:
            continue
        src, dst = staging / name, out / name
        if src.is_dir():
            old = None
            if dst.exists():
                old = out / f".{name}.old-{os.getpid()}"
                os.replace(dst, old)
            os.replace(src, dst)
            if old is not None:
                shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(src, dst)
    os.replace(staging / ROOT_LAYER, out / ROOT_LAYER)
    shutil.rmtree(staging, ignore_errors=True)


def _lights_from_extraction(extraction, texture_scales: Sequence[Any]) -> list[LightRect]:
    out = []
    for i, (x, scale) in enumerate(zip(extraction.lights, texture_scales), start=1):
        st = {"energy_share": float(x.energy_share), "flags": list(x.flags), "extracted": x}
        if x.shape == "rect":
            st["texture_file"] = f"Light_{i}.exr"  # written by the focal stage into lights/
            st["texture_scale"] = scale           # and the scale its prim carries
        out.append(LightRect(f"Light_{i}", np.asarray(x.world_from_light, dtype=np.float64), float(x.width),
                             float(x.height), np.asarray(x.radiance, dtype=np.float32), "focal volume", st, x.shape,
                             float(x.radius)))
    return out


def _lights_from_records(records: Sequence[Mapping[str, Any]]) -> list[LightRect]:
    from ..capture.frames import read_image

    out = []
    for r in records:
        radiance = None
        if not r["default_radiometry"]:
            scale = np.asarray(r["scale"], dtype=np.float64)
            tex_mean = np.ones(3)
            if r.get("texture"):
                tex_mean = read_image(r["texture"]).reshape(-1, 3).mean(axis=0)
            radiance = (scale * tex_mean).astype(np.float32)
        st: dict[str, Any] = {"prim": r["prim"]}
        if r.get("texture"):
            # radiance = scale x texture (usdibl's normalised encoding, or a user's texture with scale 1)
            st["texture_source"] = r["texture"]
            st["texture_source_scale"] = [float(c) for c in np.asarray(r["scale"], dtype=np.float64)]
        out.append(LightRect(r["name"], np.asarray(r["world_from_light"]), float(r.get("width", 0.0)),
                             float(r.get("height", 0.0)), radiance, f"edited stage {r['prim']}", st,
                             r["shape"], float(r.get("radius", 0.0))))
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


def _referenced_files(stage_path: Path) -> dict[str, Path]:
    """volume.usda / volume.vdb / pointcloud.usdc / lights textures an edited stage relies on."""
    from pxr import Sdf, Usd, UsdVol

    out: dict[str, Path] = {}
    try:
        stage = Usd.Stage.Open(str(stage_path))
    except Exception as exc:  # noqa: BLE001 - Tf errors
        raise StageError(f"{stage_path}: cannot open as USD ({exc})") from None
    if stage is None:
        raise StageError(f"{stage_path}: cannot open as USD")
    for layer in stage.GetLayerStack(includeSessionLayers=False):
        p = layer.realPath
        if p and os.path.basename(p) == "volume.usda":
            out["volume_layer"] = Path(p)
        if p and os.path.basename(p) == POINTS_LAYER:
            out["points_layer"] = Path(p)
    for prim in stage.Traverse():
        if prim.IsA(UsdVol.OpenVDBAsset):
            v = UsdVol.OpenVDBAsset(prim).GetFilePathAttr().Get()
            if v is not None and v.resolvedPath:
                out["volume_vdb"] = Path(v.resolvedPath)
    for prim_spec_layer in stage.GetUsedLayers():
        p = prim_spec_layer.realPath
        if p and os.path.basename(p) == POINTS_LAYER:
            out["points_layer"] = Path(p)
    return out


# ---------------------------------------------------------------------------------------------
# the run


def run_spatial(capture: Capture, out_dir: str | os.PathLike, settings: SpatialSettings = SpatialSettings(), *,
                from_stage: str | os.PathLike | None = None, command: str = "usdibl spatial",
                scheduler: Any = None, frames_per_task: int | None = None) -> SpatialResult:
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

    Returns
    -------
    SpatialResult

    Raises
    ------
    CaptureError, FrameError, GeometryError, StageError, VolumeError
        Bad input (the message names the file and the problem); OUT is left as it was.
    """
    if scheduler is not None and isinstance(scheduler, str):
        from ..distributed import scheduler_client

        with scheduler_client(scheduler) as client:  # fails fast, before any work
            return run_spatial(capture, out_dir, settings, from_stage=from_stage, command=command, scheduler=client,
                               frames_per_task=frames_per_task)
    from pxr import Usd

    from ..usd.geometry_layer import (TexturedMeshSpec, read_lights, read_meshes, write_geometry_layer,
                                      write_point_cloud_layer)
    from ..usd.lights_layer import LightPrimSpec, write_lights_layer
    from ..usd.spatial_layer import write_capture_layer, write_farfield_layer, write_root_layer
    from ..usd.stage import Provenance, file_digest
    from ..usd.validate import require_valid
    from .focal_stage import (LIGHTS_DIR, LIGHTS_LAYER, VOLUME_LAYER, VOLUME_PRIM, VOLUME_VDB, FocalSettings,
                              check_stage_inputs, run_focal)
    from .focal_volume import read_focal_volume_vdb
    from .radiance_samples import radiance_samples

    t_start = time.perf_counter()
    out = check_stage_inputs(capture, out_dir)
    edited = Path(from_stage).resolve() if from_stage is not None else None
    if edited is not None and not edited.is_file():
        raise StageError(f"{edited}: no such USD layer (--from-stage)")
    if edited is not None and edited.parent == out:
        log.info("--from-stage lies in the output folder; it is read before anything is replaced")
    timings: dict[str, float] = {}
    decisions: dict[str, Any] = {}
    report: dict[str, Any] = {"settings": settings.as_dict(), "capture": str(capture.path)}
    if settings.analysis_tolerance is not None:
        # model only what the scene requires: the same decision as `usdibl analyze`, recorded
        from ..analyze import analyze_capture

        analysis = analyze_capture(capture, settings.analysis_tolerance)
        decisions["analysis"] = analysis.as_dict()
        if not analysis.spatial_model_needed:
            if edited is None and not settings.user_geometry:
                log.info("analysis at tolerance %g: one dome does (spatial error %.4f); writing one dome",
                         settings.analysis_tolerance, analysis.errors["spatial"])
                return _write_single_dome(capture, out, settings, decisions, report, command, t_start)
            log.warning("analysis at tolerance %g: one dome would do (spatial error %.4f), but geometry was given; "
                        "building the spatial model", settings.analysis_tolerance, analysis.errors["spatial"])

    # everything that can fail on bad user geometry fails before the expensive stages
    user_meshes: list[SurfaceMesh] = []
    if settings.user_geometry and edited is None:
        ug = Path(settings.user_geometry).resolve()
        user_meshes = user_geometry(read_meshes(ug), ug)
    edited_meshes: list[SurfaceMesh] = []
    edited_lights: list[LightRect] = []
    refs: dict[str, Path] = {}
    if edited is not None:
        recs = read_meshes(edited)
        edited_meshes = user_geometry(recs, edited)
        edited_meshes = [replace(m, kind=("room" if r["kind"] == "room" else m.kind))
                         for m, r in zip(edited_meshes, recs)]
        edited_lights = _lights_from_records(read_lights(edited))
        refs = _referenced_files(edited)

    _clean_stale(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    try:
        # 1. focal volume and extracted lights
        t = time.perf_counter()
        if edited is None:
            fres = run_focal(capture, staging, FocalSettings(voxel_size=settings.voxel_size,
                                                             max_distance=settings.max_distance,
                                                             stride=settings.stride, threads=settings.threads,
                                                             pixel_policy=settings.pixel_policy,
                                                             working_space=settings.working_space,
                                                             light_encoding=settings.light_encoding),
                             command=command, scheduler=scheduler, frames_per_task=frames_per_task)
            lights = _lights_from_extraction(fres.extraction, fres.light_texture_scales)
            decisions["focal"] = {"summary": fres.summary, "voxel_size": fres.grid.voxel_size,
                                  "volume_built": fres.volume_built,
                                  "lights": [x.describe() for x in fres.extraction.lights]}
            vdb = staging / VOLUME_VDB
        else:
            if "volume_vdb" not in refs or "volume_layer" not in refs:
                raise StageError(f"{edited}: the edited stage references no focal volume (volume.usda / .vdb); "
                                 "rerun without --from-stage")
            shutil.copyfile(refs["volume_vdb"], staging / VOLUME_VDB)
            shutil.copyfile(refs["volume_layer"], staging / VOLUME_LAYER)
            lights = edited_lights
            vdb = staging / VOLUME_VDB
            decisions["from_stage"] = {"stage": str(edited), "meshes": len(edited_meshes), "lights": len(lights)}
        volume = read_focal_volume_vdb(vdb)
        timings["focal"] = time.perf_counter() - t

        t = time.perf_counter()
        samples = radiance_samples(capture, stride=settings.stride, pixel_policy=settings.pixel_policy,
                                   working_space=settings.working_space)
        timings["samples"] = time.perf_counter() - t

        # 2. point cloud
        t = time.perf_counter()
        if edited is None:
            clouds = []
            evidence = []  # every point found, for the point-cloud layer
            if capture.cameras and settings.use_frames:
                sfm = sfm_point_cloud(capture, staging / ".sfm", working_space=settings.working_space,
                                      seed=settings.seed, threads=settings.threads or 2)
                pc = sfm.stats["sfm"]["pose_check"]
                if not pc["ok"]:
                    decisions["sfm_points_excluded"] = ("the camera poses disagree with the images (median "
                                                        f"epipolar error {pc['median_epipolar_px']:.2f} px): "
                                                        "SfM points are not used for fitting")
                    report["sfm_excluded_points"] = len(sfm)
                    evidence.append(sfm)
                    sfm = PointCloud.empty(sfm.stats)
                clouds.append(sfm)
            focal = focal_point_cloud(volume, samples.origins, samples.dirs, max_rays=settings.focal_rays,
                                      seed=settings.seed, threads=settings.threads)
            clouds.append(focal)
            cloud = merge_point_clouds(clouds)
            report["point_cloud"] = {**_json_safe(cloud.stats), "points": len(cloud),
                                     "sfm_points": int(np.sum(cloud.source == 0)),
                                     "focal_points": int(np.sum(cloud.source == 1))}
            saved = merge_point_clouds(evidence + clouds) if evidence else cloud
            write_point_cloud_layer(staging / POINTS_LAYER, saved.points, saved.colors, saved.source, saved.error,
                                    Provenance(command=command, parameters=settings.as_dict(),
                                               inputs={"manifest": f"{capture.path.name} {file_digest(capture.path)}"},
                                               decisions={"points": len(saved),
                                                          "used_for_fitting": len(cloud)}),
                                    up_axis=capture.up_axis, meters_per_unit=capture.meters_per_unit)
        else:
            cloud = None
            if "points_layer" in refs:
                shutil.copyfile(refs["points_layer"], staging / POINTS_LAYER)
        timings["point_cloud"] = time.perf_counter() - t

        # 3. geometry
        t = time.perf_counter()
        up = (0.0, 1.0, 0.0) if capture.up_axis == "Y" else (0.0, 0.0, 1.0)
        if edited is not None:
            geometry = SceneGeometry(tuple(edited_meshes), stats={"source": str(edited)})
        elif user_meshes and settings.user_geometry_mode == "replace":
            geometry = SceneGeometry(tuple(user_meshes), stats={"source": str(settings.user_geometry)})
        else:
            geometry = fit_geometry(cloud, tolerance=settings.tolerance, up=up, volume=volume, seed=settings.seed,
                                    threads=settings.threads, source_name=str(capture.path))
            if user_meshes:
                names = {m.name for m in user_meshes}
                kept = [m for m in geometry.meshes if m.name not in names]
                geometry = replace(geometry, meshes=tuple(kept) + tuple(user_meshes))
        report["geometry"] = _json_safe(geometry.stats)
        timings["geometry"] = time.perf_counter() - t

        # 4. texel size and atlases (lights seated on their surfaces first)
        t = time.perf_counter()
        if edited is None:
            kept, dropped = clear_lines_of_sight(geometry.meshes, lights, _probe_positions(capture))
            if dropped:
                geometry = replace(geometry, meshes=tuple(kept))
                decisions["meshes_dropped"] = dropped
            lights, moves = seat_lights(lights, [build_atlas(m, 0.25) for m in geometry.meshes],
                                        tolerance=settings.tolerance)
            if moves:
                decisions["lights_seated"] = moves
        if settings.texel_size is not None:
            texel = float(settings.texel_size)
            decisions["texel_size"] = {"value": texel, "from": "given"}
        else:
            coarse = [build_atlas(m, 0.25) for m in geometry.meshes]
            h0 = Caster(coarse, lights).cast(samples.origins, samples.dirs)
            on = h0.kind == HIT_MESH
            texel = texel_size_from_footprint(samples.solid_angle[on], h0.distance[on], factor=settings.texel_factor)
            decisions["texel_size"] = {"value": texel, "from": f"median sample footprint x {settings.texel_factor:g}"}
        atlases = [build_atlas(m, texel) for m in geometry.meshes]
        timings["atlas"] = time.perf_counter() - t

        # 5. reprojection, openings, emitters, and the final pass
        t = time.perf_counter()
        rep = reproject(atlases, lights, samples.origins, samples.dirs, samples.radiance, samples.frame,
                        reject_k=settings.reject_k, solid_angle=samples.solid_angle)
        timings["reproject"] = time.perf_counter() - t
        t = time.perf_counter()
        openings = {} if edited is not None else find_openings(geometry, atlases, rep.textures)
        emitters: list[LightRect] = []
        if not lights and edited is None:
            emitters, _ = lights_from_textures(atlases, rep.textures)
            if emitters:
                decisions["lights_from_textures"] = (f"the focal stage found no light; {len(emitters)} emitter(s) "
                                                     "found on the reprojected textures")
        if openings or emitters:
            geometry = with_openings(geometry, openings)
            lights = list(lights) + emitters
            atlases = [build_atlas(m, texel) for m in geometry.meshes]
            rep = reproject(atlases, lights, samples.origins, samples.dirs, samples.radiance, samples.frame,
                            reject_k=settings.reject_k, solid_angle=samples.solid_angle)
        timings["openings"] = time.perf_counter() - t
        report["reprojection"] = _json_safe(rep.stats)
        report["lights"] = _json_safe(rep.light_stats)
        report["openings"] = _json_safe(list(geometry.openings))

        # 6. far field
        t = time.perf_counter()
        esc = rep.hits.kind == HIT_NONE
        ff_openings = [o for o in geometry.openings if "normal_out" in o]
        ff = far_field_dome(samples.dirs[esc], samples.radiance[esc], width=settings.far_field_width,
                            openings=ff_openings, frames=samples.frame[esc], reject_k=settings.reject_k)
        report["far_field"] = _json_safe(ff.stats)
        timings["far_field"] = time.perf_counter() - t

        # 7. layers
        t = time.perf_counter()
        tex_dir = staging / TEXTURES
        tex_dir.mkdir(exist_ok=True)
        inputs = {"manifest": f"{capture.path.name} {file_digest(capture.path)}"}
        if edited is not None:
            inputs["from_stage"] = f"{edited.name} {file_digest(edited)}"
        if settings.user_geometry:
            inputs["user_geometry"] = f"{Path(settings.user_geometry).name} {file_digest(settings.user_geometry)}"
        prov = Provenance(command=command, parameters=settings.as_dict(), inputs=inputs,
                          decisions=_json_safe(decisions))
        specs = []
        tex_report = {}
        for a, tx in zip(atlases, rep.textures):
            rad_path = tex_dir / f"{a.name}.exr"
            conf_path = tex_dir / f"{a.name}.confidence.exr"
            write_surface_texture(rad_path, tx.radiance)
            write_surface_texture(conf_path, tx.confidence(), channel_names=tx.CONFIDENCE_CHANNELS)
            specs.append(TexturedMeshSpec(a.name, a.points, a.faces, a.st, f"./{TEXTURES}/{a.name}.exr",
                                          f"./{TEXTURES}/{a.name}.confidence.exr", a.texel_size,
                                          int(tx.stats.get("samples", 0)), a.kind,
                                          _json_safe({**dict(tx.stats), **{k: v for k, v in next(
                                              m for m in geometry.meshes if m.name == a.name).stats.items()}})))
            tex_report[a.name] = _json_safe(tx.stats)
        report["textures"] = tex_report
        geo_path = staging / GEOMETRY_LAYER
        write_geometry_layer(geo_path, specs, prov, up_axis=capture.up_axis, meters_per_unit=capture.meters_per_unit,
                             color_space=settings.working_space)
        write_surface_texture(tex_dir / "farfield.exr", ff.image)
        write_surface_texture(tex_dir / "farfield.confidence.exr", ff.confidence(),
                              channel_names=ff.CONFIDENCE_CHANNELS)
        write_farfield_layer(staging / FARFIELD_LAYER, f"./{TEXTURES}/farfield.exr", ff_openings, prov,
                             confidence=f"./{TEXTURES}/farfield.confidence.exr", up_axis=capture.up_axis,
                             meters_per_unit=capture.meters_per_unit, color_space=settings.working_space,
                             stats=_json_safe(ff.stats))
        write_capture_layer(staging / CAPTURE_LAYER, _probe_positions(capture), capture.probe.frames,
                            _camera_specs(capture), prov, up_axis=capture.up_axis,
                            meters_per_unit=capture.meters_per_unit)
        # the lights layer: the focal stage's, unless lights changed (edited stage, emitters)
        if edited is not None or emitters or decisions.get("lights_seated"):
            _write_lights(staging, lights, rep, prov, capture, settings, write_lights_layer, LightPrimSpec, LIGHTS_DIR,
                          LIGHTS_LAYER)
        sublayers = [f"./{GEOMETRY_LAYER}", f"./{LIGHTS_LAYER}", f"./{FARFIELD_LAYER}", f"./{CAPTURE_LAYER}",
                     f"./{VOLUME_LAYER}"]
        payloads = {"PointCloud": f"./{POINTS_LAYER}"} if (staging / POINTS_LAYER).exists() else {}
        guide = [VOLUME_PRIM] if _has_prim(staging / VOLUME_LAYER, VOLUME_PRIM) else []
        report["decisions"] = _json_safe(decisions)
        report["timings"] = timings
        root_prov = Provenance(command=command, parameters=settings.as_dict(), inputs=inputs,
                               decisions=_json_safe({**decisions, "geometry": geometry.stats,
                                                     "openings": len(geometry.openings), "lights": len(lights),
                                                     "far_field": ff.stats}))
        root = staging / ROOT_LAYER
        write_root_layer(root, sublayers, root_prov, payloads=payloads, guide_prims=guide,
                         up_axis=capture.up_axis, meters_per_unit=capture.meters_per_unit)
        require_valid(Usd.Stage.Open(str(root)), str(out / ROOT_LAYER))
        timings["write"] = time.perf_counter() - t
        report["timings"] = timings
        (staging / REPORT).write_text(json.dumps(_json_safe(report), indent=1, sort_keys=True) + "\n")
        shutil.rmtree(staging / ".sfm", ignore_errors=True)
        _install(staging, out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    wall = time.perf_counter() - t_start
    summary = (f"wrote {out / ROOT_LAYER} ({len(geometry.meshes)} meshes, {len(lights)} light(s), "
               f"{len(geometry.openings)} opening(s), texel {texel * 100:.1f} cm, {len(samples)} samples "
               f"({rep.stats['on_meshes']} on meshes, {rep.stats['on_lights']} on lights, {rep.stats['escaped']} "
               f"to the far field); {wall:.1f} s)")
    log.info("spatial: %s", summary)
    return SpatialResult(out, out / ROOT_LAYER, geometry, tuple(lights), tex_report, _json_safe(ff.stats),
                         _json_safe(report), timings, wall, summary)


def _write_single_dome(capture: Capture, out: Path, settings: SpatialSettings, decisions: dict, report: dict,
                       command: str, t_start: float) -> SpatialResult:
    """What a scene that needs no spatial model gets: one DomeLight_1 (``spatial.usda``).

    The panorama of the probe nearest the positions' centroid (the one ``usdibl analyze``
    measured every other position against), world-aligned at the capture's resolution, as a
    float32 lat-long texture; no volume, geometry or lights. The decision and its measured
    error are in the provenance and ``report.json``.
    """
    from ..analyze import world_panorama
    from ..capture.frames import write_latlong_texture
    from ..usd.spatial_layer import write_single_probe_layer
    from ..usd.stage import Provenance, file_digest
    from ..usd.validate import require_valid
    from .focal_stage import panorama_width
    from pxr import Usd

    centre = int(decisions["analysis"]["details"]["centre_position"])   # analysed over every frame
    width = max(8, 2 * int(round(panorama_width(capture) / 2)))
    pano = world_panorama(capture, centre, width)
    decisions["model"] = (f"one dome: the panorama of frame {capture.probe.frames[centre]} (nearest the probe "
                          f"positions' centroid), world-aligned, {width} x {width // 2}")
    _clean_stale(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    try:
        (staging / TEXTURES).mkdir()
        write_latlong_texture(staging / TEXTURES / "dome.exr", pano, attributes={"DateTime": ""})
        inputs = {"manifest": f"{capture.path.name} {file_digest(capture.path)}"}
        prov = Provenance(command=command, parameters=settings.as_dict(), inputs=inputs,
                          decisions=_json_safe(decisions))
        root = staging / ROOT_LAYER
        write_single_probe_layer(root, f"./{TEXTURES}/dome.exr", np.eye(4), prov, up_axis=capture.up_axis,
                                 meters_per_unit=capture.meters_per_unit)
        require_valid(Usd.Stage.Open(str(root)), str(out / ROOT_LAYER))
        report["decisions"] = _json_safe(decisions)
        report["timings"] = {"total": time.perf_counter() - t_start}
        (staging / REPORT).write_text(json.dumps(_json_safe(report), indent=1, sort_keys=True) + "\n")
        _install(staging, out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    wall = time.perf_counter() - t_start
    summary = (f"wrote {out / ROOT_LAYER} (one dome: the scene needs no spatial model at tolerance "
               f"{settings.analysis_tolerance:g}, measured spatial error "
               f"{decisions['analysis']['errors']['spatial']:.4f}; {wall:.1f} s)")
    log.info("spatial: %s", summary)
    return SpatialResult(out, out / ROOT_LAYER, SceneGeometry((), stats={"model": "one dome"}), (), {}, {},
                         _json_safe(report), report["timings"], wall, summary)


def _has_prim(layer: Path, path: str) -> bool:
    from pxr import Sdf

    lay = Sdf.Layer.FindOrOpen(str(layer))
    return bool(lay and lay.GetPrimAtPath(path))


def _write_lights(staging: Path, lights: Sequence[LightRect], rep: Reprojection, prov, capture: Capture,
                  settings: SpatialSettings, write_lights_layer, LightPrimSpec, lights_dir: str,
                  lights_layer: str) -> None:
    """A lights layer for lights that changed: radiance textures for rect lights."""
    from ..capture.frames import read_image, write_exr
    from .focal_stage import light_texture_encoding

    d = staging / lights_dir
    d.mkdir(exist_ok=True)
    specs = []
    for i, (light, st) in enumerate(zip(lights, rep.light_stats), start=1):
        rad = light.radiance
        if rad is None:  # a light added with default radiometry: the samples that hit it tell
            rad = np.asarray(st["measured_radiance"], dtype=np.float32)
            if st["samples"] == 0:
                log.warning("light %s: no radiance sample hits it and it has no radiance; written dark", light.name)
        rad = np.maximum(np.asarray(rad, dtype=np.float32), 0.0)
        custom = {"source": light.source, "measured_radiance": st["measured_radiance"], "samples": st["samples"],
                  "seated_shift_m": light.stats.get("seated_shift_m", 0.0)}
        x = light.stats.get("extracted")
        extra = {}
        if x is not None:
            extra = {"seed": x.seed, "threshold": x.threshold, "eigenvalues": x.eigenvalues,
                     "energy_share": x.energy_share, "fit_residual": x.fit_residual}
        if light.shape == "rect":
            name = f"Light_{i}.exr"
            if light.stats.get("texture_file") and (d / light.stats["texture_file"]).is_file():
                name = light.stats["texture_file"]   # the focal stage's, already encoded
                scale = light.stats.get("texture_scale")
            else:
                if light.stats.get("texture_source"):   # the edited stage's texture, times its prim's scale
                    pixels = read_image(light.stats["texture_source"]) * np.asarray(
                        light.stats.get("texture_source_scale", (1.0, 1.0, 1.0)), dtype=np.float32)
                else:
                    pixels = np.broadcast_to(rad, (4, 4, 3)).astype(np.float32)
                pixels, scale = light_texture_encoding(np.maximum(pixels, 0.0), settings.light_encoding)
                write_exr(d / name, pixels, attributes={"DateTime": ""})
            specs.append(LightPrimSpec(shape="rect", world_from_light=light.world_from_light, width=light.width,
                                       height=light.height, texture=f"./{lights_dir}/{name}", radiance=rad,
                                       sample_count=int(st["samples"]), custom=custom, texture_scale=scale,
                                       **extra))
        else:
            specs.append(LightPrimSpec(shape=light.shape, world_from_light=light.world_from_light,
                                       radius=light.radius, radiance=rad, sample_count=int(st["samples"]),
                                       custom=custom, **extra))
    write_lights_layer(staging / lights_layer, specs, prov, up_axis=capture.up_axis,
                       meters_per_unit=capture.meters_per_unit, color_space=settings.working_space)
