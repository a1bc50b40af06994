"""``usdibl capture init``, ``check`` and ``merge``: the way in from a folder of frames or brackets.

``capture init FOLDER -o capture.json`` finds the frame sequence, reads fps, size and colour
from the headers, detects the mirror ball (sub-pixel circle fit with its residual) and writes
a manifest to edit. ``capture check capture.json [-o overlay.png]`` fits the ball in a frame,
warns with numbers where the manifest's ball disagrees, and draws the overlay PNG (circle,
masked rim band and blind cone, exposure histogram). ``capture merge BRACKETS... -o merged.exr``
merges exposure brackets (or camera raw) into one float32 linear EXR, written atomically, with
the merge's quality figures (:mod:`usdibl.capture.brackets`).
"""
from __future__ import annotations

import argparse
import json
import logging
import sys
from typing import Any

from ..probe.resample import DEFAULT_MASK_POLAR_DEG
from .outputs import check_output_file
from .temporal import _mask_polar  # the one --mask-polar type (same range as `usdibl temporal`)

__all__ = ["add_parsers", "EXIT_CHECK_FAILED", "MERGE_WARN_FRACTION"]

log = logging.getLogger("usdibl.cli")

#: Exit code of ``capture check --strict`` when the manifest's ball disagrees with the image.
EXIT_CHECK_FAILED = 1
#: ``capture merge`` warns when more than this fraction of the pixels is clipped in the shortest
#: bracket or ghosted: 0.1 %, about one 32x32 patch of a 1k image (a judgment, not a measurement).
MERGE_WARN_FRACTION = 0.001


def _frame_range(text: str) -> tuple[int, int]:
    try:
        a, b = (int(v) for v in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected FIRST:LAST frame numbers, got {text!r}") from None
    if b < a:
        raise argparse.ArgumentTypeError(f"last frame {b} is before the first {a}")
    return a, b


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not v > 0 or v == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return v


def _cmd_init(args: argparse.Namespace) -> int:
    from ..capture.manifest import parse_capture
    from ..capture.manifest_init import init_manifest, write_manifest
    from ..errors import CaptureError

    out = check_output_file(args.output, suffixes=(".json",))
    if out.exists() and not args.force:
        raise CaptureError(f"{out}: exists; pass --force to replace it (it may hold your edits)")
    res = init_manifest(args.folder, out, pattern=args.pattern, frames=args.frames, fps=args.fps,
                        projection=args.projection, color_space=args.color_space, name=args.name,
                        encoding=args.encoding, ev_offset=args.ev_offset, nd_stops=args.nd_stops,
                        detect=not args.no_detect)
    if not any(k in res.manifest["probe"] for k in ("encoding", "ev_offset", "nd_stops")):
        parse_capture(res.manifest, out.absolute())  # what is written loads (checked before writing)
    write_manifest(res.manifest, out)
    if args.json:
        print(json.dumps({"manifest": str(out), "sequence": res.sequence.as_dict(),
                          "ball": None if res.ball is None else res.ball.as_dict(), "notes": list(res.notes)}))
    else:
        for note in res.notes:
            print(f"  {note}")
        print(f"wrote {out} (edit it, then: usdibl capture check {out})")
    return 0


def _cmd_check(args: argparse.Namespace) -> int:
    from ..capture.ball import check_ball
    from ..capture.frames import load_probe_frame
    from ..capture.manifest import load_capture
    from ..capture.overlay import overlay_image, write_overlay
    from ..errors import CaptureError

    capture = load_capture(args.capture)
    mb = capture.probe.mirrorball
    if mb is None:
        raise CaptureError(f"{capture.path}: probe.projection is {capture.probe.projection}; capture check "
                           f"looks at mirror balls")
    out = None if args.output is None else check_output_file(args.output, suffixes=(".png",),
                                                             inputs=capture.probe.images)
    frames = capture.probe.frames
    frame = frames[0] if args.frame is None else args.frame
    if frame not in frames:
        raise CaptureError(f"{capture.path}: frame {frame} is not in the capture ({frames[0]}..{frames[-1]})")
    img, _, _ = load_probe_frame(capture, frames.index(frame))
    check = check_ball(img, mb.center_px, mb.radius_px)
    if out is not None:
        f = check.fit
        write_overlay(out, overlay_image(img, mb.center_px, mb.radius_px, distance_over_radius=mb.distance_over_radius,
                                         mask_polar_deg=args.mask_polar,
                                         fit=(f.center_px[0], f.center_px[1], f.radius_px)))
    for w in check.warnings:
        log.warning("%s frame %d: %s", capture.path, frame, w)
    if args.json:
        print(json.dumps({"capture": str(capture.path), "frame": frame, **check.as_dict(),
                          "overlay": None if out is None else str(out)}))
    else:
        f = check.fit
        print(f"frame {frame}: fitted ball centre ({f.center_px[0]:.2f}, {f.center_px[1]:.2f}) px, radius "
              f"{f.radius_px:.2f} px (residual {f.residual_px:.3f} px, {f.inliers} rim points); manifest "
              f"{'agrees' if check.ok else 'disagrees: ' + '; '.join(check.warnings)}")
        if out is not None:
            print(f"wrote {out}")
    return EXIT_CHECK_FAILED if args.strict and not check.ok else 0


def _exposure_list(text: str) -> list[float]:
    """``--exposures``: comma-separated relative exposures, each a number or a fraction (1/250)."""
    vals = []
    for part in text.split(","):
        num, _, den = part.strip().partition("/")
        try:
            v = float(num) / float(den) if den else float(num)
        except (ValueError, ZeroDivisionError):
            raise argparse.ArgumentTypeError(f"expected numbers or fractions like 1/250, "
                                             f"got {part.strip()!r}") from None
        if not v > 0 or v == float("inf"):
            raise argparse.ArgumentTypeError(f"exposures must be positive, got {part.strip()!r}")
        vals.append(v)
    return vals


def _white_balance(text: str) -> str | list[float]:
    """``--white-balance``: camera, daylight or R,G,B[,G2] gains (camera raw only)."""
    if text in ("camera", "daylight"):
        return text
    try:
        return [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected camera, daylight or R,G,B gains, got {text!r}") from None


def _cmd_merge(args: argparse.Namespace) -> int:
    import numpy as np

    from ..capture.brackets import merge_files
    from ..errors import SettingsError
    from ..io.images import write_exr

    out = check_output_file(args.output, suffixes=(".exr",), inputs=args.brackets)
    if args.exposures is not None and len(args.exposures) != len(args.brackets):
        raise SettingsError(f"--exposures gives {len(args.exposures)} values for {len(args.brackets)} brackets")
    res = merge_files(args.brackets, exposures=args.exposures, response=args.response,
                      white_balance=args.white_balance)
    bad = int(np.count_nonzero(~np.isfinite(res.radiance)))
    write_exr(out, res.radiance, attributes={"usdibl:merge": res.describe()})
    for frac, what in ((res.clipped_fraction, "clipped in the shortest bracket (radiance a lower bound)"),
                       (res.ghost_fraction, "ghosted (adjacent brackets disagree)")):
        if frac > MERGE_WARN_FRACTION:
            log.warning("%s: %.2f%% of pixels %s", out, 100 * frac, what)
    print(f"wrote {out} ({res.radiance.shape[1]}x{res.radiance.shape[0]} float32, linear per unit exposure): "
          f"{res.describe()}")
    args.json_summary = {"output": str(out.absolute()), "brackets": [str(p) for p in args.brackets],
                         "width": res.radiance.shape[1], "height": res.radiance.shape[0],
                         "exposures_from": "given" if args.exposures is not None else "metadata",
                         "non_finite": bad, **res.as_dict()}
    return 0


def _add_merge(sub: Any) -> None:
    p = sub.add_parser("merge", help="merge exposure brackets (JPEG/TIFF/PNG or camera raw) into one linear EXR",
                       description="Merge bracketed stills of one view into linear radiance (colour-hdri's "
                                   "Debevec-Malik weighted mean), write it as a float32 EXR and report the merge's "
                                   "quality: clipped and black fractions, bracket disagreement and ghosting.")
    p.add_argument("brackets", nargs="+", help="the brackets, any order (camera raw read through rawpy/LibRaw)")
    p.add_argument("-o", "--output", required=True, help="merged EXR to write (float32, atomic)")
    p.add_argument("--exposures", type=_exposure_list, default=None, metavar="E1,E2,...",
                   help="relative exposures t*(ISO/100)/N^2 in the brackets' order (numbers or fractions like "
                        "1/250); default from EXIF (raw: its metadata)")
    p.add_argument("--response", default=None,
                   help="camera response: linear, srgb, 'gamma G', a camera encoding (usdibl.capture.encodings), "
                        "or recover (from the brackets); default linear for raw, srgb otherwise")
    p.add_argument("--white-balance", type=_white_balance, default="camera", metavar="WB",
                   help="camera raw only: camera (as shot), daylight or R,G,B gains; default camera")
    p.set_defaults(func=_cmd_merge)


def _add_init(sub: Any) -> None:
    from ..capture.encodings import ENCODINGS

    p = sub.add_parser("init", help="write a manifest for a folder of frames (finds the sequence and the ball)",
                       description="Find the frame sequence under FOLDER (patterns, ranges, gaps), read fps, size and "
                                   "colour from the headers, detect the mirror ball and write a manifest to edit.")
    p.add_argument("folder", help="folder holding the frames (searched 2 levels down)")
    p.add_argument("-o", "--output", required=True, help="manifest to write (.json)")
    p.add_argument("--force", action="store_true", help="replace an existing manifest")
    p.add_argument("--pattern", default=None, help="which sequence, as listed (e.g. probe/probe.####.exr); "
                                                   "default the longest")
    p.add_argument("--frames", type=_frame_range, default=None, metavar="A:B", help="frame range; default the "
                                                                                    "longest complete run")
    p.add_argument("--fps", type=_positive_float, default=None, help="frame rate; default from the headers")
    p.add_argument("--projection", choices=["mirrorball", "latlong"], default=None,
                   help="default: latlong for 2:1 frames, else mirrorball")
    p.add_argument("--color-space", default=None, help="default from the headers (OpenColorIO name)")
    p.add_argument("--name", default=None, help="capture name; default the folder's")
    p.add_argument("--encoding", choices=list(ENCODINGS), default=None, help="camera encoding of the frames")
    p.add_argument("--ev-offset", type=float, default=None, help="stops to raise the frames by")
    p.add_argument("--nd-stops", type=float, default=None, help="ND filter in front of the lens, in stops")
    p.add_argument("--no-detect", action="store_true", help="do not look for the ball")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_init)


def _add_check(sub: Any) -> None:
    p = sub.add_parser("check", help="compare the manifest's ball with the image; draw the overlay",
                       description="Fit the ball in a frame, warn (with numbers) where the manifest disagrees, and "
                                   "write an overlay PNG: circle, masked rim band and blind cone, exposure histogram.")
    p.add_argument("capture", help="capture manifest (capture.json or its folder)")
    p.add_argument("-o", "--output", default=None, help="overlay PNG to write")
    p.add_argument("--frame", type=int, default=None, help="frame number; default the first")
    p.add_argument("--mask-polar", type=_mask_polar, default=DEFAULT_MASK_POLAR_DEG,
                   help=f"rim band polar angle (deg, in (0, 180]); default {DEFAULT_MASK_POLAR_DEG:g}")
    p.add_argument("--strict", action="store_true", help=f"exit {EXIT_CHECK_FAILED} when the ball disagrees")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_check)


def add_parsers(sub: Any) -> None:
    """Add ``capture init``, ``capture check`` and ``capture merge`` to the ``usdibl`` sub-command parser."""
    p = sub.add_parser("capture", help="the way in: manifest from a folder of frames, and its check",
                       description="usdibl capture init FOLDER -o capture.json; usdibl capture check capture.json; "
                                   "usdibl capture merge BRACKETS... -o merged.exr")
    inner = p.add_subparsers(dest="capture_command", metavar="ACTION", required=True)
    _add_init(inner)
    _add_check(inner)
    _add_merge(inner)


def main(argv: list[str] | None = None) -> int:
    """``python -m usdibl.cli.capture ...``."""
    from .app import run_standalone

    return run_standalone(add_parsers, argv)


if __name__ == "__main__":
    sys.exit(main())
