"""Exposure brackets to linear HDR: the merge (colour-hdri) and its own quality figures.

Most sets are still shot as bracketed stills: the same view at several exposure times, each
an 8- or 16-bit display-encoded image. :func:`merge_brackets` turns them into one linear
radiance image with colour-hdri's ``image_stack_to_HDRI`` (Debevec and Malik's weighted
mean of the linearised brackets, each divided by its exposure, with the hat weighting
``weighting_function_Debevec1997``; the shortest bracket keeps full weight in its highlights
and the longest in its shadows, so nothing is left unweighted).

The camera response (encoded value -> linear) is one of:

- ``"linear"`` (raw or linear TIFF), ``"srgb"`` (IEC 61966-2-1, what JPEGs from most cameras
  approximate), ``"gamma G"`` (a pure power, e.g. ``"gamma 2.2"``), or any encoding of
  :mod:`usdibl.capture.encodings`, tabulated at :data:`RESPONSE_SAMPLES` code values;
- ``"recover"``: recovered from the brackets themselves (colour-hdri's
  ``camera_response_functions_Debevec1997``); the radiance is then known up to one scale
  (the curve is normalised to 1 at white);
- an (N, 3) array: the response table itself.

Camera raw (DNG, CR2/CR3, NEF, ARW, RAF, ORF, RW2, ...: :data:`RAW_EXTENSIONS`) is read with
rawpy (LibRaw) for a linear response (:func:`read_raw`): demosaiced (AHD), no gamma
(``gamma=(1, 1)``), no histogram auto-brightening (``no_auto_bright``), highlights clipped
(a saturated channel stays at 1 and is counted), the camera's as-shot white balance or the
gains given, linear Rec.709/sRGB primaries (``lin_rec709_scene``), the sensor's orientation
(``user_flip=0``: a ball's calibration is in sensor pixels), 16 bits; 1.0 is the sensor's
white level above its black level (times the white-balance gain, normalised by LibRaw to
at least 1 per channel). The exposure comes from the raw's own metadata (shutter, aperture,
ISO). Raw brackets merge with the ``"linear"`` response.

Exposures are relative exposures ``t * (ISO / 100) / N^2`` (seconds at f/1 and ISO 100):
from the files' EXIF (ExposureTime, FNumber, ISO; :func:`bracket_exposure`) or given. The
merged radiance is in encoded-linear units per unit exposure; :mod:`usdibl.capture.encodings`'
``normalise_exposure`` (EV offset, ND stops) brings it to absolute units.

Quality figures (:class:`MergeResult`):

- ``clipped_fraction``: pixels saturated (any channel at or above :data:`CLIP_LEVEL`) even in
  the shortest bracket: their radiance is a lower bound;
- ``dark_fraction``: pixels at or below :data:`DARK_LEVEL` even in the longest bracket;
- ``bracket_clipped``: each bracket's saturated fraction;
- ghosting: where two brackets adjacent in exposure are both well exposed (encoded value in
  :data:`WELL_EXPOSED`), their radiance estimates (linearised, divided by the exposure) must
  agree; ``ghost_median`` is the median relative disagreement of the luminance over those
  pixels (a few per cent from 8-bit quantisation; much more means a wrong response or wrong
  exposures) and ``ghost_fraction`` the fraction that disagree by more than
  :data:`GHOST_TOLERANCE` (something moved between brackets).

References
----------
.. [1] Debevec, P. E., Malik, J. (1997). Recovering high dynamic range radiance maps from
   photographs. SIGGRAPH 97.
.. [2] Banterle, F., Artusi, A., Debattista, K., Chalmers, A. (2011). Advanced High Dynamic
   Range Imaging. CRC Press.
"""
from __future__ import annotations

import logging
import math
import os
import re
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from ..errors import FrameError, SettingsError

__all__ = ["MergeResult", "merge_brackets", "merge_files", "read_bracket", "read_raw", "bracket_exposure",
           "response_table", "RAW_EXTENSIONS",
           "CLIP_LEVEL", "DARK_LEVEL", "WELL_EXPOSED", "GHOST_TOLERANCE", "RESPONSE_SAMPLES",
           "RECOVER_SAMPLES", "MAX_BRACKETS"]

log = logging.getLogger(__name__)

#: Encoded value at or above which a channel is saturated: 254.5 / 255, so an 8-bit 255 and a
#: 16-bit 65 000 both count and 254 does not.
CLIP_LEVEL = 254.5 / 255.0
#: Encoded value at or below which a channel holds no signal: 0.5 / 255 (an 8-bit 0).
DARK_LEVEL = 0.5 / 255.0
#: Encoded values where a bracket is trusted for the ghosting test: above the last 8-bit
#: codes whose quantisation step is more than 3 % of the linear value (sRGB code 38 = 0.15),
#: below the shoulder where cameras roll highlights off (0.9).
WELL_EXPOSED = (0.15, 0.9)
#: Relative luminance disagreement of two well-exposed brackets beyond which a pixel counts
#: as a ghost: 8-bit quantisation alone stays under 6 % in WELL_EXPOSED; 15 % is motion or a
#: light that changed.
GHOST_TOLERANCE = 0.15
#: Code values a named response is tabulated at (colour-hdri interpolates the table
#: linearly): 4096 keeps the table's interpolation error under 1e-6 relative for sRGB.
RESPONSE_SAMPLES = 4096
#: Pixel samples (Grossberg and Nayar's histogram sampling) the response recovery solves for:
#: Debevec and Malik need N (P - 1) > 255 for 256 codes and P brackets; 200 over-determines
#: it for 3 or more brackets while keeping the least-squares system about 1000 x 460
#: (colour-hdri's default of 1000 samples takes a minute on two cores).
RECOVER_SAMPLES = 200
#: Most brackets one merge takes: 64 is beyond any camera's bracketing (9 is common).
MAX_BRACKETS = 64
#: File name endings read as camera raw through rawpy (LibRaw's common formats); other files
#: go through OpenImageIO.
RAW_EXTENSIONS = frozenset({".dng", ".cr2", ".cr3", ".crw", ".nef", ".nrw", ".arw", ".srf", ".sr2", ".raf", ".orf",
                            ".rw2", ".pef", ".srw", ".3fr", ".fff", ".iiq", ".erf", ".kdc", ".mos", ".mrw", ".x3f",
                            ".rwl", ".raw"})
#: LibRaw's 16-bit output full scale (the white level after black subtraction and white balance).
_RAW_FULL_SCALE = 65535.0
#: Raw value (any channel, 1 = white level) from which a demosaiced pixel is taken as clipped
#: in every channel: demosaicing (AHD) interpolates each channel from its neighbours' colour
#: differences, so a neighbour's clipped green bends this pixel's red (measured 3 % at a green
#: of 0.995 on a synthetic DNG). Such pixels are set to 1 so the merge gives them no weight.
RAW_NEAR_CLIP = 0.98
#: Pixels around a near-clipped one that demosaicing reaches (AHD's 5x5 support): 2.
RAW_CLIP_DILATION = 2
_GAMMA = re.compile(r"^\s*gamma\s*[:=]?\s*([0-9.]+)\s*$", re.IGNORECASE)
_ISO_REFERENCE = 100.0


@dataclass(frozen=True)
class MergeResult:
    """A merged HDR image and what the merge measured."""

    radiance: np.ndarray                 # (H, W, 3) float32, linear, per unit exposure
    exposures: tuple[float, ...]         # as used, ascending
    response: str
    clipped_fraction: float
    dark_fraction: float
    bracket_clipped: tuple[float, ...]
    ghost_median: float
    ghost_fraction: float
    ghost_map: np.ndarray                # (H, W) bool: pixels where adjacent brackets disagree
    overlap_pixels: int                  # pixels the ghosting test could compare

    def as_dict(self) -> dict:
        return {"exposures": list(self.exposures), "response": self.response,
                "clipped_fraction": round(self.clipped_fraction, 6), "dark_fraction": round(self.dark_fraction, 6),
                "bracket_clipped": [round(v, 6) for v in self.bracket_clipped],
                "ghost_median": round(self.ghost_median, 6), "ghost_fraction": round(self.ghost_fraction, 6),
                "overlap_pixels": self.overlap_pixels}

    def describe(self) -> str:
        return (f"{len(self.exposures)} brackets ({self.response} response): {100 * self.clipped_fraction:.2f}% "
                f"clipped in the shortest, {100 * self.dark_fraction:.2f}% black in the longest; brackets agree to "
                f"{100 * self.ghost_median:.1f}% (median), {100 * self.ghost_fraction:.2f}% of the overlap "
                f"disagrees by more than {100 * GHOST_TOLERANCE:.0f}% (ghosts)")


def response_table(response: str | np.ndarray, samples: int = RESPONSE_SAMPLES) -> tuple[np.ndarray, str]:
    """(N, 3) response table (encoded value i / (N - 1) -> linear) and its name.

    Raises SettingsError for an unknown name, a bad gamma or a table that is not (N, 3)
    finite and non-decreasing.
    """
    if not isinstance(response, str):
        t = np.asarray(response, dtype=np.float64)
        if t.ndim == 1:
            t = np.repeat(t[:, None], 3, axis=1)
        if t.ndim != 2 or t.shape[1] != 3 or len(t) < 2 or not np.all(np.isfinite(t)) or np.any(np.diff(t, axis=0) < 0):
            raise SettingsError(f"a response table must be (N, 3) finite, non-decreasing values, got shape {t.shape}")
        return t, "table"
    z = np.linspace(0.0, 1.0, samples)
    m = _GAMMA.match(response)
    if m:
        g = float(m.group(1))
        if not 0.1 <= g <= 10:
            raise SettingsError(f"response gamma must be in [0.1, 10], got {g:g}")
        lin = z ** g
    else:
        from .encodings import decode

        lin = decode(z, response, working_space=None).astype(np.float64)
    return np.repeat(lin[:, None], 3, axis=1), response


def bracket_exposure(exposure_time: float | None, f_number: float | None = None, iso: float | None = None,
                     source: str = "bracket") -> float:
    """Relative exposure ``t * (ISO / 100) / N^2``; a missing f-number counts as f/1 and a
    missing ISO as 100 (same for every bracket, so only the ratios matter)."""
    if exposure_time is None or not exposure_time > 0 or not math.isfinite(exposure_time):
        raise FrameError(f"{source}: no exposure time (EXIF ExposureTime); give the exposures explicitly")
    n = f_number if f_number and f_number > 0 else 1.0
    s = iso if iso and iso > 0 else _ISO_REFERENCE
    return float(exposure_time) * (float(s) / _ISO_REFERENCE) / (float(n) ** 2)


def read_bracket(path: str | os.PathLike) -> tuple[np.ndarray, float | None]:
    """An encoded bracket as (H, W, 3) float in [0, 1] and its EXIF exposure (None without one).

    Integer images are normalised by their type's maximum (OpenImageIO's float conversion);
    float images are taken as they are (a linear TIFF from a raw converter).
    """
    import OpenImageIO as oiio

    from ..io.images import one_line, require_regular_file
    from .discover import read_header

    require_regular_file(path, "bracket")
    buf = oiio.ImageBuf(os.fspath(path))
    pixels = buf.get_pixels(oiio.FLOAT)
    if buf.has_error or pixels is None:
        raise FrameError(f"{os.fspath(path)}: cannot read bracket ({one_line(buf.geterror()) or 'unknown format'})")
    img = np.asarray(pixels, dtype=np.float32).reshape(buf.spec().height, buf.spec().width, -1)
    if img.shape[2] == 1:
        img = np.repeat(img, 3, axis=2)
    elif img.shape[2] < 3:
        raise FrameError(f"{os.fspath(path)}: a bracket needs 1 or 3+ channels, got {img.shape[2]}")
    h = read_header(path)
    exp = None if h.exposure_time is None else bracket_exposure(h.exposure_time, h.f_number, h.iso, os.fspath(path))
    return np.ascontiguousarray(img[..., :3]), exp


def read_raw(path: str | os.PathLike, white_balance: str | Sequence[float] = "camera"
             ) -> tuple[np.ndarray, float | None]:
    """A camera raw frame as linear (H, W, 3) float32 in [0, 1] and its exposure (None without
    a shutter time in its metadata); see the module notes for the LibRaw parameters.

    ``white_balance``: ``"camera"`` (as shot), ``"daylight"`` (the camera's daylight
    multipliers) or three or four gains (R, G, B[, G2]) applied to the raw channels.
    Raises :class:`FrameError` naming the file if LibRaw cannot read it.
    """
    import rawpy

    from ..io.images import require_regular_file

    require_regular_file(path, "raw frame")
    kw = _raw_white_balance(white_balance)
    try:
        with rawpy.imread(os.fspath(path)) as raw:
            rgb = raw.postprocess(gamma=(1, 1), no_auto_bright=True, output_bps=16, user_flip=0,
                                  output_color=rawpy.ColorSpace.sRGB, demosaic_algorithm=rawpy.DemosaicAlgorithm.AHD,
                                  highlight_mode=rawpy.HighlightMode.Clip, **kw)
            other = raw.other
    except (rawpy.LibRawError, OSError, ValueError) as e:
        raise FrameError(f"{os.fspath(path)}: cannot read camera raw ({type(e).__name__}: {e})") from None
    img = (np.asarray(rgb, dtype=np.float32) / np.float32(_RAW_FULL_SCALE))[..., :3]
    shutter = float(other.shutter_speed or 0.0)
    exp = None
    if shutter > 0 and math.isfinite(shutter):
        exp = bracket_exposure(shutter, float(other.aperture or 0.0) or None, float(other.iso_speed or 0.0) or None,
                               os.fspath(path))
    return np.ascontiguousarray(img), exp


def _saturate_near_clip(img: np.ndarray) -> np.ndarray:
    """A raw bracket with every pixel within RAW_CLIP_DILATION of a channel at RAW_NEAR_CLIP
    or above set to 1 in all channels (saturated: no weight in the merge, counted as clipped)."""
    from scipy.ndimage import binary_dilation

    near = np.any(img >= RAW_NEAR_CLIP, axis=2)
    if not near.any():
        return img
    near = binary_dilation(near, structure=np.ones((3, 3), bool), iterations=RAW_CLIP_DILATION)
    out = img.copy()
    out[near] = 1.0
    return out


def _raw_white_balance(white_balance: str | Sequence[float]) -> dict:
    """rawpy postprocess arguments for a white-balance choice (SettingsError for a bad one)."""
    if isinstance(white_balance, str):
        if white_balance == "camera":
            return {"use_camera_wb": True}
        if white_balance == "daylight":
            return {"use_camera_wb": False, "use_auto_wb": False}
        raise SettingsError(f"raw white balance must be 'camera', 'daylight' or 3-4 gains, got {white_balance!r}")
    gains = [float(g) for g in white_balance]
    if len(gains) not in (3, 4) or not all(math.isfinite(g) and g > 0 for g in gains):
        raise SettingsError(f"raw white-balance gains must be 3 or 4 positive numbers, got {list(white_balance)}")
    if len(gains) == 3:
        gains.append(gains[1])
    return {"use_camera_wb": False, "use_auto_wb": False, "user_wb": gains}


def _check_inputs(images: Sequence[np.ndarray], exposures: Sequence[float]) -> tuple[list[np.ndarray], np.ndarray]:
    if not 1 <= len(images) <= MAX_BRACKETS:
        raise SettingsError(f"a merge takes 1 to {MAX_BRACKETS} brackets, got {len(images)}")
    if len(exposures) != len(images):
        raise SettingsError(f"{len(images)} brackets but {len(exposures)} exposures")
    exp = np.asarray(exposures, dtype=np.float64)
    if not np.all(np.isfinite(exp)) or np.any(exp <= 0):
        raise SettingsError(f"exposures must be positive numbers, got {list(exposures)}")
    if len(set(exp.tolist())) != len(exp):
        raise SettingsError(f"two brackets have the same exposure ({list(exposures)}): a merge needs distinct ones")
    imgs = [np.asarray(i, dtype=np.float64) for i in images]
    shape = imgs[0].shape
    if len(shape) != 3 or shape[2] != 3 or any(i.shape != shape for i in imgs):
        raise SettingsError(f"brackets must all be (H, W, 3) of one size, got {[i.shape for i in imgs]}")
    order = np.argsort(exp)
    return [np.clip(imgs[i], 0.0, 1.0) for i in order], exp[order]


def merge_brackets(images: Sequence[np.ndarray], exposures: Sequence[float], response: str | np.ndarray = "srgb",
                   ) -> MergeResult:
    """Merge encoded brackets into linear radiance (see the module notes).

    Parameters
    ----------
    images : sequence of (H, W, 3) arrays
        Encoded values in [0, 1] (8-bit / 255, 16-bit / 65535), any order.
    exposures : sequence of float
        Each bracket's relative exposure (:func:`bracket_exposure`), same order as ``images``.
    response : str or array
        The camera response (module notes).

    Returns
    -------
    MergeResult
    """
    from colour.utilities import ColourWarning
    from colour_hdri import Image, ImageStack, image_stack_to_HDRI
    from colour_hdri.utilities import Metadata

    imgs, exp = _check_inputs(images, exposures)
    if isinstance(response, str) and response == "recover":
        table, name = _recover_response(imgs, exp), "recovered (Debevec 1997)"
    else:
        table, name = response_table(response)
    stack = ImageStack()
    for img, e in zip(imgs, exp):
        # f/1, ISO 12.5: colour-hdri's average luminance k N^2 / (t S) with k = 12.5 is then
        # 1 / t, so each bracket is divided by its exposure exactly
        stack.append(Image(data=img, metadata=Metadata(f_number=1.0, exposure_time=float(e), iso=12.5)))
    with np.errstate(invalid="ignore", divide="ignore"), warnings.catch_warnings():
        # colour-hdri warns for every bracket holding 0s (an 8-bit black); DARK_LEVEL counts them
        warnings.simplefilter("ignore", ColourWarning)
        hdr = np.asarray(image_stack_to_HDRI(stack, camera_response_functions=table), dtype=np.float64)
    ghost_median, ghost_fraction, ghost_map, overlap = _ghosting(imgs, exp, table)
    bracket_clipped = tuple(float(np.mean(np.any(i >= CLIP_LEVEL, axis=2))) for i in imgs)
    result = MergeResult(hdr.astype(np.float32), tuple(float(e) for e in exp), name, bracket_clipped[0],
                         float(np.mean(np.all(imgs[-1] <= DARK_LEVEL, axis=2))), bracket_clipped, ghost_median,
                         ghost_fraction, ghost_map, overlap)
    log.info("merge: %s", result.describe())
    return result


def _linearise(img: np.ndarray, table: np.ndarray) -> np.ndarray:
    z = np.linspace(0.0, 1.0, len(table))
    return np.stack([np.interp(img[..., c], z, table[:, c]) for c in range(3)], axis=-1)


def _ghosting(imgs: list[np.ndarray], exp: np.ndarray, table: np.ndarray) -> tuple[float, float, np.ndarray, int]:
    """Median relative disagreement, ghost fraction, ghost map and compared-pixel count."""
    from .colour import luminance_weights

    wts = luminance_weights()
    lo, hi = WELL_EXPOSED
    shape = imgs[0].shape[:2]
    ghost = np.zeros(shape, dtype=bool)
    rel_all = []
    for a, b, ea, eb in zip(imgs, imgs[1:], exp, exp[1:]):
        both = np.all((a >= lo) & (a <= hi), axis=2) & np.all((b >= lo) & (b <= hi), axis=2)
        if not both.any():
            continue
        la = _linearise(a[both], table) @ wts / ea
        lb = _linearise(b[both], table) @ wts / eb
        rel = np.abs(la - lb) / np.maximum(0.5 * (la + lb), 1e-30)
        rel_all.append(rel)
        g = np.zeros(shape, dtype=bool)
        g[both] = rel > GHOST_TOLERANCE
        ghost |= g
    if not rel_all:
        log.warning("merge: no pixel is well exposed in two adjacent brackets; ghosting not measured")
        return math.nan, math.nan, ghost, 0
    rel = np.concatenate(rel_all)
    return float(np.median(rel)), float(np.mean(rel > GHOST_TOLERANCE)), ghost, int(rel.size)


def _recover_response(imgs: list[np.ndarray], exp: np.ndarray) -> np.ndarray:
    from colour_hdri import Image, ImageStack, camera_response_functions_Debevec1997
    from colour_hdri.utilities import Metadata

    if len(imgs) < 2:
        raise SettingsError("recovering the response needs at least 2 brackets")
    stack = ImageStack()
    for img, e in zip(imgs, exp):
        stack.append(Image(data=img, metadata=Metadata(f_number=1.0, exposure_time=float(e), iso=12.5)))
    with np.errstate(invalid="ignore", divide="ignore"):
        crf = np.asarray(camera_response_functions_Debevec1997(
            stack, sampling_function_kwargs={"samples": RECOVER_SAMPLES}), dtype=np.float64)
    crf = np.maximum.accumulate(np.where(np.isfinite(crf), crf, 0.0), axis=0)
    return crf


def merge_files(paths: Sequence[str | os.PathLike], exposures: Sequence[float] | None = None,
                response: str | np.ndarray | None = None, white_balance: str | Sequence[float] = "camera") -> MergeResult:
    """Read brackets (JPEG, PNG, TIFF, ... or camera raw) and merge them; exposures from EXIF
    (raw: its metadata) when not given.

    ``response`` defaults to ``"linear"`` for camera raw and ``"srgb"`` otherwise; raw with
    any other response, or raw mixed with other files, is a SettingsError. ``white_balance``
    is for raw brackets (:func:`read_raw`).
    """
    is_raw = [Path(p).suffix.lower() in RAW_EXTENSIONS for p in paths]
    if any(is_raw) and not all(is_raw):
        raise SettingsError(f"brackets mix camera raw and other files ({os.fspath(paths[is_raw.index(False)])}): "
                            f"merge one kind")
    if response is None:
        response = "linear" if any(is_raw) else "srgb"
    elif any(is_raw) and not (isinstance(response, str) and response == "linear"):
        raise SettingsError(f"camera raw is linear (LibRaw, no gamma): its response is 'linear', not {response!r}")
    read = [read_raw(p, white_balance) if raw else read_bracket(p) for p, raw in zip(paths, is_raw)]
    if any(is_raw) and len(read) > 1:
        read = [(_saturate_near_clip(img), e) for img, e in read]
    if exposures is None:
        missing = [os.fspath(p) for p, (_, e) in zip(paths, read) if e is None]
        if missing:
            raise FrameError(f"{missing[0]}: no EXIF exposure time ({len(missing)} of {len(paths)} brackets); "
                             f"give the exposures explicitly")
        exposures = [e for _, e in read]
    log.info("merging %d brackets: %s", len(paths), ", ".join(Path(p).name for p in paths))
    return merge_brackets([img for img, _ in read], exposures, response)
