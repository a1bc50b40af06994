"""The ``capture check`` overlay: what the stages will take from a mirror-ball frame.

:func:`overlay_image` draws, over the frame tone-mapped to sRGB (exposed so the ball's median
luminance lands at :data:`KEY` and encoded with the sRGB curve):

- the manifest's circle (green) and, when given, the fitted circle (cyan);
- the rim band and the perspective blind cone that the stages mask (reflected directions
  beyond :func:`usdibl.probe.resample.mask_polar_for`'s polar angle), tinted red;
- everything outside the ball darkened;
- an inset histogram of the ball's luminance in stops (EV, log2), bottom left, with a
  white tick at the clip level of the frame's brightest :data:`CLIP_PERCENTILE` percent.

:func:`write_overlay` writes it as an 8-bit PNG through OpenImageIO, atomically.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..errors import FrameError

__all__ = ["overlay_image", "write_overlay", "rim_mask", "KEY", "HISTOGRAM_BINS", "CLIP_PERCENTILE"]

#: Tone-mapping key: the ball's median luminance is exposed to 0.18 (middle grey) before the
#: sRGB curve, so a dim and a bright capture look alike.
KEY = 0.18
#: Bars of the exposure histogram (one per half stop over up to 32 stops).
HISTOGRAM_BINS = 64
#: Percentile of the ball's luminance marked on the histogram (its brightest pixels).
CLIP_PERCENTILE = 99.9
# overlay colours (sRGB 0..1) and blends
_MANIFEST_RGB = (0.1, 1.0, 0.2)
_FIT_RGB = (0.1, 0.9, 1.0)
_MASK_RGB = (1.0, 0.15, 0.1)
_MASK_ALPHA = 0.45
_OUTSIDE_DIM = 0.35


def rim_mask(shape: tuple[int, int], center_px: tuple[float, float], radius_px: float,
             distance_over_radius: float | None = None,
             mask_polar_deg: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(inside the disc, masked by the rim band / blind cone) boolean (H, W) maps."""
    from ..capture.manifest import MirrorBall
    from ..probe.mirrorball import mirrorball_to_world, pixel_to_disc
    from ..probe.resample import DEFAULT_MASK_POLAR_DEG, mask_polar_for

    h, w = shape
    cols, rows = np.meshgrid(np.arange(w), np.arange(h))
    x, y = pixel_to_disc(cols, rows, center_px, radius_px)
    inside = x * x + y * y <= 1.0
    d = mirrorball_to_world(np.where(inside, x, 0.0), np.where(inside, y, 0.0), distance_over_radius)
    ball = MirrorBall(tuple(center_px), float(radius_px), distance_over_radius)
    limit = mask_polar_for(ball, DEFAULT_MASK_POLAR_DEG if mask_polar_deg is None else mask_polar_deg)
    polar = np.degrees(np.arccos(np.clip(d[..., 2], -1.0, 1.0)))
    return inside, inside & (polar > limit)


def _tone(image: np.ndarray, inside: np.ndarray) -> np.ndarray:
    from .ball import luminance

    lum = luminance(image)
    ref = lum[inside & (lum > 0)] if inside.any() else lum[lum > 0]
    scale = KEY / float(np.median(ref)) if ref.size else 1.0
    lin = np.clip(np.where(np.isfinite(image), image, 0.0) * scale, 0.0, 1.0)
    return np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * np.power(lin, 1 / 2.4) - 0.055)


def _circle(rgb: np.ndarray, center_px: tuple[float, float], radius_px: float, colour: tuple[float, float, float]) -> None:
    """Draw a one-pixel circle (pixel centres within half a pixel of the radius)."""
    h, w = rgb.shape[:2]
    cols, rows = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    ring = np.abs(np.hypot(cols - center_px[0], rows - center_px[1]) - radius_px) <= 0.5
    rgb[ring] = colour


def _histogram(rgb: np.ndarray, lum: np.ndarray) -> None:
    h, w = rgb.shape[:2]
    ev = np.log2(lum[lum > 0])
    if ev.size == 0:
        return
    ph, pw = max(16, h // 5), max(32, w // 3)
    y0 = h - ph - 2
    lo, hi = float(np.floor(ev.min())), float(np.ceil(ev.max())) + 1e-6
    counts, edges = np.histogram(ev, bins=HISTOGRAM_BINS, range=(lo, hi))
    panel = rgb[y0:y0 + ph, 2:2 + pw]
    panel *= 0.25
    heights = np.round((ph - 2) * counts / max(counts.max(), 1)).astype(int)
    xs = np.linspace(0, pw, HISTOGRAM_BINS + 1).astype(int)
    for b in range(HISTOGRAM_BINS):
        if heights[b]:
            panel[ph - heights[b]:, xs[b]:max(xs[b + 1], xs[b] + 1)] = (0.85, 0.85, 0.85)
    clip = np.log2(np.percentile(lum[lum > 0], CLIP_PERCENTILE))
    cx = int(np.clip((clip - lo) / (hi - lo) * pw, 0, pw - 1))
    panel[:, cx] = (1.0, 1.0, 0.2)


def overlay_image(image: np.ndarray, center_px: tuple[float, float], radius_px: float, *,
                  distance_over_radius: float | None = None, mask_polar_deg: float | None = None,
                  fit: tuple[float, float, float] | None = None) -> np.ndarray:
    """(H, W, 3) float sRGB overlay in [0, 1] (see the module notes); ``fit`` = (x, y, r)."""
    from .ball import luminance

    img = np.asarray(image, dtype=np.float64)
    if img.ndim != 3 or img.shape[2] < 3:
        raise FrameError(f"the overlay needs an (H, W, 3) frame, got shape {img.shape}")
    img = img[..., :3]
    inside, masked = rim_mask(img.shape[:2], center_px, radius_px, distance_over_radius, mask_polar_deg)
    rgb = _tone(img, inside)
    rgb[~inside] *= _OUTSIDE_DIM
    rgb[masked] = (1 - _MASK_ALPHA) * rgb[masked] + _MASK_ALPHA * np.asarray(_MASK_RGB)
    _circle(rgb, center_px, radius_px, _MANIFEST_RGB)
    if fit is not None:
        _circle(rgb, (fit[0], fit[1]), fit[2], _FIT_RGB)
    lum = luminance(img)
    _histogram(rgb, np.where(inside, lum, 0.0))
    return np.clip(rgb, 0.0, 1.0)


def write_overlay(path: str | os.PathLike, rgb: np.ndarray) -> Path:
    """Write an sRGB overlay (H, W, 3) in [0, 1] as an 8-bit PNG, atomically."""
    import OpenImageIO as oiio

    from ..io.images import one_line
    from ..io.staging import atomic_output

    path = Path(path)
    data = np.ascontiguousarray(np.round(np.clip(rgb, 0, 1) * 255).astype(np.uint8))
    with atomic_output(path) as tmp:
        spec = oiio.ImageSpec(data.shape[1], data.shape[0], 3, "uint8")
        spec.attribute("oiio:ColorSpace", "srgb_rec709_scene")
        out = oiio.ImageOutput.create(tmp)
        if out is None or not out.open(tmp, spec):
            raise FrameError(f"{path}: cannot write the overlay ({one_line(oiio.geterror())})")
        ok = out.write_image(data)
        err = out.geterror()
        if not (out.close() and ok):
            raise FrameError(f"{path}: cannot write the overlay ({one_line(err)})")
    return path
