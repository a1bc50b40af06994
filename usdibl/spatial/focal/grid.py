"""Grid planning: the voxel grid of a focal volume, its voxel size and bounds.

:class:`GridSpec` is the axis-aligned grid the kernel traces rays through;
:func:`voxel_size_from_footprint` matches a voxel to the panorama's angular resolution at a
distance, and :func:`bounds_from_rays` finds where the rays go (or checks given bounds).

References
----------
Unger, J., Kronander, J., Larsson, P., Gustavson, S., Ynnerman, A. (2013). Temporally and
spatially varying image based lighting using HDR-video. EUSIPCO 2013, section 5.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ...errors import VolumeError

__all__ = ["GridSpec", "voxel_size_from_footprint", "bounds_from_rays", "as_rays", "BRICK_EDGE", "MAX_AXIS_VOXELS",
           "MAX_BRICKS"]

#: Edge of the native kernel's sparse bricks, voxels: 8^3 voxels of one 64-byte cell each are
#: 32 KiB, allocated on first touch (src/native/focal.cpp); slabs are whole bricks wide.
BRICK_EDGE = 8
#: Most voxels per grid axis: the kernel's own limit (src/native/focal.cpp refuses more), checked
#: here first so the message names the grid.
MAX_AXIS_VOXELS = 1 << 20
#: Most 8^3 bricks in one grid (2048^3 voxels): the size of the kernel's brick table (kMaxBricks).
MAX_BRICKS = 1 << 24
#: Smallest and largest voxel edge accepted, metres: far beyond any capture (a femtometre to a
#: petametre), only there to keep the grid arithmetic finite and exact enough.
MIN_VOXEL_SIZE = 1e-15
MAX_VOXEL_SIZE = 1e15
#: Relative slack when rounding an extent up to whole voxels: an extent that is a whole number
#: of voxels up to float64 rounding (1e-9 of it) does not get an extra, empty voxel layer.
_DIMS_ROUNDING = 1e-9


@dataclass(frozen=True)
class GridSpec:
    """An axis-aligned voxel grid: minimum corner, voxel edge (metres) and voxel counts.

    Voxel (i, j, k) spans ``bounds_min + [i, i + 1) * voxel_size`` (and so on per axis); its
    centre is ``bounds_min + (i + 0.5) * voxel_size``.

    Parameters
    ----------
    bounds_min : sequence of 3 floats
        World position of the grid's minimum corner.
    voxel_size : float
        Voxel edge length h > 0.
    dims : sequence of 3 ints
        Voxels per axis, each in [1, 2^20]; at most 2^24 bricks of 8^3 (2048^3 voxels).
    """

    bounds_min: tuple[float, float, float]
    voxel_size: float
    dims: tuple[int, int, int]

    def __post_init__(self) -> None:
        bmin = tuple(float(x) for x in np.asarray(self.bounds_min, dtype=np.float64).reshape(-1))
        dims = tuple(int(x) for x in np.asarray(self.dims).reshape(-1))
        h = float(self.voxel_size)
        if len(bmin) != 3 or not all(math.isfinite(x) for x in bmin):
            raise VolumeError(f"grid bounds_min must be 3 finite numbers, got {self.bounds_min!r}")
        if len(dims) != 3 or any(d < 1 or d > MAX_AXIS_VOXELS for d in dims):
            raise VolumeError(f"grid dims must be 3 integers in [1, 2^20], got {self.dims!r}")
        if not (MIN_VOXEL_SIZE <= h <= MAX_VOXEL_SIZE):
            raise VolumeError(f"grid voxel_size must be in [1e-15, 1e15] (metres), got {self.voxel_size!r}")
        bricks = math.prod(-(-d // BRICK_EDGE) for d in dims)
        if bricks > MAX_BRICKS:
            raise VolumeError(f"grid {dims[0]}x{dims[1]}x{dims[2]} is too large: more than 2^24 bricks of 8^3 "
                              f"voxels (2048^3 voxels); use a larger voxel size or smaller bounds")
        object.__setattr__(self, "bounds_min", bmin)
        object.__setattr__(self, "dims", dims)
        object.__setattr__(self, "voxel_size", h)

    @classmethod
    def from_bounds(cls, bmin: ArrayLike, bmax: ArrayLike, voxel_size: float) -> "GridSpec":
        """The grid of voxel_size covering [bmin, bmax] (dims rounded up, at least 1 per axis).

        The grid keeps ``bmin`` as its minimum corner; its maximum corner
        ``bmin + dims * voxel_size`` is at or beyond ``bmax``.
        """
        lo = np.asarray(bmin, dtype=np.float64).reshape(3)
        hi = np.asarray(bmax, dtype=np.float64).reshape(3)
        h = float(voxel_size)
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise VolumeError(f"grid bounds must be finite, got {lo.tolist()} .. {hi.tolist()}")
        if np.any(hi < lo):
            raise VolumeError(f"grid bounds are inverted: {lo.tolist()} .. {hi.tolist()}")
        if not (math.isfinite(h) and h > 0):
            raise VolumeError(f"voxel_size must be finite and > 0, got {voxel_size!r}")
        ext = (hi - lo) / h
        dims = np.maximum(1, np.ceil(ext - _DIMS_ROUNDING * np.maximum(1.0, ext))).astype(np.int64)
        if np.any(dims > MAX_AXIS_VOXELS):
            raise VolumeError(f"grid of voxel size {h} over {lo.tolist()} .. {hi.tolist()} needs "
                              f"{dims.tolist()} voxels: more than 2^20 per axis")
        return cls(tuple(lo), h, tuple(int(d) for d in dims))

    @property
    def bounds_max(self) -> tuple[float, float, float]:
        """Maximum corner, ``bounds_min + dims * voxel_size``."""
        return tuple(b + d * self.voxel_size for b, d in zip(self.bounds_min, self.dims))

    @property
    def voxel_count(self) -> int:
        """nx * ny * nz (the dense size; a focal volume stores only the touched voxels)."""
        return math.prod(self.dims)

    def centres(self, ijk: ArrayLike) -> NDArray[np.float64]:
        """World centres (..., 3) of voxel indices (..., 3)."""
        return np.asarray(self.bounds_min) + (np.asarray(ijk, dtype=np.float64) + 0.5) * self.voxel_size

    def flat_keys(self, ijk: ArrayLike) -> NDArray[np.int64]:
        """Flat voxel keys (i * ny + j) * nz + k (ascending in lexicographic (i, j, k) order)."""
        a = np.asarray(ijk, dtype=np.int64).reshape(-1, 3)
        _, ny, nz = self.dims
        return (a[:, 0] * ny + a[:, 1]) * nz + a[:, 2]

    def as_dict(self) -> dict[str, Any]:
        return {"bounds_min": list(self.bounds_min), "bounds_max": list(self.bounds_max),
                "voxel_size": self.voxel_size, "dims": list(self.dims)}


def voxel_size_from_footprint(panorama_width: int, distance: float) -> float:
    """Edge of the footprint of one lat-long pixel at a distance: 2 pi D / W.

    Parameters
    ----------
    panorama_width : int
        Width W of the lat-long panorama in pixels.
    distance : float
        Distance D from the capture point, metres.

    Returns
    -------
    float
        The voxel size that matches the angular resolution at D (6 mm at 2 m for W = 2048).

    Notes
    -----
    Depth resolution is worse than this by about D / baseline (method notes, section 5).
    """
    w = int(panorama_width)
    d = float(distance)
    if w < 1:
        raise VolumeError(f"panorama width must be >= 1, got {panorama_width!r}")
    if not (math.isfinite(d) and d > 0):
        raise VolumeError(f"distance must be finite and > 0, got {distance!r}")
    return 2.0 * math.pi * d / w


def as_rays(origins: ArrayLike, dirs: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Ray origins and directions (N, 3) as contiguous float arrays the kernel takes.

    Both float32 stay float32 (half the memory; the kernel widens per ray); anything else
    becomes float64.

    Raises
    ------
    VolumeError
        The two are not both (N, 3).
    """
    o = np.asarray(origins)
    d = np.asarray(dirs)
    if o.ndim != 2 or o.shape[1] != 3 or d.shape != o.shape:
        raise VolumeError(f"origins and dirs must both be (N, 3), got {o.shape} and {d.shape}")
    if not (np.issubdtype(o.dtype, np.floating) and np.issubdtype(d.dtype, np.floating)):
        o, d = o.astype(np.float64), d.astype(np.float64)
    if o.dtype == np.float32 and d.dtype == np.float32:
        return np.ascontiguousarray(o), np.ascontiguousarray(d)
    return np.ascontiguousarray(o, dtype=np.float64), np.ascontiguousarray(d, dtype=np.float64)


def bounds_from_rays(
    origins: ArrayLike,
    dirs: ArrayLike,
    *,
    max_distance: float | None = None,
    bounds: tuple[ArrayLike, ArrayLike] | None = None,
    padding: float = 0.0,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Axis-aligned bounds of where the rays go within ``max_distance`` (or the given bounds).

    Parameters
    ----------
    origins, dirs : (N, 3) array_like
        Ray origins and directions (normalised here; zero and non-finite rays are ignored).
    max_distance : float, optional
        How far along each ray, metres. Required unless ``bounds`` is given.
    bounds : (bmin, bmax), optional
        Explicit bounds: validated and returned as they are (plus ``padding``).
    padding : float
        Added on every side.

    Returns
    -------
    bmin, bmax : (3,) float64

    Notes
    -----
    The bounds of a segment are those of its two end points, so the result is the bounding box
    of every origin and every point ``origin + max_distance * unit(dir)``.
    """
    pad = float(padding)
    if not (math.isfinite(pad) and pad >= 0):
        raise VolumeError(f"padding must be finite and >= 0, got {padding!r}")
    if bounds is not None:
        lo = np.asarray(bounds[0], dtype=np.float64).reshape(3)
        hi = np.asarray(bounds[1], dtype=np.float64).reshape(3)
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))) or np.any(hi < lo):
            raise VolumeError(f"bounds must be finite with bmin <= bmax, got {lo.tolist()} .. {hi.tolist()}")
        return lo - pad, hi + pad
    if max_distance is None:
        raise VolumeError("bounds_from_rays needs max_distance or bounds")
    dist = float(max_distance)
    if not (math.isfinite(dist) and dist > 0):
        raise VolumeError(f"max_distance must be finite and > 0, got {max_distance!r}")
    o, d = as_rays(origins, dirs)
    o = o.astype(np.float64, copy=False)
    d = d.astype(np.float64, copy=False)
    norm = np.linalg.norm(d, axis=1)
    ok = np.isfinite(o).all(axis=1) & np.isfinite(d).all(axis=1) & (norm > 0)
    if not ok.any():
        raise VolumeError("bounds_from_rays: no valid ray (all are non-finite or zero)")
    o, d = o[ok], d[ok] / norm[ok, None]
    end = o + dist * d
    lo = np.minimum(o.min(axis=0), end.min(axis=0))
    hi = np.maximum(o.max(axis=0), end.max(axis=0))
    return lo - pad, hi + pad
