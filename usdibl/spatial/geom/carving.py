"""Free-space carving: where a capture position saw *through*, there is nothing.

Depth from focus scatters along the rays (its depth resolution is about a voxel times the
distance over the capture baseline), so a cluster of the points the room does not explain can
reach from a piece of furniture towards the probes; its convex hull then fills space the
probes looked through. A point is *carved* (free space) when rays from the capture positions
cross its cell (a voxel wide) and find their surface (the clear
photo-consistency minimum along the ray, as depth from focus finds it) at least
:data:`CARVE_MARGIN_TOLERANCES` tolerances beyond it, more of them than rays that end at it.

The rays are cast only where they matter: from every capture position, the directions of a
Fibonacci sphere (:data:`CARVE_DIRECTIONS`) that meet one of the given boxes (the furniture
candidates' bounds).

References
----------
Kutulakos, K. N., Seitz, S. M. (2000). A theory of shape by space carving. IJCV 38(3), 199-218.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from .depth_from_focus import depth_steps, ray_minima
from .stereo import fibonacci_directions

__all__ = ["SightRays", "sight_rays", "carved", "fibonacci_dirs", "CARVE_DIRECTIONS", "CARVE_MARGIN_TOLERANCES", "CARVE_MIN_RAYS"]

log = logging.getLogger(__name__)

#: Directions per capture position before only those meeting a candidate's box are kept: 4096
#: on the sphere are 3.2 degrees apart, 17 cm at 3 m, about two voxels of the family's focal
#: grids (5 - 10 cm); the 8 - 27 capture positions' rays interleave. (16384 cost 50 - 100 s a
#: room on the 2-vCPU machine, as much as the whole point cloud.)
CARVE_DIRECTIONS = 4096
#: At most this many carving rays a room (where candidates are large the lattice is coarser):
#: about a third of the point cloud's depth-from-focus rays (40000), 2 - 8 s a room on the
#: 2-vCPU machine...
CARVE_MAX_RAYS = 15000
#: ...but never fewer directions than this per position (6 degrees apart).
MIN_DIRECTIONS = 1024
#: A ray carves a point when its surface lies at least this many tolerances beyond it (the
#: surface's own points scatter by about a tolerance along the ray: those are not carved).
CARVE_MARGIN_TOLERANCES = 3.0
#: A carving ray's search ends this far beyond the candidates' bounds, m (the wall behind a piece
#: of furniture stands against it or within a metre or two).
REACH_BEYOND_M = 2.0
#: Fewest rays through a point, beyond the margin, for it to be free space.
CARVE_MIN_RAYS = 2
#: Depth from focus along the carving rays: the focal point cloud's defaults
#: (:func:`.depth_from_focus.focal_point_cloud`): fewest samples, largest log variance and
#: largest share of the ray's median variance at a clear minimum, nearest depth searched (m).
DFF_MIN_COUNT = 6
DFF_MAX_LOG_VARIANCE = 0.02
DFF_MAX_RATIO = 0.25
DFF_T_MIN = 0.15


@dataclass(frozen=True)
class SightRays:
    """Rays from the capture positions (room frame) and the depth of their surface (m; NaN: no
    clear photo-consistency minimum along the ray, which then carves nothing)."""

    origins: NDArray[np.float64]
    dirs: NDArray[np.float64]
    depth: NDArray[np.float64]

    def __len__(self) -> int:
        return len(self.depth)


def fibonacci_dirs(n: int) -> NDArray[np.float64]:
    """``n`` unit vectors spread evenly over the sphere: :func:`.stereo.fibonacci_directions`'
    lattice about the z axis (``z = 1 - 2 (k + 0.5) / n``, which :func:`sight_rays` inverts)."""
    d = fibonacci_directions(n)
    return np.stack([d[:, 0], -d[:, 2], d[:, 1]], axis=1)


def _meets_boxes(o: NDArray, d: NDArray, boxes: Sequence[tuple[NDArray, NDArray]]) -> NDArray[np.bool_]:
    """Which rays from ``o`` along ``d`` meet one of the boxes (slab test, in front of ``o``)."""
    hit = np.zeros(len(d), bool)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        for lo, hi in boxes:
            t0, t1 = (lo - o) * inv, (hi - o) * inv
            tn = np.nanmax(np.minimum(t0, t1), axis=1)
            tf = np.nanmin(np.maximum(t0, t1), axis=1)
            hit |= (tf >= np.maximum(tn, 0.0))
    return hit


def _room_reach(boxes: Sequence[tuple[NDArray, NDArray]]) -> NDArray[np.float64]:
    """The corners of the candidates' boxes grown by :data:`REACH_BEYOND_M` (where a carving ray's
    search may end)."""
    lo = np.min([b[0] for b in boxes], axis=0) - REACH_BEYOND_M
    hi = np.max([b[1] for b in boxes], axis=0) + REACH_BEYOND_M
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def sight_rays(volume, world_from_room: NDArray, viewpoints: NDArray, boxes: Sequence[tuple[NDArray, NDArray]], *,
               directions: int = CARVE_DIRECTIONS, max_rays: int = CARVE_MAX_RAYS,
               threads: int | None = None) -> SightRays:
    """The rays from each capture position (room frame) that meet one of ``boxes`` (room frame),
    with the depth of the clear photo-consistency minimum along each (depth from focus).

    ``directions`` per position on a Fibonacci sphere, fewer where more than ``max_rays`` in all
    would meet the boxes."""
    r = np.asarray(world_from_room, dtype=np.float64)
    views = np.asarray(viewpoints, dtype=np.float64).reshape(-1, 3)
    empty = SightRays(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))
    if volume is None or not len(volume) or not len(views) or not boxes:
        return empty
    n = int(directions)
    total = sum(int(np.count_nonzero(_meets_boxes(v, fibonacci_dirs(n), boxes))) for v in views)
    if total > max_rays:   # large candidates: a coarser lattice, as evenly spread
        n = max(MIN_DIRECTIONS, int(n * max_rays / total))
    sphere = fibonacci_dirs(n)
    reach = _room_reach(boxes)
    origins, dirs, depth = [], [], []
    for v in views:
        kept = np.flatnonzero(_meets_boxes(v, sphere, boxes))
        if not len(kept):
            continue
        d = sphere[kept]
        o_w, d_w = np.broadcast_to(r @ v, d.shape).copy(), d @ r.T
        tf, ts, dt = depth_steps(volume, o_w, d_w, DFF_T_MIN, None)
        # the search ends where the rays have passed every candidate, with room to find the wall beyond
        t_end = float(np.linalg.norm(reach - v, axis=1).max())
        ts = ts[ts <= t_end] if np.count_nonzero(ts <= t_end) > 2 else ts
        t = np.full(len(d), np.nan)
        found = ray_minima(volume, o_w, d_w, np.minimum(tf, t_end), ts, dt, min_count=DFF_MIN_COUNT,
                           max_log_variance=DFF_MAX_LOG_VARIANCE, max_ratio=DFF_MAX_RATIO, threads=threads)
        if found is not None:
            # which ray each minimum is on: the lattice index of its direction (z = 1 - 2 (k + 0.5) / n)
            rel = found[0] - o_w[0]
            dist = np.linalg.norm(rel, axis=1)
            z = ((rel / dist[:, None]) @ r)[:, 2]
            k = np.clip(np.rint((1.0 - z) * n / 2.0 - 0.5).astype(np.int64), 0, n - 1)
            row = np.searchsorted(kept, k)
            good = (row < len(kept)) & (kept[np.minimum(row, len(kept) - 1)] == k)
            t[row[good]] = dist[good]
        origins.append(np.broadcast_to(v, d.shape))
        dirs.append(d)
        depth.append(t)
    if not origins:
        return empty
    return SightRays(np.concatenate(origins), np.concatenate(dirs), np.concatenate(depth))


def carve_counts(points: NDArray, rays: SightRays, cell: float, margin: float) -> tuple[NDArray, NDArray]:
    """Per point (room frame): how many rays cross its grid cell (``cell`` wide) and find their
    surface more than ``margin`` beyond (``through``), and how many end within ``margin`` of the
    cell along the ray (``end``). Each ray is marched in steps of a cell (about once a cell it crosses)."""
    q = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    through = np.zeros(len(q), np.int64)
    end = np.zeros(len(q), np.int64)
    ok = np.isfinite(rays.depth)
    o, d, t_hit = rays.origins[ok], rays.dirs[ok], rays.depth[ok]
    if not len(q) or not len(t_hit):
        return through, end
    lo = q.min(axis=0) - cell
    shape = np.floor((q.max(axis=0) + cell - lo) / cell).astype(np.int64) + 1

    def keys(x: NDArray) -> NDArray:
        ijk = np.floor((x - lo) / cell).astype(np.int64)
        inside = np.all((ijk >= 0) & (ijk < shape), axis=1)
        return np.where(inside, (ijk[:, 0] * shape[1] + ijk[:, 1]) * shape[2] + ijk[:, 2], -1)

    h = cell
    n_cells = int(np.prod(shape))
    with np.errstate(divide="ignore", invalid="ignore"):   # where each ray is inside the grid
        t0, t1 = (lo - o) / d, (lo + shape * cell - o) / d
        t_in = np.maximum(np.nanmax(np.minimum(t0, t1), axis=1), DFF_T_MIN)
        t_out = np.nanmin(np.maximum(t0, t1), axis=1)
    counts = []
    for lo_t, hi_t in ((t_in, np.minimum(t_hit - margin, t_out)),
                       (np.maximum(t_hit - margin, t_in), np.minimum(t_hit + margin, t_out))):
        n = np.maximum(0, np.ceil((hi_t - lo_t) / h)).astype(np.int64)
        ray = np.repeat(np.arange(len(t_hit)), n)
        k = np.arange(len(ray)) - np.repeat(np.cumsum(n) - n, n)
        t = np.repeat(lo_t, n) + (k + 0.5) * h
        key = keys(o[ray] + t[:, None] * d[ray])
        sel = key >= 0
        counts.append(np.bincount(key[sel], minlength=n_cells))
    kq = keys(q)
    return counts[0][kq], counts[1][kq]


def carved(points: NDArray, rays: SightRays, *, voxel: float, tolerance: float,
           min_rays: int = CARVE_MIN_RAYS) -> NDArray[np.bool_]:
    """Which points (room frame) lie in space the capture saw through: at least ``min_rays``
    rays cross their cell (a voxel wide) to a surface beyond, and more than end there."""
    through, end = carve_counts(points, rays, voxel, CARVE_MARGIN_TOLERANCES * tolerance)
    return (through >= min_rays) & (through > end)
