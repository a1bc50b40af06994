"""Projection of lat-long radiance maps onto SH, and reconstruction.

The projection is one matrix product, c = B^T (L * d omega), with B the basis at texel
centres and d omega the exact texel solid angles (they sum to 4 pi), accumulated in float64.

References
----------
Ramamoorthi, R., Hanrahan, P. (2001). An efficient representation for irradiance
environment maps. SIGGRAPH 2001. usdibl method notes, section 3.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from ..probe.latlong import latlong_directions, latlong_solid_angles
from .basis import sh_basis, sh_degree_of

__all__ = ["project_latlong", "reconstruct_latlong", "evaluate_sh", "latlong_projection_matrix"]


@lru_cache(maxsize=8)
def latlong_projection_matrix(width: int, height: int, order: int) -> NDArray[np.float64]:
    """(H*W, K) float64 matrix B * d omega for a W x H lat-long (cached, read-only)."""
    dirs = latlong_directions(width, height, np.float64).reshape(-1, 3)
    dw = np.broadcast_to(latlong_solid_angles(width, height), (height, width)).reshape(-1, 1)
    m = sh_basis(dirs, order) * dw
    m.setflags(write=False)
    return m


def project_latlong(image: NDArray, order: int) -> NDArray[np.float64]:
    """SH coefficients (K, C) float64 of a lat-long image (H, W, C) in its own frame."""
    img = np.asarray(image)
    if img.ndim == 2:
        img = img[..., None]
    h, w, c = img.shape
    m = latlong_projection_matrix(w, h, order)
    return m.T @ img.reshape(-1, c).astype(np.float64)


def evaluate_sh(coeffs: NDArray, dirs: NDArray) -> NDArray[np.float64]:
    """Reconstruct sum_k c_k Y_k(d) at directions (..., 3); coeffs (K,) or (K, C)."""
    coeffs = np.asarray(coeffs, dtype=np.float64)
    order = sh_degree_of(coeffs.shape[0])
    return sh_basis(np.asarray(dirs, dtype=np.float64), order) @ coeffs


def reconstruct_latlong(coeffs: NDArray, width: int, height: int | None = None) -> NDArray[np.float32]:
    """A (H, W, C) float32 lat-long of the SH reconstruction."""
    height = width // 2 if height is None else height
    dirs = latlong_directions(width, height, np.float64)
    out = evaluate_sh(coeffs, dirs)
    return out.astype(np.float32)


