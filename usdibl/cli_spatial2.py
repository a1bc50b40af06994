"""Command-line hook of the spatial stage: ``usdibl spatial CAPTURE -o OUT``.

Runs the whole spatial pipeline (focal volume and lights, point cloud, geometry, reprojected
HDR textures, far field) and writes ``OUT/spatial.usda`` (see
:mod:`usdibl.spatial.spatial_stage`). ``--from-stage EDITED.usda`` reruns the later stages on a
user-edited stage without recomputing the earlier ones; ``--user-geometry LAYER`` uses meshes
from a USD layer instead of (or, with ``--user-geometry-mode add``, beside) the automatic ones.

The main ``usdibl`` command registers it with :func:`add_parsers`; user errors raise
:class:`usdibl.errors.UsdiblError` subclasses, which it prints as one line (exit code 2).
"""
from __future__ import annotations

import argparse
import sys

from .cli_spatial import _positive_float, _positive_int, add_light_encoding_argument, add_scheduler_arguments
from .errors import UsdiblError

__all__ = ["add_parsers", "main"]


def _cmd_spatial(args: argparse.Namespace) -> int:
    from .capture.manifest import load_capture
    from .spatial.spatial_stage import SpatialSettings, run_spatial

    settings = SpatialSettings(texel_size=args.texel_size, stride=args.stride, tolerance=args.geometry_tolerance,
                               analysis_tolerance=args.tolerance,
                               voxel_size=args.voxel_size, max_distance=args.max_distance,
                               far_field_width=args.far_field_width, use_frames=not args.no_frames,
                               user_geometry=args.user_geometry, user_geometry_mode=args.user_geometry_mode,
                               threads=args.threads, light_encoding=args.light_encoding)
    capture = load_capture(args.capture)
    result = run_spatial(capture, args.output, settings, from_stage=args.from_stage,
                         command=" ".join(["usdibl"] + list(sys.argv[1:])), scheduler=args.scheduler,
                         frames_per_task=args.frames_per_task)
    print(result.summary)
    return 0


def add_parsers(sub) -> None:
    """Add ``spatial`` to the ``usdibl`` sub-command parser."""
    p = sub.add_parser(
        "spatial", help="static capture -> spatially varying lighting (geometry, HDR textures, lights, far field)",
        description="Build the focal volume and extract lights, triangulate the ordinary HDR frames at their "
                    "known poses (and find surfaces by depth from focus), fit the room, furniture boxes and "
                    "remainder meshes, reproject every radiance sample onto them as HDR textures, build a far-field "
                    "dome for what leaves the room, and write OUT/spatial.usda sublayering all of it.")
    p.add_argument("capture", help="capture manifest (capture.json or its folder)")
    p.add_argument("-o", "--output", required=True, help="output folder (spatial.usda and its layers)")
    p.add_argument("--from-stage", default=None, metavar="EDITED.usda",
                   help="rerun reprojection and the far field on a user-edited stage (its meshes and lights), reusing "
                        "the focal volume and point cloud it references")
    p.add_argument("--texel-size", type=_positive_float, default=None, metavar="M",
                   help="texel edge in metres; default the samples' median footprint on the surfaces")
    p.add_argument("--stride", type=_positive_int, default=1, metavar="N",
                   help="use every N-th panorama pixel in each axis; default 1")
    p.add_argument("--geometry-tolerance", "--tol-m", dest="geometry_tolerance", type=_positive_float, default=0.05,
                   metavar="M", help="geometry tolerance in metres (RANSAC inliers, box fit, simplification); "
                                     "default 0.05")
    p.add_argument("--tolerance", type=_positive_float, default=None, metavar="T",
                   help="relative irradiance tolerance of usdibl analyze: decide (and record in the provenance) "
                        "whether the spatial model is needed; where one dome does, write only that dome (the "
                        "panorama nearest the positions' centroid, world-aligned)")
    p.add_argument("--user-geometry", default=None, metavar="LAYER",
                   help="USD layer whose meshes replace (or join, see --user-geometry-mode) the automatic geometry")
    p.add_argument("--user-geometry-mode", choices=["replace", "add"], default="replace",
                   help="replace the automatic geometry (default) or add the user's meshes beside it")
    p.add_argument("--no-frames", action="store_true",
                   help="ignore the ordinary HDR frames: geometry from the focal volume alone")
    p.add_argument("--voxel-size", type=_positive_float, default=None, metavar="M",
                   help="focal-volume voxel edge in metres; default the pixel footprint at 2 m")
    p.add_argument("--max-distance", type=_positive_float, default=3.0, metavar="M",
                   help="how far along each ray the focal volume reaches; default 3")
    p.add_argument("--far-field-width", type=int, default=256, metavar="W",
                   help="far-field dome width (height W/2); default 256")
    p.add_argument("--threads", type=_positive_int, default=None, help="worker threads; default all CPUs")
    add_scheduler_arguments(p)
    add_light_encoding_argument(p)
    p.set_defaults(func=_cmd_spatial)


def main(argv=None) -> int:
    """``python -m usdibl.cli_spatial2 spatial ...`` without the main CLI."""
    import logging

    parser = argparse.ArgumentParser(prog="usdibl")
    add_parsers(parser.add_subparsers(dest="command", metavar="COMMAND", required=True))
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except UsdiblError as e:
        print(f"usdibl {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
