"""The surface texture files: float32 EXR, tiled, mip-mapped (OpenImageIO make_texture)."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["write_surface_texture"]


def write_surface_texture(path: str | os.PathLike, image: ArrayLike, *, channel_names: Sequence[str] | None = None,
                          tile: int = 64, compression: str = "zip") -> Path:
    """Write an HDR surface texture: float32 EXR, tiled, mip-mapped, clamp wrap, atomically.

    OpenEXR stores channels in alphabetical order: give ``channel_names`` sorted, as the
    confidence textures do, so channel indices keep their meaning.

    Level 0 is the exact input (OpenImageIO ``make_texture`` in plain texture mode, box
    filter, no highlight compensation, no NaN fixing, float32 throughout), wrap modes
    ``clamp,clamp`` as the UsdUVTexture that reads it; no timestamp, so reruns give the same
    bytes.
    """
    import OpenImageIO as oiio

    from ...io.staging import atomic_output
    from ...errors import FrameError

    img = np.ascontiguousarray(np.asarray(image, dtype=np.float32))
    if img.ndim == 2:
        img = img[..., None]
    path = Path(path)
    with atomic_output(path) as tmp:
        spec = oiio.ImageSpec(img.shape[1], img.shape[0], img.shape[2], "float")
        if channel_names:
            spec.channelnames = tuple(channel_names)
        src = oiio.ImageBuf(spec)
        src.set_pixels(oiio.ROI(), img)
        cfg = oiio.ImageSpec(img.shape[1], img.shape[0], img.shape[2], "float")
        if channel_names:
            cfg.channelnames = tuple(channel_names)
        cfg.tile_width = tile
        cfg.tile_height = tile
        cfg.attribute("compression", compression)
        cfg.attribute("maketx:filtername", "box")
        cfg.attribute("maketx:highlightcomp", 0)
        cfg.attribute("maketx:fixnan", "none")
        cfg.attribute("wrapmodes", "clamp,clamp")
        cfg.attribute("DateTime", "")
        cfg.attribute("maketx:updatemode", 0)
        cfg.attribute("maketx:fileformatname", "openexr")
        if not oiio.ImageBufAlgo.make_texture(oiio.MakeTxTexture, src, tmp, cfg):
            raise FrameError(f"{path}: cannot write texture ({oiio.geterror()})")
    return path

