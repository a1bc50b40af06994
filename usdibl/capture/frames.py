"""Probe frames: loading a capture's frame, and the pixel policy for NaN, Inf and negative pixels.

The OpenImageIO reading and writing lives in :mod:`usdibl.io.images`; ``read_image``,
``write_exr``, ``write_latlong_texture`` and ``mip_chain`` are re-exported here.

Policy (explicit, counted, logged):

- ``repair`` (default): non-finite pixels (NaN, +Inf, -Inf) are replaced per channel by the
  mean of the finite pixels in their 3x3 neighbourhood (0 where there are none); negative
  values are set to 0. Nothing is clipped above: highlights are kept as they are.
- ``keep-negative``: non-finite pixels repaired as above; negative values are kept (and
  counted). Sensor read noise makes dark pixels negative; zeroing them biases every mean
  upwards by about 0.4 sigma, so averaging stages (the focal volume) use this policy.
- ``reject``: any such pixel raises :class:`~usdibl.errors.FrameError` naming the file.

Values whose magnitude exceeds :data:`FINITE_BOUND` are finite float32 numbers but no radiance
(they overflow the sums downstream): the policy treats them as non-finite (counted as ``huge``,
repaired or rejected like Inf). A probe frame whose repaired (non-finite or huge) fraction of
pixel-channels exceeds :data:`MAX_REPAIRED_FRACTION` is refused by :func:`load_probe_frame`
under every policy: repairing it would invent most of the frame (an all-NaN frame would
become a black dome).

The counts of what was changed travel with the frame (:class:`PixelReport`) and are written to
the layers' provenance, so nothing is repaired silently and nothing non-finite ever reaches a
texture, an SH coefficient or a USD attribute.
"""
from __future__ import annotations

import hashlib
import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
from scipy.ndimage import uniform_filter

from ..errors import FrameError, SettingsError
from ..io.images import (
    mip_chain,
    read_image,
    require_regular_file,
    write_exr,
    write_latlong_texture,
)
from .colour import WORKING_SPACE

__all__ = ["PixelReport", "read_image", "apply_pixel_policy", "write_exr", "write_latlong_texture", "mip_chain",
           "PIXEL_POLICIES", "FINITE_BOUND", "MAX_REPAIRED_FRACTION", "FRAME_DIGESTS",
           "load_probe_frame", "to_absolute", "check_ball_fits", "missing_frames", "check_frames_exist"]

log = logging.getLogger(__name__)
PIXEL_POLICIES = ("repair", "keep-negative", "reject")
#: Largest magnitude a pixel value may have (scene-linear radiance, the capture's units): far
#: above any real radiance (the sun is about 1.6e9 cd/m^2) and far enough below float32's
#: maximum (3.4e38) that ball reflectance divisions, 1/r^2 and SH sums cannot overflow.
FINITE_BOUND = 1e30
#: Largest fraction (0..1) of a probe frame's pixel-channels the policy may repair (non-finite
#: or beyond FINITE_BOUND) before the frame is refused: past half, the repaired frame is
#: mostly invented from its few finite pixels.
MAX_REPAIRED_FRACTION = 0.5
#: Decoded values in (-DECODE_BLACK_SNAP, 0) are the float32 rounding of a curve's black code
#: (LogC3's 0.0928 stored as float32 decodes to -1.6e-10), not sensor noise: they are set to 0
#: before the pixel policy counts negatives. 1e-6 scene-linear is 17 stops below 18 % grey,
#: beneath any camera's noise floor (and 1e-6 cd/m^2 for PQ).
DECODE_BLACK_SNAP = 1e-6


@dataclass(frozen=True)
class PixelReport:
    """What the pixel policy changed in one image (counts of pixel-channels)."""

    nan: int = 0
    pos_inf: int = 0
    neg_inf: int = 0
    negative: int = 0
    huge: int = 0  #: finite values beyond FINITE_BOUND in magnitude (repaired like Inf)

    @property
    def total(self) -> int:
        return self.nan + self.pos_inf + self.neg_inf + self.negative + self.huge

    @property
    def repaired(self) -> int:
        """Pixel-channels replaced from their neighbours (non-finite or huge)."""
        return self.nan + self.pos_inf + self.neg_inf + self.huge

    def __add__(self, other: "PixelReport") -> "PixelReport":
        return PixelReport(self.nan + other.nan, self.pos_inf + other.pos_inf,
                           self.neg_inf + other.neg_inf, self.negative + other.negative, self.huge + other.huge)

    def as_dict(self) -> dict[str, int]:
        """The counts; ``huge`` only when non-zero (provenance bytes of ordinary frames unchanged)."""
        d = {"nan": self.nan, "pos_inf": self.pos_inf, "neg_inf": self.neg_inf, "negative": self.negative}
        if self.huge:
            d["huge"] = self.huge
        return d


def apply_pixel_policy(image: np.ndarray, policy: str = "repair",
                       source: str = "<array>") -> tuple[np.ndarray, PixelReport]:
    """Apply the pixel policy; returns a new float32 array (the input is not modified).

    Raises :class:`~usdibl.errors.SettingsError` (a ``ValueError``) for an unknown policy and
    :class:`FrameError` naming ``source`` under the ``reject`` policy.
    """
    if policy not in PIXEL_POLICIES:
        raise SettingsError(f"pixel policy must be one of {PIXEL_POLICIES}, got {policy!r}")
    img = np.asarray(image, dtype=np.float32)
    if img.size == 0:
        return img, PixelReport()
    lo, hi = float(img.min()), float(img.max())  # NaN propagates: two passes, no bool arrays
    if lo >= 0.0 and hi <= FINITE_BOUND:
        return img, PixelReport()
    if lo >= -FINITE_BOUND and hi <= FINITE_BOUND:  # all finite, some negative: one pass (H1's bench: 98 -> 15 ms)
        return _negatives_only(img, policy, source)
    finite = np.abs(img) <= FINITE_BOUND  # False for NaN, +-Inf and huge values
    all_finite = bool(finite.all())
    negative = (img < 0) if all_finite else (img < 0) & finite
    n_neg = int(np.count_nonzero(negative))
    if all_finite and n_neg == 0:
        return img, PixelReport()
    nan = int(np.count_nonzero(np.isnan(img)))
    pos_inf = int(np.count_nonzero(np.isposinf(img)))
    neg_inf = int(np.count_nonzero(np.isneginf(img)))
    huge = int(img.size - np.count_nonzero(finite)) - nan - pos_inf - neg_inf
    report = PixelReport(nan=nan, pos_inf=pos_inf, neg_inf=neg_inf, negative=n_neg, huge=huge)
    if policy == "reject":
        raise FrameError(f"{source}: {report.nan} NaN, {report.pos_inf} +Inf, {report.neg_inf} -Inf, "
                         f"{report.huge} beyond {FINITE_BOUND:g} and {report.negative} negative pixel values "
                         f"(pixel policy 'reject')")
    out = img.copy()
    if not all_finite:
        bad = ~finite
        w = finite.astype(np.float64)
        vals = np.where(finite, img, 0.0).astype(np.float64)
        # 3x3 mean of finite neighbours, per channel (normalised convolution)
        num = uniform_filter(vals, size=(3, 3, 1), mode="nearest")
        den = uniform_filter(w, size=(3, 3, 1), mode="nearest")
        fill = np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0)
        out[bad] = fill[bad].astype(np.float32)
    if policy == "repair":
        np.maximum(out, 0.0, out=out)
    log.info("%s: repaired %d NaN, %d +Inf, %d -Inf, %d beyond %g; %s %d negative pixel values", source,
             report.nan, report.pos_inf, report.neg_inf, report.huge, FINITE_BOUND,
             "zeroed" if policy == "repair" else "kept", report.negative)
    return out, report


#: Digest choices of :func:`load_probe_frame`: a blake2b-128 of the file's bytes, or none
#: (the bytes are not read twice; for callers that key frames by path and mtime instead).
FRAME_DIGESTS = ("blake2b", "none")


def _negatives_only(img: np.ndarray, policy: str, source: str) -> tuple[np.ndarray, PixelReport]:
    """The policy for a finite frame whose only flaw is negative values (no repair pass)."""
    n_neg = int(np.count_nonzero(img < 0))
    report = PixelReport(negative=n_neg)
    if policy == "reject":
        raise FrameError(f"{source}: 0 NaN, 0 +Inf, 0 -Inf, 0 beyond {FINITE_BOUND:g} and {n_neg} negative pixel values "
                         f"(pixel policy 'reject')")
    out = np.maximum(img, np.float32(0.0)) if policy == "repair" else img.copy()
    log.info("%s: repaired 0 NaN, 0 +Inf, 0 -Inf, 0 beyond %g; %s %d negative pixel values", source, FINITE_BOUND,
             "zeroed" if policy == "repair" else "kept", n_neg)
    return out, report


def load_probe_frame(capture, index: int, policy: str = "repair", working_space: str = WORKING_SPACE,
                     expected: tuple[int, int] | None = None,
                     digest: str = "blake2b") -> tuple[np.ndarray, PixelReport, str]:
    """Read probe frame ``index`` of a capture: pixels in the working space, what the pixel
    policy changed, and a digest of the file's bytes.

    In order: the manifest's ``probe.encoding`` is decoded to scene-linear (in the camera's
    gamut), the frame's :class:`~usdibl.capture.manifest.Exposure` (EV offset, ND stops,
    white balance) is applied, then the pixel policy, then the conversion to
    ``working_space`` (from the encoding's own gamut where it has one, else from the
    manifest's ``color_space``). A linear frame with no exposure fields is read unchanged.

    ``digest`` is ``"blake2b"`` (default: ``"blake2b:<32 hex>"`` of the file's bytes) or
    ``"none"`` (the bytes are not read for it; the string ``"none"`` is returned).

    Raises :class:`FrameError` naming the file if it is missing or unreadable, or if its size
    differs from ``expected`` (height, width); :class:`SettingsError` for an unknown ``digest``.
    """
    from .colour import canonical_name, convert

    if digest not in FRAME_DIGESTS:
        raise SettingsError(f"frame digest must be one of {FRAME_DIGESTS}, got {digest!r}")
    path = capture.probe.images[index]
    require_regular_file(path, f"frame {capture.probe.frames[index]}")
    digest = _file_digest(path, capture.probe.frames[index]) if digest == "blake2b" else "none"
    img = read_image(path, layout="radiance")
    if expected is not None and img.shape[:2] != tuple(expected):
        raise FrameError(f"{path}: frame is {img.shape[1]}x{img.shape[0]} but the sequence is "
                         f"{expected[1]}x{expected[0]}")
    img, gamut = to_absolute(img, capture.probe, capture.probe.frames[index])
    if gamut is None and getattr(capture.probe, "encoding", "linear") != "linear":
        gamut = _display_primaries(capture.color_space)
    img, report = apply_pixel_policy(img, policy, str(path))
    _refuse_mostly_repaired(report, img.size, path, capture.probe.frames[index])
    if gamut is not None:
        from .encodings import to_working_space

        return to_working_space(img, gamut, working_space).astype(np.float32), report, digest
    src_space = canonical_name(capture.color_space)
    if src_space != canonical_name(working_space):
        img = convert(img, src_space, working_space)
    return img, report, digest


def to_absolute(img: np.ndarray, probe, frame: int) -> tuple[np.ndarray, str | None]:
    """Decode ``probe.encoding`` and apply ``frame``'s exposure: (scene-linear float32 in the
    camera gamut, that gamut's colour-science name or None for the manifest's ``color_space``).

    The input is returned as it is for linear frames without exposure fields.
    """
    from .encodings import decode, encoding, normalise_exposure

    name = getattr(probe, "encoding", "linear")
    gamut = None
    if name != "linear":  # colour-science is imported only for encoded frames
        gamut = encoding(name).gamut
        img = decode(img, name, working_space=None, logc3_ei=probe.logc3_ei)
        img[(img < 0) & (img > -DECODE_BLACK_SNAP)] = 0.0
    exposure = probe.exposure_of(frame) if hasattr(probe, "exposure_of") else None
    if exposure is not None and not exposure.is_identity:
        img = normalise_exposure(img, exposure.ev_offset, exposure.nd_stops, exposure.white_balance)
    return img, gamut


def _display_primaries(color_space: str) -> str | None:
    """The colour-science gamut of a frame whose curve (``srgb``) the encoding already undid:
    None where ``color_space`` is linear (converted by OpenColorIO as usual), else the sRGB
    primaries (a display space such as srgb_rec709_scene would apply the curve twice)."""
    from .colour import colour_science_name

    return None if colour_science_name(color_space) is not None else "ITU-R BT.709"


def _file_digest(path: Path, frame: int) -> str:
    """``blake2b:<hex>`` (16-byte digest) of a frame file's bytes; FrameError naming it if unreadable."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise FrameError(f"{path}: frame {frame} not found") from None
    except OSError as e:
        raise FrameError(f"{path}: cannot read frame {frame} ({e.strerror})") from None
    return "blake2b:" + hashlib.blake2b(data, digest_size=16).hexdigest()


def _refuse_mostly_repaired(report: PixelReport, size: int, path: Path, frame: int) -> None:
    """FrameError when the policy repaired more than MAX_REPAIRED_FRACTION of a frame."""
    if size and report.repaired > MAX_REPAIRED_FRACTION * size:
        raise FrameError(f"{path}: frame {frame} has {report.repaired} of {size} pixel values non-finite or beyond "
                         f"{FINITE_BOUND:g} ({report.nan} NaN, {report.pos_inf} +Inf, {report.neg_inf} -Inf, "
                         f"{report.huge} huge): more than {MAX_REPAIRED_FRACTION:.0%} to repair; not used")


def missing_frames(capture, indices: Sequence[int] | None = None, show: int = 5) -> tuple[list[Path], int]:
    """The first ``show`` probe frames (of ``indices``, default all) that are not regular files,
    and how many are missing in all.

    One ``os.scandir`` per folder, not a ``stat`` per frame: a million frames are checked in
    about a second. A folder that cannot be listed is checked frame by frame.
    """
    images = capture.probe.images
    indices = range(len(images)) if indices is None else indices
    listed: dict[str, dict[str, bool | None] | None] = {}
    first: list[Path] = []
    count = 0
    for i in indices:
        folder, _, name = os.fspath(images[i]).rpartition(os.sep)
        if folder not in listed:
            listed[folder] = _regular_files(folder or os.sep)
        names = listed[folder]
        ok = names.get(name) if names is not None else None
        if ok is None:
            ok = images[i].is_file() if names is None or name in names else False
        if not ok:
            count += 1
            if len(first) < show:
                first.append(images[i])
    return first, count


def _regular_files(folder: str) -> dict[str, bool | None] | None:
    """name -> is a regular file (None for symbolic links: followed by the caller); None if unlistable."""
    try:
        with os.scandir(folder) as it:
            return {e.name: (None if e.is_symlink() else e.is_file(follow_symlinks=False)) for e in it}
    except FileNotFoundError:
        return {}
    except OSError:
        return None


def check_frames_exist(capture, indices: Sequence[int] | None = None) -> None:
    """FrameError naming the first missing probe frame, the next few and the count, if any is missing."""
    first, count = missing_frames(capture, indices)
    if count:
        more = f" (and {count - 1} more: {', '.join(p.name for p in first[1:])}" if count > 1 else ""
        more += ", ...)" if count > len(first) else (")" if count > 1 else "")
        raise FrameError(f"{first[0]}: frame not found{more} (capture {capture.path})")


def check_ball_fits(capture, shape: tuple[int, int]) -> None:
    """FrameError if the manifest's mirror ball does not lie inside a (height, width) frame."""
    mb = capture.probe.mirrorball
    h, w = shape
    cx, cy, r = mb.center_px[0], mb.center_px[1], mb.radius_px
    if cx - r < -0.5 or cy - r < -0.5 or cx + r > w + 0.5 or cy + r > h + 0.5:
        raise FrameError(f"{capture.probe.images[0]}: the mirror ball (centre {mb.center_px}, radius {r} px) "
                         f"does not fit in the {w}x{h} frame (field probe.mirrorball in {capture.path})")
