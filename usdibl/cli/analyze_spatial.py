"""``usdibl analyze TAKE --spatial OUT``: which lights of a spatial model vary over a take.

The take is analysed as ``usdibl analyze TAKE`` does (dome, SH order, compact sources), and the
lights and far field of the spatial output ``OUT`` are tracked through it
(:func:`usdibl.usd.light_tracks.measure_tracks`, nothing written): per light whether it varies
(needs time samples), its intensity range over the take, its hidden frames and flags; the far
field likewise; frames that see no light. ``--json``: one object, the take's analysis and
``spatial`` (:func:`usdibl.analyze.light_variation`).
"""
from __future__ import annotations

import argparse
import json
import logging
from typing import Callable

__all__ = ["cmd_analyze_spatial", "print_light_variation"]

log = logging.getLogger(__name__)


def print_light_variation(report: dict) -> None:
    """The text form of :func:`usdibl.analyze.light_variation`: one line per light, the far
    field and the frames that see no light."""
    frames = report["frames"]
    print(f"lights over the take ({len(frames)} frames, tolerance {100 * report['tolerance']:g} % plus noise): "
          f"{len(report['varying'])} of {len(report['lights'])} vary")
    for name, r in report["lights"].items():
        lo, hi = r["intensity_range"]
        hidden = r["hidden_frames"]
        state = ("varies" if r["varies"] else f"steady at {r['steady_scale']:.3f} (one value)" if r["steady_offset"]
                 else "steady")
        print(f"  {name}: {state}; intensity {lo:.3f}-{hi:.3f} of the static model, "
              f"change {100 * r['max_change']:.1f} % (bound {100 * r['bound'][0]:.1f} %); "
              f"hidden frames: {_frames(hidden) if hidden else 'none'}"
              f"{'; flagged ' + ', '.join(r['flags']) if r['flags'] else ''}")
    ff = report["far_field"]
    if ff is None:
        print("  far field: not seen through an opening (no far field or no opening in the spatial model)")
    else:
        lo, hi = ff["mean_radiance_range"]
        print(f"  far field: {'varies' if ff['varies'] else 'steady'}; mean radiance {lo:.4g}-{hi:.4g} nits "
              f"(static {ff['static_mean_radiance']:.4g}), {len(ff['segments'])} held segment(s)"
              f"{'; unseen frames: ' + _frames(ff['unseen_frames']) if ff['unseen_frames'] else ''}")
    if report["frames_without_light"]:
        print(f"  frames that see no light: {_frames(report['frames_without_light'])}")


def _frames(frames: list[int]) -> str:
    """Frame numbers as ranges: 1001-1004, 1010."""
    out, start = [], None
    for i, f in enumerate(frames):
        if start is None:
            start = f
        if i + 1 == len(frames) or frames[i + 1] != f + 1:
            out.append(str(start) if start == f else f"{start}-{f}")
            start = None
    return ", ".join(out)


def cmd_analyze_spatial(args: argparse.Namespace, analysis: object, print_analysis: Callable[[object, bool], None],
                        jsonable: Callable[[object], object]) -> int:
    """Track ``args.spatial``'s lights through ``args.capture`` and print the report after the
    take's ``analysis`` (``usdibl.analyze.Analysis``), printed by ``print_analysis`` (text) or
    made JSON-able by ``jsonable`` (``usdibl.cli.temporal``'s, passed in: no import back)."""
    from ..analyze import light_variation
    from ..usd.light_tracks import measure_tracks

    report = light_variation(measure_tracks(args.spatial, args.capture)["result"])
    if args.json:
        print(json.dumps(jsonable({**analysis.as_dict(), "spatial": report}), allow_nan=False))
    else:
        print_analysis(analysis, False)
        print_light_variation(report)
    return 0
