"""``usdibl bench scale``: the temporal stage and the focal volume on 1 and 2 Dask workers, and
memory over long runs.

``bench_scale(out_dir, quick=False)`` measures, on one machine (named in the report):

- **scaling**: frames per second of ``run_temporal`` on a flickering, rotating mirror-ball
  sequence rendered from the built-in panorama, in this process (no Dask) and on a
  ``distributed.LocalCluster`` of 1 and of 2 single-threaded worker processes (native threads
  pinned to 1 per task, so the comparison is one core against two); every run's textures are
  checked byte-identical to the in-process run;
- **focal scaling**: the spatial stage's focal volume (read the panoramas, trace every ray) of
  the sample room in this process (1 and 2 threads) and on 1 and 2 workers in slabs, checked
  bit for bit against the one-thread build;
- **memory flatness**: a long run of tiny frames (16 px ball -> 8 x 4 lat-long, gaussian 5,
  ``--chunk-frames``, 2 workers) at 1k, 3k and 10k frames (quick: 1k, 2k): peak RSS of the
  driver (``run_temporal`` on the scheduler, as ``usdibl temporal --scheduler`` runs it, in its
  own process) and of each worker
  (its own ``ru_maxrss``; a fresh cluster per size).

It writes ``scale.json`` (the returned dict) and ``scale.md``.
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
from typing import Any

import numpy as np

from .report import machine, write_report

__all__ = ["bench_scale"]

log = logging.getLogger(__name__)
_MIB = 1024.0   # ru_maxrss is in KiB on Linux


def _peak_rss_kib() -> int:
    """This process's peak RSS in KiB: VmHWM (per address space, so a spawned process does not
    inherit its parent's high-water mark the way ``ru_maxrss`` does across fork + exec)."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)


def _warm() -> int:
    """Import what a chunk needs (a fresh worker's first task would otherwise pay for it)."""
    from ..temporal import pipeline  # noqa: F401
    from ..usd import clips  # noqa: F401

    return os.getpid()


def _cluster(n_workers: int):
    from distributed import LocalCluster

    return LocalCluster(n_workers=n_workers, processes=True, threads_per_worker=1, dashboard_address=None,
                        silence_logs=logging.ERROR)


def _ball_capture(folder: Path, size: int, n_frames: int) -> Path:
    """A rotating, flickering mirror-ball sequence of the built-in panorama (25 fps)."""
    from ..capture.frames import read_image
    from ..demo import sample_panorama_path
    from ..probe.resample import resample_latlong
    from usdibl_samples.environment import write_environment_capture

    pano = resample_latlong(read_image(sample_panorama_path()), max(256, size), supersample=2).image
    gains = 1.0 + 0.5 * np.sin(np.arange(n_frames) * 1.3)
    cap = write_environment_capture(pano, folder, frames=range(1001, 1001 + n_frames), size=size,
                                    yaw_per_frame_deg=3.0, gains=gains, supersample=2)
    return cap.manifest


def _tiny_capture(folder: Path, n_frames: int) -> Path:
    """``n_frames`` 16 x 16 ball frames (one rendered ball, a per-frame gain) and their manifests."""
    from ..capture.frames import read_image, write_exr
    from ..demo import sample_panorama_path
    from usdibl_samples.environment import render_mirrorball

    ball = render_mirrorball(read_image(sample_panorama_path()), 16, reflectance=(0.6, 0.6, 0.6), supersample=2)
    probe = folder / "probe"
    probe.mkdir(parents=True, exist_ok=True)
    for f in range(1, n_frames + 1):
        write_exr(probe / f"probe.{f:05d}.exr", ball * np.float32(1.0 + 0.5 * np.sin(0.7 * f)))
    return probe


def _tiny_manifest(folder: Path, n_frames: int) -> Path:
    m = {"usdibl_capture": 1, "name": f"tiny{n_frames}", "up_axis": "Y", "meters_per_unit": 1.0,
         "color_space": "lin_rec709_scene", "fps": 25.0,
         "probe": {"projection": "mirrorball", "images": "probe/probe.#####.exr", "frames": [1, n_frames],
                   "mirrorball": {"center_px": [8, 8], "radius_px": 8, "distance_over_radius": None,
                                  "reflectance": [0.6, 0.6, 0.6]}},
         "cameras": []}
    path = folder / f"capture{n_frames}.json"
    path.write_text(json.dumps(m))
    return path


def _digest_textures(folder: Path) -> str:
    h = hashlib.blake2b(digest_size=16)
    for p in sorted(folder.rglob("probe.*.exr")):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()


def _scaling(work: Path, quick: bool) -> dict[str, Any]:
    from ..capture.manifest import load_capture
    from ..temporal.pipeline import TemporalSettings
    from ..temporal.run import run_temporal

    size, width, n = (256, 256, 32) if quick else (768, 512, 48)
    t0 = time.perf_counter()
    capture = load_capture(_ball_capture(work / "ball", size, n))
    log.info("scale: rendered %d frames of %d px in %.1f s", n, size, time.perf_counter() - t0)
    settings = TemporalSettings(width=width, threads=1)
    runs: dict[str, Any] = {}

    repeats = 2 if quick else 3

    def timed(name: str, **kw: Any) -> None:
        out = work / f"out_{name}"
        walls = []
        for _ in range(repeats):
            shutil.rmtree(out, ignore_errors=True)
            t = time.perf_counter()
            run_temporal(capture, out, settings, **kw)
            walls.append(time.perf_counter() - t)
        wall = min(walls)
        runs[name] = {"seconds": wall, "seconds_each": walls, "frames_per_second": n / wall,
                      "textures": _digest_textures(out)}
        log.info("scale: %s %.2f s (%.2f frames/s; runs %s)", name, wall, n / wall,
                 ", ".join(f"{w:.2f}" for w in walls))

    timed("in_process")
    for workers in (1, 2):
        with _cluster(workers) as cluster:
            from distributed import Client

            with Client(cluster.scheduler_address, set_as_default=False) as client:
                client.run(_warm)
            timed(f"dask_{workers}_worker{'s' if workers > 1 else ''}", scheduler=cluster.scheduler_address)
    ref = runs["in_process"]["textures"]
    for r in runs.values():
        r["identical_to_in_process"] = r.pop("textures") == ref
    one, two = runs["dask_1_worker"]["seconds"], runs["dask_2_workers"]["seconds"]
    return {"ball_px": size, "latlong": [width, width // 2], "frames": n, "filter": "gaussian 5",
            "native_threads_per_task": 1, "runs": runs, "speedup_2_vs_1_workers": one / two}


def _focal_task_warm() -> int:
    from ..spatial import focal_volume, radiance_samples  # noqa: F401

    return os.getpid()


def _focal_scaling(work: Path, quick: bool) -> dict[str, Any]:
    """The spatial stage's focal volume: in this process (1 and 2 threads) and on 1 and 2 workers.

    Each run reads the panoramas and builds the volume (the part ``spatial --scheduler`` sends
    to the workers); Dask runs use slabs of :data:`~usdibl.spatial.focal_stage.SLAB_VOXELS`
    columns, all frames in one batch, one native thread per task, and are checked bit for bit
    against the one-thread in-process volume.
    """
    from ..capture.manifest import load_capture
    from ..spatial.focal_tasks import distributed_focal_partial
    from ..spatial.focal_stage import SLAB_VOXELS, FocalSettings, panorama_width, plan_grid
    from ..spatial.focal_volume import build_focal_partial
    from ..spatial.radiance_samples import radiance_samples
    from usdibl_samples import captures

    res = 256 if quick else 512
    path = captures.spatial(work / "room", res=res)
    capture = load_capture(path if path.name == "capture.json" else path / "capture.json")
    samples = radiance_samples(capture)
    grid = plan_grid(samples, panorama_width(capture), FocalSettings()).grid
    n_rays = len(samples)
    del samples
    repeats = 2 if quick else 3
    fields = ("ijk", "count", "sum_rgb", "lum_m2", "log_sum", "log_sumsq")
    runs: dict[str, Any] = {}
    ref = None

    def in_process(threads: int):
        s = radiance_samples(capture)
        return build_focal_partial(s.origins, s.dirs, s.radiance, grid, threads=threads)

    def timed(name: str, fn) -> None:
        nonlocal ref
        walls, part = [], None
        for _ in range(repeats):
            part = None
            t = time.perf_counter()
            part = fn()
            walls.append(time.perf_counter() - t)
        if ref is None:
            ref = part
        same = all(np.array_equal(getattr(part, f), getattr(ref, f)) for f in fields)
        runs[name] = {"seconds": min(walls), "seconds_each": walls, "identical_to_1_thread": bool(same),
                      "counts_identical": bool(np.array_equal(part.ijk, ref.ijk) and
                                               np.array_equal(part.count, ref.count)),
                      "max_relative_sum_difference": float(np.max(np.abs(part.sum_rgb - ref.sum_rgb)) /
                                                           max(float(np.max(np.abs(ref.sum_rgb))), 1e-300))
                      if len(part) == len(ref) else None,
                      "voxels": len(part), "slabs": int(part.stats.get("slabs", 1))}
        log.info("scale: focal %s %.2f s (runs %s), identical %s", name, min(walls),
                 ", ".join(f"{w:.2f}" for w in walls), same)

    timed("in_process_1_thread", lambda: in_process(1))
    timed("in_process_2_threads", lambda: in_process(2))
    for workers in (1, 2):
        with _cluster(workers) as cluster:
            from distributed import Client

            with Client(cluster.scheduler_address, set_as_default=False) as client:
                client.run(_focal_task_warm)
                timed(f"dask_{workers}_worker{'s' if workers > 1 else ''}",
                      lambda: distributed_focal_partial(capture, grid, scheduler=client, frames_per_task=None,
                                                        slab_voxels=SLAB_VOXELS, threads=1))
    one, two = runs["dask_1_worker"]["seconds"], runs["dask_2_workers"]["seconds"]
    return {"panoramas": len(capture.probe.frames), "latlong": [res, res // 2], "rays": n_rays,
            "grid": list(grid.dims), "voxel_size": grid.voxel_size, "slab_voxels": SLAB_VOXELS,
            "runs": runs, "speedup_2_vs_1_workers": one / two,
            "dask_2_workers_vs_in_process_2_threads": runs["in_process_2_threads"]["seconds"] / two}


#: the memory runs' settings: 16 px ball -> 8 x 4 lat-long, gaussian 5, uncompressed textures
#: (the frames are tiny so the run measures the driver's bookkeeping, not the pixels)
_TINY_SETTINGS = {"width": 8, "supersample": 1, "filter_kind": "gaussian", "filter_width": 5,
                  "texture_compression": "none"}


def _driver_command(manifest: Path, out: Path, scheduler: str, chunk_frames: int) -> list[str]:
    """The driver of a memory run in its own process (so its peak RSS is its own)."""
    return [sys.executable, "-m", "usdibl.bench.scale", "--driver", str(manifest), str(out), scheduler,
            str(chunk_frames)]


def _memory(work: Path, quick: bool) -> dict[str, Any]:
    sizes = (1000, 2000) if quick else (1000, 3000, 10000)
    chunk_frames = 250
    folder = work / "tiny"
    t0 = time.perf_counter()
    _tiny_capture(folder, max(sizes))
    log.info("scale: wrote %d tiny frames in %.1f s", max(sizes), time.perf_counter() - t0)
    rows = []
    for n in sizes:
        manifest = _tiny_manifest(folder, n)
        out = work / f"tiny_out{n}"
        shutil.rmtree(out, ignore_errors=True)
        with _cluster(2) as cluster:
            from distributed import Client

            with Client(cluster.scheduler_address, set_as_default=False) as client:
                start = client.run(_peak_rss_kib)
                t = time.perf_counter()
                p = subprocess.run(_driver_command(manifest, out, cluster.scheduler_address, chunk_frames),
                                   capture_output=True, text=True, timeout=1800)
                wall = time.perf_counter() - t
                if p.returncode != 0:
                    raise RuntimeError(f"bench scale driver failed ({p.returncode}): {p.stderr[-2000:]}")
                driver = json.loads(p.stdout.strip().splitlines()[-1])
                peaks = client.run(_peak_rss_kib)
        row = {"frames": n, "chunks": -(-n // chunk_frames), "seconds": wall, "frames_per_second": n / wall,
               "driver_peak_rss_mib": driver["peak_rss_kib"] / _MIB,
               "worker_peak_rss_mib": max(peaks.values()) / _MIB,
               "worker_start_rss_mib": max(start.values()) / _MIB,
               "workers": len(peaks)}
        rows.append(row)
        log.info("scale: %d tiny frames in %.1f s; driver %.0f MiB, worker %.0f MiB", n, wall,
                 row["driver_peak_rss_mib"], row["worker_peak_rss_mib"])
    first, last = rows[0], rows[-1]
    return {"ball_px": 16, "latlong": [8, 4], "filter": "gaussian 5", "chunk_frames": chunk_frames, "workers": 2,
            "rows": rows,
            "driver_growth_mib": last["driver_peak_rss_mib"] - first["driver_peak_rss_mib"],
            "worker_growth_mib": last["worker_peak_rss_mib"] - first["worker_peak_rss_mib"]}


def _markdown(result: dict[str, Any]) -> str:
    m = result["machine"]
    s = result["scaling"]
    lines = ["# usdibl bench scale", "",
             f"Machine: {m['cpu']}, {m['cores']} cores, {m['memory_gib']} GiB, Python {m['python']}, {m['system']}.",
             f"Dask {result['dask']}.", "",
             f"## 1 vs 2 Dask workers ({s['frames']} frames, {s['ball_px']} px ball -> "
             f"{s['latlong'][0]} x {s['latlong'][1]}, {s['filter']}, native threads 1 per task)", "",
             "| run | seconds (best) | every run | frames/s | textures identical to in-process |",
             "|---|---:|---|---:|---|"]
    for name, r in s["runs"].items():
        each = ", ".join(f"{w:.2f}" for w in r["seconds_each"])
        lines.append(f"| {name} | {r['seconds']:.2f} | {each} | {r['frames_per_second']:.2f} | "
                     f"{r['identical_to_in_process']} |")
    lines += ["", f"Speed-up, 2 workers over 1: **{s['speedup_2_vs_1_workers']:.2f}x** (best of "
              f"{len(s['runs']['in_process']['seconds_each'])} runs each, workers warmed up: imports done). "
              "Wall time of run_temporal: connect, scatter of the capture, the chunks, the layer.", ""]
    f = result["focal"]
    lines += [f"## The spatial stage's focal volume on 1 vs 2 Dask workers ({f['panoramas']} lat-long panoramas "
              f"{f['latlong'][0]} x {f['latlong'][1]}, {f['rays']} rays, {f['grid'][0]}x{f['grid'][1]}x{f['grid'][2]} "
              f"grid of {f['voxel_size'] * 100:.2f} cm voxels)", "",
              "Each run reads the panoramas and builds the volume. Dask: slabs of "
              f"{f['slab_voxels']} voxel columns along x, all frames in one batch per slab, one native thread "
              "per task; workers read the frames from the capture's paths.", "",
              "| run | seconds (best) | every run | slabs | voxels | bit for bit the 1-thread volume |",
              "|---|---:|---|---:|---:|---|"]
    for name, r in f["runs"].items():
        each = ", ".join(f"{w:.2f}" for w in r["seconds_each"])
        same = str(r["identical_to_1_thread"])
        if not r["identical_to_1_thread"] and r["counts_identical"]:
            same = f"counts exact, RGB sums within {r['max_relative_sum_difference']:.1e} (thread order)"
        lines.append(f"| {name} | {r['seconds']:.2f} | {each} | {r['slabs']} | {r['voxels']} | {same} |")
    lines += ["", f"Speed-up, 2 workers over 1: **{f['speedup_2_vs_1_workers']:.2f}x**; 2 workers against 2 "
              f"threads in one process: {f['dask_2_workers_vs_in_process_2_threads']:.2f}x.", ""]
    mem = result["memory"]
    lines += [f"## Memory over long runs ({mem['ball_px']} px ball -> {mem['latlong'][0]} x {mem['latlong'][1]}, "
              f"{mem['filter']}, --chunk-frames {mem['chunk_frames']}, {mem['workers']} workers)", "",
              "| frames | clip chunks | seconds | frames/s | driver peak RSS (MiB) | worker peak RSS (MiB) | "
              "worker RSS at start (MiB) |", "|---:|---:|---:|---:|---:|---:|---:|"]
    for r in mem["rows"]:
        lines.append(f"| {r['frames']} | {r['chunks']} | {r['seconds']:.1f} | {r['frames_per_second']:.0f} | "
                     f"{r['driver_peak_rss_mib']:.0f} | {r['worker_peak_rss_mib']:.0f} | "
                     f"{r['worker_start_rss_mib']:.0f} |")
    lines += ["", f"Growth from the first to the last size: driver {mem['driver_growth_mib']:+.1f} MiB, "
              f"worker {mem['worker_growth_mib']:+.1f} MiB.", ""]
    return "\n".join(lines)


def bench_scale(out_dir: Path, quick: bool = False) -> dict:
    """Measure Dask scaling and memory flatness; write ``scale.json`` and ``scale.md`` to ``out_dir``.

    Parameters
    ----------
    out_dir : Path
    quick : bool
        Smaller frames and 1k / 2k frames instead of 1k / 3k / 10k for the memory runs.

    Returns
    -------
    dict
        ``machine``, ``scaling``, ``memory`` and a ``summary``.
    """
    import dask

    out_dir = Path(out_dir)
    work = Path(tempfile.mkdtemp(prefix="usdibl-bench-scale-"))
    try:
        result: dict[str, Any] = {"machine": machine(), "dask": dask.__version__, "quick": quick}
        result["scaling"] = _scaling(work, quick)
        result["focal"] = _focal_scaling(work, quick)
        result["memory"] = _memory(work, quick)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    s, mem = result["scaling"], result["memory"]
    result["summary"] = {
        "frames_per_second_1_worker": s["runs"]["dask_1_worker"]["frames_per_second"],
        "frames_per_second_2_workers": s["runs"]["dask_2_workers"]["frames_per_second"],
        "speedup_2_vs_1_workers": s["speedup_2_vs_1_workers"],
        "identical": all(r["identical_to_in_process"] for r in s["runs"].values()),
        "focal_speedup_2_vs_1_workers": result["focal"]["speedup_2_vs_1_workers"],
        "focal_identical": all(r["identical_to_1_thread"] for k, r in result["focal"]["runs"].items()
                               if k != "in_process_2_threads"),
        "driver_peak_rss_mib": {str(r["frames"]): round(r["driver_peak_rss_mib"], 1) for r in mem["rows"]},
        "worker_peak_rss_mib": {str(r["frames"]): round(r["worker_peak_rss_mib"], 1) for r in mem["rows"]},
    }
    write_report(out_dir, "scale", result, _markdown(result))
    return result


def _driver_main(argv: list[str]) -> int:
    """The driver of a memory run: ``run_temporal`` on the scheduler in this process (what
    ``usdibl temporal --scheduler`` runs), then this process's peak RSS as one JSON line.

    ``argv``: manifest, output folder, scheduler address, frames per chunk.
    """
    from ..capture.manifest import load_capture
    from ..temporal import TemporalSettings, run_temporal

    manifest, out, scheduler, chunk_frames = argv
    run_temporal(load_capture(manifest), out, TemporalSettings(**_TINY_SETTINGS), scheduler=scheduler,
                 chunk_frames=int(chunk_frames), command="usdibl bench scale (memory driver)")
    # one JSON line on stdout: the parent process reads it (the protocol, not a log line)
    sys.stdout.write(json.dumps({"rc": 0, "peak_rss_kib": _peak_rss_kib(), "pid": os.getpid()}) + "\n")
    return 0


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--driver":
        sys.exit(_driver_main(sys.argv[2:]))
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    sys.stdout.write(json.dumps(bench_scale(Path(args[0] if args else "docs/bench"), quick="--quick" in sys.argv)["summary"],
                                indent=2) + "\n")
