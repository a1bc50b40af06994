"""Synthetic captures of the procedural room in the usdibl capture-manifest format (version 1).

Each capture function writes into ``out_dir``:

- ``capture.json``: the project's input contract (paths relative to its folder; 4x4 row-major
  matrices acting on column vectors; poses as a tracker would report them, i.e. with the
  requested tracking noise);
- the images (float32 OpenEXR, zip, written atomically), through the sensor model;
- ``truth.json``, ``truth.usda`` and ``textures/``: the room and the true poses
  (:mod:`usdibl_samples.truth`);
- with ``write_clean``, ``clean/<same path>``: the noise-free, unclipped images.

Everything is deterministic for a seed: the sensor noise of probe frame f draws from
``default_rng([seed, 1, f])``, the tracking noise of its pose from ``default_rng([seed, 2, f])``;
camera i uses streams 4 (image) and 3 (pose). Changing one knob never reshuffles another's noise.
"""
from __future__ import annotations

import json
import logging
import os
import time
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from usdibl.usd.stage import Provenance

from .imageio import write_exr
from .render import (Sensor, apply_sensor, look_at, perturb_pose, pose, render_latlong, render_mirrorball,
                     render_pinhole, rotation_y)
from .room import FarField, Room, default_room, move_box, set_light
from .truth import write_json, write_truth

__all__ = ["temporal", "spatial", "cameras", "room", "CAPTURES", "MANIFEST_VERSION", "frame_path",
           "temporal_poses", "spatial_positions", "camera_poses"]

log = logging.getLogger(__name__)

MANIFEST_VERSION = 1
PROBE_PATTERN = "probe/probe.####.exr"
_STREAM_SENSOR, _STREAM_TRACKING, _STREAM_CAMERA_TRACKING, _STREAM_CAMERA_SENSOR = 1, 2, 3, 4


def frame_path(pattern: str, frame: int) -> str:
    """Expand a ``####`` frame pattern (the run of #'s gives the zero-padded width)."""
    start = pattern.index("#")
    end = start
    while end < len(pattern) and pattern[end] == "#":
        end += 1
    return f"{pattern[:start]}{frame:0{end - start}d}{pattern[end:]}"


def _usd_safe(value: Any) -> Any:
    """Provenance values USD can store in customLayerData: lists and None become JSON text.

    (A Python list becomes a VtValue vector that USD cannot serialise.)
    """
    if isinstance(value, Mapping):
        return {str(k): _usd_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)) or value is None:
        return json.dumps(value)
    return value


def _rng(seed: int, stream: int, index: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), stream, int(index)])


def _m(m: NDArray) -> list[list[float]]:
    return (np.asarray(m, dtype=np.float64) + 0.0).tolist()


def _reflectance(r: float | Sequence[float]) -> list[float]:
    arr = np.broadcast_to(np.asarray(r, dtype=np.float64), (3,))
    if np.any(arr <= 0) or np.any(arr > 1):
        raise ValueError(f"mirror reflectance must be in (0, 1], got {r}")
    return [float(a) for a in arr]


def _room(texels_per_m: float, far_field: str | os.PathLike | FarField | None, occluder: bool = False,
          **kw: Any) -> Room:
    return default_room(texels_per_m=texels_per_m, far_field=far_field, occluder=occluder, **kw)


def _check_positions(rooms: Sequence[Room], positions: Sequence[NDArray], clearance: float, what: str) -> None:
    for i, (r, p) in enumerate(zip(rooms, positions)):
        if not r.contains(p, clearance)[0]:
            raise ValueError(f"{what} {i} at {np.round(p, 3).tolist()} is not inside the room clear of "
                             f"furniture by {clearance} m")


def _write_image(out: Path, rel: str, clean: NDArray, sensor: Sensor, rng: np.random.Generator,
                 write_clean: bool) -> None:
    img = clean if sensor.is_identity else apply_sensor(clean, sensor, rng)
    write_exr(out / rel, img)
    if write_clean:
        write_exr(out / "clean" / rel, clean)


def _base_manifest(name: str, fps: float) -> dict[str, Any]:
    return {
        "usdibl_capture": MANIFEST_VERSION,
        "name": name,
        "up_axis": "Y",
        "meters_per_unit": 1.0,
        "color_space": "lin_rec709_scene",
        "fps": float(fps),
    }


# --------------------------------------------------------------------------------------------
# probe capture common to temporal and spatial


def _probe_capture(out: Path, *, name: str, kind: str, rooms: Sequence[Room], poses: Sequence[NDArray],
                   first_frame: int, projection: str, res: int | None, supersample: int | None,
                   distance_over_radius: float | None, reflectance: float | Sequence[float], radius_m: float,
                   fps: float, sensor: Sensor | None, tracking_noise: Sequence[float], seed: int,
                   write_clean: bool, progress: bool, parameters: Mapping[str, Any],
                   camera_records: Sequence[Mapping[str, Any]] = (),
                   camera_images: Sequence[NDArray] = ()) -> Path:
    if projection not in ("mirrorball", "latlong"):
        raise ValueError(f"projection must be 'mirrorball' or 'latlong', got {projection!r}")
    sensor = sensor or Sensor()
    frames = [first_frame + i for i in range(len(poses))]
    refl = _reflectance(reflectance)
    clearance = radius_m if projection == "mirrorball" else 0.0
    _check_positions(rooms, [p[:3, 3] for p in poses], clearance, "probe position")
    if projection == "mirrorball":
        res = 256 if res is None else int(res)
        ss = 4 if supersample is None else int(supersample)
        centre = [0.5 * res, 0.5 * res]
        radius_px = 0.46875 * res  # 120 px at 256
    else:
        res = 512 if res is None else int(res)
        ss = 2 if supersample is None else int(supersample)
        if res % 2:
            raise ValueError(f"lat-long width must be even, got {res}")
    t0 = time.perf_counter()
    for frame, r, m in tqdm(list(zip(frames, rooms, poses)), desc=f"{name} probe", unit="frame",
                            disable=not progress):
        if projection == "mirrorball":
            clean = render_mirrorball(r, m, res, centre, radius_px, radius_m=radius_m,
                                      distance_over_radius=distance_over_radius, reflectance=refl,
                                      supersample=ss)
        else:
            clean = render_latlong(r, m, res, supersample=ss)
        _write_image(out, frame_path(PROBE_PATTERN, frame), clean, sensor, _rng(seed, _STREAM_SENSOR, frame),
                     write_clean)
    log.info("%s: %d probe frames in %.1f s", name, len(frames), time.perf_counter() - t0)

    pos_std, rot_std = (float(x) for x in tracking_noise)
    tracked = [perturb_pose(m, pos_std, rot_std, _rng(seed, _STREAM_TRACKING, f)) for f, m in zip(frames, poses)]
    probe: dict[str, Any] = {"projection": projection, "images": PROBE_PATTERN, "frames": [frames[0], frames[-1]]}
    if projection == "mirrorball":
        probe["mirrorball"] = {"center_px": centre, "radius_px": radius_px,
                               "distance_over_radius": distance_over_radius, "reflectance": refl,
                               "radius_m": float(radius_m)}
    probe["poses"] = [{"frame": f, "world_from_probe": _m(m)} for f, m in zip(frames, tracked)]
    manifest = _base_manifest(name, fps)
    manifest["probe"] = probe
    manifest["cameras"] = [_manifest_camera(c, m) for c, m in
                           zip(camera_records, _tracked_cameras(camera_records, tracking_noise, seed))]
    for c, img in zip(camera_records, camera_images):
        _write_image(out, c["image"], img, sensor, _rng(seed, _STREAM_CAMERA_SENSOR, int(c["index"])),
                     write_clean)

    extra = {
        "capture": {"kind": kind, "projection": projection, "res": res, "supersample": ss,
                    "frames": [frames[0], frames[-1]], **dict(parameters)},
        "sensor": sensor.as_dict(),
        "tracking_noise": {"position_std_m": pos_std, "rotation_std_deg": rot_std,
                           "model": "per world axis: t += N(0, pos^2); R = exp([w]x) R, w ~ N(0, rot^2)"},
        "manifest": "capture.json",
        "clean_images": "clean/" if write_clean else None,
    }
    if projection == "mirrorball":
        extra["capture"]["mirrorball"] = probe["mirrorball"]
    prov = Provenance(command=f"usdibl samples make {kind}",
                      parameters=_usd_safe({"seed": seed, **extra["capture"], "sensor": sensor.as_dict(),
                                            "tracking_noise": [pos_std, rot_std]}))
    write_truth(out, rooms[0], name=name, frames=frames, rooms=rooms,
                probe_poses=dict(zip(frames, poses)), cameras=[_truth_camera(c) for c in camera_records] or None,
                fps=fps, provenance=prov, extra=extra)
    return write_json(out / "capture.json", manifest)


# --------------------------------------------------------------------------------------------
# cameras common


def _tracked_cameras(records: Sequence[Mapping[str, Any]], tracking_noise: Sequence[float], seed: int):
    pos_std, rot_std = (float(x) for x in tracking_noise)
    return [perturb_pose(np.asarray(c["world_from_camera"]), pos_std, rot_std,
                         _rng(seed, _STREAM_CAMERA_TRACKING, int(c["index"]))) for c in records]


def _manifest_camera(c: Mapping[str, Any], tracked: NDArray) -> dict[str, Any]:
    return {"image": c["image"], "width": c["width"], "height": c["height"], "fx": c["fx"], "fy": c["fy"],
            "cx": c["cx"], "cy": c["cy"], "world_from_camera": _m(tracked)}


def _truth_camera(c: Mapping[str, Any]) -> dict[str, Any]:
    return {k: (_m(v) if k == "world_from_camera" else v) for k, v in c.items()}


def camera_poses(count: int = 16, centre: Sequence[float] = (0.0, 1.5, 0.0),
                 ring_radius: float = 1.0) -> list[NDArray[np.float64]]:
    """world_from_camera of ``count`` cameras on a ring, looking outward at walls and furniture.

    Camera i sits at angle a = 2 pi i / count on a ring of radius ``ring_radius`` around
    ``centre`` (height varying by +-0.2 m), and looks 17 degrees past the outward radial
    direction and 12-25 degrees down, so neighbours overlap and the floor and tables show.
    """
    c = np.asarray(centre, dtype=np.float64)
    out = []
    for i in range(count):
        a = 2 * np.pi * i / count
        eye = c + [ring_radius * np.cos(a), 0.2 * np.sin(3 * a), ring_radius * np.sin(a)]
        b = a + np.deg2rad(17.0)
        down = np.tan(np.deg2rad(12.0 + 13.0 * (i % 2)))
        out.append(look_at(eye, eye + [np.cos(b), -down, np.sin(b)]))
    return out


def _camera_records(scene: Room, poses: Sequence[NDArray], width: int, height: int, fx: float,
                    fy: float | None, cx: float | None, cy: float | None, supersample: int,
                    progress: bool, desc: str) -> tuple[list[dict[str, Any]], list[NDArray]]:
    fy = fx if fy is None else fy
    cx = 0.5 * width if cx is None else cx
    cy = 0.5 * height if cy is None else cy
    _check_positions([scene] * len(poses), [p[:3, 3] for p in poses], 0.05, "camera")
    records, images = [], []
    for i, m in enumerate(tqdm(poses, desc=desc, unit="view", disable=not progress)):
        images.append(render_pinhole(scene, m, width, height, fx, fy, cx, cy, supersample=supersample))
        records.append({"index": i + 1, "name": f"cam_{i + 1:04d}", "image": f"cam/{i + 1:04d}.exr",
                        "width": int(width), "height": int(height), "fx": float(fx), "fy": float(fy),
                        "cx": float(cx), "cy": float(cy), "world_from_camera": m})
    return records, images


# --------------------------------------------------------------------------------------------
# public captures


def temporal_poses(frames: int = 10, path_centre: Sequence[float] = (0.0, 1.4, 0.0), path_radius: float = 0.6,
                   arc_deg: float = 90.0, yaw_deg: float = 30.0, rise_m: float = 0.1) -> list[NDArray[np.float64]]:
    """True world_from_probe of the temporal path: a slow arc and a slow yaw.

    Frame k of n (phase p = k / (n - 1)) sits at angle a = arc (p - 1/2) on a horizontal
    circle of radius ``path_radius`` around ``path_centre`` (x = r sin a, z = r cos a), lifted
    by rise sin(pi p), with the probe yawed by ``yaw_deg`` p about +Y.
    """
    c = np.asarray(path_centre, dtype=np.float64)
    out = []
    for k in range(frames):
        p = k / (frames - 1) if frames > 1 else 0.0
        a = np.deg2rad(arc_deg * (p - 0.5))
        pos = c + [path_radius * np.sin(a), rise_m * np.sin(np.pi * p), path_radius * np.cos(a)]
        out.append(pose(rotation_y(yaw_deg * p), pos))
    return out


def _temporal_rooms(texels_per_m: float, far_field: str | os.PathLike | FarField | None, frames: int,
                    first_frame: int, switch_light: str | None, switch_on_frame: int | None,
                    occluder_path: tuple[Sequence[float], Sequence[float]] | None) -> tuple[list[Room], int]:
    """The room at each frame, and the frame ``switch_light`` comes on (default the middle one).

    The occluder (when ``occluder_path`` is given) moves linearly from ``occluder_path[0]`` at the
    first frame to ``occluder_path[1]`` at the last; ``switch_light`` is off before the switch frame.
    """
    on_frame = first_frame + frames // 2 if switch_on_frame is None else int(switch_on_frame)
    base = _room(texels_per_m, far_field, occluder=occluder_path is not None,
                 occluder_centre=occluder_path[0] if occluder_path is not None else (0.0, 1.1, 1.7))
    frame_numbers = [first_frame + k for k in range(frames)]
    rooms = []
    for k, f in enumerate(frame_numbers):
        r = base
        if occluder_path is not None:
            p = k / (frames - 1) if frames > 1 else 0.0
            start, end = np.asarray(occluder_path[0], float), np.asarray(occluder_path[1], float)
            c = start + (end - start) * p
            r = move_box(r, "occluder", c)
        if switch_light is not None:
            r = set_light(r, switch_light, f >= on_frame)
        rooms.append(r)
    return rooms, on_frame


def temporal(
    out_dir: str | os.PathLike,
    *,
    frames: int = 10,
    first_frame: int = 1001,
    projection: str = "mirrorball",
    res: int | None = None,
    supersample: int | None = None,
    distance_over_radius: float | None = None,
    reflectance: float | Sequence[float] = 0.6,
    radius_m: float = 0.05,
    fps: float = 25.0,
    path_centre: Sequence[float] = (0.0, 1.4, 0.0),
    path_radius: float = 0.6,
    arc_deg: float = 90.0,
    yaw_deg: float = 30.0,
    switch_light: str | None = "strip",
    switch_on_frame: int | None = None,
    occluder: bool = True,
    occluder_from: Sequence[float] = (-1.8, 1.1, 1.7),
    occluder_to: Sequence[float] = (1.8, 1.1, 1.7),
    sensor: Sensor | None = None,
    tracking_noise: Sequence[float] = (0.0, 0.0),
    seed: int = 0,
    texels_per_m: float = 64.0,
    far_field: str | os.PathLike | FarField | None = None,
    write_clean: bool = False,
    progress: bool = False,
) -> Path:
    """A probe moving through the room while the lighting changes (the paper's temporal IBL).

    Parameters
    ----------
    out_dir : path-like
        Output folder (created).
    frames, first_frame : int
        Number of frames and the first frame number (frames first .. first + frames - 1).
    projection : {"mirrorball", "latlong"}
        Mirror-ball frames (``res`` x ``res``, default 256, ball centred, radius 0.46875 res,
        4 x 4 supersampled) or lat-long frames (``res`` x ``res``/2, default 512, 2 x 2).
    distance_over_radius : float or None
        None: orthographic ball; else a perspective ball seen from this many radii.
    reflectance : float or RGB
        Mirror reflectance (constant over the ball; no Fresnel).
    radius_m : float
        Ball radius (m); rays start at the reflection points on the ball.
    path_centre, path_radius, arc_deg, yaw_deg : path knobs, see :func:`temporal_poses`.
    switch_light, switch_on_frame : str or None, int or None
        The light that is off before ``switch_on_frame`` (default: the middle frame) and on
        from it; None keeps all lights on.
    occluder, occluder_from, occluder_to : bool, (3,), (3,)
        A 0.5 m textured cube moving linearly between the two centres.
    sensor : Sensor or None
        Noise and clipping applied to the images (the truth is unaffected).
    tracking_noise : (position_std_m, rotation_std_deg)
        Noise on the manifest poses; the images use the true poses (in truth.json).
    seed : int
        Seed of all noise.

    Returns
    -------
    Path
        The manifest.
    """
    # the scene at each frame, and the probe's path through it
    rooms, on_frame = _temporal_rooms(texels_per_m, far_field, frames, first_frame, switch_light, switch_on_frame,
                                      (occluder_from, occluder_to) if occluder else None)
    poses = temporal_poses(frames, path_centre, path_radius, arc_deg, yaw_deg)
    params = {"path_centre": list(path_centre), "path_radius": path_radius, "arc_deg": arc_deg,
              "yaw_deg": yaw_deg, "switch_light": switch_light,
              "switch_on_frame": on_frame if switch_light is not None else None, "occluder": occluder,
              "occluder_from": list(occluder_from), "occluder_to": list(occluder_to), "seed": seed,
              "texels_per_m": texels_per_m, "distance_over_radius": distance_over_radius}
    return _probe_capture(Path(out_dir), name="room_temporal", kind="temporal", rooms=rooms, poses=poses,
                          first_frame=first_frame, projection=projection, res=res, supersample=supersample,
                          distance_over_radius=distance_over_radius, reflectance=reflectance, radius_m=radius_m,
                          fps=fps, sensor=sensor, tracking_noise=tracking_noise, seed=seed,
                          write_clean=write_clean, progress=progress, parameters=params)


def spatial_positions(grid: Sequence[int] = (3, 3, 3), extent_m: float = 1.5,
                      centre: Sequence[float] = (0.0, 1.5, 0.0)) -> list[NDArray[np.float64]]:
    """Grid positions in a cube of edge ``extent_m`` around ``centre``, x fastest, then y, then z."""
    c = np.asarray(centre, dtype=np.float64)
    axes = [np.linspace(-0.5 * extent_m, 0.5 * extent_m, n) if n > 1 else np.zeros(1) for n in grid]
    return [c + [x, y, z] for z in axes[2] for y in axes[1] for x in axes[0]]


def spatial(
    out_dir: str | os.PathLike,
    *,
    grid: Sequence[int] = (3, 3, 3),
    extent_m: float = 1.5,
    centre: Sequence[float] = (0.0, 1.5, 0.0),
    first_frame: int = 1001,
    projection: str = "latlong",
    res: int | None = None,
    supersample: int | None = None,
    distance_over_radius: float | None = None,
    reflectance: float | Sequence[float] = 0.6,
    radius_m: float = 0.05,
    fps: float = 25.0,
    cameras: int = 0,
    camera_size: tuple[int, int, float] = (320, 240, 250.0),
    sensor: Sensor | None = None,
    tracking_noise: Sequence[float] = (0.0, 0.0),
    seed: int = 0,
    texels_per_m: float = 64.0,
    far_field: str | os.PathLike | FarField | None = None,
    write_clean: bool = False,
    progress: bool = False,
) -> Path:
    """Panoramas on a 3D grid, as on the paper's translation stage (static scene).

    One frame per grid position (x fastest, then y, then z; see :func:`spatial_positions`),
    all with identity rotation. ``projection``, ``res``, ``supersample``, the mirror knobs,
    ``sensor``, ``tracking_noise`` and ``seed`` are as in :func:`temporal` (lat-long by
    default here). ``cameras`` > 0 also renders that many perspective views (as
    :func:`cameras`, ``camera_size`` = (width, height, fx), default 320 x 240, fx 250,
    3 x 3 samples) into the same manifest, for structure from motion.

    Returns
    -------
    Path
        The manifest.
    """
    out = Path(out_dir)
    base = _room(texels_per_m, far_field)
    poses = [pose(np.eye(3), p) for p in spatial_positions(grid, extent_m, centre)]
    records: list[dict[str, Any]] = []
    images: list[NDArray] = []
    if cameras:
        cw, ch, cf = camera_size
        records, images = _camera_records(base, camera_poses(cameras), int(cw), int(ch), float(cf), None, None, None,
                                          3, progress, "room_spatial cameras")
    params = {"grid": list(grid), "extent_m": extent_m, "centre": list(centre), "cameras": cameras,
              "camera_size": list(camera_size), "seed": seed,
              "texels_per_m": texels_per_m, "distance_over_radius": distance_over_radius}
    return _probe_capture(out, name="room_spatial", kind="spatial", rooms=[base] * len(poses), poses=poses,
                          first_frame=first_frame, projection=projection, res=res, supersample=supersample,
                          distance_over_radius=distance_over_radius, reflectance=reflectance, radius_m=radius_m,
                          fps=fps, sensor=sensor, tracking_noise=tracking_noise, seed=seed,
                          write_clean=write_clean, progress=progress, parameters=params,
                          camera_records=records, camera_images=images)


def cameras(
    out_dir: str | os.PathLike,
    *,
    count: int = 16,
    width: int = 320,
    height: int = 240,
    fx: float = 250.0,
    fy: float | None = None,
    cx: float | None = None,
    cy: float | None = None,
    supersample: int = 3,
    centre: Sequence[float] = (0.0, 1.5, 0.0),
    ring_radius: float = 1.0,
    probe_res: int = 512,
    first_frame: int = 1001,
    fps: float = 25.0,
    sensor: Sensor | None = None,
    tracking_noise: Sequence[float] = (0.0, 0.0),
    seed: int = 0,
    texels_per_m: float = 64.0,
    far_field: str | os.PathLike | FarField | None = None,
    write_clean: bool = False,
    progress: bool = False,
) -> Path:
    """Ordinary perspective HDR frames of the room, for structure from motion.

    ``count`` pinhole views (see :func:`camera_poses`) of ``width`` x ``height`` pixels with
    intrinsics fx, fy (default fx), cx, cy (default the image centre), supersampled
    ``supersample`` x ``supersample``; the manifest lists them with tracked (noisy) poses,
    truth.json with the true ones. The manifest contract requires a probe, so one reference
    lat-long panorama (``probe_res`` x ``probe_res``/2, 2 x 2 samples) taken at the ring
    centre ``centre`` is the probe (a single frame, ``first_frame``).

    Returns
    -------
    Path
        The manifest.
    """
    out = Path(out_dir)
    base = _room(texels_per_m, far_field)
    t0 = time.perf_counter()
    records, images = _camera_records(base, camera_poses(count, centre, ring_radius), width, height, fx, fy, cx, cy,
                                      supersample, progress, "room_cameras")
    log.info("room_cameras: %d views in %.1f s", count, time.perf_counter() - t0)
    params = {"count": count, "width": width, "height": height, "fx": fx, "fy": records[0]["fy"],
              "cx": records[0]["cx"], "cy": records[0]["cy"], "camera_supersample": supersample,
              "centre": list(centre), "ring_radius": ring_radius, "seed": seed, "texels_per_m": texels_per_m}
    return _probe_capture(out, name="room_cameras", kind="cameras", rooms=[base], poses=[pose(np.eye(3), centre)],
                          first_frame=first_frame, projection="latlong", res=probe_res, supersample=None,
                          distance_over_radius=None, reflectance=1.0, radius_m=0.05, fps=fps, sensor=sensor,
                          tracking_noise=tracking_noise, seed=seed, write_clean=write_clean, progress=progress,
                          parameters=params, camera_records=records, camera_images=images)


def room(out_dir: str | os.PathLike, *, temporal_kw: Mapping[str, Any] | None = None,
         spatial_kw: Mapping[str, Any] | None = None, cameras_kw: Mapping[str, Any] | None = None,
         **common: Any) -> list[Path]:
    """All three captures, in ``out_dir/temporal``, ``out_dir/spatial`` and ``out_dir/cameras``.

    ``common`` keywords (e.g. sensor, tracking_noise, seed, texels_per_m, far_field,
    write_clean, progress) go to all three; the ``*_kw`` mappings to one each.
    """
    out = Path(out_dir)
    return [
        temporal(out / "temporal", **{**common, **(temporal_kw or {})}),
        spatial(out / "spatial", **{**common, **(spatial_kw or {})}),
        cameras(out / "cameras", **{**common, **(cameras_kw or {})}),
    ]


#: name -> (function, one-line description) for ``usdibl samples list``
CAPTURES: dict[str, tuple[Callable[..., Any], str]] = {
    "temporal": (temporal, "moving mirror-ball probe, 10 frames; a light switches on, a box moves"),
    "spatial": (spatial, "3x3x3 lat-long panoramas in a 1.5 m cube around the room centre (static)"),
    "cameras": (cameras, "16 perspective HDR views (320x240, fx 250) for structure from motion"),
    "room": (room, "all three, in temporal/, spatial/ and cameras/ subfolders"),
}
