"""The plate camera: the tracked camera that filmed the backplate beside the probe.

The paper (Unger et al. 2013, section 4) films a backplate with an ordinary camera next to
the HDR-video probe; CG lit by the probe is composited over that plate, so the renderer needs
the plate camera, in the probe's world and on the probe's clock. The manifest's optional
``plate`` section holds it::

    "plate": {
      "images": "plate/plate.####.exr",         # optional: the plate frames (pattern or list)
      "frames": [1001, 1100],                   # the plate's frame numbers, first and last
      "fps": 25.0,                              # optional: the plate's rate (default: the probe's)
      "time_offset_frames": -1000.5,            # optional (0): see below; may be fractional
      "resolution": [1920, 1080],               # plate image size in pixels
      "focal_length_mm": 35.0,                  # a pose may override it (a zoom)
      "sensor_mm": [36.0, 20.25],               # film back width and height
      "principal_point_offset_mm": [0.0, 0.0],  # optional: optical centre from the film back
                                                #   centre, +x right, +y up (USD's aperture offsets)
      "distortion": {"model": "brown_conrady", "k1": 0, "k2": 0, "k3": 0, "p1": 0, "p2": 0},
      "clipping_range": [0.1, 10000.0],         # optional, scene units
      "poses": [{"frame": 1001, "world_from_camera": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}]
    }

Conventions are the manifest's: ``world_from_camera`` is a 4x4 row-major nested list acting
on column vectors (translation in the 4th column), rotation only (no scale); the camera looks
down its -Z with +Y up (UsdGeomCamera's own frame); poses may cover a subset of the plate's
frames (slerp / lerp between them, held beyond the ends, as the probe's poses are).

Time: plate frame ``p`` was exposed at probe frame ``p * fps / plate_fps + time_offset_frames``
(``fps`` the capture's; at one rate that is ``p + time_offset_frames``), a capture frame
number that may be fractional (a plate camera and a probe camera are rarely genlocked).

Pixels: (0, 0) is the top-left corner of the image, x right, y down, so pixel ``i`` has its
centre at ``i + 0.5`` (the manifest's mirror-ball convention); square pixels are assumed when
``sensor_mm`` and ``resolution`` have one aspect ratio (a mismatch is logged: the pixels are
then anamorphic, which :func:`project_points` honours and a USD camera cannot say).

Lens distortion is recorded, not applied: Brown-Conrady k1, k2, k3 (radial) and p1, p2
(tangential) in OpenCV's convention (on the undistorted focal-length-normalised image
coordinates, x right and y down), the form OpenCV, COLMAP and most trackers export.
UsdGeomCamera is a pinhole; the USD writer records the coefficients as ``usdibl:lens:*``
attributes (:mod:`usdibl.usd.camera`), and :func:`project_points` can apply them.
"""
from __future__ import annotations

import logging
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from ..errors import CaptureError
from .matrices import rigid_matrix

__all__ = ["Plate", "Lens", "parse_plate", "project_points", "DISTORTION_MODELS", "PLATE_KEYS"]

log = logging.getLogger(__name__)

#: Lens distortion models the manifest accepts (their coefficients, in order).
DISTORTION_MODELS = {"brown_conrady": ("k1", "k2", "k3", "p1", "p2"), "none": ()}
#: Keys of the ``plate`` object (others are warned about).
PLATE_KEYS = ("images", "frames", "fps", "time_offset_frames", "resolution", "focal_length_mm", "sensor_mm",
              "principal_point_offset_mm", "distortion", "clipping_range", "poses")
_POSE_KEYS = ("frame", "world_from_camera", "focal_length_mm")
# widest plate side (pixels): the manifest's own camera limit (beyond every sensor)
_MAX_SIDE = 1 << 16
# focal lengths and film backs accepted (mm): 0.1 mm (a phone's fisheye is about 1.5) to
# 10 m (beyond any lens); a value outside is a unit mistake (metres, or pixels)
_MM_RANGE = (0.1, 10_000.0)
# largest |time_offset_frames|: about 11.6 hours at 24 fps (the manifest's MAX_FRAMES)
_MAX_OFFSET = 1.0e6
# aspect mismatch of sensor_mm and resolution beyond which the pixels are logged as non-square
_ASPECT_TOLERANCE = 1e-3
_HASHES = re.compile(r"#+")
_PRINTF = re.compile(r"%0?(\d*)d")


@dataclass(frozen=True)
class Lens:
    """Intrinsics of the plate camera (millimetres, the film back's own units)."""

    focal_length_mm: float
    sensor_mm: tuple[float, float]                  # film back width, height
    principal_point_offset_mm: tuple[float, float] = (0.0, 0.0)   # +x right, +y up
    distortion_model: str = "none"
    distortion: tuple[tuple[str, float], ...] = ()  # (name, coefficient) in the model's order


@dataclass(frozen=True)
class Plate:
    """The tracked plate camera of a capture (see the module docstring for every convention)."""

    frames: tuple[int, ...]
    resolution: tuple[int, int]
    lens: Lens
    pose_frames: tuple[int, ...]
    pose_matrices: tuple[tuple[tuple[float, ...], ...], ...]
    pose_focal_mm: tuple[float | None, ...] = ()    # per pose: a zoom's focal length, or None
    images: tuple[Path, ...] = ()                   # one absolute path per frame, or none
    pattern: str = ""                               # as written in the manifest
    fps: float | None = None                        # None: the capture's
    time_offset_frames: float = 0.0
    clipping_range: tuple[float, float] | None = None   # scene units; None: the writer's default

    def probe_frames(self, capture_fps: float, frames: Sequence[float] | None = None) -> np.ndarray:
        """(F,) float64 probe (capture) frame number at which each plate frame was exposed."""
        p = np.asarray(self.frames if frames is None else frames, dtype=np.float64)
        rate = 1.0 if self.fps is None else float(capture_fps) / float(self.fps)
        return p * rate + float(self.time_offset_frames)

    def world_from_camera(self, frames: Sequence[float] | None = None) -> np.ndarray:
        """(F, 4, 4) float64 world_from_camera per plate frame: slerp / lerp between poses."""
        t_all = np.asarray(self.frames if frames is None else frames, dtype=np.float64)
        mats = np.asarray(self.pose_matrices, dtype=np.float64)
        out = np.tile(np.eye(4), (len(t_all), 1, 1))
        if len(mats) == 1:
            out[:] = mats[0]
            return out
        pf = np.asarray(self.pose_frames, dtype=np.float64)
        t = np.clip(t_all, pf[0], pf[-1])
        out[:, :3, :3] = Slerp(pf, Rotation.from_matrix(mats[:, :3, :3]))(t).as_matrix()
        for c in range(3):
            out[:, c, 3] = np.interp(t, pf, mats[:, c, 3])
        return out

    def focal_length_mm(self, frames: Sequence[float] | None = None) -> np.ndarray:
        """(F,) focal length per plate frame: the poses' (a zoom) interpolated, else the lens's."""
        t = np.asarray(self.frames if frames is None else frames, dtype=np.float64)
        given = [(f, v) for f, v in zip(self.pose_frames, self.pose_focal_mm) if v is not None]
        if not given:
            return np.full(len(t), float(self.lens.focal_length_mm))
        pf, fv = (np.asarray(x, dtype=np.float64) for x in zip(*given))
        return np.interp(t, pf, fv)

    @property
    def zoom(self) -> bool:
        """Whether the focal length changes over the shot."""
        return len(set(self.focal_length_mm().tolist())) > 1


def project_points(plate: Plate, points_world: np.ndarray, frame: float, *, distort: bool = False) -> np.ndarray:
    """(N, 2) pixel coordinates of world points seen by the plate camera at a plate frame.

    Pinhole from the manifest's intrinsics (float64): ``fx = f * W / sensor_w``,
    ``fy = f * H / sensor_h``, principal point ``(W / 2 + ox * W / sensor_w,
    H / 2 - oy * H / sensor_h)``; with ``distort``, the Brown-Conrady coefficients are applied
    to the normalised coordinates first (OpenCV's forward model). Points behind the camera
    give NaN.
    """
    lens = plate.lens
    w, h = (float(v) for v in plate.resolution)
    sw, sh = lens.sensor_mm
    f = float(plate.focal_length_mm([frame])[0])
    camera_from_world = np.linalg.inv(plate.world_from_camera([frame])[0])
    p = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
    pc = p @ camera_from_world[:3, :3].T + camera_from_world[:3, 3]
    depth = -pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        x = np.where(depth > 0, pc[:, 0] / depth, np.nan)
        y = np.where(depth > 0, -pc[:, 1] / depth, np.nan)   # image y down
    if distort and lens.distortion_model == "brown_conrady":
        c = dict(lens.distortion)
        r2 = x * x + y * y
        radial = 1.0 + c["k1"] * r2 + c["k2"] * r2 ** 2 + c["k3"] * r2 ** 3
        x, y = (x * radial + 2.0 * c["p1"] * x * y + c["p2"] * (r2 + 2.0 * x * x),
                y * radial + c["p1"] * (r2 + 2.0 * y * y) + 2.0 * c["p2"] * x * y)
    fx, fy = f * w / sw, f * h / sh
    cx = 0.5 * w + lens.principal_point_offset_mm[0] * w / sw
    cy = 0.5 * h - lens.principal_point_offset_mm[1] * h / sh
    return np.stack([cx + fx * x, cy + fy * y], axis=1)


class _Reader:
    """Field readers whose errors name the manifest and the ``plate.`` field."""

    def __init__(self, path: Path):
        self.path = Path(path)

    def fail(self, where: str, msg: str) -> CaptureError:
        return CaptureError(f"{self.path}: field 'plate.{where}': {msg}")

    def known(self, obj: dict, keys: Sequence[str], where: str) -> None:
        for key in obj:
            if key not in keys:
                log.warning("%s: unknown key 'plate.%s%s' ignored (known here: %s)", self.path, where, key,
                            ", ".join(keys))

    def number(self, obj: dict, key: str, lo: float, hi: float, where: str = "", default: float | None = None,
               open_low: bool = False) -> float | None:
        """An optional finite number in [lo, hi] ((lo, hi] with ``open_low``); ``default`` when absent."""
        val = obj.get(key)
        if val is None:
            return default
        if isinstance(val, bool) or not isinstance(val, (int, float)):
            raise self.fail(where + key, f"must be a number, got {type(val).__name__} {_short(val)}")
        try:
            val = float(val)
        except OverflowError:
            raise self.fail(where + key, "is out of range") from None
        if not math.isfinite(val) or not (lo < val if open_low else lo <= val) or not val <= hi:
            bracket = "(" if open_low else "["
            raise self.fail(where + key, f"must be a finite number in {bracket}{lo:g}, {hi:g}], got {val!r}")
        return val

    def pair(self, obj: dict, key: str, lo: float, hi: float, default: tuple[float, float] | None = None,
             integer: bool = False) -> tuple[float, float] | None:
        val = obj.get(key)
        if val is None:
            if default is None and key in ("resolution", "sensor_mm"):
                raise self.fail(key, "is required")
            return default
        kind = int if integer else (int, float)
        if (not isinstance(val, list) or len(val) != 2 or any(isinstance(v, bool) or not isinstance(v, kind)
                                                              for v in val)
                or not all(math.isfinite(v) and lo <= v <= hi for v in val)):
            what = "integers" if integer else "finite numbers"
            raise self.fail(key, f"must be two {what} in [{lo:g}, {hi:g}], got {_short(val)}")
        return (int(val[0]), int(val[1])) if integer else (float(val[0]), float(val[1]))

    def matrix(self, val: Any, where: str) -> tuple[tuple[float, ...], ...]:
        try:
            return rigid_matrix(val)
        except ValueError as e:
            raise self.fail(where, str(e)) from None


def _short(val: Any, limit: int = 60) -> str:
    text = repr(val)
    return text if len(text) <= limit else text[:limit] + "..."


def parse_plate(data: dict, manifest_path: str | Path) -> Plate:
    """Validate the manifest's ``plate`` object (errors name the manifest and the field).

    Parameters
    ----------
    data : dict
        The ``plate`` object as read from the JSON.
    manifest_path : str or Path
        The manifest file (paths are relative to its folder; errors name it).

    Raises
    ------
    CaptureError
        For any missing, mistyped or out-of-range field, naming ``plate.<field>``.
    """
    rd = _Reader(Path(manifest_path))
    if not isinstance(data, dict):
        raise CaptureError(f"{rd.path}: field 'plate': must be an object, got {type(data).__name__}")
    rd.known(data, PLATE_KEYS, "")
    frames = _frames(rd, data.get("frames"))
    resolution = rd.pair(data, "resolution", 1, _MAX_SIDE, integer=True)
    lens = _lens(rd, data, resolution)
    pose_frames, mats, focals = _poses(rd, data.get("poses"))
    if lens.focal_length_mm == 0.0 and any(f is None for f in focals):
        raise rd.fail("focal_length_mm", "is required (or a focal_length_mm on every pose)")
    images, pattern = _images(rd, data.get("images"), frames)
    fps = rd.number(data, "fps", 1e-3, 1e4, open_low=True)
    offset = rd.number(data, "time_offset_frames", -_MAX_OFFSET, _MAX_OFFSET, default=0.0)
    clip = rd.pair(data, "clipping_range", 0.0, 1e30)
    if clip is not None and not 0.0 < clip[0] < clip[1]:
        raise rd.fail("clipping_range", f"must be [near, far] with 0 < near < far, got {list(clip)}")
    return Plate(tuple(frames), resolution, lens, tuple(pose_frames), tuple(mats), tuple(focals), images, pattern,
                 fps, float(offset), clip)


def _frames(rd: _Reader, fr: Any) -> list[int]:
    if fr is None:
        raise rd.fail("frames", "is required ([first, last] plate frame numbers)")
    if (not isinstance(fr, list) or len(fr) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) for v in fr)):
        raise rd.fail("frames", f"must be [first, last] integers, got {_short(fr)}")
    if fr[1] < fr[0]:
        raise rd.fail("frames", f"last frame {fr[1]} is before the first {fr[0]}")
    if fr[1] - fr[0] + 1 > 1_000_000:
        raise rd.fail("frames", f"[{fr[0]}, {fr[1]}] is {fr[1] - fr[0] + 1} frames; at most 1000000")
    return list(range(fr[0], fr[1] + 1))


def _lens(rd: _Reader, data: dict, resolution: tuple[int, int]) -> Lens:
    focal = rd.number(data, "focal_length_mm", *_MM_RANGE)
    sensor = rd.pair(data, "sensor_mm", *_MM_RANGE)
    offset = rd.pair(data, "principal_point_offset_mm", -_MM_RANGE[1], _MM_RANGE[1], default=(0.0, 0.0))
    sensor_aspect, image_aspect = sensor[0] / sensor[1], resolution[0] / resolution[1]
    if abs(sensor_aspect / image_aspect - 1.0) > _ASPECT_TOLERANCE:
        log.warning("%s: plate.sensor_mm %g x %g mm (aspect %.4f) and plate.resolution %d x %d (aspect %.4f) "
                    "differ: non-square pixels (pixel aspect %.4f); a USD camera has no pixel aspect, so "
                    "render at the film back's aspect and squeeze in compositing", rd.path, sensor[0], sensor[1],
                    sensor_aspect, resolution[0], resolution[1], image_aspect, sensor_aspect / image_aspect)
    model, coeffs = _distortion(rd, data.get("distortion"))
    return Lens(0.0 if focal is None else focal, sensor, offset, model, coeffs)


def _distortion(rd: _Reader, d: Any) -> tuple[str, tuple[tuple[str, float], ...]]:
    if d is None:
        return "none", ()
    if not isinstance(d, dict):
        raise rd.fail("distortion", "must be an object {model, k1, k2, k3, p1, p2}")
    model = d.get("model", "brown_conrady")
    if model not in DISTORTION_MODELS:
        raise rd.fail("distortion.model", f"must be one of {', '.join(DISTORTION_MODELS)}, got {_short(model)}")
    names = DISTORTION_MODELS[model]
    rd.known(d, ("model", *names), "distortion.")
    # coefficients of real lenses are well inside +-10 (OpenCV's are usually below 1); larger is a unit slip
    return model, tuple((n, float(rd.number(d, n, -10.0, 10.0, "distortion.", default=0.0))) for n in names)


def _poses(rd: _Reader, poses: Any) -> tuple[list[int], list, list[float | None]]:
    if not isinstance(poses, list) or not poses:
        raise rd.fail("poses", "is required: a non-empty list of {frame, world_from_camera} (the tracked camera)")
    frames, mats, focals = [], [], []
    for i, pose in enumerate(poses):
        where = f"poses[{i}]"
        if not isinstance(pose, dict):
            raise rd.fail(where, "must be an object {frame, world_from_camera}")
        rd.known(pose, _POSE_KEYS, where + ".")
        f = pose.get("frame")
        if not isinstance(f, int) or isinstance(f, bool):
            raise rd.fail(where + ".frame", f"must be an integer plate frame, got {_short(f)}")
        if "world_from_camera" not in pose:
            raise rd.fail(where + ".world_from_camera", "is required")
        frames.append(f)
        mats.append(rd.matrix(pose["world_from_camera"], where + ".world_from_camera"))
        focals.append(rd.number(pose, "focal_length_mm", *_MM_RANGE, where=where + "."))
    if any(b <= a for a, b in zip(frames, frames[1:])):
        raise rd.fail("poses", "frames must be strictly increasing")
    return frames, mats, focals


def _images(rd: _Reader, images: Any, frames: Sequence[int]) -> tuple[tuple[Path, ...], str]:
    """The plate frames' absolute paths (one per frame) and the pattern as written."""
    if images is None:
        return (), ""
    root = rd.path.parent.resolve()
    if isinstance(images, list):
        if len(images) != len(frames) or not all(isinstance(s, str) and s for s in images):
            raise rd.fail("images", f"a list must hold one non-empty path per frame ({len(frames)}), "
                                    f"got {len(images)} entries")
        return tuple(root / s for s in images), ""
    if not isinstance(images, str) or not images:
        raise rd.fail("images", f"must be a frame pattern or a list of paths, got {_short(images)}")
    try:
        names = _expand(images, frames)
    except ValueError as e:
        raise rd.fail("images", str(e)) from None
    return tuple(root / n for n in names), images


def _expand(pattern: str, frames: Sequence[int]) -> list[str]:
    """A ``####`` / ``%04d`` pattern per frame (the manifest's rule; kept here, as the manifest
    imports this module)."""
    m = _HASHES.search(pattern)
    if m:
        width = len(m.group(0))
        if width > 32:
            raise ValueError(f"frame field of {width} '#' is too wide")
        return [pattern[: m.start()] + f"{f:0{width}d}" + pattern[m.end():] for f in frames]
    m = _PRINTF.search(pattern)
    if m and (not m.group(1) or int(m.group(1)) <= 32):
        return [pattern % f for f in frames]
    raise ValueError(f"pattern {pattern!r} has no #### or %04d frame field")
