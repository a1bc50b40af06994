"""``usdibl demo``, ``usdibl bench``, ``usdibl info`` and ``usdibl preview``: the built-in
sample run, the benchmarks, what is installed (:mod:`.info`) and the contact sheet of a stage
(:mod:`.preview`).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from .args import int_range, positive_int
from .outputs import check_output_folder

__all__ = ["add_parsers"]


def _cmd_demo(args: argparse.Namespace) -> int:
    from ..demo import run_demo

    out = check_output_folder(args.output)
    lines = run_demo(out, quick=args.quick, say=print)
    args.json_summary = {"output": str(out.absolute()), "quick": args.quick, "lines": lines,
                         "entries": sorted(p.name for p in out.iterdir()),
                         "layers": sorted(str(p.absolute()) for p in out.glob("*/*.usda"))}
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from ..bench import ALL_SUITES, run_bench

    result = run_bench(args.suite, check_output_folder(args.output), quick=args.quick, family=args.family,
                       seed=args.seed, temporal_family=args.temporal_family)
    print(json.dumps(result.get("summary", {}), indent=2))
    out = Path(args.output).absolute()
    names = ALL_SUITES if args.suite == "all" else (args.suite,)
    args.json_summary = {"suite": args.suite, "output": str(out), "quick": args.quick,
                         "summary": result.get("summary", {}),
                         "reports": sorted(str(p) for n in names for p in (out / f"{n}.json", out / f"{n}.md")
                                           if p.is_file())}
    return 0


def add_parsers(sub: Any) -> None:
    """Add ``demo``, ``bench`` and ``info`` to the ``usdibl`` sub-command parser."""
    p = sub.add_parser("demo", help="run the main job on the built-in sample data",
                       description="Make a synthetic capture from the built-in HDR panorama, run the temporal "
                                   "stage on it and say where the USD is and what it holds.")
    p.add_argument("-o", "--output", default="demo-out", help="output folder; default demo-out")
    p.add_argument("--quick", action="store_true", help="small frames")
    p.set_defaults(func=_cmd_demo)

    p = sub.add_parser("bench", help="speed and accuracy benchmarks (writes JSON and markdown)",
                       description="Measure speed against a baseline run in the same process.")
    from ..bench import ALL_SUITES, SUITES

    p.add_argument("suite", nargs="?", default="temporal", choices=(*SUITES, "all"), metavar="SUITE",
                   help=f"{', '.join(SUITES)}, or all ({', '.join(ALL_SUITES)}); default temporal")
    p.add_argument("-o", "--output", default="docs/bench", help="output folder; default docs/bench")
    p.add_argument("--quick", action="store_true", help="smaller sizes, fewer repeats")
    p.add_argument("--family", type=positive_int, default=None, metavar="K",
                   help="with spatial: run K seeded rooms of the room family (docs/spatial_family.md)")
    p.add_argument("--temporal-family", type=positive_int, default=None, metavar="K",
                   help="with spatial: run K seeded takes of issue 15 (docs/bench/takes-family.md)")
    p.add_argument("--seed", type=int_range(0, 2**31 - 1), default=0, metavar="N",
                   help="with --family: the first room's seed (0: the sample room)")
    p.set_defaults(func=_cmd_bench)

    from .info import add_parsers as add_info
    from .preview import add_parsers as add_preview

    add_info(sub)
    add_preview(sub)
