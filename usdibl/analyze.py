"""Model only what a scene requires: decide, from the data, how simple the lighting can be.

For a capture and a tolerance T (relative irradiance error), :func:`analyze_capture` decides
and reports, each with the measured error it costs:

- ``dome``: ``static`` when holding one panorama reproduces every frame's irradiance within
  T, else ``time-sampled``, with the held segments (greedy: a segment holds its first frame
  while every later frame stays within T of it);
- ``sh_order``: the lowest SH order whose irradiance is within T of the brute-force cosine
  integral, after extracting ``lights`` compact bright sources (added back exactly);
- ``lights``: how many compact sources to extract, choosing the cheapest combination
  (cost (L + 1)^2 + 9 per light: a light costs about one order-2 SH set) that meets T; the
  rest stay in the dome. Both are decided on the hardest frame (the frame-wise worst error),
  so a light on for half the shot counts at full power; ``usdibl temporal --tolerance T``
  applies exactly these (``--sources lights``, ``--sh-order sh_order``);
- ``spatial_model_needed``: whether irradiance at the capture's probe positions differs from
  that of the position nearest their centroid by more than T (one dome would do otherwise).

Irradiance is measured on 26 normals (cube faces, edges and corners) from world-aligned
panoramas unwarped at a small size, luminance through the working space's weights. An error is
the mean over normals of |E_approx - E| / E, and the reported figure is its maximum over the
frames (or positions) concerned.

References
----------
Ramamoorthi, R., Hanrahan, P. (2001). An efficient representation for irradiance environment
maps. Unger et al. (2013), sections 3-4.
"""
from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, field
from typing import Sequence

import numpy as np

from .capture.colour import WORKING_SPACE, luminance_weights
from .capture.frames import check_ball_fits, load_probe_frame
from .capture.manifest import Capture
from .errors import SettingsError
from .probe.latlong import latlong_directions, latlong_solid_angles
from .probe.resample import resample_latlong, unwarp_mirrorball
from .sh.irradiance import irradiance
from .sh.project import project_latlong

__all__ = ["Analysis", "CaptureAnalysis", "analyze_capture", "analyze_capture_frames", "analyze_panoramas",
           "centre_position", "world_panorama_from_image", "cube_normals", "compact_sources",
           "cosine_matrix", "without_source",
           "held_segments", "irradiance_brute_force", "choose_sh_and_lights", "choose_on_hardest_frame", "LIGHT_COST",
           "world_panorama", "light_variation"]

log = logging.getLogger(__name__)
LIGHT_COST = 9


@dataclass(frozen=True)
class Analysis:
    dome: str
    held_segments: list[list[int]]
    sh_order: int
    spatial_model_needed: bool
    lights: int
    errors: dict[str, float]
    tolerance: float
    details: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return asdict(self)


def cube_normals() -> np.ndarray:
    """26 unit normals: the 6 faces, 12 edges and 8 corners of a cube."""
    g = np.array([(x, y, z) for x in (-1, 0, 1) for y in (-1, 0, 1) for z in (-1, 0, 1) if (x, y, z) != (0, 0, 0)],
                 dtype=np.float64)
    return g / np.linalg.norm(g, axis=1, keepdims=True)


def cosine_matrix(width: int, normals: np.ndarray) -> np.ndarray:
    """The irradiance operator of a lat-long map: clamped cosine times texel solid angle.

    Parameters
    ----------
    width : int
        Lat-long width (the height is ``width // 2``).
    normals : (N, 3) float64
        Unit surface normals.

    Returns
    -------
    (N, width * width // 2) float64
        ``C[i, t] = max(n_i . d_t, 0) dw_t``, texels in row-major order: ``C @ L.reshape(-1)``
        is the irradiance E(n_i) = sum over texels of L cos dw of a luminance map L.
    """
    d = latlong_directions(width, width // 2, np.float64).reshape(-1, 3)
    dw = np.broadcast_to(latlong_solid_angles(width, width // 2), (width // 2, width)).reshape(-1)
    return np.maximum(normals @ d.T, 0.0) * dw


def irradiance_brute_force(lum: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """E(n) = sum over texels of L cos dw for a (H, W) luminance lat-long (float64)."""
    return cosine_matrix(lum.shape[1], normals) @ lum.reshape(-1).astype(np.float64)


def _rel_error(approx: np.ndarray, truth: np.ndarray) -> float:
    floor = 1e-12 * max(float(np.abs(truth).max()), 1e-30)
    return float(np.mean(np.abs(approx - truth) / np.maximum(np.abs(truth), floor)))


def held_segments(e: np.ndarray, frames: Sequence[int], tolerance: float) -> tuple[list[list[int]], float]:
    """Greedy held segments of per-frame irradiance ``e`` (F, N); returns them and the error."""
    segments, worst = [], 0.0
    start = 0
    for i in range(1, len(frames) + 1):
        if i == len(frames) or _rel_error(e[start], e[i]) > tolerance:
            seg_err = max((_rel_error(e[start], e[j]) for j in range(start, i)), default=0.0)
            worst = max(worst, seg_err)
            segments.append([int(frames[start]), int(frames[i - 1])])
            start = i
    return segments, worst


def compact_sources(lum: np.ndarray, *, contrast: float = 20.0, max_solid_angle: float = 0.2,
                    max_sources: int = 8) -> list[np.ndarray]:
    """Boolean masks of compact bright sources in a (H, W) luminance lat-long, brightest first.

    A source is a connected region (8-connected, wrapping in longitude) of texels brighter than
    ``contrast`` x the map's median luminance, covering at most ``max_solid_angle`` sr, grown by
    one texel so its antialiased edge goes with it.
    """
    h, w = lum.shape
    dw = np.broadcast_to(latlong_solid_angles(w, h), (h, w))
    med = float(np.median(lum))
    thresh = contrast * max(med, 1e-12 * float(lum.max(initial=0.0)) + 1e-30)
    bright = lum > thresh
    if not bright.any():
        return []
    # wrap in u: label a map with the first column appended
    ext = np.concatenate([bright, bright[:, :1]], axis=1)
    from scipy import ndimage  # lazy: a large import (1.3-1.5 s here at load 16) few runs need
    labels, n = ndimage.label(ext, structure=np.ones((3, 3)))
    merge = {int(a): int(b) for a, b in zip(labels[:, -1], labels[:, 0]) if a and b and a != b}
    labels = labels[:, :w]
    for a, b in merge.items():
        labels[labels == a] = b
    out = []
    for lab in np.unique(labels[labels > 0]):
        m = labels == lab
        if float(dw[m].sum()) > max_solid_angle:
            continue
        m = ndimage.binary_dilation(m, structure=np.ones((3, 3)))
        out.append(m)
    out.sort(key=lambda m: -float((lum * dw)[m].sum()))
    return out[:max_sources]


def without_source(lum: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The map with a source's texels replaced by the median of the ring around it.

    Parameters
    ----------
    lum : (H, W) array
        Luminance lat-long.
    mask : (H, W) bool
        The source's texels (one mask of :func:`compact_sources`).

    Returns
    -------
    (H, W) array
        A copy of ``lum`` where ``mask`` holds the median of the texels within two texels
        around it (8-connected), or 0 where there is no such ring; ``lum - result`` is the
        source alone, which a light carries exactly.
    """
    from scipy import ndimage  # lazy: a large import (1.3-1.5 s here at load 16) few runs need
    ring = ndimage.binary_dilation(mask, structure=np.ones((3, 3)), iterations=2) & ~mask
    out = lum.copy()
    out[mask] = float(np.median(lum[ring])) if ring.any() else 0.0
    return out


def _error_table(lum: np.ndarray, normals: np.ndarray, max_order: int,
                 sources: list[np.ndarray]) -> list[list[float]]:
    """``table[k][L]``: the irradiance error of SH order L after extracting the k brightest
    ``sources`` (each added back exactly), k = 0..len(sources)."""
    truth = irradiance_brute_force(lum, normals)
    cmat = cosine_matrix(lum.shape[1], normals)
    table = []
    residual = lum.copy()
    exact = np.zeros(len(normals))
    for k in range(len(sources) + 1):
        if k > 0:
            m = sources[k - 1]
            before = residual
            residual = without_source(residual, m)
            exact = exact + cmat @ (before - residual).reshape(-1)  # the source, added back exactly
        coeffs = project_latlong(residual[..., None].astype(np.float64), max_order)[:, 0]
        errs = []
        for order in range(max_order + 1):
            c = coeffs[: (order + 1) ** 2]
            errs.append(_rel_error(irradiance(c, normals) + exact, truth))
        table.append(errs)
    return table


def _cheapest(table: list[list[float]], tolerance: float, max_order: int) -> tuple[int, int, float]:
    """(lights k, SH order L, error) of the cheapest entry of ``table`` meeting the tolerance
    (cost (L + 1)^2 + LIGHT_COST k), or of the smallest error when none does."""
    best = None
    for k, errs in enumerate(table):
        for order, e in enumerate(errs):
            if e <= tolerance:
                cost = (order + 1) ** 2 + LIGHT_COST * k
                if best is None or cost < best[0]:
                    best = (cost, k, order, e)
                break
    if best is None:  # nothing meets it: the best achievable
        k, order = min(((k, o) for k in range(len(table)) for o in range(max_order + 1)),
                       key=lambda ko: table[ko[0]][ko[1]])
        return k, order, table[k][order]
    return best[1], best[2], best[3]


def choose_sh_and_lights(lum: np.ndarray, normals: np.ndarray, tolerance: float, max_order: int = 8,
                         sources: list[np.ndarray] | None = None) -> dict:
    """The cheapest (lights k, SH order L) whose irradiance meets the tolerance on one map."""
    sources = compact_sources(lum) if sources is None else sources
    table = _error_table(lum, normals, max_order, sources)
    k, order, err = _cheapest(table, tolerance, max_order)
    return {"lights": k, "sh_order": order, "sh_error": err, "lights_error": table[k][max_order],
            "error_table": table, "sources_found": len(sources)}


def choose_on_hardest_frame(lums: Sequence[np.ndarray], normals: np.ndarray, tolerance: float,
                            max_order: int = 8) -> dict:
    """The cheapest (lights k, SH order L) that meets the tolerance on EVERY frame.

    Each frame's error table (k brightest of its own compact sources extracted, as the
    temporal stage's ``--sources k`` does per frame) is computed; a frame with fewer than k
    sources keeps its error at its count (there is nothing more to extract). The decision is
    made on the frame-wise maximum of the tables, so a light on for part of the shot enters
    at its full power; ``hardest_frame`` is the position whose error at the decision is largest.
    """
    tables = []
    found = []
    for lum in lums:
        sources = compact_sources(lum)
        found.append(len(sources))
        tables.append(_error_table(lum, normals, max_order, sources))
    rows = max(len(t) for t in tables)
    padded = np.array([t + [t[-1]] * (rows - len(t)) for t in tables])   # (F, K + 1, L + 1)
    worst = padded.max(axis=0)
    k, order, err = _cheapest(worst.tolist(), tolerance, max_order)
    hardest = int(np.argmax(padded[:, k, order]))
    return {"lights": k, "sh_order": order, "sh_error": float(err), "lights_error": float(worst[k, max_order]),
            "error_table": worst.tolist(), "sources_found": int(max(found)), "hardest_frame": hardest}


def _load_frame(capture: Capture, index: int, shape) -> np.ndarray:
    """Probe frame ``index`` as the analysis reads it: the repair pixel policy, the CG config's
    linear Rec.709 working space; ``shape`` (H, W) the sequence's, or None for the first."""
    img, _, _ = load_probe_frame(capture, index, "repair", WORKING_SPACE, shape)
    return img


def _unwarped(capture: Capture, image: np.ndarray, world_from_probe: np.ndarray, width: int) -> np.ndarray:
    rot = np.asarray(world_from_probe, dtype=np.float64)[:3, :3]
    if capture.probe.projection == "mirrorball":
        check_ball_fits(capture, image.shape[:2])
        u = unwarp_mirrorball(image, capture.probe.mirrorball, width, source_from_target=rot.T, supersample=2)
    else:
        u = resample_latlong(image, width, source_from_target=rot.T)
    return u.image


def world_panorama_from_image(capture: Capture, image: np.ndarray, world_from_probe: np.ndarray,
                              width: int) -> np.ndarray:
    """A probe frame already read (:func:`_load_frame`, or :class:`CaptureAnalysis`'s
    ``centre_image``) as a world-aligned lat-long of ``width`` x ``width // 2`` (float32 RGB
    radiance): unwarped (mirror ball) or resampled (lat-long)."""
    return np.asarray(_unwarped(capture, image, world_from_probe, width), dtype=np.float32)


def world_panorama(capture: Capture, index: int, width: int) -> np.ndarray:
    """Probe frame ``index`` as a world-aligned lat-long of ``width`` x ``width // 2`` (float32
    RGB radiance; the repair pixel policy, the CG config's linear Rec.709 working space)."""
    poses = capture.probe.world_from_probe()
    return world_panorama_from_image(capture, _load_frame(capture, index, None), poses[index], width)


def centre_position(positions: np.ndarray) -> int:
    """Index of the position nearest the positions' centroid (0 when there is none)."""
    positions = np.asarray(positions, dtype=np.float64)
    return int(np.argmin(np.linalg.norm(positions - positions.mean(axis=0), axis=1))) if len(positions) else 0


def analyze_panoramas(lums: Sequence[np.ndarray], frames: Sequence[int], positions: np.ndarray, tolerance: float,
                      max_order: int = 8) -> Analysis:
    """The decisions for world-aligned luminance lat-longs (F, H, W) with probe positions (F, 3)."""
    if not 0 < tolerance < 1:
        raise SettingsError(f"--tolerance must be a relative error in (0, 1), got {tolerance}")
    normals = cube_normals()
    e = np.stack([irradiance_brute_force(l, normals) for l in lums])
    # temporal: held segments (a static scene seen from several positions is judged spatially)
    positions = np.asarray(positions, dtype=np.float64)
    spread = float(np.ptp(positions, axis=0).max()) if len(positions) else 0.0
    segments, dome_err = held_segments(e, frames, tolerance)
    # SH order and lights that meet the tolerance on every frame (decided on the hardest one)
    choice = choose_on_hardest_frame(lums, normals, tolerance, max_order)
    # spatial: every position against the one nearest the centroid
    centre = centre_position(positions)
    if spread > 0 and len(positions) > 1:
        spatial_err = max(_rel_error(e[centre], e[i]) for i in range(len(e)))
    else:
        spatial_err = 0.0
    return Analysis(
        dome="static" if len(segments) == 1 else "time-sampled", held_segments=segments,
        sh_order=int(choice["sh_order"]), spatial_model_needed=bool(spatial_err > tolerance),
        lights=int(choice["lights"]),
        errors={"dome": dome_err, "sh": float(choice["sh_error"]), "spatial": spatial_err,
                "lights": float(choice["lights_error"])},
        tolerance=tolerance,
        details={"normals": len(normals), "frames": len(frames), "position_spread_m": spread,
                 "centre_position": centre,   # the frame (position in ``frames``) nearest the centroid
                 "compact_sources_found": choice["sources_found"],
                 "hardest_frame": int(frames[choice["hardest_frame"]]) if len(frames) else None,
                 "sh_error_by_order": [float(x) for x in choice["error_table"][choice["lights"]]]})


@dataclass(frozen=True, eq=False)
class CaptureAnalysis:
    """:func:`analyze_capture_frames`: the analysis, and the centre position's frame as read
    (``centre_image``: the repair policy, linear Rec.709), for a caller that builds the one dome
    from it without reading the frame again."""

    analysis: Analysis
    centre_index: int
    centre_image: np.ndarray


def analyze_capture_frames(capture: Capture, tolerance: float = 0.05, *, width: int = 128, max_order: int = 8,
                           frames: Sequence[int] | None = None) -> CaptureAnalysis:
    """Analyse a capture (every frame read once, unwarped world-aligned at ``width``), keeping
    the frame nearest the positions' centroid (the one every position is measured against)."""
    indices = list(range(len(capture.probe.frames))) if frames is None else list(frames)
    poses = capture.probe.world_from_probe()
    centre = centre_position(poses[indices, :3, 3]) if indices else 0
    w = luminance_weights()
    lums, shape, kept = [], None, None
    for k, i in enumerate(indices):
        img = _load_frame(capture, i, shape)
        shape = img.shape[:2]
        lums.append(_unwarped(capture, img, poses[i], width) @ w)
        if k == centre:
            kept = img
    analysis = analyze_panoramas(lums, [capture.probe.frames[i] for i in indices], poses[indices, :3, 3], tolerance,
                                 max_order)
    return CaptureAnalysis(analysis, indices[centre] if indices else 0, kept)


def analyze_capture(capture: Capture, tolerance: float = 0.05, *, width: int = 128, max_order: int = 8,
                    frames: Sequence[int] | None = None) -> Analysis:
    """Analyse a capture (every frame unwarped world-aligned at ``width``)."""
    return analyze_capture_frames(capture, tolerance, width=width, max_order=max_order, frames=frames).analysis


def light_variation(tracking) -> dict:
    """Which lights of a spatial model vary over a take, and the far field: the report of
    ``usdibl analyze TAKE --spatial OUT`` (plain data; JSON-able).

    Parameters
    ----------
    tracking : TrackingResult
        :func:`usdibl.usd.light_tracks.measure_tracks`'s (its ``far_field`` may be None).

    Returns
    -------
    dict
        ``tolerance``; ``lights``: per light ``varies`` (time samples needed), ``intensity_range``
        [min, max] of the intensity scale over the take (1 = the static model's), ``steady_offset``
        and ``steady_scale`` (a steady light at another level than the static model's: one
        value), ``colour_range``
        ([min RGB], [max RGB] of the colour ratio), ``max_change``, ``bound`` (the change the
        intensity, and the colour, had to exceed: tolerance + the noise allowance), ``hidden_frames`` (frame numbers
        interpolated), ``flags``; ``varying`` (their names); ``frames_without_light``;
        ``far_field`` (varies, mean-radiance range, unseen frames, held segments) or None.
    """
    from .spatial.light_tracking import COLOUR_NOISE_FACTOR, NOISE_SIGMAS

    frames = [int(f) for f in tracking.frames]
    lights = {}
    for t in tracking.tracks:
        lights[t.name] = {"varies": bool(t.varies),
                          "intensity_range": [float(np.min(t.scale)), float(np.max(t.scale))],
                          "colour_range": [[float(c) for c in np.min(t.colour, axis=0)],
                                           [float(c) for c in np.max(t.colour, axis=0)]],
                          "max_change": float(t.max_change), "steady_offset": bool(t.steady_offset),
                          "steady_scale": float(t.steady_scale),
                          "bound": [tracking.tolerance + NOISE_SIGMAS * float(t.noise),
                                    tracking.tolerance + NOISE_SIGMAS * COLOUR_NOISE_FACTOR * float(t.noise)],
                          "hidden_frames": [frames[i] for i in t.hidden_frames], "flags": list(t.flags)}
    ff = tracking.far_field
    far = None if ff is None else {"varies": bool(ff.varies), "max_change": float(ff.max_change),
                                   "mean_radiance_range": [float(np.min(ff.mean_radiance)),
                                                           float(np.max(ff.mean_radiance))],
                                   "static_mean_radiance": float(ff.static_mean), "unseen_frames": ff.unseen_frames,
                                   "segments": [list(s) for s in ff.segments], "flags": list(ff.flags)}
    return {"tolerance": float(tracking.tolerance), "frames": frames, "lights": lights,
            "varying": [n for n, r in lights.items() if r["varies"]],
            "frames_without_light": list(tracking.frames_without_light), "far_field": far}
