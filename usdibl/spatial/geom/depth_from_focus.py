"""Depth from focus: surface points found in the focal volume alone.

Along each sampled ray, the depth where the log-luminance variance of the samples crossing the
voxel (the photo-consistency) is lowest is a surface point. It is the only source of points
when a capture has no ordinary frames, and fills in what the frames do not see (typically the
ceiling).

References
----------
Unger, J., Kronander, J., Larsson, P., Gustavson, S., Ynnerman, A. (2013). Temporally and
spatially varying image based lighting using HDR-video. EUSIPCO 2013, section 5.
"""
from __future__ import annotations

import logging
import warnings

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..focal.sampling import sample_volume
from .model import SOURCE_FOCAL, PointCloud

__all__ = ["focal_point_cloud", "depth_steps", "ray_minima"]

log = logging.getLogger(__name__)

#: Depth samples looked up at once (rays per block times depth steps): 2 million points of a few
#: float32 fields each keep a block's lookups within some tens of MiB.
_BLOCK_SAMPLES = 2_000_000
#: The depth range searched ends where this percentile of the rays leave the grid (the few
#: longest rays do not set the length of every ray's search).
_FAR_PERCENTILE = 99
#: The parabolic refinement moves a minimum by at most half a step (beyond it the parabola
#: through three samples is not a minimum between them).
_MAX_REFINE_STEPS = 0.5


def depth_steps(volume, o: NDArray, d: NDArray, t_min: float, step: float | None
                ) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """Where each ray leaves the grid, the depths searched and the depth step.

    The depths run from ``t_min`` in steps of ``step`` (default half a voxel) to where the
    :data:`_FAR_PERCENTILE` th percentile of the rays leaves the grid.
    """
    g = volume.grid
    dt = 0.5 * g.voxel_size if step is None else float(step)
    lo, hi = np.asarray(g.bounds_min), np.asarray(g.bounds_max)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_far = np.nanmin(np.where(d > 0, (hi - o) / d, np.where(d < 0, (lo - o) / d, np.inf)), axis=1)
    t_max = float(np.percentile(t_far, _FAR_PERCENTILE)) if len(t_far) else 1.0
    return t_far, np.arange(t_min, max(t_max, t_min + dt), dt), dt


def ray_minima(volume, ob: NDArray, db_: NDArray, tf: NDArray, ts: NDArray, dt: float, *, min_count: int,
               max_log_variance: float, max_ratio: float, threads: int | None
               ) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """The clear photo-consistency minimum of each ray of a block: points and variances.

    A minimum counts where at least ``min_count`` samples cross the voxel, its variance is at
    most ``max_log_variance`` and ``max_ratio`` times the ray's median, and it is not at either
    end of the search; it is refined by a parabola through its neighbours. None if no ray has one.
    """
    p = ob[:, None, :] + ts[None, :, None] * db_[:, None, :]
    var = sample_volume(volume, p, field="log_luminance_variance", fill=np.inf, threads=threads)
    cnt = sample_volume(volume, p, field="count", fill=0.0, threads=threads)
    var = np.where((cnt >= min_count) & (ts[None, :] < tf[:, None]), var, np.inf)
    k = np.argmin(var, axis=1)
    best = var[np.arange(len(k)), k]
    finite = np.where(np.isfinite(var), var, np.nan)
    with np.errstate(all="ignore"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            med = np.nanmedian(finite, axis=1)
    ok = np.isfinite(best) & (best <= max_log_variance) & (best <= max_ratio * np.nan_to_num(med, nan=0.0))
    ok &= (k > 0) & (k < len(ts) - 1)
    if not ok.any():
        return None
    # parabolic refinement of the minimum
    kk = k[ok]
    rows = np.flatnonzero(ok)
    v0, v1, v2 = var[rows, kk - 1], var[rows, kk], var[rows, kk + 1]
    den = v0 - 2 * v1 + v2
    with np.errstate(all="ignore"):
        off = np.where(np.isfinite(den) & (den > 0), 0.5 * (v0 - v2) / den, 0.0)
    off = np.clip(np.nan_to_num(off), -_MAX_REFINE_STEPS, _MAX_REFINE_STEPS)
    t = ts[kk] + off * dt
    return ob[rows] + t[:, None] * db_[rows], best[ok]


def focal_point_cloud(
    volume,
    origins: ArrayLike,
    dirs: ArrayLike,
    *,
    max_rays: int = 40000,
    min_count: int = 6,
    max_log_variance: float = 0.02,
    max_ratio: float = 0.25,
    t_min: float = 0.15,
    step: float | None = None,
    seed: int = 0,
    threads: int | None = None,
) -> PointCloud:
    """Surface points from the focal volume alone: depth from focus along radiance-sample rays.

    Parameters
    ----------
    volume : FocalVolume
    origins, dirs : (N, 3) array_like
        Rays of the radiance samples (a subset of ``max_rays`` is used, chosen at random with
        ``seed``).
    min_count : int
        Depths where fewer samples cross the voxel are not considered.
    max_log_variance : float
        A depth is kept only if the log-luminance variance there is at most this...
    max_ratio : float
        ...and at most this fraction of the median variance along the ray (a clear minimum).
    t_min : float
        Nearest depth searched (m): the probe itself is trivially consistent.
    step : float, optional
        Depth step (default half a voxel).

    Returns
    -------
    PointCloud
        ``source`` all :data:`SOURCE_FOCAL`; ``error`` the variance at the depth found.

    Notes
    -----
    The focal volume is a synthetic aperture: where a ray meets a real Lambertian surface, the
    samples from every capture position that cross that voxel saw the same surface point, and
    the variance of their log luminance is lowest (Unger et al. 2013, focal surfaces;
    method notes, section 5). Rays through openings and onto view-dependent surfaces find no
    clear minimum and are dropped. Depth resolution is about a voxel times the distance over
    the capture baseline.
    """
    o = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
    d = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
    if len(o) == 0 or len(volume) == 0:
        return PointCloud.empty({"focal_points": {"rays": 0, "points": 0}})
    rng = np.random.default_rng(seed)
    sel = np.sort(rng.choice(len(o), size=min(int(max_rays), len(o)), replace=False))
    o, d = o[sel], d[sel] / np.linalg.norm(d[sel], axis=1, keepdims=True)
    t_far, ts, dt = depth_steps(volume, o, d, t_min, step)
    pts_out, col_out, var_out = [], [], []
    block = max(1, _BLOCK_SAMPLES // max(len(ts), 1))
    for a in range(0, len(o), block):
        found = ray_minima(volume, o[a:a + block], d[a:a + block], t_far[a:a + block], ts, dt, min_count=min_count,
                           max_log_variance=max_log_variance, max_ratio=max_ratio, threads=threads)
        if found is None:
            continue
        pp, var = found
        pts_out.append(pp)
        col_out.append(sample_volume(volume, pp, field="mean", threads=threads))
        var_out.append(var)
    if not pts_out:
        return PointCloud.empty({"focal_points": {"rays": int(len(o)), "points": 0}})
    points = np.concatenate(pts_out)
    stats = {"focal_points": {"rays": int(len(o)), "points": int(len(points)), "voxel_size": volume.grid.voxel_size,
                              "max_log_variance": max_log_variance, "max_ratio": max_ratio}}
    log.info("depth from focus: %d of %d rays found a surface", len(points), len(o))
    return PointCloud(points, np.concatenate(col_out).astype(np.float32), np.full(len(points), SOURCE_FOCAL, np.int8),
                      np.concatenate(var_out).astype(np.float32), stats)
