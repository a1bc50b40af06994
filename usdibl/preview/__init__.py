"""Previews: small PNGs of what a stage made, for a person who would rather look than read.

:mod:`.tone` (scene-linear -> display sRGB through OpenColorIO's ACES 2.0 SDR view),
:mod:`.layout` (tiles, rows, sheets, the focal-volume slice: pure functions on arrays),
:mod:`.write` (the one PNG writer, OpenImageIO), :mod:`.stages` (each stage's sheet, and the
glue its runner calls). Nothing here knows USD: ``usdibl preview`` (usdibl/cli/preview.py)
reads the layers through :mod:`usdibl.usd.preview_read` and hands arrays in.
"""
from __future__ import annotations

from .layout import fit, focal_slice, row, stack
from .stages import (PREVIEW_NAME, lights_sheet, pick_frames, temporal_sheet, volume_tile, write_focal_preview,
                     write_spatial_preview, write_temporal_preview)
from .tone import DISPLAY, VIEW, auto_exposure, to_display
from .write import write_png

__all__ = ["DISPLAY", "VIEW", "PREVIEW_NAME", "auto_exposure", "fit", "focal_slice", "lights_sheet", "pick_frames",
           "row", "stack", "temporal_sheet", "to_display", "volume_tile", "write_focal_preview", "write_png",
           "write_spatial_preview", "write_temporal_preview"]
