"""Step 2, seeds: photo-consistent local maxima of voxel luminance, or the user's seeds.

A voxel on an emitter is crossed by rays that all see the emitter (coefficient of variation at
most ``max_cv``), a voxel in a cone by a mixture. User seeds (world points) snap to the
brightest voxel within ``seed_snap_voxels``.
"""
from __future__ import annotations

import logging

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from .crop import Crop, min_consistency
from .settings import LightSettings, SkippedRegion

__all__ = ["auto_seeds", "snap_seed", "find_seeds", "CONSISTENT_SEED"]

log = logging.getLogger("usdibl.spatial.lights")

#: Edge of the local-maximum window, voxels (3: the 26-neighbourhood).
MAXIMUM_WINDOW = 3

#: Seeds crossed by at least this many rays are grown first (8: the earlier ``min_count``, which
#: a lamp near the probes meets; sparsely seen seeds, down to ``min_count``, come after them, so
#: they cannot use up ``max_regions`` before the near lamps are grown).
WELL_SEEN_COUNT = 8

#: Largest coefficient of variation of a sparsely seen seed (crossed by fewer than
#: WELL_SEEN_COUNT rays), when it exceeds ``max_cv``: a lamp a few pixels across (family seed 5:
#: a 0.7 m disk 6.3 m from the probes, two pixels of a 128-wide panorama) is crossed mostly by
#: pixels that cover it in part (a 2 x 2 supersampled edge pixel is 1/4, 1/2 or 3/4 bright:
#: cv up to about 0.45 over a handful of rays; its brightest voxels there reach q 0.91 - 0.93,
#: cv 0.27 - 0.31, against ``max_cv`` 0.25), plus the sensor's noise. 0.5 admits them; the ray
#: fits, their convergence and the energy share judge what is grown from them.
SPARSE_MAX_CV = 0.5

#: The provenance words of a seed of :func:`auto_seeds`.
CONSISTENT_SEED = "photo-consistent local maximum of voxel luminance"


def auto_seeds(crop: Crop, tau: float, settings: LightSettings) -> NDArray:
    """Local maxima (26-neighbourhood, ties included) at or above tau that are photo-consistent:
    those crossed by at least :data:`WELL_SEEN_COUNT` rays first, then the sparsely seen ones (a
    lamp far from the probes), each brightest first (ties by flat index)."""
    mx = ndimage.maximum_filter(crop.y, size=MAXIMUM_WINDOW, mode="constant", cval=0.0)
    q_min = np.where(crop.count >= WELL_SEEN_COUNT, min_consistency(settings.max_cv),
                     min_consistency(max(settings.max_cv, SPARSE_MAX_CV)))
    ok = ((crop.y >= mx) & (crop.y >= tau) & (crop.y > 0) & (crop.q >= q_min)
          & (crop.count >= settings.min_count))
    loc = np.argwhere(ok)
    if loc.shape[0] == 0:
        return loc
    vals = crop.y[tuple(loc.T)]
    sparse = crop.count[tuple(loc.T)] < WELL_SEEN_COUNT
    order = np.lexsort((np.ravel_multi_index(tuple(loc.T), crop.shape), -vals, sparse))
    return loc[order]


def snap_seed(crop: Crop, p: NDArray, radius: int) -> NDArray | None:
    """The brightest voxel (crop index) within ``radius`` voxels of world point p, or None."""
    c = np.floor(crop.to_index(p) + 0.5).astype(np.int64)
    lo = np.maximum(c - radius, 0)
    hi = np.minimum(c + radius, np.asarray(crop.shape) - 1)
    if np.any(hi < lo):
        return None
    sub = crop.y[lo[0]:hi[0] + 1, lo[1]:hi[1] + 1, lo[2]:hi[2] + 1]
    if sub.size == 0 or float(sub.max()) <= 0:
        return None
    return lo + np.asarray(np.unravel_index(int(np.argmax(sub)), sub.shape))



def find_seeds(crop: Crop, tau: float, settings: LightSettings, skipped: list[SkippedRegion]
               ) -> list[tuple]:
    """The seeds to grow from, brightest first: (crop index, is a user seed[, provenance words]).

    User seeds that find no voxel with radiance near them are recorded in ``skipped``.
    """
    if not settings.seeds:
        return [(loc, False, CONSISTENT_SEED) for loc in auto_seeds(crop, tau, settings)]
    seeds: list[tuple[NDArray, bool]] = []
    for s in settings.seeds:
        loc = snap_seed(crop, np.asarray(s, dtype=np.float64), settings.seed_snap_voxels)
        if loc is None:
            skipped.append(SkippedRegion(tuple(s), "user seed: no voxel with radiance near it"))
            log.info("user seed %s: no voxel with radiance near it; skipped", list(s))
            continue
        seeds.append((loc, True))
    return seeds
