"""``usdibl spatial CAPTURE -o OUT``: the whole spatial stage.

Runs the whole spatial pipeline (focal volume and lights, point cloud, geometry, reprojected
HDR textures, far field) and writes ``OUT/spatial.usda`` (see
:mod:`usdibl.spatial.spatial_stage`). ``--from-stage EDITED.usda`` reruns the later stages on a
user-edited stage without recomputing the earlier ones; ``--user-geometry LAYER`` uses meshes
from a USD layer instead of (or, with ``--user-geometry-mode add``, beside) the automatic ones.
"""
from __future__ import annotations

import argparse
import sys
from typing import Any, Sequence

from .args import (add_light_encoding_argument, add_scheduler_arguments, even_width, open_unit, parse_threshold,
                   parse_vec3, positive_float, positive_int)
from .outputs import check_output_folder

__all__ = ["add_parsers", "main", "MAX_FAR_FIELD_WIDTH"]

#: Widest far-field dome (texels): 16k, the temporal stage's limit; the dome is one float RGB
#: lat-long (1.5 GiB at 16k), far beyond what the window's few degrees of the sphere resolve.
MAX_FAR_FIELD_WIDTH = 16384


def _light_settings(args: argparse.Namespace) -> Any:
    """``--threshold`` (a factor on the voxel-luminance percentile, or ``Lnits``) and ``--seed``
    override the light extraction's automatic threshold and seeds."""
    from ..spatial.lights import LightSettings

    kw: dict = {}
    if args.threshold is not None:
        kind, value = parse_threshold(args.threshold)
        kw.update({"threshold": value} if kind == "absolute" else {"threshold_factor": value,
                                                                  "threshold_method": "percentile"})
    if args.seed:
        kw["seeds"] = tuple(parse_vec3(s, "--seed") for s in args.seed)
    return LightSettings(**kw)


def _cmd_spatial(args: argparse.Namespace) -> int:
    from ..capture.manifest import load_capture
    from ..spatial.spatial_stage import SpatialSettings, run_spatial

    check_output_folder(args.output)
    settings = SpatialSettings(texel_size=args.texel_size, stride=args.stride, tolerance=args.geometry_tolerance,
                               analysis_tolerance=args.tolerance, lights=_light_settings(args),
                               voxel_size=args.voxel_size, max_distance=args.max_distance,
                               far_field_width=args.far_field_width, use_frames=not args.no_frames,
                               user_geometry=args.user_geometry, user_geometry_mode=args.user_geometry_mode,
                               threads=args.threads, light_encoding=args.light_encoding, surfaces=args.surfaces,
                               dome_schema=args.dome_schema)
    capture = load_capture(args.capture)
    temporal = load_capture(args.temporal) if args.temporal else None  # fails before the long run
    from ..progress import progress
    from ..spatial.spatial_stage import SPATIAL_PHASES

    with progress(len(SPATIAL_PHASES), "spatial", unit="phase", labels=SPATIAL_PHASES) as step:  # stderr; -q: none
        result = run_spatial(capture, args.output, settings, from_stage=args.from_stage,
                             command=" ".join(["usdibl"] + list(sys.argv[1:])), scheduler=args.scheduler,
                             frames_per_task=args.frames_per_task, progress=step)
    print(result.summary)
    args.json_summary = {"output": str(result.out), "layer": str(result.layer), "lights": len(result.lights),
                         "textures": sorted(result.textures), "openings": len(result.report.get("openings", ())),
                         "decisions": result.report.get("decisions", {}), "from_stage": args.from_stage,
                         "wall_seconds": round(result.wall_seconds, 3)}
    if temporal is not None:
        _track_temporal(args, temporal)
    return 0


def _track_temporal(args: argparse.Namespace, temporal: Any) -> None:
    """--temporal: per-light intensity / colour tracks and the far field over the probe video
    (OUT/spatiotemporal.usda); the summary names what varies and what is flagged."""
    import logging

    from ..usd.light_tracks import track_lights

    tracking, entry = track_lights(args.output, temporal.path, surfaces=args.surfaces)
    varying = tracking.varying
    flagged = {t.name: list(t.flags) for t in tracking.tracks if t.flags}
    if isinstance(getattr(args, "json_summary", None), dict):
        args.json_summary["temporal"] = {"layer": str(entry), **tracking.as_dict(),
                                         "emissive_under_changing_lights": bool(varying and args.surfaces != "reflectance")}
    ff = tracking.far_field
    far = ("no far field seen through an opening" if ff is None else
           f"far field {'varies' if ff.varies else 'steady'} (its mean radiance moves by up to "
           f"{100 * ff.max_change:.1f} %{', ' + str(len(ff.domes)) + ' textures' if ff.varies else ': no time samples'}"
           f"{', ' + ', '.join(ff.flags) if ff.flags else ''})")
    print(f"wrote {entry} ({len(tracking.frames)} frames; lights that vary: {', '.join(varying) or 'none'}; {far}"
          f"{'; flagged: ' + str(flagged) if flagged else ''}"
          f"{'; frames that see no light: ' + str(tracking.frames_without_light) if tracking.frames_without_light else ''}"
          f"{'' if tracking.occlusion_tested else '; occlusion not tested: no geometry.usdc'})")
    if varying and args.surfaces != "reflectance":
        msg = (f"lights {', '.join(varying)} vary over the take but the {'default (emissive) variant of ' if args.surfaces == 'both' else ''}"
               "emissive surfaces keep the set's walls as captured: the lights themselves follow the tracks, the light "
               "they cast on the walls does not (use --surfaces reflectance; flagged on /World/Geometry)")
        logging.getLogger(__name__).warning(msg)
        print(f"warning: {msg}")


def add_parsers(sub: Any) -> None:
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
    p.add_argument("--texel-size", type=positive_float, default=None, metavar="M",
                   help="texel edge in metres; default the samples' median footprint on the surfaces")
    p.add_argument("--stride", type=positive_int, default=1, metavar="N",
                   help="use every N-th panorama pixel in each axis; default 1")
    p.add_argument("--geometry-tolerance", "--tol-m", dest="geometry_tolerance", type=positive_float, default=0.05,
                   metavar="M", help="geometry tolerance in metres (RANSAC inliers, box fit, simplification); "
                                     "default 0.05")
    p.add_argument("--tolerance", type=open_unit, default=None, metavar="T",
                   help="relative irradiance tolerance of usdibl analyze, in (0, 1): decide (and record in the provenance) "
                        "whether the spatial model is needed; where one dome does, write only that dome (the "
                        "panorama nearest the positions' centroid, world-aligned)")
    p.add_argument("--user-geometry", default=None, metavar="LAYER",
                   help="USD layer whose meshes replace (or join, see --user-geometry-mode) the automatic geometry")
    p.add_argument("--user-geometry-mode", choices=["replace", "add"], default="replace",
                   help="replace the automatic geometry (default) or add the user's meshes beside it")
    p.add_argument("--no-frames", action="store_true",
                   help="ignore the ordinary HDR frames: geometry from the focal volume alone")
    p.add_argument("--voxel-size", type=positive_float, default=None, metavar="M",
                   help="focal-volume voxel edge in metres; default the pixel footprint at 2 m")
    p.add_argument("--max-distance", type=positive_float, default=None, metavar="M",
                   help="how far along each ray the focal volume reaches; default from the data: every ray's first "
                        "3 m and out to where the bright rays meet (the lights), at most 12 m from the capture")
    p.add_argument("--threshold", default=None,
                   help="light threshold: a luminance in nits (e.g. 500nits) or a factor on the 90th percentile of "
                        "voxel luminance (e.g. 100); default chosen from the data (energy-weighted Otsu split and "
                        "the gap between walls and lights in log luminance), recorded in the provenance")
    p.add_argument("--seed", action="append", default=[], metavar="X,Y,Z",
                   help="a light seed in world space (repeatable; --seed=-1.2,2.9,-0.6 for a leading minus); "
                        "replaces the automatic seeds")
    p.add_argument("--far-field-width", type=even_width(8, MAX_FAR_FIELD_WIDTH), default=256, metavar="W",
                   help="far-field dome width (height W/2); default 256")
    p.add_argument("--dome-schema", choices=["DomeLight_1", "DomeLight"], default="DomeLight_1",
                   help="the far-field / single-probe dome: DomeLight_1 (USD 23.11+, poleAxis authored) or the "
                        "plain DomeLight for older packages; both light the same (docs/method.md 4.1)")
    p.add_argument("--threads", type=positive_int, default=None, help="worker threads; default all CPUs")
    add_scheduler_arguments(p)
    add_light_encoding_argument(p)
    p.add_argument("--surfaces", choices=["emissive", "reflectance", "both"], default="emissive",
                   help="mesh materials: the captured radiance as emission (default), the diffuse reflectance "
                        "estimated as pi L / E (lit by the lights and far field, so CG objects shadow the set), "
                        "or both in a 'surfaces' variant set")
    p.add_argument("--temporal", default=None, metavar="TEMPORAL_CAPTURE",
                   help="a probe video of the same set in the same world frame: track each extracted light's "
                        "intensity and colour per frame (time samples on inputs:intensity / inputs:color where "
                        "a light changes by more than 1 %% plus its noise) and the far field seen through the "
                        "openings (a texture per change, textures/farfield.<frame>.exr) into OUT/tracks.usda, and "
                        "write OUT/spatiotemporal.usda (the tracks over spatial.usda); see usdibl analyze TAKE "
                        "--spatial OUT")
    p.set_defaults(func=_cmd_spatial)


def main(argv: Sequence[str] | None = None) -> int:
    """Standalone entry point (``python -m usdibl.cli.spatial spatial ...``)."""
    from .app import run_standalone

    return run_standalone(add_parsers, argv)


if __name__ == "__main__":
    sys.exit(main())
