"""The focal volume: every radiance sample traced through a sparse voxel grid.

Each radiance sample l = (x_l, w_l, L_l) (a panorama pixel: where it was captured, its
direction, its RGB radiance) is a ray. The focal volume stores, per voxel, the statistics of
the samples whose rays pass through it: the mean radiance (a synthetic aperture as large as
the capture region: a surface placed in it is sharp where it meets real geometry), the
variance of luminance, and the variance of log luminance, the photo-consistency measure that
is low where a real Lambertian surface is.

Notes
-----
Traversal model (exact, shared by the C++ kernel and :func:`reference_visits`): in grid units
g = (origin - bounds_min) / h, e = direction / h, the crossing parameter of plane k of axis a is
t_a(k) = (k - g_a) / e_a (computed as (k - g_a) * (1 / e_a)); voxels are half-open,
[i, i + 1) per axis; a ray contributes once to every voxel it occupies over an interval of
positive length with t >= 0. Ties: a ray through an edge or corner steps all tied axes at
once (voxels touched in a single point are not counted); a ray lying in the plane x = k and
parallel to it belongs to voxel k. Rays with a non-finite origin, direction or radiance are
skipped and counted (``stats["rays_invalid"]``).

The native kernel (``usdibl._native.focal_accumulate``) is multithreaded with per-thread
private accumulators merged at the end (no atomics), in 8^3-voxel bricks allocated on first
touch; one 64-byte cell (one cache line) holds all accumulators of a voxel. Memory follows the
touched bricks (32 KiB each, per thread), not the bounding box. Results are sparse: voxels no
ray reaches are absent. All sums are float64. The variance is that of Rec.709 luminance
Y = 0.2126 R + 0.7152 G + 0.0722 B (not per channel: nine float64 moments and a count do not
fit one cache line); variances are population variances (divided by n).

Thread count changes the order of floating-point additions (each thread sums its rays, then
the partial sums are added), so sums can differ in the last bits between thread counts;
counts, voxel sets and statistics of exactly representable inputs are identical.

References
----------
Amanatides, J., Woo, A. (1987). A fast voxel traversal algorithm for ray tracing.
Eurographics '87, 3-10.

Unger, J., Kronander, J., Larsson, P., Gustavson, S., Löw, J., Ynnerman, A. (2013). Spatially
varying image based lighting using HDR-video. Computers & Graphics 37(7), 923-934.
"""
from __future__ import annotations

import json
import logging
import math
import os
import tempfile
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import VolumeError

__all__ = [
    "GridSpec",
    "FocalVolume",
    "LUMINANCE_WEIGHTS",
    "voxel_size_from_footprint",
    "bounds_from_rays",
    "build_focal_volume",
    "slab_ranges",
    "concatenate_focal_slabs",
    "estimate_focal_memory",
    "sample_volume",
    "focal_surface_plane",
    "reference_visits",
    "reference_counts",
    "write_focal_volume_vdb",
    "read_focal_volume_vdb",
    "FOCAL_VDB_GRIDS",
    "FocalPartial",
    "PARTIAL_COUNTERS",
    "build_focal_partial",
    "merge_focal_partials",
]

log = logging.getLogger(__name__)

#: Rec.709 / sRGB luminance weights (R, G, B).
LUMINANCE_WEIGHTS = (0.2126, 0.7152, 0.0722)

#: Grids of a focal-volume .vdb: (grid name, VDB value type, meaning).
FOCAL_VDB_GRIDS = (
    ("radiance", "vec3s", "mean RGB radiance of the samples crossing the voxel, nits"),
    ("count", "float", "number of samples crossing the voxel"),
    ("variance", "float", "population variance of Rec.709 luminance, nits^2"),
    ("log_luminance_variance", "float", "population variance of ln(max(Y, log_floor))"),
)


def _native():
    from .. import _native

    return _native


def _default_threads() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def _available_memory() -> int:
    """Bytes the kernel may use by default: 80% of MemAvailable (Linux), else 4 GiB."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(0.8 * int(line.split()[1]) * 1024)
    except OSError:
        pass
    return 4 << 30


# ---------------------------------------------------------------------------------------------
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
        if len(dims) != 3 or any(d < 1 or d > (1 << 20) for d in dims):
            raise VolumeError(f"grid dims must be 3 integers in [1, 2^20], got {self.dims!r}")
        if not (1e-15 <= h <= 1e15):
            raise VolumeError(f"grid voxel_size must be in [1e-15, 1e15] (metres), got {self.voxel_size!r}")
        bricks = math.prod((d + 7) // 8 for d in dims)
        if bricks > (1 << 24):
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
        dims = np.maximum(1, np.ceil(ext - 1e-9 * np.maximum(1.0, ext))).astype(np.int64)
        if np.any(dims > (1 << 20)):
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


def _rays(origins: ArrayLike, dirs: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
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
    o, d = _rays(origins, dirs)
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


# ---------------------------------------------------------------------------------------------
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
        Population variance of Rec.709 luminance, nits^2.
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
    o, d = _rays(origins, dirs)
    t = _default_threads() if threads is None else int(threads)
    return dict(_native().focal_memory_estimate(o, d, grid.bounds_min, grid.voxel_size, grid.dims, t, bool(exact)))


def build_focal_volume(
    origins: ArrayLike,
    dirs: ArrayLike,
    radiance: ArrayLike,
    grid: GridSpec,
    *,
    threads: int | None = None,
    log_floor: float = 1e-8,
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
    Amanatides & Woo (1987); Unger et al. (2013), section 4 (focal volume).
    """
    out, floor = _accumulate(origins, dirs, radiance, grid, threads, log_floor, max_bytes)
    stats = dict(out["stats"])
    stats["log_floor"] = floor
    if stats.get("anomalies"):
        log.warning("focal volume: %d traversal steps left the grid (a kernel bug; skipped)", stats["anomalies"])
    log.debug("focal volume %s: %d rays (%d invalid, %d missed), %d voxel updates in %.3f s, %d voxels",
              grid.dims, stats["rays"], stats["rays_invalid"], stats["rays_missed"], stats["voxel_updates"],
              stats["seconds_trace"], stats["voxels"])
    return _finalize(grid, out, stats)


def _accumulate(origins: ArrayLike, dirs: ArrayLike, radiance: ArrayLike, grid: GridSpec, threads: int | None,
                log_floor: float, max_bytes: int | None,
                x_range: tuple[int, int] | None = None) -> tuple[dict[str, Any], float]:
    """Validate the inputs and run the native kernel: its raw float64 sums and the log floor."""
    if not isinstance(grid, GridSpec):
        raise VolumeError(f"grid must be a GridSpec, got {type(grid).__name__}")
    o, d = _rays(origins, dirs)
    r = _validate_radiance(radiance, o.shape[0])
    floor = float(log_floor)
    if not (math.isfinite(floor) and floor > 0):
        raise VolumeError(f"log_floor must be finite and > 0, got {log_floor!r}")
    t = _default_threads() if threads is None else int(threads)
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
    native = _native()
    try:
        out = native.focal_accumulate(o, d, r, grid.bounds_min, grid.voxel_size, grid.dims, t, floor, limit, xr)
    except native.FocalMemoryError as exc:
        raise VolumeError(str(exc)) from None
    except ValueError as exc:
        raise VolumeError(f"focal volume: {exc}") from None
    return out, floor


def _finalize(grid: GridSpec, out: dict[str, Any], stats: Mapping[str, Any]) -> FocalVolume:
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


# ---------------------------------------------------------------------------------------------
# Partial volumes: the raw sums of a subset of the rays, merged exactly (distributed reduction)

#: Ray counters of a partial volume's ``stats`` that add up when partials are merged.
PARTIAL_COUNTERS = ("rays", "rays_traced", "rays_invalid", "rays_missed", "voxel_updates", "anomalies")


@dataclass(frozen=True, eq=False)
class FocalPartial:
    """The raw float64 accumulators of a focal volume over some of the rays: mergeable.

    Build one per batch of radiance samples (anywhere: a worker process, another machine) with
    :func:`build_focal_partial`, combine them with :func:`merge_focal_partials`, and turn the
    result into a :class:`FocalVolume` with :meth:`volume`. Counts merge exactly; the sums merge
    in float64 (equal to one pass over all the rays up to the order of the additions, i.e. to
    float64 rounding; exactly when the inputs are exactly representable, as for the kernel's own
    per-thread merge). The luminance M2 merges with the pairwise-update formula of Chan et al.

    Attributes
    ----------
    grid : GridSpec
    ijk : (M, 3) int32
        Voxel indices, sorted by (i, j, k) (the sparse blocks: only touched voxels).
    count : (M,) uint64
    sum_rgb : (M, 3) float64
        Sum of the RGB radiance of the rays crossing the voxel.
    lum_m2 : (M,) float64
        Sum of squared deviations of Rec.709 luminance from the voxel's mean (over these rays).
    log_sum, log_sumsq : (M,) float64
        Sums of ln(max(Y, log_floor)) and of its square.
    stats : dict
        ``log_floor``, ``partials`` (how many batches were merged) and the ray counters of
        :data:`PARTIAL_COUNTERS`, summed.

    References
    ----------
    Chan, T. F., Golub, G. H., LeVeque, R. J. (1979). Updating formulae and a pairwise algorithm
    for computing sample variances. Stanford CS report STAN-CS-79-773.
    """

    grid: GridSpec
    ijk: NDArray[np.int32]
    count: NDArray[np.uint64]
    sum_rgb: NDArray[np.float64]
    lum_m2: NDArray[np.float64]
    log_sum: NDArray[np.float64]
    log_sumsq: NDArray[np.float64]
    stats: Mapping[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.ijk.shape[0])

    @property
    def log_floor(self) -> float:
        return float(self.stats.get("log_floor", 1e-8))

    def volume(self) -> FocalVolume:
        """The focal volume of these sums (the same float32 derivation as :func:`build_focal_volume`)."""
        out = {"ijk": self.ijk, "count": self.count, "sum_rgb": self.sum_rgb.copy(), "lum_m2": self.lum_m2.copy(),
               "log_sum": self.log_sum.copy(), "log_sumsq": self.log_sumsq.copy()}
        return _finalize(self.grid, out, {**self.stats, "voxels": len(self)})


def build_focal_partial(
    origins: ArrayLike,
    dirs: ArrayLike,
    radiance: ArrayLike,
    grid: GridSpec,
    *,
    threads: int | None = None,
    log_floor: float = 1e-8,
    max_bytes: int | None = None,
    x_range: tuple[int, int] | None = None,
) -> FocalPartial:
    """Trace a batch of radiance samples and keep the raw float64 sums (see :class:`FocalPartial`).

    Parameters are those of :func:`build_focal_volume`; ``build_focal_partial(...).volume()``
    equals ``build_focal_volume(...)`` for the same rays. ``x_range = (i0, i1)`` keeps only the
    slab of voxels with i0 <= i < i1 (see :func:`concatenate_focal_slabs`): every ray is still
    traversed through the whole grid, so the slab's sums are bit for bit those of a whole-grid
    run with the same threads.
    """
    out, floor = _accumulate(origins, dirs, radiance, grid, threads, log_floor, max_bytes, x_range)
    st = out["stats"]
    stats: dict[str, Any] = {k: int(st.get(k, 0)) for k in PARTIAL_COUNTERS}
    stats.update(log_floor=floor, partials=1)
    if x_range is not None:
        stats["x_range"] = [int(x_range[0]), int(x_range[1])]
    if stats["anomalies"]:
        log.warning("focal volume: %d traversal steps left the grid (a kernel bug; skipped)", stats["anomalies"])
    return FocalPartial(grid, np.ascontiguousarray(out["ijk"], dtype=np.int32), out["count"], out["sum_rgb"],
                        out["lum_m2"], out["log_sum"], out["log_sumsq"], stats)


def slab_ranges(grid: GridSpec, slab_voxels: int) -> list[tuple[int, int]]:
    """Split the grid's x axis into slabs ``(i0, i1)`` of ``slab_voxels`` columns (the last shorter).

    ``slab_voxels`` is rounded up to whole 8-voxel bricks so that no brick straddles two slabs.
    """
    if int(slab_voxels) < 1:
        raise VolumeError(f"slab width must be >= 1 voxel, got {slab_voxels!r}")
    w = -(-int(slab_voxels) // 8) * 8
    nx = int(grid.dims[0])
    return [(i, min(i + w, nx)) for i in range(0, nx, w)]


def concatenate_focal_slabs(parts: Sequence[FocalPartial]) -> FocalPartial:
    """Join the slabs of one spatially partitioned build (:func:`slab_ranges`) into one partial.

    The slabs hold disjoint voxels, so nothing is added: the arrays are concatenated in x order
    (already the lexicographic (i, j, k) order). Every slab traced the same rays, so the ray
    counters are those of one slab (checked equal); voxel updates add.

    Raises
    ------
    VolumeError
        No parts, different grids or log floors, slabs that overlap, leave a gap, or saw
        different rays.
    """
    parts = sorted(parts, key=lambda p: tuple(p.stats.get("x_range", (0, 0))))
    if not parts:
        raise VolumeError("concatenate_focal_slabs: no slabs")
    grid, floor = parts[0].grid, parts[0].log_floor
    edge = 0
    for p in parts:
        if p.grid != grid or p.log_floor != floor:
            raise VolumeError("concatenate_focal_slabs: slabs of different grids or log floors")
        xr = p.stats.get("x_range")
        if xr is None or int(xr[0]) != edge:
            raise VolumeError(f"concatenate_focal_slabs: slab {xr} does not start at x = {edge} (overlap or gap)")
        edge = int(xr[1])
        for k in ("rays", "rays_traced", "rays_invalid", "rays_missed"):
            if int(p.stats.get(k, 0)) != int(parts[0].stats.get(k, 0)):
                raise VolumeError(f"concatenate_focal_slabs: slabs traced different rays ({k} "
                                  f"{p.stats.get(k)} vs {parts[0].stats.get(k)})")
    if edge != grid.dims[0]:
        raise VolumeError(f"concatenate_focal_slabs: slabs end at x = {edge}, the grid at {grid.dims[0]}")
    stats: dict[str, Any] = {k: int(parts[0].stats.get(k, 0)) for k in PARTIAL_COUNTERS}
    stats["voxel_updates"] = int(sum(int(p.stats.get("voxel_updates", 0)) for p in parts))
    stats["anomalies"] = int(sum(int(p.stats.get("anomalies", 0)) for p in parts))
    stats.update(log_floor=floor, partials=max(int(p.stats.get("partials", 1)) for p in parts), slabs=len(parts))

    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(p, name) for p in parts])

    return FocalPartial(grid, cat("ijk"), cat("count"), cat("sum_rgb"), cat("lum_m2"), cat("log_sum"),
                        cat("log_sumsq"), stats)


def _union_keys(keys: np.ndarray, voxel_count: int) -> tuple[np.ndarray, np.ndarray]:
    """``np.unique(keys, return_inverse=True)`` of flat voxel keys in ``[0, voxel_count)``.

    A presence mask over the grid and a rank lookup (O(N + V), no sort) when the grid is no
    more than 8x the keys; the sort otherwise (a sparse grid). Same result either way.
    """
    if keys.size and voxel_count <= 8 * keys.size and voxel_count <= 2**31:
        present = np.zeros(voxel_count, dtype=bool)
        present[keys] = True
        uk = np.flatnonzero(present)
        rank = np.cumsum(present, dtype=np.int64) - 1
        return uk.astype(keys.dtype, copy=False), rank[keys]
    return np.unique(keys, return_inverse=True)


def merge_focal_partials(parts: Sequence[FocalPartial]) -> FocalPartial:
    """Merge partial volumes of one grid into one (deterministic: the parts' order is kept).

    Voxels are matched by their flat keys; per voxel, counts add exactly, the RGB and log sums
    add in float64 in the order of ``parts``, and the luminance M2 combines as
    ``sum_i M2_i + sum_i n_i (mean_i - mean)^2`` (Chan et al. 1979).

    Raises
    ------
    VolumeError
        No parts, or parts of different grids or log floors.
    """
    parts = list(parts)
    if not parts:
        raise VolumeError("merge_focal_partials: no partial volumes to merge")
    grid, floor = parts[0].grid, parts[0].log_floor
    for p in parts[1:]:
        if p.grid != grid:
            raise VolumeError(f"merge_focal_partials: grids differ ({p.grid.as_dict()} vs {grid.as_dict()})")
        if p.log_floor != floor:
            raise VolumeError(f"merge_focal_partials: log floors differ ({p.log_floor} vs {floor})")
    stats: dict[str, Any] = {k: int(sum(int(p.stats.get(k, 0)) for p in parts)) for k in PARTIAL_COUNTERS}
    stats.update(log_floor=floor, partials=int(sum(int(p.stats.get("partials", 1)) for p in parts)))
    ranges = {tuple(p.stats["x_range"]) if "x_range" in p.stats else None for p in parts}
    if len(ranges) > 1:
        raise VolumeError(f"merge_focal_partials: parts of different slabs {sorted(map(str, ranges))}")
    if None not in ranges:
        stats["x_range"] = list(ranges.pop())
    if len(parts) == 1:
        return FocalPartial(grid, parts[0].ijk, parts[0].count, parts[0].sum_rgb, parts[0].lum_m2,
                            parts[0].log_sum, parts[0].log_sumsq, stats)
    keys = np.concatenate([grid.flat_keys(p.ijk) for p in parts])
    uk, inv = _union_keys(keys, grid.voxel_count)
    m = uk.shape[0]

    def add(values: np.ndarray) -> np.ndarray:
        # bincount adds sequentially in input order: deterministic, float64
        return np.bincount(inv, weights=values, minlength=m)

    cnt_parts = np.concatenate([p.count for p in parts])
    if int(cnt_parts.sum(dtype=np.uint64)) < 2**53:  # float64 bincount is exact below 2^53
        count = np.bincount(inv, weights=cnt_parts.astype(np.float64), minlength=m).astype(np.uint64)
    else:  # pragma: no cover - 9e15 ray crossings
        count = np.zeros(m, np.uint64)
        np.add.at(count, inv, cnt_parts)
    rgb_parts = np.concatenate([p.sum_rgb for p in parts])
    sum_rgb = np.stack([add(rgb_parts[:, c]) for c in range(3)], axis=1)
    # luminance of each part's sum, with the kernel's weights and order of operations
    wr, wg, wb = LUMINANCE_WEIGHTS
    y_parts = wr * rgb_parts[:, 0] + wg * rgb_parts[:, 1] + wb * rgb_parts[:, 2]
    n_parts = cnt_parts.astype(np.float64)
    n = count.astype(np.float64)
    mean = add(y_parts) / n
    dev = y_parts / n_parts - mean[inv]
    lum_m2 = add(np.concatenate([p.lum_m2 for p in parts])) + add(n_parts * dev * dev)
    log_sum = add(np.concatenate([p.log_sum for p in parts]))
    log_sumsq = add(np.concatenate([p.log_sumsq for p in parts]))
    _, ny, nz = grid.dims
    ijk = np.stack([uk // (ny * nz), (uk // nz) % ny, uk % nz], axis=1).astype(np.int32)
    return FocalPartial(grid, ijk, count, sum_rgb, lum_m2, log_sum, log_sumsq, stats)


# ---------------------------------------------------------------------------------------------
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
    t = _default_threads() if threads is None else int(threads)
    g = volume.grid
    try:
        out = _native().focal_sample(volume.keys, values, g.dims, g.bounds_min, g.voxel_size,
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
        up_v = np.array([0.0, 1.0, 0.0]) if abs(n[1]) < 0.9 else np.array([0.0, 0.0, -1.0])
    else:
        up_v = np.asarray(up, dtype=np.float64).reshape(3)
    v = up_v - np.dot(up_v, n) * n
    vn = np.linalg.norm(v)
    if not vn > 1e-12:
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
    if n_px < 1 or n_px > 16384:
        raise VolumeError(f"res must be in [1, 16384], got {res!r}")
    c = np.asarray(point, dtype=np.float64).reshape(3)
    u, v, _ = _plane_frame(np.asarray(normal), up)
    f = (np.arange(n_px, dtype=np.float64) + 0.5) / n_px - 0.5
    pts = (c[None, None, :] + (f[None, :, None] * s) * u[None, None, :]
           - (f[:, None, None] * s) * v[None, None, :])
    return sample_volume(volume, pts, field=field, method=method, fill=fill, threads=threads)


# ---------------------------------------------------------------------------------------------
def reference_visits(
    origins: ArrayLike, dirs: ArrayLike, grid: GridSpec, *, batch_elements: int = 4_000_000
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
    o, d = _rays(origins, dirs)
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


# ---------------------------------------------------------------------------------------------
def write_focal_volume_vdb(
    volume: FocalVolume,
    path: str | os.PathLike,
    *,
    parameters: Mapping[str, Any] | None = None,
    compression: str = "blosc",
) -> Path:
    """Write the focal volume as an OpenVDB file, atomically (temp name + os.replace).

    Grids (fog volumes, one shared transform: uniform scale voxel_size, translation
    bounds_min + voxel_size / 2, so VDB index (i, j, k) is the voxel's centre):

    - ``radiance``: vec3s mean RGB radiance, nits (vector type "invariant": a colour, not a
      direction that transforms with the grid);
    - ``count``: float samples per voxel (exact up to 2^24);
    - ``variance``: float population variance of Rec.709 luminance, nits^2 (luminance, not
      per channel: the kernel keeps luminance moments);
    - ``log_luminance_variance``: float variance of ln(max(Y, log_floor)).

    File metadata: ``units`` "nits", ``sample_count``, ``voxel_size``, ``bounds_min``,
    ``bounds_max``, ``dims`` (JSON), ``parameters`` (JSON), ``stats`` (JSON), ``creator``.

    Parameters
    ----------
    volume : FocalVolume
    path : path-like
        Target .vdb; its folder is created.
    parameters : mapping, optional
        How the volume was made (stored as JSON in the file metadata).
    compression : {"blosc", "zip", "none"}
        Blosc by default: OpenVDB honours only the active-mask part of ZIP for fog volumes.

    Returns
    -------
    Path
    """
    from .. import __version__

    path = Path(path)
    params = dict(parameters or {})
    g = volume.grid
    h = g.voxel_size
    translation = tuple(b + 0.5 * h for b in g.bounds_min)
    ijk = np.ascontiguousarray(volume.ijk, dtype=np.int32)
    floor = float(volume.stats.get("log_floor", 1e-8))
    names = [name for name, _, _ in FOCAL_VDB_GRIDS]
    values = [
        np.ascontiguousarray(volume.mean, dtype=np.float32),
        np.ascontiguousarray(volume.count, dtype=np.float32),
        np.ascontiguousarray(volume.luminance_variance, dtype=np.float32),
        np.ascontiguousarray(volume.log_luminance_variance, dtype=np.float32),
    ]
    grid_meta = [
        {"units": "nits", "quantity": FOCAL_VDB_GRIDS[0][2], "vector_type": "invariant"},
        {"units": "samples", "quantity": FOCAL_VDB_GRIDS[1][2]},
        {"units": "nits^2", "quantity": FOCAL_VDB_GRIDS[2][2]},
        {"units": "ln(nits)^2", "quantity": FOCAL_VDB_GRIDS[3][2], "log_floor": floor},
    ]
    # no timings: a rerun on the same inputs writes the same metadata
    stats = {k: v for k, v in volume.stats.items()
             if isinstance(v, (bool, int, float, str)) and not k.startswith("seconds")}
    file_meta = {
        "units": "nits",
        "creator": f"usdibl {__version__}",
        "sample_count": int(volume.stats.get("rays_traced", 0)),
        "voxel_size": float(h),
        "bounds_min": json.dumps(list(g.bounds_min)),
        "bounds_max": json.dumps(list(g.bounds_max)),
        "dims": json.dumps(list(g.dims)),
        "parameters": json.dumps(params, sort_keys=True, default=str),
        "stats": json.dumps(stats, sort_keys=True),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".vdb.tmp", dir=path.parent)
    os.close(fd)
    try:
        _native().write_grids(tmp, names, [ijk] * len(names), values, grid_meta, float(h), translation,
                              "fog volume", file_meta, compression)
        umask = os.umask(0o022)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the file ordinary permissions
        os.replace(tmp, path)
    except BaseException as exc:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(exc, (ValueError, RuntimeError)):
            raise VolumeError(f"{path}: could not write the focal volume ({exc})") from None
        raise
    log.info("wrote %s: %d voxels, voxel size %g m", path, len(volume), h)
    return path


def read_focal_volume_vdb(path: str | os.PathLike) -> FocalVolume:
    """Read a focal volume written by :func:`write_focal_volume_vdb`.

    Raises
    ------
    VolumeError
        Unreadable file, a missing grid, or grids whose voxels disagree.
    """
    path = Path(path)
    if not path.is_file():
        raise VolumeError(f"{path}: no such focal-volume file")
    try:
        data = _native().read_grids(str(path))
    except (RuntimeError, ValueError) as exc:
        raise VolumeError(f"{path}: {exc}") from None
    meta = data["metadata"]
    try:
        grid = GridSpec(tuple(json.loads(meta["bounds_min"])), float(meta["voxel_size"]),
                        tuple(json.loads(meta["dims"])))
        stats = dict(json.loads(meta.get("stats", "{}")))
    except (KeyError, ValueError, TypeError) as exc:
        raise VolumeError(f"{path}: not a usdibl focal volume (metadata: {exc})") from None
    grids = {gr["name"]: gr for gr in data["grids"]}
    missing = [name for name, _, _ in FOCAL_VDB_GRIDS if name not in grids]
    if missing:
        raise VolumeError(f"{path}: missing grid(s) {', '.join(missing)}")
    ref = grids["count"]
    keys = grid.flat_keys(ref["coords"])
    order = np.argsort(keys, kind="stable")
    keys = keys[order]
    ijk = np.ascontiguousarray(ref["coords"][order], dtype=np.int32)

    def aligned(name: str) -> np.ndarray:
        gr = grids[name]
        k = grid.flat_keys(gr["coords"])
        o = np.argsort(k, kind="stable")
        if k.shape != keys.shape or not np.array_equal(k[o], keys):
            raise VolumeError(f"{path}: grid {name!r} does not cover the same voxels as 'count'")
        return np.ascontiguousarray(gr["values"][o], dtype=np.float32)

    count = np.rint(aligned("count")).astype(np.uint64)
    mean = aligned("radiance")
    if mean.ndim != 2 or mean.shape[1] != 3:
        raise VolumeError(f"{path}: grid 'radiance' is not vec3s")
    return FocalVolume(grid, ijk, count, mean, aligned("variance"), aligned("log_luminance_variance"), stats)
