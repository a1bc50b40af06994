"""Benchmark and evaluation of the spatial stage on the synthetic room.

``bench_spatial(out_dir, quick=False)`` makes a spatial capture of the default room
(:func:`usdibl_samples.captures.spatial`: lat-long panoramas on a 3 x 3 x 3 grid and ordinary
HDR frames), runs :func:`usdibl.spatial.spatial_stage.run_spatial` on it and measures:

- **the evaluation the paper made by eye, as numbers**
  (:func:`usdibl.evaluation.evaluate_irradiance`):
  irradiance on the six faces of a diffuse test object (normals +-X, +-Y, +-Z) at several
  positions (the room centre, near the key light, in a corner, near the window, ...), from
  (a) the truth (the room's exact radiance oracle ``Room.radiance`` integrated over the
  sphere with exact lat-long texel solid angles), (b) the spatial stage (``spatial.usda``
  rendered by ``usdibl_hydra.irradiance_at``, which reads only USD) and (c) traditional IBL (one
  dome from the single panorama nearest the room centre, also rendered by usdibl_hydra); the
  relative error of (b) and (c) against (a) per position; and for a glossy sphere, the
  appearance error (its rendered pixels) of (b) and (c) against the truth scene
  (``truth.usda``) rendered the same way;
- **geometry error** (:func:`usdibl.evaluation.geometry_error`): distances from points sampled uniformly on the
  reconstructed surfaces to the nearest true surface (median, 90th percentile) and back
  (coverage);
- **wall texture error** (:func:`usdibl.evaluation.wall_texture_error`): the reconstructed radiance of the room's
  walls, floor and ceiling seen head-on through the USD stage against the truth textures;
- **timings** of every step on the default room, and how they grow with the number of samples
  (ray stride) and the texture resolution (texel size), with the evaluation error for each
  texel density and stride;
- the same evaluation for a capture with **no ordinary frames** (geometry from the focal
  volume alone);
- side-by-side renders (truth, spatial, single probe) tone-mapped through OpenColorIO;
- the **time-varying case** (:func:`bench_time_varying`): the take of
  :func:`usdibl_samples.lit_room_video.lit_room_video`, the reflectance solve's cost against
  the emissive spatial run, and the per-frame tracking of the lights and the far field against
  reading the take's frames, all in one process, with the tracks' errors against the truth.

It writes ``spatial.json`` (the returned dict) and ``spatial.md`` into ``out_dir`` and the
images into ``out_dir`` (``spatial_side_by_side.png``). The measurements themselves live in
:mod:`usdibl.evaluation`; this module only runs them at the benchmark's sizes.

References
----------
Unger, J., Kronander, J., Larsson, P., Gustavson, S., Ynnerman, A. (2013). Temporally and
spatially varying image based lighting using HDR-video. EUSIPCO 2013, section 5 (the comparison with single-probe IBL, by eye).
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
from ..evaluation import evaluation_table, no_frames_copy, render_side_by_side, run_evaluation

__all__ = ["bench_spatial", "bench_time_varying", "time_varying_markdown"]

log = logging.getLogger(__name__)


def _sizes(quick: bool) -> dict[str, Any]:
    """The benchmark's sizes: the quick run is about a tenth of the full one's time."""
    return {"res": 256 if quick else 512,                 # panorama width (px)
            "cameras": 12 if quick else 16,               # ordinary HDR frames
            "spp": 1024 if quick else 4096,               # paths per irradiance estimate
            "width": 512 if quick else 1024,              # truth integration lat-long width
            "glossy_res": 48 if quick else 96, "glossy_spp": 64 if quick else 256,
            "view_res": (160, 120) if quick else (320, 240), "view_spp": 32 if quick else 128,
            "strides": (2, 4) if quick else (1, 2, 4),
            "texels": (0.03, 0.08) if quick else (0.015, 0.03, 0.06, 0.12)}


def bench_spatial(out_dir: str | os.PathLike, quick: bool = False) -> dict[str, Any]:
    """Run the spatial benchmark and write ``spatial.json`` and ``spatial.md`` (see the module notes)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix="usdibl-bench-spatial-"))
    try:
        return _bench(out, work, quick)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _run_record(r) -> dict[str, Any]:
    return {"timings": dict(r.timings), "wall_seconds": r.wall_seconds, "summary": r.summary}


def _default_run(capture, cap_dir: Path, out: Path, work: Path, sz: Mapping[str, Any]) -> tuple[Any, dict, dict]:
    """The default run on the capture, its evaluation and the side-by-side renders."""
    from ..spatial.spatial_stage import SpatialSettings, run_spatial

    main_out = work / "spatial"
    r = run_spatial(capture, main_out, SpatialSettings())
    record = {**_run_record(r), "report": {k: r.report[k] for k in ("point_cloud", "geometry", "lights", "openings",
                                                                    "far_field", "reprojection", "decisions")
                                           if k in r.report}}
    ev = run_evaluation(cap_dir, main_out / "spatial.usda", work / "eval", spp=sz["spp"], width=sz["width"],
                        glossy_res=sz["glossy_res"], glossy_spp=sz["glossy_spp"])
    img = render_side_by_side(cap_dir / "truth.usda", main_out / "spatial.usda", ev["single_probe_stage"],
                              work / "view", out / "spatial_side_by_side.png", res=sz["view_res"],
                              spp=sz["view_spp"])
    img["png"] = Path(img["png"]).name
    ev["single_probe_stage"] = "single_probe.usda (the panorama nearest the room centre)"
    return r, {"default": record, "evaluation": ev}, img


def _no_frames_run(cap_dir: Path, work: Path, sz: Mapping[str, Any]) -> dict[str, Any]:
    """No ordinary frames: geometry from the focal volume alone."""
    from ..capture.manifest import load_capture
    from ..spatial.spatial_stage import SpatialSettings, run_spatial

    nf_dir = no_frames_copy(cap_dir, work / "capture_no_frames").parent
    nf_out = work / "spatial_no_frames"
    r_nf = run_spatial(load_capture(nf_dir), nf_out, SpatialSettings())
    ev_nf = run_evaluation(cap_dir, nf_out / "spatial.usda", work / "eval_nf", spp=sz["spp"], width=sz["width"],
                           glossy=False)
    return {**_run_record(r_nf), "evaluation": ev_nf}


def _stride_sweep(capture, cap_dir: Path, work: Path, sz: Mapping[str, Any], r_default, ev_default
                  ) -> list[dict[str, Any]]:
    """Growth with the number of samples (ray stride), and the evaluation error of each."""
    from ..spatial.spatial_stage import SpatialSettings, run_spatial

    sweeps = []
    for stride in sz["strides"]:
        if stride == 1:
            rr, ev = r_default, ev_default
        else:
            o = work / f"stride{stride}"
            try:
                rr = run_spatial(capture, o, SpatialSettings(stride=stride))
            except UsdiblError as exc:  # too coarse to model the room: record why
                sweeps.append({"kind": "stride", "stride": stride, "failed": str(exc)})
                continue
            ev = run_evaluation(cap_dir, o / "spatial.usda", work / f"eval_stride{stride}", spp=sz["spp"] // 2,
                                width=sz["width"], glossy=False)
        sweeps.append({"kind": "stride", "stride": stride, "samples": int(rr.report["reprojection"]["samples"]),
                       "timings": dict(rr.timings), "wall_seconds": rr.wall_seconds,
                       "texel_size": rr.report["decisions"]["texel_size"]["value"],
                       "mean_error": ev["irradiance"]["summary"]["spatial_mean_error"],
                       "wall_median_error": ev["wall_texture_error"]["median"]})
    return sweeps


def _texel_sweep(capture, cap_dir: Path, work: Path, sz: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Growth with the texture resolution (texel size, from the default run's stage), and its error."""
    from ..spatial.spatial_stage import SpatialSettings, run_spatial

    sweeps = []
    for texel in sz["texels"]:
        o = work / f"texel{texel:g}"
        rr = run_spatial(capture, o, SpatialSettings(texel_size=texel), from_stage=work / "spatial" / "spatial.usda")
        ev = run_evaluation(cap_dir, o / "spatial.usda", work / f"eval_texel{texel:g}", spp=sz["spp"] // 2,
                            width=sz["width"], glossy=False)
        texels_total = int(sum(v["texels"] for v in rr.textures.values()))
        sweeps.append({"kind": "texel", "texel_size": texel, "texels": texels_total, "timings": dict(rr.timings),
                       "wall_seconds": rr.wall_seconds,
                       "mean_error": ev["irradiance"]["summary"]["spatial_mean_error"],
                       "wall_median_error": ev["wall_texture_error"]["median"]})
    return sweeps


def _summary(result: Mapping[str, Any]) -> dict[str, Any]:
    ev = result["evaluation"]
    return {
        "spatial_mean_error": ev["irradiance"]["summary"]["spatial_mean_error"],
        "single_mean_error": ev["irradiance"]["summary"]["single_mean_error"],
        "target_ratio_met": ev["irradiance"]["summary"]["target_ratio_met"],
        "target_error_met": ev["irradiance"]["summary"]["target_error_met"],
        "geometry_median_m": ev["geometry_error"]["reconstructed_to_truth"]["median_m"],
        "wall_texture_median_error": ev["wall_texture_error"]["median"],
        "no_frames_spatial_mean_error": result["no_frames"]["evaluation"]["irradiance"]["summary"]["spatial_mean_error"],
        "wall_seconds_default": result["default"]["wall_seconds"],
    }


def _bench(out: Path, work: Path, quick: bool) -> dict[str, Any]:
    """The benchmark's steps: capture, default run and its evaluation, no frames, sweeps, report."""
    from usdibl_samples import captures

    from ..capture.manifest import load_capture
    from ..spatial.spatial_stage import STAGES
    from .report import machine, write_report

    sz = _sizes(quick)
    t = time.perf_counter()
    cap_dir = work / "capture"
    captures.spatial(cap_dir, res=sz["res"], cameras=sz["cameras"])
    t_capture = time.perf_counter() - t
    capture = load_capture(cap_dir)
    result: dict[str, Any] = {"machine": machine(), "quick": quick,
                              "capture": {"grid": [3, 3, 3], "panorama": [sz["res"], sz["res"] // 2],
                                          "cameras": sz["cameras"], "seconds": t_capture}}
    r, runs, img = _default_run(capture, cap_dir, out, work, sz)
    result.update(runs)
    result["images"] = img
    result["no_frames"] = _no_frames_run(cap_dir, work, sz)
    result["sweeps"] = (_stride_sweep(capture, cap_dir, work, sz, r, result["evaluation"])
                        + _texel_sweep(capture, cap_dir, work, sz))
    result["time_varying"] = bench_time_varying(work / "time_varying", quick)
    result["summary"] = _summary(result)
    write_report(out, "spatial", json.loads(json.dumps(result, default=_default)),
                 _markdown(result, STAGES) + "\n" + "\n".join(time_varying_markdown(result["time_varying"])))
    return result


def _default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    return str(o)


def _markdown(result: Mapping[str, Any], stages: Sequence[str]) -> str:
    ev = result["evaluation"]
    m = result["machine"]
    lines = [f"# Spatial stage benchmark ({'quick' if result['quick'] else 'full'})", "",
             f"Machine: {m.get('cpu')}, {m.get('cores')} cores. Capture: 3x3x3 lat-long panoramas "
             f"{result['capture']['panorama'][0]}x{result['capture']['panorama'][1]}, "
             f"{result['capture']['cameras']} ordinary frames (made in {result['capture']['seconds']:.1f} s).", "",
             "## Irradiance on a diffuse test object (6 faces), errors against the truth", "",
             evaluation_table(ev["irradiance"]),
             f"Spatial IBL mean error {100 * ev['irradiance']['summary']['spatial_mean_error']:.1f} %, single probe "
             f"{100 * ev['irradiance']['summary']['single_mean_error']:.1f} %; targets (ratio <= 1/3 off centre, "
             f"< 10 % everywhere): {ev['irradiance']['summary']['target_ratio_met']}, "
             f"{ev['irradiance']['summary']['target_error_met']} ({ev['irradiance']['summary']['spp']} paths per "
             "estimate).", ""]
    if "glossy" in ev:
        g = ev["glossy"]
        lines += [f"Glossy sphere (metallic, roughness {g['roughness']}) at {tuple(g['centre'])}: mean pixel "
                  f"error spatial {100 * g['spatial_pixel_error']:.1f} %, single probe "
                  f"{100 * g['single_pixel_error']:.1f} %; error of its mean luminance spatial "
                  f"{100 * g['spatial_mean_error']:.1f} %, single probe {100 * g['single_mean_error']:.1f} %.", ""]
    ge, we = ev["geometry_error"], ev["wall_texture_error"]
    lines += [f"Geometry: reconstructed -> truth median {1000 * ge['reconstructed_to_truth']['median_m']:.1f} mm "
              f"(90th pct {1000 * ge['reconstructed_to_truth']['p90_m']:.1f} mm); truth -> reconstructed median "
              f"{1000 * ge['truth_to_reconstructed']['median_m']:.1f} mm (90th pct "
              f"{1000 * ge['truth_to_reconstructed']['p90_m']:.1f} mm).", "",
              f"Wall texture radiance: median relative error {100 * we['median']:.1f} %, "
              f"mean {100 * we['mean']:.1f} %, "
              f"90th pct {100 * we['p90']:.1f} %.", ""]
    nf = result["no_frames"]["evaluation"]
    lines += ["## No ordinary frames (geometry from the focal volume alone)", "", evaluation_table(nf["irradiance"]),
              f"Geometry median {1000 * nf['geometry_error']['reconstructed_to_truth']['median_m']:.1f} mm; wall "
              f"texture median error {100 * nf['wall_texture_error']['median']:.1f} %.", ""]
    lines += ["## Timings (s)", "", "| run | " + " | ".join(stages) + " | wall |",
              "| --- | " + " | ".join("---" for _ in stages) + " | --- |"]
    def row(name, tm, wall):
        return f"| {name} | " + " | ".join(f"{tm.get(s, 0.0):.2f}" for s in stages) + f" | {wall:.1f} |"
    lines.append(row("default", result["default"]["timings"], result["default"]["wall_seconds"]))
    lines.append(row("no frames", result["no_frames"]["timings"], result["no_frames"]["wall_seconds"]))
    for s in result["sweeps"]:
        if "failed" in s or (s["kind"] == "stride" and s["stride"] == 1):
            continue  # stride 1 is the default run
        name = f"stride {s['stride']}" if s["kind"] == "stride" else f"texel {s['texel_size']:g} m (from stage)"
        lines.append(row(name, s["timings"], s["wall_seconds"]))
    lines += ["", "## Sample stride and texel density against the evaluation error", "",
              "| run | samples / texels | texel (m) | irradiance mean error | wall texture median error |",
              "| --- | --- | --- | --- | --- |"]
    for s in result["sweeps"]:
        if "failed" in s:
            lines.append(f"| stride {s['stride']} | failed: {s['failed']} | | | |")
        elif s["kind"] == "stride":
            lines.append(f"| stride {s['stride']} | {s['samples']} samples | {s['texel_size']:.3f} | "
                         f"{100 * s['mean_error']:.1f} % | {100 * s['wall_median_error']:.1f} % |")
        else:
            lines.append(f"| texel {s['texel_size']:g} | {s['texels']} texels | {s['texel_size']:.3f} | "
                         f"{100 * s['mean_error']:.1f} % | {100 * s['wall_median_error']:.1f} % |")
    lines += ["", f"Side by side (truth | spatial | single probe): `{Path(result['images']['png']).name}`", ""]
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# the time-varying case (issue 15 part 2): the reflectance solve's and the per-frame tracking's cost


def _tv_sizes(quick: bool) -> dict[str, Any]:
    """The time-varying case's sizes: the demo's take (24 frames, 128 px, 2x2 supersampling) or
    a third of its frames when quick."""
    return {"frames": 8 if quick else 24, "res": 128, "spatial_res": 128, "spp": 8}


def _timed(fn, *args, **kw) -> tuple[Any, float]:
    t = time.perf_counter()
    return fn(*args, **kw), time.perf_counter() - t


def _tracking_costs(out_dir: Path, take: Path) -> dict[str, Any]:
    """Per-frame costs of the tracking, each against the baseline of reading the take's frames
    once in the same process: the lights (measure_tracks without the far field, less the read,
    with its setup: the lights layer, the occluder's BVH), the far field (the difference with it)
    and the whole write (track_lights)."""
    from ..capture.frames import load_probe_frame
    from ..capture.manifest import load_capture
    from ..usd.light_tracks import measure_tracks, track_lights

    capture = load_capture(take)
    n = len(capture.probe.frames)
    _, t_read = _timed(lambda: [load_probe_frame(capture, i, digest="none") for i in range(n)])
    _, t_lights = _timed(measure_tracks, out_dir, take, far_field=False)  # reads the frames too
    _, t_both = _timed(measure_tracks, out_dir, take)
    (result, entry), t_write = _timed(track_lights, out_dir, take, surfaces="both")
    lights, far = max(t_lights - t_read, 0.0), max(t_both - t_lights, 0.0)
    return {"frames": n, "read_s": t_read, "lights_s": t_lights, "lights_and_far_field_s": t_both,
            "track_lights_s": t_write, "ms_per_frame": {"read": 1e3 * t_read / n, "lights": 1e3 * lights / n,
                                                        "far_field": 1e3 * far / n},
            "ratio_to_read": {"lights": lights / t_read, "far_field": far / t_read, "track_lights": t_write / t_read},
            "result": result, "entry": str(entry)}


def _track_errors(result: Any, lights: Sequence[Any], truth: Mapping[str, Any]) -> dict[str, Any]:
    """Each tracked light against the take's truth (matched by nearest centre) and the far field's
    per-frame mean radiance, relative to its first frame, against the truth's sky scale."""
    centres = {t["name"]: np.asarray(t["centre"]) for t in truth["lights"]}
    tracks = truth["light_tracks"]["lights"]
    out: dict[str, Any] = {"lights": {}}
    by_name = {light.name: np.asarray(light.centre) for light in lights}
    for tr in result.tracks:
        if tr.name not in by_name:
            continue
        name = min(centres, key=lambda k: float(np.linalg.norm(centres[k] - by_name[tr.name])))
        want = np.asarray(tracks[name]["scale"], np.float64)
        on = want > 0.05
        rel = np.abs(tr.scale[on] / want[on] - 1.0) if on.any() else np.zeros(1)
        out["lights"][tr.name] = {"truth": name, "role": tracks[name]["role"], "varies": tr.varies,
                                  "worst_rel_error_on": float(rel.max()), "flags": list(tr.flags)}
    ff = result.far_field
    if ff is not None and "far_field_track" in truth:
        scale = np.asarray(truth["far_field_track"]["scale"], np.float64)
        rel = ff.mean_radiance / ff.mean_radiance[0] / (scale / scale[0]) - 1.0
        out["far_field"] = {"varies": ff.varies, "textures": len(ff.domes), "worst_rel_error": float(np.abs(rel).max()),
                            "seen_texels_min": int(ff.seen.min()), "flags": list(ff.flags)}
    return out


def bench_time_varying(work: str | os.PathLike, quick: bool = False) -> dict[str, Any]:
    """The time-varying case: the take of :func:`usdibl_samples.lit_room_video.lit_room_video`
    (interreflecting truth), the spatial stage with emissive surfaces (the baseline), the same
    stage with both surfaces (its reflectance phase: the solve's cost as a ratio to the baseline
    run), and the tracking's per-frame cost (ratios to reading the
    take's frames), all in this process; with the tracks' errors against the truth."""
    from usdibl_samples.lit_room_video import lit_room_video

    from ..capture.manifest import load_capture
    from ..spatial.spatial_stage import SpatialSettings, run_spatial
    from .report import machine

    work = Path(work)
    sz = _tv_sizes(quick)
    (static, take), t_take = _timed(lit_room_video, work / "take", frames=sz["frames"], res=sz["res"],
                                    spatial_res=sz["spatial_res"], truth="interreflecting", spp=sz["spp"])
    capture = load_capture(static)
    emissive = run_spatial(capture, work / "emissive", SpatialSettings(surfaces="emissive"))
    # a whole run, not from_stage: the same phases timed as in the baseline (a from_stage rerun
    # also lost the openings the far field's tracking needs, before 71c9c97)
    refl = run_spatial(capture, work / "joined", SpatialSettings(surfaces="both"))
    t_refl = float(refl.timings.get("reflectance", 0.0))
    costs = _tracking_costs(work / "joined", take)
    truth = json.loads((Path(take).parent / "truth.json").read_text())
    errors = _track_errors(costs.pop("result"), refl.lights, truth)
    return {"machine": machine(), "quick": quick, "take": {**sz, "seconds": t_take},
            "spatial_emissive_s": emissive.wall_seconds, "spatial_both_s": refl.wall_seconds,
            "reflectance_s": t_refl, "reflectance_ratio_to_emissive_run": t_refl / max(emissive.wall_seconds, 1e-9),
            "reflectance_report": refl.report.get("reflectance", {}), "tracking": costs, "errors": errors}


def time_varying_markdown(tv: Mapping[str, Any]) -> list[str]:
    """The time-varying section of spatial.md."""
    m, tr = tv["machine"], tv["tracking"]
    lines = ["## Time-varying case (issue 15 part 2)", "",
             f"Machine: {m.get('cpu')}, {m.get('cores')} cores. The take of lit_room_video (interreflecting truth, "
             f"{tv['take']['frames']} frames, {tv['take']['res']} px; made in {tv['take']['seconds']:.1f} s).", "",
             "| cost | seconds | ratio to baseline (same process) |", "| --- | --- | --- |",
             f"| spatial stage, emissive (baseline) | {tv['spatial_emissive_s']:.1f} | 1 |",
             f"| spatial stage, `--surfaces both` | {tv['spatial_both_s']:.1f} | "
             f"{tv['spatial_both_s'] / max(tv['spatial_emissive_s'], 1e-9):.2f} |",
             f"| reflectance solve (its phase of `--surfaces both`) | {tv['reflectance_s']:.2f} | "
             f"{tv['reflectance_ratio_to_emissive_run']:.2f} of the emissive run |",
             f"| reading the take's frames (baseline), per frame | {tr['ms_per_frame']['read'] / 1e3:.4f} | 1 |",
             f"| light tracking, per frame | {tr['ms_per_frame']['lights'] / 1e3:.4f} | "
             f"{tr['ratio_to_read']['lights']:.1f}x reading |",
             f"| far-field tracking, per frame | {tr['ms_per_frame']['far_field'] / 1e3:.4f} | "
             f"{tr['ratio_to_read']['far_field']:.1f}x reading |",
             f"| track_lights (all, layers and textures written) | {tr['track_lights_s']:.2f} | "
             f"{tr['ratio_to_read']['track_lights']:.1f}x reading |", ""]
    for name, e in tv["errors"]["lights"].items():
        lines.append(f"- {name} = {e['truth']} ({e['role']}): varies {e['varies']}, worst intensity error where on "
                     f"{100 * e['worst_rel_error_on']:.1f} %{'; ' + ', '.join(e['flags']) if e['flags'] else ''}")
    ff = tv["errors"].get("far_field")
    if ff:
        lines.append(f"- far field: varies {ff['varies']}, {ff['textures']} textures, worst per-frame error of its mean "
                     f"radiance (relative to frame 1) {100 * ff['worst_rel_error']:.1f} %, at least "
                     f"{ff['seen_texels_min']} texels seen a frame")
    return lines + [""]
