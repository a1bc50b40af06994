"""The radiance of a lamp the pixels do not resolve, from the flux its pixels carry.

A lamp that spans a pixel or two of its nearest view is seen only through pixels it covers in
part: each such pixel holds the coverage-weighted mean of the lamp and what lies behind it, so
the mean of "its" rays is far below the lamp's radiance (family seed 23's 16 x 10 cm wall lamp
at 96 px, 2.1 px: 69 % low; seed 18's 14 cm ball at 1.7 px: 48 % low) while the flux is kept:
from a capture position at distance D, sum over the pixels that see any of it of (L_i - L_wall)
Omega_i = L x A_proj / D^2. :func:`flux_radiance` solves that for L with the fitted shape's
projected area, position by position, and takes the median: the light then sends each position
the power its pixels saw, which is what the irradiance needs (its size and facing stay the fit's,
unresolved: ``usdibl.spatial.lights`` flags it).

Size from the moments (:func:`moment_radius`, :func:`moment_area`, :func:`moment_centre`, switch
:data:`MOMENT_EXTENT`). The pixels blur a lamp's image but keep its moments: a pixel holds the
mean of the lamp over its box (side p), and over the lamp's sub-pixel position the
luminance-flux-weighted covariance of where a view's pixels pass the lamp is the lamp's own
projected covariance plus the box's, p^2 / 12 along each side (4 x 4 sub-samples: p^2 / 12.8;
2 x 2: p^2 / 16, which the family's lat-longs use, so there the area reads a few per cent small).
Its centroid is the image of the lamp's centre. A ball's image is a uniform disc of its radius r
from every side, variance r^2 / 4 on any axis, so r follows from the finer axis of each whole
view even where the other is a pixel long (a mirror ball's rim); a planar lamp's image has
determinant (A |cos| / k)^2 (k = 12 for a rectangle, 4 pi for a disk), and its flux follows |cos|
across the views where a ball's does not. The radiance is then the flux over that size.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .rays import RaySet, SampleSet

__all__ = ["UNRESOLVED_PX", "FLUX_MARGIN_PX", "FLUX_MIN_VIEWS", "MOMENT_EXTENT", "MOMENT_MAX_RATIO",
           "FluxView", "flux_views", "flux_radiance", "moment_radius", "moment_centre", "moment_area",
           "obliquity_slope"]

#: A light spanning fewer pixels than this in its nearest view is flagged "unresolved" (its size,
#: shape and facing are not fixed by the rays) and its radiance is taken from its pixels' flux.
#: From the family (seeds 0 - 23, quick sizes: 128 px lat-longs, 96 px mirror balls): every
#: extracted light under 3.6 px matched no true light (1.2, 1.4, 1.9, 2.7, 3.4, 3.5 px: area
#: 19 - 74 % or centre 6 - 25 cm off), every one matched spans 3.8 px or more; 3.7 lies between.
UNRESOLVED_PX = 3.7
#: A pixel sees part of the lamp when its ray passes within the lamp's radius plus this many of
#: its pixel's widths (0.75: the half-diagonal of a square pixel, 0.71, rounded up).
FLUX_MARGIN_PX = 0.75
#: The rays gathered around the lamp reach this many pixel widths (``sqrt(sa)``) past it, so that a
#: pixel stretched along one axis still falls in the set: a mirror-ball pixel at polar angle theta
#: from the camera axis is 1 / cos(theta / 2) times longer radially than ``sqrt(sa)`` (2.9 at 140
#: degrees, 3.9 at 150, 5.8 at the 160-degree mask): 4 holds the half-length (2.9) of the longest.
FLUX_GATHER_PX = 4.0
#: A position's view of the lamp counts only if its rays cover at least this share of the cone of
#: the lamp's angular radius plus a pixel footprint (:func:`_cover`): a lamp behind a mirror ball
#: crosses the rim band and the 160-degree mask, and a view missing part of it carries that part's
#: flux short. Family seed 4 at 256 px (the 34 cm wall ball 149 - 164 degrees from the camera axis
#: in all 13 frames, its true centre and radius): 6 frames cover 0.98 - 1.0 (their flux 0.79 - 0.94
#: of the truth), 5 cover 0 - 0.36 (flux 0 - 0.13: dropped), 2 cover 0.92 / 0.97 with flux 0.58 /
#: 0.55 (kept: a lamp grazing the mask by under a pixel is not seen to); the analytic lamp's whole
#: views cover 1.0 (tests/probe/test_mirrorball_flux.py).
FLUX_MIN_COVER = 0.9
#: Test directions over the cover cone (a Fibonacci disc): the cover's step is 1 / 64.
FLUX_COVER_DIRS = 64
#: A test direction is covered within this many footprint half-diagonals of a ray: the footprint
#: (:meth:`SampleSet.footprint`) is a rectangle's, and a mirror ball's pixel near the rim is a
#: sheared one (its long axis along the ball's radius, the grid's along the image's): at 1.0 whole
#: views of the analytic ball lamp at 148 - 152 degrees covered 0.875 - 0.97.
FLUX_COVER_SLACK = 1.5
#: Fewest capture positions that see the lamp bright for the flux to be used.
FLUX_MIN_VIEWS = 3
#: The flux radiance replaces the fitted one only within this factor of it (10: beyond it the
#: pixels hold something else, e.g. another lamp behind).
FLUX_MAX_RATIO = 10.0
#: An unresolved ball takes its radius from the second moments of its views' images
#: (:func:`moment_radius`), and its radiance from the flux over that radius (module notes, "Size
#: from the moments"). Family seed 4 (256 px mirror ball, its 34 cm wall ball 149 - 164 degrees
#: from the camera axis: each rim pixel 2.2 - 4.4 ball radii long and 0.1 wide): the ray fit's
#: radius came out 8.5 % large (the long pixels' centres beyond the ball are bright), so the flux
#: read 20 % low over it; the whole views' moments give 0.99 - 1.05 of the true radius.
MOMENT_EXTENT = True
#: The moments' radius replaces the fitted one only within this factor of it (2: beyond, the
#: views hold something else than one ball: a neighbour, a bright wall).
MOMENT_MAX_RATIO = 2.0
#: Largest long / short pixel side of a view whose image measures a planar lamp's two axes.
MOMENT_MAX_ASPECT = 2.0
#: The moments take the pixels this many pixel widths beyond those that see the lamp (1: an
#: edge pixel's blur reaches a pixel out, and a truncated tail shrinks the second moment: the
#: analytic 3.4-px square lamp of tests/spatial/test_lights_found_moments.py read 23 % small in
#: area without it).
MOMENT_PAD_PX = 1.0
#: The moments' background: the median of the view's pixels in the ring this many pixel widths
#: beyond them (1.5), when it holds at least MOMENT_RING_MIN pixels (else the room's, as the flux).
MOMENT_RING_PX = 1.5
MOMENT_RING_MIN = 4
#: Views more oblique than this to a planar lamp (|cos| under it) leave its area alone.
MOMENT_MIN_COS = 0.2
#: The views' spread of log|cos| (standard deviation) under which their flux cannot tell a ball
#: from a planar lamp (0.1: |cos| 0.8 - 1 across the views).
MOMENT_MIN_LOG_COS_SPREAD = 0.1
#: A planar fit whose views' flux slope on log|cos| is under this is a ball (0.5: between the
#: ball's 0 and the plane's 1).
MOMENT_BALL_SLOPE = 0.5
#: The moments' centre replaces the fitted one only within this many of the light's bounding
#: radii of it (1: beyond, the views' centroids meet on something else).
MOMENT_MAX_SHIFT = 1.0


def _projected_area(shape: str, normal: NDArray, w: float, h: float, r: float, to_view: NDArray) -> NDArray:
    """Area (m^2) the fitted shape shows along each unit direction ``to_view`` (N, 3)."""
    if shape == "sphere":
        return np.full(to_view.shape[0], math.pi * r * r)
    area = w * h if shape == "rect" else math.pi * r * r
    return area * np.abs(to_view @ np.asarray(normal, dtype=np.float64))


def _cover(rays: RaySet, foot: NDArray, in_frame: NDArray, c: NDArray, reach: float) -> float:
    """Share of the directions in the cone around the lamp (its angular radius plus the median
    pixel footprint, from one capture position) within the footprint (``foot``, half-diagonal) of
    one of the position's rays: 1 for a whole view, less where the lamp runs off the measured pixels."""
    from scipy.spatial import cKDTree

    k = np.flatnonzero(in_frame)
    if k.size < 2:
        return 0.0
    origin = rays.o[k].mean(axis=0)
    to = c - origin
    dist = float(np.linalg.norm(to))
    axis = to / max(dist, 1e-12)
    rho = math.asin(min(1.0, reach / max(dist, 1e-12))) + float(np.median(foot[k]))
    u = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    n = FLUX_COVER_DIRS
    rad = rho * np.sqrt((np.arange(n) + 0.5) / n)          # a uniform disc of test directions
    phi = np.arange(n) * math.pi * (3.0 - math.sqrt(5.0))
    q = axis + rad[:, None] * (np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    # each ray as seen from the position's mean origin where it passes the lamp (a mirror ball's
    # rays leave its surface: up to its radius of parallax, 0.6 pixel at 5 m for a 5 cm ball)
    t = np.einsum("ij,ij->i", c - rays.o[k], rays.d[k])
    seen = rays.o[k] + t[:, None] * rays.d[k] - origin
    seen /= np.maximum(np.linalg.norm(seen, axis=1, keepdims=True), 1e-12)
    gap, j = cKDTree(seen).query(q)
    return float(np.mean(gap <= FLUX_COVER_SLACK * foot[k][j]))


def _footprint(smp: SampleSet, rays: RaySet) -> NDArray:
    """Half-diagonal (radians) of each ray's pixel: from the nearest-neighbour spacing
    (:meth:`SampleSet.footprint`), and at least that of the pixel's own sides where the samples carry
    them (a mirror-ball pixel's radial length ``long_side`` and its solid angle over it: the spacing of
    a sheared rim pixel's neighbours reads it short, 1.9 against 2.7 pixel widths at 150 degrees)."""
    foot = smp.footprint(rays.idx)
    long_side = getattr(smp, "long_side", None)
    if long_side is None:
        return foot
    a = np.maximum(long_side[rays.idx], 1e-12)
    return np.maximum(foot, 0.5 * np.sqrt(a * a + np.square(rays.sa / a)))


@dataclass
class FluxView:
    """One capture position's view of an unresolved lamp (:func:`flux_views`).

    ``flux``: RGB sum over its pixels that see the lamp of (L - background) x solid angle;
    ``d2``: their mean squared distance from the lamp's centre; ``to_view``: unit direction from
    the lamp towards the position; ``y_flux``: the luminance flux without clipping (the moments'
    weight); ``cov``: the (2, 2) luminance-flux-weighted covariance (m^2) of where the pixels'
    rays pass the lamp, in the plane across the view axis, about their weighted centroid;
    ``sides``: the pixels' median (short, long) side at the lamp (m)."""

    flux: NDArray
    d2: float
    to_view: NDArray
    y_flux: float
    cov: NDArray
    sides: tuple[float, float]
    origin: NDArray | None = None
    centroid: NDArray | None = None


def _pixel_sides(smp: SampleSet, rays: RaySet) -> tuple[NDArray, NDArray]:
    """Each ray's pixel (short, long) side in radians: a mirror-ball pixel's own radial length
    (``long_side``) and its solid angle over it; without it a square pixel of the solid angle."""
    long_side = getattr(smp, "long_side", None)
    side = np.sqrt(np.maximum(rays.sa, 0.0))
    if long_side is None:
        return side, side
    a = np.maximum(long_side[rays.idx], 1e-12)
    return np.minimum(rays.sa / a, a), np.maximum(rays.sa / a, a)


def flux_views(smp: SampleSet, shape: str, centre: NDArray, normal: NDArray, w: float, h: float, r: float,
               dark_below: float) -> list[FluxView]:
    """Every capture position's whole view of the lamp (module notes): the positions whose rays
    cover at least :data:`FLUX_MIN_COVER` of its cone; empty when no ray passes the lamp.
    ``dark_below``: the luminance under which a ray sees what lies behind the lamp (the median of
    those around it is the background subtracted)."""
    c = np.asarray(centre, dtype=np.float64)
    reach = r if shape != "rect" else 0.5 * math.hypot(w, h)
    hit = smp.near(c, reach)
    if len(hit) == 0:
        return []
    t_med = float(np.median(np.einsum("ij,ij->i", c - hit.o, hit.d)))
    pix = float(np.sqrt(np.median(hit.sa)))
    rays = smp.near(c, reach + FLUX_GATHER_PX * t_med * pix)
    wv = c - rays.o
    t = np.einsum("ij,ij->i", wv, rays.d)
    dist = np.sqrt(np.maximum(np.einsum("ij,ij->i", wv, wv) - t * t, 0.0))
    # a pixel's reach: its footprint's half-diagonal (long side = solid angle / nearest-neighbour
    # spacing: a mirror-ball pixel near the rim, a lat-long pixel near a pole), at least the margin
    foot = np.maximum(_footprint(smp, rays), FLUX_MARGIN_PX * np.sqrt(rays.sa))
    sees = dist <= reach + t * foot
    dark = ~sees & (rays.y < dark_below)
    bg = np.median(rays.rgb[dark], axis=0) if np.any(dark) else np.zeros(3)
    bg_y = float(np.median(rays.y[dark])) if np.any(dark) else 0.0
    short, long_ = _pixel_sides(smp, rays)
    frame = smp.frame[rays.idx]
    out = []
    for f in np.unique(frame[sees & (rays.y >= dark_below)]):
        k = np.flatnonzero(sees & (frame == f))
        if _cover(rays, foot, frame == f, c, reach) < FLUX_MIN_COVER:
            continue
        flux = (np.maximum(rays.rgb[k] - bg, 0.0) * rays.sa[k, None]).sum(axis=0)
        to_view = -np.mean(rays.d[k], axis=0)
        to_view /= max(float(np.linalg.norm(to_view)), 1e-12)
        d2 = float(np.mean(np.einsum("ij,ij->i", wv[k], wv[k])))
        # where each ray passes the lamp, across the view axis (the moments of its image)
        u = np.cross(to_view, [1.0, 0.0, 0.0] if abs(to_view[0]) < 0.9 else [0.0, 1.0, 0.0])
        u /= np.linalg.norm(u)
        v = np.cross(to_view, u)
        # the moments reach a pixel further: a blurred edge's tail carries the second moment
        edge = reach + t * (foot + MOMENT_PAD_PX * np.sqrt(rays.sa))
        km = np.flatnonzero((dist <= edge) & (frame == f))
        # the background under the lamp from the ring just outside (a wall the lamp lights is
        # brighter near it than the room's median, and its excess would widen the moments)
        ring = (frame == f) & (dist > edge) & (dist <= edge + t * MOMENT_RING_PX * np.sqrt(rays.sa))
        ring_y = float(np.median(rays.y[ring])) if np.count_nonzero(ring) >= MOMENT_RING_MIN else bg_y
        pos = rays.o[km] + t[km, None] * rays.d[km] - c
        xy = np.stack([pos @ u, pos @ v], axis=1)
        wy = (rays.y[km] - ring_y) * rays.sa[km]
        y_flux = float(wy.sum())
        cov, centroid = np.full((2, 2), np.nan), None
        if y_flux > 0:
            mean = (wy[:, None] * xy).sum(axis=0) / y_flux
            q = xy - mean
            cov = np.einsum("n,ni,nj->ij", wy, q, q) / y_flux
            centroid = c + mean[0] * u + mean[1] * v
        out.append(FluxView(flux, d2, to_view, y_flux, cov,
                            (float(np.median(short[k] * t[k])), float(np.median(long_[k] * t[k]))),
                            rays.o[k].mean(axis=0), centroid))
    return out


def flux_radiance(smp: SampleSet, shape: str, centre: NDArray, normal: NDArray, w: float, h: float, r: float,
                  dark_below: float, views: list[FluxView] | None = None) -> NDArray | None:
    """RGB radiance from the flux of the pixels that see the lamp (module notes), or None when
    fewer than :data:`FLUX_MIN_VIEWS` positions see it whole. ``dark_below``: the luminance under
    which a ray sees what lies behind the lamp (its median over the pixels around is subtracted);
    ``views``: the positions' views when already measured (:func:`flux_views`), else measured here."""
    if views is None:
        views = flux_views(smp, shape, centre, normal, w, h, r, dark_below)
    out = []
    for fv in views:
        a = float(_projected_area(shape, normal, w, h, r, fv.to_view[None])[0])
        if a > 0:
            out.append(fv.flux * fv.d2 / a)
    if len(out) < FLUX_MIN_VIEWS:
        return None
    return np.median(np.asarray(out), axis=0)


def moment_radius(views: list[FluxView]) -> float | None:
    """A ball's radius from the second moments of its image (module notes, "Size from the
    moments"), or None when fewer than :data:`FLUX_MIN_VIEWS` views measure it.

    A ball shows every view a uniform disc of its radius r, whose image has variance r^2 / 4 along
    any axis; a pixel of side p adds p^2 / 12 along its side (module notes). Per view, along
    each principal axis of the image's covariance (the major one taken along the pixels' long
    side, the minor along the short: a sheared rim pixel of a mirror ball blurs the lamp along its
    length only), r^2 = 4 (lambda - p^2 / 12); the two are combined weighted by 1 / p^4 (the
    sharper axis decides), and the views' median is the radius."""
    est = []
    for fv in views:
        if not np.all(np.isfinite(fv.cov)) or fv.y_flux <= 0:
            continue
        lam = np.linalg.eigvalsh(fv.cov)            # ascending: minor, major
        s, l = fv.sides
        r2 = 4.0 * (lam - np.array([s * s, l * l]) / 12.0)
        wt = 1.0 / np.maximum(np.array([s, l]), 1e-9) ** 4
        val = float((wt * r2).sum() / wt.sum())
        if val > 0:
            est.append(math.sqrt(val))
    if len(est) < FLUX_MIN_VIEWS:
        return None
    return float(np.median(est))


def moment_centre(views: list[FluxView]) -> NDArray | None:
    """Where the views' image centroids meet: the point nearest (least squares) to the lines from
    each view's mean origin through its image's luminance-flux centroid (a symmetric lamp's
    centroid is its centre's image, measured to a fraction of a pixel however few pixels it spans);
    None with fewer than :data:`FLUX_MIN_VIEWS` views or near-parallel lines."""
    from .ray_seeds import _meet

    ok = [fv for fv in views if fv.centroid is not None and fv.origin is not None]
    if len(ok) < FLUX_MIN_VIEWS:
        return None
    o = np.array([fv.origin for fv in ok])
    d = np.array([fv.centroid for fv in ok]) - o
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    met = _meet(o, d, np.arange(len(ok)))
    return None if met is None else met[0]


def _planar_ok(fv: FluxView) -> bool:
    """A view whose pixels are square enough for both axes of its image (a mirror ball's rim
    pixel is not: its long axis measures nothing)."""
    s, l = fv.sides
    return bool(np.all(np.isfinite(fv.cov)) and fv.y_flux > 0 and l <= MOMENT_MAX_ASPECT * s)


def moment_area(views: list[FluxView], shape: str, normal: NDArray) -> float | None:
    """A planar lamp's area from its views' image moments, or None when fewer than
    :data:`FLUX_MIN_VIEWS` views with square pixels measure it. Per view the image covariance
    less the pixel's (p^2 / 12 on each axis) has determinant (A |cos| / k)^2, with k = 12 for a
    rectangle (a w x h one: w^2 / 12 and h^2 / 12 on its axes) and 4 pi for a disk (r^2 / 4), cos
    the view's obliquity to ``normal``; the median over the views."""
    k = 12.0 if shape == "rect" else 4.0 * math.pi
    n = np.asarray(normal, dtype=np.float64)
    est = []
    for fv in views:
        if not _planar_ok(fv):
            continue
        s, l = fv.sides
        lam = np.linalg.eigvalsh(fv.cov) - np.array([s * s, l * l]) / 12.0
        cos = abs(float(fv.to_view @ n))
        if lam[0] > 0 and cos > MOMENT_MIN_COS:
            est.append(k * math.sqrt(lam[0] * lam[1]) / cos)
    if len(est) < FLUX_MIN_VIEWS:
        return None
    return float(np.median(est))


def obliquity_slope(views: list[FluxView], normal: NDArray) -> float | None:
    """How the views' flux follows their obliquity to a plane of ``normal``: the slope of
    log(flux x d^2) on log|cos| over the views (about 1 for a planar lamp, whose projected area is
    A |cos|; about 0 for a ball, pi r^2 from every side), or None when the views' obliquities
    spread less than :data:`MOMENT_MIN_LOG_COS_SPREAD` (the flux cannot tell them apart)."""
    n = np.asarray(normal, dtype=np.float64)
    pts = [(math.log(abs(float(fv.to_view @ n))), math.log(fv.y_flux * fv.d2)) for fv in views
           if fv.y_flux > 0 and abs(float(fv.to_view @ n)) > MOMENT_MIN_COS]
    if len(pts) < FLUX_MIN_VIEWS:
        return None
    x, y = np.array(pts).T
    if float(np.std(x)) < MOMENT_MIN_LOG_COS_SPREAD:
        return None
    return float(np.polyfit(x, y, 1)[0])
