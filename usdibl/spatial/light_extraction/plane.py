"""Step 5, the emitter plane at the apex: where the rays through a region agree best.

With radiance samples the cost is the within-cell share of the luminance variance of the rays'
hits on a candidate plane (:func:`inconsistency`); without them, minus the squared luminance
gradient of the volume sampled on it (:func:`tenengrad`). Either is minimised by an offset scan
along each start normal and Nelder-Mead over two tilts and the offset (:func:`optimise_plane`).

References
----------
Tenenbaum, J. M. (1970). Accommodation in computer vision. PhD thesis, Stanford (gradient
energy focus measure).

Nelder, J. A., Mead, R. (1965). A simplex method for function minimization. The Computer
Journal 7(4), 308-313.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from numpy.typing import NDArray
from scipy import optimize

from .crop import Crop
from .pca import UNIFORM_VARIANCE_DIVISOR
from .rays import RaySet, plane_hits
from .regions import Candidate
from .vectors import normalised, perp_frame, tilted_frame

__all__ = ["inconsistency", "tenengrad", "fibonacci_hemisphere", "nelder_mead_plane", "optimise_plane",
           "window_radius"]

#: Fewest ray hits inside the window for the inconsistency to mean anything (8: below that a
#: plane that catches almost no ray would look perfectly consistent); fewer cost 1 (worst).
MIN_WINDOW_HITS = 8

#: Offsets, in cells, of the two staggered binning grids averaged by :func:`inconsistency`
#: (half a cell apart: the cost becomes smoother in the plane's parameters).
GRID_SHIFTS = (0.0, 0.5)

#: Largest tilt Nelder-Mead may try, as the tangent offset of the normal (1.5: about 56 degrees
#: off the start normal; further is another start's job); beyond it the cost is PENALTY.
MAX_TILT = 1.5
PENALTY = 1e30

#: scipy Nelder-Mead stopping rules: parameters to 1e-4 (a tenth of a milliradian / 0.1 mm),
#: cost to 1e-7 (a share of variance), at most 400 iterations / 600 evaluations (a plane fit
#: converges in about 150).
NELDER_MEAD_OPTIONS = {"xatol": 1e-4, "fatol": 1e-7, "maxiter": 400, "maxfev": 600}

#: Offset scan of :func:`optimise_plane`: 11 planes over +-OFFSET_SCAN_SPAN x radius along each
#: start normal (a tenth of the window apart: the cone's apex lies within half a window of the
#: region's core).
OFFSET_SCAN_STEPS = 11
OFFSET_SCAN_SPAN = 0.5

#: Start normals closer than this cosine to an earlier one are the same start (about 2.6 degrees).
SAME_START_COS = 0.999

#: Start normals refined by Nelder-Mead after the scan (the best two).
REFINED_STARTS = 2

#: Initial simplex of the coarse refinement: tilt 0.12 (about 7 degrees) and an offset of a
#: voxel or a twentieth of the window, whichever is larger.
COARSE_TILT_STEP = 0.12
COARSE_OFFSET_SHARE = 0.05

#: Initial simplex of the fine refinement (half-voxel cells): tilt 0.03, a quarter voxel.
FINE_TILT_STEP = 0.03
FINE_OFFSET_VOXELS = 0.25

#: Initial simplex of the last refinement on the fitted light's edges: tilt 0.02, 0.1 voxel.
EDGE_TILT_STEP = 0.02
EDGE_OFFSET_VOXELS = 0.1

#: Search window radius: 3/4 of the core's largest full extent (the emitter is smaller than
#: the converging cone around it) plus 3 voxels of margin.
WINDOW_CORE_SHARE = 0.75
WINDOW_MARGIN_VOXELS = 3.0


def inconsistency(rays: RaySet, p0: NDArray, n: NDArray, u: NDArray, v: NDArray, radius: float,
                   cell: float) -> float:
    """Within-cell share of the luminance variance of the rays' hits on a plane (0: the rays of
    every cell agree). Two grids staggered by half a cell are averaged (smoother in the plane's
    parameters)."""
    sel, _, a, b, _ = plane_hits(rays, p0, n, u, v)
    inwin = a * a + b * b < radius * radius
    if np.count_nonzero(inwin) < MIN_WINDOW_HITS:
        return 1.0
    a, b, y = a[inwin], b[inwin], rays.y[sel[inwin]]
    total = float(np.sum((y - y.mean()) ** 2))
    if not total > 0:
        return 1.0
    nc = int(math.ceil(2 * radius / cell)) + 2
    ga = (a + radius) / cell
    gb = (b + radius) / cell
    y2 = y * y
    out = 0.0
    for shift in GRID_SHIFTS:
        k = np.floor(ga + shift).astype(np.int64) * nc + np.floor(gb + shift).astype(np.int64)
        cnt = np.bincount(k, minlength=nc * nc)
        s1 = np.bincount(k, y, minlength=nc * nc)
        nz = cnt > 0
        out += float(np.sum(y2)) - float(np.sum(s1[nz] ** 2 / cnt[nz]))
    return out / len(GRID_SHIFTS) / total


def tenengrad(crop: Crop, field_: NDArray, p0: NDArray, u: NDArray, v: NDArray, radius: float,
               step: float) -> float:
    """Mean squared gradient of a crop field sampled on a square patch of a plane."""
    f = np.arange(-radius + 0.5 * step, radius, step)
    pts = p0 + f[:, None, None] * u + f[None, :, None] * v
    img = crop.sample(field_, pts)
    gx = np.diff(img, axis=0)[:, :-1]
    gy = np.diff(img, axis=1)[:-1, :]
    return float(np.mean(gx * gx + gy * gy))


def fibonacci_hemisphere(n: int) -> NDArray:
    """n unit directions spread evenly over the +Y hemisphere (a Fibonacci lattice)."""
    i = np.arange(n) + 0.5
    phi = np.arccos(1.0 - i / n)
    th = math.pi * (1.0 + 5 ** 0.5) * i
    return np.stack([np.cos(th) * np.sin(phi), np.cos(phi), np.sin(th) * np.sin(phi)], axis=1)


def nelder_mead_plane(cost, s: NDArray, p: NDArray, radius: float, angle_step: float, offset_step: float
                       ) -> tuple[NDArray, NDArray, float]:
    """Nelder-Mead over two tilts of the normal s and an offset along it, from the plane (p, s)."""
    u0, v0 = perp_frame(s)

    def f(x: NDArray) -> float:
        if abs(x[0]) > MAX_TILT or abs(x[1]) > MAX_TILT or abs(x[2]) > radius:
            return PENALTY
        n, u, v = tilted_frame(s, u0, v0, x[0], x[1])
        return cost(p + x[2] * s, n, u, v)

    x0 = np.zeros(3)
    simplex = np.array([x0, [angle_step, 0.0, 0.0], [0.0, angle_step, 0.0], [0.0, 0.0, offset_step]])
    res = optimize.minimize(f, x0, method="Nelder-Mead",
                            options={"initial_simplex": simplex, **NELDER_MEAD_OPTIONS})
    n, _, _ = tilted_frame(s, u0, v0, res.x[0], res.x[1])
    return p + res.x[2] * s, normalised(n), float(res.fun)


def optimise_plane(cost, starts: Sequence[NDArray], c0: NDArray, radius: float, h: float
                    ) -> tuple[NDArray, NDArray, float]:
    """Minimise cost(p0, n, u, v) over the normal and the offset: an offset scan (11 steps over
    +-radius / 2) per start normal, then Nelder-Mead (two tilts, one offset) from the two best.
    (The numbers are this module's constants.)
    Returns (point on the plane, unit normal, cost)."""
    scan = np.linspace(-OFFSET_SCAN_SPAN * radius, OFFSET_SCAN_SPAN * radius, OFFSET_SCAN_STEPS)
    ranked = []
    seen: list[NDArray] = []
    for s in starts:
        s = normalised(s)
        if not np.all(np.isfinite(s)) or not np.linalg.norm(s) > 0.5:
            continue
        if any(abs(float(np.dot(s, t))) > SAME_START_COS for t in seen):
            continue
        seen.append(s)
        u0, v0 = perp_frame(s)
        vals = [cost(c0 + o * s, s, u0, v0) for o in scan]
        k = int(np.argmin(vals))
        ranked.append((float(vals[k]), len(seen), float(scan[k]), s))
    ranked.sort(key=lambda r: (r[0], r[1]))
    if not ranked:
        return c0, np.array([0.0, 0.0, 1.0]), math.inf
    best_val, _, off, s = ranked[0]
    best_p, best_n = c0 + off * s, s
    for _, _, off, s in ranked[:REFINED_STARTS]:
        p, n, val = nelder_mead_plane(cost, s, c0 + off * s, radius, COARSE_TILT_STEP,
                                      max(h, COARSE_OFFSET_SHARE * radius))
        if val < best_val:
            best_val, best_p, best_n = val, p, n
    return best_p, best_n, best_val


def window_radius(cand: Candidate, h: float) -> float:
    """Radius of the plane search window around a region's core, metres."""
    return float(WINDOW_CORE_SHARE * np.sqrt(UNIFORM_VARIANCE_DIVISOR * cand.core_eigenvalues[0])
                 + WINDOW_MARGIN_VOXELS * h)


#: The window grows by WINDOW_GROWTH while the fitted light reaches WINDOW_REACH of its radius
#: (the light may be larger than the window), at most WINDOW_ATTEMPTS windows in all; a light
#: still reaching the rim is flagged ``window-limited``.
WINDOW_REACH = 0.9
WINDOW_GROWTH = 1.5
WINDOW_ATTEMPTS = 3
