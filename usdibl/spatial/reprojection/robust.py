"""Step 3, per-texel robust means: weighted means with outliers in log luminance rejected."""
from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ...capture.colour import luminance_weights

__all__ = ["robust_means", "group_inliers", "bin_medians", "MAD_TO_SIGMA", "LOG_FLOOR"]

#: 1.4826 MAD estimates the standard deviation of normally distributed values (1 / Phi^-1(3/4)).
MAD_TO_SIGMA = 1.4826

#: Luminance floor before the logarithm, nits (1e-6: far below any capture's noise floor, so
#: black samples get a finite, very low log luminance).
LOG_FLOOR = 1e-6

#: Bins with fewer samples than this reject nothing (a median of two says nothing about outliers).
MIN_REJECT_SAMPLES = 3


def robust_means(keys: ArrayLike, rgb: ArrayLike, weights: ArrayLike, n_keys: int, *, reject_k: float = 3.0,
                 min_log_spread: float = 0.1, groups: ArrayLike | None = None,
                 luminance: ArrayLike | None = None) -> dict[str, NDArray]:
    """Per-key robust weighted means of RGB samples.

    Parameters
    ----------
    keys : (N,) int
        Bin of each sample, in [0, n_keys).
    rgb : (N, 3)
        Radiance.
    weights : (N,)
        Sample weights (e.g. |n . d|).
    reject_k : float
        Samples with |ln Y - median| > reject_k * max(1.4826 MAD, min_log_spread) are outliers
        (only in bins with 3 or more samples).
    groups : (N,) int, optional
        Group of each sample (capture frame): ``probes`` counts distinct groups per bin.
    luminance : (3,) array_like, optional
        Luminance weights of the working space
        (:func:`usdibl.capture.colour.luminance_weights`; default: of ``lin_rec709_scene``).

    Returns
    -------
    dict with (n_keys,) arrays ``mean`` (n_keys, 3), ``count`` (inliers), ``weight``,
    ``spread`` (1.4826 MAD of ln Y over all samples), ``variance`` (weighted, of Y, inliers),
    ``probes``, and the scalar ``rejected``.
    """
    k = np.asarray(keys, dtype=np.int64).reshape(-1)
    c = np.asarray(rgb, dtype=np.float64).reshape(-1, 3)
    w = np.asarray(weights, dtype=np.float64).reshape(-1)
    n = int(n_keys)
    out = {"mean": np.zeros((n, 3)), "count": np.zeros(n), "weight": np.zeros(n), "spread": np.zeros(n),
           "variance": np.zeros(n), "probes": np.zeros(n), "rejected": 0}
    if len(k) == 0:
        return out
    lum = luminance_weights() if luminance is None else np.asarray(luminance, dtype=np.float64)
    y = c @ lum
    ly = np.log(np.maximum(y, LOG_FLOOR))
    order = np.lexsort((ly, k))
    ks, lys = k[order], ly[order]
    uk, start, cnt = np.unique(ks, return_index=True, return_counts=True)
    med = 0.5 * (lys[start + (cnt - 1) // 2] + lys[start + cnt // 2])
    med_s = np.repeat(med, cnt)
    dev = np.abs(lys - med_s)
    order2 = np.lexsort((dev, ks))
    devs = dev[order2]
    mad = 0.5 * (devs[start + (cnt - 1) // 2] + devs[start + cnt // 2]) * MAD_TO_SIGMA
    lim = float(reject_k) * np.maximum(mad, float(min_log_spread))
    inl_s = (dev <= np.repeat(lim, cnt)) | (np.repeat(cnt, cnt) < MIN_REJECT_SAMPLES)
    inl = np.empty(len(k), bool)
    inl[order] = inl_s
    out["rejected"] = int((~inl).sum())
    wi = np.where(inl, w, 0.0)
    wsum = np.bincount(k, weights=wi, minlength=n)
    for ch in range(3):
        out["mean"][:, ch] = np.bincount(k, weights=wi * c[:, ch], minlength=n)
    good = wsum > 0
    out["mean"][good] /= wsum[good, None]
    ym = out["mean"] @ lum
    out["variance"] = np.where(good, np.bincount(k, weights=wi * (y - ym[k]) ** 2, minlength=n) /
                               np.maximum(wsum, 1e-300), 0.0)
    out["count"] = np.bincount(k, weights=inl.astype(np.float64), minlength=n)
    out["weight"] = wsum
    out["spread"][uk] = mad
    if groups is not None:
        g = np.asarray(groups, dtype=np.int64).reshape(-1)
        pair = np.unique(k * (int(g.max()) + 1) + g)
        out["probes"] = np.bincount(pair // (int(g.max()) + 1), minlength=n).astype(np.float64)
    return out


def bin_medians(keys: NDArray, vals: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    """Unique keys, their counts and the median of ``vals`` in each (keys int64, vals float64)."""
    order = np.lexsort((vals, keys))
    ks, vs = keys[order], vals[order]
    uk, start, cnt = np.unique(ks, return_index=True, return_counts=True)
    return uk, cnt, 0.5 * (vs[start + (cnt - 1) // 2] + vs[start + cnt // 2])


def group_inliers(keys: ArrayLike, rgb: ArrayLike, groups: ArrayLike, *, reject_k: float = 3.0,
                  min_log_spread: float = 0.1, luminance: ArrayLike | None = None) -> NDArray[np.bool_]:
    """Samples whose group (capture frame) agrees with the other groups in its bin.

    Per bin (a block of texels), each group's median log luminance is compared with the median
    over the bin's groups: a group further than ``reject_k`` * max(1.4826 MAD over the groups,
    ``min_log_spread``) is an outlier and all its samples in the bin are rejected (bins seen by
    fewer than :data:`MIN_REJECT_SAMPLES` groups reject nothing). A probe whose view of a
    surface passes through an occluder the model lacks sees the occluder there, not the
    surface; the probes that see the surface itself agree with each other.

    Returns
    -------
    (N,) bool: True for the samples kept.
    """
    k = np.asarray(keys, dtype=np.int64).reshape(-1)
    g = np.asarray(groups, dtype=np.int64).reshape(-1)
    if len(k) == 0:
        return np.ones(0, bool)
    lum = luminance_weights() if luminance is None else np.asarray(luminance, dtype=np.float64)
    ly = np.log(np.maximum(np.asarray(rgb, dtype=np.float64).reshape(-1, 3) @ lum, LOG_FLOOR))
    ng = int(g.max()) + 1
    pair_keys, pair_of = np.unique(k * ng + g, return_inverse=True)
    _, _, pair_med = bin_medians(pair_of.astype(np.int64), ly)
    pair_bin = pair_keys // ng
    ub, nb, bin_med = bin_medians(pair_bin, pair_med)
    at = np.searchsorted(ub, pair_bin)
    dev = np.abs(pair_med - bin_med[at])
    _, _, mad = bin_medians(pair_bin, dev)
    lim = float(reject_k) * np.maximum(mad * MAD_TO_SIGMA, float(min_log_spread))
    pair_ok = (dev <= lim[at]) | (nb[at] < MIN_REJECT_SAMPLES)
    return pair_ok[pair_of.reshape(-1)]
