"""Typed face of ``usdibl._native``, the C++ core of usdibl (nanobind, OpenVDB 10).

Arrays cross the boundary without copies where the dtype and layout already match: pass
C-contiguous arrays of the stated dtype (the Python wrappers in usdibl convert for you).
C++ errors arrive as ``ValueError`` (bad arguments), ``RuntimeError`` (I/O) or
:class:`FocalMemoryError`; the GIL is released while kernels run.
"""
from __future__ import annotations

from typing import Any, Literal, Sequence

import numpy as np
from numpy.typing import NDArray

openvdb_version: str
"""ABI version string of the OpenVDB library the module was built against."""

# ---------------------------------------------------------------------------------------------
# OpenVDB I/O (module.cpp)

def write_grids(
    path: str,
    names: Sequence[str],
    coords: Sequence[NDArray[np.int32]],
    values: Sequence[NDArray[np.float32]],
    grid_metadata: Sequence[dict[str, bool | int | float | str]],
    voxel_size: float,
    translation: tuple[float, float, float],
    grid_class: Literal["fog volume", "level set", "staggered", "unknown"],
    file_metadata: dict[str, bool | int | float | str],
    compression: Literal["blosc", "zip", "none"],
) -> None:
    """Write sparse float / vec3s grids to exactly ``path`` (the caller renames into place).

    One grid per name: ``coords[g]`` (N, 3) int32 index-space voxels, ``values[g]`` (N,) float32
    (a FloatGrid) or (N, 3) float32 (a Vec3SGrid, vector type contravariant-relative unless the
    grid metadata sets ``"vector_type"``, e.g. ``"invariant"`` for colours). All grids share
    one linear transform: uniform ``voxel_size`` and ``translation``, the world position of
    the centre of voxel (0, 0, 0). Metadata values become bool / int64 / double / string
    metadata. OpenVDB honours only the active-mask part of "zip" for fog volumes; prefer
    "blosc".
    """

def read_grids(path: str) -> dict[str, Any]:
    """Read every float / vec3s grid of an OpenVDB file.

    Returns ``{"metadata": dict, "grids": [{"name", "type" ("float" | "vec3s"), "grid_class",
    "coords" (N, 3) int32, "values" (N,) or (N, 3) float32, "voxel_size" (3 floats),
    "translation" (3 floats, world position of index (0, 0, 0)), "metadata": dict}, ...]}``.
    Raises ``RuntimeError`` for an unreadable file or an unsupported grid type.
    """

# ---------------------------------------------------------------------------------------------
# Focal volume (focal.cpp)

class FocalMemoryError(MemoryError):
    """The focal volume would not fit ``max_bytes``; the message carries the estimate."""

FOCAL_BRICK_BYTES: int
"""Bytes of one 8^3 accumulator brick (512 cells of 64 bytes = 32768)."""
FOCAL_BRICK_EDGE: int
"""Voxels per brick edge (8)."""

def focal_accumulate(
    origins: NDArray[np.float64] | NDArray[np.float32],
    dirs: NDArray[np.float64] | NDArray[np.float32],
    radiance: NDArray[np.float32],
    bounds_min: tuple[float, float, float],
    voxel_size: float,
    dims: tuple[int, int, int],
    threads: int = 1,
    log_floor: float = 1e-08,
    max_bytes: int = 0,
    x_range: tuple[int, int] = (0, -1),
) -> dict[str, Any]:
    """Trace every ray through the grid by exact 3D DDA and accumulate per-voxel statistics.

    ``origins``, ``dirs``: (N, 3), both float64 or both float32, C-contiguous; ``radiance``
    (N, 3) float32 RGB. The grid is ``dims`` voxels of edge ``voxel_size`` from
    ``bounds_min``; dims in [1, 2^20] per axis and at most 2^24 bricks of 8^3.

    Traversal: from where the ray enters the grid (or its origin, if inside) to where it
    leaves, t >= 0; every voxel occupied over an interval of positive length counts once;
    voxels are half-open; tied plane crossings (edges, corners) step all tied axes at once;
    an axis with a zero (or reciprocal-overflowing) direction component is parallel.
    Rays with non-finite values or no usable direction are skipped and counted.

    ``max_bytes`` > 0 refuses, before tracing, a run whose estimated memory (touched bricks x
    32 KiB per thread, brick tables, output) exceeds it, and aborts one that runs over it:
    :class:`FocalMemoryError`.

    ``x_range = (i0, i1)`` keeps only the voxels with i0 <= i < i1 (i1 < 0: to the end): one
    slab of a spatially partitioned build. Rays are traversed through the whole grid either
    way, so a slab's voxels get exactly the updates, in the same order, as in a whole-grid
    run; ray counters are those of the whole traversal, ``voxel_updates`` those of the slab.

    Returns ``{"ijk": (M, 3) int32, "count": (M,) uint64, "sum_rgb": (M, 3) float64,
    "lum_m2": (M,) float64 (sum of squared deviations of Rec.709 luminance from its mean),
    "log_sum": (M,) float64, "log_sumsq": (M,) float64 (of ln(max(Y, log_floor))),
    "stats": dict}`` with voxels in lexicographic (i, j, k) order, only those some ray
    reached. ``stats``: rays, rays_traced, rays_invalid, rays_missed, voxel_updates, voxels,
    threads, bricks (distinct), bricks_allocated (over threads), brick_bytes,
    accumulator_bytes, output_bytes, estimate_bytes, estimate_exact, anomalies (always 0),
    seconds_estimate, seconds_trace, seconds_merge, seconds_emit.
    """

def focal_memory_estimate(
    origins: NDArray[np.float64] | NDArray[np.float32],
    dirs: NDArray[np.float64] | NDArray[np.float32],
    bounds_min: tuple[float, float, float],
    voxel_size: float,
    dims: tuple[int, int, int],
    threads: int = 1,
    exact: bool = True,
) -> dict[str, Any]:
    """Memory :func:`focal_accumulate` would need.

    Returns ``{"bound_bytes", "estimate_bytes", "exact", "bricks_per_thread_sum",
    "bricks_union", "brick_bytes", "threads"}``: the cheap bound from ray count and grid size,
    and with ``exact`` a brick-resolution traversal with the same thread partition.
    """

def focal_sample(
    keys: NDArray[np.int64],
    values: NDArray[np.float32],
    dims: tuple[int, int, int],
    bounds_min: tuple[float, float, float],
    voxel_size: float,
    points: NDArray[np.float64],
    method: Literal["trilinear", "nearest"] = "trilinear",
    fill: float = 0.0,
    threads: int = 1,
) -> NDArray[np.float32]:
    """Look up per-voxel values at world points (N, 3) float64.

    ``keys`` (M,) int64 ascending flat voxel keys (i * ny + j) * nz + k; ``values`` (M,) or
    (M, C) float32, C <= 16. Trilinear interpolates between voxel centres, dropping absent
    voxels and renormalising the weights of the present ones; nearest takes the voxel that
    contains the point. ``fill`` where nothing contributes. Returns (N,) or (N, C) float32.
    """

# ---------------------------------------------------------------------------------------------
# Probe resampling (remap.cpp)

class RemapTable:
    """Sparse resampling table from a probe image (mirror ball or lat-long) to a W x H
    lat-long in a target frame; build once per geometry and rotation, apply to every frame."""

    def __init__(
        self,
        src_height: int,
        src_width: int,
        width: int,
        height: int,
        source_from_target: NDArray[np.float64],
        projection: int,
        center_x: float = 0.0,
        center_y: float = 0.0,
        radius_px: float = 1.0,
        distance_over_radius: float = 0.0,
        mask_polar_deg: float = 180.0,
        supersample: int = 2,
        threads: int = 0,
    ) -> None:
        """``source_from_target`` (3, 3) float64 rotation; ``projection`` 0 lat-long,
        1 mirror ball (orthographic when ``distance_over_radius`` <= 0)."""

    def apply(self, image: NDArray[np.float32], threads: int = 0) -> NDArray[np.float32]:
        """Resample an (H, W, 3) float32 image; returns the (height, width, 3) float32 lat-long."""

    @property
    def valid(self) -> NDArray[np.float32]:
        """Measured (unmasked) fraction of each texel, (height, width)."""
    @property
    def nnz(self) -> int:
        """Stored taps."""
    @property
    def nbytes(self) -> int:
        """Memory held by the table in bytes."""
    @property
    def width(self) -> int: ...
    @property
    def height(self) -> int: ...
