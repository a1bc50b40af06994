"""A first capture manifest from a folder of frames: ``usdibl capture init``.

:func:`init_manifest` picks the folder's longest frame sequence (or the one named), reads
its headers (:mod:`usdibl.capture.discover`), decides the projection (a 2:1 frame is a
lat-long, anything else a mirror ball), finds the ball in the first frame
(:mod:`usdibl.capture.ball`) and returns a version-1 manifest dict the user then edits, with
what it found and guessed in :class:`InitResult` (``notes``). A sequence with gaps is
written for its longest gap-free run (the others are named in the notes); ``frames=(a, b)``
chooses the range instead. :func:`write_manifest` writes it atomically.

``probe.encoding`` is always written: the one given, else the one the header suggests
(:func:`usdibl.capture.encodings.guess_encoding`, named in the notes); ``probe.ev_offset`` and
``probe.nd_stops`` are written only when given.
"""
from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import CaptureError
from .ball import BallFit
from .colour import WORKING_SPACE
from .discover import FrameSequence, discover

__all__ = ["InitResult", "init_manifest", "write_manifest", "LATLONG_ASPECT_TOLERANCE"]

log = logging.getLogger(__name__)

#: |width / height - 2| below which a frame is taken as a lat-long panorama (a 2:1 image
#: with odd rounding, 4097 x 2048, still counts).
LATLONG_ASPECT_TOLERANCE = 0.01


@dataclass(frozen=True)
class InitResult:
    manifest: dict
    sequence: FrameSequence
    ball: BallFit | None
    notes: tuple[str, ...] = field(default_factory=tuple)


def _pick(seqs: list[FrameSequence], folder: Path, pattern: str | None) -> FrameSequence:
    frames_like = [s for s in seqs if len(s.frames) > 1 or len(seqs) == 1]
    if pattern is not None:
        hits = [s for s in seqs if s.pattern == pattern]
        if not hits:
            raise CaptureError(f"{folder}: no sequence {pattern!r} (found: {', '.join(s.pattern for s in seqs)})")
        return hits[0]
    if not seqs:
        raise CaptureError(f"{folder}: no image files found (looked {2} folder levels down)")
    return (frames_like or seqs)[0]


def _run(seq: FrameSequence, frames: tuple[int, int] | None) -> tuple[int, int, list[str]]:
    """(first, last) frames to write and notes about what was left out."""
    notes: list[str] = []
    if frames is not None:
        a, b = frames
        have = set(seq.frames)
        missing = [f for f in range(a, b + 1) if f not in have]
        if missing:
            raise CaptureError(f"{seq.pattern}: frames {a}..{b} asked for, but {len(missing)} are missing "
                               f"(first {missing[0]})")
        return a, b, notes
    if seq.step != 1:
        raise CaptureError(f"{seq.pattern}: frames step by {seq.step}; a manifest's frames are consecutive "
                           f"(renumber the files or list them in probe.images)")
    runs, start = [], seq.frames[0]
    for prev, cur in zip(seq.frames, seq.frames[1:]):
        if cur != prev + 1:
            runs.append((start, prev))
            start = cur
    runs.append((start, seq.frames[-1]))
    best = max(runs, key=lambda r: (r[1] - r[0], -r[0]))
    if len(runs) > 1:
        notes.append(f"{seq.missing} frame(s) missing; wrote the longest complete run {best[0]}..{best[1]} of "
                     f"{len(runs)} runs: {', '.join(f'{a}-{b}' for a, b in runs[:6])}")
    return best[0], best[1], notes


def _detect(seq: FrameSequence, index: int, encoding: str | None, color_space: str) -> tuple[BallFit | None, list[str]]:
    from ..errors import FrameError
    from ..io.images import read_image
    from .ball import detect_ball

    try:
        img = read_image(seq.paths[index])
    except FrameError as e:
        return None, [f"no ball detection: {e}"]
    if encoding is not None:
        from .encodings import decode
        img = decode(img, encoding, working_space=color_space)
    try:
        fit = detect_ball(img)
    except FrameError as e:
        return None, [f"no mirror ball found in {seq.paths[index].name}: {e}; set probe.mirrorball by hand"]
    return fit, [f"mirror ball in {seq.paths[index].name}: centre ({fit.center_px[0]:.2f}, {fit.center_px[1]:.2f}) "
                 f"px, radius {fit.radius_px:.2f} px, fit residual {fit.residual_px:.3f} px over {fit.inliers} rim "
                 f"points ({100 * fit.coverage:.0f}% of the rim)", *fit.warnings]


def init_manifest(folder: str | os.PathLike, output: str | os.PathLike, *, pattern: str | None = None,
                  frames: tuple[int, int] | None = None, fps: float | None = None, projection: str | None = None,
                  color_space: str | None = None, name: str | None = None, encoding: str | None = None,
                  ev_offset: float | None = None, nd_stops: float | None = None, detect: bool = True) -> InitResult:
    """Build the manifest for the frames under ``folder``, to be written at ``output``.

    Paths in the manifest are relative to ``output``'s folder. Values not given are read from
    the files (fps, colour space) or guessed (projection), and each guess is in ``notes``.

    Raises
    ------
    CaptureError
        No images, an unknown pattern, a frame range with missing frames, or steps.
    """
    root = Path(folder)
    seq = _pick(discover(root), root, pattern)
    first, last, notes = _run(seq, frames)
    notes = [seq.describe(), *notes, *seq.notes]
    h = seq.header
    if h is None:
        raise CaptureError(f"{seq.paths[0]}: no readable header in the sequence ({'; '.join(seq.mismatched[:2])})")
    if encoding is None:
        from .encodings import guess_encoding

        encoding, why = guess_encoding(_header_colour_space(seq.paths[0]), h.is_float)
        notes.append(f"probe.encoding {encoding} ({why})")
    if not h.is_float and encoding in ("srgb", "linear"):
        notes.append(f"{h.pixel_type} pixels are display-encoded, not radiance: merge brackets "
                     f"(usdibl.capture.brackets) or set probe.encoding")
    proj = projection or ("latlong" if abs(h.width / h.height - 2.0) < LATLONG_ASPECT_TOLERANCE else "mirrorball")
    if projection is None:
        notes.append(f"projection {proj} (from the {h.width}x{h.height} frame's aspect)")
    space = color_space or h.color_space or WORKING_SPACE
    rel = os.path.relpath(root.absolute() / seq.pattern, Path(output).absolute().parent)
    probe: dict[str, Any] = {"projection": proj, "images": rel.replace(os.sep, "/"), "frames": [first, last]}
    ball = None
    if proj == "mirrorball":
        ball, found = _detect(seq, seq.frames.index(first), encoding, space) if detect else (None, [])
        notes += found
        if ball is not None:
            probe["mirrorball"] = {"center_px": [round(ball.center_px[0], 3), round(ball.center_px[1], 3)],
                                   "radius_px": round(ball.radius_px, 3), "distance_over_radius": None,
                                   "reflectance": [1.0, 1.0, 1.0]}
        else:
            probe["mirrorball"] = {"center_px": [h.width / 2, h.height / 2], "radius_px": min(h.width, h.height) / 2,
                                   "distance_over_radius": None, "reflectance": [1.0, 1.0, 1.0]}
            notes.append("probe.mirrorball is a placeholder (frame centre, half the short side): edit it")
    for key, value in (("encoding", encoding), ("ev_offset", ev_offset), ("nd_stops", nd_stops)):
        if value is not None:
            probe[key] = value
    manifest = {"usdibl_capture": 1, "name": name or root.absolute().name, "up_axis": "Y", "meters_per_unit": 1.0,
                "color_space": space, "fps": fps or h.fps, "probe": probe, "cameras": []}
    if manifest["fps"] is None:
        del manifest["fps"]
        notes.append("no frame rate in the headers: add fps (the loader assumes 25 and warns)")
    return InitResult(manifest, seq, ball, tuple(notes))


def _header_colour_space(path: Path) -> str | None:
    """The header's colour-space name as written (``oiio:ColorSpace``, OpenEXR's ``colorInteropID``), or None."""
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(os.fspath(path))
    if inp is None:
        oiio.geterror()
        return None
    try:
        value = inp.spec().getattribute("oiio:ColorSpace") or inp.spec().getattribute("colorInteropID")
    finally:
        inp.close()
    return str(value) if value else None


def write_manifest(manifest: dict, path: str | os.PathLike) -> Path:
    """Write ``manifest`` as indented JSON (UTF-8, trailing newline), atomically."""
    from ..io.staging import atomic_output

    path = Path(path)
    text = json.dumps(manifest, indent=2, allow_nan=False) + "\n"
    with atomic_output(path) as tmp:
        Path(tmp).write_text(text, encoding="utf-8")
    return path
