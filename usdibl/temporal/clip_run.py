"""The value-clip mode of the temporal stage: one clip layer per chunk of frames, stitched.

Chunk folders are made in the run's staging folder (:mod:`usdibl.io.staging`); a chunk whose
folder is complete in the previous output, or in the staging folder of a run that died, with
the same key (every input, setting and tap that determines it) is linked, not redone. Then one
serial ``StitchClips`` writes the root, topology and manifest layers into the staging folder
and everything is installed at once, so OUT shows either the previous output or the new one,
never chunks of one with the layer of the other.

The driver keeps a summary per chunk, not per-frame results (they stay in each chunk's
``done.json``), so its memory hardly grows with the sequence. With ``--sources`` it keeps, in
addition, each frame's compact sources (a few numbers per source; also in ``done.json``, so a
reused chunk gives them back): once every chunk is done they are tracked over the whole shot
(:func:`usdibl.temporal.sources.source_tracks`, one prim per light across all chunks) and the
lights are authored in the root layer, time-sampled and held like the dome; the clips carry the
remainder's textures and SH.
"""
from __future__ import annotations

import hashlib
import json
import logging
import shutil
import uuid
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from ..capture.manifest import Capture
from ..io import chunks as chunk_dirs
from ..io.staging import Staging
from ..io.tx import make_tx_textures
import usdibl.temporal.pipeline as pipeline  # the module (tests patch process_chunk); not the package
from .filter import window_weights
from .outputs import (LAYER_NAME, Summary, TemporalPlan, local_threads, native_threads, progress_bar,
                      provenance_fields, result_from_json, result_json, time_code, time_decisions)
from .pipeline import TemporalSettings, frame_rotations
from .sources import source_tracks

__all__ = ["CLIP_CLAIMS", "run_clips"]

log = logging.getLogger(__name__)

#: What a value-clip run writes into OUT besides the root layer.
CLIP_CLAIMS = ("temporal.topology.usda", "temporal.manifest.usda", chunk_dirs.CHUNKS_DIR)


@dataclass(frozen=True)
class _ClipJob:
    name: str
    indices: tuple[int, ...]
    overlap: int | None                       # the next chunk's first output: SH / orient sample only
    windows: dict[int, dict[int, float]] | None
    key: str


@dataclass(frozen=True)
class _ClipLayout:
    out_dir: str                              # the staging folder the chunks are made in
    reuse_from: tuple[str, ...]               # earlier folders whose complete chunks are linked
    fps: float                                # capture fps
    fps_out: float | None
    rotations: bool                           # author xformOp:orient
    up_axis: str
    meters_per_unit: float
    command: str
    start: tuple[float, float] | None = None  # (capture frame, shot frame) of --start-frame
    frame_transform: Any = None               # per-frame hook (--sources), picklable


@dataclass(frozen=True)
class _ChunkOutcome:
    name: str
    summary: Summary
    reused: bool
    sources: tuple = ()                       # per own frame, in frame order: its Sources (--sources only)


def _frame_sources(results: Sequence, wanted: bool) -> tuple:
    """Each result's sources (``FrameResult.extra``) in frame order; () unless ``wanted``."""
    if not wanted:
        return ()
    return tuple(tuple(getattr(r, "extra", None) or ()) for r in sorted(results, key=lambda r: r.frame))


def _taps(plan: TemporalPlan, n: int, index: int) -> Mapping[int, float]:
    s = plan.settings
    return plan.windows.get(index) or window_weights(s.filter_kind, s.filter_width, index, n)


def _reuse(job: _ClipJob, layout: _ClipLayout, final: Path) -> _ChunkOutcome | None:
    """Link a complete folder of this chunk from an earlier output (None: there is none)."""
    for folder in layout.reuse_from:
        candidate = Path(folder) / chunk_dirs.CHUNKS_DIR / job.name
        marker = chunk_dirs.read_chunk_marker(candidate, job.key)
        if marker is not None:
            chunk_dirs.link_chunk_dir(candidate, final)
            results = [result_from_json(d) for d in marker["results"]]
            return _ChunkOutcome(job.name, Summary.of(results), True,
                                 _frame_sources(results, layout.frame_transform is not None))
    return None


def _clip_chunk_task(capture: Capture, settings: TemporalSettings, job: _ClipJob, layout: _ClipLayout,
                     threads_by_host: Mapping[str, int] | None) -> _ChunkOutcome:
    """Make (or link) one chunk folder: textures, clip layer, completion marker; runs on a worker."""
    from ..usd import clips
    from ..usd.stage import Provenance

    chunks = Path(layout.out_dir) / chunk_dirs.CHUNKS_DIR
    final = chunks / job.name
    chunks.mkdir(parents=True, exist_ok=True)
    reused = _reuse(job, layout, final)
    if reused is not None:
        return reused
    partial = chunks / f".{job.name}.partial-{uuid.uuid4().hex[:12]}"
    textures = partial / "textures"
    textures.mkdir(parents=True)
    try:
        outputs = list(job.indices) + ([job.overlap] if job.overlap is not None else [])
        hook = {"frame_transform": layout.frame_transform} if layout.frame_transform is not None else {}
        produced = pipeline.process_chunk(capture, native_threads(settings, threads_by_host), outputs, textures,
                                          None, None, job.windows, **hook)
        results = produced[:len(job.indices)]
        if job.overlap is not None:   # only its SH and orient are needed: the next chunk owns the texture
            (textures / produced[-1].texture).unlink(missing_ok=True)
        tc = [time_code(capture.probe.frames[i], layout.fps, layout.fps_out, layout.start) for i in outputs]
        rots = frame_rotations(capture)
        samples = clips.ClipSamples(
            texture_times=tc[:len(results)],
            textures=make_tx_textures([f"./textures/{r.texture}" for r in results], partial, settings.texture_format),
            sh_times=tc, sh=[r.sh for r in produced],
            rotations=[rots[i] for i in outputs] if layout.rotations else None,
            fps=layout.fps_out or layout.fps, up_axis=layout.up_axis, meters_per_unit=layout.meters_per_unit)
        prov = Provenance(command=layout.command, parameters={"chunk": job.name, "key": job.key,
                                                              "frames": f"{results[0].frame}..{results[-1].frame}"})
        clips.write_clip_layer(partial / clips.CLIP_NAME, samples, prov)
        chunk_dirs.write_chunk_marker(partial, job.key, {"results": [result_json(r) for r in results]})
        chunk_dirs.install_chunk_dir(partial, final)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    return _ChunkOutcome(job.name, Summary.of(results), False,
                         _frame_sources(results, layout.frame_transform is not None))


def _chunk_key(base: Mapping[str, Any], capture: Capture, plan: TemporalPlan, indices: Sequence[int],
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


def _jobs(capture: Capture, plan: TemporalPlan, chunk_frames: int, fps_out: float | None,
          rotations: bool, keyed: Mapping[str, Any] | None = None) -> list[_ClipJob]:
    """The chunks of ``chunk_frames`` outputs, each with its overlap sample and key."""
    from .. import __version__
    from ..usd.stage import file_digest

    settings = plan.settings
    groups = [plan.indices[i:i + chunk_frames] for i in range(0, len(plan.indices), chunk_frames)]
    base = {"usdibl": __version__, "manifest": file_digest(capture.path),
            "settings": {k: v for k, v in settings.as_dict().items() if k != "threads"},
            "fps": capture.fps, "fps_out": fps_out, "rotations": rotations, "up_axis": capture.up_axis,
            "meters_per_unit": capture.meters_per_unit, **(keyed or {})}
    jobs = []
    for k, g in enumerate(groups):
        overlap = groups[k + 1][0] if k + 1 < len(groups) else None
        outputs = list(g) + ([overlap] if overlap is not None else [])
        win = {i: plan.windows[i] for i in outputs if i in plan.windows} or None
        name = chunk_dirs.chunk_dir_name(capture.probe.frames[g[0]], capture.probe.frames[g[-1]])
        jobs.append(_ClipJob(name, tuple(g), overlap, win, _chunk_key(base, capture, plan, g, overlap)))
    return jobs


def _make_chunks(capture: Capture, staging: Staging, plan: TemporalPlan, executor, jobs: Sequence[_ClipJob],
                 layout: _ClipLayout, show_progress: bool) -> list[_ChunkOutcome]:
    settings = plan.settings
    if executor.kind == "local":
        settings = local_threads(settings, executor.processes(len(jobs)))
    bar = progress_bar(len(plan.indices), show_progress)
    try:
        cap = executor.put(capture)
        args = [(cap, settings, job, layout, executor.threads_by_host) for job in jobs]
        outcomes = executor.map(_clip_chunk_task, args, lambda i: bar.update(len(jobs[i].indices)), name="clip")
    finally:
        bar.close()
    # leftovers of tasks whose worker died mid-chunk (rerun elsewhere) do not ship
    chunk_dirs.remove_stale_chunks(staging.path / chunk_dirs.CHUNKS_DIR, [j.name for j in jobs])
    reused = [o.name for o in outcomes if o.reused]
    log.info("clips: %d chunks, %d made, %d complete from an earlier run", len(jobs), len(jobs) - len(reused),
             len(reused))
    return outcomes


def _transform_key(transform: Any) -> str:
    """What identifies a frame hook in a chunk key: its function and (partial) keywords."""
    func = getattr(transform, "func", transform)
    keywords = getattr(transform, "keywords", {}) or {}
    return f"{getattr(func, '__module__', '')}.{getattr(func, '__qualname__', repr(func))}" \
           f"{sorted((k, repr(v)) for k, v in keywords.items())}"


def _clip_sources(capture: Capture, plan: TemporalPlan, outcomes: Sequence[_ChunkOutcome], fps_out: float | None,
                  start: tuple[float, float] | None) -> list:
    """The compact sources of every output frame, tracked over all chunks (one per light)."""
    per_frame = [f for o in outcomes for f in o.sources]
    if not any(per_frame):
        return []
    times = [time_code(capture.probe.frames[i], capture.fps, fps_out, start) for i in plan.indices]
    rots = frame_rotations(capture)
    world = [rots[i] for i in plan.indices] if plan.settings.texture_frame == "probe" else None
    return source_tracks(per_frame, times, world, plan.settings.working_space)


def run_clips(capture: Capture, staging: Staging, plan: TemporalPlan, executor, frames: str | None, command: str,
              show_progress: bool, chunk_frames: int, fps_out: float | None, extra: Mapping[str, Any], *,
              start_frame: float | None = None, frame_transform: Any = None) -> Summary:
    """Chunk folders (linked when complete in an earlier output, made otherwise), one serial
    StitchClips, then the install of the whole output (root layer last).

    ``start_frame``: the shot frame the capture's first frame lands on (``--start-frame``);
    ``frame_transform``: the per-frame hook of :func:`usdibl.temporal.pipeline.process_chunk`
    (``--sources``: the sources it returns are tracked over all chunks and written as lights
    in the root layer; see the module notes)."""
    from ..capture.colour import canonical_name
    from ..usd import clips
    from ..usd.lux import DomeLightSpec
    from ..usd.camera import capture_prims
    from ..usd.stage import Provenance, file_digest

    settings = plan.settings
    fps = capture.fps
    rots = frame_rotations(capture)
    rotations = settings.texture_frame == "probe" and any(
        not np.allclose(rots[i], np.eye(3), atol=1e-12) for i in plan.indices)
    start = None if start_frame is None else (float(capture.probe.frames[0]), float(start_frame))
    keyed = {**({"start": list(start)} if start else {}),
             **({"transform": _transform_key(frame_transform)} if frame_transform is not None else {})}
    jobs = _jobs(capture, plan, chunk_frames, fps_out, rotations, keyed or None)
    layout = _ClipLayout(str(staging.path), tuple(str(p) for p in [staging.out, *staging.previous]), float(fps),
                         None if fps_out is None else float(fps_out), rotations, capture.up_axis,
                         capture.meters_per_unit, command, start, frame_transform)
    outcomes = _make_chunks(capture, staging, plan, executor, jobs, layout, show_progress)
    summary = Summary.join([o.summary for o in outcomes])
    first = summary.first
    t0 = time_code(first.frame, fps, fps_out, start)
    dome = DomeLightSpec(
        textures={t0: make_tx_textures([f"./{chunk_dirs.CHUNKS_DIR}/{jobs[0].name}/textures/{first.texture}"],
                                       staging.path, settings.texture_format, write=False)[0]},
        sh_order=settings.sh_order, sh={t0: first.sh}, rotations={t0: rots[plan.indices[0]]} if rotations else None,
        filter_kind=settings.filter_kind,
        filter_width=settings.filter_width if settings.filter_kind != "none" else 1,
        source_projection=capture.probe.projection, source_pattern=capture.probe.pattern,
        source_colour_space=canonical_name(capture.color_space), working_colour_space=settings.working_space,
        repaired_pixels=summary.report.total)
    plan_t = replace(plan, decisions={**plan.decisions, **time_decisions(capture, fps_out, start),
                                      "clips": {"chunks": len(jobs), "chunk_frames": chunk_frames}})
    prov = Provenance(**provenance_fields(capture, plan_t, frames, executor.slots, command, summary, extra,
                                          file_digest(capture.path)))
    clip_paths = [staging.path / chunk_dirs.CHUNKS_DIR / j.name / clips.CLIP_NAME for j in jobs]
    clips.stitch_clip_layers(
        staging.path / LAYER_NAME, clip_paths, dome,
        fps=fps_out or fps, start=time_code(capture.probe.frames[plan.all_indices[0]], fps, fps_out, start),
        end=time_code(capture.probe.frames[plan.all_indices[-1]], fps, fps_out, start), provenance=prov,
        up_axis=capture.up_axis, meters_per_unit=capture.meters_per_unit, dome_schema=settings.dome_schema,
        sources=_clip_sources(capture, plan, outcomes, fps_out, start) if frame_transform is not None else (),
        capture_prims=capture_prims(capture, [capture.probe.frames[i] for i in plan.all_indices],
                                    lambda f: time_code(f, fps, fps_out, start), staging.out / LAYER_NAME))
    out = staging.install()
    clips.reload_layers([out / LAYER_NAME, *(out / name for name in CLIP_CLAIMS[:2]),
                         *(out / chunk_dirs.CHUNKS_DIR / j.name / clips.CLIP_NAME for j in jobs)])
    return summary
