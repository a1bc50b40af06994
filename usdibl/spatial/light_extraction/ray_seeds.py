"""Step 2b, ray-convergence seeds: small lamps whose voxels are not photo-consistent.

A lamp about two voxels across half covers the voxels it lies in, so every ray through such a
voxel half sees it: the voxel's mean is bright (above tau) but its rays' luminance varies (cv
0.3 - 1), and the photo-consistency of :mod:`.seeds` (``max_cv``) rejects it, as it must reject
the voxels of a lamp's cone, crossed by the bright rays of one capture position and the dark
rays of the others. What separates the two is where the *bright* rays come from: the capture
positions that see a lamp see it bright, and their bright rays through the voxel meet at one
point near it; in a cone only one or two positions' bright rays pass (the cone's own), and
where two cones cross their rays meet nowhere near the voxel.

:func:`ray_seeds` examines the bright local maxima that failed photo-consistency (brightest
first) and keeps those where

1. the bright rays (luminance >= tau, the scene's threshold) passing within
   :data:`RAY_SEED_RADIUS_VOXELS` of the voxel come from at least :data:`RAY_SEED_MIN_VIEWS`
   capture positions, and from at least :data:`RAY_SEED_VIEW_SHARE` of the positions that have a
   ray there at all (a position whose ray there is dark sees past the lamp, or it is occluded);
2. the lines of those positions (each along the mean direction of its bright rays, as
   :func:`.ownership.triangulate`) meet within :data:`RAY_SEED_OFFSET_VOXELS` of the voxel's
   centre, and pass, median, within :data:`RAY_SEED_SPREAD_VOXELS` of the point they meet at.

Every length is in voxels of the grid (the grid's voxel is the data's: the pixel footprint at the
focal reach) and the luminance bar is tau: no fixed contrast. Each kept seed's evidence is
returned as words for the light's provenance.
"""
from __future__ import annotations

import logging

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from .crop import Crop, min_consistency
from .rays import SampleSet
from .seeds import CONSISTENT_SEED, MAXIMUM_WINDOW
from .settings import LightSettings

__all__ = ["ray_seeds", "RAY_SEED_RADIUS_VOXELS", "RAY_SEED_MIN_VIEWS", "RAY_SEED_VIEW_SHARE",
           "RAY_SEED_OFFSET_VOXELS", "RAY_SEED_SPREAD_VOXELS", "RAY_SEED_MAX_CANDIDATES", "RAY_SEED_CLEAR_VOXELS",
           "RAY_SEED_MAX_VOXELS", "CONSISTENT_SEED"]

log = logging.getLogger("usdibl.spatial.lights")

#: Bright rays passing within this many voxels of a candidate voxel's centre are its evidence
#: (1.5: the voxel's half-diagonal, 0.87, and the half pixel by which a partly covered pixel's
#: centre misses a lamp under two pixels across).
RAY_SEED_RADIUS_VOXELS = 1.5
#: Fewest capture positions whose bright rays pass there (3: two lines always meet somewhere
#: near a crossing of two cones; a third must agree).
RAY_SEED_MIN_VIEWS = 3
#: Least share of the capture positions with a ray there whose rays there are bright.
#: From the quick family (seeds 0 - 23, docs/spatial_family.md, fifth session), failed maxima
#: whose positions' lines meet (the two tests below): within a voxel of a true light 17 of 19
#: have a share >= 0.5 (27 of 27 positions for the small lamps of seeds 18 and 23); farther off,
#: median 0.26, 90th percentile 0.59: 508 of 3045 reach 0.5, 445 of them on the rims of the
#: family's four largest lamps (seeds 7, 10, 13, 16), which :data:`RAY_SEED_CLEAR_VOXELS` and
#: :data:`RAY_SEED_MAX_VOXELS` exclude; on the family no ray seed gave a light but at a true lamp.
RAY_SEED_VIEW_SHARE = 0.5
#: The positions' lines meet within this many voxels of the candidate's centre (1: the point is in
#: or next to the voxel; a point near a lamp seen from a cone's voxel is metres away).
RAY_SEED_OFFSET_VOXELS = 1.0
#: Median distance of the positions' lines from the point they meet at, voxels (0.5: within the
#: voxel; the lines of a lamp two voxels across meet within 0.2 - 0.4 of a voxel).
RAY_SEED_SPREAD_VOXELS = 0.5
#: At most this many failed maxima are examined, brightest first (the cost: one distance per
#: bright ray and candidate).
RAY_SEED_MAX_CANDIDATES = 256
#: Failed maxima this close (voxels, 26-neighbourhood steps) to a region grown from a
#: photo-consistent seed are that region's rim (a lamp's cone edge): not examined (2: the rim of
#: the family's panels, e.g. seed 7's 100 % panel, held 29 such maxima, each a region fitted and
#: skipped, 8 s of the room's 11).
RAY_SEED_CLEAR_VOXELS = 2
#: Most voxels of a region grown from a ray-convergence seed (64: the class is a lamp about two
#: voxels across; on the quick family the regions of the ray-seeded lights held 3 - 22 voxels,
#: those that failed 4 - 6955, the large ones (271 - 6955) a lamp's cone or a bright stretch of
#: wall, each a fit of seconds that no shape explains).
RAY_SEED_MAX_VOXELS = 64
#: Rays handled at once by the distance computation (memory).
RAY_SEED_CHUNK = 2_000_000


def _failed_maxima(crop: Crop, tau: float, settings: LightSettings) -> NDArray:
    """Local maxima at or above tau, crossed by ``min_count`` rays, that are not photo-consistent
    (under the well-seen bar) and lie :data:`RAY_SEED_CLEAR_VOXELS` or more from every grown
    region, brightest first: (K, 3) crop indices."""
    mx = ndimage.maximum_filter(crop.y, size=MAXIMUM_WINDOW, mode="constant", cval=0.0)
    taken = crop.claimed != 0
    if RAY_SEED_CLEAR_VOXELS > 0 and taken.any():
        taken = ndimage.binary_dilation(taken, structure=np.ones((3, 3, 3), bool), iterations=RAY_SEED_CLEAR_VOXELS)
    ok = ((crop.y >= mx) & (crop.y >= tau) & (crop.y > 0) & (crop.count >= settings.min_count)
          & (crop.q < min_consistency(settings.max_cv)) & ~taken)
    loc = np.argwhere(ok)
    if loc.shape[0] == 0:
        return loc
    vals = crop.y[tuple(loc.T)]
    order = np.lexsort((np.ravel_multi_index(tuple(loc.T), crop.shape), -vals))
    return loc[order][:RAY_SEED_MAX_CANDIDATES]


def _near(o: NDArray, d: NDArray, c: NDArray, radius: float) -> NDArray:
    """Indices of the forward half-lines (o, d) passing within ``radius`` of c."""
    out = []
    for a in range(0, o.shape[0], RAY_SEED_CHUNK):
        w = c - o[a:a + RAY_SEED_CHUNK]
        dd = d[a:a + RAY_SEED_CHUNK]
        t = np.einsum("ij,ij->i", w, dd)
        dist2 = np.einsum("ij,ij->i", w, w) - t * t
        out.append(a + np.flatnonzero((t > 0) & (dist2 < radius * radius)))
    return np.concatenate(out) if out else np.zeros(0, np.int64)


def _meet(o: NDArray, d: NDArray, groups: NDArray) -> tuple[NDArray, NDArray] | None:
    """Where one line per group (through its mean origin, along its mean direction) meets (least
    squares), and each line's distance from that point; None when the lines are near parallel."""
    _, inv = np.unique(groups, return_inverse=True)
    inv = inv.ravel()
    k = int(inv.max()) + 1
    cnt = np.bincount(inv, minlength=k).astype(np.float64)
    dm = np.stack([np.bincount(inv, weights=d[:, c], minlength=k) for c in range(3)], axis=1)
    om = np.stack([np.bincount(inv, weights=o[:, c], minlength=k) for c in range(3)], axis=1) / cnt[:, None]
    dm /= np.maximum(np.linalg.norm(dm, axis=1, keepdims=True), 1e-12)
    m = np.eye(3)[None] - dm[:, :, None] * dm[:, None, :]
    a = m.sum(axis=0)
    if np.linalg.cond(a) > 1e4:
        return None
    p = np.linalg.solve(a, np.einsum("nij,nj->i", m, om))
    r = p - om
    dist = np.sqrt(np.maximum(np.einsum("ni,nij,nj->n", r, m, r), 0.0))
    return p, dist


class _Rays:
    """Origins, directions and capture positions of a subset of the samples (gathered once)."""

    def __init__(self, smp: SampleSet, idx: NDArray) -> None:
        self.o, self.d, self.frame = smp.o[idx], smp.d[idx], smp.frame[idx]


def _judge(crop: Crop, c: NDArray, bright: _Rays, valid: _Rays) -> str | None:
    """Provenance words when the voxel at c is a ray-convergence seed, else None."""
    h = crop.h
    radius = RAY_SEED_RADIUS_VOXELS * h
    k = _near(bright.o, bright.d, c, radius)
    views = np.unique(bright.frame[k])
    if views.size < RAY_SEED_MIN_VIEWS:
        return None
    met = _meet(bright.o[k], bright.d[k], bright.frame[k])
    if met is None:
        return None
    p, dist = met
    offset, spread = float(np.linalg.norm(p - c)) / h, float(np.median(dist)) / h
    if offset > RAY_SEED_OFFSET_VOXELS or spread > RAY_SEED_SPREAD_VOXELS:
        return None
    seen = np.unique(valid.frame[_near(valid.o, valid.d, c, radius)])
    share = views.size / max(seen.size, 1)
    if share < RAY_SEED_VIEW_SHARE:
        return None
    q = float(crop.sample(crop.q, c))
    return (f"ray convergence: the bright rays of {views.size} of the {seen.size} capture positions that see "
            f"the point pass within {RAY_SEED_RADIUS_VOXELS:g} voxels of it and meet {offset:.2f} voxels from it "
            f"(lines {spread:.2f} voxels apart, median); its voxel is not photo-consistent (q {q:.2f})")


def ray_seeds(crop: Crop, tau: float, settings: LightSettings, smp: SampleSet | None
              ) -> list[tuple[NDArray, str]]:
    """The ray-convergence seeds (crop index, provenance words), brightest first (module notes).

    None without radiance samples, or with user seeds (they replace every automatic seed)."""
    if smp is None or settings.seeds or len(smp) == 0:
        return []
    loc = _failed_maxima(crop, tau, settings)
    if loc.shape[0] == 0:
        return []
    bright = _Rays(smp, np.flatnonzero(smp.valid & (smp.y >= tau) & (smp.claimed == 0)))
    valid = _Rays(smp, np.flatnonzero(smp.valid))
    out = []
    for l in loc:
        words = _judge(crop, crop.world(l), bright, valid)
        if words is not None:
            out.append((l, words))
    log.info("%d ray-convergence seed(s) of %d failed maxima examined", len(out), loc.shape[0])
    return out
