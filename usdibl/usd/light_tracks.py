"""Time samples of the extracted lights' intensity and colour: the tracks layer (issue 15 part 2).

A separate layer of ``over`` s on the light prims of an existing spatial lights layer (the
caller sublayers it above that layer, e.g. ``OUT/tracks.usda``): for each light whose track
varies, ``inputs:intensity`` = the lights layer's intensity x scale and ``inputs:color`` = its
color x colour ratio, one sample per frame. With ``held`` (the default, as the temporal dome)
each value is held until the next frame: a second sample of the same value sits
:data:`usdibl.usd.lux.HOLD_FRACTION` of a frame before the next (:func:`usdibl.usd.lux.held_times`),
so a light switched off at frame f is off for the whole of f and not half-on in between.
Lights that do not vary get no samples (the scene requires none). Every light prim the layer
touches carries ``customData["usdibl:lightTrack"]`` (varies, change, hidden frames, flags).
"""
from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from pxr import Gf, Sdf, Usd, UsdLux

from ..errors import StageError
from ..io.staging import atomic_output
from .lux import held_times
from .stage import Provenance, file_digest, new_stage, save_stage

__all__ = ["light_prim_paths", "light_base_radiometry", "write_light_tracks_layer", "track_lights", "TRACK_KEY",
           "TRACKS_LAYER", "SPATIOTEMPORAL_LAYER", "DEFAULT_UNWARP_WIDTH"]

#: customData key of the per-light tracking facts.
TRACK_KEY = "usdibl:lightTrack"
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
    prim.SetCustomDataByKey(TRACK_KEY, {"varies": bool(track.varies), "maxChange": float(track.max_change),
                                        "flags": ", ".join(track.flags), "hiddenFrames": str(hidden),
                                        "source": "usdibl.spatial.light_tracking"})
    if not track.varies:
        return
    api = UsdLux.LightAPI(prim)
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
                             meters_per_unit: float = 1.0) -> Path:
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
    for tr, p in zip(tracks, prim_paths):
        _author_track(stage, p, tr, light_base_radiometry(lights_layer, p), times, held)
    return save_stage(stage, path)


# --------------------------------------------------------------------------------------------
# the library entry: a spatial output + a temporal capture -> OUT/tracks.usda


class _Frames:
    """Lazy lat-long frames of a temporal capture (read once each, in order)."""

    def __init__(self, capture: Any, width: int | None) -> None:
        self.capture, self.width = capture, width

    def __len__(self) -> int:
        return len(self.capture.probe.images)

    def __getitem__(self, i: int) -> np.ndarray:
        from ..capture.frames import load_probe_frame
        from ..probe.views import unwarp_frame

        if self.capture.probe.projection == "latlong" and self.width is None:
            return load_probe_frame(self.capture, i, digest="none")[0]
        return unwarp_frame(self.capture, i, int(self.width or DEFAULT_UNWARP_WIDTH)).image


#: Lat-long width a mirror-ball video is unwarped to for tracking (a lat-long video is read at
#: its own size). Coarse on purpose: a pixel must lie wholly inside the light, and the unwarp
#: smears the ball's rim over several lat-long pixels at finer widths. On one moving video of
#: lit_room_video (12 frames, 192 px ball, no noise) the worst intensity error was 2.2 % at 96,
#: 0.8 % at 128, 2.7 % at 180 and 3.3 % at 256 (the key light, seen near the ball's rim): not a
#: tuned value, a first one; a family of ball sizes and paths should decide it.
DEFAULT_UNWARP_WIDTH = 128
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


def track_lights(spatial_out: str | os.PathLike, temporal_capture: str | os.PathLike, *,
                 width: int | None = None, occluded: Any = None, tolerance: float | None = None,
                 held: bool = True) -> tuple[Any, Path]:
    """Track the lights of a spatial output through a temporal capture of the same set.

    Writes ``spatial_out/tracks.usda`` (overs with the time samples, see
    :func:`write_light_tracks_layer`) and ``spatial_out/spatiotemporal.usda`` (sublayers
    ``tracks.usda`` over ``spatial.usda``: the joined model), both atomically; returns the
    :class:`usdibl.spatial.light_tracking.TrackingResult` and the entry layer's path. The
    reconstructed geometry (``spatial_out/geometry.usdc``, when present and ``occluded`` is not
    given) hides the lights from the frames it stands in front of
    (:func:`usdibl.spatial.light_tracking.mesh_occluder`).

    Raises
    ------
    CaptureError
        The temporal capture cannot be read, or no light of the spatial output is seen in any
        frame (another world frame or units?).
    StageError
        ``spatial_out`` holds no lights layer.
    """
    from ..capture.manifest import load_capture
    from ..errors import CaptureError
    from ..spatial.light_tracking import FRAME_MISMATCH_SCALE, VARY_TOLERANCE, mesh_occluder, track_lights_in_frames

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
    result = track_lights_in_frames(lights, _Frames(capture, width), poses, frames,
                                    occluded=occluded, tolerance=VARY_TOLERANCE if tolerance is None else tolerance)
    if lights and all("never-visible" in t.flags or float(np.max(t.scale)) < FRAME_MISMATCH_SCALE
                      for t in result.tracks):
        raise CaptureError(f"{capture.path}: none of the {len(lights)} lights of {layer} is seen bright in any "
                           f"frame (every track under {FRAME_MISMATCH_SCALE:g} of its static radiance or never "
                           "visible): is the temporal capture in the spatial capture's world frame and units?")
    prov = Provenance(command="usdibl.usd.light_tracks.track_lights",
                      parameters={"temporal_capture": str(capture.path), "width": width, "held": held},
                      inputs={str(capture.path): file_digest(capture.path), str(layer): file_digest(layer)},
                      decisions=result.as_dict())
    write_light_tracks_layer(out / TRACKS_LAYER, layer, result.tracks, prims, [float(f) for f in frames], prov,
                             held=held, fps=capture.fps, up_axis=capture.up_axis, meters_per_unit=mpu)
    return result, _write_entry(out, prov, capture, frames, mpu)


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
