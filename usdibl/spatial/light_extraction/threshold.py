"""Step 1, threshold: luminance of the voxel means and the seed / region threshold tau.

``tau = threshold_factor * percentile(Y_voxel, threshold_percentile)`` (or ``threshold`` in
nits); ``Y`` with the luminance weights the volume was built with (its kernel's, by default).
"""
from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..focal.kernel import KERNEL_LUMINANCE_WEIGHTS, FocalVolume

__all__ = ["volume_weights", "voxel_luminance", "voxel_consistency", "luminance_threshold", "region_threshold"]


def volume_weights(weights: ArrayLike | None = None) -> NDArray[np.float64]:
    """The luminance weights (R, G, B) to use: ``weights``, or the focal volume's.

    The volume's luminance variance is accumulated by the native kernel with
    :data:`usdibl.spatial.focal.kernel.KERNEL_LUMINANCE_WEIGHTS`; the voxel and ray luminances
    that are compared with it must use the same weights.
    """
    return np.asarray(KERNEL_LUMINANCE_WEIGHTS if weights is None else weights, dtype=np.float64)


def voxel_luminance(volume: FocalVolume, weights: ArrayLike | None = None) -> NDArray[np.float64]:
    """Luminance of each stored voxel's mean radiance, nits (weights: :func:`volume_weights`)."""
    return volume.mean.astype(np.float64) @ volume_weights(weights)


def voxel_consistency(volume: FocalVolume, weights: ArrayLike | None = None) -> NDArray[np.float64]:
    """Photo-consistency q = mean^2 / (mean^2 + variance) = 1 / (1 + cv^2) of voxel luminance.

    1 where every ray crossing the voxel has the same luminance, f for a voxel where a share f
    of the rays sees a light and the rest sees nothing.
    """
    y = voxel_luminance(volume, weights)
    m2 = y * y
    var = np.maximum(volume.luminance_variance.astype(np.float64), 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        q = np.where(m2 + var > 0, m2 / (m2 + var), 0.0)
    return q


def luminance_threshold(volume: FocalVolume, factor: float = 100.0, percentile: float = 90.0,
                        weights: ArrayLike | None = None) -> float:
    """``factor * percentile(voxel luminance, percentile)`` (nits; 0 for an empty volume).

    The defaults are :class:`LightSettings`' (a light is two orders of magnitude above what
    most of the volume holds).
    """
    if len(volume) == 0:
        return 0.0
    y = voxel_luminance(volume, weights)
    return float(factor) * float(np.percentile(y, float(percentile)))


def region_threshold(y_all: NDArray, settings: Any) -> float:
    """tau of a volume's voxel luminances ``y_all`` (non-empty) under ``settings``."""
    if settings.threshold is not None:
        return float(settings.threshold)
    return float(settings.threshold_factor) * float(np.percentile(y_all, settings.threshold_percentile))

