"""Filling the texels of a lat-long that nothing measured: push-pull interpolation.

A texel of weight 1 keeps its value, a texel of weight 0 takes the weighted mean of the
coarser levels of a 2x2 pyramid of the measured texels (the "push-pull" of Gortler et al.
1996, section 3.7), and a fractional weight blends the two. Nothing is invented beyond the
measured values: the fill is a convex combination of them, so it neither adds highlights nor
leaves a black hole. Each coarser level is upsampled bilinearly (longitude wraps, latitude
clamps), so the fill has no block edges and reaches no further than the level it comes from.

References
----------
Gortler, S. J., Grzeszczuk, R., Szeliski, R., Cohen, M. F. (1996). The Lumigraph. SIGGRAPH 96.
"""
from __future__ import annotations

import numpy as np

__all__ = ["fill_holes"]


def fill_holes(image: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """``image`` (H, W, C) with its texels of ``weight`` (H, W) below 1 filled from the rest.

    Parameters
    ----------
    image : ndarray (H, W, C)
        Values; those of weight-0 texels are ignored (they may be anything finite or not).
    weight : ndarray (H, W)
        Measured share of each texel in [0, 1] (clipped).

    Returns
    -------
    numpy.ndarray
        float32 (H, W, C); all zeros where no texel has weight.
    """
    w = np.clip(np.nan_to_num(np.asarray(weight, dtype=np.float64)), 0.0, 1.0)
    img = np.asarray(image, dtype=np.float64)
    pre = np.where(w[..., None] > 0, img, 0.0) * w[..., None]
    return _push_pull(pre, w).astype(np.float32)


def _push_pull(pre: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Normalised values of a premultiplied level (``pre`` = sum of w x value, ``w`` = sum of w)."""
    h, width = w.shape
    val = pre / np.where(w > 0, w, 1.0)[..., None]
    blend = np.minimum(w, 1.0)[..., None]
    if blend.min() >= 1.0 or (h == 1 and width == 1):
        return val * (w > 0)[..., None]
    fy, fx = (2 if h > 1 else 1), (2 if width > 1 else 1)
    ph, pw = h % fy, width % fx
    pre_p = np.pad(pre, ((0, ph), (0, pw), (0, 0)), mode="edge")
    w_p = np.pad(w, ((0, ph), (0, pw)), mode="edge")
    hh, ww = pre_p.shape[0] // fy, pre_p.shape[1] // fx
    coarse = _push_pull(pre_p.reshape(hh, fy, ww, fx, -1).sum(axis=(1, 3)), w_p.reshape(hh, fy, ww, fx).sum(axis=(1, 3)))
    return blend * val + (1.0 - blend) * _upsample(coarse, fy, fx, h, width)


def _upsample(coarse: np.ndarray, fy: int, fx: int, h: int, width: int) -> np.ndarray:
    """Bilinear upsampling by (fy, fx) to (h, width): pixel centres aligned, columns wrap, rows clamp."""
    hh, ww = coarse.shape[:2]
    y = (np.arange(h) + 0.5) / fy - 0.5
    y0 = np.floor(y).astype(int)
    ty = (y - y0)[:, None, None]
    r0, r1 = np.clip(y0, 0, hh - 1), np.clip(y0 + 1, 0, hh - 1)
    rows = coarse[r0] * (1.0 - ty) + coarse[r1] * ty
    x = (np.arange(width) + 0.5) / fx - 0.5
    x0 = np.floor(x).astype(int)
    tx = (x - x0)[None, :, None]
    return rows[:, x0 % ww] * (1.0 - tx) + rows[:, (x0 + 1) % ww] * tx
