"""Step 4, hole filling and seams: pull-push from the observed texels, which also dilates the charts.

References
----------
Gortler, S. J., Grzeszczuk, R., Szeliski, R., Cohen, M. F. (1996). The lumigraph. SIGGRAPH.
"""
from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["pull_push"]


def pull_push(image: ArrayLike, weight: ArrayLike) -> NDArray[np.float32]:
    """Fill an image where ``weight`` is 0 from where it is positive (pull-push).

    Pull: a pyramid of 2x2 weighted means, each level's weight the sum of its children's,
    clipped to 1. Push: from the coarsest level down, every texel is blended with the
    upsampled coarser level by (1 - its clipped weight). Observed texels (weight >= 1) keep
    their value exactly; texels far from any observation get a smooth interpolation; the
    whole image is filled, so it also dilates every chart into the atlas padding.

    Parameters
    ----------
    image : (H, W, C) array_like
    weight : (H, W) array_like
        >= 0; texels with weight >= 1 are kept as they are.

    Returns
    -------
    (H, W, C) float32

    References
    ----------
    Gortler et al. (1996), the lumigraph, section 3.3 (pull-push).
    """
    img = np.asarray(image, dtype=np.float64)
    if img.ndim == 2:
        img = img[..., None]
    w = np.clip(np.asarray(weight, dtype=np.float64), 0.0, None)
    if not (w > 0).any():
        return np.zeros(img.shape, np.float32)
    levels_c = [img * np.minimum(w, 1.0)[..., None]]
    levels_w = [np.minimum(w, 1.0)]
    while max(levels_w[-1].shape) > 1:
        cw, cc = levels_w[-1], levels_c[-1]
        h, ww = cw.shape
        ph, pw = h + (h % 2), ww + (ww % 2)
        cw2 = np.zeros((ph, pw))
        cc2 = np.zeros((ph, pw, img.shape[2]))
        cw2[:h, :ww], cc2[:h, :ww] = cw, cc
        sw = cw2[0::2, 0::2] + cw2[1::2, 0::2] + cw2[0::2, 1::2] + cw2[1::2, 1::2]
        sc = cc2[0::2, 0::2] + cc2[1::2, 0::2] + cc2[0::2, 1::2] + cc2[1::2, 1::2]
        nw = np.minimum(sw, 1.0)
        # premultiplied colour at the clipped weight
        with np.errstate(invalid="ignore", divide="ignore"):
            nc = np.where(sw[..., None] > 0, sc / np.maximum(sw, 1e-300)[..., None] * nw[..., None], 0.0)
        levels_w.append(nw)
        levels_c.append(nc)
    # push
    colour = np.where(levels_w[-1][..., None] > 0, levels_c[-1] / np.maximum(levels_w[-1], 1e-300)[..., None], 0.0)
    for lev in range(len(levels_w) - 2, -1, -1):
        cw, cc = levels_w[lev], levels_c[lev]
        h, ww = cw.shape
        up = np.repeat(np.repeat(colour, 2, axis=0), 2, axis=1)[:h, :ww]
        with np.errstate(invalid="ignore", divide="ignore"):
            own = np.where(cw[..., None] > 0, cc / np.maximum(cw, 1e-300)[..., None], 0.0)
        colour = cw[..., None] * own + (1.0 - cw[..., None]) * up
    out = colour.astype(np.float32)
    keep = w >= 1.0
    out[keep] = img[keep].astype(np.float32)
    return out

