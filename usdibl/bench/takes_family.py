"""A seeded family of takes (issue 15): the joined spatio-temporal model's targets per take.

``usdibl bench spatial --temporal-family K`` (or ``usdibl bench takes-family``): for each seed
of :func:`usdibl_samples.lit_room_video.take_variant` (seed 0 is the take of the tests and the
demo; other seeds vary the room's size, which light switches, dims, changes colour or stays,
the dimmer's end, the colour target, the far field's change, a fixed probe's position or the
moving path, and the frame count) the interreflecting take is made at the test
configuration's sizes with the static capture at a real capture's 512 px
(:data:`FULL_TAKE_SIZES`; ``quick``: the test configuration, :data:`TAKE_SIZES`), the spatial stage runs with ``surfaces="both"``,
the tracker joins the take, and :func:`usdibl.evaluation.spatiotemporal.evaluate_spatiotemporal`
measures (a) joined, (b) static and (c) temporal dome at the frames before, during and after
the changes (0, F // 2, F - 1), with the wall reflectance and the tracks' error against the
truth. Per take: issue 15's targets; over the family their distribution, the worst take
included. Writes ``takes-family.json`` / ``.md`` and one JSON line per take
(``takes-family.takes.jsonl``) as each is done.
"""
from __future__ import annotations

import json
import logging
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any, Mapping

import numpy as np

__all__ = ["TAKE_SIZES", "FULL_TAKE_SIZES", "run_take", "bench_takes_family", "takes_summary", "takes_markdown", "extent_area"]

log = logging.getLogger(__name__)

#: The test configuration of tests/evaluation/test_spatiotemporal.py: 128 x 64 static panoramas
#: at 2 x 2 sub-pixels and 8 paths (at 1 x 1 the take's ceiling was fitted at 2.07 m), frames
#: 64 x 32; the models' irradiance at MODEL_SPP, the truth's at 4096 paths, 2048 wall rays.
TAKE_SIZES = {"res": 64, "spatial_res": 128, "supersample": 2, "spp": 8, "truth_spp": 4096, "wall_rays": 2048}
#: The benchmark's sizes: the test configuration with the static capture at the room family's
#: full size (512 px lat-longs, ``usdibl.bench.spatial_family.family_sizes(False)``), what a real
#: capture has. At 128 px a panorama pixel is 15 cm on the walls against their 3 cm pattern and
#: the weakly textured +X wall is fitted 21-31 cm inside the room in 5 of 8 takes: the walls read
#: 8.6-15.4 % per ray; at 512 px seed 0 reads 2.8 % (texel 2.1 cm, every wall within 3 cm;
#: docs/reflectance.md, eighth session). ``quick`` keeps the test configuration.
FULL_TAKE_SIZES = {**TAKE_SIZES, "spatial_res": 512}
#: Issue 15's intensity-track target (within 3 %).
TRACK_TARGET = 0.03
#: Issue 15's wall reflectance target (median error per ray under 5 %).
WALL_TARGET = 0.05


def _make_take(work: Path, variant, sz: Mapping[str, Any]) -> tuple[Path, Path]:
    """The take's two manifests, made once per variant and size (reused when ``work`` has it)."""
    from usdibl_samples.lit_room_video import FAR_FIELD_SUPERSAMPLE, LIGHT_SUPERSAMPLE, lit_room_video

    root = work / "take"
    static, take = root / "spatial" / "capture.json", root / "temporal" / "capture.json"
    stamp = root / "made.json"
    want = json.loads(json.dumps({"variant": variant.record(),
                                  "sizes": {k: sz[k] for k in ("res", "spatial_res", "supersample", "spp")},
                                  "frames_supersample": [LIGHT_SUPERSAMPLE, FAR_FIELD_SUPERSAMPLE]}))
    if stamp.is_file() and json.loads(stamp.read_text()) == want and take.is_file():
        return static, take
    shutil.rmtree(root, ignore_errors=True)
    lit_room_video(root, frames=variant.frames, res=sz["res"], spatial_res=sz["spatial_res"],
                   supersample=sz["supersample"], truth="interreflecting", spp=sz["spp"], moving=variant.moving,
                   seed=variant.seed, variant=variant)
    stamp.write_text(json.dumps(want))
    return static, take


def _track_errors(tracking, lights_layer: Path, truth: Mapping[str, Any]) -> dict[str, Any]:
    """Per tracked light, the worst error of the intensity the joined model carries (time samples
    where it varies, its steady value, else the static model's 1) against the true scale of the
    nearest true light (centres from the lights layer the tracker read: it can hold more lights
    than the extraction's list, e.g. a ceiling emitter)."""
    from ..usd.read import read_lights

    true_c = {t["name"]: np.asarray(t["centre"], np.float64) for t in truth["lights"]}
    true_area = {t["name"]: extent_area(t) for t in truth["lights"]}
    tracks = truth["light_tracks"]["lights"]
    recs = {l["name"]: l for l in read_lights(lights_layer)}
    centres = {k: np.asarray(l["world_from_light"], np.float64)[:3, 3] for k, l in recs.items()}
    out = {}
    for tr in tracking.tracks:
        name = min(true_c, key=lambda k: float(np.linalg.norm(true_c[k] - centres[tr.name])))
        authored = (tr.scale if tr.varies else np.full(tr.scale.shape, tr.steady_scale)
                    if tr.steady_offset else np.ones(tr.scale.shape))
        area = extent_area(recs[tr.name])
        out[tr.name] = {"truth": name, "role": tracks[name]["role"], "varies": bool(tr.varies),
                        "worst_error": float(np.max(np.abs(authored - np.asarray(tracks[name]["scale"])))),
                        "flags": list(tr.flags),
                        # the extracted extent against the true light's: a partly covered light's
                        # level carries it (docs/tracking.md, seventh session)
                        "area_ratio": area / true_area[name] if area and true_area[name] else None}
    return out


def extent_area(light: Mapping[str, Any]) -> float | None:
    """Emitting area (m^2) of a light record (``width`` x ``height`` of a rect, pi r^2 of a disk,
    4 pi r^2 of a sphere); None when the record names no size."""
    shape = str(light.get("shape", "rect"))
    if light.get("width") and light.get("height") and shape == "rect":
        return float(light["width"]) * float(light["height"])
    r = light.get("radius")
    if not r:
        return None
    return float((4.0 if shape == "sphere" else 1.0) * np.pi * float(r) ** 2)


def run_take(seed: int, work: str | os.PathLike, sizes: Mapping[str, Any] | None = None, *,
             threads: int | None = None) -> dict[str, Any]:
    """One take of the family: make (or reuse) it, run the stage, track, evaluate; its record."""
    from usdibl_samples.lit_room import write_cg_layer
    from usdibl_samples.lit_room_video import light_states, take_variant, video_room

    from ..capture.manifest import load_capture
    from ..errors import CaptureError
    from ..evaluation.spatiotemporal import MODEL_SPP, evaluate_spatiotemporal, wall_reflectance_error
    from ..spatial.spatial_stage import SpatialSettings, run_spatial
    from ..usd.light_tracks import track_lights

    sz = {**TAKE_SIZES, **dict(sizes or {})}
    variant = take_variant(seed)
    work = Path(work) / f"take_{seed:04d}"
    t0 = time.perf_counter()
    static, take = _make_take(work, variant, sz)
    t_take = time.perf_counter() - t0
    shutil.rmtree(work / "st", ignore_errors=True)
    sres = run_spatial(load_capture(static), work / "st", SpatialSettings(surfaces="both"), command="bench")
    try:
        tracking, entry = track_lights(work / "st", take, surfaces="both")
    except CaptureError as exc:   # the take refused (no light seen bright): the take fails every target
        log.warning("takes family: take %d refused by the tracker: %s", seed, exc)
        return {"seed": int(seed), "variant": variant.record(), "failed": f"tracking refused: {exc}",
                "lights_extracted": len(sres.lights), "room_fit": _room_fit(sres.report),
                "seconds": {"take": t_take, "stage": sres.wall_seconds, "total": time.perf_counter() - t0}}
    joined = write_cg_layer(work / "joined_reflectance.usda", entry, sphere=False, variant="reflectance")
    room = video_room(size=variant.size)
    n = variant.frames
    frames = sorted({0, n // 2, n - 1})
    res = evaluate_spatiotemporal(room, light_states(room, n, variant), joined, work / "st" / "spatial.usda", take,
                                  work / "eval", frames=frames, spp=MODEL_SPP, truth_spp=sz["truth_spp"],
                                  threads=threads)
    truth_s = json.loads((Path(static).parent / "truth.json").read_text())
    truth_t = json.loads((Path(take).parent / "truth.json").read_text())
    origins = load_capture(static).probe.world_from_probe()[:, :3, 3]
    texel = float(sres.report["decisions"]["texel_size"]["value"])
    walls = wall_reflectance_error(Path(static).parent / "truth.usda", joined, origins, truth_s["room"]["min"],
                                   truth_s["room"]["max"], rays=sz["wall_rays"], footprint_m=texel)
    tracks = _track_errors(tracking, work / "st" / "lights.usda", truth_t)
    return {"seed": int(seed), "variant": variant.record(), "frames_evaluated": frames,
            "lights_extracted": len(sres.lights), "lights_true": len(truth_t["lights"]),
            "room_fit": _room_fit(sres.report),
            "tracks": tracks, "track_worst": max((t["worst_error"] for t in tracks.values()), default=float("nan")),
            "roles_tracked": sorted({t["role"] for t in tracks.values()}),
            "summary": res["summary"], "rows": res["rows"], "walls": walls,
            "seconds": {"take": t_take, "stage": sres.wall_seconds, "evaluation": res["summary"]["seconds"],
                        "total": time.perf_counter() - t0}}


def _room_fit(report: Mapping[str, Any]) -> dict[str, Any]:
    """The stage's fitted room box (its frame) from ``report.json``'s geometry."""
    geo = report.get("geometry", {})
    return {"min": geo.get("room_min"), "max": geo.get("room_max")}


def _dist(values) -> dict[str, float]:
    v = np.asarray([x for x in values if x == x], np.float64)
    if not len(v):
        return {"median": float("nan"), "worst": float("nan"), "best": float("nan")}
    return {"median": float(np.median(v)), "worst": float(v.max()), "best": float(v.min())}


def takes_summary(records) -> dict[str, Any]:
    """Over the takes: how many meet each target, and each figure's median, best and worst (over
    the takes the tracker joined; a refused take meets no target and is listed in ``failed``)."""
    failed = [r["seed"] for r in records if "failed" in r]
    records = [r for r in records if "failed" not in r]
    s = [r["summary"] for r in records]
    return {"takes": len(records) + len(failed), "failed": failed,
            "target_error_met": sum(x["target_error_met"] for x in s),
            "target_ratio_met": sum(x["target_ratio_met"] for x in s),
            "target_ratio_met_rgb": sum(x["target_ratio_met_rgb"] for x in s),
            "tracks_met": sum(r["track_worst"] < TRACK_TARGET for r in records),
            "walls_met": sum(r["walls"]["median_abs_error"] < WALL_TARGET for r in records),
            "joined_worst_error": _dist(x["joined_worst_error"] for x in s),
            "worst_ratio_changing": _dist(x["worst_ratio_changing"] for x in s),
            "worst_ratio_changing_rgb": _dist(x["worst_ratio_changing_rgb"] for x in s),
            "track_worst": _dist(r["track_worst"] for r in records),
            "walls_median_abs_error": _dist(r["walls"]["median_abs_error"] for r in records),
            "walls_registered_median_abs_error": _dist(r["walls"]["registered"]["median_abs_error"] for r in records),
            # the rays whose fitted wall lies within MISPLACED_M of the true one, and the share beyond
            "walls_placed_median_abs_error": _dist(r["walls"].get("placed", {}).get("median_abs_error", float("nan"))
                                                   for r in records),
            "walls_misplaced_share": _dist(r["walls"].get("misplaced", {}).get("share", float("nan")) for r in records),
            "seconds_per_take": _dist(r["seconds"]["total"] for r in records)}


def _pct(v: float) -> str:
    return f"{100 * v:.1f} %"


def _walls_cell(w: Mapping[str, Any]) -> str:
    """Per ray / registered, and (when measured) the placed rays' figure and the misplaced share."""
    cell = f"{_pct(w['median_abs_error'])} / {_pct(w['registered']['median_abs_error'])}"
    if "placed" in w:
        cell += f" / {_pct(w['placed']['median_abs_error'])} ({100 * w['misplaced']['share']:.0f} %)"
    return cell


def takes_markdown(result: Mapping[str, Any]) -> str:
    """The family's table: a row per take, then the distribution."""
    m, sm = result["machine"], result["summary"]
    test_sizes = all(result["sizes"].get(k) == v for k, v in TAKE_SIZES.items())
    lines = ["# Issue 15's targets over a seeded family of takes", "",
             f"Machine: {m.get('cpu')}, {m.get('cores')} cores. Seeds {result['seeds']}; sizes {result['sizes']} "
             f"({'the test configuration' if test_sizes else 'not the test configuration'}); frames evaluated 0, "
             "F // 2, F - 1.", "",
             "| seed | room (m) | roles key / strip / lamp / accent | probe | frames | worst (a) (where) | "
             "ratio where changing, Y (where) / RGB | tracks worst | walls per ray / registered / placed "
             "(misplaced share) |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in result["takes"]:
        v = r["variant"]
        roles = " / ".join(role for _, role in v["roles"])
        probe = "moving" if v["moving"] else "fixed " + ", ".join(f"{c:g}" for c in v["probe"])
        if "failed" in r:
            lines.append(f"| {r['seed']} | {' x '.join(f'{c:g}' for c in v['size'])} | {roles} | {probe} | "
                         f"{v['frames']} | failed: {r['failed'].split(': ', 2)[-1][:100]} (ceiling fitted at y = "
                         f"{(r['room_fit']['max'] or [0, float('nan')])[1]:.2f} m, true {v['size'][1]:g}) | | | |")
            continue
        x = r["summary"]
        where = " ".join(str(w) for w in x["worst_joined_at"])
        rwhere = " ".join(str(w) for w in x["worst_ratio_at"]) if x["worst_ratio_at"] else "-"
        lines.append(f"| {r['seed']} | {' x '.join(f'{c:g}' for c in v['size'])} | {roles} | {probe} | "
                     f"{v['frames']} | {_pct(x['joined_worst_error'])} ({where}) | {x['worst_ratio_changing']:.2f} "
                     f"({rwhere}) / {x['worst_ratio_changing_rgb']:.2f} | {r['track_worst']:.3f} | "
                     f"{_walls_cell(r['walls'])} |")
    n = sm["takes"]
    lines += ["", f"Refused by the tracker (every target failed): {sm['failed'] or 'none'}; median and worst over "
              "the others.", "",
              "| target (takes of %d) | met | median | worst |" % n, "| --- | --- | --- | --- |",
              f"| irradiance < 10 % at every point and frame | {sm['target_error_met']} | "
              f"{_pct(sm['joined_worst_error']['median'])} | {_pct(sm['joined_worst_error']['worst'])} |",
              f"| a / min(b, c) <= 1/3 where the lights change (luminance) | {sm['target_ratio_met']} | "
              f"{sm['worst_ratio_changing']['median']:.2f} | {sm['worst_ratio_changing']['worst']:.2f} |",
              f"| the same in RGB (worst channel; not the issue's metric, see docs/reflectance.md) | "
              f"{sm['target_ratio_met_rgb']} | {sm['worst_ratio_changing_rgb']['median']:.2f} | "
              f"{sm['worst_ratio_changing_rgb']['worst']:.2f} |",
              f"| intensity tracks within 3 % | {sm['tracks_met']} | {sm['track_worst']['median']:.3f} | "
              f"{sm['track_worst']['worst']:.3f} |",
              f"| wall reflectance median error < 5 % per ray | {sm['walls_met']} | "
              f"{_pct(sm['walls_median_abs_error']['median'])} | {_pct(sm['walls_median_abs_error']['worst'])} |",
              f"| the same on the rays whose fitted wall lies within 15 cm of the true one (not a target) | - | "
              f"{_pct(sm['walls_placed_median_abs_error']['median'])} | "
              f"{_pct(sm['walls_placed_median_abs_error']['worst'])} |",
              "", f"Seconds per take: median {sm['seconds_per_take']['median']:.0f}, worst "
              f"{sm['seconds_per_take']['worst']:.0f}.", ""]
    return "\n".join(lines)


def bench_takes_family(out_dir: str | os.PathLike, quick: bool = False, *, count: int = 6, seed: int = 0,
                       keep: str | os.PathLike | None = None, threads: int | None = None,
                       sizes: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Run ``count`` takes from ``seed``; writes ``takes-family.json`` / ``.md`` into ``out_dir``.

    Sizes :data:`FULL_TAKE_SIZES` (static capture 512 px); ``quick``: the test configuration
    (:data:`TAKE_SIZES`, 128 px) with the truth's paths and the wall rays lowered to 1024
    (``sizes`` overrides any size; both reported); ``keep``: a folder for the takes and stages (reused between runs: a take is
    made once per seed and size), default a temporary folder, removed.
    """
    from .report import machine, write_report

    sz = {**(TAKE_SIZES if quick else FULL_TAKE_SIZES), **({"truth_spp": 1024, "wall_rays": 1024} if quick else {}),
          **dict(sizes or {})}
    work = Path(keep) if keep is not None else Path(tempfile.mkdtemp(prefix="usdibl-bench-takes-"))
    work.mkdir(parents=True, exist_ok=True)
    log_path = Path(out_dir) / "takes-family.takes.jsonl"
    log_path.parent.mkdir(parents=True, exist_ok=True)
    log_path.unlink(missing_ok=True)
    try:
        records = []
        for s in range(int(seed), int(seed) + int(count)):
            records.append(run_take(s, work, sz, threads=threads))
            with open(log_path, "a", encoding="utf-8") as f:
                f.write(json.dumps(records[-1], default=float) + "\n")
            log.info("takes family: take %d in %.0f s", s, records[-1]["seconds"]["total"])
        result = {"machine": machine(), "quick": quick, "seeds": list(range(int(seed), int(seed) + int(count))),
                  "sizes": sz, "takes": records, "summary": takes_summary(records)}
        write_report(Path(out_dir), "takes-family", result, takes_markdown(result))
        return result
    finally:
        if keep is None:
            shutil.rmtree(work, ignore_errors=True)
