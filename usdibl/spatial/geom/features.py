"""Tone mapping HDR frames to 8-bit images for SIFT features (the first step of SfM).

:func:`tonemap_for_features` exposes an HDR frame to a mid-grey key, renders it through
OpenColorIO's built-in config to a display image and normalises its local contrast.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ...capture.colour import WORKING_SPACE, luminance_weights
from ...errors import FrameError

__all__ = ["FEATURE_DISPLAY", "REC709_LUMA", "tonemap_for_features", "write_feature_png"]

#: OpenColorIO display and view used to tone-map HDR frames for feature extraction
FEATURE_DISPLAY = ("sRGB - Display", "ACES 2.0 - SDR 100 nits (Rec.709)")
#: Luma coefficients of the display image (non-linear sRGB / Rec.709 R'G'B'): ITU-R BT.709
#: defines luma with exactly these four-digit numbers, whatever the working space (the display
#: of :data:`FEATURE_DISPLAY` is fixed), so they are not the primaries' derived weights.
REC709_LUMA = np.array([0.2126, 0.7152, 0.0722], np.float32)
#: Exposure key: the frame's geometric-mean luminance is mapped to this (18% grey, the usual
#: photographic middle grey).
EXPOSURE_KEY = 0.18
#: Luminance floor of the geometric mean, working-space units: keeps black pixels out of log(0).
_LUMINANCE_FLOOR = 1e-6
#: Largest exposed value handed to the view transform: 5.5 orders of magnitude above the exposed
#: mid-grey, only there to keep huge values (a sun) finite for the transform.
_EXPOSED_MAX = 1e4
#: Added to the local standard deviation (luma units) so flat regions are not amplified into noise.
_LOCAL_SD_FLOOR = 0.01
#: Local contrast mapping: normalised luma z maps to 0.5 + 0.2 z, so +-2.5 local standard
#: deviations fill the 8-bit range.
_CONTRAST_GAIN = 0.2
#: Default Gaussian radius of the local contrast normalisation, pixels (a few SIFT scales).
LOCAL_SIGMA_PX = 6.0


def _ocio_display_processor(working_space: str):
    import PyOpenColorIO as ocio

    from ...capture.colour import builtin_config, canonical_name

    display, view = FEATURE_DISPLAY
    t = ocio.DisplayViewTransform(src=canonical_name(working_space), display=display, view=view)
    return builtin_config().getProcessor(t).getDefaultCPUProcessor()


def tonemap_for_features(image: ArrayLike, working_space: str = WORKING_SPACE,
                         local_sigma_px: float = LOCAL_SIGMA_PX) -> NDArray[np.uint8]:
    """8-bit grey image of an HDR frame for SIFT, through OpenColorIO's built-in config.

    Parameters
    ----------
    image : (H, W, 3) array_like
        Linear scene-referred RGB in ``working_space``.
    working_space : str
        OpenColorIO colour space of ``image``.
    local_sigma_px : float
        Gaussian radius of the local contrast normalisation (0: none).

    Returns
    -------
    (H, W) uint8

    Notes
    -----
    The exposure is set so the geometric mean luminance (the working space's weights) maps to
    0.18, then the built-in CG
    config's ``sRGB - Display`` / ``ACES 2.0 - SDR 100 nits (Rec.709)`` view transform makes a
    display image, whose luma is locally contrast-normalised (subtract a Gaussian local mean,
    divide by the local standard deviation), because SIFT's fixed contrast threshold finds few
    features on the smooth, low-contrast walls of interiors.
    """
    from scipy.ndimage import gaussian_filter

    img = np.asarray(image, dtype=np.float32)
    if img.ndim != 3 or img.shape[2] < 3:
        raise FrameError(f"tone mapping needs an (H, W, 3) image, got {img.shape}")
    rgb = np.nan_to_num(img[..., :3], nan=0.0, posinf=0.0, neginf=0.0)
    lum = np.maximum(rgb @ luminance_weights(working_space).astype(np.float32), _LUMINANCE_FLOOR)
    scale = EXPOSURE_KEY / float(np.exp(np.mean(np.log(lum))))
    x = np.ascontiguousarray(np.clip(rgb * scale, 0.0, _EXPOSED_MAX), dtype=np.float32)
    proc = _ocio_display_processor(working_space)
    proc.applyRGB(x.reshape(-1, 3))
    g = np.clip(x, 0.0, 1.0) @ REC709_LUMA
    if local_sigma_px > 0:
        m = gaussian_filter(g, local_sigma_px)
        sd = np.sqrt(gaussian_filter((g - m) ** 2, local_sigma_px)) + _LOCAL_SD_FLOOR
        g = np.clip(0.5 + _CONTRAST_GAIN * (g - m) / sd, 0.0, 1.0)
    return (g * 255.0 + 0.5).astype(np.uint8)


def write_feature_png(path: Path, grey: NDArray[np.uint8]) -> None:
    """Write an 8-bit grey feature image as an RGB PNG (COLMAP's reader takes it)."""
    import OpenImageIO as oiio

    rgb = np.ascontiguousarray(np.repeat(grey[..., None], 3, axis=2))
    out = oiio.ImageOutput.create(str(path))
    if out is None or not out.open(str(path), oiio.ImageSpec(rgb.shape[1], rgb.shape[0], 3, "uint8")):
        raise FrameError(f"{path}: cannot write feature image ({oiio.geterror()})")
    out.write_image(rgb)
    out.close()
