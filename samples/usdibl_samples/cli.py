"""``usdibl samples``: make synthetic captures with known ground truth.

The main ``usdibl`` CLI calls :func:`add_parsers` with its subparsers and maps the types in
:data:`USER_ERRORS` to one line and exit code 2; ``python -m usdibl_samples.cli samples make
temporal -o out`` works standalone too. A request is sized before anything is rendered: its
memory per image and the bytes it would write are estimated and refused, with the estimate,
when they do not fit the machine.
"""
from __future__ import annotations

import argparse
import logging
import shutil
import sys
import time
from pathlib import Path
from typing import Any, Sequence

from usdibl.cli.args import available_memory, format_bytes, positive_int
from usdibl.cli.outputs import check_output_folder, nearest_existing
from usdibl.errors import UsdiblError
from usdibl.io.staging import check_own_folder, write_folder_record

from .captures import CAPTURES
from .errors import SampleError
from .render import Sensor

__all__ = ["add_parsers", "main", "USER_ERRORS", "estimate_request"]

log = logging.getLogger(__name__)

#: The name of the seeded room family (:mod:`usdibl_samples.room_family`) among the captures.
FAMILY = "room-family"
#: The lit room (:mod:`usdibl_samples.lit_room`): known albedos, radiance path traced by usdibl_hydra.
LIT_ROOM = "lit-room"
#: Probe positions of one family member (its 3 x 3 x 3 grid).
FAMILY_PROBES = 27
#: The exception types the ``samples`` commands raise for user errors.
USER_ERRORS = (SampleError,)
#: Defaults of the generators (usdibl_samples.captures), used to size a request: mirror-ball
#: size (px), lat-long width (px), camera width (px), temporal frames, spatial grid per axis,
#: camera views, and the supersampling of each projection.
DEFAULT_MIRRORBALL_RES, DEFAULT_LATLONG_RES, DEFAULT_CAMERA_RES = 256, 512, 320
DEFAULT_FRAMES, DEFAULT_GRID, DEFAULT_VIEWS = 10, 3, 16
DEFAULT_SUPERSAMPLE = {"mirrorball": 4, "latlong": 2, "camera": 3}
#: Memory per supersample of an image being rendered (bytes): float64 ray origin and direction
#: (48), hit point and normal (48), float64 RGB radiance (24) and the float32 result (12).
RENDER_BYTES_PER_SAMPLE = 132
#: Bytes written per pixel: a float32 RGB EXR before compression (the worst case of zip).
FILE_BYTES_PER_PIXEL = 12


def _floats(text: str, n: int | tuple[int, ...], what: str) -> list[float]:
    try:
        vals = [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what}: expected comma-separated numbers, got {text!r}") from None
    if len(vals) not in ((n,) if isinstance(n, int) else n):
        raise argparse.ArgumentTypeError(f"{what}: expected {n} numbers, got {len(vals)}")
    return vals


def _reflectance(text: str) -> list[float] | float:
    vals = _floats(text, (1, 3), "--reflectance")
    return vals[0] if len(vals) == 1 else vals


def _tracking(text: str) -> list[float]:
    return _floats(text, 2, "--tracking-noise")


def add_parsers(subparsers: Any) -> None:
    """Add the ``samples`` command (``make NAME -o DIR``, ``list``) to an argparse subparsers."""
    p = subparsers.add_parser("samples", help="synthetic captures with known ground truth",
                              description="Synthetic captures of a procedural room with known ground truth.")
    sub = p.add_subparsers(dest="samples_command", metavar="{make,list}")
    sub.required = True

    ls = sub.add_parser("list", help="list the sample captures")
    ls.set_defaults(func=_list)

    mk = sub.add_parser("make", help="write a sample capture (manifest, images, truth)")
    mk.add_argument("name", choices=sorted([*CAPTURES, FAMILY, LIT_ROOM]), help="which capture")
    mk.add_argument("-o", "--output", required=True, help="output folder")
    mk.add_argument("--res", type=positive_int, help="mirror-ball size N (N x N, default 256), lat-long width W "
                    "(W x W/2, default 512) or camera width (height 3/4 of it, fx scaled; default 320)")
    mk.add_argument("--frames", type=positive_int, help="temporal: number of frames (default 10)")
    mk.add_argument("--grid", type=positive_int, help="spatial: N positions per axis (N^3, default 3)")
    mk.add_argument("--views", type=positive_int, help="cameras: number of views (default 16); spatial: add this many")
    mk.add_argument("--seed", type=int, default=0, help="seed of all noise (default 0); room-family: the first "
                    "member's seed (0 is the sample room)")
    mk.add_argument("--count", type=positive_int, help="room-family: number of members (default 1), seeds "
                    "SEED .. SEED + COUNT - 1")
    mk.add_argument("--noise", type=float, default=0.0, metavar="GAIN",
                    help="photon shot noise: electrons per unit pixel value (0 = no noise)")
    mk.add_argument("--read-noise", type=float, default=0.0, metavar="E",
                    help="read noise standard deviation in electrons (needs --noise)")
    mk.add_argument("--clip", type=float, help="sensor saturation: image values clipped to this")
    mk.add_argument("--reflectance", type=_reflectance, help="mirror reflectance R or R,G,B (default 0.6)")
    mk.add_argument("--tracking-noise", type=_tracking, default=[0.0, 0.0], metavar="POS_M,ROT_DEG",
                    help="pose noise in the manifest: position std (m), rotation std (deg) per axis")
    mk.add_argument("--projection", choices=["mirrorball", "latlong"],
                    help="probe images (temporal default mirrorball, spatial default latlong)")
    mk.add_argument("--distance-over-radius", type=float, help="perspective mirror ball at this distance")
    mk.add_argument("--supersample", type=positive_int, help="S x S samples per pixel")
    mk.add_argument("--texels-per-m", type=float, default=64.0, help="bake density of the room textures")
    mk.add_argument("--far-field", help="lat-long EXR seen through the window (default: bundled courtyard)")
    mk.add_argument("--no-switch", action="store_true", help="temporal: no light switching on")
    mk.add_argument("--no-occluder", action="store_true", help="temporal: no moving box")
    mk.add_argument("--write-clean", action="store_true", help="also write noise-free images under clean/")
    mk.add_argument("--quiet", action="store_true", help="no progress bars")
    mk.set_defaults(func=_make)


def _list(args: argparse.Namespace) -> int:
    for name, (_, text) in CAPTURES.items():
        print(f"{name:10s} {text}")
    print(f"{FAMILY:10s} seeded rooms with known truth (--seed N --count K; seed 0 is the sample room)")
    print(f"{LIT_ROOM:10s} a box room of known albedos, its probes path traced with interreflection (--res)")
    return 0


def _kwargs(args: argparse.Namespace, name: str) -> dict[str, Any]:
    common: dict[str, Any] = {
        "seed": args.seed,
        "tracking_noise": tuple(args.tracking_noise),
        "texels_per_m": args.texels_per_m,
        "far_field": args.far_field,
        "write_clean": args.write_clean,
        "progress": not args.quiet,
        "sensor": Sensor(gain=args.noise if args.noise > 0 else None, read_noise_e=args.read_noise, clip=args.clip),
    }
    probe: dict[str, Any] = {}
    if args.reflectance is not None:
        probe["reflectance"] = args.reflectance
    if args.distance_over_radius is not None:
        probe["distance_over_radius"] = args.distance_over_radius
    if args.supersample is not None:
        probe["supersample"] = args.supersample
    temporal = dict(probe)
    spatial = dict(probe)
    cams: dict[str, Any] = {}
    if args.res is not None:
        temporal["res"] = spatial["res"] = args.res
        cams.update(width=args.res, height=args.res * 3 // 4, fx=250.0 * args.res / 320.0)
    if args.projection is not None:
        temporal["projection"] = spatial["projection"] = args.projection
    if args.frames is not None:
        temporal["frames"] = args.frames
    if args.no_switch:
        temporal["switch_light"] = None
    if args.no_occluder:
        temporal["occluder"] = False
    if args.grid is not None:
        spatial["grid"] = (args.grid,) * 3
    if args.views is not None:
        cams["count"] = args.views
        spatial["cameras"] = args.views
    if args.supersample is not None:
        cams["supersample"] = args.supersample
    if name == "temporal":
        return {**common, **temporal}
    if name == "spatial":
        return {**common, **spatial}
    if name == "cameras":
        return {**common, **cams}
    spatial.pop("cameras", None)
    return {**common, "temporal_kw": temporal, "spatial_kw": spatial, "cameras_kw": cams}


def _images(args: argparse.Namespace, name: str) -> list[tuple[str, int, int, int]]:
    """``(what, count, pixels per image, supersamples per pixel)`` of every image kind asked for."""
    parts = []
    if name == FAMILY:  # sized as lat-longs at the default width (mirror-ball members are smaller)
        res = args.res or DEFAULT_LATLONG_RES
        parts.append(("room-family probe frames", FAMILY_PROBES * (args.count or 1), res * (res // 2),
                      (args.supersample or DEFAULT_SUPERSAMPLE["latlong"]) ** 2))
        return parts
    if name in ("temporal", "room"):
        proj = args.projection or "mirrorball"
        res = args.res or (DEFAULT_MIRRORBALL_RES if proj == "mirrorball" else DEFAULT_LATLONG_RES)
        px = res * res if proj == "mirrorball" else res * (res // 2)
        parts.append(("temporal probe frames", args.frames or DEFAULT_FRAMES, px,
                      (args.supersample or DEFAULT_SUPERSAMPLE[proj]) ** 2))
    if name in ("spatial", "room"):
        proj = args.projection or "latlong"
        res = args.res or (DEFAULT_MIRRORBALL_RES if proj == "mirrorball" else DEFAULT_LATLONG_RES)
        px = res * res if proj == "mirrorball" else res * (res // 2)
        parts.append(("spatial probe positions", (args.grid or DEFAULT_GRID) ** 3, px,
                      (args.supersample or DEFAULT_SUPERSAMPLE[proj]) ** 2))
    if name in ("cameras", "room") or (name == "spatial" and args.views):
        width = args.res or DEFAULT_CAMERA_RES
        parts.append(("camera views", args.views or DEFAULT_VIEWS, width * (width * 3 // 4),
                      (args.supersample or DEFAULT_SUPERSAMPLE["camera"]) ** 2))
    return parts


def estimate_request(args: argparse.Namespace, name: str) -> tuple[int, int]:
    """``(peak memory, bytes written)`` of ``samples make NAME`` with these flags (estimates)."""
    parts = _images(args, name)
    memory = max((px * ss * RENDER_BYTES_PER_SAMPLE for _, _, px, ss in parts), default=0)
    written = sum(n * px * FILE_BYTES_PER_PIXEL * (2 if args.write_clean else 1) for _, n, px, _ in parts)
    return memory, written


def _owner(name: str) -> str:
    """What the ownership record of a ``samples make NAME`` output folder names as its writer."""
    return f"samples make {name}"


def _check_request(args: argparse.Namespace, name: str) -> None:
    """Refuse a request whose images cannot be held in memory or written to the output's disk,
    or whose output folder is not new, empty or this sample's earlier output (a capture of the
    user's, another sample, a stage's output, or a folder inside one: it is overwritten in place).
    """
    try:
        out = check_output_folder(args.output)
        check_own_folder(out, stage=_owner(name))
    except UsdiblError as e:
        raise SampleError(str(e)) from None
    memory, written = estimate_request(args, name)
    limit = available_memory()
    if memory > limit:
        raise SampleError(f"--res/--supersample: one image needs about {format_bytes(memory)} while rendering, more "
                          f"than the {format_bytes(limit)} this machine can spare; refused before rendering")
    free = shutil.disk_usage(nearest_existing(Path(out).absolute())).free
    if written > free:
        what = ", ".join(f"{n:,} {w}" for w, n, _, _ in _images(args, name))
        raise SampleError(f"--res/--grid/--frames/--views: {what} would write about {format_bytes(written)}, "
                          f"more than the {format_bytes(free)} free on {out}'s disk; refused before rendering")


def _family_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    kw: dict[str, Any] = {"seed": args.seed, "count": args.count or 1, "texels_per_m": args.texels_per_m,
                          "progress": not args.quiet}
    if args.res is not None:
        kw["res"] = args.res
    if args.supersample is not None:
        kw["supersample"] = args.supersample
    if args.views is not None:
        kw["views"] = args.views
    return kw


def _make(args: argparse.Namespace) -> int:
    _check_request(args, args.name)
    t0 = time.perf_counter()
    out = Path(args.output)
    write_folder_record(out, stage=_owner(args.name), entries=())      # claimed before anything is written
    try:
        if args.name == FAMILY:
            from .room_family import room_family

            result = room_family(args.output, **_family_kwargs(args))
        elif args.name == LIT_ROOM:
            from .lit_room import lit_room

            result = lit_room(args.output, seed=args.seed, **({"res": args.res} if args.res else {}),
                              **({"grid": (args.grid,) * 3} if args.grid else {}))
        else:
            func, _ = CAPTURES[args.name]
            result = func(args.output, **_kwargs(args, args.name))
    except SampleError:
        raise
    except (ValueError, FileNotFoundError, OSError) as exc:  # the generators' argument and file errors
        raise SampleError(str(exc)) from None
    write_folder_record(out, stage=_owner(args.name), entries=[p.name for p in out.iterdir()])
    paths = result if isinstance(result, list) else [result]
    for p in paths:
        print(p)
    log.info("usdibl samples make %s: %.1f s", args.name, time.perf_counter() - t0)
    args.json_summary = {"name": args.name, "output": str(out.absolute()), "seed": args.seed,
                         "paths": [str(p) for p in paths], "entries": sorted(p.name for p in out.iterdir()),
                         "seconds": round(time.perf_counter() - t0, 3)}
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Standalone entry point: ``python -m usdibl_samples.cli samples make NAME -o DIR``."""
    from usdibl.cli.app import run_standalone

    return run_standalone(add_parsers, argv, errors=USER_ERRORS + (UsdiblError,))


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    sys.exit(main())
