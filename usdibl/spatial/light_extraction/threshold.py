"""Step 1, threshold: luminance of the voxel means and the seed / region threshold tau.

By default tau is chosen per scene from the data (:func:`auto_threshold`: an energy-weighted
Otsu split and the pixel gap between walls and lights in log luminance); ``threshold`` (nits)
overrides it, and ``threshold_method="percentile"`` is the old rule ``threshold_factor *
percentile(Y_voxel, threshold_percentile)``. ``Y`` with the luminance weights the volume was
built with (its kernel's, by default). :func:`choose_threshold` records how tau was chosen.
"""
from __future__ import annotations

from typing import Any, Mapping

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..focal.kernel import KERNEL_LUMINANCE_WEIGHTS, FocalVolume

__all__ = ["volume_weights", "voxel_luminance", "voxel_consistency", "luminance_threshold", "region_threshold",
           "auto_threshold", "choose_threshold", "describe_choice", "THRESHOLD_METHODS"]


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



#: Bins of the log10-luminance histograms of the automatic threshold (256 over the data's range:
#: a tenth of a decade or finer for the family's 1e-3 .. 1e5 nits).
AUTO_BINS = 256
#: A histogram bin is empty of pixels when it holds at most this share of the median bin's solid
#: angle (1e-3: the few pixels that half-cover a light's edge do not fill the gap).
VALLEY_LEVEL = 1e-3
#: The methods of :func:`choose_threshold`.
THRESHOLD_METHODS = ("auto", "percentile")


def _otsu(x: NDArray, w: NDArray, edges: NDArray) -> int:
    """Index k of the Otsu split (between-class variance maximised): classes bins < k+1, >= k+1."""
    h, _ = np.histogram(x, bins=edges, weights=w)
    c = 0.5 * (edges[1:] + edges[:-1])
    w0 = np.cumsum(h)
    w1 = w0[-1] - w0
    m0 = np.cumsum(h * c)
    with np.errstate(all="ignore"):
        sb = w0 * w1 * (m0 / w0 - (m0[-1] - m0) / w1) ** 2
    sb = np.nan_to_num(sb[:-1], nan=-1.0)
    return int(np.argmax(sb)) if sb.size else 0


def auto_threshold(y: ArrayLike, solid_angle: ArrayLike) -> tuple[float, dict[str, Any]]:
    """The luminance that separates the emitters from what they light, chosen from the data.

    Two splits of log10 luminance, both scale-free:

    1. Otsu's split of the *energy*-weighted histogram (luminance x solid angle): the lights
       carry much of the energy on few pixels, the walls the rest on most of them, so the two
       classes have comparable mass whatever the contrast;
    2. the gap: between the pixels' median (the walls fill most of the sphere; solid-angle
       weighted) and the energy mean of the upper Otsu class (the lights), the widest run of
       bins holding at most :data:`VALLEY_LEVEL` of the median bin's pixels; the threshold is
       its centre (the geometric mean of its ends). Without a gap: the Otsu split.

    Parameters
    ----------
    y, solid_angle : (N,) array_like
        Luminance (nits) and solid angle (sr) of the rays (or of voxels and a stand-in weight).

    Returns
    -------
    float, dict
        The threshold (nits; 0 when no positive luminance) and its statistics (``otsu``,
        ``wall_median``, ``light_class_mean``, ``gap`` (nits, or None), ``energy_above``,
        ``share_above``).
    """
    y = np.asarray(y, dtype=np.float64).reshape(-1)
    sa = np.asarray(solid_angle, dtype=np.float64).reshape(-1)
    ok = np.isfinite(y) & (y > 0) & np.isfinite(sa) & (sa > 0)
    if np.count_nonzero(ok) < 2 or float(np.min(y[ok])) == float(np.max(y[ok])):
        return 0.0, {"reason": "fewer than two distinct positive luminances"}
    x, w = np.log10(y[ok]), sa[ok]
    e = w * y[ok]
    edges = np.linspace(float(x.min()), float(x.max()), AUTO_BINS + 1)
    k = _otsu(x, e, edges)
    t_otsu = float(edges[k + 1])
    pix, _ = np.histogram(x, bins=edges, weights=w)
    cum = np.cumsum(pix)
    mode = int(np.searchsorted(cum, 0.5 * cum[-1]))          # the walls: the pixels' median bin
    upper = x >= t_otsu
    light_mean = float(np.sum(x[upper] * e[upper]) / np.sum(e[upper])) if upper.any() else t_otsu
    hi_bin = int(np.clip(np.searchsorted(edges, light_mean) - 1, 0, AUTO_BINS - 1))
    t, gap = t_otsu, None
    if hi_bin > mode + 1:
        empty = pix[mode + 1:hi_bin] <= VALLEY_LEVEL * pix[mode]
        best, run, start = (0, 0), 0, 0
        for i, v in enumerate(empty):
            run, start = (run + 1, start) if v else (0, i + 1)
            if v and run > best[1] - best[0]:
                best = (start, i + 1)
        if best[1] > best[0]:
            lo_e, hi_e = float(edges[mode + 1 + best[0]]), float(edges[mode + 1 + best[1]])
            t, gap = 0.5 * (lo_e + hi_e), [10 ** lo_e, 10 ** hi_e]
    value = float(10 ** t)
    above = y[ok] >= value
    stats = {"otsu": float(10 ** t_otsu), "wall_median": float(10 ** (0.5 * (edges[mode] + edges[mode + 1]))),
             "light_class_mean": float(10 ** light_mean), "gap": gap,
             "energy_above": float(np.sum(e[above]) / np.sum(e)), "share_above": float(np.sum(w[above]) / np.sum(w))}
    return value, stats


def choose_threshold(y_voxels: NDArray, settings: Any, samples: Any | None = None) -> tuple[float, dict[str, Any]]:
    """tau and how it was chosen: ``{"method", "value", "statistics"}``.

    ``settings.threshold`` (nits) wins ("given"); ``threshold_method`` "percentile" is
    ``threshold_factor x percentile(voxel luminance)``; "auto" is :func:`auto_threshold` of the
    radiance samples (luminance, solid angle) or, without samples, of the voxel luminances
    (each voxel weighted 1: the walls fill most voxels, the lights the brightest).
    """
    if settings.threshold is not None:
        return float(settings.threshold), {"method": "given", "value": float(settings.threshold), "statistics": {}}
    if settings.threshold_method == "percentile":
        tau = region_threshold(y_voxels, settings)
        return tau, {"method": "percentile", "value": tau, "statistics": {
            "factor": float(settings.threshold_factor), "percentile": float(settings.threshold_percentile)}}
    if samples is not None:
        tau, st = auto_threshold(samples.y[samples.valid], samples.sa[samples.valid])
        source = "radiance samples (luminance x solid angle)"
    else:
        tau, st = auto_threshold(y_voxels, np.ones_like(y_voxels))
        source = "voxel luminance"
    if not tau > 0:
        tau = region_threshold(y_voxels, settings)
        return tau, {"method": "percentile (auto found no split)", "value": tau, "statistics": st}
    return tau, {"method": "auto: energy-weighted Otsu split and pixel gap in log luminance", "value": tau,
                 "source": source, "statistics": st}


def describe_choice(choice: Mapping[str, Any]) -> str:
    """One line: how the threshold was chosen (for the layer's provenance)."""
    st = choice.get("statistics", {})
    line = f"{choice.get('method', '?')}: {float(choice.get('value', 0.0)):.4g} nits"
    if "otsu" in st:
        gap = st.get("gap")
        line += (f" (walls ~{st['wall_median']:.3g}, lights ~{st['light_class_mean']:.3g}, Otsu {st['otsu']:.3g}"
                 + (f", gap {gap[0]:.3g}-{gap[1]:.3g}" if gap else ", no gap") + f"; {choice.get('source', '')})")
    elif "factor" in st:
        line += f" ({st['factor']:g} x the {st['percentile']:g}th percentile of voxel luminance)"
    return line
