"""Finding frame sequences in a folder, and what their files' headers say.

:func:`discover` lists the image files under a folder (the folder and up to
:data:`MAX_DEPTH` levels of sub-folders, hidden names skipped), groups them into sequences by
the last run of digits in their names (``probe.1001.exr``, ``probe_0001.exr``,
``IMG_12.jpg``), and describes each sequence: its pattern in the manifest's notation
(``probe.####.exr`` when the numbers are zero padded to one width, ``probe.%d.exr`` when they
are not), first and last frame, the step between frames, the gaps (missing frame ranges) and
what OpenImageIO reads from the headers: resolution, channels, pixel type, frame rate, colour
metadata and exposure (EXIF exposure time, f-number, ISO).

Only headers are read, never pixels; at most :data:`MAX_HEADERS` headers per sequence (the
first, the last and evenly spaced ones between), so a folder of a million frames is
described in seconds. Files whose header disagrees with the first (another size or other
channels) are named.

Colour metadata, in the order it is trusted: the file's ``oiio:ColorSpace`` (set by
OpenImageIO for formats that carry it, e.g. JPEG's sRGB); an OpenEXR ``chromaticities``
attribute matched to the primaries of a known linear space (within
:data:`CHROMATICITY_TOLERANCE`); otherwise OpenEXR's default primaries (Rec.709) for float
files and sRGB for integer files. Where the guess came from is recorded with it.
"""
from __future__ import annotations

import logging
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from ..errors import CaptureError
from .colour import LINEAR_SCENE_SPACES

__all__ = ["FrameSequence", "HeaderInfo", "discover", "read_header", "parse_frame_name", "IMAGE_EXTENSIONS",
           "MAX_DEPTH", "MAX_HEADERS", "MAX_FILES", "CHROMATICITY_TOLERANCE"]

log = logging.getLogger(__name__)

#: File extensions taken as images (lower case, without the dot): OpenImageIO's HDR and
#: camera formats and the 8/16-bit stills that brackets are shot as.
IMAGE_EXTENSIONS = frozenset({"exr", "hdr", "rgbe", "tif", "tiff", "png", "jpg", "jpeg", "dpx", "cin", "tx",
                              "dng", "cr2", "cr3", "nef", "arw", "raf", "orf", "rw2"})
#: Sub-folder levels searched below FOLDER: 2 covers ``FOLDER/probe/*.exr`` and
#: ``FOLDER/day1/probe/*.exr`` without walking a whole disk by mistake.
MAX_DEPTH = 2
#: Headers read per sequence (files): enough to find a stray size or channel layout in a
#: shoot, few enough that a million-frame folder is described in seconds.
MAX_HEADERS = 256
#: Most image files one discovery lists: 10 times the manifest's MAX_FRAMES would be a disk,
#: not a capture.
MAX_FILES = 2_000_000
#: Largest difference (CIE xy) between a file's chromaticities and a known space's primaries
#: for the file to be taken as that space: the EXR attribute is float32 (1e-7) but writers
#: round to 3 or 4 decimals.
CHROMATICITY_TOLERANCE = 2e-3
_NAME = re.compile(r"^(?P<prefix>.*?)(?P<digits>\d+)(?P<suffix>\D*)$")


@dataclass(frozen=True)
class HeaderInfo:
    """What one image file's header says (no pixels are read)."""

    path: Path
    width: int
    height: int
    channels: tuple[str, ...]
    pixel_type: str                       # OpenImageIO's name: "float", "half", "uint8", ...
    fps: float | None = None
    color_space: str | None = None        # colour-interop id (guessed, see color_source)
    color_source: str = ""
    chromaticities: tuple[float, ...] | None = None
    exposure_time: float | None = None    # seconds
    f_number: float | None = None
    iso: float | None = None
    timecode: str | None = None

    @property
    def is_float(self) -> bool:
        return self.pixel_type in ("float", "half", "double")

    def as_dict(self) -> dict:
        return {"width": self.width, "height": self.height, "channels": list(self.channels),
                "pixel_type": self.pixel_type, "fps": self.fps, "color_space": self.color_space,
                "color_source": self.color_source, "exposure_time": self.exposure_time, "f_number": self.f_number,
                "iso": self.iso, "timecode": self.timecode}


@dataclass(frozen=True)
class FrameSequence:
    """One numbered sequence (or a single file) found by :func:`discover`."""

    folder: Path                          # the folder searched; ``pattern`` is relative to it
    pattern: str
    frames: tuple[int, ...]
    paths: tuple[Path, ...]
    padding: int                          # digits of zero padding; 0 = unpadded (or no number)
    step: int = 1
    gaps: tuple[tuple[int, int], ...] = ()
    header: HeaderInfo | None = None
    mismatched: tuple[str, ...] = ()      # "name: reason" for headers that disagree with the first
    exposure_times: tuple[float, ...] = ()  # distinct EXIF exposure times among the headers read
    notes: tuple[str, ...] = field(default_factory=tuple)

    @property
    def first(self) -> int:
        return self.frames[0]

    @property
    def last(self) -> int:
        return self.frames[-1]

    @property
    def missing(self) -> int:
        """Frames missing between first and last (at the sequence's step)."""
        return sum(b - a + 1 for a, b in self.gaps) // max(self.step, 1)

    @property
    def contiguous(self) -> bool:
        return not self.gaps and self.step == 1

    @property
    def bracketed(self) -> bool:
        """Whether the headers read carry more than one exposure time (exposure brackets)."""
        return len(self.exposure_times) > 1

    def describe(self) -> str:
        """One line: pattern, range, gaps, size, colour and rate."""
        parts = [f"{self.pattern}: {len(self.frames)} file(s)"]
        if len(self.frames) > 1:
            parts.append(f"frames {self.first}..{self.last}" + (f" step {self.step}" if self.step > 1 else ""))
        if self.gaps:
            shown = ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in self.gaps[:5])
            parts.append(f"{self.missing} missing ({shown}{', ...' if len(self.gaps) > 5 else ''})")
        h = self.header
        if h is not None:
            parts.append(f"{h.width}x{h.height} {','.join(h.channels)} {h.pixel_type}")
            parts.append(f"{h.color_space or 'colour unknown'} ({h.color_source})")
            if h.fps:
                parts.append(f"{h.fps:g} fps")
        if self.bracketed:
            parts.append(f"{len(self.exposure_times)} exposure times (brackets)")
        if self.mismatched:
            parts.append(f"{len(self.mismatched)} header(s) differ: {self.mismatched[0]}")
        return "; ".join(parts)

    def as_dict(self) -> dict:
        return {"pattern": self.pattern, "frames": [self.first, self.last], "count": len(self.frames),
                "step": self.step, "gaps": [list(g) for g in self.gaps], "missing": self.missing,
                "padding": self.padding, "header": None if self.header is None else self.header.as_dict(),
                "mismatched": list(self.mismatched), "exposure_times": list(self.exposure_times),
                "notes": list(self.notes)}


def parse_frame_name(name: str) -> tuple[str, str, str, str] | None:
    """``(prefix, digits, suffix, extension)`` of an image file name, or None if it is not an
    image; ``digits`` is the last run of digits of the name without its extension ("" if none).

    >>> parse_frame_name("probe.1001.exr")
    ('probe.', '1001', '.', 'exr')
    """
    stem, dot, ext = name.rpartition(".")
    if not dot or ext.lower() not in IMAGE_EXTENSIONS or not stem:
        return None
    m = _NAME.match(stem)
    if m is None:
        return stem, "", "", ext
    return m.group("prefix"), m.group("digits"), m.group("suffix") + ".", ext


def _walk(folder: Path, depth: int = 0) -> Iterable[Path]:
    try:
        with os.scandir(folder) as it:
            entries = sorted(it, key=lambda e: e.name)
    except OSError as e:
        if depth == 0:
            raise CaptureError(f"{folder}: cannot list the folder ({e.strerror})") from None
        log.warning("%s: cannot list (%s); skipped", folder, e.strerror)
        return
    for e in entries:
        if e.name.startswith("."):
            continue
        if e.is_dir(follow_symlinks=False):
            if depth < MAX_DEPTH:
                yield from _walk(Path(e.path), depth + 1)
        elif e.is_file() and parse_frame_name(e.name) is not None:
            yield Path(e.path)


def _padding(digits: Sequence[str]) -> int | None:
    """The zero padding that writes every number as found (0 = unpadded), or None if none does."""
    widths = {len(d) for d in digits}
    if len(widths) == 1:
        return widths.pop()
    for p in (min(widths) if min(widths) > 1 else 0, 0):  # a padding of 1 is no padding
        if all(f"{int(d):0{p}d}" == d for d in digits):
            return p
    return None


def _gaps(frames: Sequence[int]) -> tuple[int, tuple[tuple[int, int], ...]]:
    """The step (gcd of the differences) and the missing inclusive ranges at that step."""
    diffs = np.diff(np.asarray(frames, dtype=np.int64))
    step = int(np.gcd.reduce(diffs)) if len(diffs) else 1
    gaps = tuple((int(a) + step, int(b) - step) for a, b, d in zip(frames, frames[1:], diffs) if d > step)
    return max(step, 1), gaps


def _group(files: Sequence[Path], folder: Path) -> dict[tuple[str, str, str, str], list[tuple[str, Path]]]:
    groups: dict[tuple[str, str, str, str], list[tuple[str, Path]]] = {}
    for p in files:
        prefix, digits, suffix, ext = parse_frame_name(p.name)  # type: ignore[misc]
        rel_dir = os.path.relpath(p.parent, folder)
        key = ("" if rel_dir == "." else rel_dir + "/", prefix if digits else p.name, suffix if digits else "",
               ext if digits else "")
        groups.setdefault(key, []).append((digits, p))
    return groups


def _sequence(folder: Path, key: tuple[str, str, str, str], members: list[tuple[str, Path]]) -> list[FrameSequence]:
    rel_dir, prefix, suffix, ext = key
    if not members[0][0]:  # names without a number: each one is its own single-frame "sequence"
        return [FrameSequence(folder, rel_dir + p.name, (1,), (p,), 0) for _, p in members]
    members = sorted(members, key=lambda m: (int(m[0]), m[0]))
    digits = [d for d, _ in members]
    frames = [int(d) for d in digits]
    notes: list[str] = []
    pad = _padding(digits)
    if len(set(frames)) != len(frames) or pad is None or "#" in prefix + suffix or "%" in prefix + suffix:
        notes.append("numbers written inconsistently (padding, duplicates) or '#'/'%' in the name: list the files "
                     "explicitly")
        pad = -1
    field_ = ("#" * pad if pad > 0 else "%d") if pad >= 0 else "*"
    step, gaps = _gaps(frames)
    return [FrameSequence(folder, f"{rel_dir}{prefix}{field_}{suffix}{ext}", tuple(frames),
                          tuple(p for _, p in members), max(pad, 0), step, gaps, notes=tuple(notes))]


def discover(folder: str | os.PathLike, *, headers: bool = True) -> list[FrameSequence]:
    """The image sequences under ``folder``, longest first (then by pattern).

    Parameters
    ----------
    folder : path-like
        The folder to search (and :data:`MAX_DEPTH` levels below it).
    headers : bool
        Read the headers (default); False only groups names.

    Raises
    ------
    CaptureError
        ``folder`` is not a folder, cannot be listed, or holds more than :data:`MAX_FILES` images.
    """
    root = Path(folder)
    if not root.is_dir():
        raise CaptureError(f"{root}: not a folder (capture init looks for image sequences in a folder)")
    files = []
    for p in _walk(root):
        files.append(p)
        if len(files) > MAX_FILES:
            raise CaptureError(f"{root}: more than {MAX_FILES} image files; point at the capture's own folder")
    seqs = [s for key, members in _group(files, root).items() for s in _sequence(root, key, members)]
    if headers:
        seqs = [_with_headers(s) for s in seqs]
    seqs.sort(key=lambda s: (-len(s.frames), s.pattern))
    for s in seqs:
        log.info("found %s", s.describe())
    return seqs


def _sampled(n: int) -> list[int]:
    if n <= MAX_HEADERS:
        return list(range(n))
    return sorted(set(np.linspace(0, n - 1, MAX_HEADERS).round().astype(int).tolist()))


def _with_headers(seq: FrameSequence) -> FrameSequence:
    from dataclasses import replace

    first: HeaderInfo | None = None
    mismatched: list[str] = []
    times: set[float] = set()
    for i in _sampled(len(seq.paths)):
        try:
            h = read_header(seq.paths[i])
        except CaptureError as e:
            mismatched.append(f"{seq.paths[i].name}: {e}")
            continue
        if h.exposure_time:
            times.add(round(h.exposure_time, 9))
        if first is None:
            first = h
        elif (h.width, h.height, h.channels) != (first.width, first.height, first.channels):
            mismatched.append(f"{h.path.name}: {h.width}x{h.height} {','.join(h.channels)} (first is "
                              f"{first.width}x{first.height} {','.join(first.channels)})")
    return replace(seq, header=first, mismatched=tuple(mismatched), exposure_times=tuple(sorted(times)))


def _attr(spec, name: str):
    a = spec.getattribute(name)
    return None if a is None or a == "" else a


def _number(value) -> float | None:
    if value is None:
        return None
    if isinstance(value, (tuple, list)):
        if len(value) == 2 and value[1]:
            return float(value[0]) / float(value[1])  # a rational
        return None
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) and v > 0 else None


def read_header(path: str | os.PathLike) -> HeaderInfo:
    """What OpenImageIO reads from one file's header (no pixels); CaptureError naming the file
    if it cannot be opened."""
    import OpenImageIO as oiio

    from ..io.images import one_line, require_regular_file

    p = Path(path)
    require_regular_file(p, "image", CaptureError)
    inp = oiio.ImageInput.open(os.fspath(p))
    if inp is None:
        raise CaptureError(f"{p}: cannot open image ({one_line(oiio.geterror()) or 'unknown format'})")
    try:
        spec = inp.spec()
    finally:
        inp.close()
    ptype = str(spec.format)
    chroma = _attr(spec, "chromaticities")
    chroma = tuple(float(v) for v in chroma) if isinstance(chroma, (tuple, list)) and len(chroma) == 8 else None
    space, source = _colour_guess(_attr(spec, "oiio:ColorSpace"), chroma, ptype)
    iso = _attr(spec, "Exif:PhotographicSensitivity") or _attr(spec, "Exif:ISOSpeedRatings")
    tc = _attr(spec, "smpte:TimeCode")
    return HeaderInfo(p, int(spec.width), int(spec.height), tuple(spec.channelnames), ptype,
                      fps=_number(_attr(spec, "FramesPerSecond")), color_space=space, color_source=source,
                      chromaticities=chroma, exposure_time=_number(_attr(spec, "ExposureTime")),
                      f_number=_number(_attr(spec, "FNumber")), iso=_number(iso),
                      timecode=None if tc is None else str(tc))


def _colour_guess(oiio_space: str | None, chroma: tuple[float, ...] | None, ptype: str) -> tuple[str | None, str]:
    """(colour-interop id or None, where it came from)."""
    from ..errors import ColourError
    from .colour import canonical_name

    if oiio_space:
        try:
            return canonical_name(str(oiio_space)), "oiio:ColorSpace"
        except ColourError:
            log.info("colour space %r of the header is unknown to OpenColorIO's built-in config", oiio_space)
    if chroma is not None:
        hit = _match_chromaticities(chroma)
        return (hit, "chromaticities") if hit else (None, f"chromaticities {tuple(round(c, 4) for c in chroma)} "
                                                          f"match no known linear space")
    if ptype in ("float", "half", "double"):
        return "lin_rec709_scene", "assumed: float pixels without colour metadata (OpenEXR's default primaries)"
    return "srgb_rec709_scene", "assumed: integer pixels without colour metadata (display-referred sRGB)"


def _match_chromaticities(chroma: Sequence[float]) -> str | None:
    import colour

    got = np.asarray(chroma, dtype=np.float64)
    for cid, name in LINEAR_SCENE_SPACES.items():   # linear spaces recognised from chromaticities
        cs = colour.RGB_COLOURSPACES[name]
        want = np.concatenate([np.asarray(cs.primaries, dtype=np.float64).ravel(),
                               np.asarray(cs.whitepoint, dtype=np.float64)])
        if np.max(np.abs(got - want)) <= CHROMATICITY_TOLERANCE:
            return cid
    return None
