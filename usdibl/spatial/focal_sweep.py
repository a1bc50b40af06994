"""Plane sweeps through a focal volume: a depth map and an all-in-focus image.

:func:`focal_sweep` samples a focal volume (:class:`usdibl.spatial.focal_volume.FocalVolume`)
on parallel planes and keeps, per pixel, the most photo-consistent one: the plane where the
rays meeting at the voxel agree best (lowest variance of log luminance). The ``focal-surface``
command (:mod:`usdibl.cli.focal`) writes its results; this module writes no file.

Notes
-----
Photo-consistency (docs/method.md, section 5 of the paper): the variance of log luminance
across the rays meeting at a voxel is low where a real diffuse surface is, high in free space
where rays from different surfaces cross. The variances are box-filtered per plane before the
per-pixel argmin, and the minimum is refined to a sub-step offset by a parabola through the
chosen plane and its two neighbours.

References
----------
Unger, J., Kronander, J., Larsson, P., Gustavson, S., Ynnerman, A. (2013). Temporally and
spatially varying image based lighting using HDR-video. EUSIPCO 2013, section 5.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import VolumeError

__all__ = ["focal_sweep", "refine_minimum", "SWEEP_BYTES_PER_PIXEL", "FOCUS_FILTER_PIXELS"]

#: Memory of a plane sweep per pixel and plane (bytes): the float32 variance (4) and the float32
#: RGB mean image (12) that focal_sweep keeps for every plane until the per-pixel argmin.
SWEEP_BYTES_PER_PIXEL = 16

#: Edge of the box filter applied to each plane's log-luminance variance before the per-pixel
#: argmin, pixels (3: the smallest window that suppresses single-pixel noise in the variance
#: without blurring the depth edges by more than one pixel).
FOCUS_FILTER_PIXELS = 3

#: Floor of the box filter's weight where it divides the filtered variance (dimensionless; only
#: guards the division, any pixel with weight > 0 has weight >= 1 / FOCUS_FILTER_PIXELS^2).
_WEIGHT_FLOOR = 1e-12


def focal_sweep(volume: Any, point: ArrayLike, normal: ArrayLike, size_m: float, res: int, planes: int,
                step: float | None = None, *, up: ArrayLike | None = None, threads: int | None = None,
                min_count: int = 2) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.float32]]:
    """Plane sweep through a focal volume: per pixel, the most photo-consistent plane.

    Parameters
    ----------
    volume : FocalVolume
    point, normal : (3,) array_like
        The middle plane; the others are offset along the unit normal by
        ``(k - (planes - 1) / 2) * step``, k = 0 .. planes - 1.
    size_m, res : float, int
        Square image of ``res`` x ``res`` pixels covering ``size_m`` metres (as
        :func:`usdibl.spatial.focal_surface_plane`).
    planes : int
    step : float, optional
        Plane spacing, metres (default: the voxel size).
    up : (3,) array_like, optional
        Image up direction in the plane (as :func:`usdibl.spatial.focal_surface_plane`).
    threads : int, optional
        Worker threads of the volume lookups (default: all CPUs).
    min_count : int
        Fewest rays a pixel's voxel needs to take part.

    Returns
    -------
    depth : (res, res) float32
        Offset of the chosen plane from ``point`` along the normal, metres (parabolic
        sub-step refinement; NaN where no plane has data).
    image : (res, res, 3) float32
        The mean radiance on the chosen plane (an all-in-focus image).
    focus : (res, res) float32
        The focus measure there: the log-luminance variance (3 x 3 box-filtered), lower = sharper.

    Raises
    ------
    VolumeError
        Fewer than one plane, a zero normal, or a step that is not finite and > 0.

    Notes
    -----
    Photo-consistency (see the module notes): the variance of log luminance across the rays
    meeting at a voxel is low where a real diffuse surface is. Variances are box-filtered over
    ``FOCUS_FILTER_PIXELS`` x ``FOCUS_FILTER_PIXELS`` pixels per plane before the per-pixel
    argmin.
    """
    if planes < 1:
        raise VolumeError(f"--sweep must be >= 1, got {planes}")
    n = np.asarray(normal, dtype=np.float64).reshape(3)
    nn = float(np.linalg.norm(n))
    if not (math.isfinite(nn) and nn > 0):
        raise VolumeError(f"plane normal must be a non-zero vector, got {n.tolist()}")
    n = n / nn
    h = float(step) if step is not None else volume.grid.voxel_size
    if not (math.isfinite(h) and h > 0):
        raise VolumeError(f"--sweep-step must be > 0, got {step!r}")
    p = np.asarray(point, dtype=np.float64).reshape(3)
    offsets = (np.arange(planes) - 0.5 * (planes - 1)) * h
    var = np.full((planes, res, res), np.inf, np.float32)
    imgs = np.zeros((planes, res, res, 3), np.float32)
    for k, o in enumerate(offsets):
        var[k], imgs[k] = _plane_focus(volume, p + o * n, n, size_m, res, up, threads, min_count)
    best = np.argmin(var, axis=0)
    depth, have, v0 = refine_minimum(var, best, offsets, h)
    image = np.take_along_axis(imgs, best[None, :, :, None], axis=0)[0]
    focus = np.where(have, v0, np.nan).astype(np.float32)
    return depth, image.astype(np.float32), focus


def _plane_focus(volume: Any, q: NDArray[np.float64], n: NDArray[np.float64], size_m: float, res: int,
                 up: ArrayLike | None, threads: int | None, min_count: int) -> tuple[NDArray, NDArray]:
    """One plane: its box-filtered log-luminance variance (inf where no voxel has
    ``min_count`` rays) and its mean radiance image."""
    from scipy import ndimage

    from .focal_volume import focal_surface_plane

    kw = dict(up=up, threads=threads, method="trilinear")
    lv = focal_surface_plane(volume, q, n, size_m, res, field="log_luminance_variance", fill=np.nan, **kw)
    cnt = focal_surface_plane(volume, q, n, size_m, res, field="count", fill=0.0, **kw)
    img = focal_surface_plane(volume, q, n, size_m, res, field="mean", fill=0.0, **kw)
    ok = np.isfinite(lv) & (cnt >= min_count)
    smooth = ndimage.uniform_filter(np.where(ok, lv, 0.0), size=FOCUS_FILTER_PIXELS, mode="nearest")
    weight = ndimage.uniform_filter(ok.astype(np.float32), size=FOCUS_FILTER_PIXELS, mode="nearest")
    with np.errstate(invalid="ignore", divide="ignore"):
        v = np.where(ok & (weight > 0), smooth / np.maximum(weight, _WEIGHT_FLOOR), np.inf)
    return v, img


def refine_minimum(var: NDArray, best: NDArray, offsets: NDArray, h: float
                   ) -> tuple[NDArray[np.float32], NDArray[np.bool_], NDArray[np.float64]]:
    """Parabolic refinement of each pixel's minimum between its neighbouring planes.

    Parameters
    ----------
    var : (P, H, W) float32
        Focus measure per plane (lower = sharper; inf: no data).
    best : (H, W) int
        The plane of each pixel's minimum.
    offsets : (P,) float64
        The planes' offsets along the normal, metres.
    h : float
        Plane spacing, metres.

    Returns
    -------
    depth : (H, W) float32
        Refined offset (NaN where no plane has data), within half a step of the chosen plane.
    have : (H, W) bool
        Pixels with data.
    v0 : (H, W) float64
        The focus measure at the chosen plane.

    Notes
    -----
    Through (-1, vm), (0, v0), (+1, vp) the parabola's vertex is at
    ``0.5 (vm - vp) / (vm - 2 v0 + vp)`` steps; used where both neighbours exist and the
    parabola opens upwards, clipped to +-0.5.
    """
    planes = var.shape[0]
    have = np.isfinite(np.take_along_axis(var, best[None], axis=0)[0])
    km = np.clip(best - 1, 0, planes - 1)
    kp = np.clip(best + 1, 0, planes - 1)
    v0 = np.take_along_axis(var, best[None], 0)[0].astype(np.float64)
    vm = np.take_along_axis(var, km[None], 0)[0].astype(np.float64)
    vp = np.take_along_axis(var, kp[None], 0)[0].astype(np.float64)
    inner = (best > 0) & (best < planes - 1) & np.isfinite(vm) & np.isfinite(vp)
    with np.errstate(invalid="ignore", divide="ignore"):
        den = vm - 2 * v0 + vp
        frac = np.where(inner & (den > 0), 0.5 * (vm - vp) / np.where(den > 0, den, 1.0), 0.0)
    depth = offsets[best] + np.clip(frac, -0.5, 0.5) * h
    depth = np.where(have, depth, np.nan).astype(np.float32)
    return depth, have, v0
