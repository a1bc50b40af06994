"""Sampling a focal volume: per-voxel fields at world points, and focal surfaces.

:func:`sample_volume` looks a field up at points (trilinear or nearest, natively);
:func:`focal_surface_plane` images a square plane through the volume: sharp where the plane
meets real geometry, blurred elsewhere (Unger et al. 2013, focal surfaces).

References
----------
Unger, J., Kronander, J., Larsson, P., Gustavson, S., Ynnerman, A. (2013). Temporally and
spatially varying image based lighting using HDR-video. EUSIPCO 2013, section 5.
"""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ...errors import VolumeError
from .kernel import FocalVolume, default_threads, native_core

__all__ = ["sample_volume", "focal_surface_plane", "MAX_SURFACE_RES"]

#: Largest focal-surface image edge, pixels: 16384^2 x 3 float32 is 3 GiB, beyond any view.
MAX_SURFACE_RES = 16384
#: A plane whose normal is within acos(0.9) = 26 degrees of vertical is horizontal: its default
#: image "up" is -Z (a floor seen from above) instead of +Y.
_HORIZONTAL_PLANE_COS = 0.9
#: An "up" vector whose component in the plane is shorter than this (relative to unit) is
#: parallel to the normal: no image orientation can be made from it.
_PARALLEL_EPS = 1e-12


def _field(volume: FocalVolume, name: str) -> np.ndarray:
    if name == "count":
        return volume.count.astype(np.float32)
    if name not in ("mean", "luminance_variance", "log_luminance_variance"):
        raise VolumeError(f"unknown focal-volume field {name!r} "
                          "(mean, count, luminance_variance, log_luminance_variance)")
    return np.ascontiguousarray(getattr(volume, name), dtype=np.float32)


def sample_volume(
    volume: FocalVolume,
    points: ArrayLike,
    *,
    field: str = "mean",
    method: str = "trilinear",
    fill: float = 0.0,
    threads: int | None = None,
) -> NDArray[np.float32]:
    """Look up a per-voxel field at world points.

    Parameters
    ----------
    volume : FocalVolume
    points : (..., 3) array_like
        World positions.
    field : {"mean", "count", "luminance_variance", "log_luminance_variance"}
    method : {"trilinear", "nearest"}
        Trilinear interpolates between voxel centres; absent voxels drop out and the weights
        of the present ones are renormalised. Nearest takes the voxel containing the point.
    fill : float
        Value where no stored voxel contributes (outside the grid, or nothing reached there).

    Returns
    -------
    (..., 3) float32 for "mean", (...,) float32 otherwise.

    Notes
    -----
    Native lookup by binary search in the sorted flat voxel keys (two searches per
    neighbouring (i, j) column), multithreaded.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.shape[-1:] != (3,):
        raise VolumeError(f"points must be (..., 3), got {p.shape}")
    shape = p.shape[:-1]
    values = _field(volume, field)
    t = default_threads() if threads is None else int(threads)
    g = volume.grid
    try:
        out = native_core().focal_sample(volume.keys, values, g.dims, g.bounds_min, g.voxel_size,
                                     np.ascontiguousarray(p.reshape(-1, 3)), method, float(fill), t)
    except ValueError as exc:
        raise VolumeError(f"sample_volume: {exc}") from None
    return out.reshape(shape + values.shape[1:])


def _plane_frame(normal: np.ndarray, up: ArrayLike | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = np.asarray(normal, dtype=np.float64).reshape(3)
    nn = np.linalg.norm(n)
    if not (np.isfinite(nn) and nn > 0):
        raise VolumeError(f"plane normal must be a finite non-zero vector, got {n.tolist()}")
    n = n / nn
    if up is None:
        up_v = np.array([0.0, 1.0, 0.0]) if abs(n[1]) < _HORIZONTAL_PLANE_COS else np.array([0.0, 0.0, -1.0])
    else:
        up_v = np.asarray(up, dtype=np.float64).reshape(3)
    v = up_v - np.dot(up_v, n) * n
    vn = np.linalg.norm(v)
    if not vn > _PARALLEL_EPS:
        raise VolumeError("plane 'up' vector is parallel to the normal")
    v = v / vn
    u = np.cross(v, n)
    return u, v, n


def focal_surface_plane(
    volume: FocalVolume,
    point: ArrayLike,
    normal: ArrayLike,
    size_m: float,
    res: int,
    *,
    up: ArrayLike | None = None,
    field: str = "mean",
    method: str = "trilinear",
    fill: float = 0.0,
    threads: int | None = None,
) -> NDArray[np.float32]:
    """Image of a square focal surface: the volume sampled on a plane.

    Parameters
    ----------
    volume : FocalVolume
    point : (3,) array_like
        Centre of the square, world metres.
    normal : (3,) array_like
        Plane normal (the image looks along -normal, towards the plane's front).
    size_m : float
        Edge of the square, metres.
    res : int
        Pixels per edge.
    up : (3,) array_like, optional
        Direction of the image's top in the plane (default +Y, or -Z for a horizontal plane).
    field, method, fill, threads
        As in :func:`sample_volume`.

    Returns
    -------
    (res, res, 3) float32 for "mean" (row 0 at the top), (res, res) otherwise.

    Notes
    -----
    Pixel (r, c) samples ``point + ((c + 0.5) / res - 0.5) * size * u + (0.5 - (r + 0.5) / res)
    * size * v`` with v the in-plane up and u = v x n (image right). Where the plane meets
    real geometry the image is sharp; elsewhere it blurs (Unger et al. 2013, focal surfaces).
    """
    s = float(size_m)
    n_px = int(res)
    if not (math.isfinite(s) and s > 0):
        raise VolumeError(f"size_m must be finite and > 0, got {size_m!r}")
    if n_px < 1 or n_px > MAX_SURFACE_RES:
        raise VolumeError(f"res must be in [1, {MAX_SURFACE_RES}], got {res!r}")
    c = np.asarray(point, dtype=np.float64).reshape(3)
    u, v, _ = _plane_frame(np.asarray(normal), up)
    f = (np.arange(n_px, dtype=np.float64) + 0.5) / n_px - 0.5
    pts = (c[None, None, :] + (f[None, :, None] * s) * u[None, None, :]
           - (f[:, None, None] * s) * v[None, None, :])
    return sample_volume(volume, pts, field=field, method=method, fill=fill, threads=threads)
