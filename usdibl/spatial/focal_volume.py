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
Y = 0.2126 R + 0.7152 G + 0.0722 B (:data:`KERNEL_LUMINANCE_WEIGHTS`, fixed in the kernel; not
per channel: nine float64 moments and a count do not fit one cache line); variances are
population variances (divided by n).

Thread count changes the order of floating-point additions (each thread sums its rays, then
the partial sums are added), so sums can differ in the last bits between thread counts;
counts, voxel sets and statistics of exactly representable inputs are identical.

This module is the focal volume's public face (every name is importable from here); the code
lives in :mod:`usdibl.spatial.focal`, one module per step:

- :mod:`~usdibl.spatial.focal.grid`: grid planning (:class:`GridSpec`, voxel size, bounds of
  the rays);
- :mod:`~usdibl.spatial.focal.kernel`: the native kernel's wrapper (:func:`build_focal_volume`,
  the memory estimate);
- :mod:`~usdibl.spatial.focal.partials`: raw sums of some of the rays, slabs and merges (the
  distributed build);
- :mod:`~usdibl.spatial.focal.sampling`: fields at points and focal surfaces;
- :mod:`~usdibl.spatial.focal.reference`: the numpy reference traversal the tests hold the
  kernel to;
- :mod:`~usdibl.spatial.focal.files`: the volume to and from OpenVDB (the file itself is
  :mod:`usdibl.io.vdb`'s).

References
----------
Amanatides, J., Woo, A. (1987). A fast voxel traversal algorithm for ray tracing.
Eurographics '87, 3-10.

Unger, J., Kronander, J., Larsson, P., Gustavson, S., Ynnerman, A. (2013). Temporally and
spatially varying image based lighting using HDR-video. EUSIPCO 2013, section 5.
"""
from __future__ import annotations

from .focal.files import FOCAL_VDB_GRIDS, read_focal_volume_vdb, write_focal_volume_vdb
from .focal.grid import GridSpec, bounds_from_rays, voxel_size_from_footprint
from .focal.kernel import (DEFAULT_LOG_FLOOR, KERNEL_LUMINANCE_WEIGHTS, FocalVolume, build_focal_volume,
                           estimate_focal_memory)
from .focal.partials import (PARTIAL_COUNTERS, FocalPartial, build_focal_partial, concatenate_focal_slabs,
                       merge_focal_partials, slab_ranges)
from .focal.reference import reference_counts, reference_visits
from .focal.sampling import focal_surface_plane, sample_volume

__all__ = [
    "GridSpec",
    "FocalVolume",
    "LUMINANCE_WEIGHTS",
    "KERNEL_LUMINANCE_WEIGHTS",
    "DEFAULT_LOG_FLOOR",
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

#: The kernel's luminance weights under their old name (kept importable): these are the weights
#: of ``luminance_variance``, not the working space's. A luminance decision of a caller's own
#: uses ``usdibl.capture.colour.luminance_weights(working_space)``.
LUMINANCE_WEIGHTS = KERNEL_LUMINANCE_WEIGHTS
