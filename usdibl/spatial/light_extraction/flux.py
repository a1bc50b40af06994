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

from .rays import SampleSet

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
    rays = smp.near(c, reach + 2.0 * FLUX_MARGIN_PX * t_med * pix)
    wv = c - rays.o
    t = np.einsum("ij,ij->i", wv, rays.d)
    dist = np.sqrt(np.maximum(np.einsum("ij,ij->i", wv, wv) - t * t, 0.0))
    sees = dist <= reach + FLUX_MARGIN_PX * t * np.sqrt(rays.sa)
    dark = ~sees & (rays.y < dark_below)
    bg = np.median(rays.rgb[dark], axis=0) if np.any(dark) else np.zeros(3)
    frame = smp.frame[rays.idx]
    out = []
    for f in np.unique(frame[sees & (rays.y >= dark_below)]):
        k = np.flatnonzero(sees & (frame == f))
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
