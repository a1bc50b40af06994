"""Temporal filter kernels over frames, renormalised at the sequence edges.

Kinds (``width`` N odd, half-width h = (N - 1) / 2, offsets k = -h..h):

- ``none``: the frame itself (N is ignored).
- ``box``: weights 1.
- ``triangle``: weights h + 1 - |k| (N = 3 gives 1, 2, 1 over 4).
- ``gaussian``: weights exp(-k^2 / (2 sigma^2)) with sigma = (N - 1) / 4, so the window spans
  +-2 sigma (N = 5: sigma = 1).

At the first and last frames the taps that fall outside the sequence are dropped and the rest
renormalised to sum to 1, so a constant sequence stays constant and nothing darkens at the
ends.

Causal kinds (``box-causal``, ``triangle-causal``, ``gaussian-causal``; ``--filter-causal``)
keep only the taps k = -h..0 of the same kernel, renormalised: an output frame uses its own
and past frames only (live use: nothing waits for later frames), at the price of a lag of
:func:`filter_lag` frames (the weighted mean age of the taps; 0 for the symmetric kinds).

Default: ``gaussian`` over 3 frames (:data:`DEFAULT_FILTER`; weights 0.107, 0.787, 0.107).
Chosen over a seeded family of 1000 irradiance signals (steps, real flicker, ramps, probe
motion; 0.3..6% per-frame noise; ``usdibl.bench.filter_family``, docs/bench/filter_family.md):
it has the lowest mean relative error against the true lighting, and a worst case about half
the 5-frame gaussian's, which smooths real fast flicker (a 1.0 -> 1.4 flicker came out 1.02 ->
1.22). Below about 1% noise no filter (``none``) is better still; above about 5%, wider kernels.

References
----------
Unger et al. (2013), section 4: rapid changes flicker; filter over 3-5 frames with a gaussian
or triangular kernel.
"""
from __future__ import annotations

import numpy as np

__all__ = ["FILTER_KINDS", "CAUSAL_SUFFIX", "DEFAULT_FILTER", "filter_kernel", "window_weights", "check_filter",
           "causal_kind",
           "is_causal", "filter_lag"]

#: Symmetric kinds (the ``--filter`` choices).
SYMMETRIC_KINDS = ("none", "box", "triangle", "gaussian")
#: A kind with this suffix keeps only the past half of its kernel (``--filter-causal``).
CAUSAL_SUFFIX = "-causal"
FILTER_KINDS = SYMMETRIC_KINDS + tuple(k + CAUSAL_SUFFIX for k in SYMMETRIC_KINDS[1:])
#: The default (kind, width): the lowest mean error over usdibl.bench.filter_family's seeded
#: family (see the module notes; tests/bench/test_filter_family.py checks it stays the choice).
DEFAULT_FILTER = ("gaussian", 3)


def is_causal(kind: str) -> bool:
    """Whether ``kind`` uses past frames only."""
    return kind.endswith(CAUSAL_SUFFIX)


def causal_kind(kind: str) -> str:
    """The causal variant of a symmetric kind (``none`` stays ``none``: it is causal already)."""
    check_filter(kind, 1)
    return kind if kind == "none" or is_causal(kind) else kind + CAUSAL_SUFFIX


def check_filter(kind: str, width: int) -> None:
    """Raise ValueError for an unknown kind or an even / non-positive width."""
    if kind not in FILTER_KINDS:
        raise ValueError(f"filter must be one of {', '.join(FILTER_KINDS)}, got {kind!r}")
    if kind != "none" and (int(width) != width or width < 1 or width % 2 == 0):
        raise ValueError(f"filter width must be an odd number of frames >= 1, got {width}")


def filter_kernel(kind: str, width: int) -> np.ndarray:
    """Normalised weights (N,) float64 of a kernel, centre at index N // 2 (a causal kind's
    future taps are 0)."""
    check_filter(kind, width)
    if kind == "none" or width == 1:
        return np.ones(1)
    h = (width - 1) // 2
    k = np.arange(-h, h + 1, dtype=np.float64)
    base = kind[:-len(CAUSAL_SUFFIX)] if is_causal(kind) else kind
    if base == "box":
        w = np.ones_like(k)
    elif base == "triangle":
        w = h + 1.0 - np.abs(k)
    else:
        sigma = (width - 1) / 4.0
        w = np.exp(-0.5 * (k / sigma) ** 2)
    if is_causal(kind):
        w = np.where(k <= 0, w, 0.0)
    return w / w.sum()


def filter_lag(kind: str, width: int) -> float:
    """Mean delay (frames) of a kernel: ``-sum_k w_k k`` (0 for a symmetric kernel)."""
    kernel = filter_kernel(kind, width)
    h = len(kernel) // 2
    return float(-(kernel * np.arange(-h, h + 1)).sum()) + 0.0


def window_weights(kind: str, width: int, index: int, count: int) -> dict[int, float]:
    """Weights {frame index: weight} for output frame ``index`` of ``count``, edges renormalised."""
    if not 0 <= index < count:
        raise IndexError(f"frame index {index} outside 0..{count - 1}")
    kernel = filter_kernel(kind, width)
    h = len(kernel) // 2
    taps = {index + k: float(kernel[k + h]) for k in range(-h, h + 1)
            if 0 <= index + k < count and kernel[k + h] > 0}
    total = sum(taps.values())
    return {i: w / total for i, w in taps.items()}
