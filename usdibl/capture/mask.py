"""A capture's hold-out mask (``probe.mask``): read once, as the measured share of each pixel.

The mask is a grey image the size of the probe frames: 1 (white) marks what is not the
environment (the photographer, the stand, the camera's own reflection at the disc centre), 0
(black) the ball; grey is a partial cover. :func:`probe_keep` returns ``1 - mask`` per pixel
(the share that is environment), which the resampling weights every probe pixel by
(:func:`usdibl.probe.resample.unwarp_mirrorball`'s ``keep``). Any format OpenImageIO reads
(8/16-bit PNG or TIFF are normalised to [0, 1]); the first channel is used.
"""
from __future__ import annotations

import logging
import os
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..errors import CaptureError

__all__ = ["read_mask", "probe_keep"]

log = logging.getLogger(__name__)


def read_mask(path: str | os.PathLike, shape: tuple[int, int] | None = None, manifest: str = "") -> np.ndarray:
    """The keep map ``1 - mask`` (H, W) float32 in [0, 1] of a mask image.

    Raises :class:`CaptureError` naming the mask file (and the manifest field) if it cannot be
    read, holds non-finite values or differs in size from ``shape`` (height, width).
    """
    import OpenImageIO as oiio

    from ..io.images import one_line

    path = Path(path)
    where = f" (field probe.mask in {manifest})" if manifest else ""
    if not path.is_file():
        raise CaptureError(f"{path}: mask not found{where}")
    inp = oiio.ImageInput.open(os.fspath(path))
    if inp is None:
        raise CaptureError(f"{path}: cannot read the mask ({one_line(oiio.geterror()) or 'unknown format'}){where}")
    try:
        px = inp.read_image(0, 0, 0, 1, oiio.FLOAT)
    finally:
        inp.close()
    if px is None:
        raise CaptureError(f"{path}: cannot read the mask's pixels ({one_line(oiio.geterror())}){where}")
    m = np.asarray(px, dtype=np.float32).reshape(px.shape[0], px.shape[1])
    if shape is not None and m.shape != tuple(shape):
        raise CaptureError(f"{path}: the mask is {m.shape[1]}x{m.shape[0]} but the frames are {shape[1]}x{shape[0]}"
                           f"{where}")
    if not np.isfinite(m).all():
        raise CaptureError(f"{path}: the mask holds {int(np.count_nonzero(~np.isfinite(m)))} non-finite values{where}")
    keep = 1.0 - np.clip(m, 0.0, 1.0)
    log.info("%s: mask hides %.1f%% of the frame", path, 100.0 * (1.0 - float(keep.mean())))
    return keep.astype(np.float32)


@lru_cache(maxsize=4)
def _cached(path: str, mtime_ns: int, size: int, shape: tuple[int, int], manifest: str) -> np.ndarray:
    keep = read_mask(path, shape, manifest)
    keep.setflags(write=False)
    return keep


def probe_keep(capture, shape: tuple[int, int]) -> np.ndarray | None:
    """The capture's keep map for frames of ``shape`` (read once per file version), or None
    when the manifest has no ``probe.mask``."""
    path = getattr(capture.probe, "mask", None)
    if path is None:
        return None
    try:
        st = os.stat(path)
    except OSError:
        raise CaptureError(f"{path}: mask not found (field probe.mask in {capture.path})") from None
    return _cached(os.fspath(path), st.st_mtime_ns, st.st_size, (int(shape[0]), int(shape[1])), str(capture.path))
