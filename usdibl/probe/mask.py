"""Masked probe views: the measured share of each texel, merging views, filling the rest.

A capture's hold-out mask (the photographer, the stand, the camera's reflection at the disc
centre) makes texels of an unwarped view unmeasured like the rim band: their ``valid`` is 0
and their value carries no weight. :func:`merge_views` combines views of one environment
resampled into one frame (the frames of a moving probe, or a second ball view 90 degrees
apart: :func:`merge_two_views`), weighting each by what it measured and by how well it
resolves each direction; :func:`fill_unmeasured` fills what no view measured from the
measured texels around it (:func:`usdibl.probe.fill.fill_holes`).

The classic two-ball merge (Debevec 1998, section 7; Reinhard et al., "High Dynamic Range
Imaging", ch. 9): each view hides its own camera and the blind spot behind the ball, and a
second view 90 degrees apart sees both at 90 degrees from its axis, where the ball resolves
them well.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from .fill import fill_holes
from .latlong import latlong_directions
from .resample import Unwarped

__all__ = ["merge_views", "merge_two_views", "fill_unmeasured", "view_weight", "MIN_MEASURED"]

#: Summed weight (measured share of a texel) below which a merged texel counts as unmeasured
#: and is filled: at 1 % the ratio sum(w L) / sum(w) amplifies the bilinear leakage of a masked
#: neighbour a hundredfold.
MIN_MEASURED = 0.01


def view_weight(width: int, axis: np.ndarray) -> np.ndarray:
    """(H, W) float32 weight of a mirror-ball view whose axis (the probe's +Z, towards the
    camera) is ``axis`` in the lat-long's frame: cos^2(theta / 2) = (1 + cos theta) / 2 for a
    direction at polar angle theta from the axis.

    On the orthographic disc that is 1 - r^2: 1 at the centre, falling to 0 at the rim, where
    the ball compresses directions radially (d theta / d r = 2 / sqrt(1 - r^2)) and the
    calibration's radius error matters most.
    """
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    d = latlong_directions(width, dtype=np.float64)
    return (0.5 * (1.0 + d @ a)).astype(np.float32)


def fill_unmeasured(premultiplied: np.ndarray, measured: np.ndarray) -> np.ndarray:
    """``premultiplied / measured`` (a weighted sum of views over its weights), and where
    ``measured`` is below :data:`MIN_MEASURED`, the push-pull fill of the rest; float32."""
    m = np.asarray(measured, dtype=np.float64)
    ok = m > MIN_MEASURED
    image = np.asarray(premultiplied, dtype=np.float64) / np.where(ok, m, 1.0)[..., None]
    if ok.all():
        return image.astype(np.float32)
    return fill_holes(image, ok.astype(np.float32))


def merge_views(views: Sequence[Unwarped], axes: Sequence[np.ndarray | None] | None = None) -> Unwarped:
    """Merge lat-longs of one environment in one frame, each weighted by its ``valid`` times
    :func:`view_weight` about its axis (``None``: 1); unmeasured texels filled.

    Returns the merged image and, as ``valid``, the largest measured share of any view.
    """
    if not views:
        raise ValueError("merge_views needs at least one view")
    shape = views[0].image.shape
    if any(u.image.shape != shape for u in views):
        raise ValueError(f"views differ in size: {[u.image.shape for u in views]}")
    axes = list(axes) if axes is not None else [None] * len(views)
    if len(axes) != len(views):
        raise ValueError(f"{len(views)} views but {len(axes)} axes")
    num = np.zeros(shape, np.float64)
    den = np.zeros(shape[:2], np.float64)
    for u, axis in zip(views, axes):
        w = np.asarray(u.valid, dtype=np.float64)
        if axis is not None:
            w = w * view_weight(shape[1], axis)
        num += w[..., None] * np.where(w[..., None] > 0, u.image, 0.0)
        den += w
    valid = np.maximum.reduce([np.asarray(u.valid, dtype=np.float32) for u in views])
    return Unwarped(fill_unmeasured(num, den), valid)


def merge_two_views(a: Unwarped, b: Unwarped, a_from_target, b_from_target) -> Unwarped:
    """The two-ball merge: views ``a`` and ``b`` (each unwarped into the same target frame with
    ``source_from_target`` = ``a_from_target`` / ``b_from_target``, 3x3 or 4x4), each
    weighted by its measured share and by how close each direction is to its axis."""
    axes = [np.asarray(m, dtype=np.float64)[:3, :3][2] for m in (a_from_target, b_from_target)]  # probe +Z in target
    return merge_views([a, b], axes)
