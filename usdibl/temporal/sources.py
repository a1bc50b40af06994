"""Compact sources (a sun, lamps) split out of a lat-long: lights plus an exact remainder.

Per frame, :func:`split_sources` finds the compact bright sources of the (filtered) panorama
with the detector the analysis uses (:func:`usdibl.analyze.compact_sources`), replaces each
source's texels by the per-channel median of the ring around it (the fill) and hands back the
remainder texture and one :class:`Source` per extracted region. The source is, texel by
texel, ``S = L - R`` (original minus remainder, in float64), so ``S + R == L`` to float64
rounding: the fill belongs to the remainder, not to the source, and no energy is lost or
counted twice.

Each source becomes a distant light (UsdLux ``DistantLight`` with ``inputs:normalize`` true,
whose ``inputs:intensity`` x ``inputs:color`` is the irradiance at normal incidence; see
:func:`usdibl.usd.lux.define_distant_light`). Its parameters are the source's first two
moments, computed with the exact texel solid angles of :mod:`usdibl.probe.latlong`:

- ``P_c = sum_t S_tc dw_t`` (its radiant "power" per channel: the integral of its radiance
  over the sphere);
- ``V_c = sum_t S_tc d_t dw_t`` (its irradiance vector): for every normal n that sees the
  whole source, the source's irradiance is ``n . V_c``;
- direction ``u = V / |V|`` of the luminance vector, irradiance ``E_c = V_c . u``, so the
  light's irradiance ``E_c (n . u)`` equals the source's on every such normal;
- angular radius ``a`` from ``cos a = 2 |V| / P - 1`` (luminance): a uniform cone of radius
  ``a`` and irradiance E has power ``2 E / (1 + cos a)``, so the light's power equals the
  source's as well. For a uniform disc this is its true radius.

Both hold exactly for luminance and for every channel of a source of uniform colour; for a
normal within ``a`` of grazing the source the clamped cosine makes both approximations, of
order ``a^2``.

References
----------
Unger et al. (2013), section 4 (compact sources extracted from the probe and represented as
lights). Pixar, UsdLux "Renderer-agnostic light behaviour" (a normalized DistantLight's
intensity is its illuminance).
"""
from __future__ import annotations

import functools
import logging
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..analyze import compact_sources
from ..capture.colour import WORKING_SPACE, luminance_weights
from ..errors import SettingsError
from ..probe.latlong import latlong_directions, latlong_solid_angles

__all__ = ["Source", "SourceTrack", "SOURCES_AUTO", "MAX_SOURCES", "MATCH_ANGLE_DEG", "check_sources",
           "source_count", "split_sources", "source_tracks", "source_from_region", "extract_frame",
           "sources_transform", "layer_sources"]

log = logging.getLogger(__name__)

#: ``--sources auto``: every compact source the detector finds (at most :data:`MAX_SOURCES`).
SOURCES_AUTO = "auto"
#: Most sources one frame may carry (lights): the analysis' detector keeps the 8 brightest;
#: a probe with more compact sources than that is a room for the spatial stage.
MAX_SOURCES = 8
#: Largest angle (degrees) between a source in one frame and a track's direction in the frame
#: before for them to be the same light: the sun moves 0.004 deg/s, a tracked probe's pose
#: residual stays under 1 deg, while two distinct lamps are rarely within 5 deg of each other.
MATCH_ANGLE_DEG = 5.0
#: Ring around a source whose median fills its hole (texels, 8-connected dilations), as in
#: :func:`usdibl.analyze.without_source`.
RING_TEXELS = 2


@dataclass(frozen=True, eq=False)
class Source:
    """One compact source of one frame, in the texture's frame (see the module notes).

    Attributes
    ----------
    direction : (3,) float64
        Unit vector towards the source (``V / |V|`` of its luminance).
    irradiance : (3,) float64
        ``E_c``: irradiance at normal incidence per channel (W/m^2-like units of the texture).
    power : (3,) float64
        ``P_c = sum S dw``: integral of the removed radiance over the sphere.
    angle_deg : float
        Angular diameter ``2 a`` of the equivalent uniform cone (degrees).
    solid_angle : float
        Solid angle of the removed texels (sr).
    texels : int
        Number of removed texels.
    """

    direction: np.ndarray
    irradiance: np.ndarray
    power: np.ndarray
    angle_deg: float
    solid_angle: float
    texels: int

    def as_dict(self) -> dict:
        return {"direction": [float(x) for x in self.direction], "irradiance": [float(x) for x in self.irradiance],
                "power": [float(x) for x in self.power], "angle_deg": float(self.angle_deg),
                "solid_angle": float(self.solid_angle), "texels": int(self.texels)}

    @classmethod
    def from_dict(cls, d: dict) -> "Source":
        return cls(np.asarray(d["direction"], np.float64), np.asarray(d["irradiance"], np.float64),
                   np.asarray(d["power"], np.float64), float(d["angle_deg"]), float(d["solid_angle"]),
                   int(d["texels"]))


@dataclass(frozen=True, eq=False)
class SourceTrack:
    """One light across the frames: per time code its world direction, irradiance and angle.

    A frame where the track's source is not seen holds the last direction and angle with
    irradiance 0 (before its first appearance: its first direction, irradiance 0).
    """

    name: str
    times: tuple[float, ...]
    directions: np.ndarray      # (F, 3) world, unit
    irradiance: np.ndarray      # (F, 3)
    angles_deg: np.ndarray      # (F,)
    intensity: np.ndarray       # (F,) luminance of the irradiance (the light's intensity)
    colour: np.ndarray          # (F, 3) irradiance / intensity (luminance 1; held while dark)


def check_sources(value: int | str | None) -> int | str | None:
    """``--sources``: None (off), a whole number 0..:data:`MAX_SOURCES`, or ``"auto"``."""
    if value is None or value == SOURCES_AUTO:
        return value
    if isinstance(value, str):
        try:
            value = int(value)
        except ValueError:
            raise SettingsError(f"--sources must be a number 0..{MAX_SOURCES} or 'auto', got {value!r}") from None
    if isinstance(value, bool) or int(value) != value or not 0 <= int(value) <= MAX_SOURCES:
        raise SettingsError(f"--sources must be a number 0..{MAX_SOURCES} or 'auto', got {value!r}")
    return int(value)


def source_count(spec: int | str | None) -> int:
    """How many sources a frame may give for ``spec`` (``auto``: :data:`MAX_SOURCES`)."""
    spec = check_sources(spec)
    if spec is None:
        return 0
    return MAX_SOURCES if spec == SOURCES_AUTO else int(spec)


def source_from_region(delta: np.ndarray, mask: np.ndarray, dirs: np.ndarray, dw: np.ndarray,
                       lum_w: np.ndarray) -> Source | None:
    """The :class:`Source` of the radiance ``delta`` (H, W, 3) float64 removed at ``mask``.

    None when its luminance power or irradiance vector is not positive (nothing to light).
    """
    s = delta[mask]                                   # (T, 3)
    w = dw[mask]                                      # (T,)
    d = dirs[mask]                                    # (T, 3)
    power = (s * w[:, None]).sum(axis=0)              # (3,)
    vec = np.einsum("tc,t,tk->ck", s, w, d)           # (3 channels, 3 xyz)
    v_lum = lum_w @ vec
    p_lum = float(lum_w @ power)
    norm = float(np.linalg.norm(v_lum))
    if not (p_lum > 0 and norm > 0):
        return None
    u = v_lum / norm
    cos_a = float(np.clip(2.0 * norm / p_lum - 1.0, -1.0, 1.0))
    return Source(u, vec @ u, power, float(2.0 * np.degrees(np.arccos(cos_a))), float(w.sum()), int(mask.sum()))


def split_sources(latlong: np.ndarray, spec: int | str | None,
                  working_space: str = WORKING_SPACE) -> tuple[np.ndarray, tuple[Source, ...]]:
    """Split a (H, W, 3) radiance lat-long into a remainder and its compact sources.

    Parameters
    ----------
    latlong : (H, W, 3) float array
        Radiance in the texture's frame (never written to).
    spec : int, "auto" or None
        How many sources to take, brightest first (None or 0: none, the input returned).
    working_space : str
        Colour space whose luminance weights rank and aim the sources.

    Returns
    -------
    remainder : (H, W, 3) float32
        A new array: the input with each source's texels replaced by its ring's median.
    sources : tuple of Source
        ``remainder + S == latlong`` where S is the sources' radiance (see the module notes).
    """
    from scipy import ndimage  # lazy: a large import (1.3-1.5 s here at load 16) few runs need
    count = source_count(spec)
    src = np.asarray(latlong)
    remainder = np.array(src, dtype=np.float32, copy=True)
    if count == 0:
        return remainder, ()
    h, w = src.shape[:2]
    lum_w = np.asarray(luminance_weights(working_space), dtype=np.float64)
    masks = compact_sources(remainder.astype(np.float64) @ lum_w, max_sources=count)
    if not masks:
        return remainder, ()
    dirs = latlong_directions(w, h, np.float64)
    dw = np.broadcast_to(latlong_solid_angles(w, h), (h, w))
    ring_structure = np.ones((3, 3), dtype=bool)
    found = []
    for mask in masks:
        ring = ndimage.binary_dilation(mask, structure=ring_structure, iterations=RING_TEXELS) & ~mask
        before = remainder[mask].astype(np.float64)
        fill = np.median(remainder[ring], axis=0) if ring.any() else np.zeros(3, np.float32)
        candidate = remainder.copy()
        candidate[mask] = np.asarray(fill, dtype=np.float32)
        delta = np.zeros((h, w, 3), dtype=np.float64)
        delta[mask] = before - candidate[mask].astype(np.float64)
        source = source_from_region(delta, mask, dirs, dw, lum_w)
        if source is None:
            continue
        remainder = candidate
        found.append(source)
    return remainder, tuple(found)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(float(a @ b), -1.0, 1.0))))


def _match(tracks: list[dict], world_dirs: Sequence[np.ndarray]) -> list[int]:
    """Track index of each source (greedy by angle, :data:`MATCH_ANGLE_DEG`); -1: a new track."""
    pairs = sorted((_angle_deg(d, t["last_dir"]), i, k) for i, d in enumerate(world_dirs)
                   for k, t in enumerate(tracks))
    assigned = [-1] * len(world_dirs)
    used: set[int] = set()
    for angle, i, k in pairs:
        if angle > MATCH_ANGLE_DEG:
            break
        if assigned[i] < 0 and k not in used:
            assigned[i] = k
            used.add(k)
    return assigned


def _intensity_colour(e: np.ndarray, lum_w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split irradiance (F, 3) into intensity (luminance) and a luminance-1 colour, the colour
    held from the last lit frame (before the first: the first lit frame's)."""
    inten = np.maximum(e @ lum_w, 0.0)
    colour = np.ones_like(e)
    lit = np.flatnonzero(inten > 0)
    if len(lit):
        last = e[lit[0]] / inten[lit[0]]
        for f in range(len(e)):
            if inten[f] > 0:
                last = e[f] / inten[f]
            colour[f] = last
    return inten, colour


def source_tracks(per_frame: Sequence[Sequence[Source]], times: Sequence[float],
                  rotations: Sequence[np.ndarray] | None = None,
                  working_space: str = WORKING_SPACE) -> list[SourceTrack]:
    """Match each frame's sources to lights that persist across frames.

    Parameters
    ----------
    per_frame : sequence of sequences of Source
        Each output frame's sources, in time order, in the texture's frame.
    times : sequence of float
        The frames' time codes.
    rotations : sequence of (3, 3), optional
        world_from_texture per frame (the dome's rotation); None: textures are world-aligned.
    working_space : str
        Colour space whose luminance splits irradiance into intensity and colour.

    Returns
    -------
    list of SourceTrack
        One per light (``Source_0``, ``Source_1``, ... in order of first appearance).
    """
    n = len(times)
    tracks: list[dict] = []
    for f, sources in enumerate(per_frame):
        rot = np.eye(3) if rotations is None else np.asarray(rotations[f], dtype=np.float64)[:3, :3]
        world = [rot @ s.direction for s in sources]
        for i, k in enumerate(_match(tracks, world)):
            if k < 0:
                tracks.append({"last_dir": world[i], "dirs": np.tile(world[i], (n, 1)), "e": np.zeros((n, 3)),
                               "angles": np.full(n, sources[i].angle_deg), "first": f})
                k = len(tracks) - 1
            t = tracks[k]
            t["dirs"][f:] = world[i]
            t["angles"][f:] = sources[i].angle_deg
            t["e"][f] = sources[i].irradiance
            t["last_dir"] = world[i]
    lum_w = np.asarray(luminance_weights(working_space), dtype=np.float64)
    return [SourceTrack(f"Source_{k}", tuple(float(x) for x in times), t["dirs"], t["e"], t["angles"],
                        *_intensity_colour(t["e"], lum_w)) for k, t in enumerate(tracks)]


def extract_frame(latlong: np.ndarray, index: int, *, spec: int | str, working_space: str = WORKING_SPACE
                  ) -> tuple[np.ndarray, tuple[Source, ...]]:
    """The temporal pipeline's per-frame hook (``frame_transform``): :func:`split_sources` of
    output ``index``'s filtered panorama; the remainder becomes the texture and the SH."""
    remainder, found = split_sources(latlong, spec, working_space)
    log.debug("frame position %d: %d compact source(s) extracted", index, len(found))
    return remainder, found


def sources_transform(spec: int | str | None, working_space: str = WORKING_SPACE):
    """The picklable ``frame_transform`` for ``--sources spec`` (None for none or 0)."""
    spec = check_sources(spec)
    if spec is None or spec == 0:
        return None
    return functools.partial(extract_frame, spec=spec, working_space=working_space)


def layer_sources(results: Sequence, times: Sequence[float], rotations: Sequence[np.ndarray] | None,
                  working_space: str = WORKING_SPACE) -> list[SourceTrack]:
    """The tracks the layer writes for frame results in time order (``FrameResult.extra``: the
    sources :func:`extract_frame` found; empty when no frame carries any)."""
    per_frame = [tuple(getattr(r, "extra", None) or ()) for r in results]
    if not any(per_frame):
        return []
    return source_tracks(per_frame, times, rotations, working_space)
