"""The dense window of the sparse focal volume that light extraction works in.

Steps 2 to 7 read voxels through a :class:`Crop`: the bounding box of the voxels above the
threshold (and of the user seeds), padded, held densely (luminance, RGB, photo-consistency,
ray counts, and which region claimed each voxel).
"""
from __future__ import annotations

import math
from functools import cached_property
from typing import Sequence

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from ...errors import VolumeError
from ..focal_volume import FocalVolume

__all__ = ["Crop", "crop_bounds", "min_consistency", "CROP_PAD_VOXELS", "MAX_CROP_VOXELS"]

#: Most voxels the dense window may hold (128 Mi: about 3 GB of float32 fields), so a threshold
#: too low for the volume fails with a message instead of exhausting memory.
MAX_CROP_VOXELS = 128 * 1024 * 1024

#: Voxels of padding around the bright voxels (2: the 26-neighbourhood of the local-maximum
#: filter and one more for the trilinear lookups at the region's edge).
CROP_PAD_VOXELS = 2

#: Slack on the photo-consistency test (the crop holds q in float32: a voxel exactly at
#: ``max_cv`` must pass).
CONSISTENCY_SLACK = 1e-7


def min_consistency(max_cv: float) -> float:
    """Smallest photo-consistency q = 1 / (1 + cv^2) a seed voxel may have, less the slack."""
    return 1.0 / (1.0 + max_cv ** 2) - CONSISTENCY_SLACK


class Crop:
    """A dense window of the sparse volume: luminance, RGB, consistency, counts, claims."""

    def __init__(self, volume: FocalVolume, lo: NDArray, hi: NDArray, y_all: NDArray) -> None:
        g = volume.grid
        self._volume = volume
        self.grid = g
        self.h = g.voxel_size
        self.lo = np.asarray(lo, dtype=np.int64)
        self.shape = tuple(int(x) for x in (np.asarray(hi) - self.lo + 1))
        n = math.prod(self.shape)
        if n > MAX_CROP_VOXELS:
            raise VolumeError(f"light extraction: the bright part of the volume spans {self.shape} voxels "
                              f"({n / 1e6:.0f} M); raise the threshold or the voxel size")
        # the stored voxels inside the window, as flat indices of the dense fields; few
        # temporaries (on the 2-vCPU machine every fresh 150 MB array costs its page faults: the
        # window of family seed 11, 18.6 M voxels, took 19 s)
        sel = np.ones(len(volume.ijk), bool)
        for a in range(3):
            col = volume.ijk[:, a]
            sel &= (col >= self.lo[a]) & (col <= int(hi[a]))
        every = bool(sel.all())
        ijk = volume.ijk if every else volume.ijk[sel]
        flat = ijk[:, 0].astype(np.int64)
        flat -= self.lo[0]
        for a in (1, 2):
            flat *= self.shape[a]
            flat += ijk[:, a]
            flat -= self.lo[a]
        self.y = np.zeros(self.shape, np.float32)
        self.q = np.zeros(self.shape, np.float32)
        self.count = np.zeros(self.shape, np.float32)
        self.rgb = np.zeros((3,) + self.shape, np.float32)
        ys = y_all if every else y_all[sel]
        # q = y^2 / (y^2 + var), 0 where the sum is not positive
        y2 = ys * ys
        den = np.maximum(volume.luminance_variance if every else volume.luminance_variance[sel], 0.0,
                         dtype=np.float64)
        den += y2
        with np.errstate(invalid="ignore", divide="ignore"):
            q = np.divide(y2, den, out=np.zeros(den.shape, np.float64), where=den > 0)
        del y2, den
        self.q.reshape(-1)[flat] = q
        del q
        self.y.reshape(-1)[flat] = ys
        self.count.reshape(-1)[flat] = volume.count if every else volume.count[sel]
        mean = volume.mean if every else volume.mean[sel]
        for c in range(3):
            self.rgb[c].reshape(-1)[flat] = mean[:, c]
        self.claimed = np.zeros(self.shape, np.int32)     # 0 free, k > 0 region k
        self.dims = np.asarray(g.dims, dtype=np.int64)
        self.bmin = np.asarray(g.bounds_min, dtype=np.float64)
        self.bmax = np.asarray(g.bounds_max, dtype=np.float64)

    @cached_property
    def ray_centroid(self) -> NDArray:
        """Where the rays come from, roughly: the count-weighted centroid of the whole volume."""
        v = self._volume
        cnt = v.count.astype(np.float64)
        mean_ijk = (v.ijk.astype(np.float64) * cnt[:, None]).sum(axis=0) / max(cnt.sum(), 1.0)
        return self.grid.centres(mean_ijk)

    def world(self, loc: NDArray) -> NDArray:
        return self.grid.centres(np.asarray(loc, dtype=np.int64) + self.lo)

    def to_index(self, p: NDArray) -> NDArray:
        """Continuous crop index (voxel centres at integers) of world points (..., 3)."""
        return (np.asarray(p, dtype=np.float64) - self.bmin) / self.h - 0.5 - self.lo

    def sample(self, field_: NDArray, p: NDArray) -> NDArray:
        """Trilinear lookup of a crop field at world points (..., 3); 0 outside the crop."""
        p = np.asarray(p, dtype=np.float64)
        idx = self.to_index(p.reshape(-1, 3)).T
        # grid-constant: interpolates towards 0 beyond the edge (plain "constant" returns 0 for
        # any point a rounding error outside, e.g. on the grid's last voxel layer)
        return ndimage.map_coordinates(field_, idx, order=1, mode="grid-constant", cval=0.0,
                                       prefilter=False).reshape(p.shape[:-1])

    def near_border(self, pts: NDArray) -> bool:
        """Whether any world point lies within one voxel of the grid's boundary (or outside)."""
        p = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
        return bool(np.any(p <= self.bmin + self.h) or np.any(p >= self.bmax - self.h))


def crop_bounds(volume: FocalVolume, y: NDArray, thr: float, extra_ijk: Sequence[NDArray], pad: int
                ) -> tuple[NDArray, NDArray] | None:
    """Index bounds (lo, hi, inclusive) of the voxels with y >= thr and the extra voxels, padded by
    ``pad`` and clipped to the grid; None when there are none."""
    parts = [volume.ijk[y >= thr].astype(np.int64)] + [np.asarray(s, dtype=np.int64).reshape(1, 3)
                                                        for s in extra_ijk]
    pts = np.concatenate(parts)
    if pts.shape[0] == 0:
        return None
    dims = np.asarray(volume.grid.dims, dtype=np.int64)
    return np.maximum(pts.min(axis=0) - pad, 0), np.minimum(pts.max(axis=0) + pad, dims - 1)

