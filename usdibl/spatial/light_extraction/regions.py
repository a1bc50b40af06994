"""Step 3, region growing: the 26-connected bright voxels of each seed, with their PCA (step 4).

Voxels with luminance >= ``max(tau, region_relative * Y_seed)`` not claimed by an earlier
(brighter) region; every region is grown before any is fitted, so each fit sees its
neighbours as "not this light".
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from .crop import Crop, min_consistency
from .pca import region_pca
from .settings import LightSettings, SkippedRegion

__all__ = ["Candidate", "grow_region", "make_candidate", "grow_regions"]

log = logging.getLogger("usdibl.spatial.lights")


def grow_region(crop: Crop, seed: NDArray, thr: float) -> NDArray:
    """26-connected component of (luminance >= thr, unclaimed) containing the seed: (K, 3)."""
    mask = (crop.y >= thr) & (crop.claimed == 0)
    if not mask[tuple(seed)]:
        return np.zeros((0, 3), np.int64)
    lab, _ = ndimage.label(mask, structure=np.ones((3, 3, 3), dtype=bool))   # 26-connected
    return np.argwhere(lab == lab[tuple(seed)])


@dataclass
class Candidate:
    """A grown region: its seed, threshold, voxels and PCA, and the PCA of its photo-consistent core."""

    region_id: int
    seed_world: NDArray
    seed_y: float
    thr: float
    loc: NDArray              # region voxels, crop indices
    eigenvalues: NDArray
    axes: NDArray
    core_centroid: NDArray
    core_eigenvalues: NDArray
    core_axes: NDArray
    seed_how: str = ""        # how the seed was found (provenance words; "" for a user seed)


def make_candidate(crop: Crop, region_id: int, region: NDArray, seed_w: NDArray, y_seed: float, thr: float,
                   settings: LightSettings, seed_how: str = "") -> Candidate:
    """PCA of the region and of its core (the photo-consistent voxels crossed by enough rays)."""
    h = crop.h
    pts = crop.world(region)
    yv = crop.y[tuple(region.T)].astype(np.float64)
    _, ev, axes = region_pca(pts, yv, h)
    core = ((crop.q[tuple(region.T)] >= min_consistency(settings.max_cv))
            & (crop.count[tuple(region.T)] >= settings.min_count))
    if np.count_nonzero(core) == 0:
        core = np.ones(region.shape[0], dtype=bool)
    cc, cev, core_axes = region_pca(pts[core], yv[core], h)
    return Candidate(region_id, seed_w, y_seed, thr, region, ev, axes, cc, cev, core_axes, seed_how)



def grow_regions(crop: Crop, seeds: list[tuple], tau: float, settings: LightSettings,
                 skipped: list[SkippedRegion], first_id: int = 1, max_voxels: int | None = None
                 ) -> list[Candidate]:
    """Grow every region, brightest seed first; a region claims its voxels (``crop.claimed``).

    ``seeds``: (crop index, is a user seed) or (crop index, is a user seed, provenance words);
    ``first_id``: the first region's id (regions grown earlier hold the ids below it);
    ``max_voxels``: a region larger than this is skipped, unclaimed (a later seed in it too).

    A user seed's region keeps voxels >= ``region_relative * Y_seed`` (it may lie below tau);
    an automatic seed's >= ``max(tau, region_relative * Y_seed)``. Seeds already claimed are
    passed over; past ``max_regions`` the rest is skipped.
    """
    candidates: list[Candidate] = []
    too_large = np.zeros(crop.shape, dtype=bool) if max_voxels is not None else None
    for item in seeds:
        loc, is_user = item[0], item[1]
        how = item[2] if len(item) > 2 else ""
        if crop.claimed[tuple(loc)] or (too_large is not None and too_large[tuple(loc)]):
            continue
        seed_w = crop.world(loc)
        seed_t = tuple(float(x) for x in seed_w)
        if len(candidates) + first_id - 1 >= settings.max_regions:
            skipped.append(SkippedRegion(seed_t, f"more than max_regions={settings.max_regions} regions"))
            log.info("stopping at max_regions=%d", settings.max_regions)
            break
        y_seed = float(crop.y[tuple(loc)])
        thr = settings.region_relative * y_seed if is_user else max(tau, settings.region_relative * y_seed)
        region = grow_region(crop, loc, thr)
        if region.shape[0] == 0:
            skipped.append(SkippedRegion(seed_t, "seed voxel below the region threshold"))
            continue
        if too_large is not None and region.shape[0] > max_voxels:
            too_large[tuple(region.T)] = True
            skipped.append(SkippedRegion(seed_t, f"region of {region.shape[0]} voxels from a seed that needs at most "
                                                 f"{max_voxels} ({how.split(':')[0]})", None, int(region.shape[0])))
            continue
        region_id = len(candidates) + first_id
        crop.claimed[tuple(region.T)] = region_id
        candidates.append(make_candidate(crop, region_id, region, seed_w, y_seed, thr, settings, how))
    return candidates
