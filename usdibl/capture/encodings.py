"""Camera encodings to scene-linear: log curves, PQ and HLG, and exposure normalisation.

Camera footage arrives encoded (ARRI LogC3/LogC4, Sony S-Log3, RED Log3G10, Canon Log, PQ,
HLG, ...) in the camera's own gamut. :func:`decode` applies the encoding's inverse transfer
function from colour-science (``colour.models``) and, unless told not to, converts the
camera gamut to the capture's linear working space with ``colour.RGB_to_RGB`` (CAT02 where the
white points differ). :func:`normalise_exposure` then scales a frame by its EV offset, ND
filter and white-balance gains so a pulled or bracketed sequence lands in absolute units.

Encodings are selected by name (:data:`ENCODINGS`; case, spaces, dashes and dots are ignored,
so ``"ARRI LogC3"``, ``"arri-logc3"`` and ``"arri_logc3"`` are one encoding).

What each decode returns (colour-science's conventions):

- the log curves: scene-linear reflectance, 18 % grey = 0.18 (LogC3 as "Linear Scene
  Exposure Factor" at the given exposure index, S-Log3 and Canon Log with
  ``out_reflection=True``; Log3G10 v3, where 0.18 encodes to 1/3);
- ``pq`` (SMPTE ST 2084): absolute display luminance in cd/m^2 (0 - 10 000);
- ``hlg`` (ITU-R BT.2100): scene-linear E in [0, 1] through the inverse OETF (not the
  display EOTF: a light probe wants the scene);
- ``srgb``: the IEC 61966-2-1 piecewise curve, for display-referred stills;
- ``linear``: unchanged.

References
----------
.. [1] ARRI, "ALEXA Log C Curve - Usage in VFX" (2017); ARRI, "ARRI LogC4 Specification" (2022).
.. [2] Sony, "Technical Summary for S-Gamut3.Cine/S-Log3 and S-Gamut3/S-Log3" (2015).
.. [3] RED Digital Cinema, "White Paper on REDWideGamutRGB and Log3G10" (2017).
.. [4] Canon, "Canon Log Gamma Curves - Description of the Canon Log, Canon Log 2 and Canon
   Log 3 Gamma Curves" (2018).
.. [5] SMPTE ST 2084:2014; ITU-R BT.2100-2 (2018).
"""
from __future__ import annotations

import logging
import math
import re
from dataclasses import dataclass
from functools import partial
from typing import Callable

import numpy as np

from ..errors import ColourError, SettingsError
from .colour import WORKING_SPACE

__all__ = ["Encoding", "ENCODINGS", "encoding", "decode", "encode", "to_working_space", "normalise_exposure",
           "exposure_scale", "nd_density_to_stops", "guess_encoding", "ENCODING_NAMES", "canonical_encoding", "EV_RANGE", "ND_STOPS_RANGE", "LOGC3_EXPOSURE_INDICES"]

log = logging.getLogger(__name__)

#: Accepted EV offsets (stops): +-20 stops is a factor of a million either way, beyond any
#: exposure difference between a probe's brackets or takes; a larger number is a typo.
EV_RANGE = (-20.0, 20.0)
#: Accepted ND filter strengths (stops): 0 (none) to 20 (ND 6.0, a solar filter is about
#: 16.6 stops); negative stops would be a filter that adds light.
ND_STOPS_RANGE = (0.0, 20.0)
#: The exposure indices ARRI publishes LogC3 parameters for (colour-science's table).
LOGC3_EXPOSURE_INDICES = (160, 200, 250, 320, 400, 500, 640, 800, 1000, 1280, 1600)
# optical density per stop: a filter of density D passes 10^-D, i.e. D / log10(2) stops
_DENSITY_PER_STOP = math.log10(2.0)


@dataclass(frozen=True)
class Encoding:
    """One camera encoding.

    Attributes
    ----------
    name : str
        Its key in :data:`ENCODINGS`.
    label : str
        What a person calls it ("ARRI LogC3").
    decode, encode : callable
        float64 array -> float64 array (colour-science's transfer functions).
    gamut : str or None
        colour-science name of the camera gamut the decoded values are in; None where the
        encoding carries no gamut of its own (``linear``, ``srgb``, whose values are taken to
        be in the capture's colour space already).
    linear_range : (float, float)
        The scene-linear values of code values 0 (clamped at 0) to 1 (rounded down): what
        the encoding represents (tests and warnings use it).
    """

    name: str
    label: str
    decode: Callable[[np.ndarray], np.ndarray]
    encode: Callable[[np.ndarray], np.ndarray]
    gamut: str | None
    linear_range: tuple[float, float]


def _identity(x: np.ndarray) -> np.ndarray:
    return np.asarray(x, dtype=np.float64)


def _table() -> dict[str, Encoding]:
    import colour.models as cm

    return {e.name: e for e in (
        Encoding("linear", "scene-linear", _identity, _identity, None, (0.0, math.inf)),
        Encoding("srgb", "sRGB (IEC 61966-2-1)", cm.eotf_sRGB, cm.eotf_inverse_sRGB, None, (0.0, 1.0)),
        Encoding("arri_logc3", "ARRI LogC3", cm.log_decoding_ARRILogC3, cm.log_encoding_ARRILogC3,
                 "ARRI Wide Gamut 3", (0.0, 55.0)),
        Encoding("arri_logc4", "ARRI LogC4", cm.log_decoding_ARRILogC4, cm.log_encoding_ARRILogC4,
                 "ARRI Wide Gamut 4", (0.0, 469.0)),
        Encoding("sony_slog3", "Sony S-Log3", cm.log_decoding_SLog3, cm.log_encoding_SLog3, "S-Gamut3", (0.0, 38.4)),
        Encoding("red_log3g10", "RED Log3G10", cm.log_decoding_Log3G10, cm.log_encoding_Log3G10,
                 "REDWideGamutRGB", (0.0, 184.0)),
        Encoding("canon_log", "Canon Log", cm.log_decoding_CanonLog, cm.log_encoding_CanonLog, "Cinema Gamut",
                 (0.0, 7.46)),
        Encoding("canon_log2", "Canon Log 2", cm.log_decoding_CanonLog2, cm.log_encoding_CanonLog2, "Cinema Gamut",
                 (0.0, 59.2)),
        Encoding("canon_log3", "Canon Log 3", cm.log_decoding_CanonLog3, cm.log_encoding_CanonLog3, "Cinema Gamut",
                 (0.0, 14.6)),
        Encoding("pq", "SMPTE ST 2084 (PQ), cd/m^2", cm.eotf_ST2084, cm.eotf_inverse_ST2084, "ITU-R BT.2020",
                 (0.0, 10000.0)),
        Encoding("hlg", "ITU-R BT.2100 HLG (inverse OETF)", cm.oetf_inverse_BT2100_HLG, cm.oetf_BT2100_HLG,
                 "ITU-R BT.2020", (0.0, 1.0)),
    )}


_ENCODINGS: dict[str, Encoding] | None = None
_ALIASES = {"logc3": "arri_logc3", "logc": "arri_logc3", "arrilogc": "arri_logc3", "logc4": "arri_logc4",
            "slog3": "sony_slog3", "log3g10": "red_log3g10", "redlog3g10": "red_log3g10", "canonlog": "canon_log",
            "clog": "canon_log", "canonlog2": "canon_log2", "clog2": "canon_log2", "canonlog3": "canon_log3",
            "clog3": "canon_log3", "st2084": "pq", "smptest2084": "pq", "itur_bt2100_pq": "pq", "bt2100pq": "pq",
            "bt2100hlg": "hlg", "aribstdb67": "hlg", "scenelinear": "linear", "lin": "linear", "none": "linear"}


def _key(name: str) -> str:
    return re.sub(r"[\s\-_.]+", "", str(name).lower())


def _all() -> dict[str, Encoding]:
    global _ENCODINGS
    if _ENCODINGS is None:
        _ENCODINGS = _table()
    return _ENCODINGS


class _Names:
    """The encodings' names (a lazy view: colour-science is imported on first use)."""

    def __iter__(self):
        return iter(ENCODING_NAMES)

    def __contains__(self, name: object) -> bool:
        try:
            canonical_encoding(str(name))
        except SettingsError:
            return False
        return True

    def __repr__(self) -> str:
        return repr(ENCODING_NAMES)


#: The encodings by name: linear, srgb, arri_logc3, arri_logc4, sony_slog3, red_log3g10,
#: canon_log, canon_log2, canon_log3, pq, hlg.
ENCODINGS = _Names()


#: The encodings' names, without importing colour-science (the table is built on first decode;
#: a test checks the two agree): what argparse choices and the manifest parser list.
ENCODING_NAMES = ("linear", "srgb", "arri_logc3", "arri_logc4", "sony_slog3", "red_log3g10", "canon_log",
                  "canon_log2", "canon_log3", "pq", "hlg")


def canonical_encoding(name: str) -> str:
    """The :data:`ENCODING_NAMES` entry ``name`` (or an alias) stands for, or SettingsError
    listing the known; imports nothing (manifests and the CLI check names this way)."""
    by_key = {_key(k): k for k in ENCODING_NAMES}
    k = _key(name)
    hit = by_key.get(k) or _ALIASES.get(k) or _ALIASES.get(k.replace("arri", "").replace("sony", ""))
    if hit is None:
        raise SettingsError(f"unknown encoding {name!r}; known: {', '.join(ENCODING_NAMES)}")
    return hit


def encoding(name: str) -> Encoding:
    """The :class:`Encoding` called ``name`` (or an alias), or SettingsError listing the known."""
    return _all()[canonical_encoding(name)]


def _curve(enc: Encoding, logc3_ei: int | None) -> tuple[Callable, Callable]:
    if logc3_ei is None or enc.name != "arri_logc3":
        return enc.decode, enc.encode
    if logc3_ei not in LOGC3_EXPOSURE_INDICES:
        raise SettingsError(f"LogC3 exposure index must be one of {LOGC3_EXPOSURE_INDICES}, got {logc3_ei}")
    return partial(enc.decode, EI=logc3_ei), partial(enc.encode, EI=logc3_ei)


def decode(values: np.ndarray, name: str, *, working_space: str | None = WORKING_SPACE,
           logc3_ei: int | None = None) -> np.ndarray:
    """Encoded values -> scene-linear float32, in ``working_space``.

    Parameters
    ----------
    values : array (..., 3) or (...)
        Encoded signal, normalised to [0, 1] (full-range code values / (2^bits - 1)).
    name : str
        The encoding (:data:`ENCODINGS`).
    working_space : str or None
        Linear colour space to convert the camera gamut into (OpenColorIO name or interop id);
        None keeps the camera gamut. Encodings without a gamut of their own ignore it.
    logc3_ei : int, optional
        LogC3 exposure index (default 800, the curve's reference).

    Returns
    -------
    numpy.ndarray
        float32, same shape. Computed in float64.
    """
    enc = encoding(name)
    dec, _ = _curve(enc, logc3_ei)
    with np.errstate(invalid="ignore", divide="ignore"):  # colour-science evaluates both branches of its curves
        lin = np.asarray(dec(np.asarray(values, dtype=np.float64)), dtype=np.float64)
    if working_space is not None and enc.gamut is not None and lin.ndim and lin.shape[-1] == 3:
        lin = to_working_space(lin, enc.gamut, working_space)
    return lin.astype(np.float32)


def encode(linear: np.ndarray, name: str, *, logc3_ei: int | None = None) -> np.ndarray:
    """Scene-linear (camera gamut) -> encoded float64: the inverse of :func:`decode` without
    gamut conversion (for making test frames and for round trips)."""
    _, enc_fn = _curve(encoding(name), logc3_ei)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.asarray(enc_fn(np.asarray(linear, dtype=np.float64)), dtype=np.float64)


def _colour_science_space(space: str) -> str:
    import colour

    from .colour import LINEAR_SCENE_SPACES, colour_science_name

    name = colour_science_name(space)
    if name is None or name not in colour.RGB_COLOURSPACES:
        raise ColourError(f"colour space {space!r} is not a linear scene space a camera gamut can be converted to "
                          f"(known: {', '.join(LINEAR_SCENE_SPACES)})")
    return name


def to_working_space(linear: np.ndarray, gamut: str, working_space: str) -> np.ndarray:
    """Convert linear RGB (..., 3) from a colour-science gamut to a linear working space
    (CAT02 chromatic adaptation where the white points differ); float64."""
    import colour

    dst = _colour_science_space(working_space)
    if dst == gamut:
        return np.asarray(linear, dtype=np.float64)
    return np.asarray(colour.RGB_to_RGB(linear, colour.RGB_COLOURSPACES[gamut], colour.RGB_COLOURSPACES[dst],
                                        chromatic_adaptation_transform="CAT02"), dtype=np.float64)


def nd_density_to_stops(density: float) -> float:
    """Stops of an ND filter of optical density ``density`` (ND 0.9 = 2.99 stops)."""
    return float(density) / _DENSITY_PER_STOP


def exposure_scale(ev_offset: float = 0.0, nd_stops: float = 0.0) -> float:
    """The factor that brings a frame to absolute units: 2^(ev_offset + nd_stops).

    ``ev_offset`` (stops) is what the frame must be raised by (a frame pulled 2 stops has
    ``ev_offset = 2``); ``nd_stops`` is the ND filter in front of the lens, whose light the
    frame never saw. SettingsError outside :data:`EV_RANGE` / :data:`ND_STOPS_RANGE`.
    """
    for what, v, (lo, hi) in (("ev_offset", ev_offset, EV_RANGE), ("nd_stops", nd_stops, ND_STOPS_RANGE)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
            raise SettingsError(f"{what} must be a number in [{lo:g}, {hi:g}] stops, got {v!r}")
    return float(2.0 ** (float(ev_offset) + float(nd_stops)))


def normalise_exposure(image: np.ndarray, ev_offset: float = 0.0, nd_stops: float = 0.0,
                       white_balance: tuple[float, float, float] | None = None) -> np.ndarray:
    """``image`` x 2^(ev_offset + nd_stops), times per-channel ``white_balance`` gains; float32.

    White-balance gains must be positive and finite (a gain of 0 would erase a channel).
    """
    scale = np.full(3, exposure_scale(ev_offset, nd_stops), dtype=np.float64)
    if white_balance is not None:
        wb = np.asarray(white_balance, dtype=np.float64)
        if wb.shape != (3,) or not np.all(np.isfinite(wb)) or np.any(wb <= 0):
            raise SettingsError(f"white_balance must be three positive gains, got {white_balance!r}")
        scale = scale * wb
    img = np.asarray(image, dtype=np.float64)
    if img.ndim == 0 or img.shape[-1] != 3:
        return (img * scale[0]).astype(np.float32)
    return (img * scale).astype(np.float32)


# substrings of a header's colour-space name (lower case, spaces, dashes, dots and underscores
# removed) that name an encoding, most specific first: OpenColorIO's studio config calls them
# "ARRI LogC3 (EI800)", "S-Log3 S-Gamut3", "Log3G10 REDWideGamutRGB", "CanonLog3 CinemaGamut D55",
# "Rec.2100-PQ - Display", "Rec.2100-HLG - Display"
_HEADER_HINTS = (("logc4", "arri_logc4"), ("logc3", "arri_logc3"), ("logc", "arri_logc3"), ("slog3", "sony_slog3"),
                 ("log3g10", "red_log3g10"), ("canonlog3", "canon_log3"), ("canonlog2", "canon_log2"),
                 ("clog3", "canon_log3"), ("clog2", "canon_log2"), ("canonlog", "canon_log"), ("st2084", "pq"),
                 ("2100pq", "pq"), ("2100hlg", "hlg"), ("hlg", "hlg"), ("srgb", "srgb"))


def guess_encoding(header_colour_space: str | None, is_float: bool) -> tuple[str, str]:
    """The encoding a frame's header suggests, and why: ``(name, reason)``.

    A colour-space name in the header (``oiio:ColorSpace``) that names a camera curve wins
    ("ARRI LogC3 (EI800)" -> ``arri_logc3``); otherwise float pixels are ``linear`` and integer
    pixels ``srgb`` (display-referred, the JPEG/TIFF default).
    """
    if header_colour_space:
        k = _key(header_colour_space).replace("(", "").replace(")", "")
        for hint, name in _HEADER_HINTS:
            if hint in k:
                return name, f"from the header's colour space {header_colour_space!r}"
    if is_float:
        return "linear", "assumed: float pixels without a camera curve in the header"
    return "srgb", "assumed: integer pixels without a camera curve in the header (display-referred)"
