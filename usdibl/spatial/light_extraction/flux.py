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
"""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from .rays import RaySet, SampleSet

__all__ = ["UNRESOLVED_PX", "FLUX_MARGIN_PX", "FLUX_MIN_VIEWS", "flux_radiance"]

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


def flux_radiance(smp: SampleSet, shape: str, centre: NDArray, normal: NDArray, w: float, h: float, r: float,
                  dark_below: float) -> NDArray | None:
    """RGB radiance from the flux of the pixels that see the lamp (module notes), or None when
    fewer than :data:`FLUX_MIN_VIEWS` positions see it bright. ``dark_below``: the luminance under
    which a ray sees what lies behind the lamp (its median over the pixels around is subtracted)."""
    c = np.asarray(centre, dtype=np.float64)
    reach = r if shape != "rect" else 0.5 * math.hypot(w, h)
    hit = smp.near(c, reach)
    if len(hit) == 0:
        return None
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
        a = float(_projected_area(shape, normal, w, h, r, to_view[None])[0])
        if a > 0:
            out.append(flux * d2 / a)
    if len(out) < FLUX_MIN_VIEWS:
        return None
    return np.median(np.asarray(out), axis=0)
