"""Scaling out: the temporal stage and the focal volume on a Dask cluster, and value-clip runs.

``run_temporal(..., scheduler="tcp://HOST:PORT")`` connects to a running ``dask.distributed``
scheduler and runs the chunks of frames (:func:`usdibl.temporal.pipeline.process_chunk`) on its
workers; ``chunk_frames=N`` writes each chunk of N frames as its own clip layer and stitches them
(:mod:`usdibl.usd.clips`); ``fps_out=F`` writes the layer at the shot's frame rate. Both work
with or without a scheduler (local processes, ``workers``).

What crosses the wire: the :class:`~usdibl.capture.manifest.Capture` (paths, poses; scattered
once per worker), the settings, each chunk's frame indices and the output folder. Never a
panorama: workers read the probe frames and write the textures and clip layers themselves, so
the capture and OUT must be on storage every worker sees at the same paths. What comes back is
small: per frame the SH coefficients, the pixel-policy counts and the source digest.

Results do not depend on the partition or on which worker ran what: each chunk reads the
neighbour frames it needs beyond its borders, results are put back in frame order, and a chunk
whose worker died is rerun (Dask reschedules it; ``retries`` covers exceptions). The focal
volume is a reduction: each task turns a few frames into radiance samples and a partial
volume (raw float64 sums, sparse), and partials are merged in a fixed tree
(:func:`usdibl.spatial.focal_volume.merge_focal_partials`), so the result equals the
single-process volume (counts exactly, sums to float64 rounding).
"""
from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import shutil
import tempfile
import time
import uuid
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Sequence

import numpy as np

from .capture.frames import PixelReport
from .capture.manifest import Capture
from .errors import UsdiblError
from .temporal import pipeline
from .temporal.filter import window_weights
from .temporal.run import TemporalPlan, plan_outputs
from .temporal.pipeline import STAGES, FrameResult, TemporalSettings, frame_rotations

__all__ = ["SchedulerError", "CONNECT_TIMEOUT_S", "connect", "scheduler_client", "run_temporal_scaled", "distributed_focal_partial",
           "distributed_focal_volume", "time_code"]

log = logging.getLogger(__name__)

#: Seconds to wait for a scheduler before giving up with a :class:`SchedulerError`.
CONNECT_TIMEOUT_S = 5.0
#: Dask retries of a chunk that raised (a chunk whose worker died is rescheduled by Dask itself,
#: up to ``distributed.scheduler.allowed-failures`` times).
RETRIES = 2


class SchedulerError(UsdiblError):
    """The Dask scheduler cannot be reached, or a chunk kept killing its workers."""


# ---------------------------------------------------------------------------------------------
# connecting and running tasks

def _normalise_address(address: str) -> str:
    addr = str(address).strip()
    if "://" not in addr:
        addr = f"tcp://{addr}"
    scheme, _, rest = addr.partition("://")
    host, sep, port = rest.rpartition(":")
    if not scheme or not host or not sep or not port.isdigit() or not 0 < int(port) < 65536:
        raise SchedulerError(f"--scheduler must be tcp://HOST:PORT (a dask.distributed scheduler), got {address!r}")
    return addr


def connect(address: str, timeout: float = CONNECT_TIMEOUT_S):
    """A ``distributed.Client`` connected to the scheduler at ``address`` (``tcp://HOST:PORT``).

    Raises
    ------
    SchedulerError
        Malformed address, or no scheduler answered within ``timeout`` seconds.
    """
    addr = _normalise_address(address)
    try:
        from distributed import Client
    except ImportError:  # pragma: no cover - a declared dependency
        raise SchedulerError("--scheduler needs dask.distributed (pip install 'dask[distributed]')") from None
    t0 = time.perf_counter()
    try:
        client = Client(addr, timeout=timeout, set_as_default=False)
    except Exception as exc:  # OSError / TimeoutError, or garbage from something that is not a scheduler
        msg = f"cannot reach the Dask scheduler at {addr} within {timeout:g} s ({type(exc).__name__}: {exc})"
        raise SchedulerError(msg[:400]) from None
    log.info("connected to %s in %.2f s: %d workers, %d threads", addr, time.perf_counter() - t0,
             len(client.nthreads()), sum(client.nthreads().values()))
    return client


@contextmanager
def scheduler_client(scheduler: Any) -> Iterator[Any]:
    """A connected ``distributed.Client`` for ``scheduler`` (None stays None), closed on exit.

    Stages call this first, so an unreachable scheduler fails within
    :data:`CONNECT_TIMEOUT_S` before any work is done; a Client passed in is used as it is and
    left open.
    """
    if scheduler is None or not isinstance(scheduler, str):
        yield scheduler
        return
    client = connect(scheduler)
    try:
        yield client
    finally:
        client.close()


class _LocalRunner:
    """Chunks in this process (workers <= 1) or in a local process pool."""

    def __init__(self, workers: int):
        self.workers = max(1, int(workers))
        self.slots = self.workers
        self.threads_by_host = None
        self.description = f"local, {self.workers} process{'es' if self.workers > 1 else ''}"

    def put(self, obj: Any) -> Any:
        return obj

    def map(self, fn: Callable, args: Sequence[tuple], done: Callable[[int], None]) -> list:
        if self.workers <= 1 or len(args) <= 1:
            out = []
            for i, a in enumerate(args):
                out.append(fn(*a))
                done(i)
            return out
        from concurrent.futures import ProcessPoolExecutor, as_completed
        from multiprocessing import get_context

        results: dict[int, Any] = {}
        with ProcessPoolExecutor(max_workers=self.workers, mp_context=get_context("spawn")) as pool:
            futures = {pool.submit(fn, *a): i for i, a in enumerate(args)}
            for fut in as_completed(futures):
                results[futures[fut]] = fut.result()
                done(futures[fut])
        return [results[i] for i in range(len(args))]

    def close(self) -> None:
        pass


class _DaskRunner:
    """Chunks as Dask tasks; results returned in submission order whatever finishes first."""

    def __init__(self, client, own: bool):
        from distributed.comm import get_address_host

        self.client = client
        self.own = own
        nthreads = client.nthreads()
        if not nthreads:
            raise SchedulerError(f"the Dask scheduler at {client.scheduler.address} has no workers")
        self.slots = int(sum(nthreads.values()))
        hosts: dict[str, int] = {}
        for addr, n in nthreads.items():
            h = get_address_host(addr)
            hosts[h] = hosts.get(h, 0) + int(n)
        self.threads_by_host = hosts
        self.description = f"dask {client.scheduler.address}, {len(nthreads)} workers, {self.slots} threads"
        self.token = uuid.uuid4().hex[:8]

    def put(self, obj: Any) -> Any:
        return self.client.scatter(obj, broadcast=True, hash=False)

    def map(self, fn: Callable, args: Sequence[tuple], done: Callable[[int], None], name: str = "chunk") -> list:
        from distributed import KilledWorker, as_completed

        futures = [self.client.submit(fn, *a, key=f"usdibl-{name}-{i:05d}-{self.token}", pure=False, retries=RETRIES)
                   for i, a in enumerate(args)]
        index = {f.key: i for i, f in enumerate(futures)}
        results: dict[int, Any] = {}
        try:
            for fut, res in as_completed(futures, loop=self.client.loop, with_results=True):
                i = index[fut.key]
                results[i] = res
                done(i)
                fut.release()
        except KilledWorker as exc:
            raise SchedulerError(f"a {name} task kept killing its workers; giving up ({exc})") from None
        finally:
            for f in futures:
                if not f.done():
                    f.cancel()
        return [results[i] for i in range(len(args))]

    def close(self) -> None:
        if self.own:
            self.client.close()


def _runner(scheduler: str | None, workers: int):
    if scheduler is None:
        return _LocalRunner(workers)
    if not isinstance(scheduler, str):  # an already connected Client (benchmarks, notebooks)
        return _DaskRunner(scheduler, own=False)
    return _DaskRunner(connect(scheduler), own=True)


def _threads_here(threads_by_host: Mapping[str, int] | None) -> int:
    """On a Dask worker: the host's cores shared among the host's worker threads (else 1)."""
    if threads_by_host is None:
        return 1
    from distributed import get_worker
    from distributed.comm import get_address_host

    try:
        slots = threads_by_host.get(get_address_host(get_worker().address), 1)
    except ValueError:  # not on a worker
        slots = 1
    return max(1, (os.cpu_count() or 1) // max(1, slots))


def _native_threads(settings: TemporalSettings, threads_by_host: Mapping[str, int] | None) -> TemporalSettings:
    """On a Dask worker: native threads = the host's cores shared among the host's worker threads."""
    if settings.threads or threads_by_host is None:
        return settings
    return replace(settings, threads=_threads_here(threads_by_host))


# ---------------------------------------------------------------------------------------------
# time codes

def time_code(frame: float, fps: float, fps_out: float | None) -> float:
    """Time code of a capture frame in a layer written at ``fps_out`` (the capture's when None).

    ``frame * fps_out / fps``: seconds are kept (time code / timeCodesPerSecond), which is what
    USD itself does to a sublayer of another rate. Multiplying first keeps integer results exact.
    """
    return float(frame) if fps_out is None else float(frame) * float(fps_out) / float(fps)


# ---------------------------------------------------------------------------------------------
# the temporal stage

# the same plan as the local runner: outputs, held-segment windows, settings and decisions
_Plan = TemporalPlan
_plan = plan_outputs


def _taps(plan: _Plan, n: int, index: int) -> Mapping[int, float]:
    s = plan.settings
    return plan.windows.get(index) or window_weights(s.filter_kind, s.filter_width, index, n)


def _temporal_chunk_task(capture: Capture, settings: TemporalSettings, indices: list[int], textures_dir: str,
                         windows: dict | None, threads_by_host: Mapping[str, int] | None) -> list[FrameResult]:
    """One chunk into one textures folder (the single-layer mode); runs on a worker."""
    return pipeline.process_chunk(capture, _native_threads(settings, threads_by_host), indices, textures_dir,
                                  None, None, windows)


@dataclass(frozen=True)
class _ClipJob:
    name: str
    indices: tuple[int, ...]
    overlap: int | None                       # the next chunk's first output: SH / orient sample only
    windows: dict[int, dict[int, float]] | None
    key: str


@dataclass(frozen=True)
class _ClipLayout:
    out_dir: str
    fps: float                                # capture fps
    fps_out: float | None
    rotations: bool                           # author xformOp:orient
    up_axis: str
    meters_per_unit: float
    command: str


@dataclass(frozen=True)
class _Summary:
    """What the driver keeps of a run of frames: O(1) objects, plus 32 characters a frame."""

    frames: tuple[int, ...]
    digests: str                    # the frames' source digests, concatenated in frame order
    report: PixelReport
    valid_min: float
    timings: dict[str, float]
    first: FrameResult              # the first output (its texture name and SH)

    @classmethod
    def of(cls, results: Sequence[FrameResult]) -> "_Summary":
        rs = sorted(results, key=lambda r: r.frame)
        return cls(tuple(r.frame for r in rs), "".join(r.digest for r in rs),
                   sum((r.report for r in rs), PixelReport()), min(r.valid_fraction for r in rs),
                   {k: float(sum(r.timings.get(k, 0.0) for r in rs)) for k in STAGES}, rs[0])

    @classmethod
    def join(cls, parts: Sequence["_Summary"]) -> "_Summary":
        """Summaries of consecutive runs of frames, in frame order."""
        return cls(tuple(f for p in parts for f in p.frames), "".join(p.digests for p in parts),
                   sum((p.report for p in parts), PixelReport()), min(p.valid_min for p in parts),
                   {k: float(sum(p.timings.get(k, 0.0) for p in parts)) for k in STAGES}, parts[0].first)


@dataclass(frozen=True)
class _ChunkOutcome:
    name: str
    summary: _Summary
    reused: bool


def _result_json(r: FrameResult) -> dict:
    return {"frame": r.frame, "texture": r.texture, "sh": np.asarray(r.sh, dtype=np.float64).tolist(),
            "report": r.report.as_dict(), "digest": r.digest, "valid_fraction": r.valid_fraction, "peak": r.peak}


def _result_from_json(d: Mapping) -> FrameResult:
    return FrameResult(int(d["frame"]), str(d["texture"]), np.asarray(d["sh"], dtype=np.float64),
                       PixelReport(**{k: int(v) for k, v in d["report"].items()}), str(d["digest"]),
                       float(d["valid_fraction"]), float(d["peak"]), {})


def _clip_chunk_task(capture: Capture, settings: TemporalSettings, job: _ClipJob, layout: _ClipLayout,
                     threads_by_host: Mapping[str, int] | None) -> _ChunkOutcome:
    """Make (or keep) one chunk folder: textures, clip layer, completion marker; runs on a worker."""
    from .usd import clips
    from .usd.stage import Provenance

    chunks = Path(layout.out_dir) / clips.CHUNKS_DIR
    final = chunks / job.name
    marker = clips.read_chunk_marker(final, job.key)
    if marker is not None:
        return _ChunkOutcome(job.name, _Summary.of([_result_from_json(d) for d in marker["results"]]), True)
    chunks.mkdir(parents=True, exist_ok=True)
    partial = chunks / f".{job.name}.partial-{uuid.uuid4().hex[:12]}"
    textures = partial / "textures"
    textures.mkdir(parents=True)
    try:
        outputs = list(job.indices) + ([job.overlap] if job.overlap is not None else [])
        produced = pipeline.process_chunk(capture, _native_threads(settings, threads_by_host), outputs, textures,
                                          None, None, job.windows)
        results = produced[:len(job.indices)]
        if job.overlap is not None:   # only its SH and orient are needed: the next chunk owns the texture
            (textures / produced[-1].texture).unlink(missing_ok=True)
        tc = [time_code(capture.probe.frames[i], layout.fps, layout.fps_out) for i in outputs]
        rots = frame_rotations(capture)
        samples = clips.ClipSamples(
            texture_times=tc[:len(results)], textures=[f"./textures/{r.texture}" for r in results],
            sh_times=tc, sh=[r.sh for r in produced],
            rotations=[rots[i] for i in outputs] if layout.rotations else None,
            fps=layout.fps_out or layout.fps, up_axis=layout.up_axis, meters_per_unit=layout.meters_per_unit)
        prov = Provenance(command=layout.command, parameters={"chunk": job.name, "key": job.key,
                                                              "frames": f"{results[0].frame}..{results[-1].frame}"})
        clips.write_clip_layer(partial / clips.CLIP_NAME, samples, prov)
        clips.write_chunk_marker(partial, job.key, {"results": [_result_json(r) for r in results]})
        clips.install_chunk_dir(partial, final)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    return _ChunkOutcome(job.name, _Summary.of(results), False)


def _chunk_key(base: Mapping[str, Any], capture: Capture, plan: _Plan, indices: Sequence[int],
               overlap: int | None) -> str:
    """Digest of everything that determines a chunk folder's content."""
    n = len(capture.probe.frames)
    outputs = list(indices) + ([overlap] if overlap is not None else [])
    sources = sorted({s for i in outputs for s in _taps(plan, n, i)})
    stats = []
    for s in sources:
        p = capture.probe.images[s]
        st = p.stat()
        stats.append([p.name, st.st_size, st.st_mtime_ns])
    blob = {**base, "outputs": outputs, "overlap": overlap, "sources": stats,
            "taps": {str(i): sorted([int(k), float(w)] for k, w in _taps(plan, n, i).items()) for i in outputs}}
    return hashlib.blake2b(json.dumps(blob, sort_keys=True).encode(), digest_size=16).hexdigest()


def _provenance(capture: Capture, plan: _Plan, frames: str | None, workers: int, command: str, summary: _Summary,
                extra: Mapping[str, Any]):
    """The layer's provenance, as run_temporal writes it (plus the executor and scaling options)."""
    from .usd.stage import Provenance, file_digest

    report = summary.report
    frames_digest = hashlib.blake2b(summary.digests.encode(), digest_size=16).hexdigest()
    return Provenance(
        command=command,
        parameters={**plan.settings.as_dict(), "frames": frames or "all", "workers": workers, **extra},
        inputs={"manifest": f"{capture.path.name} {file_digest(capture.path)}",
                "frames": f"{len(summary.frames)} frames blake2b:{frames_digest}"},
        decisions={**plan.decisions, "pixel_policy": {**report.as_dict(), "policy": plan.settings.pixel_policy},
                   "measured_fraction_min": summary.valid_min})


def _progress(total: int, show: bool):
    from tqdm import tqdm

    return tqdm(total=total, unit="frame", desc="temporal", disable=not show, leave=False)


def run_temporal_scaled(capture: Capture, out_dir: str | Path, settings: TemporalSettings, *, frames: str | None,
                        workers: int, command: str, show_progress: bool, tolerance: float | None,
                        sh_order_given: bool, scheduler: Any = None, chunk_frames: int | None = None,
                        fps_out: float | None = None):
    """:func:`usdibl.temporal.run.run_temporal` with a scheduler, clip layers or an output rate.

    Parameters
    ----------
    scheduler : str or distributed.Client, optional
        ``tcp://HOST:PORT`` of a running Dask scheduler (or a connected client); None: local
        processes (``workers``).
    chunk_frames : int, optional
        Frames per clip layer (value clips stitched into ``temporal.usda``); None: one layer.
    fps_out : float, optional
        Write the layer at this many time codes per second: the sample of capture frame f at
        time code ``f * fps_out / fps`` (seconds kept). At shot time code t the dome shows the
        capture frame held at ``t * fps / fps_out``, i.e. the last frame f with
        ``f * fps_out / fps <= t`` (asset values are held; orient and SH interpolate linearly
        between frames, as at the capture's rate).

    Returns
    -------
    usdibl.temporal.run.TemporalResult
        With ``chunk_frames``, ``results`` is empty (the per-frame results are in each chunk's
        ``done.json``; the driver does not hold them); frames, pixel report and timings are set.
    """
    from .temporal.run import LAYER_NAME, TemporalResult

    if chunk_frames is not None and (isinstance(chunk_frames, bool) or int(chunk_frames) < 1):
        raise UsdiblError(f"--chunk-frames must be a whole number >= 1, got {chunk_frames!r}")
    if fps_out is not None and not (math.isfinite(float(fps_out)) and float(fps_out) > 0):
        raise UsdiblError(f"--fps-out must be a frame rate > 0, got {fps_out!r}")
    if scheduler is not None and isinstance(scheduler, str):
        _normalise_address(scheduler)   # fail fast on a malformed address
    if scheduler is not None and workers > 1:
        log.warning("--workers %d is ignored with --scheduler: the cluster's workers run the chunks", workers)
    t_start = time.perf_counter()
    out = Path(out_dir).resolve()
    plan = _plan(capture, frames, settings, tolerance, sh_order_given)
    runner = _runner(scheduler, workers)
    try:
        log.info("temporal: %d outputs on %s", len(plan.indices), runner.description)
        if chunk_frames is None:
            results = _run_single_layer(capture, out, plan, runner, frames, command, show_progress, fps_out)
            summary = _Summary.of(results)
        else:
            results = []
            summary = _run_clips(capture, out, plan, runner, frames, command, show_progress, int(chunk_frames),
                                 fps_out)
    finally:
        runner.close()
    wall = time.perf_counter() - t_start
    log.info("temporal: %d frames in %.2f s -> %s", len(summary.frames), wall, out / LAYER_NAME)
    return TemporalResult(out / LAYER_NAME, summary.frames, tuple(results), summary.report, summary.timings, wall)


def _extra_params(runner, chunk_frames: int | None, fps_out: float | None) -> dict:
    extra: dict[str, Any] = {"executor": "dask" if isinstance(runner, _DaskRunner) else "local"}
    if chunk_frames is not None:
        extra["chunk_frames"] = chunk_frames
    if fps_out is not None:
        extra["fps_out"] = float(fps_out)
    return extra


def _time_decisions(capture: Capture, fps_out: float | None) -> dict:
    if fps_out is None:
        return {}
    return {"time_codes": {"capture_fps": float(capture.fps), "fps_out": float(fps_out),
                           "rule": f"time code = frame * {float(fps_out):g} / {float(capture.fps):g}; at shot time "
                                   f"code t the capture frame held is the last f with f * {float(fps_out):g} / "
                                   f"{float(capture.fps):g} <= t"}}


def _run_single_layer(capture: Capture, out: Path, plan: _Plan, runner, frames: str | None, command: str,
                      show_progress: bool, fps_out: float | None) -> list[FrameResult]:
    """Chunks on the runner into a staging folder, one layer, atomic install (as run_temporal)."""
    from .capture.colour import canonical_name
    from .temporal.run import LAYER_NAME, _clean_stale, _install, plan_chunks
    from .usd.stage import relative_asset_path
    from .usd.temporal_layer import TemporalLayer, write_temporal_layer

    settings = plan.settings
    _clean_stale(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    bar = _progress(len(plan.indices), show_progress)
    try:
        textures = staging / "textures"
        textures.mkdir()
        chunks = plan_chunks(plan.indices, runner.slots) if runner.slots > 1 else [list(plan.indices)]
        if isinstance(runner, _LocalRunner) and runner.workers > 1:
            settings = replace(settings, threads=settings.threads or max(1, (os.cpu_count() or 1) // runner.workers))
        cap = runner.put(capture)
        args = [(cap, settings, c, str(textures), {i: plan.windows[i] for i in c if i in plan.windows} or None,
                 runner.threads_by_host) for c in chunks]
        kwargs = {"name": "temporal"} if isinstance(runner, _DaskRunner) else {}
        parts = runner.map(_temporal_chunk_task, args, lambda i: bar.update(len(chunks[i])), **kwargs)
        results = sorted((r for part in parts for r in part), key=lambda r: r.frame)
        report = sum((r.report for r in results), PixelReport())
        rotations = frame_rotations(capture)
        layer_path = staging / LAYER_NAME
        fps = capture.fps

        def tc(f: int) -> float:
            return time_code(f, fps, fps_out)

        layer = TemporalLayer(
            frames=[tc(r.frame) for r in results], fps=fps_out or fps,
            start=tc(capture.probe.frames[plan.all_indices[0]]), end=tc(capture.probe.frames[plan.all_indices[-1]]),
            textures=[relative_asset_path(textures / r.texture, layer_path) for r in results],
            sh=[r.sh for r in results], sh_order=settings.sh_order,
            rotations=[rotations[i] for i in plan.indices] if settings.texture_frame == "probe" else None,
            up_axis=capture.up_axis, meters_per_unit=capture.meters_per_unit, filter_kind=settings.filter_kind,
            filter_width=settings.filter_width if settings.filter_kind != "none" else 1,
            source_projection=capture.probe.projection, source_pattern=capture.probe.pattern,
            source_colour_space=canonical_name(capture.color_space), working_colour_space=settings.working_space,
            repaired_pixels=report.total)
        plan_t = replace(plan, decisions={**plan.decisions, **_time_decisions(capture, fps_out)})
        prov = _provenance(capture, plan_t, frames, runner.slots, command, _Summary.of(results),
                           _extra_params(runner, None, fps_out))
        write_temporal_layer(layer_path, layer, prov)
        _install(staging, out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    finally:
        bar.close()
    return results


def _run_clips(capture: Capture, out: Path, plan: _Plan, runner, frames: str | None, command: str,
               show_progress: bool, chunk_frames: int, fps_out: float | None) -> _Summary:
    """Chunk folders (kept when complete, redone otherwise), then one serial StitchClips.

    The driver keeps a summary per chunk, not per-frame results (they stay in each chunk's
    ``done.json``), so its memory hardly grows with the sequence."""
    from . import __version__
    from .capture.colour import canonical_name
    from .temporal.run import LAYER_NAME
    from .usd import clips
    from .usd.lux import DomeLightSpec
    from .usd.stage import file_digest

    settings = plan.settings
    fps = capture.fps
    n = len(capture.probe.frames)
    rots = frame_rotations(capture)
    rotations = settings.texture_frame == "probe" and any(
        not np.allclose(rots[i], np.eye(3), atol=1e-12) for i in plan.indices)
    groups = [plan.indices[i:i + chunk_frames] for i in range(0, len(plan.indices), chunk_frames)]
    base = {"usdibl": __version__, "manifest": file_digest(capture.path),
            "settings": {k: v for k, v in settings.as_dict().items() if k != "threads"},
            "fps": fps, "fps_out": fps_out, "rotations": rotations, "up_axis": capture.up_axis,
            "meters_per_unit": capture.meters_per_unit}
    jobs = []
    for k, g in enumerate(groups):
        overlap = groups[k + 1][0] if k + 1 < len(groups) else None
        outputs = list(g) + ([overlap] if overlap is not None else [])
        win = {i: plan.windows[i] for i in outputs if i in plan.windows} or None
        name = clips.chunk_dir_name(capture.probe.frames[g[0]], capture.probe.frames[g[-1]])
        jobs.append(_ClipJob(name, tuple(g), overlap, win, _chunk_key(base, capture, plan, g, overlap)))
    layout = _ClipLayout(str(out), float(fps), None if fps_out is None else float(fps_out), rotations,
                         capture.up_axis, capture.meters_per_unit, command)
    if isinstance(runner, _LocalRunner) and runner.workers > 1:
        settings = replace(settings, threads=settings.threads or max(1, (os.cpu_count() or 1) // runner.workers))
    out.mkdir(parents=True, exist_ok=True)
    bar = _progress(len(plan.indices), show_progress)
    try:
        cap = runner.put(capture)
        args = [(cap, settings, job, layout, runner.threads_by_host) for job in jobs]
        kwargs = {"name": "clip"} if isinstance(runner, _DaskRunner) else {}
        outcomes = runner.map(_clip_chunk_task, args, lambda i: bar.update(len(jobs[i].indices)), **kwargs)
    finally:
        bar.close()
    reused = [o.name for o in outcomes if o.reused]
    log.info("clips: %d chunks, %d made, %d complete from an earlier run", len(jobs), len(jobs) - len(reused),
             len(reused))
    summary = _Summary.join([o.summary for o in outcomes])
    report, first = summary.report, summary.first
    t0 = time_code(first.frame, fps, fps_out)
    dome = DomeLightSpec(
        textures={t0: f"./{clips.CHUNKS_DIR}/{jobs[0].name}/textures/{first.texture}"}, sh_order=settings.sh_order,
        sh={t0: first.sh}, rotations={t0: rots[plan.indices[0]]} if rotations else None,
        filter_kind=settings.filter_kind,
        filter_width=settings.filter_width if settings.filter_kind != "none" else 1,
        source_projection=capture.probe.projection, source_pattern=capture.probe.pattern,
        source_colour_space=canonical_name(capture.color_space), working_colour_space=settings.working_space,
        repaired_pixels=report.total)
    plan_t = replace(plan, decisions={**plan.decisions, **_time_decisions(capture, fps_out),
                                      "clips": {"chunks": len(jobs), "chunk_frames": chunk_frames}})
    prov = _provenance(capture, plan_t, frames, runner.slots, command, summary,
                       _extra_params(runner, chunk_frames, fps_out))
    clips.stitch_clip_layers(
        out / LAYER_NAME, [out / clips.CHUNKS_DIR / j.name / clips.CLIP_NAME for j in jobs], dome,
        fps=fps_out or fps, start=time_code(capture.probe.frames[plan.all_indices[0]], fps, fps_out),
        end=time_code(capture.probe.frames[plan.all_indices[-1]], fps, fps_out), provenance=prov,
        up_axis=capture.up_axis, meters_per_unit=capture.meters_per_unit)
    stale = clips.remove_stale_chunks(out / clips.CHUNKS_DIR, [j.name for j in jobs])
    if stale:
        log.info("clips: removed %d chunk folders no longer used (%s)", len(stale), ", ".join(stale[:4]))
    return summary


# ---------------------------------------------------------------------------------------------
# the focal volume as a reduction

def _focal_task(capture: Capture, frames: list[int], grid, sample_kwargs: Mapping[str, Any], threads: int | None,
                log_floor: float, threads_by_host: Mapping[str, int] | None = None,
                x_range: tuple[int, int] | None = None):
    """Radiance samples of a few frames -> a partial volume of one slab (on a worker)."""
    from .spatial.focal_volume import build_focal_partial
    from .spatial.radiance_samples import radiance_samples

    if threads is None and threads_by_host is not None:  # on a worker: share the host's cores
        threads = _threads_here(threads_by_host)
    key = (str(capture.path), tuple(capture.probe.images[i] for i in frames),
           tuple(_mtime_ns(capture.probe.images[i]) for i in frames), json.dumps(dict(sample_kwargs), sort_keys=True))
    s = _SAMPLES_CACHE.get(key)
    if s is None:
        # every slab of a batch needs the same samples: a worker reads its frames once, not once
        # per slab (one batch kept, so a worker's memory holds at most one batch of samples)
        _SAMPLES_CACHE.clear()
        s = radiance_samples(capture, frames=frames, **sample_kwargs)
        _SAMPLES_CACHE[key] = s
    return build_focal_partial(s.origins, s.dirs, s.radiance, grid, threads=threads, log_floor=log_floor,
                               x_range=x_range)


#: The last batch of radiance samples a focal task read, per process (see :func:`_focal_task`).
_SAMPLES_CACHE: dict = {}


def _mtime_ns(path) -> int:
    try:
        return os.stat(path).st_mtime_ns
    except OSError:
        return -1


def _clear_samples_cache() -> None:
    _SAMPLES_CACHE.clear()


def _merge_task(parts: list):
    from .spatial.focal_volume import merge_focal_partials

    return merge_focal_partials(parts)


def _concat_task(parts: list):
    from .spatial.focal_volume import concatenate_focal_slabs

    return concatenate_focal_slabs(parts)


def _groups(items: Sequence, size: int) -> Iterator[list]:
    for i in range(0, len(items), size):
        yield list(items[i:i + size])


def distributed_focal_partial(capture: Capture, grid, *, scheduler: Any = None, frames: Sequence[int] | None = None,
                              frames_per_task: int | None = 1, slab_voxels: int | None = None, split_every: int = 8,
                              threads: int | None = 1, log_floor: float = 1e-8, **sample_kwargs: Any):
    """The focal volume's raw sums over a capture's probe frames, built as tasks.

    The work is cut two ways, both fixed by the arguments (never by the cluster), so the result
    does not depend on how many workers run it or which ran what:

    * in space: slabs of ``slab_voxels`` voxel columns along x (:func:`~usdibl.spatial.
      focal_volume.slab_ranges`). Each slab's task traces every ray of its frames through the
      whole grid but keeps only its slab, so a slab's memory is its own voxels and slabs join
      by concatenation: with one frame batch, the sums are bit for bit those of one process
      with the same native threads (``threads=1``: of ``build_focal_partial(..., threads=1)``);
    * in rays: batches of ``frames_per_task`` frames; a slab's batches merge in a fixed tree
      (``split_every`` per merge task; Chan's update for the luminance M2): counts exact, sums
      to float64 rounding.

    Parameters
    ----------
    capture : Capture
    grid : GridSpec
    scheduler : str or distributed.Client, optional
        ``tcp://HOST:PORT`` (or a client); None: in this process, task by task.
    frames : sequence of int, optional
        Positions in ``capture.probe.frames``; default all.
    frames_per_task : int, optional
        Frames whose radiance samples one task traces; None: all in one batch.
    slab_voxels : int, optional
        Slab width in voxels (rounded up to 8-voxel bricks); None: the whole grid, one slab.
    split_every : int
        Partials merged per reduction task.
    threads : int, optional
        Native threads per task; None: the worker host's cores shared among its Dask threads
        (all cores without a scheduler). Fixed ``threads`` keep results independent of the
        cluster.
    log_floor : float
    **sample_kwargs
        Passed to :func:`usdibl.spatial.radiance_samples.radiance_samples` (``stride``,
        ``min_luminance_percentile``, ``pixel_policy``, ...).

    Returns
    -------
    usdibl.spatial.focal_volume.FocalPartial
        ``.volume()`` is the FocalVolume. ``stats``: ``partials`` (frame batches), ``slabs``.

    Notes
    -----
    What crosses the wire: the capture (paths and poses), the grid, the frame indices and the
    slab; workers read the frames themselves. Results coming back are the slabs' sparse sums.
    A ray partition makes every batch a whole-grid partial when the panoramas see the whole
    room (each 256 x 128 panorama of the sample room touches 60 % of its grid), so slabs are
    the cut that scales with the grid, batches the one that scales with the number of frames.
    """
    from .spatial.focal_volume import slab_ranges

    if (frames_per_task is not None and frames_per_task < 1) or split_every < 2:
        raise UsdiblError(f"frames_per_task must be >= 1 and split_every >= 2, got {frames_per_task}, {split_every}")
    indices = list(range(len(capture.probe.frames))) if frames is None else [int(i) for i in frames]
    if not indices:
        raise UsdiblError("distributed_focal_partial: no frames")
    batches = list(_groups(indices, frames_per_task or len(indices)))
    slabs = [None] if slab_voxels is None else slab_ranges(grid, slab_voxels)
    kw = dict(sample_kwargs)
    if scheduler is None:
        done = []
        try:
            for xr in slabs:
                parts = [_focal_task(capture, b, grid, kw, threads, log_floor, None, xr) for b in batches]
                while len(parts) > 1:
                    parts = [_merge_task(g) for g in _groups(parts, split_every)]
                done.append(parts[0])
        finally:
            _clear_samples_cache()
        return done[0] if slab_voxels is None else _concat_task(done)
    runner = _runner(scheduler, 1)
    try:
        client = runner.client
        tok = runner.token
        heads = []
        for si, xr in enumerate(slabs):
            # the capture travels with each task (paths and poses: small); scattering it would tie
            # the tasks to the workers holding the copy, and a worker's death would lose it
            level = [client.submit(_focal_task, capture, b, grid, kw, threads, log_floor, runner.threads_by_host, xr,
                                   key=f"usdibl-focal-s{si:03d}-{i:05d}-{tok}", pure=False, retries=RETRIES)
                     for i, b in enumerate(batches)]
            depth = 0
            while len(level) > 1:
                depth += 1
                level = [client.submit(_merge_task, g, key=f"usdibl-focal-s{si:03d}-merge{depth}-{i:05d}-{tok}",
                                       pure=False, retries=RETRIES) for i, g in enumerate(_groups(level, split_every))]
            heads.append(level[0])
        from distributed import KilledWorker

        try:
            if slab_voxels is None:
                return heads[0].result()
            # gathered here and joined in this process: each slab comes back once
            return _concat_task(client.gather(heads))
        except KilledWorker as exc:
            raise SchedulerError(f"a focal-volume task kept killing its workers; giving up ({exc})") from None
        finally:
            try:  # the workers' cached samples are not needed once the slabs are back
                client.run(_clear_samples_cache)
            except Exception:  # noqa: BLE001 - best effort: a worker may be gone
                log.debug("could not clear the workers' sample caches", exc_info=True)
    finally:
        runner.close()


def distributed_focal_volume(capture: Capture, grid, **kwargs: Any):
    """:func:`distributed_focal_partial` turned into a :class:`~usdibl.spatial.focal_volume.FocalVolume`."""
    return distributed_focal_partial(capture, grid, **kwargs).volume()
