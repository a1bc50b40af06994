"""Scene-linear radiance to display sRGB through OpenColorIO, for the previews.

The view: the built-in CG config's ``sRGB - Display`` / ``ACES 2.0 - SDR 100 nits (Rec.709)``.
Why this one and not ``Un-tone-mapped``: a light-probe image spans 15 to 20 stops (a sun or a
bare lamp next to a shadowed wall); the un-tone-mapped view clips everything above diffuse
white to one flat white, so the shapes of the sources, which are what a preview of a lighting
capture must show, vanish. The ACES 2.0 SDR output transform rolls highlights off smoothly
(about 1000x mid grey still has a shape) and desaturates them toward white, as a film would,
and it is the view every DCC that loads the same built-in config shows, so a preview looks as
the texture will look to the artist. The config is OCIO's own (no file, no $OCIO).

Before the view an exposure puts the median luminance of the measured pixels at
:data:`PREVIEW_KEY` (the 18% grey of a metered exposure), so a dim interior and a sunny exterior
both show their structure; the scale is returned so a sheet can say it.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from ..capture.colour import WORKING_SPACE, builtin_config, luminance_weights

__all__ = ["to_display", "auto_exposure", "DISPLAY", "VIEW", "PREVIEW_KEY"]

#: The OCIO display and view of every preview (see the module notes for why).
DISPLAY = "sRGB - Display"
VIEW = "ACES 2.0 - SDR 100 nits (Rec.709)"
#: Median luminance after the preview's exposure: 0.18, the mid grey a light meter aims for.
PREVIEW_KEY = 0.18


@lru_cache(maxsize=8)
def _processor(space: str):
    import PyOpenColorIO as ocio

    view = ocio.DisplayViewTransform(src=space, display=DISPLAY, view=VIEW)
    return builtin_config().getProcessor(view).getDefaultCPUProcessor()


def auto_exposure(images: list[np.ndarray] | np.ndarray, space: str = WORKING_SPACE,
                  key: float = PREVIEW_KEY) -> float:
    """The scale that puts the median luminance of the finite, positive pixels of ``images``
    (one image or several, one exposure for all) at ``key``; 1 where there are none."""
    stack = images if isinstance(images, list) else [images]
    w = luminance_weights(space)
    lum = np.concatenate([np.asarray(im, np.float64)[..., :3].reshape(-1, 3) @ w for im in stack]) \
        if stack else np.zeros(0)
    good = lum[np.isfinite(lum) & (lum > 0)]
    return float(key / np.median(good)) if good.size else 1.0


def to_display(image: np.ndarray, *, space: str = WORKING_SPACE, exposure: float | None = None) -> np.ndarray:
    """``(H, W, 3+)`` scene-linear radiance in ``space`` -> ``(H, W, 3)`` float32 display sRGB in
    [0, 1] (NaN/Inf and negatives shown as 0; ``exposure`` default :func:`auto_exposure`)."""
    rgb = np.asarray(image, np.float32)[..., :3]
    if rgb.ndim != 3:
        raise ValueError(f"expected an (H, W, 3) image, got shape {np.shape(image)}")
    scale = auto_exposure(rgb, space) if exposure is None else float(exposure)
    lin = np.where(np.isfinite(rgb), np.maximum(rgb, 0.0), 0.0) * np.float32(scale)
    out = np.ascontiguousarray(lin.reshape(-1, 3), dtype=np.float32)
    _processor(space).applyRGB(out)
    return np.clip(out.reshape(rgb.shape), 0.0, 1.0)
