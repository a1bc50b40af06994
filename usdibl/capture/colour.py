"""Colour: conversion of input pixels to the working space through OpenColorIO's built-in CG
config, and the working space's luminance weights through colour-science.

Colour spaces are named by OpenColorIO name or colour-interop id (``lin_rec709_scene``,
``lin_ap1_scene``, ``ACEScg``, ...); both resolve through the config's aliases.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np
import PyOpenColorIO as ocio

from ..errors import ColourError

__all__ = ["builtin_config", "canonical_name", "colour_science_name", "convert", "luminance_weights",
           "LINEAR_SCENE_SPACES", "WORKING_SPACE"]

WORKING_SPACE = "lin_rec709_scene"
_BUILTIN = "cg-config-latest"
# colour-science names of the primaries behind OCIO's linear scene spaces (colour-interop id -> name)
LINEAR_SCENE_SPACES = {
    "lin_rec709_scene": "ITU-R BT.709",
    "lin_ap1_scene": "ACEScg",
    "lin_ap0_scene": "ACES2065-1",
    "lin_rec2020_scene": "ITU-R BT.2020",
    "lin_p3d65_scene": "P3-D65",
    "lin_adobergb_scene": "Adobe RGB (1998)",
}


@lru_cache(maxsize=1)
def builtin_config() -> ocio.Config:
    """OpenColorIO's built-in CG config (no file, no environment variable needed)."""
    return ocio.Config.CreateFromBuiltinConfig(_BUILTIN)


def _interop_id(cs: ocio.ColorSpace) -> str:
    get = getattr(cs, "getInteropID", None)
    return (get() if get else "") or cs.getName()


@lru_cache(maxsize=64)
def canonical_name(name: str) -> str:
    """The colour-interop id of a colour space given by name or alias, or ColourError."""
    cs = builtin_config().getColorSpace(name)
    if cs is None:
        known = ", ".join(sorted(_interop_id(c) for c in builtin_config().getColorSpaces()
                                 if c.getReferenceSpaceType() == ocio.REFERENCE_SPACE_SCENE))
        raise ColourError(f"unknown colour space {name!r} (OpenColorIO {_BUILTIN}; known: {known})")
    return _interop_id(cs)


@lru_cache(maxsize=32)
def _processor(src: str, dst: str):
    return builtin_config().getProcessor(src, dst).getDefaultCPUProcessor()


def convert(image: np.ndarray, src: str, dst: str = WORKING_SPACE) -> np.ndarray:
    """Convert a float32 (..., 3) image from ``src`` to ``dst``; a new array (input untouched)."""
    s, d = canonical_name(src), canonical_name(dst)
    img = np.array(image, dtype=np.float32, order="C", copy=True)
    if s == d:
        return img
    proc = _processor(s, d)
    flat = img.reshape(-1, 3)
    proc.applyRGB(flat)
    return flat.reshape(img.shape)


def colour_science_name(space: str) -> str | None:
    """The colour-science RGB colourspace behind a linear scene space (by OCIO name or
    colour-interop id), or None for a space that is not one of :data:`LINEAR_SCENE_SPACES`."""
    return LINEAR_SCENE_SPACES.get(canonical_name(space))


@lru_cache(maxsize=16)
def luminance_weights(space: str = WORKING_SPACE) -> np.ndarray:
    """Relative luminance weights (3,) of a linear RGB space: the Y row of its RGB-to-XYZ matrix."""
    import colour

    key = colour_science_name(space)
    if key is None:
        raise ColourError(f"no luminance weights for colour space {space!r}; use a linear scene space")
    w = np.asarray(colour.RGB_COLOURSPACES[key].matrix_RGB_to_XYZ[1], dtype=np.float64)
    w.setflags(write=False)
    return w
