"""Command-line hooks: ``render`` and ``prt-bake`` subcommands.

The ``usdibl`` command calls :func:`add_parsers` on its subparsers object and maps the types
in :data:`USER_ERRORS` (:class:`~usdibl_hydra.errors.RenderError`) to one line and exit code 2.
``python -m usdibl_hydra`` offers the same two subcommands standalone.

Every request is checked before the stage is rendered: the output path (not a folder, not the
stage or any layer or asset it composes, the right suffix, a writable folder), the seed, and
the memory the image or the PRT transfer would need (refused with the estimate). Files written
get the ordinary mode, 0666 less the umask. Like the rest of this package the module never
imports the ``usdibl`` pipeline.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from typing import Any, Iterable

from .errors import RenderError

__all__ = ["add_parsers", "parse_res", "main", "USER_ERRORS", "MAX_PRT_ORDER", "MAX_SEED",
           "RENDER_BYTES_PER_PIXEL", "PRT_BYTES_PER_RAY_COEFF", "PRT_BYTES_PER_RAY", "PRT_CHUNK_RAYS",
           "MAX_PRT_DIRS"]

#: The exception types this module's commands raise for user errors (the ``usdibl`` CLI prints
#: them as one line, exit code 2).
USER_ERRORS = (RenderError,)
#: Highest SH order of a PRT bake or render (``--order`` or a stage's ``usdibl:sh:order``): 64,
#: the highest order the usdibl temporal stage writes; (64 + 1)^2 = 4225 coefficients per vertex.
MAX_PRT_ORDER = 64
#: Largest seed (numpy's generators take any non-negative integer; 2^63 - 1 keeps it an int64).
MAX_SEED = 2 ** 63 - 1
#: Memory per pixel of a render (bytes): the float64 RGB accumulation image (24), the float32
#: copy written to the EXR (12) and a tile's float64 accumulators (24).
RENDER_BYTES_PER_PIXEL = 60
#: Memory per transfer ray and SH coefficient of a PRT bake (bytes): the float64 SH basis value
#: (8) and its visibility-weighted copy (8).
PRT_BYTES_PER_RAY_COEFF = 16
#: Memory per transfer ray of a PRT bake besides its SH values (bytes): the float64 direction,
#: origin, normal and tangent frame (5 x 24) and the jitter, hemisphere sample and hit arrays.
PRT_BYTES_PER_RAY = 200
#: Most transfer directions per vertex: a 256 x 256 jittered grid, 256x the default; beyond it
#: the Monte Carlo noise of the transfer (about 1/sqrt(dirs)) is under 0.4% and the bake of an
#: ordinary mesh takes hours.
MAX_PRT_DIRS = 65536
#: Rays the PRT bake traces per chunk of vertices (usdibl_hydra.prt works in chunks of about
#: 2^17 rays, at least one vertex's ``--dirs``).
PRT_CHUNK_RAYS = 1 << 17
#: Most paths one render may plan to trace: 1e11 is about four days at the 322k paths/s one core
#: measured (docs/bench/render.md); a larger request is refused with its estimate, not started.
MAX_RENDER_PATHS = 1e11
#: Paths per second and core used for that estimate (usdibl bench render, one thread).
PATHS_PER_SECOND_PER_CORE = 3.2e5
#: Most bounces: beyond a few hundred, Russian roulette has ended every path anyway.
MAX_DEPTH = 1024
#: Share of the available memory one request may plan to use (the usdibl CLI uses the same).
MEMORY_SHARE = 0.8
#: Memory assumed where /proc/meminfo cannot be read (bytes): 4 GiB.
FALLBACK_MEMORY_BYTES = 4 << 30


def parse_res(text: str) -> tuple[int, int]:
    """Parse ``"WxH"`` into ``(W, H)``; raise :class:`RenderError` on bad input."""
    parts = str(text).lower().replace("*", "x").split("x")
    try:
        if len(parts) != 2:
            raise ValueError
        w, h = int(parts[0]), int(parts[1])
    except ValueError:
        raise RenderError(f"--res must look like WIDTHxHEIGHT (e.g. 640x480), got {text!r}"
                          ) from None
    if w < 1 or h < 1:
        raise RenderError(f"--res must be positive, got {text!r}")
    return w, h


def _seed(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if not 0 <= v <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"expected a number in 0..2^63-1, got {v}")
    return v


def _available_memory() -> int:
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(MEMORY_SHARE * int(line.split()[1]) * 1024)
    except (OSError, ValueError, IndexError):
        pass
    return FALLBACK_MEMORY_BYTES


def _check_memory(need: float, what: str, flag: str) -> None:
    limit = _available_memory()
    if need > limit:
        raise RenderError(f"{flag}: {what} needs about {need / 2 ** 30:.3g} GiB, more than the "
                          f"{limit / 2 ** 30:.3g} GiB this machine can spare ({MEMORY_SHARE:.0%} of its "
                          "available memory); refused before allocating")


def _stage_files(stage_path: str) -> list[str]:
    """Absolute paths of the stage's layer and every layer and asset it composes.

    Raises :class:`RenderError` when the stage cannot be opened or its sublayers form a cycle.
    """
    from pxr import Sdf, UsdUtils

    root = os.path.abspath(stage_path)
    if not os.path.isfile(root):
        raise RenderError(f"{stage_path}: no such USD file")
    _check_sublayer_cycle(Sdf, root)
    layers, assets, _unresolved = UsdUtils.ComputeAllDependencies(Sdf.AssetPath(root))
    files = [root] + [layer.realPath for layer in layers if layer.realPath] + [str(a) for a in assets]
    return [os.path.abspath(f) for f in files if f]


def _check_sublayer_cycle(Sdf: Any, root: str) -> None:
    """Refuse a layer whose sublayers lead back to a layer already on the path."""
    def walk(path: str, seen: tuple[str, ...]) -> None:
        layer = Sdf.Layer.FindOrOpen(path)
        if layer is None:
            raise RenderError(f"{path}: cannot open the USD layer")
        for sub in layer.subLayerPaths:
            child = os.path.abspath(layer.ComputeAbsolutePath(sub))
            if child in seen or child == path:
                raise RenderError(f"{path}: sublayers {sub} and so composes itself (a cycle); fix the layer")
            if os.path.isfile(child):
                walk(child, seen + (path,))

    walk(root, ())


#: The ownership record a usdibl output folder holds (usdibl.io.staging.RECORD_NAME; read here
#: as plain JSON: usdibl_hydra does not import usdibl).
USDIBL_RECORD = ".usdibl-output.json"


def _owned_by_usdibl(path: str) -> str | None:
    """The record of a usdibl output whose recorded entries ``path`` would land in, or None.

    Mirrors usdibl.io.staging.check_file_not_in_output: a folder above ``path`` holds a record
    that is unreadable, or lists the name below it (or is that record); a sub-folder that a
    folder record reserves for a stage (``outputs``) and that holds its own record is left to it.
    """
    folder = os.path.dirname(path)
    while True:
        record_path = os.path.join(folder, USDIBL_RECORD)
        if os.path.lexists(record_path):
            first = os.path.relpath(path, folder).split(os.sep)[0]
            try:
                with open(record_path, encoding="utf-8") as fh:
                    record = json.load(fh)
                entries, slots = record.get("entries"), record.get("outputs") or {}
            except (OSError, ValueError, AttributeError):
                return record_path
            nested = first in slots and os.path.lexists(os.path.join(folder, first, USDIBL_RECORD))
            claimed = not isinstance(entries, dict) or first in entries or first in (USDIBL_RECORD, record.get("root"))
            if claimed and not (nested and path != os.path.join(folder, first)):
                return record_path
        parent = os.path.dirname(folder)
        if parent == folder:
            return None
        folder = parent


def _check_output(out: str, inputs: Iterable[str], suffixes: tuple[str, ...], flag: str = "-o") -> None:
    """The output path: not a folder, the right suffix, none of the inputs, a writable folder,
    not inside what a usdibl output folder records (a texture its lights layer uses)."""
    path = os.path.abspath(out)
    if os.path.isdir(path):
        raise RenderError(f"{out}: is a folder ({flag} names the output file)")
    if os.path.splitext(path)[1].lower() not in suffixes:
        raise RenderError(f"{out}: {flag} must end in {' or '.join(suffixes)}")
    real = os.path.realpath(path)
    for given in inputs:
        if real == os.path.realpath(given):
            raise RenderError(f"{out}: {flag} is the input stage or a layer or file it composes; "
                              "refusing to overwrite it")
    folder = os.path.dirname(path)
    if not os.path.isdir(folder):
        raise RenderError(f"output directory does not exist: {folder}")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise RenderError(f"{out}: cannot write in {folder} (read-only) ({flag})")
    owner = _owned_by_usdibl(os.path.join(os.path.realpath(folder), os.path.basename(path)))
    if owner is not None:
        raise RenderError(f"{out}: lies in a usdibl output ({owner} records it); choose another {flag}")


def _claimed_orders(stage_path: str) -> list[tuple[str, int]]:
    """``(prim path, order)`` of every ``usdibl:sh:order`` the stage authors (any time)."""
    from pxr import Usd

    stage = Usd.Stage.Open(stage_path)
    found = []
    for prim in stage.Traverse():
        attr = prim.GetAttribute("usdibl:sh:order")
        if not attr or not attr.HasValue():
            continue
        for t in [Usd.TimeCode.Default()] + [Usd.TimeCode(x) for x in attr.GetTimeSamples()]:
            v = attr.Get(t)
            if v is not None:
                found.append((str(prim.GetPath()), int(v)))
    return found


def _check_order(stage_path: str, order: int | None) -> int:
    """The SH order a PRT request will use (``--order``, else the stage's highest
    ``usdibl:sh:order``, else 3), refused outside 0..:data:`MAX_PRT_ORDER`."""
    if order is not None:
        if not 0 <= order <= MAX_PRT_ORDER:
            raise RenderError(f"--order must be in 0..{MAX_PRT_ORDER}, got {order}")
        return order
    claimed = _claimed_orders(stage_path)
    for prim, value in claimed:
        if not 0 <= value <= MAX_PRT_ORDER:
            raise RenderError(f"{stage_path}: {prim}.usdibl:sh:order = {value} is outside 0..{MAX_PRT_ORDER}; "
                              "pass --order to bake at another order")
    return max((v for _, v in claimed), default=3)


def _check_prt_memory(order: int, dirs: int) -> None:
    """Refuse a PRT transfer whose per-chunk SH table cannot fit in memory."""
    k = (order + 1) ** 2
    per_vertex = math.ceil(math.sqrt(dirs)) ** 2          # --dirs rounded up to a square grid
    rays = max(PRT_CHUNK_RAYS, per_vertex)
    _check_memory(rays * (k * PRT_BYTES_PER_RAY_COEFF + PRT_BYTES_PER_RAY),
                  f"a PRT transfer chunk of {rays} rays x {k} SH coefficients", "--dirs/--order")


def _check_render(args: argparse.Namespace) -> tuple[int, int]:
    """Every check of a render request, before the stage is loaded for rendering."""
    res = parse_res(args.res)
    if args.spp < 1:
        raise RenderError(f"--spp must be >= 1, got {args.spp}")
    if not 0 <= args.max_depth <= MAX_DEPTH:
        raise RenderError(f"--max-depth must be in 0..{MAX_DEPTH}, got {args.max_depth}")
    if args.time is not None and not math.isfinite(args.time):
        raise RenderError(f"--time must be a finite time code, got {args.time}")
    _check_output(args.output, _stage_files(args.stage), (".exr",))
    _check_memory(res[0] * res[1] * RENDER_BYTES_PER_PIXEL, f"a {res[0]}x{res[1]} image", "--res")
    paths = float(res[0]) * res[1] * args.spp
    if paths > MAX_RENDER_PATHS:
        hours = paths / PATHS_PER_SECOND_PER_CORE / 3600.0
        raise RenderError(f"--spp {args.spp} at --res {res[0]}x{res[1]}: {paths:.3g} paths, about {hours:.3g} "
                          f"core-hours at {PATHS_PER_SECOND_PER_CORE:.3g} paths/s; refused above "
                          f"{MAX_RENDER_PATHS:.0e} paths")
    if args.prt:
        _check_prt_memory(_check_order(args.stage, None), 128)
    return res


#: Most progress lines a render writes when stderr is not a terminal (one per 5%; the same
#: figure as usdibl.progress.LINE_STEPS, which this package does not import).
PROGRESS_LINES = 20


def _progress_bar(quiet: bool = False) -> tuple[Any, Any]:
    """The report of a render's tiles on stderr and the ``progress(done, total)`` callback:
    a tqdm bar on a terminal, at most :data:`PROGRESS_LINES` lines otherwise (a farm log),
    nothing when ``quiet``. Returns ``(closer or None, callback)``."""
    if quiet:
        return None, lambda done, total: None
    if sys.stderr.isatty():
        from tqdm import tqdm

        bar = tqdm(total=None, unit="tile", desc="render", file=sys.stderr, leave=False)

        def progress(done: int, total: int) -> None:
            if bar.total != total:
                bar.total = total
            bar.n = done
            bar.refresh()

        return bar, progress
    last = [-1]

    def lines(done: int, total: int) -> None:
        bucket = done * PROGRESS_LINES // max(total, 1)
        if bucket != last[0]:
            last[0] = bucket
            print(f"usdibl render: {done}/{total} tile ({100.0 * done / max(total, 1):.0f}%)", file=sys.stderr,
                  flush=True)

    return None, lines


def _cmd_render(args: argparse.Namespace) -> int:
    from .pathtracer import render, write_exr

    res = _check_render(args)
    bar, progress = _progress_bar(bool(getattr(args, "quiet", False)))
    try:
        result = render(args.stage, camera=args.camera, time=args.time, spp=args.spp, res=res,
                        seed=args.seed, max_depth=args.max_depth, threads=args.threads,
                        prt=args.prt, progress=progress)
    finally:
        if bar is not None:
            bar.close()
    write_exr(args.output, result.image)
    stats = result.stats
    print(f"wrote {args.output} ({res[0]}x{res[1]}, {args.spp} spp, camera {result.camera}, "
          f"{stats['seconds']:.2f} s, {stats['paths_per_second']:.0f} paths/s)")
    for line in result.skipped:
        print(f"skipped: {line}")
    # the summary ``usdibl render --json`` prints (the usdibl CLI's observability contract)
    args.json_summary = {"output": os.path.abspath(args.output), "width": res[0], "height": res[1],
                         "spp": args.spp, "camera": result.camera, "time": result.time,
                         "seconds": stats["seconds"], "paths_per_second": stats["paths_per_second"],
                         "skipped": list(result.skipped)}
    return 0


def _cmd_prt_bake(args: argparse.Namespace) -> int:
    from .prt import prt_bake

    if not 1 <= args.dirs <= MAX_PRT_DIRS:
        raise RenderError(f"--dirs must be in 1..{MAX_PRT_DIRS} (a 256 x 256 grid; more only slows the bake), "
                          f"got {args.dirs}")
    inputs = _stage_files(args.stage)
    out = args.output if args.output is not None else os.path.splitext(os.path.abspath(args.stage))[0] + ".prt.usda"
    _check_output(out, inputs, (".usda", ".usd", ".usdc"))
    _check_prt_memory(_check_order(args.stage, args.order), args.dirs)
    written = prt_bake(args.stage, args.output, order=args.order, n_dirs=args.dirs,
                       mesh_prims=args.mesh, seed=args.seed)
    print(f"wrote {written}")
    args.json_summary = {"output": os.path.abspath(written), "stage": os.path.abspath(args.stage),
                         "order": args.order, "dirs": args.dirs, "meshes": list(args.mesh or []), "seed": args.seed}
    return 0


def add_parsers(subparsers: Any) -> None:
    """Add the ``render`` and ``prt-bake`` subcommands to an argparse subparsers object.

    Each sets ``func=<callable(args) -> int>``.
    """
    p = subparsers.add_parser(
        "render", help="path trace (or PRT-shade) a USD stage to an EXR",
        description="Render a USD stage through a UsdGeomCamera with the usdibl_hydra "
                    "reference path tracer (reads only USD). Writes a float32 EXR.")
    p.add_argument("stage", metavar="STAGE", help="USD stage file")
    p.add_argument("-o", "--output", metavar="IMAGE.exr", required=True,
                   help="output EXR path (written atomically; must end in .exr and not be an input)")
    p.add_argument("--camera", metavar="PRIM", default=None,
                   help="camera prim path (default: first UsdGeomCamera)")
    p.add_argument("--time", metavar="T", type=float, default=None,
                   help="time code (default: stage start time code)")
    p.add_argument("--spp", metavar="N", type=int, default=16, help="paths per pixel (16)")
    p.add_argument("--res", metavar="WxH", default="640x480", help="resolution (640x480)")
    p.add_argument("--seed", type=_seed, default=0, help="random seed, 0..2^63-1 (0)")
    p.add_argument("--max-depth", type=int, default=5, help="maximum bounces (5)")
    p.add_argument("--prt", action="store_true",
                   help="real-time PRT shading (dome SH lighting) instead of path tracing")
    p.add_argument("--threads", type=int, default=None,
                   help="worker threads (default: all cores)")
    p.set_defaults(func=_cmd_render)

    q = subparsers.add_parser(
        "prt-bake", help="bake PRT-relit displayColor into a new USD layer",
        description="Precompute per-vertex radiance transfer for the diffuse meshes of a "
                    "stage and write time-sampled primvars:displayColor (one sample per "
                    "time sample of the dome's usdibl:sh:coefficients) into a new layer "
                    "that sublayers the input.")
    q.add_argument("stage", metavar="STAGE", help="USD stage file")
    q.add_argument("-o", "--output", metavar="OUT.usda", default=None,
                   help="output layer (default: STAGE stem + .prt.usda)")
    q.add_argument("--order", type=int, default=None,
                   help=f"SH order, 0..{MAX_PRT_ORDER} (default: the dome's usdibl:sh:order, else 3)")
    q.add_argument("--dirs", type=int, default=256, help=f"transfer directions per vertex, 1..{MAX_PRT_DIRS} (256)")
    q.add_argument("--mesh", action="append", default=None, metavar="PRIM",
                   help="mesh to bake (repeatable; default: all diffuse meshes)")
    q.add_argument("--seed", type=_seed, default=0, help="random seed, 0..2^63-1 (0)")
    q.set_defaults(func=_cmd_prt_bake)


def main(argv: list[str] | None = None) -> int:
    """Standalone entry point (``python -m usdibl_hydra``)."""
    import logging

    parser = argparse.ArgumentParser(prog="usdibl_hydra",
                                     description="usdibl_hydra reference renderer")
    sub = parser.add_subparsers(dest="command", required=True)
    add_parsers(sub)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args))
    except USER_ERRORS as exc:
        text = "; ".join(ln.strip() for ln in str(exc).splitlines() if ln.strip())
        print(f"error: {text}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("usdibl_hydra: interrupted", file=sys.stderr)
        return 130
