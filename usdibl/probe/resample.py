"""Footprint-filtered resampling of probe images into lat-long panoramas (native kernel).

Each output texel is the mean of S x S stratified sub-samples, each a bilinear lookup in the
source image, so the source footprint is area-averaged rather than point-sampled (a bare
bilinear lookup aliases where the probe image is denser than the output, as at a mirror
ball's centre). The rotation ``source_from_target`` maps target-frame directions into the
probe frame, so the same call unwarps into the probe's own frame (identity), into the world
(``probe_from_world``) or into another frame's probe frame (for world-aligned filtering).

Masking (mirror balls): directions with polar angle from the probe's +Z above
``mask_polar_deg`` (the rim band, default 160 degrees, and the perspective blind cone, which
is always inside the mask) are not measured. They are filled with the value on the mask
boundary at the same azimuth, blended linearly towards the boundary ring's mean as the
direction approaches -Z: continuous at the boundary, single-valued at the pole, and it
neither invents highlights nor leaves a black hole. ``valid`` reports the measured fraction
of each texel so callers can exclude or down-weight the fill.

Hold-out masks (``keep``, the share of each source pixel that is environment: 0 on the
photographer, the stand, the camera's reflection): the source is resampled premultiplied by
``keep`` and divided by the resampled ``keep``, so masked pixels carry no radiance; ``valid``
is multiplied by the resampled ``keep``, and texels with less than :data:`MIN_KEEP` of their
footprint kept are filled from the texels around them (:func:`usdibl.probe.fill.fill_holes`).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .. import _native
from ..capture.manifest import MirrorBall
from .fill import fill_holes
from .mirrorball import blind_cone_half_angle

__all__ = ["Unwarped", "unwarp_mirrorball", "resample_latlong", "remap_table", "mask_polar_for", "DEFAULT_MASK_POLAR_DEG",
           "MIN_KEEP"]

DEFAULT_MASK_POLAR_DEG = 160.0
#: Kept share of a texel's footprint below which the texel is a hole of the hold-out mask and
#: filled: at 5 % the ratio resample(L keep) / resample(keep) amplifies the bilinear leakage of
#: the masked neighbours (weight up to 1 - keep) twentyfold.
MIN_KEEP = 0.05


@dataclass(frozen=True)
class Unwarped:
    """A lat-long (H, W, 3) float32 and its measured fraction (H, W) float32 in [0, 1]."""

    image: np.ndarray
    valid: np.ndarray


def _rot(m) -> np.ndarray:
    r = np.ascontiguousarray(np.asarray(m, dtype=np.float64)[:3, :3])
    if r.shape != (3, 3):
        raise ValueError(f"source_from_target must be 3x3 (or 4x4), got {np.shape(m)}")
    return r


def mask_polar_for(ball: MirrorBall, mask_polar_deg: float = DEFAULT_MASK_POLAR_DEG) -> float:
    """The mask angle actually used: the rim band, widened to cover the blind cone."""
    blind = np.degrees(blind_cone_half_angle(ball.distance_over_radius))
    return float(min(mask_polar_deg, 180.0 - blind))


@lru_cache(maxsize=16)
def _table(src_shape: tuple[int, int], width: int, rot_bytes: bytes, projection: int, cx: float, cy: float,
           radius: float, dor: float, mask: float, supersample: int, threads: int) -> "_native.RemapTable":
    rot = np.frombuffer(rot_bytes, dtype=np.float64).reshape(3, 3).copy()
    return _native.RemapTable(src_shape[0], src_shape[1], width, max(1, width // 2), rot, projection, cx, cy,
                              radius, dor, mask, supersample, threads)


def remap_table(src_shape: tuple[int, int], width: int, *, source_from_target=np.eye(3), ball: MirrorBall | None = None,
                supersample: int = 2, mask_polar_deg: float = DEFAULT_MASK_POLAR_DEG, threads: int = 0):
    """The (cached) sparse resampling table for a source size, output width and rotation.

    Frames that share geometry and rotation (a probe on a stand) reuse one table, so the
    per-frame cost is a gather. The rotation is rounded to 1e-12 for the cache key.
    """
    rot = np.round(_rot(source_from_target), 12) + 0.0
    if ball is None:
        return _table((int(src_shape[0]), int(src_shape[1])), int(width), rot.tobytes(), 0, 0.0, 0.0, 1.0, 0.0, 180.0,
                      int(supersample), int(threads))
    return _table((int(src_shape[0]), int(src_shape[1])), int(width), rot.tobytes(), 1, float(ball.center_px[0]),
                  float(ball.center_px[1]), float(ball.radius_px), float(ball.distance_over_radius or 0.0),
                  mask_polar_for(ball, mask_polar_deg), int(supersample), int(threads))


def unwarp_mirrorball(image: np.ndarray, ball: MirrorBall, width: int, *, source_from_target=np.eye(3),
                      supersample: int = 2, mask_polar_deg: float = DEFAULT_MASK_POLAR_DEG,
                      divide_reflectance: bool = True, threads: int = 0, keep: np.ndarray | None = None) -> Unwarped:
    """Unwarp a mirror-ball image (H, W, 3) into a ``width`` x ``width/2`` lat-long.

    Parameters
    ----------
    image : ndarray (H, W, 3) float32
        Linear radiance as reflected by the ball (not yet divided by its reflectance).
    ball : MirrorBall
        Centre and radius in pixels, camera distance (None = orthographic), reflectance.
    width : int
        Output lat-long width; the height is width // 2.
    source_from_target : (3, 3) or (4, 4)
        Rotation from the output's frame to the probe frame.
    supersample : int
        Sub-samples per texel and axis (S x S per texel).
    mask_polar_deg : float
        Polar angle from the probe's +Z beyond which the ball is not trusted (rim band).
    keep : ndarray (H, W), optional
        Hold-out mask as the environment's share of each pixel (1 - the capture's mask).
    """
    img = np.ascontiguousarray(image, dtype=np.float32)
    table = remap_table(img.shape[:2], width, source_from_target=source_from_target, ball=ball,
                        supersample=supersample, mask_polar_deg=mask_polar_deg, threads=threads)
    out, valid = _apply(table, img, keep, threads)
    if divide_reflectance:
        out *= (1.0 / np.asarray(ball.reflectance, dtype=np.float32))
    return Unwarped(out, valid)


def _apply(table, img: np.ndarray, keep: np.ndarray | None, threads: int) -> tuple[np.ndarray, np.ndarray]:
    """The table applied to ``img`` and its validity; with ``keep``, masked pixels excluded."""
    if keep is None:
        return table.apply(img, threads), table.valid
    k = np.asarray(keep, dtype=np.float32)
    if k.shape != img.shape[:2]:
        raise ValueError(f"keep mask is {k.shape[1]}x{k.shape[0]} but the image is {img.shape[1]}x{img.shape[0]}")
    num = table.apply(np.ascontiguousarray(img * k[..., None]), threads)
    den = table.apply(np.ascontiguousarray(np.repeat(k[..., None], 3, axis=2)), threads)[..., 0]
    kept = den > MIN_KEEP
    out = num / np.where(kept, den, np.float32(1.0))[..., None]
    if not kept.all():
        out = fill_holes(out, kept.astype(np.float32))
    valid = (table.valid * np.clip(den, 0.0, 1.0)).astype(np.float32)
    return out.astype(np.float32, copy=False), valid


def resample_latlong(image: np.ndarray, width: int, *, source_from_target=np.eye(3), supersample: int | None = None,
                     threads: int = 0, keep: np.ndarray | None = None) -> Unwarped:
    """Resample (and rotate) a lat-long into a ``width`` x ``width/2`` lat-long.

    ``supersample`` defaults to the source-to-output size ratio (at least 2), so a large
    panorama is area-averaged rather than decimated. ``keep``: as for :func:`unwarp_mirrorball`.
    """
    img = np.ascontiguousarray(image, dtype=np.float32)
    if supersample is None:
        supersample = int(min(16, max(2, int(np.ceil(img.shape[1] / max(1, width))))))
    table = remap_table(img.shape[:2], width, source_from_target=source_from_target, supersample=supersample,
                        threads=threads)
    return Unwarped(*_apply(table, img, keep, threads))
