"""Benchmark of the focal-volume kernel: throughput, scaling, memory, against numpy.

``bench_focal(out_dir, quick=False)`` measures, in one run on one machine:

- voxel updates per second and rays per second of the native kernel at 1 and 2 threads, on
  incoherent rays (random origins and directions) and on panorama-like rays (a few capture
  points, every lat-long pixel), against the brute-force numpy reference
  (:func:`usdibl.spatial.reference_visits`) on a subset of the same rays;
- how time and memory grow with the number of rays, the grid size (64^3 to 1024^3) and the
  occupancy (rays filling the volume vs a narrow bundle, the cone of a light);
- the time of a 512 x 512 focal-surface slice;
- the light search's ray lookup (:meth:`usdibl.spatial.light_extraction.rays.SampleSet.near`:
  the rays passing within a radius of a point) on panorama rays of 27 capture positions, per
  frame in a cone of directions against the brute-force test over every ray, with the check
  that both return the same rays.

Memory is the kernel's own account (touched bricks x 32 KiB over all threads, plus brick
tables) and the process's peak RSS. It writes ``focal.json`` (the returned dict) and
``focal.md``.

Notes
-----
The machine is reported (platform, CPU count, load average before and after): on a shared
machine, two-thread figures are only as good as the second core is idle.

References
----------
Amanatides, J., Woo, A. (1987). A fast voxel traversal algorithm for ray tracing.
Unger, J. et al. (2013). Spatially varying image based lighting using HDR-video.
"""
from __future__ import annotations

import json
import logging
import os
import platform
import resource
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import VolumeError
from ..resources import available_memory_bytes, usable_cpus
from ..spatial.focal_volume import (
    GridSpec,
    build_focal_volume,
    estimate_focal_memory,
    focal_surface_plane,
    reference_visits,
)

__all__ = ["bench_focal"]

log = logging.getLogger(__name__)

_MIB = float(1 << 20)


def _machine() -> dict[str, Any]:
    from .. import _native

    cpus = usable_cpus()
    model = platform.processor()
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {"platform": platform.platform(), "machine": platform.machine(), "cpu_model": model,
            "cpu_count": os.cpu_count(), "cpus_usable": cpus, "python": sys.version.split()[0],
            "numpy": np.__version__, "openvdb": _native.openvdb_version}


def _load() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def _peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def random_rays(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Incoherent rays: origins in the central fifth of the unit cube, uniform directions."""
    rng = np.random.default_rng(seed)
    o = rng.uniform(0.4, 0.6, (n, 3))
    d = _unit(rng.normal(size=(n, 3)))
    r = rng.uniform(0.0, 4.0, (n, 3)).astype(np.float32)
    return o, d, r


def panorama_rays(width: int, points: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Panorama-like rays: every pixel of a width x width/2 lat-long from a few capture points."""
    rng = np.random.default_rng(seed)
    h = width // 2
    u = (np.arange(width) + 0.5) / width
    v = (np.arange(h) + 0.5) / h
    lon = np.pi - 2 * np.pi * u[None, :]
    lat = np.pi / 2 - np.pi * v[:, None]
    d = np.stack([np.cos(lat) * np.sin(lon), np.sin(lat) * np.ones_like(lon), np.cos(lat) * np.cos(lon)],
                 -1).reshape(-1, 3)
    centres = rng.uniform(0.4, 0.6, (points, 3))
    o = np.repeat(centres, d.shape[0], axis=0)
    d = np.tile(d, (points, 1))
    r = rng.uniform(0.0, 4.0, (o.shape[0], 3)).astype(np.float32)
    return o, d, r


def bundle_rays(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A narrow bundle (a light's cone): rays from a 2 cm patch towards a 2 cm patch 0.9 m away."""
    rng = np.random.default_rng(seed)
    o = np.array([0.05, 0.5, 0.5]) + rng.uniform(-0.01, 0.01, (n, 3))
    t = np.array([0.95, 0.55, 0.45]) + rng.uniform(-0.01, 0.01, (n, 3))
    r = np.full((n, 3), 50.0, np.float32)
    return o, _unit(t - o), r


def _run(o, d, r, grid: GridSpec, threads: int, repeats: int, max_bytes: int) -> dict[str, Any]:
    best: dict[str, Any] | None = None
    for _ in range(repeats):
        t = time.perf_counter()
        vol = build_focal_volume(o, d, r, grid, threads=threads, max_bytes=max_bytes)
        wall = time.perf_counter() - t
        st = vol.stats
        rec = {
            "threads": threads, "rays": int(st["rays"]), "voxel_updates": int(st["voxel_updates"]),
            "seconds_wall": wall, "seconds_trace": st["seconds_trace"],
            "seconds_merge": st["seconds_merge"], "seconds_emit": st["seconds_emit"],
            "updates_per_s_trace": st["voxel_updates"] / max(st["seconds_trace"], 1e-12),
            "updates_per_s_wall": st["voxel_updates"] / max(wall, 1e-12),
            "rays_per_s_wall": st["rays"] / max(wall, 1e-12),
            "voxels": int(st["voxels"]), "bricks": int(st["bricks"]),
            "bricks_allocated": int(st["bricks_allocated"]),
            "accumulator_mib": st["accumulator_bytes"] / _MIB,
            "brick_fill": st["voxels"] / max(1, st["bricks"] * 512),
            "accumulator_bytes_per_voxel": st["accumulator_bytes"] / max(1, st["voxels"]),
            "estimate_mib": st["estimate_bytes"] / _MIB,
        }
        if best is None or rec["seconds_wall"] < best["seconds_wall"]:
            best = rec
        del vol
    assert best is not None
    return best


def _reference(o, d, grid: GridSpec) -> dict[str, Any]:
    t = time.perf_counter()
    rays, _ = reference_visits(o, d, grid)
    dt = time.perf_counter() - t
    return {"rays": int(o.shape[0]), "voxel_updates": int(rays.size), "seconds": dt,
            "updates_per_s": rays.size / max(dt, 1e-12), "rays_per_s": o.shape[0] / max(dt, 1e-12)}


#: the throughput grid's size per axis (voxels): 128^3 fits in cache-friendly bricks and is the
#: size the paper's volumes are built at for a room
_THROUGHPUT_GRID = 128
#: the grid sizes the scaling runs sweep (voxels per axis)
_GRID_SIZES = (64, 128, 256, 512, 1024)
#: repeats of each timed build: best of two, the first run in a process also pays first-touch
#: page faults
_REPEATS = 2


def _throughput(quick: bool, grid: GridSpec, cap: int) -> tuple[dict[str, Any], tuple]:
    """Kernel at 1 and 2 threads against the numpy reference, incoherent and panorama-like rays;
    returns the figures and the random ray set (the slice reuses it)."""
    n_rand = 300_000 if quick else 2_000_000
    n_ref = 3_000 if quick else 20_000
    sets = {
        "random": random_rays(n_rand),
        "panorama": panorama_rays(512 if quick else 1024, 2 if quick else 4),
    }
    throughput: dict[str, Any] = {"grid": list(grid.dims)}
    for name, (o, d, r) in sets.items():
        entry: dict[str, Any] = {"rays": int(o.shape[0])}
        for threads in (1, 2):
            entry[f"kernel_{threads}t"] = _run(o, d, r, grid, threads, _REPEATS, cap)
        entry["numpy_reference"] = _reference(o[:n_ref], d[:n_ref], grid)
        ref = entry["numpy_reference"]["updates_per_s"]
        entry["speedup_1t_vs_numpy"] = entry["kernel_1t"]["updates_per_s_trace"] / ref
        entry["speedup_2t_vs_numpy"] = entry["kernel_2t"]["updates_per_s_trace"] / ref
        entry["scaling_2t_over_1t"] = (entry["kernel_2t"]["updates_per_s_trace"]
                                       / entry["kernel_1t"]["updates_per_s_trace"])
        throughput[name] = entry
        log.info("focal %s: %.1f / %.1f M updates/s (1 / 2 threads), numpy %.2f M/s", name,
                 entry["kernel_1t"]["updates_per_s_trace"] / 1e6, entry["kernel_2t"]["updates_per_s_trace"] / 1e6,
                 ref / 1e6)
    return throughput, sets["random"]


def _slice(rays: tuple, grid: GridSpec, cap: int) -> dict[str, Any]:
    """The time of a 512 x 512 focal-surface slice of the random rays' volume."""
    o, d, r = rays
    vol = build_focal_volume(o, d, r, grid, threads=2, max_bytes=cap)
    t = time.perf_counter()
    focal_surface_plane(vol, (0.5, 0.5, 0.7), (0.0, 0.0, -1.0), 0.9, 512)
    return {"res": 512, "seconds": time.perf_counter() - t, "voxels": len(vol)}


def _scaling_rays(quick: bool, grid: GridSpec, cap: int) -> list[dict[str, Any]]:
    ray_counts = [100_000, 300_000] if quick else [100_000, 300_000, 1_000_000, 3_000_000]
    o_all, d_all, r_all = random_rays(ray_counts[-1], seed=1)
    return [{"grid": list(grid.dims), **_run(o_all[:n], d_all[:n], r_all[:n], grid, 2, 1, cap)} for n in ray_counts]


def _scaling_grid(quick: bool, cap: int) -> list[dict[str, Any]]:
    """Time and memory per grid size, for rays filling the volume and for a narrow bundle;
    refusals (over the memory cap) carry the kernel's estimate."""
    n_dense = 50_000 if quick else 200_000
    n_bundle = 50_000 if quick else 200_000
    dense = random_rays(n_dense, seed=2)
    bundle = bundle_rays(n_bundle, seed=3)
    rows = []
    for n in _GRID_SIZES:
        g = GridSpec((0.0, 0.0, 0.0), 1.0 / n, (n, n, n))
        for occupancy, (o, d, r) in (("dense", dense), ("bundle", bundle)):
            row: dict[str, Any] = {"grid": n, "occupancy": occupancy, "rays": int(o.shape[0]),
                                   "dense_bytes_mib": n ** 3 * 64 / _MIB}
            try:
                row.update(_run(o, d, r, g, 2, 1, cap))
                row["refused"] = False
            except VolumeError as exc:
                est = estimate_focal_memory(o, d, g, threads=2)
                row.update({"refused": True, "message": str(exc), "estimate_mib": est["estimate_bytes"] / _MIB})
            rows.append(row)
            log.info("focal %d^3 %s: %s", n, occupancy, "refused" if row["refused"] else
                     f"{row['seconds_wall']:.2f} s, {row['accumulator_mib']:.0f} MiB")
    return rows


def bench_focal(out_dir: Path, quick: bool = False) -> dict[str, Any]:
    """Run the focal-volume benchmark; write ``focal.json`` and ``focal.md`` into out_dir.

    Parameters
    ----------
    out_dir : Path
        Folder for the reports (created).
    quick : bool
        Smaller problems (about half a minute instead of a few minutes).

    Returns
    -------
    dict
        JSON-able results: ``machine``, ``throughput`` (kernel at 1 and 2 threads and the
        numpy reference, per ray set), ``scaling_rays``, ``scaling_grid`` (dense and bundle
        occupancy per grid size, refusals with their estimates), ``slice``, ``peak_rss_mib``.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    res: dict[str, Any] = {"benchmark": "focal", "quick": bool(quick), "machine": _machine(), "load_before": _load()}
    cap = int(min(6 << 30, 0.5 * _avail_bytes()))
    res["memory_cap_mib"] = cap / _MIB
    n = _THROUGHPUT_GRID
    grid = GridSpec((0.0, 0.0, 0.0), 1 / n, (n, n, n))
    res["throughput"], rays = _throughput(quick, grid, cap)
    res["slice"] = _slice(rays, grid, cap)
    del rays
    res["scaling_rays"] = _scaling_rays(quick, grid, cap)
    res["scaling_grid"] = _scaling_grid(quick, cap)
    res["ray_lookup"] = _ray_lookup(quick)
    res["peak_rss_mib"] = _peak_rss_mib()
    res["load_after"] = _load()
    res["seconds_total"] = time.perf_counter() - t_start
    (out_dir / "focal.json").write_text(json.dumps(res, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    (out_dir / "focal.md").write_text(_markdown(res), encoding="utf-8")
    return res


#: The ray lookup's problem: 27 capture positions (a 3 x 3 x 3 probe grid, 0.75 m apart) of
#: lat-long panoramas, 128 wide (quick) or 512 (the family's full size: 3.5 M rays), and points
#: and radii like the light search's (a lamp's window, 5 - 70 cm, 0.5 - 4 m from the grid).
_LOOKUP_WIDTHS = {True: 128, False: 512}
_LOOKUP_QUERIES = 40


def _ray_lookup(quick: bool) -> dict[str, Any]:
    """The light search's ray lookup, cone per frame against brute force (same process)."""
    from types import SimpleNamespace

    from ..spatial.light_extraction.rays import SampleSet

    width = _LOOKUP_WIDTHS[bool(quick)]
    d1 = panorama_rays(width, 1)[1]
    g = (np.arange(3) - 1) * 0.75
    probes = np.stack(np.meshgrid(g, g + 1.5, g, indexing="ij"), -1).reshape(-1, 3)
    o = np.repeat(probes, len(d1), axis=0)
    d = np.tile(d1, (len(probes), 1))
    frame = np.repeat(np.arange(len(probes)), len(d1))
    rng = np.random.default_rng(12)
    smp = SampleSet(SimpleNamespace(origins=o, dirs=d, radiance=rng.uniform(0.1, 5.0, (len(o), 3)),
                                    solid_angle=np.full(len(o), 4 * np.pi / len(d1)), frame=frame))
    t = time.perf_counter()
    smp.near(np.zeros(3), 0.1)                       # builds the per-frame trees
    build = time.perf_counter() - t
    dirs = _unit(rng.normal(size=(_LOOKUP_QUERIES, 3)))
    pts = probes.mean(axis=0) + dirs * rng.uniform(0.5, 4.0, (_LOOKUP_QUERIES, 1))
    radii = rng.uniform(0.05, 0.7, _LOOKUP_QUERIES)
    t_cone = t_brute = 0.0
    same, found = True, 0
    for c, r in zip(pts, radii):
        t = time.perf_counter()
        got = smp.near(c, float(r)).idx
        t_cone += time.perf_counter() - t
        t = time.perf_counter()
        ref = smp.near_exhaustive(c, float(r))
        t_brute += time.perf_counter() - t
        same &= bool(np.array_equal(got, ref))
        found += int(ref.size)
    return {"rays": int(len(o)), "positions": int(len(probes)), "width": width, "queries": _LOOKUP_QUERIES,
            "rays_found_mean": found / _LOOKUP_QUERIES, "build_seconds": build,
            "cone_ms": 1e3 * t_cone / _LOOKUP_QUERIES, "brute_ms": 1e3 * t_brute / _LOOKUP_QUERIES,
            "speedup": t_brute / max(t_cone, 1e-12), "identical": same}


def _lookup_markdown(lk: dict[str, Any] | None) -> list[str]:
    """The ray-lookup section's lines (none without its results)."""
    if not lk:
        return []
    return ["", "## The light search's ray lookup (rays within a radius of a point)", "",
            f"{lk['positions']} capture positions of {lk['width']}-wide lat-longs ({lk['rays']:,} rays), "
            f"{lk['queries']} points 0.5 - 4 m from the grid, radii 5 - 70 cm "
            f"({lk['rays_found_mean']:,.0f} rays found on average).", "",
            "| per-frame cone (ms) | brute force over every ray (ms) | speedup | same rays | trees built (s) |",
            "|---:|---:|---:|---|---:|",
            f"| {lk['cone_ms']:.1f} | {lk['brute_ms']:.1f} | {lk['speedup']:.1f}x | "
            f"{'yes' if lk['identical'] else 'NO'} | {lk['build_seconds']:.2f} |"]


def _avail_bytes() -> int:
    return available_memory_bytes()


def _markdown(res: dict[str, Any]) -> str:
    m = res["machine"]
    lines = [
        "# Focal-volume kernel benchmark",
        "",
        f"Machine: {m['platform']}, {m['cpu_model']}, {m['cpus_usable']} usable CPU(s) of {m['cpu_count']}; "
        f"Python {m['python']}, numpy {m['numpy']}, OpenVDB {m['openvdb']}. "
        f"Load average before / after: {res['load_before']} / {res['load_after']}."
        f"{' Quick run.' if res['quick'] else ''}",
        "",
        "## Throughput (128^3 grid)",
        "",
        "| rays | set | kernel 1 thread (M upd/s) | kernel 2 threads (M upd/s) | 2t / 1t | 2 threads (M rays/s, wall) "
        "| numpy reference (M upd/s) | kernel 2t / numpy |",
        "|---:|---|---:|---:|---:|---:|---:|---:|",
    ]
    for name in ("random", "panorama"):
        e = res["throughput"][name]
        lines.append(
            f"| {e['rays']:,} | {name} | {e['kernel_1t']['updates_per_s_trace'] / 1e6:.1f} | "
            f"{e['kernel_2t']['updates_per_s_trace'] / 1e6:.1f} | {e['scaling_2t_over_1t']:.2f} | "
            f"{e['kernel_2t']['rays_per_s_wall'] / 1e6:.2f} | {e['numpy_reference']['updates_per_s'] / 1e6:.2f} "
            f"({e['numpy_reference']['rays']:,} rays) | {e['speedup_2t_vs_numpy']:.0f}x |")
    s = res["slice"]
    lines += ["", f"512 x 512 focal-surface slice (trilinear, {s['voxels']:,} voxels): {s['seconds'] * 1e3:.0f} ms.",
              "", "## Scaling with rays (128^3, random rays, 2 threads)", "",
              "| rays | voxel updates | wall (s) | M upd/s | voxels | accumulator (MiB) |",
              "|---:|---:|---:|---:|---:|---:|"]
    for row in res["scaling_rays"]:
        lines.append(f"| {row['rays']:,} | {row['voxel_updates']:,} | {row['seconds_wall']:.2f} | "
                     f"{row['updates_per_s_wall'] / 1e6:.1f} | {row['voxels']:,} | {row['accumulator_mib']:.0f} |")
    lines += ["", "## Scaling with grid size and occupancy (2 threads)", "",
              "Dense: random rays filling the volume; bundle: a narrow cone (2 cm to 2 cm over 0.9 m). "
              "Accumulator = touched bricks x 32 KiB over both threads + brick tables; "
              "fill = stored voxels / voxels of the touched bricks.",
              "",
              "| grid | occupancy | rays | wall (s) | M upd/s | voxels | bricks | accumulator (MiB) | fill | "
              "dense 64 B/voxel (MiB) |",
              "|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for row in res["scaling_grid"]:
        if row["refused"]:
            lines.append(f"| {row['grid']}^3 | {row['occupancy']} | {row['rays']:,} | refused | | | | "
                         f"est. {row['estimate_mib']:,.0f} | | {row['dense_bytes_mib']:,.0f} |")
        else:
            lines.append(f"| {row['grid']}^3 | {row['occupancy']} | {row['rays']:,} | {row['seconds_wall']:.2f} | "
                         f"{row['updates_per_s_wall'] / 1e6:.1f} | {row['voxels']:,} | {row['bricks']:,} | "
                         f"{row['accumulator_mib']:,.1f} | {row['brick_fill']:.2f} | {row['dense_bytes_mib']:,.0f} |")
    lines += _lookup_markdown(res.get("ray_lookup"))
    lines += ["", f"Memory cap for these runs: {res['memory_cap_mib']:,.0f} MiB "
              "(refusals carry the kernel's estimate). "
              f"Peak RSS of the process: {res['peak_rss_mib']:,.0f} MiB. Total {res['seconds_total']:.0f} s.", ""]
    return "\n".join(lines)
