"""Which bright rays belong to a region: those that cross its voxels.

A region's search window (:func:`usdibl.spatial.light_extraction.plane.window_radius`) is sized
from its core, which for a light seen from few, close capture positions is the long converging
cone, metres across: the window then holds the bright rays of a neighbouring lamp of similar
radiance as well (the take room of ``usdibl_samples.lit_room_video``: its accent (600 nits) and
strip (480 - 540 nits) lie 2.5 m apart and each window of 1.6 - 2.5 m held both), and no plane
explains two lamps. A ray of this region's lamp crosses the region (the region is the set of
bright voxels its cone lights); a bright ray of another lamp passes it by. :func:`foreign_rays`
marks the bright rays that cross no voxel of the region (dilated by :data:`OWN_DILATION_VOXELS`):
the fits leave them out, as they leave out the rays of a far brighter source
(:data:`usdibl.spatial.light_extraction.fit_rays.OVER_BRIGHT`).
"""
from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from .crop import Crop
from .rays import RaySet
from .regions import Candidate

__all__ = ["OWN_DILATION_VOXELS", "OWN_STEP_VOXELS", "foreign_rays", "crosses_region", "triangulate"]

#: The region is dilated by one voxel before the rays are tested against it (a ray grazing the
#: region's edge voxel passes within half a voxel of its centre: it belongs to it).
OWN_DILATION_VOXELS = 1
#: Marching step along each ray, voxels (half a voxel: no ray steps over a dilated voxel).
OWN_STEP_VOXELS = 0.5
#: At most this many marching points are evaluated at once (memory: 4 M points, 100 MB).
OWN_CHUNK_POINTS = 4_000_000


def _region_mask(crop: Crop, cand: Candidate) -> NDArray:
    """The region's voxels dilated by :data:`OWN_DILATION_VOXELS`, over the whole crop; the
    dilation runs in the region's bounding box grown by the dilation (the same voxels: a
    3 x 3 x 3 step reaches one voxel), not over the grid (1.2 s a region at full size)."""
    mask = np.zeros(crop.shape, dtype=bool)
    loc = np.asarray(cand.loc, dtype=np.int64).reshape(-1, 3)
    if loc.size == 0:
        return mask
    pad = max(int(OWN_DILATION_VOXELS), 0)
    lo = np.maximum(loc.min(axis=0) - pad, 0)
    hi = np.minimum(loc.max(axis=0) + pad + 1, np.asarray(crop.shape))
    box = np.zeros(tuple((hi - lo).tolist()), dtype=bool)
    box[tuple((loc - lo).T)] = True
    if pad > 0:
        box = ndimage.binary_dilation(box, structure=np.ones((3, 3, 3), bool), iterations=pad)
    mask[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] = box
    return mask


def crosses_region(crop: Crop, cand: Candidate, rays: RaySet, centre: NDArray, reach: float) -> NDArray:
    """Whether each ray crosses the (dilated) region within ``reach`` metres of ``centre``
    (along the ray, forward only): (N,) bool."""
    n = len(rays)
    out = np.zeros(n, dtype=bool)
    if n == 0:
        return out
    mask = _region_mask(crop, cand)
    step = OWN_STEP_VOXELS * crop.h
    ts = np.arange(-reach, reach + step, step)
    tc = np.einsum("ij,ij->i", np.asarray(centre)[None, :] - rays.o, rays.d)
    per = max(1, OWN_CHUNK_POINTS // max(ts.size, 1))
    shape = np.asarray(crop.shape)
    for a in range(0, n, per):
        b = min(n, a + per)
        t = tc[a:b, None] + ts[None, :]
        valid = t > 0
        p = rays.o[a:b, None, :] + t[..., None] * rays.d[a:b, None, :]
        ijk = np.floor(crop.to_index(p) + 0.5).astype(np.int64)
        inside = valid & np.all((ijk >= 0) & (ijk < shape), axis=-1)
        hit = np.zeros(inside.shape, dtype=bool)
        q = ijk[inside]
        hit[inside] = mask[q[:, 0], q[:, 1], q[:, 2]]
        out[a:b] = hit.any(axis=1)
    return out


def foreign_rays(crop: Crop, cand: Candidate, rays: RaySet, bright: NDArray, centre: NDArray, reach: float
                 ) -> NDArray:
    """The bright rays (``bright``) that cross no voxel of the region: another lamp's. (N,) bool."""
    out = np.zeros(len(rays), dtype=bool)
    idx = np.flatnonzero(bright)
    if idx.size == 0:
        return out
    own = crosses_region(crop, cand, rays.subset(idx), centre, reach)
    out[idx[~own]] = True
    return out


#: Largest condition number of the triangulation's normal equations (1e4: the capture positions'
#: central rays are then at least a few degrees apart; beyond it the point is left as it was).
TRIANGULATE_MAX_CONDITION = 1e4
#: Fewest capture positions (distinct origins) that must see the region for a triangulation.
TRIANGULATE_MIN_VIEWS = 3


def triangulate(rays: RaySet, bright: NDArray, groups: NDArray | None = None) -> NDArray | None:
    """The point nearest (least squares) to one line per capture position: through its origin
    along the mean direction of its bright rays (the direction of the light's centroid as that
    position sees it). Unlike the point nearest to every bright ray, a fan of rays from one
    position does not pull it towards that position. None when fewer than
    :data:`TRIANGULATE_MIN_VIEWS` positions see it or the lines are near parallel. ``groups``:
    the capture position (frame) of each ray (a mirror ball's rays leave from distinct points of
    the ball); by default rays of one origin are one position."""
    idx = np.flatnonzero(bright)
    if idx.size == 0:
        return None
    o, d = rays.o[idx], rays.d[idx]
    if groups is not None:
        _, inv = np.unique(np.asarray(groups)[idx], return_inverse=True)
    else:
        _, inv = np.unique(np.round(o, 6), axis=0, return_inverse=True)
    inv = inv.ravel()
    k = int(inv.max()) + 1
    if k < TRIANGULATE_MIN_VIEWS:
        return None
    dm = np.zeros((k, 3))
    om = np.zeros((k, 3))
    cnt = np.bincount(inv, minlength=k).astype(np.float64)
    for c in range(3):
        dm[:, c] = np.bincount(inv, weights=d[:, c], minlength=k)
        om[:, c] = np.bincount(inv, weights=o[:, c], minlength=k) / cnt
    dm /= np.maximum(np.linalg.norm(dm, axis=1, keepdims=True), 1e-12)
    m = np.eye(3)[None] - dm[:, :, None] * dm[:, None, :]
    a = m.sum(axis=0)
    if np.linalg.cond(a) > TRIANGULATE_MAX_CONDITION:
        return None
    return np.linalg.solve(a, np.einsum("nij,nj->i", m, om))
