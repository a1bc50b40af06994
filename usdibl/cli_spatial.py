"""Command-line hooks of the spatial stages: ``focal`` and ``focal-surface``.

``usdibl focal CAPTURE -o OUT`` builds the focal volume of a static capture and extracts its
area lights (OUT/volume.vdb, volume.usda, lights.usda, lights/*.exr); ``usdibl focal-surface
VOLUME.vdb --plane P N --size M --res N -o slice.exr`` samples a focal volume on a plane, or,
with ``--sweep K --depth-map depth.exr``, on K parallel planes, keeping per pixel the most
photo-consistent one (lowest variance of log luminance across the rays meeting there).

The main ``usdibl`` command registers them with :func:`add_parsers`; user errors raise
:class:`usdibl.errors.UsdiblError` subclasses, which it prints as one line (exit code 2).
"""
from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np

from .errors import VolumeError

__all__ = ["add_parsers", "parse_vec3", "parse_bounds", "parse_threshold", "focal_sweep", "main"]


def parse_vec3(text: str, what: str = "value") -> tuple[float, float, float]:
    """``"X,Y,Z"`` -> three finite floats (:class:`VolumeError` otherwise)."""
    parts = str(text).split(",")
    try:
        if len(parts) != 3:
            raise ValueError
        v = tuple(float(p) for p in parts)
    except ValueError:
        raise VolumeError(f"{what} must be X,Y,Z (three numbers separated by commas), got {text!r}") from None
    if not all(math.isfinite(x) for x in v):
        raise VolumeError(f"{what} must be finite, got {text!r}")
    return v  # type: ignore[return-value]


def parse_bounds(text: str) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """``"xmin,ymin,zmin,xmax,ymax,zmax"`` -> ((xmin, ymin, zmin), (xmax, ymax, zmax))."""
    parts = str(text).split(",")
    try:
        if len(parts) != 6:
            raise ValueError
        v = [float(p) for p in parts]
    except ValueError:
        raise VolumeError(f"--bounds must be xmin,ymin,zmin,xmax,ymax,zmax, got {text!r}") from None
    lo, hi = tuple(v[:3]), tuple(v[3:])
    if not all(math.isfinite(x) for x in v) or any(b <= a for a, b in zip(lo, hi)):
        raise VolumeError(f"--bounds must be finite with max > min on every axis, got {text!r}")
    return lo, hi  # type: ignore[return-value]


def parse_threshold(text: str) -> tuple[str, float]:
    """``"F"`` (a factor on the luminance percentile) or ``"Lnits"`` (absolute, nits)."""
    t = str(text).strip().lower()
    kind = "absolute" if t.endswith("nits") else "factor"
    num = t[:-4] if kind == "absolute" else t
    try:
        v = float(num)
    except ValueError:
        raise VolumeError(f"--threshold must be a factor (e.g. 100) or a luminance in nits (e.g. 500nits), "
                          f"got {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise VolumeError(f"--threshold must be > 0, got {text!r}")
    return kind, v


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a number >= 1, got {v}")
    return v


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return v


def _share(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not 0 <= v < 1:
        raise argparse.ArgumentTypeError(f"expected a share in [0, 1), got {text!r}")
    return v


# ---------------------------------------------------------------------------------------------
def add_scheduler_arguments(p: argparse.ArgumentParser) -> None:
    """``--scheduler`` and ``--frames-per-task`` of the stages that build a focal volume."""
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="build the focal volume on a Dask scheduler's workers as a reduction of partial volumes "
                        "(the capture on storage the workers see at the same paths); default in this process")
    p.add_argument("--frames-per-task", type=_positive_int, default=None, metavar="N",
                   help="probe frames per focal-volume task with --scheduler; default about a million rays per "
                        "task (set by the capture, not the cluster: results do not depend on the workers)")


def add_light_encoding_argument(p: argparse.ArgumentParser) -> None:
    """``--light-encoding`` of the stages that write RectLights."""
    p.add_argument("--light-encoding", choices=["normalized", "radiance"], default="normalized",
                   help="RectLight textures: 'normalized' (default: unit-mean texture, mean radiance in intensity x "
                        "color, so consumers that drop the texture still get the mean) or 'radiance' (the texture "
                        "is the radiance, intensity 1, color 1)")


def _cmd_focal(args: argparse.Namespace) -> int:
    from .capture.manifest import load_capture
    from .spatial.focal_stage import FocalSettings, run_focal
    from .spatial.lights import LightSettings

    light_kw: dict = {"min_energy_share": args.min_energy_share, "threshold_percentile": args.threshold_percentile}
    if args.threshold is not None:
        kind, value = parse_threshold(args.threshold)
        light_kw["threshold" if kind == "absolute" else "threshold_factor"] = value
    if args.seed:
        light_kw["seeds"] = tuple(parse_vec3(s, "--seed") for s in args.seed)
    settings = FocalSettings(voxel_size=args.voxel_size,
                             bounds=parse_bounds(args.bounds) if args.bounds else None,
                             max_distance=args.max_distance, footprint_distance=args.footprint_distance,
                             stride=args.stride, threads=args.threads, lights=LightSettings(**light_kw),
                             light_encoding=args.light_encoding)
    capture = load_capture(args.capture)
    result = run_focal(capture, args.output, settings, command=" ".join(["usdibl"] + sys.argv[1:]),
                       scheduler=args.scheduler, frames_per_task=args.frames_per_task)
    print(result.summary)
    return 0


def focal_sweep(volume, point, normal, size_m: float, res: int, planes: int, step: float | None = None, *,
                up=None, threads: int | None = None, min_count: int = 2):
    """Plane sweep through a focal volume: per pixel, the most photo-consistent plane.

    Parameters
    ----------
    volume : FocalVolume
    point, normal : (3,) array_like
        The middle plane; the others are offset along the unit normal by
        ``(k - (planes - 1) / 2) * step``, k = 0 .. planes - 1.
    size_m, res : float, int
        Square image of ``res`` x ``res`` pixels covering ``size_m`` metres (as
        :func:`usdibl.spatial.focal_surface_plane`).
    planes : int
    step : float, optional
        Plane spacing, metres (default: the voxel size).
    min_count : int
        Fewest rays a pixel's voxel needs to take part.

    Returns
    -------
    depth : (res, res) float32
        Offset of the chosen plane from ``point`` along the normal, metres (parabolic
        sub-step refinement; NaN where no plane has data).
    image : (res, res, 3) float32
        The mean radiance on the chosen plane (an all-in-focus image).
    focus : (res, res) float32
        The focus measure there: the log-luminance variance (3 x 3 box-filtered), lower = sharper.

    Notes
    -----
    Photo-consistency (method notes, section 5): the variance of log luminance across the rays
    meeting at a voxel is low where a real diffuse surface is. Variances are box-filtered over
    3 x 3 pixels per plane before the per-pixel argmin.
    """
    from scipy import ndimage

    from .spatial.focal_volume import focal_surface_plane

    if planes < 1:
        raise VolumeError(f"--sweep must be >= 1, got {planes}")
    n = np.asarray(normal, dtype=np.float64).reshape(3)
    nn = float(np.linalg.norm(n))
    if not (math.isfinite(nn) and nn > 0):
        raise VolumeError(f"plane normal must be a non-zero vector, got {n.tolist()}")
    n = n / nn
    h = float(step) if step is not None else volume.grid.voxel_size
    if not (math.isfinite(h) and h > 0):
        raise VolumeError(f"--sweep-step must be > 0, got {step!r}")
    p = np.asarray(point, dtype=np.float64).reshape(3)
    offsets = (np.arange(planes) - 0.5 * (planes - 1)) * h
    var = np.full((planes, res, res), np.inf, np.float32)
    imgs = np.zeros((planes, res, res, 3), np.float32)
    for k, o in enumerate(offsets):
        q = p + o * n
        kw = dict(up=up, threads=threads, method="trilinear")
        lv = focal_surface_plane(volume, q, n, size_m, res, field="log_luminance_variance", fill=np.nan, **kw)
        cnt = focal_surface_plane(volume, q, n, size_m, res, field="count", fill=0.0, **kw)
        imgs[k] = focal_surface_plane(volume, q, n, size_m, res, field="mean", fill=0.0, **kw)
        ok = np.isfinite(lv) & (cnt >= min_count)
        smooth = ndimage.uniform_filter(np.where(ok, lv, 0.0), size=3, mode="nearest")
        weight = ndimage.uniform_filter(ok.astype(np.float32), size=3, mode="nearest")
        with np.errstate(invalid="ignore", divide="ignore"):
            v = np.where(ok & (weight > 0), smooth / np.maximum(weight, 1e-12), np.inf)
        var[k] = v
    best = np.argmin(var, axis=0)
    have = np.isfinite(np.take_along_axis(var, best[None], axis=0)[0])
    # parabolic refinement of the minimum between its neighbours
    km = np.clip(best - 1, 0, planes - 1)
    kp = np.clip(best + 1, 0, planes - 1)
    v0 = np.take_along_axis(var, best[None], 0)[0].astype(np.float64)
    vm = np.take_along_axis(var, km[None], 0)[0].astype(np.float64)
    vp = np.take_along_axis(var, kp[None], 0)[0].astype(np.float64)
    inner = (best > 0) & (best < planes - 1) & np.isfinite(vm) & np.isfinite(vp)
    with np.errstate(invalid="ignore", divide="ignore"):
        den = vm - 2 * v0 + vp
        frac = np.where(inner & (den > 0), 0.5 * (vm - vp) / np.where(den > 0, den, 1.0), 0.0)
    depth = offsets[best] + np.clip(frac, -0.5, 0.5) * h
    depth = np.where(have, depth, np.nan).astype(np.float32)
    image = np.take_along_axis(imgs, best[None, :, :, None], axis=0)[0]
    focus = np.where(have, v0, np.nan).astype(np.float32)
    return depth, image.astype(np.float32), focus


def _cmd_focal_surface(args: argparse.Namespace) -> int:
    from .capture.frames import write_exr
    from .spatial.focal_volume import focal_surface_plane, read_focal_volume_vdb

    if len(args.plane) == 1:        # --plane=PX,PY,PZ,NX,NY,NZ (the form for a leading minus sign)
        parts = args.plane[0].split(",")
        if len(parts) != 6:
            raise VolumeError("--plane must be PX,PY,PZ NX,NY,NZ (or --plane=PX,PY,PZ,NX,NY,NZ), "
                              f"got {args.plane[0]!r}")
        args.plane = [",".join(parts[:3]), ",".join(parts[3:])]
    if len(args.plane) != 2:
        raise VolumeError(f"--plane takes a point and a normal, got {len(args.plane)} values")
    point = parse_vec3(args.plane[0], "--plane point")
    normal = parse_vec3(args.plane[1], "--plane normal")
    if not math.sqrt(sum(c * c for c in normal)) > 0:
        raise VolumeError("--plane normal must be a non-zero vector")
    up = parse_vec3(args.up, "--up") if args.up else None
    if (args.depth_map is not None) != (args.sweep is not None):
        raise VolumeError("--sweep and --depth-map go together")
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
    return 0


def add_parsers(sub) -> None:
    """Add ``focal`` and ``focal-surface`` to an argparse subparsers object."""
    p = sub.add_parser("focal", help="static capture -> focal volume (OpenVDB, UsdVol) + extracted area lights",
                       description="Trace every radiance sample of a static capture through a voxel grid (the focal "
                                   "volume), find the light sources where the bright rays converge, and write "
                                   "OUT/volume.vdb, OUT/volume.usda, OUT/lights.usda and OUT/lights/*.exr.")
    p.add_argument("capture", help="capture manifest (capture.json or its folder)")
    p.add_argument("-o", "--output", required=True, help="output folder")
    p.add_argument("--voxel-size", type=_positive_float, default=None,
                   help="voxel edge in metres; default: one panorama pixel's footprint at --footprint-distance")
    p.add_argument("--bounds", default=None,
                   help="xmin,ymin,zmin,xmax,ymax,zmax in metres (write --bounds=-3,0,... for a leading minus); "
                        "default: where the rays reach within --max-distance")
    p.add_argument("--max-distance", type=_positive_float, default=3.0,
                   help="reach of the rays for the automatic bounds, metres; default 3")
    p.add_argument("--footprint-distance", type=_positive_float, default=2.0,
                   help="distance at which a voxel matches a pixel (automatic voxel size), metres; default 2")
    p.add_argument("--stride", type=_positive_int, default=1, help="use every N-th pixel per image axis; default 1")
    p.add_argument("--threshold", default=None,
                   help="seed threshold: a factor on the --threshold-percentile of voxel luminance (default 100), "
                        "or an absolute luminance such as 500nits")
    p.add_argument("--threshold-percentile", type=float, default=90.0,
                   help="percentile of voxel luminance the factor multiplies; default 90")
    p.add_argument("--min-energy-share", type=_share, default=0.01,
                   help="keep a light only if it carries this share of the captured energy; default 0.01")
    p.add_argument("--seed", action="append", default=[], metavar="X,Y,Z",
                   help="a user seed in world space (repeatable; --seed=-1.2,2.9,-0.6 for a leading minus); "
                        "replaces the automatic seeds")
    p.add_argument("--threads", type=_positive_int, default=None, help="worker threads; default all CPUs")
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
    p.add_argument("--size", type=_positive_float, required=True, help="edge of the square, metres")
    p.add_argument("--res", type=_positive_int, required=True, help="pixels per edge")
    p.add_argument("-o", "--output", required=True, help="output EXR (float32)")
    p.add_argument("--up", default=None, metavar="X,Y,Z", help="image up direction in the plane; default +Y (or -Z)")
    p.add_argument("--field", choices=["mean", "count", "luminance_variance", "log_luminance_variance"],
                   default="mean", help="what to sample (single slice); default mean radiance")
    p.add_argument("--sweep", type=_positive_int, default=None, metavar="N", help="number of parallel planes")
    p.add_argument("--sweep-step", type=_positive_float, default=None, metavar="M",
                   help="plane spacing, metres; default the voxel size")
    p.add_argument("--depth-map", default=None, metavar="EXR", help="output depth map (with --sweep)")
    p.add_argument("--threads", type=_positive_int, default=None, help="worker threads; default all CPUs")
    p.set_defaults(func=_cmd_focal_surface)


def main(argv=None) -> int:
    """Standalone entry point (``python -m usdibl.cli_spatial focal ...``)."""
    import logging

    from .errors import UsdiblError

    parser = argparse.ArgumentParser(prog="usdibl")
    parser.add_argument("-v", "--verbose", action="count", default=0)
    add_parsers(parser.add_subparsers(dest="command", metavar="COMMAND", required=True))
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING - 10 * min(args.verbose, 2),
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except UsdiblError as e:
        print(f"usdibl {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
