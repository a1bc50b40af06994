"""Benchmarks: speed and accuracy measured against a baseline run in the same process.

``usdibl bench SUITE -o DIR`` writes ``DIR/SUITE.json`` and ``DIR/SUITE.md``; the machine is
named in both. Suites: temporal, tradeoff, focal, spatial and scale (one module each here),
render (``usdibl_hydra.bench``); ``all`` runs temporal, render and focal.

The suites only measure: the evaluation they report (truth, single-probe baseline, error
tables) is :mod:`usdibl.evaluation`, the stages they run are the library's.
"""
from __future__ import annotations

from pathlib import Path

from ..errors import SettingsError
from .report import machine, write_report

__all__ = ["run_bench", "machine", "write_report", "SUITES", "ALL_SUITES"]


#: every suite ``usdibl bench`` runs (``all`` runs :data:`ALL_SUITES`)
SUITES = ("temporal", "render", "focal", "spatial", "tradeoff", "scale", "spatial-family", "geometry-family",
          "takes-family")
ALL_SUITES = ("temporal", "render", "focal")


def run_bench(suite: str, out_dir: Path, quick: bool = False, *, family: int | None = None,
              seed: int = 0, temporal_family: int | None = None) -> dict:
    """Run one suite (or ``all``) into ``out_dir``; its result, or all results with a summary.

    ``family`` (with ``spatial`` or ``spatial-family``): the number of seeded rooms of the room
    family to run, from ``seed`` on (:func:`usdibl.bench.spatial_family.bench_spatial_family`).

    Raises
    ------
    SettingsError
        For an unknown suite name, or ``family`` with another suite.
    """
    suites = SUITES
    if temporal_family is not None or suite == "takes-family":   # issue 15's targets over seeded takes
        if suite not in ("spatial", "takes-family"):
            raise SettingsError(f"--temporal-family goes with the spatial suite, not {suite!r}")
        from .takes_family import bench_takes_family

        return bench_takes_family(out_dir, quick=quick, count=temporal_family or 6, seed=seed)
    if family is not None:
        if suite not in ("spatial", "spatial-family"):
            raise SettingsError(f"--family goes with the spatial suite, not {suite!r}")
        from .spatial_family import bench_spatial_family

        return bench_spatial_family(out_dir, quick=quick, count=family, seed=seed)
    names = ALL_SUITES if suite == "all" else (suite,)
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
        elif name == "geometry-family":   # the room-box fit alone, against the true box
            from .geometry_family import bench_geometry_family as fn
        else:
            raise SettingsError(f"unknown benchmark suite {name!r} (choose from {', '.join(suites)}, all)")
        results[name] = fn(out_dir, quick=quick)
    if len(results) == 1:
        return next(iter(results.values()))
    return {"summary": {k: v.get("summary", {}) for k, v in results.items()}, "suites": results}
