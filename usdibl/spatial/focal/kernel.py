"""The focal-volume kernel: validated inputs to the native tracer, its sums to a FocalVolume.

:func:`build_focal_volume` traces every radiance sample through a :class:`~.grid.GridSpec`
with the native kernel (``usdibl._native.focal_accumulate``) and turns its float64 sums into
per-voxel statistics (:class:`FocalVolume`); :func:`estimate_focal_memory` asks the kernel what
that will need. The traversal model and the sparse brick layout are described in
:mod:`usdibl.spatial.focal_volume`.

References
----------
Amanatides, J., Woo, A. (1987). A fast voxel traversal algorithm for ray tracing.
Eurographics '87, 3-10.

Unger, J., Kronander, J., Larsson, P., Gustavson, S., Ynnerman, A. (2013). Temporally and
spatially varying image based lighting using HDR-video. EUSIPCO 2013, section 5.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Mapping

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ...errors import VolumeError
from .grid import GridSpec, as_rays
from ...resources import available_memory_bytes, usable_cpus

__all__ = ["FocalVolume", "build_focal_volume", "estimate_focal_memory", "accumulate", "finalize",
           "default_threads", "native_core", "KERNEL_LUMINANCE_WEIGHTS", "DEFAULT_LOG_FLOOR"]

log = logging.getLogger(__name__)

#: The luminance weights (R, G, B) the native kernel's variance moments use: Rec.709, fixed in
#: src/native/focal.cpp (kWr, kWg, kWb). Whatever the working space, ``luminance_variance`` is
#: of this luminance; a merge of partial sums must use exactly these to match the kernel. For a
#: luminance decision of one's own, use ``usdibl.capture.colour.luminance_weights(space)``.
KERNEL_LUMINANCE_WEIGHTS = (0.2126, 0.7152, 0.0722)
#: Default luminance floor of the log-luminance statistics, nits: ln(max(Y, floor)) keeps black
#: pixels finite; far below any real radiance (a 16-bit half's smallest normal is 6e-5).
DEFAULT_LOG_FLOOR = 1e-8
#: Share of the available memory the kernel may use by default: leaves room for the process's
#: own arrays (the radiance samples, the output) beside the accumulators.
MEMORY_SHARE = 0.8
#: Memory the kernel may use where the available memory cannot be read (no /proc/meminfo), bytes.
FALLBACK_MEMORY_BYTES = 4 << 30


def native_core():
    """The compiled core (``usdibl._native``), imported when first needed."""
    from ... import _native

    return _native


def default_threads() -> int:
    """The CPUs this process may run on (its affinity mask), at least 1."""
    return usable_cpus()


def _available_memory() -> int:
    """Bytes the kernel may use by default: :data:`MEMORY_SHARE` of the available memory."""
    return int(MEMORY_SHARE * available_memory_bytes())


@dataclass(frozen=True, eq=False)
class FocalVolume:
    """A sparse focal volume: the voxels some ray reached, in lexicographic (i, j, k) order.

    Attributes
    ----------
    grid : GridSpec
    ijk : (M, 3) int32
        Voxel indices, sorted by (i, j, k).
    count : (M,) uint64
        Samples (rays) crossing the voxel, every one >= 1.
    mean : (M, 3) float32
        Mean RGB radiance of those samples, nits.
    luminance_variance : (M,) float32
        Population variance of the kernel's luminance (Rec.709 weights,
        :data:`KERNEL_LUMINANCE_WEIGHTS`), nits^2.
    log_luminance_variance : (M,) float32
        Population variance of ln(max(Y, log_floor)): the photo-consistency measure.
    stats : dict
        ``rays``, ``rays_traced`` (hit the grid), ``rays_invalid`` (skipped: NaN / Inf),
        ``rays_missed``, ``voxel_updates``, ``voxels``, ``threads``, ``bricks`` (distinct),
        ``bricks_allocated`` (over all threads), ``accumulator_bytes``, ``estimate_bytes``,
        ``seconds_*``, ``log_floor``.
    """

    grid: GridSpec
    ijk: NDArray[np.int32]
    count: NDArray[np.uint64]
    mean: NDArray[np.float32]
    luminance_variance: NDArray[np.float32]
    log_luminance_variance: NDArray[np.float32]
    stats: Mapping[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.ijk.shape[0])

    @cached_property
    def keys(self) -> NDArray[np.int64]:
        """Flat keys (i * ny + j) * nz + k, ascending (the lookup index of :func:`sample_volume`)."""
        return np.ascontiguousarray(self.grid.flat_keys(self.ijk))

    @property
    def sample_count(self) -> int:
        """Rays that reached the grid."""
        return int(self.stats.get("rays_traced", 0))

    def centres(self) -> NDArray[np.float64]:
        """World centres (M, 3) of the stored voxels."""
        return self.grid.centres(self.ijk)

    def index_of(self, ijk: ArrayLike) -> NDArray[np.int64]:
        """Row of each voxel (..., 3) in this volume, or -1 where it is absent."""
        q = np.asarray(ijk, dtype=np.int64)
        shape = q.shape[:-1]
        q = q.reshape(-1, 3)
        inside = np.all((q >= 0) & (q < np.asarray(self.grid.dims)), axis=1)
        keys = self.grid.flat_keys(np.where(inside[:, None], q, 0))
        pos = np.searchsorted(self.keys, keys)
        pos = np.minimum(pos, max(len(self) - 1, 0))
        found = inside & (len(self) > 0)
        if len(self):
            found &= self.keys[pos] == keys
        return np.where(found, pos, -1).reshape(shape)


def _validate_radiance(radiance: ArrayLike, n: int) -> np.ndarray:
    r = np.asarray(radiance)
    if r.shape != (n, 3):
        raise VolumeError(f"radiance must be (N, 3) with one row per ray, got {r.shape} for {n} rays")
    return np.ascontiguousarray(r, dtype=np.float32)


def estimate_focal_memory(origins: ArrayLike, dirs: ArrayLike, grid: GridSpec, *, threads: int | None = None,
                          exact: bool = True) -> dict[str, Any]:
    """Bytes :func:`build_focal_volume` is expected to need (touched bricks x threads + output).

    ``exact=False`` gives the cheap bound from the ray count and grid size; ``exact=True`` traces
    the rays at brick resolution (about an eighth of the work) and counts the touched bricks.
    """
    o, d = as_rays(origins, dirs)
    t = default_threads() if threads is None else int(threads)
    return dict(native_core().focal_memory_estimate(o, d, grid.bounds_min, grid.voxel_size, grid.dims, t, bool(exact)))


def build_focal_volume(
    origins: ArrayLike,
    dirs: ArrayLike,
    radiance: ArrayLike,
    grid: GridSpec,
    *,
    threads: int | None = None,
    log_floor: float = DEFAULT_LOG_FLOOR,
    max_bytes: int | None = None,
) -> FocalVolume:
    """Trace every radiance sample through the grid and keep per-voxel statistics.

    Parameters
    ----------
    origins : (N, 3) array_like
        Ray origins, world metres (float32 or float64; float32 stays float32 in memory and is
        widened to float64 per ray).
    dirs : (N, 3) array_like
        Ray directions (unit; only the direction matters for traversal).
    radiance : (N, 3) array_like
        RGB radiance of each sample, nits (converted to float32).
    grid : GridSpec
    threads : int, optional
        Worker threads (default: the CPUs this process may use).
    log_floor : float
        Luminance floor of the log-luminance statistics.
    max_bytes : int, optional
        Memory the kernel may use (default: 80% of the available memory). A grid whose
        estimated need is larger is refused before tracing.

    Returns
    -------
    FocalVolume

    Raises
    ------
    VolumeError
        Bad shapes, or the estimated memory does not fit (the message carries the estimate).

    Notes
    -----
    Exact 3D DDA (Amanatides & Woo 1987) from where each ray enters the grid (or its origin,
    if inside) to where it leaves; see the module notes for the traversal model and the
    sparse brick layout. The GIL is released while tracing.

    References
    ----------
    Amanatides & Woo (1987); Unger et al. (2013), section 5 (focal volume).
    """
    out, floor = accumulate(origins, dirs, radiance, grid, threads, log_floor, max_bytes)
    stats = dict(out["stats"])
    stats["log_floor"] = floor
    if stats.get("anomalies"):
        log.warning("focal volume: %d traversal steps left the grid (a kernel bug; skipped)", stats["anomalies"])
    log.debug("focal volume %s: %d rays (%d invalid, %d missed), %d voxel updates in %.3f s, %d voxels",
              grid.dims, stats["rays"], stats["rays_invalid"], stats["rays_missed"], stats["voxel_updates"],
              stats["seconds_trace"], stats["voxels"])
    return finalize(grid, out, stats)


def accumulate(origins: ArrayLike, dirs: ArrayLike, radiance: ArrayLike, grid: GridSpec, threads: int | None,
                log_floor: float, max_bytes: int | None,
                x_range: tuple[int, int] | None = None) -> tuple[dict[str, Any], float]:
    """Validate the inputs and run the native kernel: its raw float64 sums and the log floor."""
    if not isinstance(grid, GridSpec):
        raise VolumeError(f"grid must be a GridSpec, got {type(grid).__name__}")
    o, d = as_rays(origins, dirs)
    r = _validate_radiance(radiance, o.shape[0])
    floor = float(log_floor)
    if not (math.isfinite(floor) and floor > 0):
        raise VolumeError(f"log_floor must be finite and > 0, got {log_floor!r}")
    t = default_threads() if threads is None else int(threads)
    if t < 1:
        raise VolumeError(f"threads must be >= 1, got {threads!r}")
    limit = _available_memory() if max_bytes is None else int(max_bytes)
    if limit < 1:
        raise VolumeError(f"max_bytes must be >= 1, got {max_bytes!r}")
    if x_range is None:
        xr = (0, -1)
    else:
        xr = (int(x_range[0]), int(x_range[1]))
        if not 0 <= xr[0] < xr[1] <= grid.dims[0]:
            raise VolumeError(f"x_range must satisfy 0 <= i0 < i1 <= {grid.dims[0]}, got {x_range!r}")
    native = native_core()
    try:
        out = native.focal_accumulate(o, d, r, grid.bounds_min, grid.voxel_size, grid.dims, t, floor, limit, xr)
    except native.FocalMemoryError as exc:
        raise VolumeError(str(exc)) from None
    except ValueError as exc:
        raise VolumeError(f"focal volume: {exc}") from None
    return out, floor


def finalize(grid: GridSpec, out: dict[str, Any], stats: Mapping[str, Any]) -> FocalVolume:
    """The FocalVolume of raw sums (``ijk``, ``count``, ``sum_rgb``, ``lum_m2``, ``log_sum``,
    ``log_sumsq``); consumes the float64 arrays of ``out`` in place."""
    count = out["count"]
    m = count.shape[0]
    n = count.astype(np.float64)
    # float64 arithmetic, float32 results, no full-size float64 temporaries beyond one
    mean = np.divide(out.pop("sum_rgb"), n[:, None], out=np.empty((m, 3), np.float32), casting="unsafe")
    lum_var = np.divide(out.pop("lum_m2"), n, out=np.empty(m, np.float32), casting="unsafe")
    log_mean = out.pop("log_sum")
    log_mean /= n
    log_sq = out.pop("log_sumsq")
    log_sq /= n
    log_mean *= log_mean
    log_sq -= log_mean
    del log_mean
    np.maximum(log_sq, 0.0, out=log_sq)
    log_var = log_sq.astype(np.float32)
    del log_sq
    return FocalVolume(grid, out["ijk"], count, mean, lum_var, log_var, dict(stats))
