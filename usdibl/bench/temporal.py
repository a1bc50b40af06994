"""``usdibl bench temporal``: frames per second of the temporal stage, per step, against skylibs.

A 1700 x 1700 orthographic mirror-ball sequence (the paper's frame size) is rendered once from
the built-in panorama and written with a per-frame gain (flicker); the stage then turns it into
1024 x 512 lat-longs plus SH, timed per step (decode / unwarp / filter / SH / encode). In the
same process skylibs (``EnvironmentMap(ball, 'sphere').convertTo('latlong')``) does the same
conversion; both are compared for time and for error against the true panorama.
"""
from __future__ import annotations

import json
import logging
import tempfile
import time
from pathlib import Path

import numpy as np

from ..capture.frames import read_image, write_exr
from ..capture.manifest import MirrorBall, load_capture
from ..probe.resample import remap_table, resample_latlong, unwarp_mirrorball
from ..temporal.pipeline import STAGES, TemporalSettings, process_chunk
from ..temporal.run import run_temporal
from . import machine, write_report

log = logging.getLogger(__name__)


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


def _stage(ball: np.ndarray, size: int, width: int, n_frames: int) -> dict:
    """The whole stage on a flickering sequence, per step, with ZIP and uncompressed textures."""
    with tempfile.TemporaryDirectory(prefix="usdibl-bench-") as tmp:
        tmp = Path(tmp)
        capture = load_capture(_write_sequence(tmp / "capture", ball, size, n_frames))
        stage = {}
        for comp in ("zip", "none"):
            settings = TemporalSettings(width=width, texture_compression=comp)
            process_chunk(capture, settings, [0], tmp / "warm")       # warm caches (table, OCIO, imports)
            t0 = time.perf_counter()
            frames = process_chunk(capture, settings, list(range(n_frames)), tmp / f"tex-{comp}")
            wall1 = time.perf_counter() - t0
            per_step = {s: 1000 * sum(f.timings[s] for f in frames) / n_frames for s in STAGES}
            no_decode = sum(v for k, v in per_step.items() if k != "decode")
            t0 = time.perf_counter()
            run_temporal(capture, tmp / f"out-{comp}", settings, workers=2)
            stage[comp] = {"per_frame_ms": per_step, "fps_excluding_decode": 1000 / no_decode,
                           "fps_including_decode": n_frames / wall1,
                           "fps_2_workers_wall": n_frames / (time.perf_counter() - t0)}
    return stage


def bench_temporal(out_dir: Path, quick: bool = False) -> dict:
    """Frames per second of the temporal stage per step, and the conversion against skylibs;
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
    result: dict = {"machine": machine(), "ball_px": size, "latlong": [width, width // 2], "frames": n_frames}
    result["conversion"] = conv = _conversion(ball, mb, width, truth, quick)
    result["stage"] = stage = _stage(ball, size, width, n_frames)
    result["summary"] = {
        "fps_excluding_decode_zip": round(stage["zip"]["fps_excluding_decode"], 1),
        "fps_excluding_decode_uncompressed": round(stage["none"]["fps_excluding_decode"], 1),
        "fps_2_workers_wall_zip": round(stage["zip"]["fps_2_workers_wall"], 1),
        "fps_2_workers_wall_uncompressed": round(stage["none"]["fps_2_workers_wall"], 1),
        "speedup_vs_skylibs": round(conv["speedup_vs_skylibs"], 1) if conv.get("skylibs_s") else None,
    }
    write_report(out_dir, "temporal", result, _markdown(result))
    return result


def _markdown(r: dict) -> str:
    c, s, m = r["conversion"], r["stage"], r["machine"]
    lines = [f"# usdibl bench temporal\n",
             f"Machine: {m['cpu']}, {m['cores']} cores, {m['memory_gib']} GiB; Python {m['python']}.\n",
             f"{r['ball_px']} x {r['ball_px']} orthographic mirror ball to {r['latlong'][0]} x {r['latlong'][1]} "
             f"lat-long, {r['frames']} frames, supersample 2, gaussian filter width 5, SH order 2.\n",
             "## Per frame (one process, native kernels on all cores)\n",
             "| step | ms / frame, ZIP textures | ms / frame, uncompressed textures |", "|---|---|---|"]
    lines += [f"| {k} | {s['zip']['per_frame_ms'][k]:.1f} | {s['none']['per_frame_ms'][k]:.1f} |"
              for k in s["zip"]["per_frame_ms"]]
    for comp, label in (("zip", "ZIP"), ("none", "uncompressed")):
        x = s[comp]
        lines += ["", f"- {label} textures: **{x['fps_excluding_decode']:.1f}** frames/s excluding decode, "
                  f"{x['fps_including_decode']:.1f} including decode (one process), "
                  f"{x['fps_2_workers_wall']:.1f} wall with two worker processes (incl. decode and start-up)"]
    lines += ["", "## The conversion alone, against skylibs (same ball, same process)\n",
              "| | seconds | mean abs error vs truth |", "|---|---|---|",
              f"| usdibl (table applied) | {c['usdibl_apply_s']:.4f} | {c['usdibl_rel_error']:.4f} |",
              f"| usdibl table build (once per geometry) | {c['usdibl_table_build_s']:.3f} | |"]
    if c.get("skylibs_s"):
        lines += [f"| skylibs convertTo (bilinear, float64) | {c['skylibs_s']:.3f} | {c['skylibs_rel_error']:.4f} |", "",
                  f"skylibs' output matches ours after: {c['skylibs_convention']}. Errors are mean absolute error "
                  "over the mean, outside usdibl's masked rim band, against the panorama area-averaged to the "
                  "output size.", "",
                  f"Speed-up: **{c['speedup_vs_skylibs']:.0f}x** per frame "
                  f"({c['speedup_vs_skylibs_incl_table_build']:.1f}x counting the one-off table build)."]
    return "\n".join(lines) + "\n"
