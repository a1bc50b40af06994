"""Step 4, PCA: the region's principal axes, each voxel counted as a uniform cube."""
from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ...errors import VolumeError

__all__ = ["region_pca", "UNIFORM_VARIANCE_DIVISOR"]

#: A uniform distribution over an interval of length h has variance h^2 / 12: a cube of edge h
#: adds h^2 / 12 on the covariance diagonal, and a region's full extent is sqrt(12 lambda).
UNIFORM_VARIANCE_DIVISOR = 12.0


def region_pca(points: ArrayLike, weights: ArrayLike, voxel_size: float
               ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Weighted PCA of voxel centres, each voxel a uniform cube of edge ``voxel_size``.

    Returns
    -------
    centroid : (3,)
    eigenvalues : (3,) descending, each >= voxel_size^2 / 12
    axes : (3, 3)
        Row i is the unit eigenvector of eigenvalue i (sign: largest |component| positive).

    Notes
    -----
    The covariance of a union of cubes is that of their centres plus h^2 / 12 on the diagonal,
    so a single voxel has eigenvalues (h^2 / 12,) * 3, a line of n voxels ((n^2) h^2 / 12, h^2 / 12,
    h^2 / 12): full extents are sqrt(12 lambda). Degenerate directions are resolved by the
    eigensolver deterministically.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    w = np.asarray(weights, dtype=np.float64).reshape(-1)
    if p.shape[0] == 0 or w.shape[0] != p.shape[0]:
        raise VolumeError(f"region_pca: need matching non-empty points and weights, got {p.shape} and {w.shape}")
    w = np.where(np.isfinite(w) & (w > 0), w, 0.0)
    if w.sum() <= 0:
        w = np.ones_like(w)
    c = (p * w[:, None]).sum(axis=0) / w.sum()
    d = p - c
    cov = (d.T * w) @ d / w.sum() + (float(voxel_size) ** 2 / UNIFORM_VARIANCE_DIVISOR) * np.eye(3)
    ev, vec = np.linalg.eigh(cov)
    order = np.argsort(-ev, kind="stable")
    ev = ev[order]
    axes = vec[:, order].T.copy()
    for i in range(3):
        j = int(np.argmax(np.abs(axes[i])))
        if axes[i, j] < 0:
            axes[i] = -axes[i]
    return c, ev, axes

