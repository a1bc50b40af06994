"""Planes in the point cloud: sequential RANSAC and the room's Manhattan frame.

:func:`ransac_planes` finds planes one after another (local sampling finds small planes among
large ones); :func:`manhattan_frame` turns the up axis and the vertical planes into the room's
frame, and :func:`snap` assigns a plane to a room axis.

References
----------
Fischler, M. A., Bolles, R. C. (1981). Random sample consensus. Comm. ACM 24(6), 381-395.

Schnabel, R., Wahl, R., Klein, R. (2007). Efficient RANSAC for point-cloud shape detection.
Computer Graphics Forum 26(2), 214-226.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .model import Plane

__all__ = ["ransac_planes", "fit_plane", "plane_axes", "largest_component", "manhattan_frame", "snap"]

#: Least-squares refinements of a RANSAC winner on its inliers (each re-scores the inliers).
_REFINEMENTS = 2
#: Cell of the in-plane connectivity grid, in tolerances: inliers further apart than about this
#: are separate surfaces (two table tops at one height)...
_COMPONENT_CELL_TOLERANCES = 4.0
#: ...and never smaller than this, metres (a tiny tolerance would cut one surface into specks).
_MIN_COMPONENT_CELL = 0.02
#: Largest connectivity grid, cells: a plane so large in cells is not split (the grid's memory).
_MAX_COMPONENT_CELLS = 4_000_000
#: Smallest cross product of a hypothesis's two edges (m^2): three (nearly) collinear points
#: define no plane.
_COLLINEAR_EPS = 1e-9
#: A vector within acos(0.9) = 26 degrees of the reference axis a perpendicular is built from (by
#: a cross product, which vanishes there) is too close to it: the other reference axis is used.
_NEAR_AXIS_COS = 0.9


def fit_plane(points: NDArray) -> tuple[NDArray, float]:
    """Least-squares plane (unit normal, offset) through points: the smallest singular vector."""
    c = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - c, full_matrices=False)
    n = vt[-1]
    return n, float(n @ c)


def _best_hypothesis(q: NDArray, tree, rng: np.random.Generator, tolerance: float, iterations: int,
                     neighbourhood: float) -> tuple[int, tuple[NDArray, float] | None]:
    """The hypothesis with most inliers: each from a random point and two within the neighbourhood."""
    best_count, best = 0, None
    seeds = rng.integers(0, len(q), size=iterations)
    for s in seeds:
        nb = tree.query_ball_point(q[s], neighbourhood)
        if len(nb) < 3:
            continue
        j = rng.choice(nb, size=2, replace=False)
        a, b, c = q[s], q[j[0]], q[j[1]]
        n = np.cross(b - a, c - a)
        nn = np.linalg.norm(n)
        if nn < _COLLINEAR_EPS:
            continue
        n /= nn
        cnt = int(np.count_nonzero(np.abs(q @ n - n @ a) <= tolerance))
        if cnt > best_count:
            best_count, best = cnt, (n, float(n @ a))
    return best_count, best


def _refine(q: NDArray, n: NDArray, off: float, tolerance: float) -> tuple[NDArray, float, NDArray]:
    """Least-squares refinement of a plane on its inliers; the plane and its final inliers."""
    for _ in range(_REFINEMENTS):
        inl = np.flatnonzero(np.abs(q @ n - off) <= tolerance)
        if len(inl) < 3:
            break
        n, off = fit_plane(q[inl])
    return n, off, np.flatnonzero(np.abs(q @ n - off) <= tolerance)


def ransac_planes(
    points: ArrayLike,
    tolerance: float,
    *,
    min_inliers: int = 40,
    max_planes: int = 24,
    iterations: int = 400,
    neighbourhood: float = 0.6,
    seed: int = 0,
) -> list[Plane]:
    """Sequential RANSAC: the plane with most inliers, refined, removed; repeat.

    Parameters
    ----------
    points : (N, 3) array_like
    tolerance : float
        Inlier distance (m).
    min_inliers : int
        Stop when the best plane has fewer inliers.
    max_planes : int
    iterations : int
        Hypotheses per plane. Each draws a random point and two more within
        ``neighbourhood`` of it (local sampling finds small planes among large ones).
    seed : int

    Returns
    -------
    list of Plane
        In order of detection; inlier indices refer to ``points``.

    Notes
    -----
    A hypothesis is scored by its inlier count; the winner is refined by least squares (SVD)
    on its inliers and re-scored twice. Inliers are then restricted to the largest spatially
    connected group (cells of 4x the tolerance), so one plane does not join two separate
    table tops at the same height.

    References
    ----------
    Fischler & Bolles (1981); Schnabel, Wahl, Klein (2007), efficient RANSAC for point-cloud
    shape detection (local sampling).
    """
    from scipy.spatial import cKDTree

    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    rng = np.random.default_rng(seed)
    remaining = np.arange(len(p))
    planes: list[Plane] = []
    while len(remaining) >= max(3, min_inliers) and len(planes) < max_planes:
        q = p[remaining]
        best_count, best = _best_hypothesis(q, cKDTree(q), rng, tolerance, iterations, neighbourhood)
        if best is None or best_count < min_inliers:
            break
        n, off, inl = _refine(q, *best, tolerance)
        inl = largest_component(q[inl], n, _COMPONENT_CELL_TOLERANCES * max(tolerance, _MIN_COMPONENT_CELL), inl)
        if len(inl) < min_inliers:
            # the best plane is scattered: remove its points from consideration and go on
            remaining = np.delete(remaining, np.flatnonzero(np.abs(q @ n - off) <= tolerance)[:1])
            if len(remaining) < min_inliers:
                break
            continue
        rms = float(np.sqrt(np.mean((q[inl] @ n - off) ** 2)))
        planes.append(Plane(n, off, remaining[inl], rms))
        remaining = np.delete(remaining, inl)
    return planes


def plane_axes(n: NDArray) -> tuple[NDArray, NDArray]:
    """Two unit in-plane axes (u, v) of a plane with unit normal n, with u x v = n."""
    a = np.array([0.0, 1.0, 0.0]) if abs(n[1]) < _NEAR_AXIS_COS else np.array([1.0, 0.0, 0.0])
    u = np.cross(a, n)
    u /= np.linalg.norm(u)
    return u, np.cross(n, u)


def largest_component(pts: NDArray, n: NDArray, cell: float, idx: NDArray) -> NDArray:
    """Indices (into idx) of the largest 8-connected group of in-plane cells."""
    from scipy import ndimage

    if len(pts) == 0:
        return idx
    u, v = plane_axes(n)
    uv = np.stack([pts @ u, pts @ v], axis=1)
    ij = np.floor((uv - uv.min(axis=0)) / cell).astype(np.int64)
    shape = ij.max(axis=0) + 1
    if shape[0] * shape[1] > _MAX_COMPONENT_CELLS:
        return idx
    occ = np.zeros(shape, bool)
    occ[ij[:, 0], ij[:, 1]] = True
    occ = ndimage.binary_closing(occ, structure=np.ones((3, 3)), iterations=1) | occ
    lab, nlab = ndimage.label(occ, structure=np.ones((3, 3)))
    if nlab <= 1:
        return idx
    lp = lab[ij[:, 0], ij[:, 1]]
    counts = np.bincount(lp, minlength=nlab + 1)
    counts[0] = 0
    return idx[lp == np.argmax(counts)]



def manhattan_frame(planes: Sequence[Plane], up: NDArray, angle_deg: float) -> tuple[NDArray, dict]:
    """world_from_room: columns (x, up, z), yaw from the support-weighted vertical planes.

    The yaw is the circular mean of 4 x each vertical plane's azimuth (weighted by its inliers),
    divided by 4: walls at right angles all vote for the same frame.
    """
    up = up / np.linalg.norm(up)
    a = np.array([1.0, 0.0, 0.0]) if abs(up[0]) < _NEAR_AXIS_COS else np.array([0.0, 0.0, 1.0])
    ex = a - (a @ up) * up
    ex /= np.linalg.norm(ex)
    ez = np.cross(ex, up)
    c4 = s4 = 0.0
    used = 0
    for pl in planes:
        if abs(pl.normal @ up) > math.sin(math.radians(angle_deg)):
            continue
        ang = math.atan2(pl.normal @ ez, pl.normal @ ex)
        w = float(len(pl.inliers))
        c4 += w * math.cos(4 * ang)
        s4 += w * math.sin(4 * ang)
        used += 1
    yaw = 0.25 * math.atan2(s4, c4) if used else 0.0
    x = math.cos(yaw) * ex + math.sin(yaw) * ez
    z = np.cross(x, up)
    return np.stack([x, up, z], axis=1), {"yaw_deg": math.degrees(yaw), "vertical_planes": used}


def snap(normal: NDArray, r: NDArray, angle_deg: float) -> tuple[int, int] | None:
    """(axis, sign) of the room axis within angle_deg of the normal, else None."""
    local = r.T @ normal
    axis = int(np.argmax(np.abs(local)))
    if abs(local[axis]) >= math.cos(math.radians(angle_deg)):
        return axis, int(np.sign(local[axis]))
    return None
