"""``usdibl focal`` and ``usdibl focal-surface``: the focal volume of a static capture with its
extracted area lights, and views of a focal volume on planes.

``usdibl focal CAPTURE -o OUT`` builds the focal volume of a static capture and extracts its
area lights (OUT/volume.vdb, volume.usda, lights.usda, lights/*.exr); ``usdibl focal-surface
VOLUME.vdb --plane P N --size M --res N -o slice.exr`` samples a focal volume on a plane, or,
with ``--sweep K --depth-map depth.exr``, on K parallel planes, keeping per pixel the most
photo-consistent one (lowest variance of log luminance across the rays meeting there; the sweep
itself is :func:`usdibl.spatial.focal_sweep.focal_sweep`).
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from typing import Any, Sequence

import numpy as np

from ..errors import SettingsError
from .args import (add_light_encoding_argument, add_scheduler_arguments, memory_check, parse_bounds, parse_threshold,
                   parse_vec3, positive_float, positive_int, share)
from .outputs import check_output_file, check_output_folder

__all__ = ["add_parsers", "main", "SLICE_BYTES_PER_PIXEL"]

#: Memory of one slice per pixel (bytes): the float64 sample points (24), the float32 RGB result
#: (12) and the interpolation weights and indices (about 40) of the volume lookup.
SLICE_BYTES_PER_PIXEL = 76


def _cmd_focal(args: argparse.Namespace) -> int:
    from ..capture.manifest import load_capture
    from ..spatial.focal_stage import FocalSettings, run_focal
    from ..spatial.lights import LightSettings

    light_kw: dict = {"min_energy_share": args.min_energy_share, "threshold_percentile": args.threshold_percentile}
    if args.threshold is not None:
        kind, value = parse_threshold(args.threshold)
        # a factor means the percentile rule, even the default factor (100): without
        # --threshold the threshold is chosen from the scene (usdibl.spatial.light_extraction.threshold)
        light_kw.update({"threshold": value} if kind == "absolute" else {"threshold_factor": value,
                                                                          "threshold_method": "percentile"})
    if args.seed:
        light_kw["seeds"] = tuple(parse_vec3(s, "--seed") for s in args.seed)
    settings = FocalSettings(voxel_size=args.voxel_size,
                             bounds=parse_bounds(args.bounds) if args.bounds else None,
                             max_distance=args.max_distance, footprint_distance=args.footprint_distance,
                             stride=args.stride, threads=args.threads, lights=LightSettings(**light_kw),
                             light_encoding=args.light_encoding)
    check_output_folder(args.output)
    capture = load_capture(args.capture)
    from ..progress import progress
    from ..spatial.focal_stage import FOCAL_PHASES

    with progress(len(FOCAL_PHASES), "focal", unit="phase", labels=FOCAL_PHASES) as step:  # stderr; -q: none
        result = run_focal(capture, args.output, settings, command=" ".join(["usdibl"] + sys.argv[1:]),
                           scheduler=args.scheduler, frames_per_task=args.frames_per_task, progress=step)
    print(result.summary)
    args.json_summary = {"output": str(result.out), "volume_vdb": str(result.volume_vdb),
                         "volume_layer": str(result.volume_layer), "lights_layer": str(result.lights_layer),
                         "textures": [str(p) for p in result.textures], "lights": len(result.extraction.lights),
                         "skipped_regions": len(result.extraction.skipped),
                         "threshold": result.extraction.threshold_choice, "voxels": result.voxels,
                         "grid_dims": list(result.grid.dims), "voxel_size": result.grid.voxel_size,
                         "samples": result.sample_count, "volume_built": result.volume_built,
                         "wall_seconds": round(result.wall_seconds, 3)}
    return 0


def _plane(args: argparse.Namespace) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """The ``--plane`` point and normal (two X,Y,Z values, or one PX,PY,PZ,NX,NY,NZ)."""
    plane = list(args.plane)
    if len(plane) == 1:        # --plane=PX,PY,PZ,NX,NY,NZ (the form for a leading minus sign)
        parts = plane[0].split(",")
        if len(parts) != 6:
            raise SettingsError("--plane must be PX,PY,PZ NX,NY,NZ (or --plane=PX,PY,PZ,NX,NY,NZ), "
                                f"got {plane[0]!r}")
        plane = [",".join(parts[:3]), ",".join(parts[3:])]
    if len(plane) != 2:
        raise SettingsError(f"--plane takes a point and a normal, got {len(plane)} values")
    point = parse_vec3(plane[0], "--plane point")
    normal = parse_vec3(plane[1], "--plane normal")
    if not math.sqrt(sum(c * c for c in normal)) > 0:
        raise SettingsError("--plane normal must be a non-zero vector")
    return point, normal


def _check_surface_request(args: argparse.Namespace) -> None:
    """Outputs and memory of a focal-surface request, before the volume is read."""
    if (args.depth_map is not None) != (args.sweep is not None):
        raise SettingsError("--sweep and --depth-map go together")
    check_output_file(args.output, inputs=[args.volume])
    if args.depth_map is not None:
        check_output_file(args.depth_map, flag="--depth-map", inputs=[args.volume, args.output])
    from ..spatial.focal_sweep import SWEEP_BYTES_PER_PIXEL

    pixels = args.res * args.res
    if args.sweep is None:
        memory_check(pixels * SLICE_BYTES_PER_PIXEL, f"a {args.res}x{args.res} slice", "--res")
    else:
        memory_check(pixels * (args.sweep * SWEEP_BYTES_PER_PIXEL + SLICE_BYTES_PER_PIXEL),
                     f"a sweep of {args.sweep} planes of {args.res}x{args.res}", "--sweep/--res")


def _cmd_focal_surface(args: argparse.Namespace) -> int:
    from ..capture.frames import write_exr
    from ..spatial.focal_sweep import focal_sweep
    from ..spatial.focal_volume import focal_surface_plane, read_focal_volume_vdb

    point, normal = _plane(args)
    up = parse_vec3(args.up, "--up") if args.up else None
    _check_surface_request(args)
    t0 = time.perf_counter()
    volume = read_focal_volume_vdb(args.volume)
    t_read = time.perf_counter() - t0
    t1 = time.perf_counter()
    if args.sweep is None:
        image = focal_surface_plane(volume, point, normal, args.size, args.res, up=up, field=args.field,
                                    threads=args.threads)
        t_slice = time.perf_counter() - t1
        write_exr(args.output, image)
        print(f"wrote {args.output} ({args.res}x{args.res} {args.field} slice, {args.size:g} m square at "
              f"{point} normal {normal}; read {t_read:.2f} s, slice {t_slice:.3f} s)")
        args.json_summary = {"output": str(args.output), "res": args.res, "field": args.field, "size_m": args.size,
                             "plane_point": list(point), "plane_normal": list(normal)}
        return 0
    depth, image, focus = focal_sweep(volume, point, normal, args.size, args.res, args.sweep, args.sweep_step,
                                      up=up, threads=args.threads)
    t_slice = time.perf_counter() - t1
    write_exr(args.output, image)
    write_exr(args.depth_map, depth)
    valid = np.isfinite(depth)
    span = (f"{np.nanmin(depth):+.3f} .. {np.nanmax(depth):+.3f} m" if valid.any() else "no data")
    print(f"wrote {args.output} (all-in-focus) and {args.depth_map} (depth along the normal, {span}; "
          f"{valid.mean():.0%} of pixels) from {args.sweep} planes; read {t_read:.2f} s, sweep {t_slice:.2f} s")
    args.json_summary = {"output": str(args.output), "depth_map": str(args.depth_map), "res": args.res,
                         "planes": args.sweep, "depth_valid_fraction": float(valid.mean()),
                         "depth_range_m": [float(np.nanmin(depth)), float(np.nanmax(depth))] if valid.any() else None}
    return 0


def add_parsers(sub: Any) -> None:
    """Add ``focal`` and ``focal-surface`` to an argparse subparsers object."""
    p = sub.add_parser("focal", help="static capture -> focal volume (OpenVDB, UsdVol) + extracted area lights",
                       description="Trace every radiance sample of a static capture through a voxel grid (the focal "
                                   "volume), find the light sources where the bright rays converge, and write "
                                   "OUT/volume.vdb, OUT/volume.usda, OUT/lights.usda and OUT/lights/*.exr.")
    p.add_argument("capture", help="capture manifest (capture.json or its folder)")
    p.add_argument("-o", "--output", required=True, help="output folder")
    p.add_argument("--voxel-size", type=positive_float, default=None,
                   help="voxel edge in metres; default: one panorama pixel's footprint at --footprint-distance")
    p.add_argument("--bounds", default=None,
                   help="xmin,ymin,zmin,xmax,ymax,zmax in metres (write --bounds=-3,0,... for a leading minus); "
                        "default: where the rays reach within --max-distance")
    p.add_argument("--max-distance", type=positive_float, default=3.0,
                   help="reach of the rays for the automatic bounds, metres; default 3")
    p.add_argument("--footprint-distance", type=positive_float, default=2.0,
                   help="distance at which a voxel matches a pixel (automatic voxel size), metres; default 2")
    p.add_argument("--stride", type=positive_int, default=1, help="use every N-th pixel per image axis; default 1")
    p.add_argument("--threshold", default=None,
                   help="light threshold: a factor on the --threshold-percentile of voxel luminance (e.g. 100, "
                        "the former fixed rule) or an absolute luminance such as 500nits; default: chosen from "
                        "the scene's luminance distribution, recorded in the lights layer")
    p.add_argument("--threshold-percentile", type=float, default=90.0,
                   help="percentile of voxel luminance the factor multiplies; default 90")
    p.add_argument("--min-energy-share", type=share, default=0.01,
                   help="keep a light only if it carries this share of the captured energy; default 0.01")
    p.add_argument("--seed", action="append", default=[], metavar="X,Y,Z",
                   help="a user seed in world space (repeatable; --seed=-1.2,2.9,-0.6 for a leading minus); "
                        "replaces the automatic seeds")
    p.add_argument("--threads", type=positive_int, default=None, help="worker threads; default all CPUs")
    add_scheduler_arguments(p)
    add_light_encoding_argument(p)
    p.set_defaults(func=_cmd_focal)

    p = sub.add_parser("focal-surface", help="sample a focal volume on a plane (or sweep planes for a depth map)",
                       description="Sample a focal volume (.vdb from 'usdibl focal') on a square plane: sharp where "
                                   "the plane meets real geometry. With --sweep N --depth-map D, sweep N parallel "
                                   "planes and keep per pixel the most photo-consistent one: -o gets the "
                                   "all-in-focus image and D the offset along the normal (metres).")
    p.add_argument("volume", help="focal volume .vdb")
    p.add_argument("--plane", nargs="+", required=True, metavar="PX,PY,PZ NX,NY,NZ",
                   help="plane centre and normal (the image looks along -normal); write --plane=PX,PY,PZ,NX,NY,NZ "
                        "when the point starts with a minus sign")
    p.add_argument("--size", type=positive_float, required=True, help="edge of the square, metres")
    p.add_argument("--res", type=positive_int, required=True, help="pixels per edge")
    p.add_argument("-o", "--output", required=True, help="output EXR (float32; the name must end in .exr)")
    p.add_argument("--up", default=None, metavar="X,Y,Z", help="image up direction in the plane; default +Y (or -Z)")
    p.add_argument("--field", choices=["mean", "count", "luminance_variance", "log_luminance_variance"],
                   default="mean", help="what to sample (single slice); default mean radiance")
    p.add_argument("--sweep", type=positive_int, default=None, metavar="N", help="number of parallel planes")
    p.add_argument("--sweep-step", type=positive_float, default=None, metavar="M",
                   help="plane spacing, metres; default the voxel size")
    p.add_argument("--depth-map", default=None, metavar="EXR", help="output depth map (with --sweep)")
    p.add_argument("--threads", type=positive_int, default=None, help="worker threads; default all CPUs")
    p.set_defaults(func=_cmd_focal_surface)


def __getattr__(name: str) -> Any:
    """The plane sweep's old names here (``focal_sweep``, ``SWEEP_BYTES_PER_PIXEL``), imported
    on first use: they live in :mod:`usdibl.spatial.focal_sweep` (importing the spatial package
    up front would slow every command's start)."""
    if name in ("focal_sweep", "SWEEP_BYTES_PER_PIXEL"):
        from ..spatial.focal_sweep import SWEEP_BYTES_PER_PIXEL, focal_sweep

        return {"focal_sweep": focal_sweep, "SWEEP_BYTES_PER_PIXEL": SWEEP_BYTES_PER_PIXEL}[name]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def main(argv: Sequence[str] | None = None) -> int:
    """Standalone entry point (``python -m usdibl.cli.focal focal ...``)."""
    from .app import run_standalone

    return run_standalone(add_parsers, argv)


if __name__ == "__main__":
    sys.exit(main())
