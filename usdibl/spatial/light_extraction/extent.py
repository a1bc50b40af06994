"""A planar light's extent from its pixels' coverage (issues 15 and 12; seventh session, HH).

The fitted shape's edges sit where the rays cross the bright threshold
(:attr:`~usdibl.spatial.light_extraction.settings.LightSettings.bright_relative`): with pixels
whose footprint on the light is a few centimetres, that edge is a pixel off either way, and a
0.6 m lamp's area 5 - 20 % off (the take family, HD7). A pixel that the light covers by a share
c reads ``Y = c Y_light + (1 - c) Y_surround``; the light's area seen from one view is the sum,
over that view's pixels that cross the light's plane near it, of ``c`` times the pixel's
footprint on the plane (solid angle x t^2 / |cos|). A half-covered pixel counts half: the sum
does not depend on any threshold.

:func:`coverage_area` measures it per view; :func:`rescaled_to_coverage` scales a fitted rect or
disk (centre, orientation and aspect kept) to the views' median when they agree.
:data:`EXTENT_FROM_COVERAGE` switches the rule into the extraction (on by default).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from ..light import AreaLight
from .rays import SampleSet, plane_hits
from .room import FACE_SNAP_DEG
from .vectors import perp_frame

__all__ = ["EXTENT_FROM_COVERAGE", "Coverage", "coverage_area", "rescaled_to_coverage"]

#: Whether the extraction rescales a planar light to its pixels' coverage area. On since the
#: eighth session: built and measured in the seventh (docs/spatial_family.md "A light's extent
#: from its pixels' coverage": the take family's 32 lights' area error median 3.3 -> 0.8 %, worst
#: 17.8 -> 3.4 %; tracks within 3 % in 8 of 8 takes, was 4), then checked on the full-size room
#: family (the eighth session's runs, docs/spatial_family.md "The final code of the eighth session").
EXTENT_FROM_COVERAGE = True

#: The window beyond the fitted outline in which pixels count, in pixel footprints on the plane
#: (2: the fitted edge is within about one footprint of the true one, HD7's 1 - 5 cm at 2 - 4 cm
#: footprints, plus the pixel's own width).
MARGIN_FOOTPRINTS = 2.0
#: The surround's level is the median of the pixels in the ring from the margin to twice it.
SURROUND_FOOTPRINTS = 4.0
#: Each view's surround from its own ring pixels (at least MIN_VIEW_PIXELS; else all views'):
#: behind a hanging lamp each view sees another background.
PER_VIEW_SURROUND = True
#: Fewest views with a measurement (each with at least MIN_VIEW_PIXELS inside its window).
MIN_VIEWS = 2
MIN_VIEW_PIXELS = 4
#: The views agree when their areas' interquartile range is within this share of the median
#: (0.1: the per-view noise of a 0.36 m^2 lamp at 2 - 4 cm footprints is 1 - 4 %, HH7).
AGREE_SPREAD = 0.1
#: The rescale is applied only within this factor of the fitted area either way (1.5: the
#: family's threshold fits are -10 .. +18 % off; a larger change is a neighbour in the window).
MAX_AREA_RATIO = 1.5
#: A fitted plane within FACE_SNAP_DEG of a world axis (but more than LEVEL_MIN_DEG off it) is
#: measured levelled too, and the plane on which the views agree better is kept: the stage mounts
#: such a light on its face later (room.FACE_SNAP_DEG, seating), keeping its width and height,
#: and on a tilted plane the views' parallax makes them disagree (take family seed 6's strip,
#: fitted 8.5 degrees off its ceiling: area 0.89 of the truth, views' spread 0.08; levelled 1.00,
#: 0.02). 0.5 degrees: fit_rays.AXIS_PLANE_MIN_DEG.
LEVEL_MIN_DEG = 0.5
#: A plane fitted between FACE_SNAP_DEG and this far off a world axis is measured levelled too,
#: and the levelled plane replaces it only where the fitted plane's views disagree (spread over
#: AGREE_SPREAD) and the levelled one's agree: a lamp tilted on purpose keeps its tilt, one whose
#: plane search landed in a tilted optimum is turned. Twelfth session: the family's seed 17
#: hanging 0.20 x 0.73 m rect, fitted 15 - 21 degrees tilted from 3 m (5 px across its short
#: side): views' spread 0.46 - 0.50 on the fitted plane, 0.03 levelled, where the coverage is
#: 0.146 - 0.148 m^2 against the true 0.147.
LEVEL_MAX_DEG = 30.0
#: Whether a light whose levelled plane is kept (above) is turned onto it (flag
#: ``levelled-by-coverage``); within FACE_SNAP_DEG the stage's mounting on a room face does that
#: later for a light on a face, and this turns a hanging one too.
TURN_TO_LEVEL = True
#: A planar light with fewer than MIN_VIEW_PIXELS pixels wholly inside its outline (a lamp 3 - 6
#: px across: its edge pixels are most of it) has no interior level to read; its coverage is then
#: measured at its fitted radiance's luminance (the rect texture's, which its sharpest pixels set).
#: Power is what this keeps: with a level L and no clip at full coverage the area times
#: (L - surround) is the pixels' excess flux whatever L is. Not for a light
#: whose radiance came from its flux (``flux-radiance``: its power is already the flux rule's).
#: Twelfth session: the family's mirror-ball seed 23 wall rect, 4.5 px, was left 13 % small.
COVERAGE_AT_FITTED_LEVEL = True
#: Smallest |cos| of a ray with the light's plane (0.2: 78 degrees; a grazing pixel's footprint
#: is long and its coverage a sliver).
MIN_COS = 0.2


@dataclass(frozen=True)
class Coverage:
    """The per-view coverage areas of a planar light (m^2), their median and spread, and where
    the light's level came from (``interior``: its pixels wholly inside; ``fitted``: the fit's,
    :data:`COVERAGE_AT_FITTED_LEVEL`; ``given``: the caller's)."""

    per_view: NDArray
    median: float
    spread: float
    surround: float
    level: str = "interior"

    @property
    def agree(self) -> bool:
        return self.per_view.size >= MIN_VIEWS and self.spread <= AGREE_SPREAD


def _outside(shape: str, a: NDArray, b: NDArray, half_w: float, half_h: float, r: float) -> NDArray:
    """How far each in-plane point lies outside the outline (negative inside), per point margin."""
    if shape == "disk":
        return np.hypot(a, b) - r
    return np.maximum(np.abs(a) - half_w, np.abs(b) - half_h)


def coverage_area(smp: SampleSet, shape: str, centre: NDArray, n: NDArray, ex: NDArray, ey: NDArray,
                  w: float, hgt: float, r: float, y_light: float | None = None, *,
                  y_fitted: float | None = None) -> Coverage | None:
    """The light's area per view from its pixels' coverage; None when too few views measure it.

    ``n`` is the emission direction (the views' rays arrive against it), ``ex``/``ey`` the
    outline's axes (a rect's width and height), ``r`` a disk's radius, ``y_light`` the light's
    luminance (None: the median of the pixels wholly inside the outline, at least
    MIN_VIEW_PIXELS of them). ``y_fitted``, the fit's luminance, stands in where fewer pixels
    lie wholly inside (:data:`COVERAGE_AT_FITTED_LEVEL`); a pixel brighter than it then counts
    more than its footprint (no clip at full coverage), so that the sum is the pixels' excess
    flux over ``y_fitted - surround`` and keeps the light's power. Uses the unclaimed valid
    samples (:meth:`SampleSet.near`).
    """
    n = np.asarray(n, np.float64)
    reach = (r if shape == "disk" else 0.5 * math.hypot(w, hgt))
    rays = smp.near(np.asarray(centre, np.float64), 2.0 * reach)
    if len(rays) == 0:
        return None
    sel, t, _, _, cos = plane_hits(rays, np.asarray(centre, np.float64), n, *perp_frame(n), min_cos=MIN_COS)
    front = cos < 0
    sel, t, cos = sel[front], t[front], cos[front]
    hit = rays.o[sel] + t[:, None] * rays.d[sel] - np.asarray(centre, np.float64)
    a, b = hit @ np.asarray(ex, np.float64), hit @ np.asarray(ey, np.float64)
    area_px = rays.sa[sel] * t * t / np.abs(cos)
    side = np.sqrt(area_px)
    out = _outside(shape, a, b, 0.5 * w, 0.5 * hgt, r)
    margin = MARGIN_FOOTPRINTS * side
    inside = out <= margin
    ring = (out > margin) & (out <= SURROUND_FOOTPRINTS * side)
    if not ring.any() or not inside.any():
        return None
    y = rays.y[sel]
    y_s = float(np.median(y[ring]))
    level, full_clip = "given", True
    if y_light is None:
        interior = out <= -side
        if np.count_nonzero(interior) >= MIN_VIEW_PIXELS:
            y_light, level = float(np.median(y[interior])), "interior"
        elif y_fitted is not None:      # too few pixels wholly inside: the fit's level, its power kept
            y_light, level, full_clip = float(y_fitted), "fitted", False
        else:
            return None
    if y_light <= y_s:
        return None
    frames = smp.frame[rays.idx[sel]]
    areas = []
    for f in np.unique(frames[inside]):
        k = inside & (frames == f)
        if np.count_nonzero(k) < MIN_VIEW_PIXELS:
            continue
        k_ring = ring & (frames == f)     # this view's surround (a hanging lamp's background differs per view)
        y_f = float(np.median(y[k_ring])) if PER_VIEW_SURROUND and np.count_nonzero(k_ring) >= MIN_VIEW_PIXELS else y_s
        if y_f >= y_light:
            continue
        c = np.clip((y[k] - y_f) / (y_light - y_f), 0.0, 1.0 if full_clip else None)
        areas.append(float(np.sum(c * area_px[k], dtype=np.float64)))
    if len(areas) < MIN_VIEWS:
        return None
    per_view = np.asarray(areas)
    med = float(np.median(per_view))
    q1, q3 = np.percentile(per_view, [25, 75])
    return Coverage(per_view, med, float((q3 - q1) / med) if med > 0 else float("inf"), y_s, level)


def rescaled_to_coverage(light: AreaLight, smp: SampleSet) -> AreaLight:
    """The planar light scaled (centre, orientation, aspect kept; a disk its radius) to its
    pixels' coverage area when the views agree, the measurement in ``stats["coverage"]``; a
    sphere, or a light whose views disagree, as it was. A light whose radiance came from its
    pixels' flux (flag ``flux-radiance``) keeps its power: its radiance scales by the inverse."""
    if light.shape not in ("rect", "disk") or light.radiance is None:
        return light
    m = np.asarray(light.world_from_light, np.float64)
    centre = m[:3, 3]
    y_fit = float(np.asarray(light.radiance, np.float64) @ np.asarray(smp.weights, np.float64))
    at_fit = COVERAGE_AT_FITTED_LEVEL and "flux-radiance" not in light.flags and y_fit > 0
    planes = dict(_planes(m))
    covs = {}
    for plane, (n, ex, ey) in planes.items():
        cov = coverage_area(smp, light.shape, centre, n, ex, ey, light.width, light.height, light.radius,
                            y_fitted=y_fit if at_fit else None)
        if cov is not None:
            covs[plane] = cov
    fitted_spread = covs["fitted"].spread if "fitted" in covs else math.inf
    if "tilted-level" in covs and not (fitted_spread > AGREE_SPREAD and covs["tilted-level"].agree):
        del covs["tilted-level"]        # beyond FACE_SNAP_DEG only where the fitted plane's views disagree
    fitted = light.width * light.height if light.shape == "rect" else math.pi * light.radius ** 2
    if not covs or fitted <= 0:
        return light
    plane = min(covs, key=lambda q: covs[q].spread)
    cov = covs[plane]
    stats = {**light.stats, "coverage": {"area_m2": cov.median, "fitted_area_m2": fitted, "spread": cov.spread,
                                         "views": int(cov.per_view.size), "surround": cov.surround, "plane": plane,
                                         "level": cov.level}}
    ratio = cov.median / fitted
    if not cov.agree or not (1.0 / MAX_AREA_RATIO <= ratio <= MAX_AREA_RATIO):
        return replace(light, stats=stats)
    k = math.sqrt(ratio)
    flags = (*light.flags, "extent-coverage")
    wfl = m
    if plane != "fitted" and TURN_TO_LEVEL:      # onto the plane on which its views agree
        n2, ex2, _ = planes[plane]
        wfl = m.copy()
        wfl[:3, 0], wfl[:3, 1], wfl[:3, 2] = ex2, np.cross(-n2, ex2), -n2
        flags = (*flags, "levelled-by-coverage")
        turned = math.degrees(math.acos(min(1.0, abs(float(n2 @ planes["fitted"][0])))))
        stats["coverage"].update(turned_deg=turned, fitted_spread=fitted_spread)
    out = replace(light, world_from_light=wfl, width=light.width * k, height=light.height * k,
                  radius=light.radius * k, stats=stats, flags=tuple(dict.fromkeys(flags)))
    if "flux-radiance" in light.flags:
        tex = (np.asarray(light.texture, np.float64) / ratio).astype(np.float32)
        out = replace(out, texture=tex, radiance=np.asarray(light.radiance, np.float64) / ratio)
    return out



def _planes(m: NDArray) -> list[tuple[str, tuple[NDArray, NDArray, NDArray]]]:
    """The light's plane (emission direction, x and y axes) and, within LEVEL_MAX_DEG of a world
    axis, the levelled one (the axes projected onto it): ``levelled`` within FACE_SNAP_DEG,
    ``tilted-level`` beyond it."""
    ex, ey = m[:3, 0] / np.linalg.norm(m[:3, 0]), m[:3, 1] / np.linalg.norm(m[:3, 1])
    n = -m[:3, 2] / np.linalg.norm(m[:3, 2])
    out = [("fitted", (n, ex, ey))]
    j = int(np.argmax(np.abs(n)))
    off = math.degrees(math.acos(min(1.0, abs(float(n[j])))))
    if LEVEL_MIN_DEG <= off <= LEVEL_MAX_DEG:
        n2 = np.zeros(3)
        n2[j] = math.copysign(1.0, float(n[j]))
        ex2 = ex - (ex @ n2) * n2
        ex2 /= np.linalg.norm(ex2)
        ey2 = np.cross(n2, ex2)
        out.append(("levelled" if off <= FACE_SNAP_DEG else "tilted-level", (n2, ex2, ey2 if ey2 @ ey >= 0 else -ey2)))
    return out
