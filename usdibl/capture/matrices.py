"""The one check of a manifest's rigid 4x4 transforms (probe poses, camera and plate poses)."""
from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["rigid_matrix"]

#: How far R R^T may be from the identity (float32 exports of a tracker round at ~1e-7; 1e-4
#: still refuses any scale or shear a user would mean).
ORTHONORMAL_ATOL = 1e-4


def rigid_matrix(val: Any) -> tuple[tuple[float, ...], ...]:
    """``val`` as a row-major 4x4 rigid transform (column vectors), as nested tuples.

    Raises
    ------
    ValueError
        With the reason (the caller names the manifest and the field).
    """
    try:
        m = np.asarray(val, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError("must be a 4x4 nested list of numbers") from None
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise ValueError(f"must be a 4x4 nested list of finite numbers, got shape {m.shape}")
    if not np.allclose(m[3], [0, 0, 0, 1], atol=1e-9):
        raise ValueError("last row must be [0, 0, 0, 1] (row-major, column vectors)")
    r = m[:3, :3]
    if not np.allclose(r @ r.T, np.eye(3), atol=ORTHONORMAL_ATOL) or np.linalg.det(r) < 0:
        raise ValueError("upper 3x3 must be a rotation (orthonormal, det +1); no scale or shear")
    return tuple(tuple(float(x) for x in row) for row in m)
