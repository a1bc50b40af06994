"""Steps 5 to 7 with radiance samples: plane by ray agreement, shape and extent from the hits,
texture and energy from the rays.

The rays passing within the window radius of the region's photo-consistent core are
intersected with candidate planes (:func:`usdibl.spatial.light_extraction.plane.inconsistency`):
coarse (one-voxel cells, a third of the rays), then fine (half-voxel cells), and last with the
window shrunk to the fitted light's edges. On the emitter the rays of every capture position
meet the same spot: it is the narrowest, sharpest cross-section of the converging cones.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..light import AreaLight
from . import extent
from .crop import Crop
from . import flux
from .flux import FLUX_MAX_RATIO, UNRESOLVED_PX, flux_radiance, flux_views, moment_radius
from .make import make_light
from .outline import ball_or_disk, outline_slope
from .ownership import foreign_rays, triangulate
from .plane import (EDGE_OFFSET_VOXELS, EDGE_TILT_STEP, FINE_OFFSET_VOXELS, FINE_TILT_STEP, OFFSET_SCAN_SPAN,
                    OFFSET_SCAN_STEPS, WINDOW_ATTEMPTS, WINDOW_GROWTH, WINDOW_REACH, inconsistency, nelder_mead_plane,
                    optimise_plane, window_radius)
from .rays import RaySet, SampleSet, subsample_rays
from .regions import Candidate
from .settings import LightSettings
from .shape import FACING_DEG, choose_shape, fit_to_world, prefer_sphere, rays_inside, shape_fits, span_px
from .texture import FOOTPRINT_MIN_COS, MIN_INTERIOR_SAMPLES, texture_from_rays
from .vectors import normalised, outline, perp_frame, sphere_frame

__all__ = ["fit_with_rays", "EDGE_BAND", "FEW_SAMPLES"]

log = logging.getLogger("usdibl.spatial.lights")

#: Rays within +-5 % (of the seed's luminance) of the bright threshold straddle an edge: they
#: say nothing about which side it is on (a 2 x 2 supersampled pixel is exactly half bright for
#: a quarter pixel), so the fits leave them out.
EDGE_BAND = 0.05

#: Rays brighter than OVER_BRIGHT x the seed's luminance belong to another, far brighter source
#: seen past the region (the sun through a window next to a lamp: 20 - 200 x the lamps in the
#: family); they are neither bright nor dark for this region's fits (8: a lamp's own hot spot
#: stays within a few times its seed voxel's mean).
OVER_BRIGHT = 8.0

#: A plane whose normal is more than 70 degrees from the bright rays' mean direction is a
#: degenerate optimum of the agreement (hits spread along a grazing plane fill one cell each, so
#: every cell "agrees"): no emitter is seen edge-on from every capture position. The plane
#: searches give such planes the worst cost; should one still end there, it is replaced by the
#: plane facing the mean view at its best offset (flag ``plane-facing-view``; lamps far from a
#: small probe grid, where the rays' parallax is a few degrees).
GRAZING_PLANE_COS = math.cos(math.radians(70.0))
#: Rounds of the facing plane's offset scan after the coarse one (2: a hundredth of the window's
#: radius, below a voxel).
FACING_REFINE_ROUNDS = 2

#: A plane found within AXIS_PLANE_DEG of a world axis (but more than AXIS_PLANE_MIN_DEG off
#: it) is tried along that axis too, at its best offset, and the plane whose shapes explain the
#: bright rays better is kept (flag ``plane-on-axis``). Ray agreement alone left large flush
#: panels tilted above their ceilings at the issue's full sizes (512 px lat-longs; family seed 1:
#: a 1.65 m^2 panel 8 degrees and 9 cm, seed 8: a 1.03 x 0.36 m panel 23 degrees and 10 cm,
#: then dropped as outside the room) and the take room's at 128 px by 4 - 12 degrees. Sets are
#: levelled and lamps mounted on their faces, but the rays decide: a tilted lamp keeps its tilt
#: when it explains them better. 25 degrees: beyond the family's worst (23); 0.5 degrees: below
#: the fine search's tilt step (0.03 rad).
AXIS_PLANE_DEG = 25.0
AXIS_PLANE_MIN_DEG = 0.5
#: A plane more than AXIS_PLANE_DEG from every world axis (between two: take seed 3's strip at 512
#: px, ninth session, fitted 48 and 49 degrees off the X and Y axes, rect residual 0.58, and
#: dropped; on its ceiling 0.05) is tried along every axis within this angle, the shapes judge.
AXIS_FALLBACK_DEG = 60.0

#: Fewest unclaimed bright rays near a region for a fit (3: a sphere's centre needs three lines).
MIN_BRIGHT_RAYS = 3

#: The coarse plane search uses a third of ``max_rays`` (at least 1000): it only has to find
#: the basin the fine search refines.
COARSE_RAY_DIVISOR = 3
MIN_COARSE_RAYS = 1000

#: Cell edge of the fine and edge searches, voxels (half a voxel: the coarse search's is one).
FINE_CELL_VOXELS = 0.5

#: The edge search's window: the fitted light's radius plus 3 voxels (its edges and their blur).
EDGE_WINDOW_VOXELS = 3.0

#: The rays a light explains pass within its radius (a rect: half its diagonal) plus 2 voxels.
EXPLAINED_MARGIN_VOXELS = 2

#: A region's own rays are tested for crossing it within this many window radii of its core
#: along each ray (2: the region's cone reaches past the window on both sides).
OWN_REACH_WINDOWS = 2.0

#: A first fit whose shape leaves this share of its bright rays unexplained (or more) is fitted
#: again on the region's own rays, and the better of the two kept (0.3: the level at which the
#: light is flagged unsure, :data:`usdibl.spatial.lights.UNSURE_RESIDUAL`). Until the fourth
#: session only a failed fit (``max_residual``, 0.5) was retried: family seed 8's hanging ball
#: next to a flush panel took the panel's stray rays into its window, its triangulated centre
#: moved 21 cm towards the panel (sphere residual 1.0) and a rect of residual 0.36 won; on its
#: own rays it is a ball (residual 0.14, centre 2.6 cm off).
RETRY_RESIDUAL = 0.1

#: A light fitted from fewer bright rays than this is flagged ``few-samples``.
FEW_SAMPLES = 20


@dataclass
class _Search:
    """Where the window search ended: the rays of the last window and the plane and fits on it."""

    rays: RaySet
    bright: NDArray
    clear: NDArray
    n_bright: int
    radius: float
    p0: NDArray
    n: NDArray
    fits: dict[str, Any]
    residuals: dict[str, float]
    best: str
    flags: list[str]
    n_agree: NDArray | None = None    # the ray-agreement plane's normal (before the axis candidate)


def _grazing(n: NDArray, m: NDArray) -> bool:
    """Whether the plane of normal n is seen edge-on along the mean view m (the worst cost)."""
    return abs(float(np.dot(n, m))) < GRAZING_PLANE_COS


def _facing_plane(cost, m: NDArray, c0: NDArray, radius: float) -> tuple[NDArray, NDArray]:
    """The plane facing the mean view ``m`` at the offset (along it) of least cost."""
    u, v = perp_frame(m)
    offs = np.linspace(-OFFSET_SCAN_SPAN * radius, OFFSET_SCAN_SPAN * radius, OFFSET_SCAN_STEPS)
    best = min(offs, key=lambda o: cost(c0 + o * m, m, u, v))
    step = float(offs[1] - offs[0])
    for _ in range(FACING_REFINE_ROUNDS):        # each round: the best step's neighbourhood, 10x finer
        offs = best + np.linspace(-step, step, OFFSET_SCAN_STEPS)
        best = min(offs, key=lambda o: cost(c0 + o * m, m, u, v))
        step = float(offs[1] - offs[0])
    return c0 + best * m, m


def _fit_reach(fit: Any, shape: str, p0: NDArray) -> float:
    """How far the fitted light reaches from the window's centre ``p0``: its centre's distance
    plus its radius (a rect: half its diagonal). Until the fourth session the farthest bright
    point was taken, and a stray bright ray (another lamp's, crossing the plane) always reaches
    the rim: family seed 8's flush panel, fitted at 512 px in its first window (rect residual
    0.02 on the ceiling), grew the window twice for the nearby ball's rays and ended 23 degrees
    tilted above the ceiling (residual 0.26), then outside the room."""
    if shape == "sphere":
        c, r, _ = fit
        return float(np.linalg.norm(np.asarray(c) - p0)) + float(r)
    return float(np.linalg.norm(fit.centre)) + float(fit.radius)


def _axis_planes(cost, n: NDArray, p0: NDArray, radius: float) -> list[tuple[NDArray, NDArray]]:
    """The plane along the world axis nearest to ``n`` (within :data:`AXIS_PLANE_DEG`, and not
    already on it), at its offset of least ``cost``: a candidate the shapes judge. Beyond
    AXIS_PLANE_DEG from every axis (between two), each axis within :data:`AXIS_FALLBACK_DEG` is one."""
    j = int(np.argmax(np.abs(n)))
    off = math.degrees(math.acos(min(1.0, abs(float(n[j])))))
    if off < AXIS_PLANE_MIN_DEG:
        return []
    if off > AXIS_PLANE_DEG:      # between the axes: every axis within AXIS_FALLBACK_DEG is a candidate
        out = []
        for k in range(3):
            if math.degrees(math.acos(min(1.0, abs(float(n[k]))))) <= AXIS_FALLBACK_DEG:
                m = np.zeros(3)
                m[k] = 1.0 if n[k] > 0 else -1.0
                out.append(_facing_plane(cost, m, p0, radius))
        return out
    m = np.zeros(3)
    m[j] = 1.0 if n[j] > 0 else -1.0
    return [_facing_plane(cost, m, p0, radius)]


def _search_window(crop: Crop, cand: Candidate, smp: SampleSet, settings: LightSettings, flags: list[str],
                   exclusive: bool = False) -> _Search | str:
    """Plane and shapes in a window that grows while the fitted light reaches its rim;
    ``exclusive``: the bright rays that cross no voxel of the region (another lamp's) are left out."""
    h = crop.h
    c0 = cand.core_centroid
    radius = window_radius(cand, h)
    bright_thr = settings.bright_relative * cand.seed_y
    for attempt in range(WINDOW_ATTEMPTS):
        rays = smp.near(c0, radius)
        if exclusive:
            foreign = foreign_rays(crop, cand, rays, rays.y >= bright_thr, c0, OWN_REACH_WINDOWS * radius)
            rays = rays.subset(np.flatnonzero(~foreign))
            if attempt == 0:     # where the capture positions' views of the region meet
                c1 = triangulate(rays, (rays.y >= bright_thr) & (rays.y <= OVER_BRIGHT * cand.seed_y),
                                 smp.frame[rays.idx])
                if c1 is not None and np.linalg.norm(c1 - c0) < radius:
                    c0 = c1
                    rays = smp.near(c0, radius)
                    foreign = foreign_rays(crop, cand, rays, rays.y >= bright_thr, c0, OWN_REACH_WINDOWS * radius)
                    rays = rays.subset(np.flatnonzero(~foreign))
        over = rays.y > OVER_BRIGHT * cand.seed_y      # another, far brighter source (the sun) passing by
        bright = (rays.y >= bright_thr) & ~over
        clear = (np.abs(rays.y / cand.seed_y - settings.bright_relative) > EDGE_BAND) & ~over
        nb = int(bright.sum())
        if nb < MIN_BRIGHT_RAYS:
            return (f"{nb} unclaimed bright ray(s) pass within {radius:.3f} m of the region "
                    "(its rays belong to an earlier light, or the region is not an emitter)")
        sub = subsample_rays(rays, settings.max_rays)
        sub_coarse = subsample_rays(rays, max(settings.max_rays // COARSE_RAY_DIVISOR, MIN_COARSE_RAYS))
        mean_dir = -normalised(rays.d[bright].mean(axis=0))
        starts = [mean_dir] + list(cand.axes) + list(cand.core_axes)

        def coarse(p: NDArray, n: NDArray, u: NDArray, v: NDArray, sub=sub_coarse, radius=radius,
                   m=mean_dir) -> float:
            return 1.0 if _grazing(n, m) else inconsistency(sub, p, n, u, v, radius, h)

        def fine(p: NDArray, n: NDArray, u: NDArray, v: NDArray, sub=sub, radius=radius, m=mean_dir) -> float:
            return 1.0 if _grazing(n, m) else inconsistency(sub, p, n, u, v, radius, FINE_CELL_VOXELS * h)

        p0, n, _ = optimise_plane(coarse, starts, c0, radius, h)
        p0, n, _ = nelder_mead_plane(fine, n, p0, radius, FINE_TILT_STEP, FINE_OFFSET_VOXELS * h)
        if abs(float(np.dot(n, mean_dir))) < GRAZING_PLANE_COS:
            p0, n = _facing_plane(fine, mean_dir, c0, radius)
            flags = flags + ["plane-facing-view"]
        planes = [(p0, n)] + _axis_planes(fine, n, p0, radius)
        tried = []
        for p_k, n_k in planes:
            if float(np.mean(rays.d[bright] @ n_k)) > 0:
                n_k = -n_k     # emission towards the capture positions: bright rays arrive against n
            f_k = shape_fits(rays, bright, clear, p_k, n_k, radius, settings, smp.frame[rays.idx])
            if f_k[0]:
                tried.append((min(f_k[1].values()), len(tried), p_k, n_k, f_k))
        if not tried:
            return "no shape could be fitted to the bright rays"
        n_agree = tried[0][3] if tried[0][1] == 0 else None
        _, k_best, p0, n, (fits, residuals, _, _) = min(tried, key=lambda q: (q[0], q[1]))
        if k_best > 0:
            flags = flags + ["plane-on-axis"]
        best = choose_shape(fits, residuals)
        reach = _fit_reach(fits[best], best, p0)
        if reach < WINDOW_REACH * radius or attempt == WINDOW_ATTEMPTS - 1:
            if reach >= WINDOW_REACH * radius:
                flags = flags + ["window-limited"]
            break
        radius *= WINDOW_GROWTH
    return _Search(rays, bright, clear, nb, radius, p0, n, fits, residuals, best, flags, n_agree)


def _refine_on_edges(s: _Search, smp: SampleSet, h: float, settings: LightSettings) -> None:
    """Last refinement of a planar light: the agreement of the rays near the fitted light only
    (its edges); kept when the chosen shape's residual does not grow."""
    u, v = perp_frame(s.n)
    fit = s.fits[s.best]
    centre = s.p0 + fit.centre[0] * u + fit.centre[1] * v
    tight = fit.radius + EDGE_WINDOW_VOXELS * h
    near = subsample_rays(smp.near(centre, tight), settings.max_rays)

    m = -normalised(s.rays.d[s.bright].mean(axis=0))

    def local(p: NDArray, n: NDArray, u: NDArray, v: NDArray) -> float:
        return 1.0 if _grazing(n, m) else inconsistency(near, p, n, u, v, tight, FINE_CELL_VOXELS * h)

    p1, n1, _ = nelder_mead_plane(local, s.n, centre, tight, EDGE_TILT_STEP, EDGE_OFFSET_VOXELS * h)
    if float(np.dot(n1, s.n)) < 0:
        n1 = -n1
    fits1, residuals1, _, _ = shape_fits(s.rays, s.bright, s.clear, p1, n1, s.radius, settings, smp.frame[s.rays.idx])
    if s.best in fits1 and residuals1[s.best] <= s.residuals[s.best]:
        s.p0, s.n, s.fits, s.residuals = p1, n1, fits1, residuals1
        s.best = choose_shape(s.fits, s.residuals)


def _round_radiance(final: RaySet, s_in: NDArray, t_in: NDArray, lx: NDArray, ly: NDArray, cos_in: NDArray,
                    foot_rad: NDArray, shape: str, r: float) -> NDArray:
    """1 x 1 texture of a disk or sphere: the mean of the samples wholly inside it (or of all)."""
    foot = t_in * foot_rad / (np.maximum(np.abs(cos_in), FOOTPRINT_MIN_COS) if shape == "disk" else 1.0)
    rho = np.hypot(lx, ly) if shape == "disk" else lx
    inner = rho <= r - foot
    pick = s_in[inner] if np.count_nonzero(inner) >= MIN_INTERIOR_SAMPLES else s_in
    return final.rgb[pick].mean(axis=0).reshape(1, 1, 3)


def _emitter(crop: Crop, cand: Candidate, smp: SampleSet, settings: LightSettings, s: _Search
             ) -> tuple[AreaLight, NDArray] | str:
    """The light of the final fit, its texture and energy from every ray it explains (steps 7-8)."""
    h = crop.h
    best, n = s.best, s.n
    u, v = perp_frame(n)
    if best == "sphere":
        c, r, _ = s.fits["sphere"]
        n, ex, ey = sphere_frame()
        centre, w, hgt = c, 2 * r, 2 * r
    else:
        fit = s.fits[best]
        centre, ex, ey, w, hgt = fit_to_world(fit, s.p0, u, v, n)
        r = fit.radius
    # the rays the light explains, from everywhere (not only the search window)
    final = smp.near(centre, (r if best != "rect" else 0.5 * math.hypot(w, hgt)) + EXPLAINED_MARGIN_VOXELS * h)
    s_in, t_in, lx, ly, cos_in = rays_inside(final, best, centre, n, ex, ey, w, hgt, r)
    if s_in.size == 0:
        return "the fitted shape is hit by no unclaimed ray"
    foot_rad = smp.footprint(final.idx[s_in])
    if best == "rect":
        tex = texture_from_rays(final, s_in, t_in, lx, ly, cos_in, foot_rad, w, hgt, settings)
    else:
        tex = _round_radiance(final, s_in, t_in, lx, ly, cos_in, foot_rad, best, r)
    energy = float(smp.energy[final.idx[s_in]].sum())
    share = energy / smp.total_energy if smp.total_energy > 0 else 0.0
    flags = s.flags
    if s.n_bright < FEW_SAMPLES:
        flags = flags + ["few-samples"]
    if crop.near_border(outline(best, centre, ex, ey, w, hgt, r)):
        flags = flags + ["border"]
    light = make_light(best, centre, n, ex, ey, w, hgt, r, tex, cand, int(s_in.size), share, s.residuals, flags)
    extra = _resolution(final, s_in, t_in, best, w, hgt, r, smp)
    if extra["resolution_px"] < UNRESOLVED_PX:       # a pixel or two: its pixels' flux, not their mean
        light = _flux_corrected(light, smp, settings.bright_relative * cand.seed_y, extra)
    if best != "sphere":     # the capture positions' median distance from the light's plane, their centroid
        extra["view_depth_m"] = float(np.median(t_in * np.abs(cos_in)))
        extra["view_centroid"] = final.o[s_in].mean(axis=0).tolist()
    light = replace(light, stats={**light.stats, **extra})
    log.debug("light %s: residuals %s", light.describe(), s.residuals)
    return light, final.idx[s_in]


def _flux_corrected(light: AreaLight, smp: SampleSet, dark_below: float, extra: dict) -> AreaLight:
    """An unresolved light with the radiance of its pixels' flux (:mod:`.flux`; flag
    ``flux-radiance``, the factor in ``extra["flux_factor"]``), or as it was when the flux is not
    measurable or lies more than :data:`.flux.FLUX_MAX_RATIO` from the fitted radiance."""
    views = flux_views(smp, light.shape, light.centre, light.emission_direction, light.width, light.height,
                       light.radius, dark_below)
    if flux.MOMENT_EXTENT:
        light, views = _moment_fit(light, smp, dark_below, views, extra)
    got = flux_radiance(smp, light.shape, light.centre, light.emission_direction, light.width, light.height,
                        light.radius, dark_below, views)
    old = np.asarray(light.radiance, dtype=np.float64)
    if got is None or not np.all(old > 0):
        return light
    ratio = got / old
    lum = float(np.mean(ratio))
    if not (1.0 / FLUX_MAX_RATIO <= lum <= FLUX_MAX_RATIO):
        return light
    extra["flux_factor"] = lum
    tex = (np.asarray(light.texture, dtype=np.float64) * ratio).astype(np.float32)
    return replace(light, texture=tex, radiance=got, flags=tuple(dict.fromkeys((*light.flags, "flux-radiance"))))


def _bounding(light: AreaLight) -> float:
    """Radius of the smallest ball about the light's centre that holds it."""
    return 0.5 * math.hypot(light.width, light.height) if light.shape == "rect" else float(light.radius)


def _with_frame(light: AreaLight, centre: NDArray | None = None, shape: str | None = None) -> AreaLight:
    """The light moved to ``centre`` and/or turned into a ball (identity frame, a 1 x 1 texture)."""
    m = np.asarray(light.world_from_light, dtype=np.float64).copy()
    if centre is not None:
        m[:3, 3] = centre
    if shape != "sphere":
        return replace(light, world_from_light=m)
    n, ex, ey = sphere_frame()
    m[:3, 0], m[:3, 1], m[:3, 2] = ex, ey, -n
    tex = np.asarray(light.radiance, dtype=np.float32).reshape(1, 1, 3)
    return replace(light, shape="sphere", world_from_light=m, texture=tex,
                   fit_residual=float(light.residuals.get("sphere", light.fit_residual)))


def _views_facing_deg(views: list, n: NDArray) -> float:
    """Angle (degrees) between ``n`` and the views' mean direction from the light (90 without views)."""
    if not views:
        return 90.0
    m = normalised(np.mean([fv.to_view for fv in views], axis=0))
    return float(np.degrees(np.arccos(np.clip(abs(float(np.dot(m, n))), 0.0, 1.0))))


def _turned(light: AreaLight, n: NDArray) -> AreaLight:
    """A planar light turned to emit along ``n`` (its width axis projected into the new plane)."""
    m = np.asarray(light.world_from_light, dtype=np.float64).copy()
    ex = m[:3, 0] - float(np.dot(m[:3, 0], n)) * n
    if float(np.linalg.norm(ex)) < 1e-6:
        ex, _ = perp_frame(n)
    ex = normalised(ex)
    m[:3, 0], m[:3, 1], m[:3, 2] = ex, np.cross(-n, ex), -n
    return replace(light, world_from_light=m)


def _moment_fit(light: AreaLight, smp: SampleSet, dark_below: float, views: list, extra: dict
                ) -> tuple[AreaLight, list]:
    """An unresolved light placed and sized by its views' image moments (:mod:`.flux`, "Size
    from the moments"; flag ``moment-size``): its centre where the views' image centroids meet
    (within :data:`.flux.MOMENT_MAX_SHIFT` bounding radii of the fit, flag ``moment-centre``); its
    shape and facing, which its rays do not fix: a ball where the views' flux does not follow
    their obliquity to the fitted plane (:func:`.flux.obliquity_slope` under
    :data:`.flux.MOMENT_BALL_SLOPE`), or where the obliquities cannot tell and the plane faces
    every view (within :data:`.shape.FACING_DEG` of their mean direction) more than
    :data:`AXIS_PLANE_DEG` off every world axis; a planar light within :data:`AXIS_PLANE_DEG` of an
    axis is turned onto it (levelled sets mount their lamps on the room's faces: flag
    ``moment-axis``; family seed 11's 10 cm wall rect was fitted 16.5 degrees off its wall, its
    5 cm wall ball as a rect facing the views 46 degrees off every axis); its radius or area from
    the moments (within :data:`.flux.MOMENT_MAX_RATIO` of the fit). The fit's values go to
    ``extra``; returns the light and the views measured about it."""
    flags = []
    c_new = flux.moment_centre(views)
    if c_new is not None and np.linalg.norm(c_new - light.centre) <= flux.MOMENT_MAX_SHIFT * _bounding(light):
        extra["fit_centre"] = light.centre.tolist()
        light = _with_frame(light, centre=c_new)
        views = flux_views(smp, light.shape, light.centre, light.emission_direction, light.width, light.height,
                           light.radius, dark_below)
        flags.append("moment-centre")
    shape = light.shape
    if shape != "sphere":
        slope = flux.obliquity_slope(views, light.emission_direction)
        extra["obliquity_slope"] = slope
        n = light.emission_direction
        j = int(np.argmax(np.abs(n)))
        off_axis = math.degrees(math.acos(min(1.0, abs(float(n[j])))))
        facing = _views_facing_deg(views, n)
        if slope is not None and slope < flux.MOMENT_BALL_SLOPE:
            shape = "sphere"
        elif slope is None and facing <= FACING_DEG and off_axis > AXIS_PLANE_DEG:
            shape = "sphere"      # faces every view, off the room's axes: the rays cannot tell it from a ball
        elif off_axis <= AXIS_PLANE_DEG and off_axis >= AXIS_PLANE_MIN_DEG:
            axis = np.zeros(3)
            axis[j] = 1.0 if n[j] > 0 else -1.0
            extra["fit_normal"] = n.tolist()
            light = _turned(light, axis)
            views = flux_views(smp, light.shape, light.centre, light.emission_direction, light.width, light.height,
                               light.radius, dark_below)
            flags.append("moment-axis")
    if shape == "sphere":
        r = moment_radius(views)
        r_fit = float(light.radius) if light.shape == "sphere" else math.sqrt(light.area / math.pi)
        if r is not None and 1.0 / flux.MOMENT_MAX_RATIO <= r / max(r_fit, 1e-12) <= flux.MOMENT_MAX_RATIO:
            extra.update(fit_shape=light.shape, fit_area_m2=float(light.area), moment_radius_m=r)
            light = replace(_with_frame(light, shape="sphere"), radius=r, width=2.0 * r, height=2.0 * r)
            flags.append("moment-size")
    else:
        a = flux.moment_area(views, shape, light.emission_direction)
        ratio = None if a is None else a / max(light.area, 1e-12)
        if ratio is not None and flux.MOMENT_MAX_RATIO ** -2 <= ratio <= flux.MOMENT_MAX_RATIO ** 2:
            k = math.sqrt(ratio)
            extra.update(fit_area_m2=float(light.area), moment_area_m2=a)
            light = replace(light, width=light.width * k, height=light.height * k, radius=light.radius * k)
            flags.append("moment-size")
    if "moment-size" in flags:
        views = flux_views(smp, light.shape, light.centre, light.emission_direction, light.width, light.height,
                           light.radius, dark_below)
    if flags:
        light = replace(light, flags=tuple(dict.fromkeys((*light.flags, *flags))))
    return light, views


def _resolution(final: RaySet, s_in: NDArray, t_in: NDArray, shape: str, w: float, hgt: float, r: float,
                smp: SampleSet | None = None) -> dict[str, float]:
    """How many pixels the light spans in its nearest view: its extent (a rect's sqrt(w h), a
    disk's or sphere's diameter) over the distance of its nearest hit, in pixel angles (the square
    root of the median solid angle of its rays; with ``smp``, at least the RMS of their pixels' two
    sides, ``SampleSet.footprint``: a mirror ball's pixel near the rim is up to 5.8x longer along
    the ball's radius, and a lamp there spans a pixel or two radially however wide it is across)."""
    extent = math.sqrt(max(w * hgt, 0.0)) if shape == "rect" else 2.0 * r
    pixel = float(np.sqrt(np.median(final.sa[s_in])))
    if smp is not None and s_in.size:
        pixel = max(pixel, math.sqrt(2.0) * float(np.median(smp.footprint(final.idx[s_in]))))
    near = float(np.min(t_in)) if t_in.size else float("inf")
    px = extent / max(near, 1e-9) / max(pixel, 1e-12)
    return {"resolution_px": float(px), "nearest_view_m": near, "pixel_rad": pixel}


def fit_with_rays(crop: Crop, cand: Candidate, smp: SampleSet, settings: LightSettings, flags: list[str],
                  point_like: bool) -> tuple[AreaLight, NDArray] | str:
    """Plane by ray agreement, shape and extent from the hits, texture and energy from the rays.

    Returns the light and the indices of the samples it explains, or why the region was skipped.
    """
    if point_like:
        flags = flags + ["point-like"]
    out = _fit_once(crop, cand, smp, settings, flags, exclusive=False)
    if isinstance(out, str) or out[0].fit_residual >= min(RETRY_RESIDUAL, settings.max_residual):
        # the window may hold a neighbouring lamp's bright rays: fit again on the region's own
        retry = _fit_once(crop, cand, smp, settings, flags + ["own-rays"], exclusive=True)
        if not isinstance(retry, str) and (isinstance(out, str) or retry[0].fit_residual < out[0].fit_residual):
            return retry
    return out


def _fit_once(crop: Crop, cand: Candidate, smp: SampleSet, settings: LightSettings, flags: list[str],
              exclusive: bool) -> tuple[AreaLight, NDArray] | str:
    """One fit of the region: window search, edge refinement, shape choice, emitter."""
    search = _search_window(crop, cand, smp, settings, flags, exclusive)
    if isinstance(search, str):
        return search
    if search.best != "sphere":
        _refine_on_edges(search, smp, crop.h, settings)
    facing = _facing_deg(search)
    facing_agree = facing if search.n_agree is None else _facing_deg(search, search.n_agree)
    span = _span_px(search)
    # a ball's disk faces the views on the plane where its rays agree; the axis candidate turns it
    search.best = prefer_sphere(search.best, search.residuals, min(facing, facing_agree), span)
    evidence = _outline(search, smp)
    search.best = ball_or_disk(search.best, evidence, list(search.fits), min(facing, facing_agree), search.n,
                               FACING_DEG)      # the views' outlines, or a facing disk off the room's axes
    out = _emitter(crop, cand, smp, settings, search)
    if isinstance(out, str):
        return out
    light, idx = out
    if extent.EXTENT_FROM_COVERAGE:      # the outline scaled to its pixels' coverage area (off by default)
        light = extent.rescaled_to_coverage(light, smp)
    stats = {**light.stats, "facing_deg": facing, "facing_agree_deg": facing_agree, "span_px_disk": span}
    if "disk" in search.fits:        # the planar alternative of a ball (where the rays' plane puts its disk)
        stats["disk_alternative"] = {"centre": _disk_centre(search).tolist(), "normal": search.n.tolist(),
                                     "radius": float(search.fits["disk"].radius)}
    if evidence is not None:
        stats["outline"] = evidence
    return replace(light, stats=stats), idx


def _outline(s: _Search, smp: SampleSet) -> dict[str, float] | None:
    """The views' outline evidence (:func:`.outline.outline_slope`) on the search's disk fit, or
    None without one."""
    if "disk" not in s.fits:
        return None
    return outline_slope(s.rays, s.bright, smp.frame[s.rays.idx], _disk_centre(s), s.n, float(s.fits["disk"].radius))


def _disk_centre(s: _Search) -> NDArray:
    """The world centre of the search's disk fit (its plane's in-plane coordinates)."""
    u, v = perp_frame(s.n)
    d = s.fits["disk"]
    return s.p0 + d.centre[0] * u + d.centre[1] * v


def _span_px(s: _Search) -> float | None:
    """How many pixels the disk fit of the search spans in its nearest view (its diameter over
    the nearest bright ray's distance, in pixel angles: the square root of the bright rays'
    median solid angle), or None without a disk fit."""
    if "disk" not in s.fits or not np.any(s.bright):
        return None
    return span_px(s.rays, s.bright, _disk_centre(s), float(s.fits["disk"].radius))


def _facing_deg(s: _Search, n: NDArray | None = None) -> float:
    """Angle (degrees) between the fitted plane's normal (or ``n``) and the bright rays' mean
    direction (reversed): a disk fitted to a ball faces the capture positions (about 0)."""
    m = -normalised(s.rays.d[s.bright].mean(axis=0))
    n = s.n if n is None else n
    return float(np.degrees(np.arccos(np.clip(abs(float(np.dot(m, n))), -1.0, 1.0))))
