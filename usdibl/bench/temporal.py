"""``usdibl bench temporal``: the temporal stage's throughput against skylibs, per step, and
the texture trade.

A 1700 x 1700 orthographic mirror-ball sequence (the paper's frame size) is rendered once from
the built-in panorama and written with a per-frame gain (flicker); the stage turns it into
1024 x 512 lat-longs plus SH. Measured in one run, so the ratios hold on a busy machine:

- skylibs' bare conversion of the same ball (``EnvironmentMap(ball, 'sphere').convertTo``),
  and usdibl's conversion alone (time and error against the true panorama);
- the whole CLI per frame (``usdibl temporal`` as a subprocess, start-up included, ZIP and
  uncompressed textures), and the stage in this process with the overlapped loop and the
  serial one (same bytes);
- frames per second excluding decode (the frames held in memory) with lossless textures;
- a per-step profile (ms per frame and cores used, each step run alone), the decode split
  into OpenImageIO's read on one thread and on all, the blake2b digest and the pixel policy;
- the texture trade: ms per frame to encode and bytes per frame of each lossless compression;
- the issue's targets (:data:`TARGET_SPEEDUP`, :data:`TARGET_FPS`), each with its budget and
  whether it was met, and the decode floor against the per-frame budget.
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

import numpy as np

from ..capture.frames import apply_pixel_policy, load_probe_frame, read_image, write_exr
from ..capture.manifest import Capture, MirrorBall, load_capture
from ..io.images import configure_io_threads, write_latlong_texture
from ..probe.resample import remap_table, resample_latlong, unwarp_mirrorball
from ..resources import usable_cpus
from ..sh.project import project_latlong
from ..temporal.filter import DEFAULT_FILTER, window_weights
from ..temporal.pipeline import TemporalSettings, process_chunk
from ..temporal.run import run_temporal
from .report import machine, write_report

log = logging.getLogger(__name__)

#: The lossless texture compressions whose cost (encode ms) and saving (bytes) are measured.
TRADE_COMPRESSIONS = ("zip", "zip:1", "zip:9", "zips", "piz", "rle", "none")
#: Repetitions of each timed step (the median is reported: robust to other load on the machine).
STEP_REPS = 5
#: Issue 13's targets: the whole CLI per frame this many times faster than skylibs' bare
#: conversion of the same frame, and this many frames per second excluding decode with
#: lossless textures.
TARGET_SPEEDUP = 2.5
TARGET_FPS = 10.0
#: The CLI runs measured: (label, texture compression, frame digest). The first is the default;
#: the last the fastest lossless configuration.
CLI_RUNS = (("zip", "zip", "blake2b"), ("none", "none", "blake2b"), ("none, --digest none", "none", "none"))
_CLI_COMPRESSION = {label: comp for label, comp, _ in CLI_RUNS}


def _sample_panorama() -> np.ndarray:
    from ..demo import sample_panorama_path

    return read_image(sample_panorama_path())


def _rel_err(img, truth, mask):
    return float(np.abs(img - truth)[mask].mean() / truth[mask].mean())


def _conversion(ball: np.ndarray, mb: MirrorBall, width: int, truth: np.ndarray, quick: bool) -> dict:
    """The conversion alone: usdibl vs skylibs, same ball, same process."""
    build0 = time.perf_counter()
    table = remap_table(ball.shape[:2], width, ball=mb, supersample=2)
    build = time.perf_counter() - build0
    reps = 3 if quick else 5
    t0 = time.perf_counter()
    for _ in range(reps):
        ours = unwarp_mirrorball(ball, mb, width, supersample=2)
    ours_s = (time.perf_counter() - t0) / reps
    mask = ours.valid == 1
    conv = {"usdibl_table_build_s": build, "usdibl_apply_s": ours_s, "usdibl_table_mb": table.nbytes / 1e6,
            "usdibl_rel_error": _rel_err(ours.image, truth, mask)}
    try:
        import envmap  # skylibs
    except ImportError:
        conv["skylibs_s"] = None
        return conv
    t0 = time.perf_counter()
    e = envmap.EnvironmentMap(ball / np.float32(0.6), "sphere")
    sky = e.convertTo("latlong", width // 2).data.astype(np.float32)
    sky_s = time.perf_counter() - t0
    # skylibs' conventions differ (its lat-long is rotated 180 degrees about +Y, its "sphere" is
    # mirrored): pick the flip / half-turn that best matches ours and say which
    candidates = {"as is": sky, "half turn about +Y": np.roll(sky, width // 2, axis=1),
                  "mirrored left-right": sky[:, ::-1], "half turn + mirrored": np.roll(sky[:, ::-1], width // 2, 1)}
    errs = {k: _rel_err(np.nan_to_num(v), truth, mask) for k, v in candidates.items()}
    best = min(errs, key=errs.get)
    conv.update({"skylibs_s": sky_s, "skylibs_rel_error": errs[best], "skylibs_convention": best,
                 "speedup_vs_skylibs": sky_s / ours_s,
                 "speedup_vs_skylibs_incl_table_build": sky_s / (ours_s + build)})
    return conv


def _cpu_seconds() -> float:
    """CPU seconds of this process, all threads (native ones included)."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _timed(fn: Callable[[], object], reps: int = STEP_REPS) -> dict:
    """Median wall ms of ``fn()`` over ``reps`` calls (after one warm call), and the cores it
    used (CPU seconds over wall seconds, all calls)."""
    fn()
    walls = []
    c0 = _cpu_seconds()
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        walls.append(time.perf_counter() - t0)
    return {"ms": 1000 * float(np.median(walls)), "cores": (_cpu_seconds() - c0) / max(sum(walls), 1e-9)}


def _write_sequence(folder: Path, ball: np.ndarray, size: int, n_frames: int) -> Path:
    """The ball with a per-frame gain (flicker) as an EXR sequence, and its capture manifest
    (``folder/capture.json``; outputs go beside ``folder``, never inside the capture)."""
    gains = 1.0 + 0.2 * np.sin(np.arange(n_frames))
    for i, g in enumerate(gains):
        write_exr(folder / "probe" / f"probe.{1001 + i:04d}.exr", ball * np.float32(g))
    (folder / "capture.json").write_text(json.dumps({
        "usdibl_capture": 1, "name": "bench", "fps": 25.0, "color_space": "lin_rec709_scene",
        "probe": {"projection": "mirrorball", "images": "probe/probe.####.exr", "frames": [1001, 1000 + n_frames],
                  "mirrorball": {"center_px": [size / 2, size / 2], "radius_px": size / 2,
                                 "reflectance": [0.6, 0.6, 0.6]}}}))
    return folder / "capture.json"


def _profile(capture: Capture, settings: TemporalSettings, tmp: Path) -> tuple[dict, dict]:
    """Each step alone on frame 0 (ms per frame, cores used), and the texture trade (encode ms,
    cores, bytes per frame for each of :data:`TRADE_COMPRESSIONS`)."""
    mb = capture.probe.mirrorball
    img = load_probe_frame(capture, 0, settings.pixel_policy, settings.working_space)[0]
    u = unwarp_mirrorball(img, mb, settings.width, supersample=settings.supersample)
    taps = sorted(window_weights(settings.filter_kind, settings.filter_width, 2, 5).items())

    def filtered():
        acc = np.multiply(u.image, np.float32(taps[0][1]))
        for _, w in taps[1:]:
            acc += np.float32(w) * u.image
        return acc

    steps = _decode_steps(capture, settings)
    steps.update({
        f"unwarp (sparse table, supersample {settings.supersample})": _timed(
            lambda: unwarp_mirrorball(img, mb, settings.width, supersample=settings.supersample)),
        f"filter ({len(taps)} taps)": _timed(filtered),
        f"SH order {settings.sh_order} (float64 sums)": _timed(lambda: project_latlong(u.image, settings.sh_order)),
    })
    trade = {}
    for comp in TRADE_COMPRESSIONS:
        path = tmp / f"trade-{comp.replace(':', '')}.exr"
        trade[comp] = {**_timed(lambda: write_latlong_texture(path, u.image, compression=comp)),
                       "bytes": path.stat().st_size}
    steps["encode, ZIP (default)"] = {k: trade["zip"][k] for k in ("ms", "cores")}
    steps["encode, uncompressed"] = {k: trade["none"][k] for k in ("ms", "cores")}
    return steps, trade


def _decode_steps(capture: Capture, settings: TemporalSettings) -> dict:
    """The decode of frame 0 in parts: OpenImageIO's read on one thread and on all usable
    CPUs (the floor of any decode), the blake2b digest of the file, the pixel policy, and the
    whole load_probe_frame with and without the digest."""
    path = capture.probe.images[0]
    cores = usable_cpus()
    steps = {}
    try:
        for n in sorted({1, cores}):
            configure_io_threads(n)
            steps[f"read (OpenImageIO, {n} thread{'s' if n > 1 else ''})"] = _timed(
                lambda: read_image(path, layout="radiance"))
    finally:
        configure_io_threads(cores)
    raw = read_image(path, layout="radiance")
    steps["digest (blake2b of the file's bytes)"] = _timed(
        lambda: hashlib.blake2b(path.read_bytes(), digest_size=16).hexdigest())
    steps[f"pixel policy ({settings.pixel_policy})"] = _timed(lambda: apply_pixel_policy(raw, settings.pixel_policy))
    for digest in ("blake2b", "none"):
        steps[f"decode, whole (load_probe_frame, digest {digest})"] = _timed(
            lambda: load_probe_frame(capture, 0, settings.pixel_policy, settings.working_space, digest=digest))
    return steps


def _in_memory_reader(capture: Capture, settings: TemporalSettings, n: int) -> Callable:
    """A frame reader over the sequence decoded once beforehand (to time the stage without decode)."""
    held = {i: load_probe_frame(capture, i, settings.pixel_policy, settings.working_space) for i in range(n)}
    return lambda cap, index, s, expected: held[index]


def _chunk_fps(capture: Capture, settings: TemporalSettings, n: int, out: Path, cpu: dict | None = None,
               key: str = "", **kw) -> float:
    """Frames per second of process_chunk over the whole sequence (textures into ``out``); the
    CPU ms per frame (all threads) into ``cpu[key]`` when given."""
    t0, c0 = time.perf_counter(), _cpu_seconds()
    process_chunk(capture, settings, list(range(n)), out, **kw)
    if cpu is not None:
        cpu[key] = 1000 * (_cpu_seconds() - c0) / n
    return n / (time.perf_counter() - t0)


def _children_cpu_seconds() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _cli_seconds(manifest: Path, out: Path, compression: str, frames: str | None = None,
                 digest: str = "blake2b") -> tuple[float, float]:
    """Wall and CPU seconds of ``usdibl temporal`` as a new process (start-up included); NaN
    where there is no console script."""
    exe = shutil.which("usdibl", path=str(Path(sys.executable).parent)) or shutil.which("usdibl")
    if exe is None:
        return float("nan"), float("nan")
    args = [exe, "temporal", str(manifest), "-o", str(out), "--texture-compression", compression, "--digest", digest]
    c0, t0 = _children_cpu_seconds(), time.perf_counter()
    subprocess.run(args + (["--frames", frames] if frames else []), check=True, capture_output=True)
    return time.perf_counter() - t0, _children_cpu_seconds() - c0


def _cli_per_frame(manifest: Path, tmp: Path, n: int, compression: str, digest: str = "blake2b") -> dict:
    """``usdibl temporal`` per frame, wall and CPU ms: all frames over n (start-up included),
    and the marginal cost of a frame, (all frames - first frame alone) / (n - 1)."""
    tag = f"{compression}-{digest}"
    whole = _cli_seconds(manifest, tmp / f"cli-{tag}", compression, digest=digest)
    first = _cli_seconds(manifest, tmp / f"cli1-{tag}", compression, "1001:1001", digest)
    return {"wall_ms": 1000 * whole[0] / n, "cpu_ms": 1000 * whole[1] / n,
            "marginal_wall_ms": 1000 * (whole[0] - first[0]) / (n - 1),
            "marginal_cpu_ms": 1000 * (whole[1] - first[1]) / (n - 1)}


def _stage(ball: np.ndarray, size: int, width: int, n_frames: int) -> dict:
    """The stage on a flickering sequence: whole CLI, overlapped and serial loop, without
    decode, per-step profile and texture trade."""
    with tempfile.TemporaryDirectory(prefix="usdibl-bench-") as tmp:
        tmp = Path(tmp)
        manifest = _write_sequence(tmp / "capture", ball, size, n_frames)
        capture = load_capture(manifest)
        stage: dict = {"cli": {}, "fps_overlapped": {}, "fps_serial": {},
                       "fps_excluding_decode": {}, "fps_2_workers_wall": {}, "cpu_ms_excluding_decode": {}}
        for comp in ("zip", "none"):
            settings = TemporalSettings(width=width, texture_compression=comp)
            process_chunk(capture, settings, [0], tmp / "warm")       # warm caches (table, OCIO, imports)
            stage["fps_overlapped"][comp] = _chunk_fps(capture, settings, n_frames, tmp / f"ov-{comp}")
            stage["fps_serial"][comp] = _chunk_fps(capture, settings, n_frames, tmp / f"se-{comp}", overlap=False)
            reader = _in_memory_reader(capture, settings, n_frames)
            stage["fps_excluding_decode"][comp] = _chunk_fps(capture, settings, n_frames, tmp / f"nd-{comp}",
                                                             stage["cpu_ms_excluding_decode"], comp, read_frame=reader)
            del reader
            t0 = time.perf_counter()
            run_temporal(capture, tmp / f"out-{comp}", settings, workers=2)
            stage["fps_2_workers_wall"][comp] = n_frames / (time.perf_counter() - t0)
        for label, comp, digest in CLI_RUNS:
            stage["cli"][label] = _cli_per_frame(manifest, tmp, n_frames, comp, digest)
        stage["identical_overlapped_serial"] = all(
            (tmp / f"ov-{c}" / p.name).read_bytes() == p.read_bytes() for c in ("zip", "none")
            for p in sorted((tmp / f"se-{c}").iterdir()))
        stage["steps"], stage["trade"] = _profile(capture, TemporalSettings(width=width), tmp)
    return stage


def _skylibs_seconds(ball: np.ndarray, width: int, reps: int) -> tuple[float, float] | None:
    """Median wall seconds and mean CPU seconds of skylibs' bare sphere-to-latlong conversion of
    ``ball`` (None: not installed)."""
    try:
        import envmap  # skylibs
    except ImportError:
        return None
    times = []
    c0 = _cpu_seconds()
    for _ in range(reps):
        t0 = time.perf_counter()
        envmap.EnvironmentMap(ball / np.float32(0.6), "sphere").convertTo("latlong", width // 2)
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), (_cpu_seconds() - c0) / reps


def bench_temporal(out_dir: Path, quick: bool = False) -> dict:
    """The temporal stage against skylibs' conversion, per step, and the texture trade;
    writes ``temporal.json`` and ``temporal.md`` into ``out_dir`` (see the module notes)."""
    from usdibl_samples.environment import render_mirrorball

    size = 850 if quick else 1700
    width = 512 if quick else 1024
    n_frames = 6 if quick else 16
    pano = _sample_panorama()
    t0 = time.perf_counter()
    ball = render_mirrorball(pano, size, reflectance=(0.6, 0.6, 0.6), supersample=2)
    log.info("rendered a %d px ball in %.1f s", size, time.perf_counter() - t0)
    mb = MirrorBall((size / 2, size / 2), size / 2, None, (0.6, 0.6, 0.6))
    truth = resample_latlong(pano, width, supersample=4).image
    result: dict = {"machine": machine(), "load_average_before": os.getloadavg()[0], "ball_px": size,
                    "latlong": [width, width // 2], "frames": n_frames}
    result["conversion"] = conv = _conversion(ball, mb, width, truth, quick)
    result["stage"] = stage = _stage(ball, size, width, n_frames)
    sky = _skylibs_seconds(ball, width, 3)             # again after the stage: the same load on both sides
    if sky is not None and conv.get("skylibs_s"):
        conv["skylibs_s"] = float(np.median([conv["skylibs_s"], sky[0]]))
        conv["skylibs_cpu_s"] = sky[1]
    result["load_average_after"] = os.getloadavg()[0]
    result["summary"] = _summary(conv, stage)
    write_report(out_dir, "temporal", result, _markdown(result))
    return result


def _summary(conv: dict, stage: dict) -> dict:
    sky = {"wall_ms": 1000 * conv["skylibs_s"], "cpu_ms": 1000 * conv["skylibs_cpu_s"]} \
        if conv.get("skylibs_cpu_s") else None
    cli = stage["cli"]
    return {
        "cli_ms_per_frame": {k: round(v["wall_ms"], 1) for k, v in cli.items()},
        "cli_speedup_vs_skylibs": {
            comp: {key: round(sky[key.replace("marginal_", "")] / v[key], 2) for key in v} for comp, v in cli.items()}
        if sky else {},
        "fps_excluding_decode": {k: round(v, 1) for k, v in stage["fps_excluding_decode"].items()},
        "overlap_speedup": {k: round(stage["fps_overlapped"][k] / stage["fps_serial"][k], 2)
                            for k in stage["fps_serial"]},
        "conversion_speedup_vs_skylibs": round(conv["skylibs_s"] / conv["usdibl_apply_s"], 1)
        if conv.get("skylibs_s") else None,
        "targets": _targets(sky, stage),
    }


def _targets(sky: dict | None, stage: dict) -> dict:
    """Issue 13's targets against what was measured: the per-frame budget (skylibs' wall ms over
    :data:`TARGET_SPEEDUP`), the best CLI configuration, and the decode floor (OpenImageIO's
    read alone on all usable CPUs, no digest, no policy) as a share of the budget."""
    fps, cores = stage["fps_excluding_decode"], usable_cpus()
    out: dict = {"fps_excluding_decode_target": TARGET_FPS,
                 "fps_excluding_decode_met": {k: bool(v >= TARGET_FPS) for k, v in fps.items()},
                 # load-robust: the rate if every usable core ran the loop's CPU work (an idle machine)
                 "fps_excluding_decode_cpu_limit": {k: round(1000 * cores / v, 1)
                                                    for k, v in stage.get("cpu_ms_excluding_decode", {}).items()}}
    reads = {k: v for k, v in stage["steps"].items() if k.startswith("read (OpenImageIO")}
    floor = min(v["ms"] for v in reads.values()) if reads else None
    one = reads.get("read (OpenImageIO, 1 thread)")
    if sky is None:
        return out
    if one is not None:   # CPU ms of one read, spread over every core: the decode's floor on an idle machine
        ideal = one["ms"] * one["cores"] / cores
        out.update({"decode_cpu_ms": round(one["ms"] * one["cores"], 1), "cores": cores,
                    "budget_idle_ms_per_frame": round(sky["cpu_ms"] / TARGET_SPEEDUP, 1),
                    "decode_floor_idle_ms": round(ideal, 1),
                    "decode_floor_idle_over_budget": round(ideal / (sky["cpu_ms"] / TARGET_SPEEDUP), 2)})
    budget = sky["wall_ms"] / TARGET_SPEEDUP
    # the fastest configuration by CPU time (a busy machine's wall times rank them at random)
    best = min(stage["cli"], key=lambda k: stage["cli"][k]["cpu_ms"])
    out.update({"speedup_target": TARGET_SPEEDUP, "budget_wall_ms_per_frame": round(budget, 1),
                "best_cli": best, "best_cli_wall_ms": round(stage["cli"][best]["wall_ms"], 1),
                "best_cli_marginal_wall_ms": round(stage["cli"][best]["marginal_wall_ms"], 1),
                "speedup_met": bool(stage["cli"][best]["wall_ms"] <= budget),
                "decode_floor_ms": None if floor is None else round(floor, 1),
                "decode_floor_over_budget": None if floor is None else round(floor / budget, 2)})
    return out


_OUT_OF_REACH = " (the target is out of reach of any pipeline that reads the frames)"


def _targets_markdown(t: dict) -> list[str]:
    lines = ["", "## Issue 13's targets\n"]
    met = ", ".join(f"{k}: {'met' if v else 'not met'}" for k, v in t["fps_excluding_decode_met"].items())
    lines.append(f"- at least {t['fps_excluding_decode_target']:g} frames/s excluding decode, lossless textures: "
                 f"{met}.")
    if "budget_wall_ms_per_frame" in t:
        lines.append(f"- whole CLI per frame at least {t['speedup_target']:g}x faster than skylibs' conversion, i.e. "
                     f"at most {t['budget_wall_ms_per_frame']:.0f} ms a frame: "
                     f"{'met' if t['speedup_met'] else 'not met'}"
                     f"; the fastest lossless configuration ({t['best_cli']}) takes {t['best_cli_wall_ms']:.0f} ms "
                     f"a frame ({t['best_cli_marginal_wall_ms']:.0f} ms marginal).")
        if t.get("decode_floor_ms") is not None:
            lines.append(f"- decode floor: OpenImageIO's read of one frame alone, on all usable cores, takes "
                         f"{t['decode_floor_ms']:.0f} ms, {t['decode_floor_over_budget']:.2f}x that budget"
                         f"{_OUT_OF_REACH if t['decode_floor_over_budget'] > 1 else ''}.")
    if "decode_floor_idle_ms" in t:
        lines.append(f"- the same on an idle machine (load-robust, from CPU time: skylibs runs on one core, so its "
                     f"CPU ms is its idle wall ms): budget {t['budget_idle_ms_per_frame']:.0f} ms a frame; one read "
                     f"costs {t['decode_cpu_ms']:.0f} CPU ms, at best {t['decode_floor_idle_ms']:.0f} ms on "
                     f"{t['cores']} cores, {t['decode_floor_idle_over_budget']:.2f}x the budget"
                     f"{_OUT_OF_REACH if t['decode_floor_idle_over_budget'] > 1 else ''}.")
    if t.get("fps_excluding_decode_cpu_limit"):
        lines.append("- frames/s excluding decode if the loop's CPU work used every core (idle machine): "
                     + ", ".join(f"{k}: {v:g}" for k, v in t["fps_excluding_decode_cpu_limit"].items()) + ".")
    return lines


def _markdown(r: dict) -> str:
    c, s, m, sm = r["conversion"], r["stage"], r["machine"], r["summary"]
    lines = ["# usdibl bench temporal\n",
             f"Machine: {m['cpu']}, {m['cores']} cores, {m['memory_gib']} GiB; Python {m['python']}; load average "
             f"{r['load_average_before']:.1f} before, {r['load_average_after']:.1f} after.\n",
             f"{r['ball_px']} x {r['ball_px']} orthographic mirror ball (float32 ZIP EXR) to {r['latlong'][0]} x "
             f"{r['latlong'][1]} lat-long, {r['frames']} frames, supersample 2, {DEFAULT_FILTER[0]} filter width "
             f"{DEFAULT_FILTER[1]} (the default), SH order 2.\n",
             "## Whole stage per frame, against skylibs' bare conversion (same ball, same run)\n"]
    cli, sp = s["cli"], sm["cli_speedup_vs_skylibs"]
    labels = list(cli)
    lines += ["| | " + " | ".join(f"textures {k}" for k in labels) + " |", "|---|" + "---:|" * len(labels)]
    if c.get("skylibs_cpu_s"):
        lines.append(f"| skylibs' conversion alone: wall ms / CPU ms | {1000 * c['skylibs_s']:.0f} / "
                     f"{1000 * c['skylibs_cpu_s']:.0f} |" + " |" * (len(labels) - 1))
    for key, label in (("wall_ms", "wall ms / frame, start-up included"), ("marginal_wall_ms", "wall ms / frame, "
                       "marginal (start-up excluded)"), ("cpu_ms", "CPU ms / frame, start-up included"),
                       ("marginal_cpu_ms", "CPU ms / frame, marginal")):
        cells = [f"{cli[k][key]:.0f}" + (f" ({sp[k][key]:.2f}x skylibs)" if sp else "") for k in labels]
        lines.append(f"| `usdibl temporal` {label} | " + " | ".join(cells) + " |")
    for key, label in (("fps_overlapped", "frames/s, overlapped loop (one process)"),
                       ("fps_serial", "frames/s, serial loop (same bytes)"),
                       ("fps_excluding_decode", "frames/s excluding decode (frames in memory)"),
                       ("fps_2_workers_wall", "frames/s, two worker processes (wall)")):
        cells = [f"{s[key][k]:.1f}" if k in s[key] else f"(as {_CLI_COMPRESSION[k]})" for k in labels]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    lines += ["", f"Overlapped and serial textures identical: {s['identical_overlapped_serial']}.", "",
              "## Per step (each alone, frame 0; median of 5)\n", "| step | ms / frame | cores used |",
              "|---|---:|---:|"]
    lines += [f"| {k} | {v['ms']:.1f} | {v['cores']:.2f} |" for k, v in s["steps"].items()]
    lines += ["", "## The texture trade (all lossless, float32; half is never offered)\n",
              "| compression | encode ms / frame | cores | bytes / frame | vs uncompressed |",
              "|---|---:|---:|---:|---:|"]
    none = s["trade"]["none"]["bytes"]
    lines += [f"| {k} | {v['ms']:.1f} | {v['cores']:.2f} | {v['bytes']:,} | {v['bytes'] / none:.1%} |"
              for k, v in s["trade"].items()]
    lines += _targets_markdown(sm["targets"])
    lines += ["", "## The conversion alone, against skylibs (same ball, same process)\n",
              "| | seconds | mean abs error vs truth |", "|---|---|---|",
              f"| usdibl (table applied) | {c['usdibl_apply_s']:.4f} | {c['usdibl_rel_error']:.4f} |",
              f"| usdibl table build (once per geometry) | {c['usdibl_table_build_s']:.3f} | |"]
    if c.get("skylibs_s"):
        lines += [f"| skylibs convertTo (bilinear, float64) | {c['skylibs_s']:.3f} | {c['skylibs_rel_error']:.4f} |",
                  "", f"skylibs' output matches ours after: {c['skylibs_convention']}. Errors are mean absolute "
                  "error over the mean, outside usdibl's masked rim band, against the panorama area-averaged to the "
                  "output size."]
    return "\n".join(lines) + "\n"
