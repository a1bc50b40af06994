"""The capture manifest (JSON): the input contract of every usdibl stage.

Parsed into frozen dataclasses and validated; every error names the manifest file and the
field. Paths are relative to the manifest's folder. Matrices are 4x4 nested lists, row-major,
acting on column vectors (translation in the 4th column).

Poses are optional (identity) and may cover a subset of frames: rotations are interpolated
with slerp, positions linearly, and held constant outside the first and last pose.

Reading is defensive (every refusal is one :class:`~usdibl.errors.CaptureError` line naming
the file): only a regular file of at most :data:`MANIFEST_MAX_BYTES` is read; the encoding is
UTF-8 (a UTF-8 byte-order mark is accepted; UTF-16, UTF-32, latin-1 and any other encoding are
refused with a line saying so); duplicate keys are refused (JSON would keep the last one
silently); unknown keys are logged as warnings naming the closest known key; numbers must be
finite and inside each field's range; the frame count is checked against :data:`MAX_FRAMES`
and every generated file name against the file-system limit before anything per frame is
allocated. A manifest without ``fps`` gets :data:`DEFAULT_FPS`, with a logged warning.
"""
from __future__ import annotations

import bisect
import difflib
import json
import logging
import math
import os
import re
import stat
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from ..errors import CaptureError
from .matrices import rigid_matrix
from .colour import WORKING_SPACE
from .plate import Plate, parse_plate

__all__ = ["Capture", "Probe", "MirrorBall", "CameraFrame", "Exposure", "SecondView", "load_capture", "parse_capture",
           "WHITE_BALANCE_RANGE", "Z_UP_FROM_PROBE",
           "frame_paths", "MANIFEST_VERSION", "MANIFEST_MAX_BYTES", "MAX_FRAMES", "DEFAULT_FPS", "FPS_RANGE",
           "METERS_PER_UNIT_RANGE", "NAME_MAX_BYTES"]

log = logging.getLogger(__name__)

MANIFEST_VERSION = 1
_PROJECTIONS = ("mirrorball", "latlong")
# largest manifest read (bytes): a tracked pose per frame costs about 700 bytes of indented
# JSON, so 64 MiB holds about 95 000 posed frames (an hour at 25 fps); a larger file is not a
# manifest (and /dev/zero would otherwise be read until memory runs out)
MANIFEST_MAX_BYTES = 64 << 20
# most frames one capture may list: 1 000 000 frames is 11.6 hours at 24 fps; reading such a
# manifest peaks at about 400 MB (_BYTES_PER_FRAME), and frames: [1, 1e9] is refused before
# anything per frame is built
MAX_FRAMES = 1_000_000
# memory per listed frame while a manifest is read (bytes; measured with tracemalloc for a
# million-frame pattern: the expanded names, their resolved Paths and the frame numbers)
_BYTES_PER_FRAME = 400
# frame rate (frames per second) assumed, with a logged warning, when the manifest has no fps
DEFAULT_FPS = 25.0
# accepted frame rates (fps): one frame per 1000 s (time-lapse) to 10 000 fps (beyond any camera
# a probe is filmed with); 1e308 would overflow the time-code arithmetic downstream
FPS_RANGE = (1e-3, 1e4)
# accepted meters_per_unit: micrometres to 1000 km per scene unit; Infinity or 1e300 is a typo
METERS_PER_UNIT_RANGE = (1e-6, 1e6)
# longest file-name component (bytes, NAME_MAX of Linux/macOS file systems) and longest path
# (bytes, PATH_MAX) a frame may have
NAME_MAX_BYTES = 255
PATH_MAX_BYTES = 4096
# widest camera image side (pixels): beyond every sensor (150 MP is about 14 200 px wide)
_MAX_CAMERA_SIDE = 1 << 16
_KINDS = {stat.S_IFIFO: "a FIFO (named pipe)", stat.S_IFCHR: "a character device", stat.S_IFBLK: "a block device",
          stat.S_IFSOCK: "a socket", stat.S_IFDIR: "a directory"}
_UTF8_BOM = b"\xef\xbb\xbf"
_OTHER_BOMS = ((b"\xff\xfe\x00\x00", "UTF-32"), (b"\x00\x00\xfe\xff", "UTF-32"), (b"\xff\xfe", "UTF-16"),
               (b"\xfe\xff", "UTF-16"))
# the keys each manifest object may hold (others are warned about, with the closest of these)
_KEYS = {
    "": ("usdibl_capture", "name", "up_axis", "meters_per_unit", "color_space", "fps", "probe", "cameras", "plate"),
    "probe.": ("projection", "images", "frames", "mirrorball", "poses", "encoding", "logc3_ei", "ev_offset", "nd_stops",
               "white_balance", "exposures", "mask", "second_view"),
    "probe.exposures[].": ("frame", "ev_offset", "nd_stops", "white_balance"),
    "probe.second_view.": ("images", "mirrorball", "probe_from_view", "mask"),
    "probe.mirrorball.": ("center_px", "radius_px", "distance_over_radius", "reflectance", "radius_m"),
    "probe.poses[].": ("frame", "world_from_probe"),
    "cameras[].": ("image", "width", "height", "fx", "fy", "cx", "cy", "world_from_camera"),
}


@dataclass(frozen=True)
class MirrorBall:
    """Where the ball is in the image and how it reflects."""

    center_px: tuple[float, float]
    radius_px: float
    distance_over_radius: float | None = None  # None = orthographic
    reflectance: tuple[float, float, float] = (1.0, 1.0, 1.0)
    radius_m: float | None = None


# world_from_probe of an untracked probe in a Z-up capture: +90 degrees about X (probe +Y, the
# image's up -> world +Z; probe +Z, towards the camera -> world -Y)
Z_UP_FROM_PROBE = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
Z_UP_FROM_PROBE.setflags(write=False)

# accepted white-balance gains (per channel): 1/64 to 64, six stops between channels either way;
# beyond that a gain is a typo (or a 0 that would erase a channel), not a camera's white balance
WHITE_BALANCE_RANGE = (1.0 / 64.0, 64.0)


@dataclass(frozen=True)
class Exposure:
    """How a probe frame is brought to absolute units (applied after decoding, before the
    colour conversion): ``pixels x 2^(ev_offset + nd_stops) x white_balance``."""

    ev_offset: float = 0.0                                  # stops the frame is raised by
    nd_stops: float = 0.0                                   # ND filter in front of the lens (stops)
    white_balance: tuple[float, float, float] | None = None  # per-channel gains, camera RGB

    @property
    def is_identity(self) -> bool:
        return self.ev_offset == 0.0 and self.nd_stops == 0.0 and self.white_balance in (None, (1.0, 1.0, 1.0))


@dataclass(frozen=True)
class SecondView:
    """A second mirror-ball view of every probe frame (the classic two-ball merge: the same
    ball filmed from about 90 degrees away, or a second ball beside it)."""

    images: tuple[Path, ...]                              # one absolute path per probe frame
    mirrorball: MirrorBall
    probe_from_view: tuple[tuple[float, ...], ...]        # 4x4: this view's probe frame -> the first's
    mask: Path | None = None                              # its own hold-out matte


@dataclass(frozen=True)
class Probe:
    projection: str
    images: tuple[Path, ...]          # one absolute path per frame
    frames: tuple[int, ...]
    pattern: str                      # as written in the manifest
    mirrorball: MirrorBall | None
    pose_frames: tuple[int, ...] = ()
    pose_matrices: tuple[tuple[tuple[float, ...], ...], ...] = ()
    encoding: str = "linear"          # canonical name in capture.encodings.ENCODINGS
    logc3_ei: int | None = None       # LogC3 exposure index (None: the curve's 800)
    exposure: Exposure = Exposure()   # every frame's, unless overridden in exposure_frames
    exposure_frames: tuple[int, ...] = ()        # frames with their own Exposure (increasing)
    exposure_overrides: tuple[Exposure, ...] = ()
    mask: Path | None = None          # hold-out matte (absolute path): white pixels carry no radiance
    up_axis: str = "Y"                # the capture's: an untracked probe is level in that world
    second_view: SecondView | None = None

    def exposure_of(self, frame: int) -> Exposure:
        """The :class:`Exposure` of ``frame``: its override in ``probe.exposures`` or the probe's."""
        i = bisect.bisect_left(self.exposure_frames, frame)
        if i < len(self.exposure_frames) and self.exposure_frames[i] == frame:
            return self.exposure_overrides[i]
        return self.exposure

    def world_from_probe(self, frames: Sequence[int] | None = None) -> np.ndarray:
        """(F, 4, 4) float64 world_from_probe per frame: slerp / lerp between given poses.

        Without poses the probe is level in the capture's world: identity for ``up_axis`` Y,
        :data:`Z_UP_FROM_PROBE` for Z (the image's up, probe +Y, is world +Z). Given poses
        are in the capture's world already and are used as they are.
        """
        frames = np.asarray(self.frames if frames is None else frames, dtype=np.float64)
        out = np.tile(np.eye(4), (len(frames), 1, 1))
        if not self.pose_frames:
            if self.up_axis == "Z":
                out[:] = Z_UP_FROM_PROBE
            return out
        pf = np.asarray(self.pose_frames, dtype=np.float64)
        mats = np.asarray(self.pose_matrices, dtype=np.float64)
        if len(pf) == 1:
            out[:] = mats[0]
            return out
        t = np.clip(frames, pf[0], pf[-1])
        rots = Rotation.from_matrix(mats[:, :3, :3])
        out[:, :3, :3] = Slerp(pf, rots)(t).as_matrix()
        for c in range(3):
            out[:, c, 3] = np.interp(t, pf, mats[:, c, 3])
        return out


@dataclass(frozen=True)
class CameraFrame:
    image: Path
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    world_from_camera: tuple[tuple[float, ...], ...]


@dataclass(frozen=True)
class Capture:
    path: Path
    name: str
    up_axis: str
    meters_per_unit: float
    color_space: str
    fps: float
    probe: Probe
    cameras: tuple[CameraFrame, ...] = field(default_factory=tuple)
    plate: Plate | None = None        # the tracked plate camera (capture.plate), if any

    @property
    def root(self) -> Path:
        return self.path.parent


class _Ctx:
    def __init__(self, path: Path):
        self.path = path

    def fail(self, where: str, msg: str) -> CaptureError:
        return CaptureError(f"{self.path}: field '{where}': {msg}")

    def known(self, obj: dict, where: str, kind: str | None = None) -> None:
        """Warn about keys of ``obj`` the manifest does not define (naming the closest known)."""
        keys = _KEYS[where if kind is None else kind]
        for key in obj:
            if key not in keys:
                close = difflib.get_close_matches(str(key), keys, n=1, cutoff=0.6)
                hint = f" (did you mean '{where}{close[0]}'?)" if close else f" (known here: {', '.join(keys)})"
                log.warning("%s: unknown key '%s%s' ignored%s", self.path, where, key, hint)

    def number(self, obj: dict, key: str, where: str, lo: float, hi: float, default: float | None) -> float | None:
        """An optional float field inside [lo, hi], with the range in the error."""
        val = self.get(obj, key, where, float, required=False, default=default)
        if val is not None and not lo <= val <= hi:
            raise self.fail(f"{where}{key}", f"must be in [{lo:g}, {hi:g}], got {val:g}")
        return val

    def get(self, obj: dict, key: str, where: str, types, required: bool = True, default=None):
        if key not in obj or obj[key] is None:
            if required:
                raise self.fail(f"{where}{key}", "is required")
            return default
        val = obj[key]
        if types is float and isinstance(val, int) and not isinstance(val, bool):
            try:
                val = float(val)
            except OverflowError:
                raise self.fail(f"{where}{key}", f"a {_digits(val)}-digit integer is out of range") from None
        if not isinstance(val, types) or (isinstance(val, bool) and types is not bool):
            tname = types.__name__ if isinstance(types, type) else "/".join(t.__name__ for t in types)
            raise self.fail(f"{where}{key}", f"must be {tname}, got {type(val).__name__} {_short(val)}")
        if isinstance(val, float) and not math.isfinite(val):
            raise self.fail(f"{where}{key}", f"must be a finite number, got {val}")
        return val

    def matrix(self, val: Any, where: str) -> tuple[tuple[float, ...], ...]:
        try:
            return rigid_matrix(val)
        except ValueError as e:
            raise self.fail(where, str(e)) from None


_HASHES = re.compile(r"#+")
_PRINTF = re.compile(r"%0?(\d*)d")


def _short(val: Any, limit: int = 60) -> str:
    """``repr(val)`` cut to ``limit`` characters (a hostile value must not flood the one line)."""
    text = repr(val) if not isinstance(val, int) or abs(val) < 10 ** 30 else f"<{_digits(val)}-digit integer>"
    return text if len(text) <= limit else text[:limit] + "..."


def _digits(n: int) -> int:
    """Decimal digits of an integer, without ``str`` (which refuses more than 4300 digits)."""
    n = abs(n)
    return 1 if n < 10 else int(math.log10(n)) + 1


def _size(nbytes: int) -> str:
    """A byte count in words (MB, GB, ...; '10^N bytes' beyond)."""
    for unit, scale in (("GB", 10 ** 9), ("MB", 10 ** 6)):
        if nbytes >= scale:
            value = nbytes // scale
            return f"{value} {unit}" if value < 10 ** 6 else f"10^{_digits(nbytes) - 1} bytes"
    return f"{nbytes} bytes"


def frame_paths(pattern: str, frames: Sequence[int]) -> list[str]:
    """Expand a ``####`` or ``%04d`` frame pattern (``#`` count = zero padding).

    Raises ``ValueError`` for a pattern without a frame field or one padded wider than a
    file name can be (:data:`NAME_MAX_BYTES`), before anything is expanded.
    """
    if _HASHES.search(pattern):
        m = _HASHES.search(pattern)
        width = len(m.group(0))
        if width > NAME_MAX_BYTES:
            raise ValueError(f"frame field of {width} '#' is wider than a file name ({NAME_MAX_BYTES} bytes)")
        return [pattern[: m.start()] + f"{f:0{width}d}" + pattern[m.end():] for f in frames]
    m = _PRINTF.search(pattern)
    if m:
        digits = m.group(1)
        if len(digits) > 3 or (digits and int(digits) > NAME_MAX_BYTES):
            raise ValueError(f"frame field {_short(m.group(0), 24)} pads wider than a file name "
                             f"({NAME_MAX_BYTES} bytes)")
        return [pattern % f for f in frames]
    raise ValueError(f"pattern {pattern!r} has no #### or %04d frame field")


def parse_capture(data: dict, path: Path) -> Capture:
    """Validate a manifest dict read from ``path`` (errors name the file and field)."""
    ctx = _Ctx(path)
    if not isinstance(data, dict):
        raise CaptureError(f"{path}: the manifest must be a JSON object")
    ctx.known(data, "")
    version = ctx.get(data, "usdibl_capture", "", int)
    if version != MANIFEST_VERSION:
        raise ctx.fail("usdibl_capture", f"unsupported manifest version {_short(version)} "
                                         f"(this usdibl reads {MANIFEST_VERSION})")
    name = ctx.get(data, "name", "", str, required=False, default=path.parent.name or "capture")
    up_axis = ctx.get(data, "up_axis", "", str, required=False, default="Y")
    if up_axis not in ("Y", "Z"):
        raise ctx.fail("up_axis", f"must be 'Y' or 'Z', got {_short(up_axis)}")
    mpu = ctx.number(data, "meters_per_unit", "", *METERS_PER_UNIT_RANGE, default=1.0)
    color_space = ctx.get(data, "color_space", "", str, required=False, default=WORKING_SPACE)
    fps = _fps(ctx, data)
    probe = _parse_probe(ctx, ctx.get(data, "probe", "", dict), up_axis)
    cameras = _parse_cameras(ctx, data.get("cameras") or [])
    plate = None if data.get("plate") is None else parse_plate(data["plate"], path)
    return Capture(path.resolve(), name, up_axis, float(mpu), color_space, float(fps), probe, tuple(cameras), plate=plate)


def _fps(ctx: _Ctx, data: dict) -> float:
    if data.get("fps") is None:
        log.warning("%s: no 'fps' in the manifest; assuming %g fps (write the camera's frame rate as fps)",
                    ctx.path, DEFAULT_FPS)
        return DEFAULT_FPS
    fps = ctx.get(data, "fps", "", float)
    if not fps > 0:
        raise ctx.fail("fps", f"must be a positive number, got {fps}")
    return ctx.number(data, "fps", "", *FPS_RANGE, default=DEFAULT_FPS)


def _parse_probe(ctx: _Ctx, p: dict, up_axis: str = "Y") -> Probe:
    ctx.known(p, "probe.")
    projection = ctx.get(p, "projection", "probe.", str)
    if projection not in _PROJECTIONS:
        raise ctx.fail("probe.projection", f"must be one of {', '.join(_PROJECTIONS)}, got {_short(projection)}")
    rel, frames, pattern = _probe_images(ctx, p)
    image_paths = _resolve_images(ctx.path.parent, rel)
    mb = None
    if projection == "mirrorball":
        mb = _parse_mirrorball(ctx, ctx.get(p, "mirrorball", "probe.", dict))
    pose_frames, pose_mats = _parse_poses(ctx, p.get("poses") or [])
    enc, ei = _parse_encoding(ctx, p)
    exposure = _parse_exposure(ctx, p, "probe.", Exposure())
    ex_frames, ex_overrides = _parse_exposure_frames(ctx, p.get("exposures") or [], exposure, frames)
    mask = _mask_path(ctx, p, "probe.")
    second = _parse_second_view(ctx, p.get("second_view"), frames, projection)
    return Probe(projection, image_paths, tuple(frames), pattern, mb, tuple(pose_frames), tuple(pose_mats),
                 enc, ei, exposure, ex_frames, ex_overrides, mask, up_axis, second)


def _mask_path(ctx: _Ctx, obj: dict, where: str) -> Path | None:
    """The absolute path of an optional ``mask`` field (names checked; existence at first use)."""
    mask = ctx.get(obj, "mask", where, str, required=False)
    if mask is None:
        return None
    _check_names(ctx, [mask], f"{where}mask")
    return (ctx.path.parent / mask).resolve()


def _parse_second_view(ctx: _Ctx, sv: Any, frames: Sequence[int], projection: str) -> SecondView | None:
    """``probe.second_view``: ``{images, mirrorball, probe_from_view, mask?}``, one image per probe frame."""
    if sv is None:
        return None
    where = "probe.second_view."
    if not isinstance(sv, dict):
        raise ctx.fail("probe.second_view", "must be an object {images, mirrorball, probe_from_view, mask}")
    if projection != "mirrorball":
        raise ctx.fail("probe.second_view", f"needs projection mirrorball, not {projection}")
    ctx.known(sv, where, "probe.second_view.")
    images = ctx.get(sv, "images", where, (str, list))
    if isinstance(images, list):
        if len(images) != len(frames) or not all(isinstance(v, str) and v for v in images):
            raise ctx.fail(f"{where}images", f"must list {len(frames)} image paths (one per probe frame)")
        rel = list(images)
    else:
        try:
            rel = frame_paths(images, frames)
        except (ValueError, TypeError) as e:
            raise ctx.fail(f"{where}images", str(e)) from None
    _check_names(ctx, rel if isinstance(images, list) else [rel[0], rel[-1]], f"{where}images")
    mb = _parse_mirrorball(ctx, ctx.get(sv, "mirrorball", where, dict), f"{where}mirrorball.")
    mat = ctx.matrix(ctx.get(sv, "probe_from_view", where, list), f"{where}probe_from_view")
    return SecondView(_resolve_images(ctx.path.parent, rel), mb, mat, _mask_path(ctx, sv, where))


def _parse_encoding(ctx: _Ctx, p: dict) -> tuple[str, int | None]:
    """``probe.encoding`` (canonical name; unknown ones listed) and ``probe.logc3_ei``."""
    from ..errors import SettingsError
    from .encodings import LOGC3_EXPOSURE_INDICES, canonical_encoding

    name = ctx.get(p, "encoding", "probe.", str, required=False, default="linear")
    try:
        enc = canonical_encoding(name)
    except SettingsError as e:
        raise ctx.fail("probe.encoding", str(e)) from None
    ei = ctx.get(p, "logc3_ei", "probe.", int, required=False)
    if ei is not None and enc != "arri_logc3":
        raise ctx.fail("probe.logc3_ei", f"applies to encoding arri_logc3 only, not {enc}")
    if ei is not None and ei not in LOGC3_EXPOSURE_INDICES:
        raise ctx.fail("probe.logc3_ei", f"must be one of {', '.join(map(str, LOGC3_EXPOSURE_INDICES))} (the exposure "
                                         f"indices ARRI publishes LogC3 for), got {_short(ei)}")
    return enc, ei


def _parse_exposure(ctx: _Ctx, obj: dict, where: str, base: Exposure) -> Exposure:
    """``ev_offset``, ``nd_stops`` and ``white_balance`` of ``obj`` (missing ones from ``base``)."""
    from .encodings import EV_RANGE, ND_STOPS_RANGE

    ev = ctx.number(obj, "ev_offset", where, *EV_RANGE, default=base.ev_offset)
    nd = ctx.number(obj, "nd_stops", where, *ND_STOPS_RANGE, default=base.nd_stops)
    wb = obj.get("white_balance")
    if wb is None:
        return Exposure(float(ev), float(nd), base.white_balance)
    lo, hi = WHITE_BALANCE_RANGE
    if (not isinstance(wb, list) or len(wb) != 3
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and lo <= v <= hi
                       for v in wb)):
        raise ctx.fail(f"{where}white_balance", f"must be three gains [r, g, b] in [{lo:g}, {hi:g}], got {_short(wb)}")
    return Exposure(float(ev), float(nd), tuple(float(v) for v in wb))


def _parse_exposure_frames(ctx: _Ctx, entries: Any, base: Exposure,
                           frames: Sequence[int]) -> tuple[tuple[int, ...], tuple[Exposure, ...]]:
    """``probe.exposures``: per-frame overrides ``{frame, ev_offset?, nd_stops?, white_balance?}``."""
    if not isinstance(entries, list):
        raise ctx.fail("probe.exposures", "must be a list of {frame, ev_offset, nd_stops, white_balance}")
    first, last = (frames[0], frames[-1]) if frames else (0, -1)
    have = set(frames) if len(frames) != last - first + 1 else None
    out: dict[int, Exposure] = {}
    for i, e in enumerate(entries):
        where = f"probe.exposures[{i}]."
        if not isinstance(e, dict):
            raise ctx.fail(f"probe.exposures[{i}]", "must be an object {frame, ev_offset, nd_stops, white_balance}")
        ctx.known(e, where, "probe.exposures[].")
        f = ctx.get(e, "frame", where, int)
        if not first <= f <= last or (have is not None and f not in have):
            raise ctx.fail(f"{where}frame", f"frame {_short(f)} is not one of the probe's frames ({first}..{last})")
        if f in out:
            raise ctx.fail(f"{where}frame", f"frame {f} is listed twice")
        out[f] = _parse_exposure(ctx, e, where, base)
    keys = sorted(out)
    return tuple(keys), tuple(out[k] for k in keys)


def _probe_images(ctx: _Ctx, p: dict) -> tuple[list[str], list[int], str]:
    """The probe's image paths as written (relative), its frame numbers and its pattern."""
    images = ctx.get(p, "images", "probe.", (str, list))
    fr = p.get("frames")
    if isinstance(images, list):
        if not images or not all(isinstance(s, str) for s in images):
            raise ctx.fail("probe.images", "a list of images must be non-empty strings")
        if len(images) > MAX_FRAMES:
            raise ctx.fail("probe.images", f"lists {len(images)} images; at most {MAX_FRAMES} frames")
        if fr is None:
            frames = list(range(1, len(images) + 1))
        else:
            frames = _frames(ctx, fr)
            if len(frames) != len(images):
                raise ctx.fail("probe.frames", f"covers {len(frames)} frames but probe.images lists {len(images)}")
        _check_names(ctx, images)
        return list(images), frames, images[0]
    if fr is None:
        raise ctx.fail("probe.frames", "is required with a frame pattern")
    frames = _frames(ctx, fr)
    try:
        _check_names(ctx, frame_paths(images, [frames[0], frames[-1]]))
        rel = frame_paths(images, frames)
    except (ValueError, TypeError) as e:
        raise ctx.fail("probe.images", str(e)) from None
    return rel, frames, images


def _check_names(ctx: _Ctx, names: Sequence[str], field: str = "probe.images") -> None:
    """CaptureError naming ``field`` if a path or one of its components is longer than a file
    system allows (the OS would answer ENAMETOOLONG at the first stat, as a traceback)."""
    for rel in names:
        full = os.fsencode(os.fspath(ctx.path.parent / rel))
        longest = max(full.split(b"/"), key=len)
        if len(longest) > NAME_MAX_BYTES:
            raise ctx.fail(field, f"file name {_short(os.fsdecode(longest), 40)} is {len(longest)} bytes; "
                                  f"a file name holds at most {NAME_MAX_BYTES}")
        if len(full) > PATH_MAX_BYTES:
            raise ctx.fail(field, f"path is {len(full)} bytes; at most {PATH_MAX_BYTES}")


def _resolve_images(root: Path, rel: Sequence[str]) -> tuple[Path, ...]:
    """``(root / r).resolve()`` for every path, resolving each folder once (not every frame).

    The same paths as resolving each one: a frame that is itself a symbolic link (found in
    one ``os.scandir`` of its folder) is resolved on its own; other names are appended to
    their resolved folder. ``Path.resolve`` per frame took 89 s for a million frames.
    """
    folders: dict[str, tuple[Path, frozenset[str] | None, Callable[[str], Path]]] = {}
    out = []
    for r in rel:
        head, _, name = r.rpartition(os.sep)
        if name in ("", ".", ".."):
            out.append((root / r).resolve())
            continue
        if not head and r.startswith(os.sep):  # "/x.exr": a file in the file system's root
            head = os.sep
        if head not in folders:
            key = os.path.join(os.fspath(root), head)
            folder = Path(key).resolve()
            folders[head] = (folder, _symlinks(key), _child_maker(folder))
        folder, links, child = folders[head]
        out.append((folder / name).resolve() if links is None or name in links else child(name))
    return tuple(out)


def _child_maker(folder: Path) -> Callable[[str], Path]:
    """A function ``name -> folder / name`` for plain file names, 3-4x faster where pathlib allows.

    ``folder / name`` parses ``name`` again and leaves the path's string to be built on first
    use: for a million frames that is about 6 s here, and 4 s more for the first ``os.fspath``
    (the missing-frame check). CPython <= 3.11's ``PurePath._from_parsed_parts`` builds the same
    path from parts already parsed, with its string set; the fast form is checked against
    ``folder / name`` first, and any other pathlib gets ``folder / name``.
    """
    prefix = str(folder) if str(folder).endswith(os.sep) else str(folder) + os.sep
    try:
        make = folder._from_parsed_parts  # type: ignore[attr-defined]
        drv, root, parts = folder._drv, folder._root, list(folder._parts)  # type: ignore[attr-defined]
    except AttributeError:
        return lambda name: folder / name

    def fast(name: str) -> Path:
        p = make(drv, root, parts + [name])
        p._str = prefix + name
        return p

    try:
        probe, slow = fast("frame.exr"), folder / "frame.exr"
        same = type(probe) is type(slow) and probe == slow and str(probe) == str(slow) and probe.parts == slow.parts
    except (AttributeError, TypeError):
        same = False
    return fast if same else (lambda name: folder / name)


def _symlinks(folder: str) -> frozenset[str] | None:
    """Names of the symbolic links in ``folder`` (empty if it does not exist; None if unreadable)."""
    try:
        with os.scandir(folder) as it:
            return frozenset(e.name for e in it if e.is_symlink())
    except FileNotFoundError:
        return frozenset()
    except OSError:
        return None


def _parse_mirrorball(ctx: _Ctx, m: dict, where: str = "probe.mirrorball.") -> MirrorBall:
    ctx.known(m, where, "probe.mirrorball.")
    c = ctx.get(m, "center_px", where, list)
    if len(c) != 2 or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                              for v in c):
        raise ctx.fail(f"{where}center_px", f"must be [x, y] finite numbers in pixels, got {_short(c)}")
    radius = ctx.get(m, "radius_px", where, float)
    if not radius > 0:
        raise ctx.fail(f"{where}radius_px", f"must be > 0, got {radius}")
    dor = ctx.get(m, "distance_over_radius", where, float, required=False)
    if dor is not None and not dor > 1.0:
        raise ctx.fail(f"{where}distance_over_radius", f"must be > 1 or null (orthographic), got {dor}")
    refl = m.get("reflectance", [1.0, 1.0, 1.0])
    if isinstance(refl, (int, float)) and not isinstance(refl, bool):
        refl = [refl] * 3
    if (not isinstance(refl, list) or len(refl) != 3
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and 0 < v <= 1 for v in refl)):
        raise ctx.fail(f"{where}reflectance", f"must be three numbers in (0, 1], got {_short(refl)}")
    radius_m = ctx.get(m, "radius_m", where, float, required=False)
    if radius_m is not None and not radius_m > 0:
        raise ctx.fail(f"{where}radius_m", f"must be > 0, got {radius_m}")
    return MirrorBall((float(c[0]), float(c[1])), float(radius), dor, tuple(float(v) for v in refl), radius_m)


def _parse_poses(ctx: _Ctx, poses: Any) -> tuple[list[int], list[tuple[tuple[float, ...], ...]]]:
    if not isinstance(poses, list):
        raise ctx.fail("probe.poses", "must be a list of {frame, world_from_probe}")
    pose_frames, pose_mats = [], []
    for i, pose in enumerate(poses):
        where = f"probe.poses[{i}]."
        if not isinstance(pose, dict):
            raise ctx.fail(f"probe.poses[{i}]", "must be an object {frame, world_from_probe}")
        ctx.known(pose, where, "probe.poses[].")
        pf = ctx.get(pose, "frame", where, int)
        pose_frames.append(pf)
        pose_mats.append(ctx.matrix(ctx.get(pose, "world_from_probe", where, list), where + "world_from_probe"))
    if pose_frames and any(b <= a for a, b in zip(pose_frames, pose_frames[1:])):
        raise ctx.fail("probe.poses", "frames must be strictly increasing")
    return pose_frames, pose_mats


def _parse_cameras(ctx: _Ctx, cams: Any) -> list[CameraFrame]:
    if not isinstance(cams, list):
        raise ctx.fail("cameras", "must be a list")
    cameras = []
    for i, cdata in enumerate(cams):
        where = f"cameras[{i}]."
        if not isinstance(cdata, dict):
            raise ctx.fail(f"cameras[{i}]", "must be an object")
        ctx.known(cdata, where, "cameras[].")
        vals = {k: ctx.get(cdata, k, where, float) for k in ("fx", "fy", "cx", "cy")}
        w, h = ctx.get(cdata, "width", where, int), ctx.get(cdata, "height", where, int)
        if w <= 0 or h <= 0 or vals["fx"] <= 0 or vals["fy"] <= 0:
            raise ctx.fail(f"cameras[{i}]", "width, height, fx and fy must be > 0")
        if w > _MAX_CAMERA_SIDE or h > _MAX_CAMERA_SIDE:
            raise ctx.fail(f"cameras[{i}]", f"width and height must be at most {_MAX_CAMERA_SIDE} pixels, "
                                            f"got {_short(w)}x{_short(h)}")
        rel = ctx.get(cdata, "image", where, str)
        _check_names(ctx, [rel], where + "image")
        img = (ctx.path.parent / rel).resolve()
        mat = ctx.matrix(ctx.get(cdata, "world_from_camera", where, list), where + "world_from_camera")
        cameras.append(CameraFrame(img, w, h, vals["fx"], vals["fy"], vals["cx"], vals["cy"], mat))
    return cameras


def _frames(ctx: _Ctx, fr: Any) -> list[int]:
    """The frame numbers of ``[first, last]``, refused before building when more than MAX_FRAMES."""
    if (not isinstance(fr, list) or len(fr) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) for v in fr)):
        raise ctx.fail("probe.frames", f"must be [first, last] integers, got {_short(fr)}")
    if fr[1] < fr[0]:
        raise ctx.fail("probe.frames", f"last frame {_short(fr[1])} is before the first {_short(fr[0])}")
    count = fr[1] - fr[0] + 1
    if count > MAX_FRAMES:
        raise ctx.fail("probe.frames", f"[{_short(fr[0])}, {_short(fr[1])}] is {_short(count)} frames (about "
                                       f"{_size(count * _BYTES_PER_FRAME)} to list); at most {MAX_FRAMES} per capture")
    return list(range(fr[0], fr[1] + 1))


class _DuplicateKey(Exception):
    pass


def _unique_pairs(pairs: list[tuple[str, Any]]) -> dict:
    obj: dict = {}
    for key, val in pairs:
        if key in obj:
            raise _DuplicateKey(key)
        obj[key] = val
    return obj


def _read_manifest_text(path: Path) -> str:
    """The manifest's text: a regular file, at most MANIFEST_MAX_BYTES, UTF-8 (BOM accepted)."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise CaptureError(f"{path}: manifest not found") from None
    except OSError as e:
        raise CaptureError(f"{path}: cannot read manifest ({e.strerror})") from None
    try:  # fstat before fdopen: os.fdopen refuses a directory's descriptor with IsADirectoryError
        st = os.fstat(fd)
    except OSError as e:
        os.close(fd)
        raise CaptureError(f"{path}: cannot read manifest ({e.strerror})") from None
    if not stat.S_ISREG(st.st_mode):
        os.close(fd)
        kind = _KINDS.get(stat.S_IFMT(st.st_mode), "a special file")
        raise CaptureError(f"{path}: the manifest is {kind}, not a regular file; not read")
    with os.fdopen(fd, "rb") as f:
        try:
            data = f.read(MANIFEST_MAX_BYTES + 1)
        except OSError as e:
            raise CaptureError(f"{path}: cannot read manifest ({e.strerror})") from None
    if len(data) > MANIFEST_MAX_BYTES:
        raise CaptureError(f"{path}: the manifest is larger than {MANIFEST_MAX_BYTES >> 20} MiB; not read")
    for bom, name in _OTHER_BOMS:
        if data.startswith(bom):
            raise CaptureError(f"{path}: the manifest is {name}; manifests are UTF-8 (a UTF-8 byte-order mark is "
                               f"accepted)")
    if data.startswith(_UTF8_BOM):
        data = data[len(_UTF8_BOM):]
    nul = data.find(b"\x00")
    if nul >= 0:  # JSON text never holds a raw NUL byte; UTF-16 and UTF-32 text of ASCII does
        raise CaptureError(f"{path}: the manifest is not UTF-8 (a NUL byte at offset {nul}: UTF-16 or UTF-32 "
                           f"without a byte-order mark?); manifests are UTF-8 (a UTF-8 byte-order mark is accepted)")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise CaptureError(f"{path}: the manifest is not UTF-8 (byte 0x{data[e.start]:02x} at offset {e.start}: "
                           f"latin-1 or another 8-bit encoding?); manifests are UTF-8 (a UTF-8 byte-order mark is "
                           f"accepted)") from None


def load_capture(path: str | Path) -> Capture:
    """Read and validate a capture manifest; errors name the file and the field."""
    path = Path(path)
    if path.is_dir():
        path = path / "capture.json"
    text = _read_manifest_text(path)
    try:
        data = json.loads(text, object_pairs_hook=_unique_pairs)
    except json.JSONDecodeError as e:
        raise CaptureError(f"{path}: not valid JSON (line {e.lineno}, column {e.colno}: {e.msg})") from None
    except _DuplicateKey as e:
        raise CaptureError(f"{path}: duplicate key {_short(e.args[0], 40)} in one JSON object (JSON would keep "
                           f"only the last; remove one)") from None
    except RecursionError:
        raise CaptureError(f"{path}: not a manifest: JSON nested too deeply to read") from None
    except ValueError as e:  # a number with more digits than Python converts (sys.get_int_max_str_digits)
        raise CaptureError(f"{path}: not a manifest: {_first_line(e)}") from None
    return parse_capture(data, path)


def _first_line(err: BaseException) -> str:
    """First line of an exception's message."""
    return (str(err).splitlines() or [type(err).__name__])[0]
