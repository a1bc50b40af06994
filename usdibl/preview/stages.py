"""What each stage shows of what it made: the sheets (pure, on arrays) and the small glue the
stage runners call with their staging folder (reads the textures just written, writes one PNG).

=============  ================================================================================
stage          preview (``OUT/preview.png``)
=============  ================================================================================
temporal       the dome's first, middle and last frames side by side (one exposure for all, so
               a change of light over the shot shows as a change of brightness)
focal          the extracted lights' textures, and the horizontal slice of the focal volume
               through its brightest voxel (where the rays converged)
spatial        the lights' textures, the far-field dome, and the focal-volume slice
=============  ================================================================================

The exposure of each tile is :func:`usdibl.preview.tone.auto_exposure` (lights differ from the
dome by orders of magnitude: each light gets its own), the view OCIO's ACES 2.0 SDR
(:mod:`usdibl.preview.tone`).
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

import numpy as np

from ..capture.colour import WORKING_SPACE
from .layout import fit, focal_slice, row, stack
from .tone import auto_exposure, to_display
from .write import write_png

__all__ = ["PREVIEW_NAME", "TILE_HEIGHT", "pick_frames", "read_tiles", "temporal_sheet", "lights_sheet", "volume_tile",
           "write_temporal_preview", "write_focal_preview", "write_spatial_preview"]

#: The preview's name in a stage's output folder.
PREVIEW_NAME = "preview.png"
#: Height of a sheet's tiles (pixels): a 2:1 dome is then 256 x 128, enough to see the sun,
#: windows and lamps, and the PNG stays under ~100 KiB.
TILE_HEIGHT = 128


def pick_frames(n: int) -> list[int]:
    """Indices of the first, middle and last of ``n`` frames (fewer when ``n`` < 3)."""
    return sorted({0, (n - 1) // 2, n - 1}) if n > 0 else []


def temporal_sheet(frames: Sequence[np.ndarray], space: str = WORKING_SPACE, height: int = TILE_HEIGHT) -> np.ndarray:
    """Dome frames (lat-long radiance) side by side, tone-mapped with one exposure for all."""
    small = [_small(f, height) for f in frames]  # radiance box-averaged to the tile first
    scale = auto_exposure(small, space)
    return row([to_display(f, space=space, exposure=scale) for f in small], height)


def lights_sheet(textures: Sequence[np.ndarray], far_field: np.ndarray | None = None,
                 volume: np.ndarray | None = None, space: str = WORKING_SPACE,
                 height: int = TILE_HEIGHT) -> np.ndarray:
    """Light textures in one row (each with its own exposure), then the far-field dome and the
    focal-volume slice in the next."""
    rows = []
    if textures:
        rows.append(row([to_display(t, space=space) for t in textures], height // 2 if len(textures) > 6 else height))
    second = [to_display(x, space=space) for x in (far_field, volume) if x is not None]
    if second:
        rows.append(row(second, height))
    return stack(rows)


def volume_tile(volume, up_axis: str = "Y") -> np.ndarray:
    """The focal volume's slice through its brightest voxel (a :class:`FocalVolume`-like object
    with ``ijk``, ``mean`` and ``grid.dims``), as radiance."""
    img, _ = focal_slice(volume.ijk, volume.mean, tuple(volume.grid.dims), up=2 if up_axis == "Z" else 1)
    return img


def _small(image: np.ndarray, height: int = TILE_HEIGHT) -> np.ndarray:
    """``image`` box-averaged to at most ``height`` rows (and 8x that wide): tone mapping and
    exposure then work on the tile, never on a 16k texture."""
    return fit(image, 8 * height, height) if image.shape[0] > height or image.shape[1] > 8 * height else image


def read_tiles(paths: Sequence[str | os.PathLike]) -> list[np.ndarray]:
    """The images, each reduced to a tile as soon as it is read (one full-size image at a time)."""
    from ..io.images import read_image

    return [_small(read_image(p)) for p in paths]


def write_temporal_preview(path: str | os.PathLike, textures: Sequence[str | os.PathLike],
                           space: str = WORKING_SPACE) -> Path:
    """``path``: the first, middle and last of the dome ``textures`` (files, in frame order)."""
    picked = [textures[i] for i in pick_frames(len(textures))]
    return write_png(path, temporal_sheet(read_tiles(picked), space))


def write_focal_preview(path: str | os.PathLike, textures: Sequence[np.ndarray], volume=None,
                        up_axis: str = "Y", space: str = WORKING_SPACE) -> Path:
    """``path``: the light textures (arrays) and the focal-volume slice."""
    vol = None if volume is None else volume_tile(volume, up_axis)
    return write_png(path, lights_sheet(list(textures), None, vol, space))


def write_spatial_preview(path: str | os.PathLike, folder: str | os.PathLike, volume=None, up_axis: str = "Y",
                          space: str = WORKING_SPACE) -> Path:
    """``path``: the lights' textures (``folder/lights/*.exr``), the far field
    (``folder/textures/farfield.exr``) and the focal-volume slice."""
    folder = Path(folder)
    lights = sorted(p for p in (folder / "lights").glob("*.exr")) if (folder / "lights").is_dir() else []
    far = folder / "textures" / "farfield.exr"
    vol = None if volume is None else volume_tile(volume, up_axis)
    return write_png(path, lights_sheet(read_tiles(lights), read_tiles([far])[0] if far.is_file() else None, vol, space))
