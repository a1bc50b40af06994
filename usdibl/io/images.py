"""Image I/O room: every OpenImageIO read and write of usdibl.

Reading (:func:`read_image`) decides per file what its pixels are, and says what it did:

- Only regular files are opened (a FIFO or a device never reaches OpenImageIO).
- Encoding: integer-encoded images (8/16/32-bit PNG, JPEG, TIFF, ...) are display-referred,
  not radiance, and are refused; float EXR, HDR (RGBE) and float TIFF are read.
- Channel layout, by channel name, never by position: ``R, G, B`` (any order, other channels
  such as alpha dropped); one layer ``name.R, name.G, name.B``; ``Y`` or ``Y, A`` (luminance:
  grey RGB, alpha dropped). Anything else (``X, Y, Z``, ``R, G``, unnamed data) is refused.
- Windows: pixel coordinates are display-window coordinates. Where an EXR's data window
  differs from its display window (overscan, a crop), the data are placed in the display
  window: pixels outside the display window are cropped, display pixels the file holds no
  data for are NaN, so the pixel policy (``usdibl.capture.frames``) fills and counts them.

Writing (:func:`write_exr`, :func:`write_latlong_texture`) is atomic (temporary name in the
target's folder, then rename); a failed write (full disk, file-size limit) raises one line
naming the final path and the cause and leaves nothing behind.

Every OpenImageIO error is wrapped into one line naming the path (:func:`one_line`).
"""
from __future__ import annotations

import errno
import logging
import os
import resource
import stat
from functools import lru_cache
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from .staging import atomic_output
from ..errors import FrameError, SettingsError

__all__ = ["read_image", "write_exr", "write_latlong_texture", "mip_chain", "one_line", "require_regular_file",
           "INTEGER_FORMATS", "TEXTURE_COMPRESSIONS", "ZIP_LEVELS", "configure_io_threads", "chromaticities",
           "latlong_attributes", "LATLONG_CONVENTION"]

log = logging.getLogger(__name__)

# OpenImageIO base types of integer-encoded (display-referred) pixel data
INTEGER_FORMATS = frozenset({oiio.UINT8, oiio.INT8, oiio.UINT16, oiio.INT16, oiio.UINT32, oiio.INT32,
                             oiio.UINT64, oiio.INT64})
# free bytes on a device below which a failed write is reported as "no space left" (bytes; a
# tiled texture's last compressed tile is at most a few hundred KiB, so a failure with less
# free than this is the disk filling up, not another fault)
_LOW_SPACE_BYTES = 1 << 20
#: zlib levels a texture's ZIP compression may name (``zip:N``; plain ``zip`` is OpenEXR's
#: default level, 4 in OpenEXR 3.x): 1 is fastest, 9 smallest.
ZIP_LEVELS = tuple(range(1, 10))
#: The lossless EXR compressions a lat-long texture may be written with (``usdibl bench
#: temporal`` measures what each costs and saves). Half floats are never offered: radiance
#: above 65504 (a sun) would overflow to infinity.
TEXTURE_COMPRESSIONS = ("zip", *(f"zip:{n}" for n in ZIP_LEVELS), "zips", "piz", "rle", "none")
_LAYOUTS = ("auto", "radiance", "stored")
_STORED = "stored"  # _channel_picks' note: an unrecognised layout read as stored (layout "auto")
_GREY = "grey RGB from Y"  # _channel_picks' note: a luminance-only (Y or Y, A) image read as grey
#: Folders whose first grey frame was warned about (later ones log at INFO); bounded so a
#: long-lived process reading many folders keeps warning without growing without end.
_GREY_WARNED: set[str] = set()
_GREY_WARNED_MAX = 1024
_KIND = {stat.S_IFIFO: "a FIFO (named pipe)", stat.S_IFCHR: "a character device", stat.S_IFBLK: "a block device",
         stat.S_IFSOCK: "a socket", stat.S_IFDIR: "a folder"}


def one_line(message: str) -> str:
    """Collapse a (possibly multi-line) library error message into one line: its distinct
    lines, in order, joined by "; " (OpenEXR repeats a truncated header's error per attempt)."""
    parts = [part.strip() for part in str(message).splitlines() if part.strip()]
    return "; ".join(dict.fromkeys(parts))


def require_regular_file(path: str | os.PathLike, what: str = "frame", error: type = FrameError) -> os.stat_result:
    """``os.stat`` of ``path``, or ``error`` naming it if it is missing or not a regular file.

    A FIFO would block the reader forever and ``/dev/zero`` never ends: neither is opened.
    """
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise error(f"{os.fspath(path)}: {what} not found") from None
    except OSError as e:
        raise error(f"{os.fspath(path)}: cannot read {what} ({e.strerror})") from None
    if not stat.S_ISREG(st.st_mode):
        kind = _KIND.get(stat.S_IFMT(st.st_mode), "not a regular file")
        raise error(f"{os.fspath(path)}: {what} is {kind}, not a regular file")
    return st


def read_image(path: str | os.PathLike, channels: int = 3, layout: str = "auto") -> np.ndarray:
    """Read an HDR image (EXR, HDR, float TIFF, ...) as (H, W, channels) float32.

    Parameters
    ----------
    path : path-like
        A regular file OpenImageIO can read.
    channels : int
        3 (default): RGB, chosen by channel name (see the module notes; Y and Y+A give grey
        RGB, alpha is dropped). Any other count: the file's first ``channels`` channels as
        stored (a single channel broadcast, zero-filled beyond the file's), for data images
        such as depth.
    layout : {"auto", "radiance", "stored"}
        ``radiance``: the file must hold radiance (R, G, B by name, one layer's, Y or Y+A, not
        integer encoded), else FrameError; probe frames are read so. ``auto`` (default): the
        same where the channels are named so; other layouts (usdibl's own data textures, such
        as a confidence map's ``count, mask, observed``) are read as stored, and logged.
        ``stored``: the first ``channels`` channels as stored, whatever they are (integer
        pixels too, scaled to [0, 1] by OpenImageIO).

    Returns
    -------
    numpy.ndarray
        float32 (H, W, channels) in display-window coordinates.

    Raises
    ------
    FrameError
        Naming the file: missing, not a regular file, unreadable, truncated, empty, integer
        encoded, or a channel layout that holds no radiance.
    """
    path = os.fspath(path)
    require_regular_file(path)
    inp = oiio.ImageInput.open(path)
    if inp is None:
        raise FrameError(f"{path}: cannot open image ({one_line(oiio.geterror()) or 'unknown format'})")
    try:
        spec = inp.spec()
        if spec.width <= 0 or spec.height <= 0 or spec.nchannels <= 0:
            raise FrameError(f"{path}: image has zero size ({spec.width}x{spec.height}x{spec.nchannels})")
        picks, what = _channel_picks(spec, path, channels, layout)
        if layout != "stored" and what != _STORED:
            _check_encoding(spec, path, picks)
        lo, hi = min(picks), max(picks) + 1
        pixels = inp.read_image(0, 0, lo, hi, "float")
        if pixels is None or (hasattr(pixels, "size") and pixels.size == 0):
            raise FrameError(f"{path}: truncated or corrupt image ({one_line(inp.geterror()) or 'no pixels read'})")
    finally:
        inp.close()
    err = oiio.geterror()
    if err:
        log.debug("%s: OpenImageIO reported: %s", path, one_line(err))
    arr = np.asarray(pixels, dtype=np.float32).reshape(spec.height, spec.width, hi - lo)
    if what.startswith(_GREY):
        _log_grey(path, what)
    elif what:
        log.info("%s: %s", path, what if what != _STORED else f"channels ({', '.join(spec.channelnames)}) are not "
                 "R, G, B or Y: read as stored (data, not radiance)")
    arr = _select(arr, [p - lo for p in picks], channels)
    return np.ascontiguousarray(_to_display_window(arr, spec, path))


def _log_grey(path: str, what: str) -> None:
    """A luminance-only frame read as grey: WARNING for the first such file of a folder (a
    capture's frame sequence), INFO for the rest, so a sequence warns once, not per frame."""
    folder = os.path.dirname(os.path.abspath(path))
    if folder in _GREY_WARNED:
        log.info("%s: %s", path, what)
        return
    if len(_GREY_WARNED) < _GREY_WARNED_MAX:
        _GREY_WARNED.add(folder)
    log.warning("%s: %s", path, what)


def _channel_picks(spec, path: str, channels: int, layout: str) -> tuple[list[int], str]:
    """Indices of the file's channels to read, and a note of what was done ('' when plain,
    ``_STORED`` when read as stored in ``auto`` layout).

    Plain means R, G, B as the first three channels, with at most an alpha channel after
    them (dropped, as every reader of a radiance image does).
    """
    if layout not in _LAYOUTS:
        raise ValueError(f"layout must be one of {_LAYOUTS}, got {layout!r}")
    names = list(spec.channelnames)
    stored = list(range(min(spec.nchannels, channels)))
    if channels != 3 or layout == "stored":
        return stored, ""
    index = {n: i for i, n in enumerate(names)}
    layers = sorted({n.rsplit(".", 1)[0] for n in names
                     if "." in n and all(f"{n.rsplit('.', 1)[0]}.{c}" in index for c in "RGB")})
    if all(c in index for c in "RGB"):
        picks = [index[c] for c in "RGB"]
    elif len(layers) == 1:
        picks = [index[f"{layers[0]}.{c}"] for c in "RGB"]
    elif set(names) in ({"Y"}, {"Y", "A"}):
        picks = [index["Y"]] * 3
    elif layout == "auto":
        return stored, _STORED
    else:
        raise FrameError(f"{path}: channels ({', '.join(names)}) hold no R, G, B, no single layer's .R, .G, .B "
                         f"and no Y (luminance): cannot tell which channels are radiance")
    dropped = [n for i, n in enumerate(names) if i not in picks]
    if picks == [0, 1, 2] and dropped in ([], ["A"]):
        return picks, ""
    kept = _GREY if picks[0] == picks[1] else "RGB from channels " + ", ".join(names[p] for p in picks)
    return picks, kept + (f" (dropped {', '.join(dropped)})" if dropped else "")


def _select(arr: np.ndarray, picks: list[int], channels: int) -> np.ndarray:
    if picks == list(range(arr.shape[-1])) and len(picks) == channels:
        return arr
    if len(picks) < channels:  # fewer stored channels than asked for (channels != 3)
        grey = len(picks) == 1
        if grey:
            return np.repeat(arr[..., picks[0]:picks[0] + 1], channels, axis=-1)
        return np.concatenate([arr[..., picks], np.zeros(arr.shape[:2] + (channels - len(picks),), np.float32)],
                              axis=-1)
    return arr[..., picks]


def _check_encoding(spec, path: str, picks: list[int]) -> None:
    formats = list(spec.channelformats) or [spec.format]
    used = {formats[p] if p < len(formats) and len(formats) > 1 else formats[0] for p in picks}
    ints = [f for f in used if f.basetype in INTEGER_FORMATS]
    if ints:
        raise FrameError(f"{path}: {ints[0]} integer pixels: a display-referred integer image is not radiance; "
                         f"use a float EXR, HDR or float TIFF frame")


def _to_display_window(arr: np.ndarray, spec, path: str) -> np.ndarray:
    """Place the data window inside the display window: crop overscan, NaN where no data."""
    fx, fy, fw, fh = spec.full_x, spec.full_y, spec.full_width, spec.full_height
    if (spec.x, spec.y, spec.width, spec.height) == (fx, fy, fw, fh) or fw <= 0 or fh <= 0:
        return arr
    out = np.full((fh, fw, arr.shape[-1]), np.nan, np.float32)
    x0, y0 = max(spec.x, fx), max(spec.y, fy)
    x1, y1 = min(spec.x + spec.width, fx + fw), min(spec.y + spec.height, fy + fh)
    if x1 > x0 and y1 > y0:
        out[y0 - fy:y1 - fy, x0 - fx:x1 - fx] = arr[y0 - spec.y:y1 - spec.y, x0 - spec.x:x1 - spec.x]
    inside = max(0, x1 - x0) * max(0, y1 - y0)
    log.warning("%s: data window %dx%d at (%d, %d) placed in the %dx%d display window at (%d, %d): %d data pixels "
                "outside it cropped, %d display pixels without data set to NaN (the pixel policy fills and counts "
                "them)", path, spec.width, spec.height, spec.x, spec.y, fw, fh, fx, fy,
                spec.width * spec.height - inside, fw * fh - inside)
    return out


def _write_cause(tmp: str, oiio_message: str, final: Path) -> str:
    """The cause of a failed write in words: the file-size limit, a full disk, or OpenImageIO's."""
    try:
        size = os.stat(tmp).st_size
    except OSError:
        size = -1
    soft, _ = resource.getrlimit(resource.RLIMIT_FSIZE)
    if soft != resource.RLIM_INFINITY and size >= soft:
        return f"{os.strerror(errno.EFBIG)}: the process's file-size limit (RLIMIT_FSIZE) of {soft} bytes was reached"
    try:
        vfs = os.statvfs(os.path.dirname(tmp) or ".")
        if vfs.f_bavail * vfs.f_frsize < _LOW_SPACE_BYTES:
            return f"{os.strerror(errno.ENOSPC)} ({vfs.f_bavail * vfs.f_frsize} bytes free)"
    except OSError:
        pass
    return one_line(oiio_message).replace(tmp, os.fspath(final)) or "unknown OpenImageIO error"


def write_exr(path: str | os.PathLike, image: np.ndarray, *, compression: str = "zip",
              attributes: dict[str, str] | None = None) -> Path:
    """Write a float32 scanline EXR atomically (temp name + rename). Never half-float.

    Raises
    ------
    FrameError
        One line naming ``path`` and the cause (full disk, file-size limit, ...); nothing is left.
    """
    img = np.ascontiguousarray(image, dtype=np.float32)
    if img.ndim == 2:
        img = img[..., None]
    path = Path(path)
    with atomic_output(path) as tmp:
        spec = oiio.ImageSpec(img.shape[1], img.shape[0], img.shape[2], "float")
        spec.attribute("compression", compression)
        spec.attribute("DateTime", "")  # no timestamp: a rerun writes the same bytes
        for k, v in (attributes or {}).items():
            spec.attribute(k, v)
        out = oiio.ImageOutput.create(tmp)
        if out is None or not out.open(tmp, spec):
            raise FrameError(f"{path}: cannot write ({_write_cause(tmp, oiio.geterror(), path)})")
        ok = out.write_image(img)
        err = out.geterror()
        ok = out.close() and ok
        if not ok:
            raise FrameError(f"{path}: write failed ({_write_cause(tmp, err or out.geterror(), path)})")
    return path


def mip_chain(image: np.ndarray) -> list[np.ndarray]:
    """Box-filtered mip levels down to 1x1 (OpenEXR round-down sizes), float32 (H, W, C)."""
    levels = [np.ascontiguousarray(image, dtype=np.float32)]
    while levels[-1].shape[0] > 1 or levels[-1].shape[1] > 1:
        a = levels[-1]
        h, w = a.shape[:2]
        if h > 1:
            a = 0.5 * (a[0:h - h % 2:2] + a[1:h - h % 2:2])
        if w > 1:
            a = 0.5 * (a[:, 0:w - w % 2:2] + a[:, 1:w - w % 2:2])
        levels.append(np.ascontiguousarray(a, dtype=np.float32))
    return levels


def configure_io_threads(threads: int = 0) -> int:
    """Size OpenImageIO's and OpenEXR's thread pools (``threads`` and ``exr_threads``) to
    ``threads`` (0: this machine's CPUs); returns the count set.

    OpenEXR (de)compresses the blocks of one image on its pool; with several worker
    processes each should use its share of the cores, not all of them (the default), or the
    processes oversubscribe the machine. The bytes written do not depend on it.
    """
    n = int(threads) or os.cpu_count() or 1
    if oiio.get_int_attribute("exr_threads") != n:
        oiio.attribute("exr_threads", n)
    if oiio.get_int_attribute("threads") != n:
        oiio.attribute("threads", n)
    return n


@lru_cache(maxsize=16)
def chromaticities(space: str) -> tuple[float, ...] | None:
    """OpenEXR ``chromaticities`` (red, green, blue, white x y: 8 floats) of a linear scene
    space (colour-science's primaries and white point), or None for a space not in
    :data:`usdibl.capture.colour.LINEAR_SCENE_SPACES`."""
    import colour

    from ..capture.colour import colour_science_name

    name = colour_science_name(space)
    if name is None:
        return None
    cs = colour.RGB_COLOURSPACES[name]
    return tuple(float(v) for v in np.concatenate([np.asarray(cs.primaries).reshape(-1), np.asarray(cs.whitepoint)]))


#: The lat-long convention of usdibl's textures, written into their headers (method.md section 2).
LATLONG_CONVENTION = "latlong, texel centres at ((i+0.5)/W, (j+0.5)/H), top row +Y, centre column +Z"


def latlong_attributes(colour_space: str | None = None) -> dict:
    """The header of a lat-long radiance texture: ``textureformat`` "Plain Texture", the
    convention as ``usdibl:latlong`` (:data:`LATLONG_CONVENTION`) and the ``chromaticities``
    of ``colour_space`` (default: the working space) where it is a known linear space.

    Not OpenEXR's ``envmap`` latlong: that convention puts the first and last pixel rows on the
    poles (OpenEXR's envmap definition), and OpenImageIO reads such a file with
    ``oiio:sampleborder`` 1, so its texture system would look every texel-centred texel up
    shifted (0.34 texel at row 10 of 64, measured); the ``--texture-format tx`` file is the
    environment-map form (maketx resamples to that convention and marks it).
    """
    from ..capture.colour import WORKING_SPACE

    attrs: dict = {"textureformat": "Plain Texture", "usdibl:latlong": LATLONG_CONVENTION}
    chroma = chromaticities(colour_space or WORKING_SPACE)
    if chroma is not None:
        attrs["chromaticities"] = chroma
    return attrs


def write_latlong_texture(path: str | os.PathLike, image: np.ndarray, *, compression: str = "zip",
                          attributes: dict[str, str] | None = None, tile: int = 64,
                          colour_space: str | None = None) -> Path:
    """Write a lat-long radiance texture: float32 EXR, tiled, mip-mapped, lossless.

    Level 0 is the exact input; the mip levels are 2x2 box means in float32 (OpenEXR
    round-down sizes), so no value is clipped or rounded to half. Written through
    OpenImageIO's ImageOutput (OpenEXR compresses the tiles of a level in parallel), with
    ``wrapmodes`` "periodic,clamp" for renderers' texture systems. About 2x faster than
    ``make_texture``, whose lat-long environment mode also rewrites level-0 pixels. The header
    states the lat-long convention and the chromaticities of ``colour_space`` (default the
    working space): :func:`latlong_attributes`; ``attributes`` are added after them.

    Parameters
    ----------
    compression : str
        One of :data:`TEXTURE_COMPRESSIONS` (all lossless): ``zip`` (OpenEXR's default level)
        or ``zip:1`` .. ``zip:9``, ``zips`` (on tiles the same blocks as ``zip``), ``piz``,
        ``rle`` or ``none`` (uncompressed: about 4x faster to write, a few % larger on noisy
        float radiance).

    Raises
    ------
    FrameError
        One line naming ``path`` and the cause (full disk, file-size limit, ...); nothing is left.
    SettingsError
        ``compression`` is not one of :data:`TEXTURE_COMPRESSIONS`.

    Notes
    -----
    Each level is written with one ``write_tiles`` call over the whole level, not with
    ``write_image``: OpenImageIO 3.2's ``write_image`` of a tiled EXR deadlocks in its thread
    pool when a tile write fails (ENOSPC, EFBIG), while ``write_tiles`` returns the error. The
    bytes written are the same (tested), and it is slightly faster.
    """
    if compression not in TEXTURE_COMPRESSIONS:
        raise SettingsError(f"texture compression must be one of {', '.join(TEXTURE_COMPRESSIONS)}, "
                            f"got {compression!r}")
    img = np.ascontiguousarray(image, dtype=np.float32)
    if img.ndim == 2:
        img = img[..., None]
    path = Path(path)
    header = {**latlong_attributes(colour_space), **(attributes or {})}
    with atomic_output(path) as tmp:
        out = oiio.ImageOutput.create(tmp)
        if out is None:
            raise FrameError(f"{path}: cannot write texture ({one_line(oiio.geterror())})")
        for level, data in enumerate(mip_chain(img)):
            spec = oiio.ImageSpec(data.shape[1], data.shape[0], data.shape[2], "float")
            spec.tile_width = tile
            spec.tile_height = tile
            spec.attribute("compression", compression)
            spec.attribute("wrapmodes", "periodic,clamp")
            spec.attribute("DateTime", "")  # no timestamp: a rerun writes the same bytes
            for k, v in header.items():
                if k == "chromaticities":
                    spec.attribute(k, oiio.TypeDesc("float[8]"), v)
                else:
                    spec.attribute(k, v)
            mode = "Create" if level == 0 else "AppendMIPLevel"
            if (not out.open(tmp, spec, mode)
                    or not out.write_tiles(0, data.shape[1], 0, data.shape[0], 0, 1, data)):
                err = out.geterror()
                out.close()
                raise FrameError(f"{path}: cannot write texture level {level} ({_write_cause(tmp, err, path)})")
        if not out.close():
            raise FrameError(f"{path}: cannot write texture ({_write_cause(tmp, out.geterror(), path)})")
    return path
