"""Benchmarks: speed and accuracy measured against a baseline run in the same process.

``usdibl bench SUITE -o DIR`` writes ``DIR/SUITE.json`` and ``DIR/SUITE.md``; the machine is
named in both. Suites: temporal, tradeoff, focal, spatial and scale (one module each here),
render (``usdibl_hydra.bench``); ``all`` runs temporal, render and focal.

The suites only measure: the evaluation they report (truth, single-probe baseline, error
tables) is :mod:`usdibl.evaluation`, the stages they run are the library's.
"""
from __future__ import annotations

import json
import os
import platform
from pathlib import Path

from ..errors import SettingsError

__all__ = ["run_bench", "machine", "write_report"]


def machine() -> dict:
    """The machine a figure was measured on."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = None
    try:
        mem = round(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30, 1)
    except (ValueError, OSError):
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "memory_gib": mem, "python": platform.python_version(),
            "system": platform.platform()}


def write_report(out_dir: Path, name: str, result: dict, markdown: str) -> None:
    """Write ``out_dir/name.json`` (the result) and ``out_dir/name.md`` (the markdown)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / f"{name}.json").write_text(json.dumps(result, indent=2, default=float) + "\n")
    (out_dir / f"{name}.md").write_text(markdown)


def run_bench(suite: str, out_dir: Path, quick: bool = False) -> dict:
    """Run one suite (or ``all``) into ``out_dir``; its result, or all results with a summary.

    Raises
    ------
    SettingsError
        For an unknown suite name.
    """
    suites = ("temporal", "render", "focal", "spatial", "tradeoff", "scale", "spatial-family")
    names = ("temporal", "render", "focal") if suite == "all" else (suite,)
    results = {}
    for name in names:
        if name == "temporal":
            from .temporal import bench_temporal as fn
        elif name == "render":
            from usdibl_hydra.bench import bench_render as fn
        elif name == "focal":
            from .focal import bench_focal as fn
        elif name == "tradeoff":
            from .tradeoff import bench_tradeoff as fn
        elif name == "spatial":
            from .spatial import bench_spatial as fn
        elif name == "scale":
            from .scale import bench_scale as fn
        elif name == "spatial-family":
            from .spatial_family import bench_spatial_family as fn
        else:
            raise SettingsError(f"unknown benchmark suite {name!r} (choose from {', '.join(suites)}, all)")
        results[name] = fn(out_dir, quick=quick)
    if len(results) == 1:
        return next(iter(results.values()))
    return {"summary": {k: v.get("summary", {}) for k, v in results.items()}, "suites": results}
