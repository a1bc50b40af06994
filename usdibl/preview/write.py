"""The one PNG writer of the previews (OpenImageIO, atomic, no timestamp: reruns give the same bytes)."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..errors import OutputError

__all__ = ["write_png"]


def write_png(path: str | os.PathLike, rgb: np.ndarray) -> Path:
    """Write a display image (``(H, W, 3)`` in [0, 1], already sRGB-encoded) as an 8-bit PNG.

    Written to a temporary name beside ``path`` and renamed (never a partial file); the header
    says ``srgb_rec709_display`` (what :mod:`usdibl.preview.tone` produced).

    Raises
    ------
    OutputError
        The file cannot be written (the message names it and OpenImageIO's reason).
    """
    import OpenImageIO as oiio

    from ..io.images import one_line
    from ..io.staging import atomic_output

    path = Path(path)
    data = np.ascontiguousarray(np.round(np.clip(np.nan_to_num(rgb[..., :3]), 0, 1) * 255).astype(np.uint8))
    with atomic_output(path) as tmp:
        spec = oiio.ImageSpec(data.shape[1], data.shape[0], 3, "uint8")
        spec.attribute("oiio:ColorSpace", "srgb_rec709_display")
        spec.attribute("Software", "usdibl preview")
        out = oiio.ImageOutput.create("png")
        if out is None or not out.open(tmp, spec):
            raise OutputError(f"{path}: cannot write the preview PNG ({one_line(oiio.geterror())})")
        ok = out.write_image(data)
        err = out.geterror()
        if not (out.close() and ok):
            raise OutputError(f"{path}: cannot write the preview PNG ({one_line(err)})")
    return path
