"""Run the temporal stage over a capture: the one temporal runner.

Composes the steps: check and lock OUT and stage the outputs beside it
(:func:`usdibl.io.staging.staged_output`), plan the outputs (:func:`plan_outputs`), run the
chunks of frames on an executor (:mod:`usdibl.executor`: this process, local processes or a
Dask cluster), write the layer (one time-sampled layer, or value clips stitched by
:mod:`usdibl.temporal.clip_run`) and install it. A failure or a kill leaves OUT as it was.
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..capture.colour import canonical_name
from ..capture.frames import PixelReport, check_frames_exist
from ..capture.manifest import Capture
from ..errors import CaptureError, OutputError, SettingsError
from ..executor import make_executor, normalise_address
from ..io.staging import Staging, staged_output
from ..usd.stage import Provenance, file_digest, relative_asset_path
from ..usd.camera import capture_prims
from ..usd.temporal_layer import TemporalLayer, existing_frames, write_temporal_layer
import usdibl.temporal.pipeline as pipeline  # the module (tests patch process_chunk); not the package
from .clip_run import CLIP_CLAIMS, run_clips
from .outputs import (LAYER_NAME, Summary, TemporalPlan, local_threads, native_threads, progress_bar, provenance_fields,
                      time_code, time_decisions)
from .pipeline import FrameResult, FrameTransform, TemporalSettings, check_memory, frame_rotations
from .sources import layer_sources, sources_transform

__all__ = ["TemporalResult", "TemporalPlan", "LAYER_NAME", "run_temporal", "plan_outputs", "select_frames",
           "plan_chunks", "output_inputs"]

log = logging.getLogger(__name__)
#: What a single-layer run writes into OUT besides the root layer.
SINGLE_CLAIMS = ("textures", "preview.png")


@dataclass(frozen=True)
class TemporalResult:
    layer: Path
    frames: tuple[int, ...]
    results: tuple[FrameResult, ...]
    pixel_report: PixelReport
    timings: dict[str, float]
    wall_seconds: float


def select_frames(capture: Capture, spec: str | None) -> list[int]:
    """Positions in the capture's frames for an ``A:B`` (inclusive) selection, or all."""
    frames = capture.probe.frames
    if not spec:
        return list(range(len(frames)))
    try:
        a, b = (int(x) if x else None for x in spec.split(":"))
    except ValueError:
        raise CaptureError(f"--frames must be A:B (inclusive frame numbers), got {spec!r}") from None
    a = frames[0] if a is None else a
    b = frames[-1] if b is None else b
    idx = [i for i, f in enumerate(frames) if a <= f <= b]
    if not idx:
        raise CaptureError(f"--frames {spec}: no frames of {capture.path} ({frames[0]}..{frames[-1]}) in that range")
    return idx


def plan_chunks(indices: Sequence[int], workers: int, min_chunk: int = 8) -> list[list[int]]:
    """Contiguous chunks, about four per worker, at least ``min_chunk`` frames each."""
    n = len(indices)
    count = max(1, min(n // max(1, min_chunk), 4 * max(1, workers))) if workers > 1 else 1
    return [list(c) for c in np.array_split(np.asarray(indices), count) if len(c)]


def _check_inputs(capture: Capture, indices: Sequence[int], settings: TemporalSettings) -> None:
    """FrameError naming the missing frames of the filter windows (one scandir per folder)."""
    check_frames_exist(capture, sorted(_needed(indices, settings, len(capture.probe.frames))))
    canonical_name(capture.color_space)


def _needed(indices: Sequence[int], settings: TemporalSettings, n: int) -> set[int]:
    h = 0 if settings.filter_kind == "none" else settings.filter_width // 2
    return {j for i in indices for j in range(max(0, i - h), min(n, i + h + 1))}


def output_inputs(capture: Capture) -> list[Path]:
    """The folders OUT must neither hold nor lie in: the capture's, and those of its frames."""
    return [capture.path.parent, *sorted({Path(p).parent for p in capture.probe.images})]


def plan_outputs(capture: Capture, frames: str | None, settings: TemporalSettings, tolerance: float | None,
                 sh_order_given: bool = True) -> TemporalPlan:
    """Check the inputs and decide the outputs; with ``tolerance``, analyse the capture first
    (static dome or held segments, world-aligned, each the box mean of its frames; the lowest
    SH order meeting it unless one was given)."""
    indices = select_frames(capture, frames)
    _check_inputs(capture, indices, settings)
    decisions: dict = {}
    all_indices = indices
    windows: dict[int, dict[int, float]] = {}
    if tolerance is not None:
        from ..analyze import analyze_capture

        analysis = analyze_capture(capture, tolerance, frames=indices)
        decisions["analysis"] = analysis.as_dict()
        if not sh_order_given:
            settings = replace(settings, sh_order=analysis.sh_order)
        if len(analysis.held_segments) < len(indices):
            pos = {capture.probe.frames[i]: i for i in indices}
            indices = []
            for first, last in analysis.held_segments:
                members = [i for i in all_indices if first <= capture.probe.frames[i] <= last]
                indices.append(pos[first])
                windows[pos[first]] = {i: 1.0 / len(members) for i in members}
            settings = replace(settings, texture_frame="world")
        log.info("analysis at tolerance %g: %s dome, %d held segments, SH order %d", tolerance, analysis.dome,
                 len(analysis.held_segments), analysis.sh_order)
    return TemporalPlan(indices, all_indices, windows, settings, decisions)


def _check_scaling(scheduler: Any, workers: int, chunk_frames: int | None, fps_out: float | None) -> None:
    if chunk_frames is not None and (isinstance(chunk_frames, bool) or int(chunk_frames) != chunk_frames
                                     or int(chunk_frames) < 1):
        raise SettingsError(f"--chunk-frames must be a whole number >= 1, got {chunk_frames!r}")
    if fps_out is not None and not (math.isfinite(float(fps_out)) and float(fps_out) > 0):
        raise SettingsError(f"--fps-out must be a frame rate > 0, got {fps_out!r}")
    if scheduler is not None and isinstance(scheduler, str):
        normalise_address(scheduler)   # fail fast on a malformed address
    if scheduler is not None and workers > 1:
        log.warning("--workers %d is ignored with --scheduler: the cluster's workers run the chunks", workers)


def _extra_params(executor, chunk_frames: int | None, fps_out: float | None, sources: int | str | None = None,
                  start_frame: float | None = None, scaled: bool = True) -> dict:
    """The provenance's run parameters beyond the settings: the scaling options (when
    ``scaled``), the sources and the start frame (when given); none by default, so a plain
    run's layer is byte-identical to before these options existed."""
    extra: dict[str, Any] = {}
    if sources is not None:
        extra["sources"] = sources
    if start_frame is not None:
        extra["start_frame"] = float(start_frame)
    if not scaled:
        return extra
    extra = {"executor": executor.kind, **extra}
    if chunk_frames is not None:
        extra["chunk_frames"] = chunk_frames
    if fps_out is not None:
        extra["fps_out"] = float(fps_out)
    return extra


def run_temporal(capture: Capture, out_dir: str | Path, settings: TemporalSettings = TemporalSettings(), *,
                 frames: str | None = None, workers: int = 1, command: str = "usdibl temporal",
                 show_progress: bool = False, tolerance: float | None = None,
                 sh_order_given: bool = True, scheduler: Any = None, chunk_frames: int | None = None,
                 fps_out: float | None = None, frame_transform: FrameTransform | None = None,
                 sources: int | str | None = None, start_frame: float | None = None) -> TemporalResult:
    """Run the temporal stage and write ``OUT/temporal.usda`` and ``OUT/textures/``.

    With ``tolerance`` the capture is analysed first (:mod:`usdibl.analyze`): a sequence that
    does not change beyond it gets a static dome (one texture), or held segments (a texture and
    SH sample at each segment's first frame, which USD holds until the next); held textures are
    world-aligned so no interpolated rotation can disagree with them. Unless ``sh_order_given``,
    the SH order is the lowest that meets the tolerance, and unless ``sources`` is given, the
    compact sources extracted are those the analysis reports (exactly what ``analyze`` says).
    The decision and its measured errors go into the layer's provenance.

    Parameters
    ----------
    workers : int
        Local processes (at most the CPUs and the chunks of work; ignored with a scheduler).
    scheduler : str or distributed.Client, optional
        ``tcp://HOST:PORT`` of a running Dask scheduler (or a connected client); None: local.
    chunk_frames : int, optional
        Frames per clip layer (value clips stitched into ``temporal.usda``); None: one layer.
    fps_out : float, optional
        Write the layer at this many time codes per second: the sample of capture frame f at
        time code ``f * fps_out / fps`` (seconds kept; docs/scaling.md).
    frame_transform : callable, optional
        Applied to each output's filtered panorama before its SH and texture (see
        :func:`usdibl.temporal.pipeline.process_chunk`).
    sources : int or "auto", optional
        Compact sources extracted per frame and written as lights
        (:func:`usdibl.temporal.sources.sources_transform`), unless ``frame_transform`` is given.
    start_frame : float, optional
        The shot frame the capture's first frame lands on (``--start-frame``).

    Returns
    -------
    TemporalResult
        With ``chunk_frames``, ``results`` is empty (the per-frame results are in each chunk's
        ``done.json``); frames, pixel report and timings are set.

    Raises
    ------
    OutputError
        Before any work: OUT is unusable (see :func:`usdibl.io.staging.check_output`) or locked,
        or ``frames`` would replace an output holding other frames.
    """
    _check_scaling(scheduler, workers, chunk_frames, fps_out)
    scaled = scheduler is not None or chunk_frames is not None or fps_out is not None
    t_start = time.perf_counter()
    claims = CLIP_CLAIMS if chunk_frames is not None else SINGLE_CLAIMS
    with staged_output(out_dir, stage="temporal", root=LAYER_NAME, claims=claims,
                       inputs=output_inputs(capture)) as staging:
        select_frames(capture, frames)                # the selection's own errors first,
        _check_frames_update(Path(out_dir), frames)   # then the output's, before any analysis or work
        plan = plan_outputs(capture, frames, settings, tolerance, sh_order_given)
        if sources is None and tolerance is not None:
            sources = plan.decisions.get("analysis", {}).get("lights") or None
        transform = frame_transform or sources_transform(sources, plan.settings.working_space)
        executor = make_executor(scheduler, workers)
        try:
            if scaled:
                log.info("temporal: %d outputs on %s", len(plan.indices), executor.description)
            extra = _extra_params(executor, chunk_frames, fps_out, sources, start_frame, scaled)
            start = None if start_frame is None else (float(capture.probe.frames[0]), float(start_frame))
            options = _LayerOptions(frames, command, show_progress, fps_out,
                                    workers if not scaled else executor.slots, extra, transform, start)
            results, summary = _run_mode(capture, staging, plan, executor, options, chunk_frames, start_frame)
        finally:
            executor.close()
    out = staging.out
    wall = time.perf_counter() - t_start
    log.info("temporal: %d frames in %.2f s -> %s", len(summary.frames), wall, out / LAYER_NAME)
    return TemporalResult(out / LAYER_NAME, summary.frames, tuple(results), summary.report, summary.timings, wall)


def _run_mode(capture: Capture, staging: Staging, plan: TemporalPlan, executor, options: "_LayerOptions",
              chunk_frames: int | None, start_frame: float | None) -> tuple[list[FrameResult], Summary]:
    """One time-sampled layer, or value clips of ``chunk_frames`` frames: (results, summary)."""
    if chunk_frames is None:
        results = _run_single_layer(capture, staging, plan, executor, options)
        return results, Summary.of(results)
    _check_plan_memory(plan, len(capture.probe.frames), executor, 1)
    return [], run_clips(capture, staging, plan, executor, options.frames, options.command, options.show_progress,
                         int(chunk_frames), options.fps_out, options.extra, start_frame=start_frame,
                         frame_transform=options.frame_transform)


def _check_frames_update(out: Path, frames: str | None) -> None:
    """Refuse ``frames`` (``A:B``) into an output holding other frames: the staged install
    replaces the whole output, so the frames outside A:B would be deleted."""
    if frames is None:
        return
    held = existing_frames(out / LAYER_NAME)
    if held is not None and held != frames:
        raise OutputError(f"{out}: holds a temporal output of frames {held}; --frames {frames} would replace it "
                          f"with those frames only (the others deleted). Write the range to a new folder, or "
                          f"rerun the whole range into this one")


@dataclass(frozen=True)
class _LayerOptions:
    """What the single-layer mode needs besides the plan."""

    frames: str | None
    command: str
    show_progress: bool
    fps_out: float | None
    workers: int
    extra: dict
    frame_transform: FrameTransform | None
    start: tuple[float, float] | None      # (capture frame, shot frame) of --start-frame


def _check_plan_memory(plan: TemporalPlan, n_frames: int, executor, processes: int) -> None:
    """Refuse before any allocation a plan whose panoramas would not fit this machine."""
    s = plan.settings
    window = 1 if s.filter_kind == "none" else min(s.filter_width, n_frames)
    check_memory(s, window, processes if executor.kind == "local" else 1)


def _chunk_results(capture: Capture, staging: Staging, plan: TemporalPlan, executor, textures: Path,
                   show_progress: bool, frame_transform: FrameTransform | None = None) -> list[FrameResult]:
    """The outputs' frame results, made on the executor (textures written into ``textures``)."""
    chunks = plan_chunks(plan.indices, executor.slots) if executor.slots > 1 else [list(plan.indices)]
    processes = executor.processes(len(chunks))
    _check_plan_memory(plan, len(capture.probe.frames), executor, processes)
    bar = progress_bar(len(plan.indices), show_progress)
    try:
        if executor.kind == "local" and processes <= 1:
            return pipeline.process_chunk(capture, plan.settings, plan.indices, textures, progress=bar.update,
                                          windows=plan.windows or None, frame_transform=frame_transform)
        settings = local_threads(plan.settings, processes) if executor.kind == "local" else plan.settings
        cap = executor.put(capture)
        args = [(cap, settings, c, str(textures), {i: plan.windows[i] for i in c if i in plan.windows} or None,
                 executor.threads_by_host, frame_transform) for c in chunks]
        parts = executor.map(_temporal_chunk_task, args, lambda i: bar.update(len(chunks[i])), name="temporal")
        return [r for part in parts for r in part]
    finally:
        bar.close()


def _temporal_chunk_task(capture: Capture, settings: TemporalSettings, indices: list[int], textures_dir: str,
                         windows: dict | None, threads_by_host,
                         frame_transform: FrameTransform | None = None) -> list[FrameResult]:
    """One chunk into one textures folder (the single-layer mode); runs on a worker."""
    return pipeline.process_chunk(capture, native_threads(settings, threads_by_host), indices, textures_dir,
                                  None, None, windows, frame_transform=frame_transform)


def _run_single_layer(capture: Capture, staging: Staging, plan: TemporalPlan, executor,
                      options: _LayerOptions) -> list[FrameResult]:
    """Chunks on the executor into the staging folder, then one time-sampled layer."""
    settings = plan.settings
    textures = staging.path / "textures"
    textures.mkdir()
    results = sorted(_chunk_results(capture, staging, plan, executor, textures, options.show_progress,
                                    options.frame_transform), key=lambda r: r.frame)
    report = sum((r.report for r in results), PixelReport())
    rotations = frame_rotations(capture)
    layer_path = staging.path / LAYER_NAME
    fps = capture.fps

    def tc(f: int) -> float:
        return time_code(f, fps, options.fps_out, options.start)

    held_rotations = [rotations[i] for i in plan.indices] if settings.texture_frame == "probe" else None
    layer = TemporalLayer(
        frames=[tc(r.frame) for r in results], fps=options.fps_out or fps,
        start=tc(capture.probe.frames[plan.all_indices[0]]), end=tc(capture.probe.frames[plan.all_indices[-1]]),
        textures=[relative_asset_path(textures / r.texture, layer_path) for r in results],
        sh=[r.sh for r in results], sh_order=settings.sh_order, rotations=held_rotations,
        up_axis=capture.up_axis, meters_per_unit=capture.meters_per_unit, filter_kind=settings.filter_kind,
        filter_width=settings.filter_width if settings.filter_kind != "none" else 1,
        source_projection=capture.probe.projection, source_pattern=capture.probe.pattern,
        source_colour_space=canonical_name(capture.color_space), working_colour_space=settings.working_space,
        repaired_pixels=report.total, dome_schema=settings.dome_schema, texture_format=settings.texture_format,
        sources=layer_sources(results, [tc(r.frame) for r in results], held_rotations, settings.working_space),
        capture_prims=capture_prims(capture, [capture.probe.frames[i] for i in plan.all_indices], tc,
                                    staging.out / LAYER_NAME))
    plan_t = replace(plan, decisions={**plan.decisions, **time_decisions(capture, options.fps_out, options.start)})
    prov = Provenance(**provenance_fields(capture, plan_t, options.frames, options.workers, options.command,
                                          Summary.of(results), options.extra, file_digest(capture.path)))
    write_temporal_layer(layer_path, layer, prov)
    from ..preview import PREVIEW_NAME, write_temporal_preview   # OUT/preview.png: first, middle, last dome

    write_temporal_preview(staging.path / PREVIEW_NAME, [textures / r.texture for r in results], settings.working_space)
    return results
