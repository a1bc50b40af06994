"""Step 6, shape and extent: rectangle, disk and sphere fitted to the bright and dark rays.

Each fit places its edges where they misclassify the fewest points (bright outside + dark
inside, :func:`best_threshold`); residual = misclassified / bright; the smallest wins (ties in
:data:`usdibl.spatial.light_extraction.settings.SHAPES` order).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np
from numpy.typing import NDArray

from .ownership import triangulate
from .rays import RaySet, line_distance, plane_hits
from .settings import SHAPES, LightSettings
from .vectors import canonical_axes, perp_frame

__all__ = ["Fit2D", "prefer_sphere", "span_px", "best_threshold", "fit_rect_2d", "fit_disk_2d", "planar_fits", "choose_shape", "fit_to_world",
           "sphere_fit_rays", "rays_inside", "shape_fits"]

#: Rotation search of the rectangle: coarse steps of 3 degrees over 90, then 0.25 degree steps
#: around the best (a quarter degree turns a 1 m edge by 4 mm, below a voxel).
RECT_ANGLE_STEP_DEG = 3.0
RECT_FINE_ANGLE_STEP_DEG = 0.25

#: Trimmed bounding boxes of the rotation search and the edges' start, each tried, the rect
#: misclassifying fewer points kept (the first on a tie): the 0.5-99.5 % percentiles of the
#: bright points (a few mis-tracked rays do not turn the rectangle) and the 5-95 % ones (stray
#: bright rays do not turn or widen it; the edges then move out to the best separation,
#: :func:`best_threshold`); used from 200 bright points on (fewer: the full extent, 0-100 %).
#: Only the first until the fourth session: family seed 8's flush panel (1.03 x 0.36 m) had 5 %
#: stray bright rays on its plane (another lamp's), its 0.5-99.5 % box came out 0.8 - 1.0 m^2 at
#: every angle, the rotation 18 degrees off and every edge collapsed (residual 0.999); the
#: 5-95 % box alone turns the sample room's strip enough to misclassify 4 % of its rays (0.1 %).
RECT_TRIM_PERCENTILES = ((0.5, 99.5), (5.0, 95.0))
#: And (from 200 bright points on) the 5 - 95 % box of the RECT_CORE_SHARE (%) of the bright
#: points nearest their median, for windows where another lamp's rays are a large share of the
#: bright ones. No room of the quick family changes with it (lights only), but the small family
#: of tests/samples/test_room_family.py (whole stage, 64 px) needs it: without it seed 13 (mirror
#: ball) misses its single-probe target there (80: a fifth of the bright points as strays).
RECT_CORE_SHARE = 80.0
RECT_TRIM_MIN_POINTS = 200

#: Rounds of edge-by-edge refinement of the rectangle (4: the edges stop moving after two or
#: three).
RECT_EDGE_ROUNDS = 4

#: Re-centring rounds of the disk on its bright points inside (2: converged after one).
DISK_RECENTRE_ROUNDS = 2

#: Fewest bright rays for a sphere fit (3: the least-squares centre of fewer lines is undetermined).
SPHERE_MIN_RAYS = 3

#: The triangulated ball centre is taken again from the bright rays passing within
#: SPHERE_NEAR_FACTOR x their median distance of it, up to SPHERE_RECENTRE_ROUNDS times, while
#: that lowers the misclassified rays: stray bright rays of another lamp in the window pull the
#: capture positions' mean directions (family seed 8's hanging ball beside a flush panel: 21 cm
#: towards the panel, every bright ray misclassified; 2.6 cm after). 2: a ball's own rays lie
#: within its radius, about twice their median distance from its centre.
SPHERE_NEAR_FACTOR = 2.0
SPHERE_RECENTRE_ROUNDS = 3

#: Largest condition number of the sphere centre's normal equations (1e8: parallel rays have
#: no nearest point; beyond this the centre is noise).
SPHERE_MAX_CONDITION = 1e8

#: A disk fitted facing the capture positions (its normal within FACING_DEG of the mean view)
#: is a sphere when the sphere's residual is at most SPHERE_RESIDUAL_RATIO x the disk's (the
#: family's balls: 1.5 - 3.2 x; its disks, flush or on walls: 3.8 - 18 x, and seen obliquely).
#: With the ball's centre triangulated (:func:`sphere_fit_rays`) the ratio no longer separates
#: them (family seeds 0 - 23, quick sizes: facing disks 1.2 - 4.7, balls left as disks 2.1 - 3.0);
#: 3.5 found 29 of the 55 lights there, 1.0 found 28 and left two balls as disks, and a wall disk
#: seen head-on 3.6 m away (seed 17, ratio 1.6) becomes a ball at 3.5: docs/spatial_family.md.
FACING_DEG = 15.0
SPHERE_RESIDUAL_RATIO = 3.5
#: ... and only when the sphere itself explains the rays to within its outline's pixels: a shape
#: that fits misclassifies about the rays of the pixels along its edge, a ring one pixel wide
#: around a light D pixels across, 4 / D of its area (about half of them on the wrong side), so
#: a sphere leaving more than SPHERE_EDGE_PX / D of the bright rays unexplained is no ball the
#: pixels cannot tell from a disk. The ratio alone depends on the resolution: a true disk's
#: residual falls with the pixels and a ball fitted to it does not, so at the issue's full size
#: (512 px) family seed 14's hanging 0.81 m disk, 112 px across, became a ball (sphere 0.319,
#: disk 0.140: ratio 2.3; at 128 px 4.6) and was lost (docs/spatial_family.md, sixth session).
SPHERE_EDGE_PX = 2.0
#: The span rule keeps a disk only where the disk itself is a sure fit: its residual under 0.3,
#: the level at which a light is flagged ``light_or_bright_wall``
#: (:data:`usdibl.spatial.lights.UNSURE_RESIDUAL`). A bright spot no shape explains (the sample
#: room's empty middle, seeded by hand: disk 0.45, sphere 0.57) is still judged as a ball, and
#: dropped for its residual (``max_residual``), as before.
SURE_DISK_RESIDUAL = 0.3

#: Smallest |cos| of a ray that hits the fitted light (1e-3: only rays in the light's plane are
#: left out; the plane search's :data:`usdibl.spatial.light_extraction.rays.GRAZING_COS` is stricter).
HIT_MIN_COS = 1e-3


def best_threshold(x: NDArray, lab: NDArray, inside_low: bool) -> tuple[float, int]:
    """1D edge that best separates labels: inside is x <= t (``inside_low``) or x >= t.

    Only cuts between distinct coordinates are allowed; among the optimal ones the middle one is
    taken, and the edge lies midway between the two points it separates (the outermost bright
    and the innermost dark point). Returns (threshold, misclassified count).
    """
    if x.size == 0:
        return 0.0, 0
    order = np.argsort(x, kind="stable")
    xs = x[order]
    ls = lab[order].astype(np.int64)
    n = xs.size
    bright_low = np.concatenate([[0], np.cumsum(ls)])       # bright points below cut k (k = 0..n)
    dark_low = np.arange(n + 1) - bright_low
    bright_total = int(bright_low[-1])
    dark_total = n - bright_total
    if inside_low:
        cost = dark_low + (bright_total - bright_low)
    else:
        cost = bright_low + (dark_total - dark_low)
    allowed = np.ones(n + 1, dtype=bool)
    allowed[1:n] = xs[1:] > xs[:-1]
    cost = np.where(allowed, cost, np.iinfo(np.int64).max)
    best = int(cost.min())
    ks = np.flatnonzero(cost == best)
    k = int(ks[(ks.size - 1) // 2])
    if k == 0:
        t = float(xs[0]) - 1e-9
    elif k == n:
        t = float(xs[-1]) + 1e-9
    else:
        t = 0.5 * float(xs[k - 1] + xs[k])
    return t, best


@dataclass(frozen=True)
class Fit2D:
    """A rect or disk fitted in a plane's (u, v) coordinates."""

    shape: str
    centre: NDArray          # (2,) in the plane's (u, v) coordinates
    axes: NDArray            # (2, 2): rows are the light's x and y axes in (u, v)
    extent: NDArray          # (2,) full width and height (disk: the diameter twice)
    radius: float
    errors: int              # misclassified points


def fit_rect_2d(ab: NDArray, bright: NDArray, angle_step_deg: float = RECT_ANGLE_STEP_DEG) -> Fit2D | None:
    """Rectangle (in-plane rotation, 4 edges) best separating bright from dark in-plane points.

    The rotation minimises the area of the trimmed bounding box of the bright points (coarse 3
    degree steps over 90 degrees, then 0.25 degree steps); each edge then minimises the
    misclassified points in its band (:func:`best_threshold`), four rounds. Each trim of
    :data:`RECT_TRIM_PERCENTILES` is tried; the rect with the fewest misclassified points wins.
    """
    nb = int(bright.sum())
    if nb == 0:
        return None
    trims = RECT_TRIM_PERCENTILES if nb >= RECT_TRIM_MIN_POINTS else ((0.0, 100.0),)
    fits = [_rect_from_trim(ab, bright, q, angle_step_deg) for q in trims]
    if nb >= RECT_TRIM_MIN_POINTS:
        fits.append(_rect_from_trim(ab, bright, trims[-1], angle_step_deg, core=True))
    return min(fits, key=lambda f: f.errors)


def _rect_from_trim(ab: NDArray, bright: NDArray, trim: tuple[float, float], angle_step_deg: float,
                    core: bool = False) -> Fit2D:
    """:func:`fit_rect_2d` with one trim (percentiles) of the bright points' box; ``core``: of
    the :data:`RECT_CORE_SHARE` of them nearest their median only."""
    pb = ab[bright]
    if core:
        d = np.linalg.norm(pb - np.median(pb, axis=0), axis=1)
        pb = pb[d <= np.percentile(d, RECT_CORE_SHARE)]
    lo_q, hi_q = trim

    def area(theta: float) -> float:
        c, s = math.cos(theta), math.sin(theta)
        x = pb[:, 0] * c + pb[:, 1] * s
        y = -pb[:, 0] * s + pb[:, 1] * c
        qx = np.percentile(x, [lo_q, hi_q])
        qy = np.percentile(y, [lo_q, hi_q])
        return float((qx[1] - qx[0] + 1e-12) * (qy[1] - qy[0] + 1e-12))

    coarse = np.radians(np.arange(0.0, 90.0, angle_step_deg))
    t0 = float(coarse[int(np.argmin([area(t) for t in coarse]))])
    fine = t0 + np.radians(np.arange(-angle_step_deg, angle_step_deg + 1e-9, RECT_FINE_ANGLE_STEP_DEG))
    theta = float(fine[int(np.argmin([area(t) for t in fine]))])
    c, s = math.cos(theta), math.sin(theta)
    ex = np.array([c, s])
    ey = np.array([-s, c])
    x = ab @ ex
    y = ab @ ey
    # the edges start on the trimmed box: a few stray bright points (rays of another lamp, partly
    # covered pixels) widen the untrimmed one until each edge's band holds more dark points
    # beyond the light than it holds bright ones, and every edge collapses (family seed 8's
    # flush panel: residual 0.999 on the right plane)
    x0, x1 = (float(q) for q in np.percentile(pb @ ex, [lo_q, hi_q]))
    y0, y1 = (float(q) for q in np.percentile(pb @ ey, [lo_q, hi_q]))
    for _ in range(RECT_EDGE_ROUNDS):
        band = (y >= y0) & (y <= y1)
        m = band & (x <= x1)
        x0, _ = best_threshold(x[m], bright[m], inside_low=False)
        m = band & (x >= x0)
        x1, _ = best_threshold(x[m], bright[m], inside_low=True)
        band = (x >= x0) & (x <= x1)
        m = band & (y <= y1)
        y0, _ = best_threshold(y[m], bright[m], inside_low=False)
        m = band & (y >= y0)
        y1, _ = best_threshold(y[m], bright[m], inside_low=True)
    inside = (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
    errors = int(np.count_nonzero(inside != bright))
    centre = 0.5 * (x0 + x1) * ex + 0.5 * (y0 + y1) * ey
    w, hh = max(x1 - x0, 0.0), max(y1 - y0, 0.0)
    return Fit2D("rect", centre, np.stack([ex, ey]), np.array([w, hh]), 0.5 * math.hypot(w, hh), errors)


def fit_disk_2d(ab: NDArray, bright: NDArray) -> Fit2D | None:
    """Disk: centre at the bright points' centroid (re-centred twice on the bright points inside),
    radius by :func:`best_threshold` on the distances."""
    if int(bright.sum()) == 0:
        return None
    centre = ab[bright].mean(axis=0)
    for _ in range(DISK_RECENTRE_ROUNDS):
        rho = np.linalg.norm(ab - centre, axis=1)
        r, _ = best_threshold(rho, bright, inside_low=True)
        inner = (rho <= r) & bright
        if inner.any():
            centre = ab[inner].mean(axis=0)
    rho = np.linalg.norm(ab - centre, axis=1)
    r, _ = best_threshold(rho, bright, inside_low=True)
    r = max(r, 0.0)
    errors = int(np.count_nonzero((rho <= r) != bright))
    return Fit2D("disk", centre, np.eye(2), np.array([2 * r, 2 * r]), r, errors)


def planar_fits(ab: NDArray, bright: NDArray, settings: LightSettings) -> dict[str, Fit2D]:
    """Rect and disk fits (as allowed); a fit of zero extent (e.g. a lone bright point among dark
    ones) is no fit."""
    fits: dict[str, Fit2D] = {}
    if "rect" in settings.shapes:
        f = fit_rect_2d(ab, bright)
        if f is not None and np.all(f.extent > 0) and np.all(np.isfinite(f.extent)):
            fits["rect"] = f
    if "disk" in settings.shapes:
        f = fit_disk_2d(ab, bright)
        if f is not None and f.radius > 0 and math.isfinite(f.radius):
            fits["disk"] = f
    return fits


def choose_shape(fits: Mapping[str, Any], residuals: Mapping[str, float]) -> str:
    """The shape with the smallest residual; exact ties in :data:`SHAPES` order."""
    return min(fits, key=lambda k: (residuals[k], SHAPES.index(k)))


def prefer_sphere(best: str, residuals: Mapping[str, float], facing_deg: float, span_px: float | None = None) -> str:
    """A disk that faces the capture positions and is explained nearly as well by a sphere is a
    sphere: seen from one side a ball and a disk facing the viewer cast the same bright rays, and
    only the oblique views separate them (a little). The disk is kept where the sphere's residual
    exceeds :data:`SPHERE_RESIDUAL_RATIO` x the disk's, or the disk is turned more than
    :data:`FACING_DEG` from the mean view (a disk on a ceiling or wall seen obliquely), or (given
    ``span_px``, the disk's extent in pixels of its nearest view) the sphere leaves more than
    :data:`SPHERE_EDGE_PX` / ``span_px`` of the bright rays unexplained (the pixels resolve it)
    while the disk is a sure fit (:data:`SURE_DISK_RESIDUAL`)."""
    if best != "disk" or "sphere" not in residuals:
        return best
    if (span_px is not None and span_px > 0 and residuals["sphere"] > SPHERE_EDGE_PX / span_px
            and residuals["disk"] < SURE_DISK_RESIDUAL):
        return best
    if facing_deg <= FACING_DEG and residuals["sphere"] <= SPHERE_RESIDUAL_RATIO * residuals["disk"]:
        return "sphere"
    return best


def span_px(rays: RaySet, bright: NDArray, centre: NDArray, radius: float) -> float:
    """How many pixels a light of ``radius`` at ``centre`` spans in its nearest view: its diameter
    over the nearest bright ray's origin distance, in pixel angles (the square root of the bright
    rays' median solid angle)."""
    near = float(np.min(np.linalg.norm(rays.o[bright] - np.asarray(centre), axis=1)))
    pixel = float(np.sqrt(np.median(rays.sa[bright])))
    return 2.0 * float(radius) / max(near, 1e-9) / max(pixel, 1e-12)


def fit_to_world(fit: Fit2D, p0: NDArray, u: NDArray, v: NDArray, n: NDArray
                 ) -> tuple[NDArray, NDArray, NDArray, float, float]:
    """A plane fit in world terms: centre, x and y axes (canonical), width, height."""
    centre = p0 + fit.centre[0] * u + fit.centre[1] * v
    ex = fit.axes[0, 0] * u + fit.axes[0, 1] * v
    ey = fit.axes[1, 0] * u + fit.axes[1, 1] * v
    w, hgt = float(fit.extent[0]), float(fit.extent[1])
    ex, ey, w, hgt = canonical_axes(ex, ey, n, w, hgt)
    return centre, ex, ey, w, hgt


def sphere_fit_rays(rays: RaySet, bright: NDArray, groups: NDArray | None = None
                    ) -> tuple[NDArray, float, int] | None:
    """Centre where the capture positions' views of the ball meet (``groups``: each ray's capture
    position; :func:`usdibl.spatial.light_extraction.ownership.triangulate`: one line per position
    along its bright rays' mean direction, which points at a ball's centre), else nearest to all
    bright rays (least squares over their lines; biased towards the positions, each of whose fan
    of rays meets at its origin: the family's balls came out 2 - 9 cm off and 2 - 23 % too small
    in area); radius by :func:`best_threshold` on the rays' distances from it."""
    if int(bright.sum()) < SPHERE_MIN_RAYS:
        return None
    c = triangulate(rays, bright, groups) if groups is not None else None
    if c is None:
        d = rays.d[bright]
        o = rays.o[bright]
        m = np.eye(3)[None] - d[:, :, None] * d[:, None, :]
        a = m.sum(axis=0)
        b = np.einsum("nij,nj->i", m, o)
        if np.linalg.cond(a) > SPHERE_MAX_CONDITION:
            return None
        c = np.linalg.solve(a, b)
    best = _sphere_at(rays, bright, c)
    if groups is None:
        return best
    for _ in range(SPHERE_RECENTRE_ROUNDS):      # stray bright rays (another lamp's) pull the views' lines
        dist = line_distance(rays, best[0])
        near = bright & np.isfinite(dist) & (dist <= SPHERE_NEAR_FACTOR * float(np.median(dist[bright])))
        c = triangulate(rays, near, groups)
        if c is None:
            break
        trial = _sphere_at(rays, bright, c)
        if trial[2] >= best[2]:
            break
        best = trial
    return best


def _sphere_at(rays: RaySet, bright: NDArray, c: NDArray) -> tuple[NDArray, float, int]:
    """The sphere centred at ``c``: radius by :func:`best_threshold` on the rays' distances from
    it, and its misclassified rays."""
    dist = line_distance(rays, c)
    finite = np.isfinite(dist)
    r, _ = best_threshold(dist[finite], bright[finite], inside_low=True)
    r = max(r, 0.0)
    errors = int(np.count_nonzero((dist <= r) != bright))
    return c, r, errors


def rays_inside(rays: RaySet, shape: str, centre: NDArray, n: NDArray, ex: NDArray, ey: NDArray, w: float,
                 hgt: float, radius: float):
    """Rays that hit the light: (selector into rays, t, local x, local y, cos)."""
    if shape == "sphere":
        dist = line_distance(rays, centre)
        sel = np.flatnonzero(dist <= radius)
        tt = np.einsum("ij,ij->i", centre - rays.o[sel], rays.d[sel])
        t = tt - np.sqrt(np.maximum(radius * radius - dist[sel] ** 2, 0.0))
        return sel, t, dist[sel], np.zeros(sel.size), np.ones(sel.size)
    s, t, lx, ly, cos = plane_hits(rays, centre, n, ex, ey, min_cos=HIT_MIN_COS)
    front = cos < 0
    if shape == "rect":
        ins = front & (np.abs(lx) <= 0.5 * w) & (np.abs(ly) <= 0.5 * hgt)
    else:
        ins = front & (lx * lx + ly * ly <= radius * radius)
    return s[ins], t[ins], lx[ins], ly[ins], cos[ins]


def shape_fits(rays: RaySet, bright: NDArray, clear: NDArray, p0: NDArray, n: NDArray, radius: float,
                settings: LightSettings, groups: NDArray | None = None
                ) -> tuple[dict[str, Any], dict[str, float], NDArray, NDArray]:
    """Fit every allowed shape to the rays on the plane (p0, n): fits, residuals, and the window's
    in-plane points and labels. Residual = misclassified / clearly bright rays. ``groups``: each
    ray's capture position (for the sphere's centre)."""
    u, v = perp_frame(n)
    sel, _, a, b, cos = plane_hits(rays, p0, n, u, v)
    keep = (cos < 0) & (a * a + b * b < radius * radius) & clear[sel]
    ab = np.stack([a[keep], b[keep]], axis=1)
    br = bright[sel[keep]]
    nb_clear = max(int(np.count_nonzero(bright & clear)), 1)
    missed = nb_clear - int(br.sum())     # bright rays that do not hit the window from the front
    fits: dict[str, Any] = dict(planar_fits(ab, br, settings))
    residuals = {k: (f.errors + missed) / nb_clear for k, f in fits.items()}
    if "sphere" in settings.shapes:
        k = np.flatnonzero(clear)
        sph = sphere_fit_rays(rays.subset(k), bright[clear], None if groups is None else np.asarray(groups)[k])
        if sph is not None and sph[1] > 0:
            fits["sphere"] = sph
            residuals["sphere"] = sph[2] / nb_clear
    return fits, residuals, ab, br

