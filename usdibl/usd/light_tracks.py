"""Time samples of the extracted lights' intensity and colour: the tracks layer (issue 15 part 2).

A separate layer of ``over`` s on the light prims of an existing spatial lights layer (the
caller sublayers it above that layer, e.g. ``OUT/tracks.usda``): for each light whose track
varies, ``inputs:intensity`` = the lights layer's intensity x scale and ``inputs:color`` = its
color x colour ratio, one sample per frame. With ``held`` (the default, as the temporal dome)
each value is held until the next frame: a second sample of the same value sits
:data:`usdibl.usd.lux.HOLD_FRACTION` of a frame before the next (:func:`usdibl.usd.lux.held_times`),
so a light switched off at frame f is off for the whole of f and not half-on in between.
Lights that do not vary get no samples (the scene requires none); one steady at another level
than the static model's over the whole take (``steady_offset``) gets that one value as its
default. Every light prim the layer
touches carries ``customData["usdibl:lightTrack"]`` (varies, change, hidden frames, flags).

The far field over the take (:mod:`usdibl.spatial.farfield_tracking`): an over on the spatial
stage's far-field dome with ``customData["usdibl:farFieldTrack"]`` and, where it varies,
``inputs:texture:file`` sampled at each held segment's first frame
(``textures/farfield.<frame>.exr``, float32). Flags (``UsdIblUnsureAPI``): a light never seen
in the take (``never_seen_in_take``), and ``/World/Geometry`` when lights vary over emissive
surfaces (:data:`EMISSIVE_UNDER_CHANGE`). See docs/tracking.md.
"""
from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux

from ..errors import StageError
from ..io.staging import atomic_output
from .lux import held_times
from .stage import Provenance, file_digest, new_stage, save_stage

__all__ = ["light_prim_paths", "light_base_radiometry", "write_light_tracks_layer", "track_lights", "TRACK_KEY",
           "TRACKS_LAYER", "SPATIOTEMPORAL_LAYER", "DEFAULT_UNWARP_WIDTH", "FAR_FIELD_TRACK_KEY", "read_far_field",
           "author_far_field_track", "EMISSIVE_UNDER_CHANGE", "read_tracks", "measure_tracks"]

#: customData key of the per-light tracking facts.
TRACK_KEY = "usdibl:lightTrack"
#: customData key (a JSON string) of the far field's tracking facts on the far-field dome.
FAR_FIELD_TRACK_KEY = "usdibl:farFieldTrack"
#: The UsdIblUnsureAPI token on ``/World/Geometry`` when lights vary over emissive surfaces.
EMISSIVE_UNDER_CHANGE = "emission_kept_under_changing_lights"
#: The spatial stage's far-field layer and dome prim (usdibl.usd.spatial_layer.FAR_FIELD_PATH).
FARFIELD_LAYER = "farfield.usda"
FAR_FIELD_PRIM = "/World/Lighting/FarField"
#: Where the far field's per-segment textures go (the spatial stage's texture folder).
TEXTURES_DIR = "textures"
#: Key of the steady far field's one texture among the far-field textures (frame numbers else).
STEADY_TEXTURE = "steady"
_LIGHT_TYPES = ("RectLight", "DiskLight", "SphereLight")


def _open(path: str | os.PathLike) -> Usd.Stage:
    stage = Usd.Stage.Open(os.fspath(path))
    if stage is None:
        raise StageError(f"{path}: USD could not open the lights layer")
    return stage


def light_prim_paths(lights_layer: str | os.PathLike) -> list[str]:
    """The area-light prim paths of a lights layer, in its order (``Light_1``, ``Light_2``, ...)."""
    stage = _open(lights_layer)
    return [str(p.GetPath()) for p in stage.Traverse() if p.GetTypeName() in _LIGHT_TYPES]


def light_base_radiometry(lights_layer: str | os.PathLike, prim_path: str) -> tuple[float, np.ndarray]:
    """(intensity, color (3,)) authored on a light prim at the default time."""
    stage = _open(lights_layer)
    prim = stage.GetPrimAtPath(prim_path)
    if not prim or prim.GetTypeName() not in _LIGHT_TYPES:
        raise StageError(f"{lights_layer}: no area light at {prim_path}")
    api = UsdLux.LightAPI(prim)
    i = api.GetIntensityAttr().Get()
    c = api.GetColorAttr().Get()
    return float(1.0 if i is None else i), np.asarray((1.0, 1.0, 1.0) if c is None else c, np.float64)


def _author_track(stage: Usd.Stage, prim_path: str, track: Any, base: tuple[float, np.ndarray],
                  times: Sequence[float], held: bool) -> None:
    prim = stage.OverridePrim(prim_path)
    hidden = [float(times[i]) for i in np.flatnonzero(~np.asarray(track.measured, bool))]
    offset = bool(getattr(track, "steady_offset", False))
    prim.SetCustomDataByKey(TRACK_KEY, {"varies": bool(track.varies), "maxChange": float(track.max_change),
                                        "flags": ", ".join(track.flags), "hiddenFrames": str(hidden),
                                        "steadyOffset": offset, "source": "usdibl.spatial.light_tracking"})
    api = UsdLux.LightAPI(prim)
    if not track.varies:
        if offset:  # steady over the take at another level than the static model: one value
            api.CreateIntensityAttr().Set(float(base[0] * track.steady_scale))
            api.CreateColorAttr().Set(Gf.Vec3f(*(float(x) for x in base[1] * np.asarray(track.steady_colour))))
        return
    ia, ca = api.CreateIntensityAttr(), api.CreateColorAttr()
    scale = np.asarray(track.scale, np.float64)
    colour = np.asarray(track.colour, np.float64)
    pairs = held_times(times) if held else [(float(t), i) for i, t in enumerate(times)]
    for t, i in pairs:
        ia.Set(float(base[0] * scale[i]), Usd.TimeCode(t))
        ca.Set(Gf.Vec3f(*(float(x) for x in base[1] * colour[i])), Usd.TimeCode(t))


def write_light_tracks_layer(path: str | os.PathLike, lights_layer: str | os.PathLike, tracks: Sequence[Any],
                             prim_paths: Sequence[str], times: Sequence[float], provenance: Provenance, *,
                             held: bool = True, fps: float | None = None, up_axis: str = "Y",
                             meters_per_unit: float = 1.0, far_field: Any = None,
                             far_field_textures: Mapping[int, str] | None = None,
                             surfaces: str | None = None) -> Path:
    """Write the tracks layer atomically; returns its path.

    Parameters
    ----------
    path : path-like
        Target ``.usda``.
    lights_layer : path-like
        The spatial lights layer whose prims the overs address (their intensity and color are
        the base the scales multiply).
    tracks : sequence
        Per light, in the order of ``prim_paths``: objects with ``scale`` (F,), ``colour``
        (F, 3), ``measured`` (F,), ``varies``, ``max_change`` and ``flags``
        (:class:`usdibl.spatial.light_tracking.LightTrack`).
    prim_paths : sequence of str
        The light prim of each track.
    times : sequence of float
        Time code of each frame (ascending).
    provenance : Provenance
    held : bool
        Hold each frame's value until the next (see the module notes); False: one sample per
        frame, linearly interpolated by USD.
    fps : float, optional
        timeCodesPerSecond of the layer.
    far_field : FarFieldTrack, optional
        The far field over the take (:func:`author_far_field_track`), with ``far_field_textures``
        (frame -> anchored texture path of each held segment's first frame).
    surfaces : {"emissive", "reflectance", "both"}, optional
        The spatial stage's surfaces: with emissive ones (or both) and a light that varies,
        ``/World/Geometry`` is flagged (:data:`EMISSIVE_UNDER_CHANGE`). A light never seen in the
        take is flagged ``never_seen_in_take`` on its prim.

    Raises
    ------
    StageError
        Counts disagree, or a prim is not an area light of ``lights_layer``.
    """
    times = [float(t) for t in times]
    if len(tracks) != len(prim_paths):
        raise StageError(f"{path}: {len(tracks)} light tracks for {len(prim_paths)} light prims")
    if any(b <= a for a, b in zip(times, times[1:])):
        raise StageError(f"{path}: frame time codes must ascend")
    for tr in tracks:
        if len(tr.scale) != len(times):
            raise StageError(f"{path}: a track of {len(tr.scale)} frames for {len(times)} time codes")
    stage = new_stage(default_prim="World", provenance=provenance, up_axis=up_axis, meters_per_unit=meters_per_unit,
                      time_codes_per_second=fps, start_time_code=times[0] if times else None,
                      end_time_code=times[-1] if times else None)
    from .unsure import author_unsure

    for tr, p in zip(tracks, prim_paths):
        _author_track(stage, p, tr, light_base_radiometry(lights_layer, p), times, held)
        if "never-visible" in tr.flags:
            author_unsure(stage.GetPrimAtPath(p), ["never_seen_in_take"],
                          ["no frame of the take sees this light (hidden, out of view, or not where the spatial "
                           "stage put it): it keeps its static intensity and colour"])
    if far_field is not None:
        author_far_field_track(stage, far_field, far_field_textures or {})
    if surfaces is not None:
        author_emissive_warning(stage, [p.rsplit("/", 1)[-1] for tr, p in zip(tracks, prim_paths) if tr.varies],
                                surfaces)
    return save_stage(stage, path)


# --------------------------------------------------------------------------------------------
# the library entry: a spatial output + a temporal capture -> OUT/tracks.usda


class _Frames:
    """Lazy lat-long frames of a temporal capture (read once each, in order)."""

    def __init__(self, capture: Any, width: int | None) -> None:
        self.capture, self.width = capture, width
        self.cache: dict[int, np.ndarray] = {}
        self.cached_bytes = 0

    def __len__(self) -> int:
        return len(self.capture.probe.images)

    def __getitem__(self, i: int) -> np.ndarray:
        from ..capture.frames import load_probe_frame
        from ..probe.views import unwarp_frame

        if i in self.cache:
            return self.cache[i]
        if self.capture.probe.projection == "latlong" and self.width is None:
            img = load_probe_frame(self.capture, i, digest="none")[0]
        else:
            img = unwarp_frame(self.capture, i, int(self.width or DEFAULT_UNWARP_WIDTH)).image
        if self.cached_bytes + img.nbytes <= FRAME_CACHE_BYTES:  # the far field reads them again
            self.cache[i] = img
            self.cached_bytes += img.nbytes
        return img


#: Lat-long width a mirror-ball video is unwarped to for tracking (a lat-long video is read at
#: its own size). Coarse on purpose: a pixel must lie wholly inside the light, and the unwarp
#: smears the ball's rim over several lat-long pixels at finer widths. On one moving video of
#: lit_room_video (12 frames, 192 px ball, no noise) the worst intensity error was 2.2 % at 96,
#: 0.8 % at 128, 2.7 % at 180 and 3.3 % at 256 (the key light, seen near the ball's rim): not a
#: tuned value, a first one; a family of ball sizes and paths should decide it.
DEFAULT_UNWARP_WIDTH = 128
#: Frames kept in memory between the lights' pass and the far field's (bytes): 256 MiB holds
#: 1300 frames of a 128 x 64 float32 take; beyond it the far field reads them again.
FRAME_CACHE_BYTES = 256 << 20
#: The joined model's entry layer: the tracks over the spatial stage.
SPATIOTEMPORAL_LAYER = "spatiotemporal.usda"
TRACKS_LAYER = "tracks.usda"
#: The spatial stage's reconstructed geometry (the tracking's occluders when present).
GEOMETRY_LAYER = "geometry.usdc"


def _mesh_triangles(layer: Path) -> np.ndarray:
    """(T, 3, 3) world triangles of every mesh of a geometry layer (polygons as fans)."""
    from .read import read_meshes

    out = []
    for rec in read_meshes(layer):
        pts = np.asarray(rec["points"], np.float64)
        idx = np.asarray(rec["indices"], np.int64)
        counts = np.asarray(rec["counts"], np.int64)
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        fan = [(idx[s], idx[s + i], idx[s + i + 1]) for s, c in zip(starts, counts) for i in range(1, c - 1)]
        if fan:
            out.append(pts[np.asarray(fan, np.int64)])
    return np.concatenate(out) if out else np.zeros((0, 3, 3))


def _tracked_lights(lights_layer: Path) -> tuple[list[Any], list[str]]:
    """AreaLights (their textures loaded and scaled to radiance) and prim paths of a lights layer."""
    from ..capture.frames import read_image
    from ..spatial.light import light_from_record
    from .read import read_lights

    lights, prims = [], []
    for rec in read_lights(lights_layer):
        light = light_from_record(rec)
        src = light.stats.get("texture_source")
        if src:
            tex = read_image(src)[..., :3].astype(np.float64) * np.asarray(light.stats["texture_source_scale"])
            light = replace(light, texture=tex.astype(np.float32))
        lights.append(light)
        prims.append(rec["prim"])
    return lights, prims


def measure_tracks(spatial_out: str | os.PathLike, temporal_capture: str | os.PathLike, *,
                   width: int | None = None, occluded: Any = None, tolerance: float | None = None,
                   far_field: bool = True) -> dict:
    """Measure the lights' and the far field's tracks of a spatial output through a take, and
    write nothing (``usdibl analyze TAKE --spatial OUT``; :func:`track_lights` writes them).

    Returns ``result`` (:class:`usdibl.spatial.light_tracking.TrackingResult`, its ``far_field``
    set), ``capture``, ``layer`` (the lights layer), ``prims`` (each track's light prim),
    ``frames`` and ``mpu`` (the lights layer's metersPerUnit). Raises as :func:`track_lights`.
    """
    from ..capture.manifest import load_capture
    from ..spatial.light_tracking import VARY_TOLERANCE, mesh_occluder, track_lights_in_frames

    out = Path(spatial_out)
    layer = out / "lights.usda"
    if not layer.is_file():
        raise StageError(f"{out}: no lights.usda (run usdibl spatial first)")
    capture = load_capture(temporal_capture)
    lights, prims = _tracked_lights(layer)
    if occluded is None and (out / GEOMETRY_LAYER).is_file():
        occluded = mesh_occluder(_mesh_triangles(out / GEOMETRY_LAYER))
    frames = list(capture.probe.frames)
    poses, mpu = _poses_in_layer_units(capture, layer, frames)
    tol = VARY_TOLERANCE if tolerance is None else tolerance
    images = _Frames(capture, width)
    result = track_lights_in_frames(lights, images, poses, frames, occluded=occluded, tolerance=tol)
    _check_world_frame(result, lights, capture.path, layer)
    ff = _track_far_field(out, images, poses, frames, occluded, tol) if far_field else None
    result = replace(result, far_field=ff)
    _warn(result)
    return {"result": result, "capture": capture, "layer": layer, "prims": prims, "frames": frames, "mpu": mpu}


def track_lights(spatial_out: str | os.PathLike, temporal_capture: str | os.PathLike, *,
                 width: int | None = None, occluded: Any = None, tolerance: float | None = None,
                 held: bool = True, surfaces: str | None = None, far_field: bool = True) -> tuple[Any, Path]:
    """Track the lights (and the far field) of a spatial output through a temporal capture of the
    same set.

    Writes ``spatial_out/tracks.usda`` (overs with the time samples, see
    :func:`write_light_tracks_layer`), the far field's per-segment textures
    (``spatial_out/textures/farfield.<frame>.exr``, only where it varies) and
    ``spatial_out/spatiotemporal.usda`` (sublayers ``tracks.usda`` over ``spatial.usda``: the
    joined model), each atomically; returns the
    :class:`usdibl.spatial.light_tracking.TrackingResult` (its ``far_field``: the
    :class:`usdibl.spatial.farfield_tracking.FarFieldTrack`, or None without a far field seen
    through openings) and the entry layer's path. The reconstructed geometry
    (``spatial_out/geometry.usdc``, when present and ``occluded`` is not given) hides the lights
    and the openings from the frames it stands in front of
    (:func:`usdibl.spatial.light_tracking.mesh_occluder`). ``surfaces``: the spatial stage's
    (flags emissive surfaces under lights that vary).

    Raises
    ------
    CaptureError
        The temporal capture cannot be read, or no light of the spatial output is seen in any
        frame (another world frame or units?).
    StageError
        ``spatial_out`` holds no lights layer.
    """
    out = Path(spatial_out)
    m = measure_tracks(out, temporal_capture, width=width, occluded=occluded, tolerance=tolerance,
                       far_field=far_field)
    result, capture, layer, prims, frames, mpu = m["result"], m["capture"], m["layer"], m["prims"], m["frames"], m["mpu"]
    ff = result.far_field
    ff_textures = _write_far_field_textures(out, ff)
    prov = Provenance(command="usdibl.usd.light_tracks.track_lights",
                      parameters={"temporal_capture": str(capture.path), "width": width, "held": held,
                                  "surfaces": surfaces},
                      inputs={str(capture.path): file_digest(capture.path), str(layer): file_digest(layer)},
                      decisions=result.as_dict())
    write_light_tracks_layer(out / TRACKS_LAYER, layer, result.tracks, prims, [float(f) for f in frames], prov,
                             held=held, fps=capture.fps, up_axis=capture.up_axis, meters_per_unit=mpu,
                             far_field=ff, far_field_textures=ff_textures, surfaces=surfaces)
    return result, _write_entry(out, prov, capture, frames, mpu)


def _check_world_frame(result: Any, lights: Sequence[Any], capture_path: Any, layer: Path) -> None:
    """Refuse a take in which every light projects where the probe sees nothing bright."""
    from ..errors import CaptureError
    from ..spatial.light_tracking import FRAME_MISMATCH_SCALE

    if lights and all("never-visible" in t.flags or float(np.max(t.scale)) < FRAME_MISMATCH_SCALE
                      for t in result.tracks):
        raise CaptureError(f"{capture_path}: none of the {len(lights)} lights of {layer} is seen bright in any "
                           f"frame (every track under {FRAME_MISMATCH_SCALE:g} of its static radiance or never "
                           "visible): is the temporal capture in the spatial capture's world frame and units?")


def _warn(result: Any) -> None:
    """Log the bad input the tracks carry: lights never seen, frames that see no light, a far
    field never seen."""
    import logging

    log = logging.getLogger(__name__)
    never = [t.name for t in result.tracks if "never-visible" in t.flags]
    if never:
        log.warning("lights never seen in the take (no time samples, static values kept, flagged "
                    "never_seen_in_take): %s", ", ".join(never))
    if result.frames_without_light:
        log.warning("%d frame(s) of the take see no light (every light hidden or out of view; their values are "
                    "interpolated): %s", len(result.frames_without_light), result.frames_without_light)
    ff = result.far_field
    if ff is not None and ff.flags:
        log.warning("far field: %s (frames %s)", ", ".join(ff.flags), ff.unseen_frames)


def _poses_in_layer_units(capture: Any, layer: Path, frames: Sequence[int]) -> tuple[np.ndarray, float]:
    """The take's world_from_probe in the lights layer's units, and that metersPerUnit; a take in
    another up axis is refused (the manifests must share one world frame)."""
    from pxr import UsdGeom

    from ..errors import CaptureError

    stage = _open(layer)
    up = str(UsdGeom.GetStageUpAxis(stage))
    if up != capture.up_axis:
        raise CaptureError(f"{capture.path}: up_axis {capture.up_axis} but {layer} is {up}-up: the temporal capture "
                           "must be in the spatial capture's world frame")
    mpu = float(UsdGeom.GetStageMetersPerUnit(stage))
    poses = np.array(capture.probe.world_from_probe(frames), dtype=np.float64)
    poses[:, :3, 3] *= float(capture.meters_per_unit) / mpu
    return poses, mpu


def _write_entry(out: Path, prov: Provenance, capture: Any, frames: Sequence[int], mpu: float) -> Path:
    stage = new_stage(default_prim="World", provenance=prov, up_axis=capture.up_axis,
                      meters_per_unit=mpu, time_codes_per_second=capture.fps,
                      start_time_code=float(frames[0]), end_time_code=float(frames[-1]))
    # the sublayers go on a detached copy of the root layer: no recomposition of the in-memory stage
    layer = Sdf.Layer.CreateAnonymous(".usda")
    layer.TransferContent(stage.GetRootLayer())
    layer.subLayerPaths = [f"./{TRACKS_LAYER}", "./spatial.usda"]
    path = out / SPATIOTEMPORAL_LAYER
    with atomic_output(path) as tmp:
        if not layer.Export(str(tmp)):
            raise StageError(f"{path}: USD could not write the layer")
    return path


# --------------------------------------------------------------------------------------------
# the far field over the take


def read_far_field(spatial_out: str | os.PathLike) -> tuple[np.ndarray, np.ndarray, list[dict], np.ndarray] | None:
    """(static dome (H, W, 3), mask (H, W) bool, openings, observed (H, W) bool) of a spatial
    output's far field, or None when it has no far-field layer or no opening (nothing is seen
    through which).

    The mask and observed are the confidence texture's ``mask`` and ``observed`` channels (the
    static stage's: directions that can leave the room; texels a capture position saw, the rest
    filled), or the dome's non-zero texels and everything without one; the openings are the
    layer's PortalLights (``corners`` (4, 3) world, ``normal_out`` their local +Z).
    """
    from ..capture.frames import read_image
    from .read import _matrix

    layer = Path(spatial_out) / FARFIELD_LAYER
    if not layer.is_file():
        return None
    stage = _open(layer)
    dome = stage.GetPrimAtPath(FAR_FIELD_PRIM)
    tex = dome.GetAttribute("inputs:texture:file").Get() if dome else None
    if tex is None or not tex.resolvedPath:
        raise StageError(f"{layer}: the far-field dome has no texture that resolves")
    static = read_image(tex.resolvedPath)[..., :3]
    conf = dome.GetAttribute("usdibl:farField:confidenceFile").Get()
    if conf is not None and conf.resolvedPath:
        c = read_image(conf.resolvedPath, layout="stored")  # count, mask, observed
        mask, observed = c[..., 1] > 0.5, c[..., 2] > 0.5
    else:
        mask = (static @ np.array([0.2126, 0.7152, 0.0722])) > 0
        observed = np.ones_like(mask)
    cache = UsdGeom.XformCache(Usd.TimeCode.Default())
    openings = []
    for prim in stage.Traverse():
        if not prim.IsA(UsdLux.PortalLight):
            continue
        m = _matrix(cache.GetLocalToWorldTransform(prim))
        pl = UsdLux.PortalLight(prim)
        hw, hh = 0.5 * float(pl.GetWidthAttr().Get() or 1.0), 0.5 * float(pl.GetHeightAttr().Get() or 1.0)
        c, x, y = m[:3, 3], m[:3, 0] / np.linalg.norm(m[:3, 0]), m[:3, 1] / np.linalg.norm(m[:3, 1])
        corners = np.array([c - hw * x - hh * y, c + hw * x - hh * y, c + hw * x + hh * y, c - hw * x + hh * y])
        openings.append({"corners": corners, "normal_out": m[:3, 2] / np.linalg.norm(m[:3, 2])})
    return (static, mask, openings, observed) if openings else None


def author_far_field_track(stage: Usd.Stage, track: Any, textures: Mapping[Any, str]) -> None:
    """An over on the far-field dome: its tracking facts (customData, JSON) and, where it
    varies, ``inputs:texture:file`` sampled at each held segment's first frame (an asset is
    held by USD until the next sample: one texture per segment, as the temporal dome); a steady
    far field at another level (``textures[STEADY_TEXTURE]``) gets that one texture as its
    default value."""
    import json

    prim = stage.OverridePrim(FAR_FIELD_PRIM)
    prim.SetCustomDataByKey(FAR_FIELD_TRACK_KEY, json.dumps({**track.as_dict(),
                                                             "source": "usdibl.spatial.farfield_tracking"}))
    if "never-seen" in track.flags:
        from .unsure import author_unsure

        author_unsure(prim, ["far_field_unseen_in_take"],
                      ["no frame of the take sees the far field through an opening (hidden, or the probe never faces "
                       "one): it keeps the static capture's dome"])
    attr = prim.CreateAttribute("inputs:texture:file", Sdf.ValueTypeNames.Asset)
    if not track.varies:
        if STEADY_TEXTURE in textures:  # steady at another level than the static dome: one texture
            attr.Set(Sdf.AssetPath(textures[STEADY_TEXTURE]))
        return
    for frame, path in sorted(textures.items()):
        attr.Set(Sdf.AssetPath(path), Usd.TimeCode(float(frame)))


def _track_far_field(out: Path, images: Any, poses: np.ndarray, frames: Sequence[int], occluded: Any,
                     tolerance: float) -> Any:
    """The far field's track, or None without a far field or openings."""
    from ..spatial.farfield_tracking import track_far_field

    far = read_far_field(out)
    if far is None:
        return None
    static, mask, openings, observed = far
    return track_far_field(static, mask, openings, images, poses, frames, occluded=occluded, tolerance=tolerance,
                           observed=observed)


def _write_far_field_textures(out: Path, track: Any) -> dict:
    """The dome of each held segment's first frame as float32 EXRs under ``out/textures``
    (frame -> anchored path); none where the far field does not vary, but the steady dome
    (``farfield.take.exr``, key :data:`STEADY_TEXTURE`) where it sits at another level."""
    from ..spatial.reprojection.texture_files import write_surface_texture

    textures: dict = {}
    for frame, dome in ({} if track is None else track.domes).items():
        name = f"{TEXTURES_DIR}/farfield.{int(frame):04d}.exr"
        write_surface_texture(out / name, dome)
        textures[int(frame)] = f"./{name}"
    if track is not None and track.steady_dome is not None:
        name = f"{TEXTURES_DIR}/farfield.take.exr"
        write_surface_texture(out / name, track.steady_dome)
        textures[STEADY_TEXTURE] = f"./{name}"
    return textures


def author_emissive_warning(stage: Usd.Stage, varying: Sequence[str], surfaces: str) -> None:
    """``UsdIblUnsureAPI`` (:data:`EMISSIVE_UNDER_CHANGE`) on ``/World/Geometry`` when lights vary
    and the set's surfaces are (or default to) the captured emission."""
    from .unsure import author_unsure

    if not varying or surfaces not in ("emissive", "both"):
        return
    which = "its emissive variant (the default selection) keeps" if surfaces == "both" else "its materials keep"
    author_unsure(stage.OverridePrim("/World/Geometry"), [EMISSIVE_UNDER_CHANGE],
                  [f"lights {', '.join(varying)} vary over the take, but {which} the walls' captured radiance: "
                   "the lights follow their tracks, the light they cast on the walls does not (use the reflectance "
                   "surfaces)"])


def read_tracks(spatial_out: str | os.PathLike) -> dict:
    """What a joined output's ``tracks.usda`` says: per light (prim name) its tracking facts and
    intensity range over the take, the far field's facts, and the unsure flags it authors.

    Raises
    ------
    StageError
        No ``tracks.usda`` (run ``usdibl spatial --temporal TAKE`` first).
    """
    import json

    path = Path(spatial_out) / TRACKS_LAYER
    if not path.is_file():
        raise StageError(f"{spatial_out}: no {TRACKS_LAYER} (run usdibl spatial CAPTURE --temporal TAKE first)")
    stage = _open(path)
    prov = dict(stage.GetRootLayer().customLayerData.get("usdibl", {}))
    decisions = prov.get("decisions", {})
    lights = dict(decisions.get("lights", {}))
    out: dict = {"layer": str(path), "frames": list(decisions.get("frames", [])), "lights": {}, "far_field": None,
                 "frames_without_light": list(decisions.get("frames_without_light", []))}
    for prim in stage.TraverseAll():  # the layer holds overs only: every prim, defined or not
        data = prim.GetCustomDataByKey(TRACK_KEY)
        if data:
            rec = lights.get(prim.GetName(), {})
            out["lights"][str(prim.GetPath())] = {**{k: v for k, v in rec.items()}, "varies": bool(data["varies"]),
                                                  "flags": [f for f in str(data.get("flags", "")).split(", ") if f]}
        ff = prim.GetCustomDataByKey(FAR_FIELD_TRACK_KEY)
        if ff:
            out["far_field"] = json.loads(ff)
    from .unsure import UNSURE_ATTR, UNSURE_REASON_ATTR

    out["unsure"] = [{"prim": str(p.GetPath()), "flags": [str(t) for t in p.GetAttribute(UNSURE_ATTR).Get() or ()],
                      "reason": str(p.GetAttribute(UNSURE_REASON_ATTR).Get() or "")}
                     for p in stage.TraverseAll() if p.GetAttribute(UNSURE_ATTR).HasAuthoredValue()]
    return out
