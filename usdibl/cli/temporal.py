"""``usdibl temporal`` and ``usdibl analyze``: the light-probe video as a time-sampled dome, and
the analysis of how simple the lighting of a capture can be.
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from typing import Any

from ..capture.colour import WORKING_SPACE
from .args import even_width, int_range, memory_check, open_unit, positive_int
from .outputs import check_output_folder

__all__ = ["add_parsers", "jsonable", "MAX_SH_ORDER", "MAX_TEMPORAL_WIDTH", "MIN_ANALYZE_WIDTH",
           "MAX_ANALYZE_WIDTH", "CUBE_NORMALS"]

log = logging.getLogger("usdibl.cli")

#: Highest SH band a flag may ask for: the temporal stage's own limit (TemporalSettings, 0..64).
MAX_SH_ORDER = 64
#: Widest lat-long texture of the temporal stage (texels): 16k, the largest HDRI panoramas in
#: common use; one float RGB texture is then 1.5 GiB, times the filter window in memory.
MAX_TEMPORAL_WIDTH = 16384
#: Narrowest analysis lat-long (texels): 4 x 2, the smallest grid with a texel per hemisphere
#: and quadrant (W = 1 has no rows at all).
MIN_ANALYZE_WIDTH = 4
#: Widest analysis lat-long (texels): 32x the default 128; beyond it the SH basis table alone
#: (order 8) passes 50 GiB and the answer no longer changes.
MAX_ANALYZE_WIDTH = 4096
#: Normals at which the analysis compares irradiance (usdibl.analyze.cube_normals: 26).
CUBE_NORMALS = 26
#: Float32 RGB texels a temporal worker keeps per frame of its filter window (bytes per texel):
#: the unwarped texture (12) and its filtered copy (12).
TEMPORAL_BYTES_PER_TEXEL = 24
#: --mask-polar bounds (degrees from the camera axis): above 0 (some of the ball is kept) and at
#: most 180 (the whole ball; a polar angle has no larger value).
MASK_POLAR_RANGE = (0.0, 180.0)


def _float_in(lo: float, hi: float, what: str, low_open: bool = False) -> Any:
    """An argparse type: a finite number in [lo, hi] (``(lo, hi]`` with ``low_open``)."""
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not (math.isfinite(v) and (v > lo if low_open else v >= lo) and v <= hi):
            raise argparse.ArgumentTypeError(f"expected {what} in {'(' if low_open else '['}{lo:g}, {hi:g}], "
                                             f"got {text!r}")
        return v

    parse.__name__ = f"number in [{lo:g}, {hi:g}]"
    return parse


def _fps_out(text: str) -> float:
    """--fps-out: frames per second in the manifest's fps range (usdibl.capture.manifest.FPS_RANGE)."""
    from ..capture.manifest import FPS_RANGE

    return _float_in(*FPS_RANGE, "frames per second (the range of a manifest's fps)")(text)


_mask_polar = _float_in(*MASK_POLAR_RANGE, "a polar angle in degrees", low_open=True)


def _temporal_memory(args: argparse.Namespace, frames: int) -> None:
    """Refuse a temporal run whose textures cannot fit in memory (estimate in the message)."""
    texels = args.width * (args.width // 2)
    window = min(args.filter_width, max(frames, 1)) + 1
    need = args.workers * window * texels * TEMPORAL_BYTES_PER_TEXEL
    memory_check(need, f"{args.workers} worker(s) x {window} frames of {args.width}x{args.width // 2} float "
                       f"textures", "--width/--filter-width/--workers")


def _check_frames_update(output: str, frames: str | None) -> None:
    """Refuse ``--frames A:B`` into an output holding other frames: the staged install replaces
    the whole output, so the frames outside A:B would be deleted."""
    from pathlib import Path

    from ..errors import OutputError
    from ..temporal.outputs import LAYER_NAME
    from ..usd.temporal_layer import existing_frames

    if frames is None:
        return
    held = existing_frames(Path(output) / LAYER_NAME)
    if held is not None and held != frames:
        raise OutputError(f"{output}: holds a temporal output of frames {held}; --frames {frames} would replace it "
                          f"with those frames only (the others deleted). Write the range to a new folder, or "
                          f"rerun the whole range into this one")


def _run_options(args: argparse.Namespace, working_space: str) -> dict:
    """run_temporal's keyword arguments of the issue-13 options, only those given (so a runner
    without them still serves the plain options)."""
    from ..temporal.sources import sources_transform

    extra: dict = {}
    if sources_transform(args.sources, working_space) is not None:
        extra["sources"] = args.sources   # run_temporal builds the transform and records it in the provenance
    if args.start_frame is not None:
        extra["start_frame"] = args.start_frame
    return extra


def _sources_arg(text: str) -> int | str:
    """``--sources``: a number 0..8 or ``auto``."""
    from ..temporal.sources import check_sources

    try:
        return check_sources(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _cmd_temporal(args: argparse.Namespace) -> int:
    from ..capture.manifest import load_capture
    from ..errors import SettingsError
    from ..temporal import TemporalSettings, run_temporal
    from ..temporal.filter import causal_kind
    from ..temporal.outputs import fps_note

    check_output_folder(args.output)
    _check_frames_update(args.output, args.frames)
    filter_kind = causal_kind(args.filter) if args.filter_causal else args.filter
    try:
        settings = TemporalSettings(width=args.width, supersample=args.supersample, filter_kind=filter_kind,
                                    filter_width=args.filter_width,
                                    sh_order=2 if args.sh_order is None else args.sh_order,
                                    pixel_policy=args.pixel_policy, working_space=args.working_space,
                                    mask_polar_deg=args.mask_polar, texture_frame=args.texture_frame,
                                    texture_compression=args.texture_compression, digest=args.digest,
                                    dome_schema=args.dome_schema, texture_format=args.texture_format)
    except ValueError as e:  # SettingsError is a ValueError; older settings classes raise the plain one
        raise SettingsError(str(e)) from None
    capture = load_capture(args.capture)
    _temporal_memory(args, len(capture.probe.frames))
    if args.frames is None:  # every frame is needed: report missing ones before any per-frame planning
        from ..capture.frames import check_frames_exist

        check_frames_exist(capture)
    result = run_temporal(capture, args.output, settings, frames=args.frames, workers=args.workers,
                          command=" ".join(["usdibl"] + sys.argv[1:]), show_progress=not args.quiet,
                          tolerance=args.tolerance, sh_order_given=args.sh_order is not None,
                          scheduler=args.scheduler, chunk_frames=args.chunk_frames, fps_out=args.fps_out,
                          **_run_options(args, settings.working_space))
    rep = result.pixel_report
    note = fps_note(capture)
    print(f"wrote {result.layer} ({len(result.frames)} frames {result.frames[0]}..{result.frames[-1]}, "
          f"{settings.width}x{settings.width // 2} textures, SH order {settings.sh_order}, "
          f"{_filter_words(settings)}; pixel policy repaired {rep.total} values; "
          f"{result.wall_seconds:.2f} s{'; ' + note if note else ''})")
    args.json_summary = {"layer": str(result.layer), "frames": len(result.frames),
                         "frame_range": [result.frames[0], result.frames[-1]], "width": settings.width,
                         "sh_order": settings.sh_order, "sh_order_given": args.sh_order is not None,
                         "filter": _filter_words(settings), "pixel_policy_repaired": rep.total,
                         "wall_seconds": round(result.wall_seconds, 3), "notes": [note] if note else []}
    return 0


def _filter_words(settings: Any) -> str:
    """The summary's filter: ``no temporal filter``, or ``KIND filter width N``."""
    if settings.filter_kind == "none":
        return "no temporal filter"
    return f"{settings.filter_kind} filter width {settings.filter_width}"


def jsonable(value: Any, path: str = "", nan_paths: list[str] | None = None) -> Any:
    """``value`` with every non-finite float replaced by ``None`` (JSON ``null``).

    ``json.dumps`` writes a bare ``NaN`` / ``Infinity`` otherwise, which no JSON parser accepts.
    The dotted paths of the replaced values are appended to ``nan_paths``.
    """
    if isinstance(value, float) and not math.isfinite(value):
        if nan_paths is not None:
            nan_paths.append(path or "<value>")
        return None
    if isinstance(value, dict):
        return {k: jsonable(v, f"{path}.{k}" if path else str(k), nan_paths) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v, f"{path}[{i}]", nan_paths) for i, v in enumerate(value)]
    if hasattr(value, "item") and getattr(value, "ndim", None) == 0:  # numpy scalars
        return jsonable(value.item(), path, nan_paths)
    return value


def _analyze_memory(args: argparse.Namespace, frames: int) -> None:
    """Refuse an analysis whose panoramas and SH basis cannot fit in memory."""
    texels = args.width * (args.width // 2)
    need = texels * (4 * frames + 8 * CUBE_NORMALS + 8 * (args.max_order + 1) ** 2)
    memory_check(need, f"{frames} luminance lat-longs of {args.width}x{args.width // 2} and the SH basis to "
                       f"order {args.max_order}", "--width/--max-order")


def _print_analysis(a: Any, as_json: bool) -> None:
    if as_json:
        d = a.as_dict()
        nans: list[str] = []
        out = jsonable({k: d[k] for k in ("dome", "held_segments", "sh_order", "spatial_model_needed", "lights",
                                          "errors", "tolerance", "details")}, nan_paths=nans)
        if nans:
            log.warning("analyze: %s not a number (written as null): %s", "value is" if len(nans) == 1 else
                        "values are", ", ".join(nans))
        print(json.dumps(out, allow_nan=False))
        return
    e = a.errors
    print(f"dome: {a.dome} ({len(a.held_segments)} held segments; error {e['dome']:.4f})")
    print(f"SH order: {a.sh_order} (irradiance error {e['sh']:.4f}) with {a.lights} compact sources extracted "
          f"(floor {e['lights']:.4f})")
    print(f"spatial model needed: {a.spatial_model_needed} (single-dome error {e['spatial']:.4f})")


def _cmd_analyze(args: argparse.Namespace) -> int:
    from ..analyze import analyze_capture
    from ..capture.manifest import load_capture

    capture = load_capture(args.capture)
    _analyze_memory(args, len(capture.probe.frames))
    analysis = analyze_capture(capture, args.tolerance, width=args.width, max_order=args.max_order)
    if getattr(args, "spatial", None):  # which lights of a spatial model vary over this take
        from .analyze_spatial import cmd_analyze_spatial

        return cmd_analyze_spatial(args, analysis, _print_analysis, jsonable)
    _print_analysis(analysis, args.json)
    return 0


def _add_temporal(sub: Any) -> None:
    p = sub.add_parser("temporal", help="HDR-video light probe -> time-sampled USD dome light",
                       description="Unwarp, filter and SH-project every probe frame and write OUT/temporal.usda "
                                   "with a DomeLight_1 whose texture, rotation and SH change every frame.")
    p.add_argument("capture", help="capture manifest (capture.json or its folder)")
    p.add_argument("-o", "--output", required=True, help="output folder (temporal.usda, textures/)")
    p.add_argument("--width", type=even_width(2, MAX_TEMPORAL_WIDTH), default=1024,
                   help="lat-long width W (height W/2); default 1024")
    p.add_argument("--supersample", type=positive_int, default=2, help="sub-samples per texel and axis; default 2")
    p.add_argument("--filter", choices=["none", "box", "triangle", "gaussian"], default="gaussian",
                   help="temporal filter; default gaussian over 3 frames: the lowest mean error over a seeded "
                        "family of real changes and 0.3-6%% noise (docs/bench/filter_family.md); none is better "
                        "below ~1%% noise, wider kernels above ~5%%")
    p.add_argument("--filter-width", type=positive_int, default=3, help="odd number of frames; default 3")
    p.add_argument("--filter-causal", action="store_true",
                   help="past frames only (live use): the kernel's taps at and before each frame, renormalised; "
                        "lags by usdibl.temporal.filter.filter_lag frames (gaussian 3: 0.12, gaussian 5: 0.50)")
    p.add_argument("--sources", type=_sources_arg, default=None, metavar="N|auto",
                   help="extract up to N compact sources (sun, lamps) per frame as DistantLights (auto: every "
                        "one found, at most 8); the dome texture and SH hold the remainder")
    p.add_argument("--start-frame", type=float, default=None, metavar="F",
                   help="shot frame the capture's first frame lands on: time code = F + (frame - first) * "
                        "rate (rate = --fps-out / capture fps, or 1)")
    p.add_argument("--sh-order", type=int_range(0, MAX_SH_ORDER), default=None,
                   help="highest SH band; default 2 (9 coefficients), or the lowest meeting --tolerance")
    p.add_argument("--tolerance", type=open_unit, default=None,
                   help="model only what the capture requires: static dome or held segments and the SH order, "
                        "within this relative irradiance error in (0, 1) (see usdibl analyze)")
    p.add_argument("--frames", default=None, help="A:B inclusive frame range; default all")
    p.add_argument("--workers", type=positive_int, default=1, help="processes for frames; default 1")
    p.add_argument("--pixel-policy", choices=["repair", "keep-negative", "reject"], default="repair",
                   help="NaN/Inf/negative pixels: repair (NaN/Inf from neighbours, negatives to 0; counted), "
                        "keep-negative, or reject; default repair")
    p.add_argument("--working-space", default=WORKING_SPACE, help=f"working colour space; default {WORKING_SPACE}")
    p.add_argument("--mask-polar", type=_mask_polar, default=160.0,
                   help="mirror ball: polar angle (deg) from the camera axis beyond which pixels are filled; default 160")
    p.add_argument("--texture-frame", choices=["probe", "world"], default="probe",
                   help="textures in each frame's probe frame with the dome rotated by the pose (default), "
                        "or world-aligned with no rotation")
    p.add_argument("--texture-compression", choices=["zip", "zips", "piz", "rle", "none"], default="zip",
                   help="lossless EXR compression of the textures; default zip (none is 4x faster to write, "
                        "1.6x larger)")
    p.add_argument("--dome-schema", choices=["DomeLight_1", "DomeLight"], default="DomeLight_1",
                   help="DomeLight_1 (USD 23.11+: poleAxis authored, 'Z' on a Z-up stage) or the plain DomeLight "
                        "for older packages (its pole is always its local +Y; the orientation goes in its xform); "
                        "both light the same (docs/method.md section 4.1); default DomeLight_1")
    p.add_argument("--texture-format", choices=["exr", "tx"], default="exr",
                   help="exr: the float32 tiled, mip-mapped lat-long EXRs; tx: also a maketx texture beside each "
                        "(lat-long environment map, periodic/clamp wrap, float32) and the layer points at the .tx, "
                        "for renderers reading through OpenImageIO's texture system (texel-centre readers such as "
                        "usdibl_hydra should get exr: docs/method.md 4.1); default exr")
    p.add_argument("--digest", choices=["blake2b", "none"], default="blake2b",
                   help="source-frame digest in the provenance: blake2b of each frame file (default; reads "
                        "the file twice, ~60 ms a 26 MB frame) or none (recorded as not digested)")
    # --- scaling (usdibl.distributed, docs/scaling.md) ---
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="run the chunks on a Dask scheduler's workers (capture and OUT on shared storage)")
    p.add_argument("--chunk-frames", type=positive_int, default=None, metavar="N",
                   help="write each N frames as a value-clip layer, stitched into temporal.usda (resumable)")
    p.add_argument("--fps-out", type=_fps_out, default=None, metavar="F",
                   help="write the layer at the shot's rate: time code = frame * F / capture fps, "
                        "timeCodesPerSecond F")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_temporal)


def _add_analyze(sub: Any) -> None:
    p = sub.add_parser("analyze", help="decide how simple the lighting of a capture can be",
                       description="From the data: static or time-sampled dome (held segments), the lowest SH "
                                   "order, how many compact sources to extract, and whether the spatial model "
                                   "is needed, each with the relative irradiance error it costs.")
    p.add_argument("capture", help="capture manifest (capture.json or its folder)")
    p.add_argument("--tolerance", type=open_unit, default=0.05,
                   help="relative irradiance error in (0, 1); default 0.05")
    p.add_argument("--width", type=int_range(MIN_ANALYZE_WIDTH, MAX_ANALYZE_WIDTH), default=128,
                   help="analysis lat-long width; default 128")
    p.add_argument("--max-order", type=int_range(0, MAX_SH_ORDER), default=8, help="highest SH order tried; default 8")
    p.add_argument("--spatial", default=None, metavar="OUT",
                   help="a spatial output of the same set (usdibl spatial -o OUT): also track its lights and far "
                        "field through this take and report which vary (intensity range, hidden frames, flags); "
                        "nothing is written")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object (values that are not numbers are written as null, with a warning)")
    p.set_defaults(func=_cmd_analyze)


def add_parsers(sub: Any) -> None:
    """Add ``temporal`` and ``analyze`` to the ``usdibl`` sub-command parser."""
    _add_temporal(sub)
    _add_analyze(sub)
