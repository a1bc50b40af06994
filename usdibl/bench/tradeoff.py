"""``usdibl bench tradeoff``: every quality knob swept, error against ground truth and time
(and memory) measured in the same run; JSON, a markdown table and error-vs-time plots with the
Pareto front marked.

Knobs: probe unwarp (lat-long width x supersampling), SH order (1..8, with and without
extracting compact bright sources first, with and without a Hann window), the temporal filter
(kind x width, the causal kinds with their lag: flicker against lag; and the default decided
over a seeded family of signals, :mod:`usdibl.bench.filter_family`), the focal volume (voxel size x ray stride against
light-position error, when the lights stage is installed) and the renderer (spp; PRT order).
Reprojection is not measured: that stage does not exist yet.
"""
from __future__ import annotations

import logging
import os
import shutil
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

from ..analyze import compact_sources, cosine_matrix, without_source
from ..capture.frames import read_image, write_exr
from ..capture.colour import luminance_weights
from ..capture.manifest import MirrorBall, load_capture
from ..probe.latlong import latlong_directions
from ..probe.resample import remap_table, resample_latlong
from ..sh.irradiance import irradiance
from ..sh.project import project_latlong
from ..temporal import TemporalSettings, run_temporal
from ..temporal.filter import filter_lag
from . import filter_family
from .report import machine, write_report

log = logging.getLogger(__name__)

#: environment variable naming a folder of real HDR panoramas (courtyard, interior, sunset,
#: studio .exr) the SH and PRT sweeps measure instead of the bundled ones
#: (:func:`usdibl_samples.panoramas.panorama_dir`).
HDRI_ENV = "USDIBL_BENCH_HDRI"


def hdri_folder() -> Path | None:
    """The panoramas the SH and PRT sweeps measure.

    The folder :data:`HDRI_ENV` names when it is set (None, logged, when that is not a folder),
    else the bundled CC0 set of :mod:`usdibl_samples.panoramas`; None (logged) when neither is
    there: the sweeps then measure the built-in panorama only.
    """
    value = os.environ.get(HDRI_ENV)
    if value:
        if Path(value).is_dir():
            return Path(value)
        log.warning("%s = %r is not a folder: the SH and PRT sweeps measure the built-in panorama only",
                    HDRI_ENV, value)
        return None
    try:
        from usdibl_samples.panoramas import panorama_dir
    except ImportError:
        panorama_dir = None
    folder = panorama_dir() if panorama_dir is not None else None
    if folder is not None and folder.is_dir():
        return folder
    log.warning("%s is not set and the bundled panoramas (usdibl_samples) are not installed: the SH and PRT "
                "sweeps measure the built-in panorama only", HDRI_ENV)
    return None


def pareto_front(times, errors) -> list[int]:
    """Indices of the points no other point beats in both time and error."""
    order = np.lexsort((np.asarray(errors), np.asarray(times)))
    front, best = [], np.inf
    for i in order:
        if errors[i] < best:
            front.append(int(i))
            best = errors[i]
    return front


def _plot(path: Path, title: str, rows: list[dict], xkey: str, ykey: str, label, xlabel: str, ylabel: str,
          logx=True, logy=True) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    xs = [r[xkey] for r in rows]
    ys = [r[ykey] for r in rows]
    front = pareto_front(xs, ys)
    fig, ax = plt.subplots(figsize=(6, 4), dpi=110)
    ax.scatter(xs, ys, c="tab:blue", s=18)
    for r, x, y in zip(rows, xs, ys):
        ax.annotate(label(r), (x, y), fontsize=6, xytext=(3, 3), textcoords="offset points")
    f = sorted(front, key=lambda i: xs[i])
    ax.plot([xs[i] for i in f], [ys[i] for i in f], "r-", lw=1, label="Pareto front")
    if logx:
        ax.set_xscale("log")
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _sample_pano() -> np.ndarray:
    from ..demo import sample_panorama_path

    return read_image(sample_panorama_path())


# ---------------------------------------------------------------- unwarp
def sweep_unwarp(quick: bool) -> list[dict]:
    from usdibl_samples.environment import render_mirrorball

    pano = _sample_pano()
    size = 850 if quick else 1700
    ball = render_mirrorball(pano, size, supersample=2)
    mb = MirrorBall((size / 2, size / 2), size / 2)
    rows = []
    for width in ((256, 512) if quick else (256, 512, 1024)):
        truth = resample_latlong(pano, width, supersample=8).image
        for s in (1, 2, 3, 4):
            t0 = time.perf_counter()
            table = remap_table(ball.shape[:2], width, ball=mb, supersample=s)
            build = time.perf_counter() - t0
            table.apply(ball)
            t0 = time.perf_counter()
            reps = 3
            for _ in range(reps):
                out = table.apply(ball)
            apply_s = (time.perf_counter() - t0) / reps
            m = table.valid == 1
            err = float(np.abs(out - truth)[m].mean() / truth[m].mean())
            rows.append({"width": width, "supersample": s, "error": err, "apply_s": apply_s, "build_s": build,
                         "table_mb": table.nbytes / 1e6})
    return rows


# ---------------------------------------------------------------- SH
def _sun_sky(width: int) -> np.ndarray:
    """A sky of 1 over a ground of 0.2 with a sun whose irradiance is 100x the sky's (method.md:
    11% error at order 2). The sun is smaller than a texel, so it is rasterised by energy: the
    texel holding its direction carries its whole power (L dw = 100 pi)."""
    from ..probe.latlong import latlong_solid_angles, world_to_latlong

    d = latlong_directions(width, width // 2, np.float64)
    lum = np.where(d[..., 1] > 0, 1.0, 0.2)
    sun = np.array([0.4, 0.8, 0.45]) / np.linalg.norm([0.4, 0.8, 0.45])
    u, v = world_to_latlong(sun)
    i, j = int(u * width), int(v * (width // 2))
    lum[j, i] = 100 * np.pi / float(latlong_solid_angles(width)[j, 0])
    return lum


def _hann(order: int) -> np.ndarray:
    l = np.arange(order + 1)
    return 0.5 * (1 + np.cos(np.pi * l / (order + 1)))


def sweep_sh(quick: bool, hdri_dir: Path | None) -> list[dict]:
    width = 256 if quick else 512
    maps = {}
    names = ["courtyard", "interior", "sunset", "studio"]
    lum_w = luminance_weights().astype(np.float32)
    for name in names:
        p = (hdri_dir / f"{name}.exr") if hdri_dir else None
        if p is not None and p.is_file():
            maps[name] = resample_latlong(read_image(p), width, supersample=4).image @ lum_w
    if not maps:
        maps["courtyard"] = resample_latlong(_sample_pano(), width, supersample=4).image @ lum_w
    maps["sun 100x sky"] = _sun_sky(width)
    normals = latlong_directions(16, 8, np.float64).reshape(-1, 3)
    rows = []
    for name, lum in maps.items():
        lum = lum.astype(np.float64)
        cmat = cosine_matrix(width, normals)
        truth = cmat @ lum.reshape(-1)
        srcs = compact_sources(lum)
        residual, exact = lum, np.zeros(len(normals))
        for m in srcs:
            before = residual
            residual = without_source(residual, m)
            exact = exact + cmat @ (before - residual).reshape(-1)
        for extracted in (False, True):
            base = residual if extracted else lum
            add = exact if extracted else 0.0
            for order in range(1, 9):
                t0 = time.perf_counter()
                c = project_latlong(base[..., None], order)[:, 0]
                t_proj = time.perf_counter() - t0
                for window in (False, True):
                    cc = c.copy()
                    if window:
                        cc *= np.repeat(_hann(order), [2 * l + 1 for l in range(order + 1)])
                    e = irradiance(cc, normals) + add
                    rel = np.abs(e - truth) / np.maximum(truth, 1e-12)
                    rows.append({"map": name, "order": order, "extracted": extracted, "sources": len(srcs) if extracted else 0,
                                 "window": window, "mean_error": float(rel.mean()), "max_error": float(rel.max()),
                                 "error_over_mean_irradiance": float(np.abs(e - truth).mean() / truth.mean()),
                                 "negative_irradiance": bool((e < 0).any()), "project_s": t_proj})
    return rows


# ---------------------------------------------------------------- temporal filter
def sweep_filter(quick: bool) -> list[dict]:
    from usdibl_samples.environment import write_environment_capture

    pano = resample_latlong(_sample_pano(), 256, supersample=4).image
    n, step = 40, 20
    rng = np.random.default_rng(5)
    # a static scene with sensor noise (10% per pixel) and 3% exposure flicker, then a light switched on
    gains = (1.0 + 0.03 * rng.standard_normal(n)) * np.where(np.arange(n) >= step, 1.5, 1.0)
    tmp = Path(tempfile.mkdtemp(prefix="usdibl-tradeoff-"))
    rows = []
    try:
        cap = write_environment_capture(pano, tmp / "cap", frames=range(1, n + 1), size=96, gains=gains, supersample=2)
        for f in range(1, n + 1):
            p = tmp / "cap" / "probe" / f"probe.{f:04d}.exr"
            img = read_image(p)
            write_exr(p, (img * (1 + 0.1 * rng.standard_normal(img.shape))).astype(np.float32))
        capture = load_capture(cap.manifest)
        kinds = [("none", 1)] + [(k, w) for k in ("box", "triangle", "gaussian") for w in ((3, 5) if quick else (3, 5, 7, 9))]
        kinds += [(f"{k}-causal", w) for k in ("box", "gaussian") for w in (3, 5)]   # live use: past frames only
        up = np.array([[0.0, 1.0, 0.0]])
        w = luminance_weights(capture.color_space)
        for kind, width in kinds:
            t0 = time.perf_counter()
            res = run_temporal(capture, tmp / f"out-{kind}-{width}",
                               TemporalSettings(width=64, filter_kind=kind, filter_width=width))
            wall = time.perf_counter() - t0
            e = np.array([float(irradiance(r.sh, up)[0] @ w) for r in res.results])
            static = e[2:step - 5]
            flicker = float(np.std(np.diff(static)) / static.mean())
            before, after = e[:step - 4].mean(), e[step + 5:].mean()
            frac = (e - before) / (after - before)
            lag50 = float(np.argmax(frac[step - 5:] >= 0.5) + (step - 5) - step)
            lag90 = float(np.argmax(frac[step - 5:] >= 0.9) + (step - 5) - step)
            # centred filters also lead: the response starts before the step (pre-echo)
            lead10 = float(step - (np.argmax(frac[step - 5:] >= 0.1) + (step - 5)))
            rows.append({"kind": kind, "width": width, "flicker": flicker, "lag50_frames": lag50,
                         "lag90_frames": lag90, "lead10_frames": lead10, "seconds": wall,
                         "mean_lag_frames": round(filter_lag(kind, width), 9) + 0.0})
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return rows


# ---------------------------------------------------------------- focal volume
def sweep_focal(quick: bool) -> list[dict]:
    """Voxel size x ray stride against light-position error, time and memory, on the room."""
    import json as _json

    from usdibl_samples import captures

    from ..spatial.focal_stage import FocalSettings, panorama_width, plan_grid
    from ..spatial.focal_volume import build_focal_volume
    from ..spatial.lights import extract_lights
    from ..spatial.radiance_samples import radiance_samples

    tmp = Path(tempfile.mkdtemp(prefix="usdibl-tradeoff-focal-"))
    rows = []
    try:
        res = 256 if quick else 512
        path = captures.spatial(tmp / "room", res=res)
        cap = load_capture(path if path.name == "capture.json" else path / "capture.json")
        truths = _json.loads((cap.root / "truth.json").read_text())["lights"]
        width = panorama_width(cap)
        for stride in ((1, 2) if quick else (1, 2, 4)):
            samples = radiance_samples(cap, stride=stride)
            for voxel in ((0.1, 0.05) if quick else (0.1, 0.05, 0.035)):
                plan = plan_grid(samples, width, FocalSettings(voxel_size=voxel, stride=stride))
                t0 = time.perf_counter()
                vol = build_focal_volume(samples.origins, samples.dirs, samples.radiance, plan.grid)
                t_vol = time.perf_counter() - t0
                t0 = time.perf_counter()
                ex = extract_lights(vol, samples)
                t_lights = time.perf_counter() - t0
                errs = []
                for t in truths:
                    d = [float(np.linalg.norm(x.centre - np.asarray(t["centre"]))) for x in ex.lights]
                    errs.append(min(d) if d else float("inf"))
                mem = dict(getattr(vol, "stats", {}) or {})   # the kernel's own brick accounting
                rows.append({"voxel_size": voxel, "stride": stride, "samples": len(samples),
                             "lights_found": len(ex.lights), "true_lights": len(truths),
                             "position_error_m": float(max(errs)), "volume_s": t_vol, "lights_s": t_lights,
                             "seconds": t_vol + t_lights, "voxels": int(len(vol.count)),
                             "memory_mb": float(mem.get("accumulator_bytes", float("nan"))) / 1e6})
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return rows


# ---------------------------------------------------------------- PRT order
#: the PRT test object's albedo (UsdPreviewSurface diffuseColor): PRT's outgoing radiance is
#: albedo / pi x irradiance, so the sweep divides it back out
_PRT_ALBEDO = 0.8


def _prt_scene(folder: Path, pano: np.ndarray, quick: bool) -> tuple[Path, np.ndarray, np.ndarray]:
    """A diffuse unit sphere resting on a black ground plane under ``pano``: the stage, its
    vertices and their normals."""
    from ..capture.frames import write_latlong_texture
    from ..usd.evaluation_stage import PlainMesh, write_dome_scene
    from ..usd.stage import Provenance

    write_latlong_texture(folder / "sky.exr", pano)
    n_lat, n_lon = (12, 24) if quick else (24, 48)
    th = np.pi * (np.arange(n_lat + 1)) / n_lat
    ph = 2 * np.pi * np.arange(n_lon) / n_lon
    t, p = np.meshgrid(th, ph, indexing="ij")
    pts = np.stack([np.sin(t) * np.sin(p), np.cos(t) + 1.0, np.sin(t) * np.cos(p)], -1).reshape(-1, 3)
    faces, counts = [], []
    for i in range(n_lat):
        for j in range(n_lon):
            a0, b0 = i * n_lon + j, i * n_lon + (j + 1) % n_lon
            faces += [a0, a0 + n_lon, b0 + n_lon, b0]
            counts.append(4)
    normals = (pts - [0.0, 1.0, 0.0]).astype(np.float32)
    sphere = PlainMesh("Sphere", pts, counts, faces, normals, diffuse=(_PRT_ALBEDO,) * 3, roughness=1.0)
    ground = PlainMesh("Ground", np.array([(-20, 0, -20), (20, 0, -20), (20, 0, 20), (-20, 0, 20)], float), [4],
                       [0, 3, 2, 1], diffuse=(0.0, 0.0, 0.0), roughness=None, specular=False)
    stage = write_dome_scene(folder / "prt.usda", "./sky.exr", [sphere, ground],
                             Provenance(command="usdibl bench tradeoff (PRT scene)"))
    return stage, pts, normals


def sweep_prt(quick: bool, hdri_dir: Path | None = None) -> list[dict]:
    """PRT irradiance error against the path tracer, and shading frames per second, by SH order:
    a diffuse sphere resting on a ground plane (so visibility matters) under the sunset probe
    (``hdri_dir/sunset.exr``; the built-in panorama without it)."""
    from usdibl_hydra import irradiance_at
    from usdibl_hydra.prt import bake_transfer, shade

    w = luminance_weights()
    tmp = Path(tempfile.mkdtemp(prefix="usdibl-tradeoff-prt-"))
    rows = []
    try:
        hd = hdri_dir / "sunset.exr" if hdri_dir is not None else None
        pano = resample_latlong(read_image(hd) if hd is not None and hd.is_file() else _sample_pano(), 256,
                                supersample=4).image
        stage, pts, normals = _prt_scene(tmp, pano, quick)
        # truth: path-traced irradiance at the vertices; the ground is black, so PRT's missing
        # interreflection is not counted against it: what remains is SH truncation and noise
        offs = pts + 1e-3 * normals
        e_ref = irradiance_at(stage, offs, normals, spp=256 if quick else 1024, seed=1)
        lum_ref = e_ref @ w
        coeffs_full = project_latlong(pano, 8)
        for order in range(1, 9):
            t0 = time.perf_counter()
            transfer = bake_transfer(stage, "/World/Sphere", order, n_dirs=128 if quick else 512, seed=0)
            bake = time.perf_counter() - t0
            c = coeffs_full[: (order + 1) ** 2]
            t0 = time.perf_counter()
            reps = 200
            for _ in range(reps):
                out = shade(transfer, c)
            fps = reps / (time.perf_counter() - t0)
            e_prt = (out * np.pi / _PRT_ALBEDO) @ w          # outgoing radiance -> irradiance
            # over the mean irradiance: the shadowed underside sees almost nothing, so per-vertex
            # relative errors there measure ringing around zero, not the lighting
            dev = np.abs(e_prt - lum_ref) / lum_ref.mean()
            rows.append({"order": order, "vertices": len(pts), "mean_error": float(dev.mean()),
                         "max_error": float(dev.max()), "bake_s": bake, "shade_fps": fps})
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return rows


def bench_tradeoff(out_dir: Path, quick: bool = False, hdri_dir: Path | None = None) -> dict:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if hdri_dir is None:
        hdri_dir = hdri_folder()
    result: dict = {"machine": machine(), "quick": quick}
    t0 = time.perf_counter()
    tracemalloc.start()
    result["unwarp"] = sweep_unwarp(quick)
    result["sh"] = sweep_sh(quick, hdri_dir)
    result["filter"] = sweep_filter(quick)
    result["filter_family"] = filter_family.run_family(quick)
    result["focal"] = sweep_focal(quick)
    try:
        result["prt"] = sweep_prt(quick, hdri_dir)
    except Exception as e:  # the consumer package is optional here
        log.warning("PRT sweep not measured: %s", e)
        result["prt"] = f"not measured: {e}"
    result["peak_python_alloc_mb"] = tracemalloc.get_traced_memory()[1] / 1e6
    tracemalloc.stop()
    try:
        from usdibl_hydra.bench import bench_render

        render = bench_render(out_dir / "tradeoff-render", quick=True)  # not over the full render.md
        result["render"] = {k: render[k] for k in render if k != "machine"}
    except Exception as e:  # the consumer package is optional here
        result["render"] = f"not measured: {e}"
    result["seconds"] = time.perf_counter() - t0

    u = result["unwarp"]
    _plot(out_dir / "tradeoff_unwarp.png", "Probe unwarp: error vs time per frame (table applied)", u, "apply_s",
          "error", lambda r: f"{r['width']}/s{r['supersample']}", "seconds per frame", "mean abs error / mean")
    for name in sorted({r["map"] for r in result["sh"]}):
        rows = [r for r in result["sh"] if r["map"] == name]
        for r in rows:
            r["cost"] = (r["order"] + 1) ** 2 + 9 * r["sources"]
        _plot(out_dir / f"tradeoff_sh_{name.split()[0]}.png", f"SH irradiance on {name}: error vs cost", rows, "cost",
              "mean_error", lambda r: f"L{r['order']}{'+src' if r['extracted'] else ''}{'+w' if r['window'] else ''}",
              "cost: (L+1)^2 + 9 per extracted source", "mean relative irradiance error")
    f = result["filter"]
    _plot(out_dir / "tradeoff_filter.png", "Temporal filter: flicker vs lag (frames to 90% of a step)",
          [dict(r, lag=max(r["lag90_frames"], 0.1)) for r in f], "lag", "flicker",
          lambda r: f"{r['kind'][:3]}{'c' if r['kind'].endswith('-causal') else ''}{r['width']}",
          "lag to 90% of a step (frames)", "flicker (frame-to-frame std)",
          logx=False)
    summary = _summary(result)
    result["summary"] = summary
    write_report(out_dir, "tradeoff", result, _markdown(result))
    return result


def _summary(r: dict) -> dict:
    u = {(x["width"], x["supersample"]): x for x in r["unwarp"]}
    sh = {(x["map"], x["order"], x["extracted"], x["window"]): x for x in r["sh"]}
    maps = sorted({x["map"] for x in r["sh"]})
    out = {"unwarp_default_error": u.get((1024, 2), u.get((512, 2)))["error"],
           "sh_order2_mean_error": {m: sh[(m, 2, False, False)]["mean_error"] for m in maps},
           "sh_order2_mean_error_sources_extracted": {m: sh[(m, 2, True, False)]["mean_error"] for m in maps}}
    g5 = [x for x in r["filter"] if x["kind"] == "gaussian" and x["width"] == 5]
    none = [x for x in r["filter"] if x["kind"] == "none"]
    if g5 and none:
        out["gaussian5_flicker_reduction"] = none[0]["flicker"] / g5[0]["flicker"]
        out["gaussian5_lag90_frames"] = g5[0]["lag90_frames"]
    if "filter_family" in r:
        out["filter_family_choice"] = r["filter_family"]["choice"]
        out["filter_default_is_choice"] = r["filter_family"]["default_is_choice"]
    return out


def _markdown(r: dict) -> str:
    m = r["machine"]
    L = [f"# usdibl bench tradeoff{' (quick)' if r['quick'] else ''}\n",
         f"Machine: {m['cpu']}, {m['cores']} cores, {m['memory_gib']} GiB; Python {m['python']}; "
         f"{r['seconds']:.0f} s in all.\n",
         "## Probe unwarp (mirror ball -> lat-long)\n",
         "Error: mean absolute error over the mean against the panorama area-averaged to the output size, "
         "outside the masked rim band. Time: the sparse table applied to one frame (built once per geometry).\n",
         "| width | supersample | error | apply (ms) | build (ms) | table (MB) |", "|---|---|---|---|---|---|"]
    for x in r["unwarp"]:
        L.append(f"| {x['width']} | {x['supersample']} | {x['error']:.4f} | {1e3 * x['apply_s']:.1f} | "
                 f"{1e3 * x['build_s']:.0f} | {x['table_mb']:.0f} |")
    L += ["", "![unwarp](tradeoff_unwarp.png)", "", "## SH irradiance\n",
          "Mean / max relative irradiance error on 128 normals against brute-force cosine integration of the same "
          "map (relative per normal, so normals facing away from a bright source weigh heavily), and in the last "
          "column the mean absolute error over the mean irradiance (the looser figure often quoted); `src`: "
          "compact bright sources extracted first and added back exactly; `w`: Hann window.\n",
          "| map | order | plain | src | w | src + w | negative E (plain) | plain, over mean E |",
          "|---|---|---|---|---|---|---|---|"]
    sh = {(x["map"], x["order"], x["extracted"], x["window"]): x for x in r["sh"]}
    for name in sorted({x["map"] for x in r["sh"]}):
        for order in range(1, 9):
            cells = [sh[(name, order, e, w)] for e, w in ((False, False), (True, False), (False, True), (True, True))]
            L.append(f"| {name} | {order} | " + " | ".join(f"{c['mean_error']:.4f} / {c['max_error']:.3f}" for c in cells)
                     + f" | {'yes' if cells[0]['negative_irradiance'] else 'no'} | "
                     f"{cells[0]['error_over_mean_irradiance']:.4f} |")
    for name in sorted({x["map"] for x in r["sh"]}):
        L += ["", f"![sh {name}](tradeoff_sh_{name.split()[0]}.png)"]
    L += ["", "## Temporal filter: flicker against lag\n",
          "40 frames of a static scene with 10% per-pixel sensor noise and 3% exposure flicker, a light switched "
          "on at frame 20 (x1.5). Flicker: std of the frame-to-frame change of irradiance on an upward normal over "
          "its mean, static part. Lag: frames after the step until the irradiance has made 50% / 90% of it; "
          "lead: frames before the step at which it has already made 10% (centred filters see the future); "
          "mean lag: the kernel's mean delay (usdibl.temporal.filter.filter_lag; causal kinds only).\n",
          "| filter | width | flicker | lag 50% | lag 90% | lead 10% | mean lag |", "|---|---|---|---|---|---|---|"]
    for x in r["filter"]:
        L.append(f"| {x['kind']} | {x['width']} | {x['flicker']:.4f} | {x['lag50_frames']:+.0f} | "
                 f"{x['lag90_frames']:+.0f} | {x['lead10_frames']:+.0f} | {x.get('mean_lag_frames', 0.0):.2f} |")
    L += ["", "![filter](tradeoff_filter.png)", ""]
    if "filter_family" in r:
        L += ["### The default, over a seeded family of signals\n", *filter_family.markdown(r["filter_family"]), ""]
    L += ["## Focal volume\n"]
    if isinstance(r["focal"], str):
        L.append(r["focal"])
    else:
        L += ["The synthetic room's spatial capture (27 lat-long panoramas on a 1.5 m grid); error: the largest "
              "distance from a true light's centre to the nearest extracted light.\n",
              "| voxel (m) | stride | samples | voxels | lights found / true | position error (m) | volume (s) | "
              "lights (s) | accumulators (MB) |", "|---|---|---|---|---|---|---|---|---|"]
        for x in r["focal"]:
            L.append(f"| {x['voxel_size']} | {x['stride']} | {x['samples']} | {x['voxels']} | {x['lights_found']} / "
                     f"{x['true_lights']} | {x['position_error_m']:.4f} | {x['volume_s']:.2f} | {x['lights_s']:.2f} | "
                     f"{x['memory_mb']:.0f} |")
    L += ["", "## PRT order\n"]
    if isinstance(r.get("prt"), str) or "prt" not in r:
        L.append(str(r.get("prt", "not measured")))
    else:
        L += ["A diffuse sphere (albedo 0.8) on a black ground plane under the sunset probe: per-vertex PRT "
              "irradiance against the path tracer's (usdibl_hydra.irradiance_at), absolute error over the mean "
              "irradiance (mean and max over vertices; includes both estimators' Monte Carlo noise), and "
              "shading frames per second.\n",
              "| order | vertices | mean error | max error | bake (s) | shade fps |", "|---|---|---|---|---|---|"]
        for x in r["prt"]:
            L.append(f"| {x['order']} | {x['vertices']} | {x['mean_error']:.4f} | {x['max_error']:.3f} | "
                     f"{x['bake_s']:.2f} | {x['shade_fps']:.0f} |")
    L += ["", "## Renderer\n"]
    if isinstance(r["render"], str):
        L.append(r["render"])
    else:
        L.append("A quick render sweep in tradeoff-render/render.md (same run); the full one is render.md "
                 "(`usdibl bench render`): error against a high-spp reference vs spp, and PRT frames per second by "
                 "SH order.")
    return "\n".join(L) + "\n"
