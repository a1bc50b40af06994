"""Renderer textures (``--texture-format tx``): OpenImageIO's maketx beside each lat-long EXR.

:func:`make_tx` runs ``ImageBufAlgo.make_texture`` in its lat-long environment mode
(``MakeTxEnvLatl``: ``textureformat`` "LatLong Environment", ``envmap`` latlong,
``oiio:updirection`` y), float32, 64x64 tiles, box-filtered mip levels, wrap modes
"periodic,clamp", lossless zip, the source's chromaticities kept. Level 0 is maketx's
resampling to OpenImageIO's sample-border convention (the first and last texel rows on the
poles), which texture systems reading a .tx expect.

The file is OpenEXR inside (maketx ``--format exr``): maketx's TIFF output stamps every mip
level with the current time, the EXR form has one header whose ``DateTime`` is set to
:data:`TX_DATETIME`, so a rerun writes the same bytes.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

import OpenImageIO as oiio

from ..errors import FrameError, SettingsError
from .images import one_line
from .staging import atomic_output

__all__ = ["TEXTURE_FORMATS", "TX_DATETIME", "TX_LATLONG", "TX_TILE", "make_tx", "make_tx_textures", "tx_name"]

#: ``--texture-format`` values: the lat-long EXRs as written, or a maketx texture beside each.
TEXTURE_FORMATS = ("exr", "tx")
#: The header time of every .tx: fixed (maketx otherwise takes the source's modification time,
#: and a rerun would differ in that field alone); the Unix epoch, as reproducible builds use.
TX_DATETIME = "1970:01:01 00:00:00"
#: The .tx's lat-long convention (its ``usdibl:latlong``, replacing the source EXR's).
TX_LATLONG = "OpenEXR envmap latlong: first and last pixel rows on the poles (maketx), top +Y, centre column +Z"
#: Tile edge (texels): maketx's default, and the EXR textures' own (usdibl.io.images).
TX_TILE = 64


def tx_name(texture: str) -> str:
    """The .tx asset path beside an EXR asset path (``./textures/a.1001.exr`` -> ``....tx``)."""
    stem, dot, ext = texture.rpartition(".")
    return f"{stem}.tx" if dot and ext.lower() == "exr" else f"{texture}.tx"


def make_tx(source: str | os.PathLike, target: str | os.PathLike) -> Path:
    """Write ``target`` (.tx) from the lat-long EXR ``source`` atomically.

    Raises
    ------
    FrameError
        ``source`` cannot be read or maketx fails; one line naming the file, nothing left.
    """
    source, target = Path(source), Path(target)
    buf = oiio.ImageBuf(str(source))
    if not buf.read(force=True):
        raise FrameError(f"{source}: cannot read for maketx ({one_line(buf.geterror())})")
    config = oiio.ImageSpec()
    config.tile_width = config.tile_height = TX_TILE
    config.attribute("maketx:fileformatname", "openexr")
    config.attribute("maketx:filtername", "box")
    config.attribute("maketx:forcefloat", 1)
    config.attribute("wrapmodes", "periodic,clamp")
    config.attribute("compression", "zip")
    config.attribute("DateTime", TX_DATETIME)
    config.attribute("usdibl:latlong", TX_LATLONG)
    with atomic_output(target) as tmp:
        if not oiio.ImageBufAlgo.make_texture(oiio.MakeTxEnvLatl, buf, str(tmp), config):
            raise FrameError(f"{target}: maketx failed ({one_line(oiio.geterror())})")
    return target


def make_tx_textures(textures: Sequence[str], folder: str | os.PathLike, texture_format: str, *,
                     write: bool = True) -> list[str]:
    """The asset paths a layer should point at for ``texture_format``, writing each .tx.

    ``textures`` are anchored relative paths against ``folder`` (the layer's folder); a texture
    repeated (held frames) is converted once; the chromaticities travel in the header. With
    ``write`` false only the names are returned (the files are another step's).
    """
    if texture_format not in TEXTURE_FORMATS:
        raise SettingsError(f"--texture-format must be one of {', '.join(TEXTURE_FORMATS)}, got {texture_format!r}")
    if texture_format == "exr":
        return list(textures)
    folder = Path(folder)
    done: dict[str, str] = {}
    for t in textures:
        if t not in done:
            done[t] = tx_name(t)
            if write:
                make_tx(folder / t, folder / done[t])
    return [done[t] for t in textures]
