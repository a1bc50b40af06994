"""Partial focal volumes: the kernel's raw sums over some of the rays, merged exactly.

The distributed reduction (:func:`usdibl.distributed.distributed_focal_partial`) builds one
:class:`FocalPartial` per batch of frames and slab of the grid, joins slabs with
:func:`concatenate_focal_slabs` and batches with :func:`merge_focal_partials`.

References
----------
Chan, T. F., Golub, G. H., LeVeque, R. J. (1979). Updating formulae and a pairwise algorithm
for computing sample variances. Stanford CS report STAN-CS-79-773.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ...errors import VolumeError
from .grid import BRICK_EDGE, GridSpec
from .kernel import DEFAULT_LOG_FLOOR, KERNEL_LUMINANCE_WEIGHTS, FocalVolume, accumulate, finalize

__all__ = ["PARTIAL_COUNTERS", "FocalPartial", "build_focal_partial", "slab_ranges", "concatenate_focal_slabs",
           "merge_focal_partials"]

log = logging.getLogger(__name__)

#: The union of voxel keys uses a dense presence mask over the grid (O(N + V), no sort) when the
#: grid has at most this many voxels per key: beyond it the mask costs more than sorting the keys.
_DENSE_UNION_RATIO = 8
#: ... and at most this many voxels (a 2 GiB bool mask), whatever the ratio.
_DENSE_UNION_MAX_VOXELS = 2**31
#: Integers a float64 holds exactly (2^53): counts merged by a float64 bincount below this total.
_FLOAT64_EXACT_INTEGERS = 2**53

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
        Sum of squared deviations of the kernel's (Rec.709) luminance from the voxel's mean (over
        these rays).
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
        return float(self.stats.get("log_floor", DEFAULT_LOG_FLOOR))

    def volume(self) -> FocalVolume:
        """The focal volume of these sums (the same float32 derivation as :func:`build_focal_volume`)."""
        out = {"ijk": self.ijk, "count": self.count, "sum_rgb": self.sum_rgb.copy(), "lum_m2": self.lum_m2.copy(),
               "log_sum": self.log_sum.copy(), "log_sumsq": self.log_sumsq.copy()}
        return finalize(self.grid, out, {**self.stats, "voxels": len(self)})


def build_focal_partial(
    origins: ArrayLike,
    dirs: ArrayLike,
    radiance: ArrayLike,
    grid: GridSpec,
    *,
    threads: int | None = None,
    log_floor: float = DEFAULT_LOG_FLOOR,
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
    out, floor = accumulate(origins, dirs, radiance, grid, threads, log_floor, max_bytes, x_range)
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
    w = -(-int(slab_voxels) // BRICK_EDGE) * BRICK_EDGE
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
    if keys.size and voxel_count <= _DENSE_UNION_RATIO * keys.size and voxel_count <= _DENSE_UNION_MAX_VOXELS:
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
    if int(cnt_parts.sum(dtype=np.uint64)) < _FLOAT64_EXACT_INTEGERS:  # float64 bincount is exact below it
        count = np.bincount(inv, weights=cnt_parts.astype(np.float64), minlength=m).astype(np.uint64)
    else:  # pragma: no cover - 9e15 ray crossings
        count = np.zeros(m, np.uint64)
        np.add.at(count, inv, cnt_parts)
    rgb_parts = np.concatenate([p.sum_rgb for p in parts])
    sum_rgb = np.stack([add(rgb_parts[:, c]) for c in range(3)], axis=1)
    # luminance of each part's sum, with the kernel's weights and order of operations
    wr, wg, wb = KERNEL_LUMINANCE_WEIGHTS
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
