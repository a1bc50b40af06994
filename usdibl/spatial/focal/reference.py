"""Reference traversal in numpy: the exact (ray, voxel) visits the kernel must reproduce.

Slow and obviously correct, for tests and benchmarks (:mod:`usdibl.bench.focal`): every plane
crossing of every ray, sorted, with the same floating-point operations as the native kernel.
"""
from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .grid import GridSpec, as_rays

__all__ = ["reference_visits", "reference_counts", "REFERENCE_BATCH_ELEMENTS"]

#: Plane-crossing parameters held at once by :func:`reference_visits` (rays per batch times
#: planes per ray): 4 million float64 are 32 MiB, with the sort's copies a few times that.
REFERENCE_BATCH_ELEMENTS = 4_000_000


def reference_visits(
    origins: ArrayLike, dirs: ArrayLike, grid: GridSpec, *, batch_elements: int = REFERENCE_BATCH_ELEMENTS
) -> tuple[NDArray[np.int64], NDArray[np.int32]]:
    """Brute-force exact traversal in numpy: every (ray, voxel) visit, by all plane crossings.

    For every ray, the crossing parameter of every grid plane of every axis is computed
    (t = (k - g) * (1 / e), k = 0..n), all of them are sorted together with the entry and exit
    parameters, and each interval between consecutive distinct values inside the ray's span
    is one visit; the voxel along an axis is read off the number of that axis's planes crossed
    so far. Slow (O(rays x (nx + ny + nz)) memory and time) but obviously correct, and written
    with the same floating-point operations as the kernel, so the two agree exactly.

    Returns
    -------
    ray : (K,) int64
        Ray index of each visit (rays in input order, visits in order along the ray).
    ijk : (K, 3) int32
    """
    o, d = as_rays(origins, dirs)
    o = o.astype(np.float64)
    d = d.astype(np.float64)
    n = np.asarray(grid.dims, dtype=np.int64)
    bmin = np.asarray(grid.bounds_min, dtype=np.float64)
    h = grid.voxel_size
    with np.errstate(all="ignore"):
        g = (o - bmin) / h
        e = d / h
        inv = 1.0 / e
    valid = np.isfinite(o).all(axis=1) & np.isfinite(d).all(axis=1)
    par = (e == 0) | ~np.isfinite(inv)
    valid &= ~par.all(axis=1)
    nf = n.astype(np.float64)
    with np.errstate(all="ignore"):
        lo_plane = np.where(e > 0, 0.0, nf)
        hi_plane = np.where(e > 0, nf, 0.0)
        t_lo = np.where(par, -np.inf, (lo_plane - g) * inv)
        t_hi = np.where(par, np.inf, (hi_plane - g) * inv)
    t0 = np.maximum(0.0, t_lo.max(axis=1))
    t1 = t_hi.min(axis=1)
    inside_par = np.where(par, (g >= 0) & (g < nf), True).all(axis=1)
    hit = valid & inside_par & (t0 < t1)
    idx = np.flatnonzero(hit)
    labels = np.concatenate([np.full(n[a] + 1, a) for a in range(3)] + [np.array([3, 3])])
    width = labels.size
    batch = max(1, int(batch_elements) // width)
    rays_out: list[np.ndarray] = []
    ijk_out: list[np.ndarray] = []
    for s in range(0, idx.size, batch):
        r = idx[s:s + batch]
        gb, eb, ib, pb = g[r], e[r], inv[r], par[r]
        cols = []
        for a in range(3):
            k = np.arange(n[a] + 1, dtype=np.float64)
            with np.errstate(all="ignore"):
                ta = (k[None, :] - gb[:, a:a + 1]) * ib[:, a:a + 1]
            cols.append(np.where(pb[:, a:a + 1], np.inf, ta))
        cols.append(t0[r, None])
        cols.append(t1[r, None])
        allt = np.concatenate(cols, axis=1)
        order = np.argsort(allt, axis=1, kind="stable")
        st = np.take_along_axis(allt, order, axis=1)
        lab = labels[order]
        lo_t, hi_t = st[:, :-1], st[:, 1:]
        use = (hi_t > lo_t) & (lo_t >= t0[r, None]) & (hi_t <= t1[r, None])
        rows, pos = np.nonzero(use)
        cells = np.empty((rows.size, 3), dtype=np.int64)
        for a in range(3):
            cum = np.cumsum(lab == a, axis=1)[rows, pos]
            pos_dir = eb[rows, a] > 0
            c = np.where(pos_dir, cum - 1, n[a] - cum)
            c = np.where(pb[rows, a], np.floor(gb[rows, a]).astype(np.int64), c)
            cells[:, a] = c
        rays_out.append(r[rows])
        ijk_out.append(cells.astype(np.int32))
    if not rays_out:
        return np.zeros(0, np.int64), np.zeros((0, 3), np.int32)
    return np.concatenate(rays_out), np.concatenate(ijk_out)


def reference_counts(
    origins: ArrayLike, dirs: ArrayLike, grid: GridSpec
) -> tuple[NDArray[np.int32], NDArray[np.int64]]:
    """Per-voxel visit counts from :func:`reference_visits`, sorted by (i, j, k).

    Returns
    -------
    ijk : (M, 3) int32
    count : (M,) int64
    """
    _, ijk = reference_visits(origins, dirs, grid)
    if ijk.shape[0] == 0:
        return np.zeros((0, 3), np.int32), np.zeros(0, np.int64)
    keys = grid.flat_keys(ijk)
    uk, counts = np.unique(keys, return_counts=True)
    _, ny, nz = grid.dims
    out = np.stack([uk // (ny * nz), (uk // nz) % ny, uk % nz], axis=1).astype(np.int32)
    return out, counts.astype(np.int64)
