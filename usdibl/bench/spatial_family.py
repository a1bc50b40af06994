"""The spatial stage on a family of rooms it was not tuned on (issue 12 part 3).

``bench_spatial_family(out_dir, quick=False, count=None, seed=0)`` renders ``count`` seeded
members of :mod:`usdibl_samples.room_family` (seed 0 is the sample room), runs
:func:`usdibl.spatial.spatial_stage.run_spatial` with default settings on each and evaluates it
with :func:`usdibl.evaluation.family.evaluate_member`: light recall and precision, unmatched
light power, irradiance error at the test points against the truth and against one probe at
the grid centre, far-field error, and each room's time per step. It writes
``spatial-family.json`` and ``spatial-family.md`` (a table per room, the distribution over the
family, the rooms per class and each failure named) into ``out_dir``.

Nothing is tuned here: every room runs the stage's defaults.
"""
from __future__ import annotations

import json
import logging
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from ..errors import UsdiblError

__all__ = ["bench_spatial_family", "family_sizes", "run_member", "room_failures", "family_summary", "family_markdown"]

log = logging.getLogger(__name__)


def family_sizes(quick: bool) -> dict[str, Any]:
    """Sizes: full is the issue's (24 rooms, 512-wide lat-longs, 256 mirror balls, 12 frames of
    320 x 240); quick is a small family for a smoke run."""
    if quick:
        return {"count": 4, "latlong_res": 128, "mirrorball_res": 96, "views": 8, "camera_size": (160, 120, 125.0),
                "spp": 512, "width": 256}
    return {"count": 24, "latlong_res": 512, "mirrorball_res": 256, "views": 12, "camera_size": (320, 240, 250.0),
            "spp": 2048, "width": 1024}


def run_member(seed: int, work: Path, sz: Mapping[str, Any], *, threads: int | None = None) -> dict[str, Any]:
    """Render member ``seed``, run the spatial stage on it and evaluate it; a record (never raises
    for a stage failure: the record says why)."""
    from usdibl_samples.room_family import make_member, room_spec

    from ..capture.manifest import load_capture
    from ..evaluation.family import evaluate_member
    from ..spatial.spatial_stage import SpatialSettings, run_spatial

    spec = room_spec(seed)
    res = sz["mirrorball_res"] if spec["capture"]["projection"] == "mirrorball" else sz["latlong_res"]
    member = work / f"room_{seed:04d}"
    t = time.perf_counter()
    make_member(member, seed, res=res, views=sz["views"], camera_size=sz["camera_size"])
    rec: dict[str, Any] = {"seed": seed, "classes": spec["classes"], "capture_seconds": time.perf_counter() - t,
                           "size": spec["size"], "res": res}
    out = work / f"spatial_{seed:04d}"
    try:
        r = run_spatial(load_capture(member), out, SpatialSettings())
    except UsdiblError as exc:
        rec["failed"] = f"{type(exc).__name__}: {exc}"
        return rec
    except Exception as exc:  # a bug, not bad input: recorded with its traceback, the family goes on
        log.exception("spatial family: room %d: internal error", seed)
        rec["failed"] = f"internal error {type(exc).__name__}: {exc}"
        return rec
    rec.update(timings=dict(r.timings), wall_seconds=r.wall_seconds, summary=r.summary)
    rec["evaluation"] = evaluate_member(member, out, work / f"eval_{seed:04d}", spp=sz["spp"], width=sz["width"],
                                        threads=threads)
    rec["failures"] = room_failures(rec["evaluation"], spec)
    return rec


def _inside(spec: Mapping[str, Any], p: Sequence[float]) -> bool:
    s = spec["size"]
    return bool(abs(p[0]) <= s[0] / 2 + 0.05 and -0.05 <= p[1] <= s[1] + 0.05 and abs(p[2]) <= s[2] / 2 + 0.05)


def room_failures(ev: Mapping[str, Any], spec: Mapping[str, Any]) -> list[str]:
    """Each missed target of a room as one sentence naming the light, point or far field."""
    out = []
    reach = _probe_distances(spec)
    for p in ev["lights"]["per_light"]:
        if p["counts"] and not p["found"]:
            n = p["nearest"]
            why = ("nothing extracted" if n is None else
                   f"nearest extracted {n['light']} is {100 * n['centre_m']:.0f} cm off, normal {n['normal_deg']:.0f} deg, "
                   f"area {100 * n['area']:.0f} %, radiance {100 * n['radiance']:.0f} % off")
            mount = f"{reach[p['name']][1]}, {reach[p['name']][0]:.1f} m from the nearest probe; " if p["name"] in reach else ""
            out.append(f"{p['shape']} {p['name']} ({mount}{100 * p['energy_share']:.0f} % of the energy) not found: {why}")
    for u in ev["lights"]["unmatched"]:
        where = "outside the room" if not _inside(spec, u["centre"]) else "inside the room"
        n = u["nearest_true"]
        near = "" if n is None else f"; nearest true light {n['light']} {100 * n['centre_m']:.0f} cm away"
        out.append(f"extracted {u['shape']} {u['light']} ({100 * u['power_share']:.0f} % of the extracted power) "
                   f"matches no true light, {where}{near}")
    for r in ev["irradiance"]["rows"]:
        if r["spatial_error"] >= 0.10:
            out.append(f"irradiance at {r['name']} off by {100 * r['spatial_error']:.0f} % "
                       f"(single probe {100 * r['single_error']:.0f} %)" + _geometry_words(r.get("geometry")))
    kind = spec.get("far_field", {}).get("kind", "?")
    for op in ev.get("openings", []):
        if not op["found"]:
            near = (f"nearest opening {100 * op['distance_m']:.0f} cm off, area x{op['area_ratio']:.2f}"
                    if "distance_m" in op else "no opening cut")
            out.append(f"{op['window']} on {op['wall']} (onto {kind}) not found as an opening: {near}"
                       + (f"; {op['unsure_regions']} region(s) flagged unsure" if op["unsure_regions"] else ""))
    ff = ev["far_field"]
    if ff is not None and ff["mean_error"] >= 0.10:
        walls = ff.get("error_over_walls")
        out.append(f"far field through the windows off by {100 * ff['mean_error']:.0f} % in mean luminance"
                   + ("" if walls is None else f" ({100 * walls:.1f} % of the wall luminance)"))
    return out


def _geometry_words(g: Mapping[str, Any] | None) -> str:
    """What the model's geometry looks like from a failing test point, in words (or nothing)."""
    from ..evaluation.family import point_cause

    cause = point_cause(g)
    if cause == "outside_model":
        return (f": outside the fitted room, {100 * g['escaped_share']:.0f} % of its directions leave the model "
                f"where the truth has walls")
    if cause == "geometry":
        return (f": other geometry, {100 * g['depth_mismatch_share']:.0f} % of its directions (of its worst face's "
                f"view {100 * g['face_mismatch_share']:.0f} %) meet another surface than the truth's (mostly "
                f"{g['mismatch_mesh']}); nearest surface {g['nearest_stage_m']:.2f} m, true {g['nearest_truth_m']:.2f} m")
    return ""


def _probe_distances(spec: Mapping[str, Any]) -> dict[str, tuple[float, str]]:
    """Light name -> (distance from its centre to the nearest probe (m), its mount)."""
    if spec.get("sample_room"):
        return {}
    from usdibl_samples.room_family import probe_positions

    p = probe_positions(spec["probe"])
    return {l["name"]: (float(np.min(np.linalg.norm(p - np.asarray(l["centre"]), axis=1))), l["mount"])
            for l in spec["lights"]}


def _quantiles(values: Sequence[float]) -> dict[str, float]:
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], dtype=np.float64)
    if v.size == 0:
        return {"n": 0}
    return {"n": int(v.size), "min": float(v.min()), "median": float(np.median(v)),
            "p90": float(np.percentile(v, 90)), "max": float(v.max())}


def _room_numbers(rec: Mapping[str, Any]) -> dict[str, Any]:
    ev = rec["evaluation"]
    rows = ev["irradiance"]["rows"]
    off = [r for r in rows if r["off_centre"]]
    worst = max(rows, key=lambda r: r["spatial_error"])
    return {"recall": ev["lights"]["recall"], "precision": ev["lights"]["precision"],
            "unmatched_power_share": ev["lights"]["unmatched_power_share"],
            "worst_error": worst["spatial_error"], "worst_point": worst["name"],
            "mean_error": float(np.mean([r["spatial_error"] for r in rows])),
            "single_mean_error": float(np.mean([r["single_error"] for r in rows])),
            "worst_ratio_off_centre": max((r["ratio"] for r in off), default=float("nan")),
            "far_field_error": None if ev["far_field"] is None else ev["far_field"]["mean_error"],
            "targets": ev["targets"]}


def family_summary(records: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """The distribution over the family, the targets met, and the rooms per class."""
    ok = [r for r in records if "evaluation" in r]
    nums = [_room_numbers(r) for r in ok]
    dist = {k: _quantiles([n[k] for n in nums]) for k in ("recall", "precision", "unmatched_power_share",
                                                          "worst_error", "mean_error", "single_mean_error",
                                                          "worst_ratio_off_centre", "far_field_error")}
    targets = {t: sum(n["targets"][t] for n in nums) for t in (nums[0]["targets"] if nums else {})}
    classes: dict[str, dict[str, Any]] = {}
    for r, n in zip(ok, nums):
        for c in r["classes"]:
            e = classes.setdefault(c, {"rooms": 0, "all_targets": 0, "worst_errors": [], "recalls": []})
            e["rooms"] += 1
            e["all_targets"] += all(n["targets"].values())
            e["worst_errors"].append(n["worst_error"])
            e["recalls"].append(n["recall"])
    for e in classes.values():
        e["median_worst_error"] = float(np.median(e.pop("worst_errors")))
        e["mean_recall"] = float(np.mean(e.pop("recalls")))
    from ..evaluation.family import point_cause

    causes: dict[str, int] = {}
    for r in ok:
        for row in r["evaluation"]["irradiance"]["rows"]:
            if row["spatial_error"] >= 0.10:
                c = point_cause(row.get("geometry"))
                causes[c] = causes.get(c, 0) + 1
    return {"rooms": len(records), "evaluated": len(ok), "stage_failed": [r["seed"] for r in records if "failed" in r],
            "failing_points_by_cause": causes,
            "targets_met": targets, "all_targets_met": sum(all(n["targets"].values()) for n in nums),
            "distribution": dist, "classes": classes}


def _pct(x: Any) -> str:
    return "n/a" if x is None or (isinstance(x, float) and not np.isfinite(x)) else f"{100 * x:.1f} %"


def _windows(ev: Mapping[str, Any]) -> str:
    """"found/true" windows of a room's evaluation ("n/a" without windows or the measure)."""
    ops = ev.get("openings")
    return f"{sum(o['found'] for o in ops)}/{len(ops)}" if ops else "n/a"


def _room_rows(records: Sequence[Mapping[str, Any]], stages: Sequence[str]) -> list[str]:
    lines = ["| seed | classes | lights true/extracted | recall | precision | unmatched power | worst irradiance "
             "error (where) | mean error (single probe) | worst ratio off centre | far field | windows found | "
             "time (s): " + ", ".join(stages) + " |", "| " + " | ".join(["---"] * 11) + " |"]
    for r in records:
        if "evaluation" not in r:
            lines.append(f"| {r['seed']} | {', '.join(r['classes'])} | stage failed: {r['failed']} |" + " |" * 8)
            continue
        n, ev = _room_numbers(r), r["evaluation"]
        t = ", ".join(f"{r['timings'].get(s, 0.0):.1f}" for s in stages)
        lines.append(f"| {r['seed']} | {', '.join(r['classes'])} | {ev['lights']['true_counted']}/"
                     f"{ev['lights']['extracted']} | {_pct(n['recall'])} | {_pct(n['precision'])} | "
                     f"{_pct(n['unmatched_power_share'])} | {_pct(n['worst_error'])} ({n['worst_point']}) | "
                     f"{_pct(n['mean_error'])} ({_pct(n['single_mean_error'])}) | {n['worst_ratio_off_centre']:.2f} | "
                     f"{_pct(n['far_field_error'])} | {_windows(ev)} | {t} (wall {r['wall_seconds']:.0f}) |")
    return lines


def family_markdown(result: Mapping[str, Any], stages: Sequence[str]) -> str:
    """The report: sizes, the table per room, the distribution, the classes, the failures."""
    s, sz, m = result["summary"], result["sizes"], result["machine"]
    label = "quick" if result["quick"] else "reduced sizes" if result.get("sizes_overridden") else "full sizes"
    lines = [f"# Spatial stage on the room family ({label})", "",
             f"Machine: {m.get('cpu')}, {m.get('cores')} cores. {s['rooms']} rooms (seeds {result['seeds'][0]}-"
             f"{result['seeds'][-1]}), lat-long {sz['latlong_res']} px wide, mirror ball {sz['mirrorball_res']} px, "
             f"{sz['views']} ordinary frames where a room has them; irradiance {sz['spp']} paths, truth width "
             f"{sz['width']}. Default settings everywhere.", "", "## Per room", ""]
    lines += _room_rows(result["rooms"], stages)
    lines += ["", "## Over the family", "", f"All targets met in {s['all_targets_met']} of {s['evaluated']} rooms; "
              "per target: " + ", ".join(f"{k} {v}/{s['evaluated']}" for k, v in s["targets_met"].items())
              + (f"; the stage failed on seeds {s['stage_failed']}" if s["stage_failed"] else "") + ".", "",
              "Test points 10 % off or more, by what the model's geometry looks like from them "
              "(`usdibl.evaluation.family.point_cause`): " + (", ".join(
                  f"{k} {v}" for k, v in sorted(s.get("failing_points_by_cause", {}).items())) or "none") + ".", "",
              "| measure | n | min | median | 90th pct | max |", "| --- | --- | --- | --- | --- | --- |"]
    for k, q in s["distribution"].items():
        if q.get("n"):
            f = (lambda x: f"{x:.2f}") if k == "worst_ratio_off_centre" else _pct
            lines.append(f"| {k} | {q['n']} | {f(q['min'])} | {f(q['median'])} | {f(q['p90'])} | {f(q['max'])} |")
    lines += ["", "## Per class", "", "| class | rooms | all targets met | mean recall | median worst error |",
              "| --- | --- | --- | --- | --- |"]
    for c, e in sorted(s["classes"].items()):
        lines.append(f"| {c} | {e['rooms']} | {e['all_targets']} | {_pct(e['mean_recall'])} | "
                     f"{_pct(e['median_worst_error'])} |")
    lines += ["", "## Failures, room by room", ""]
    for r in result["rooms"]:
        fl = [r["failed"]] if "failed" in r else r.get("failures", [])
        lines.append(f"- seed {r['seed']} ({', '.join(r['classes'])}): " + ("; ".join(fl) if fl else "none"))
    return "\n".join(lines) + "\n"


def bench_spatial_family(out_dir: str | os.PathLike, quick: bool = False, *, count: int | None = None,
                         seed: int = 0, threads: int | None = None, keep: str | os.PathLike | None = None,
                         sizes: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Run the family benchmark; writes ``spatial-family.json`` / ``.md`` into ``out_dir``.

    ``count`` rooms from ``seed`` (default: 24, quick 4); ``keep``: a folder to keep the
    captures and stages in (default: a temporary folder, removed); ``sizes``: overrides of
    :func:`family_sizes` (e.g. a smaller panorama on a small machine, reported as such).
    Each room's record is also appended to ``out_dir/spatial-family.rooms.jsonl`` as it is done.
    """
    from ..spatial.spatial_stage import STAGES
    from .report import machine, write_report

    sz = {**family_sizes(quick), **dict(sizes or {})}
    n = int(count if count is not None else sz["count"])
    work = Path(keep) if keep is not None else Path(tempfile.mkdtemp(prefix="usdibl-bench-family-"))
    work.mkdir(parents=True, exist_ok=True)
    rooms_log = Path(out_dir) / "spatial-family.rooms.jsonl"
    rooms_log.unlink(missing_ok=True)  # this run's rooms only
    try:
        records = []
        for s in range(int(seed), int(seed) + n):
            t = time.perf_counter()
            records.append(run_member(s, work, sz, threads=threads))
            rooms_log.parent.mkdir(parents=True, exist_ok=True)
            with open(rooms_log, "a", encoding="utf-8") as f:
                f.write(json.dumps(records[-1], default=_default) + "\n")
            log.info("spatial family: room %d in %.0f s", s, time.perf_counter() - t)
        result = {"machine": machine(), "quick": quick, "seeds": list(range(int(seed), int(seed) + n)),
                  "sizes": {k: list(v) if isinstance(v, tuple) else v for k, v in sz.items()},
                  "sizes_overridden": bool(sizes), "rooms": records}
        result["summary"] = family_summary(records)
        write_report(Path(out_dir), "spatial-family", json.loads(json.dumps(result, default=_default)),
                     family_markdown(result, STAGES))
        return result
    finally:
        if keep is None:
            shutil.rmtree(work, ignore_errors=True)


def _default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    return str(o)
