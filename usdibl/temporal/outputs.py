"""What the temporal runners share: the per-run summary, the provenance, time codes, threads.

Used by the single-layer runner (:mod:`usdibl.temporal.run`) and the value-clip runner
(:mod:`usdibl.temporal.clip_run`); imports neither.
"""
from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass, replace
from typing import Any, Mapping, Sequence

import numpy as np

from ..capture.frames import PixelReport
from ..capture.manifest import Capture
from .pipeline import STAGES, FrameResult, TemporalSettings

__all__ = ["LAYER_NAME", "TemporalPlan", "Summary", "time_code", "time_decisions", "provenance_fields", "progress_bar",
           "native_threads", "local_threads", "result_json", "result_from_json", "fps_note"]

LAYER_NAME = "temporal.usda"


@dataclass(frozen=True)
class TemporalPlan:
    """What a run will produce: output positions, the selected frames, replaced filter windows
    (held segments), the settings after analysis, and the decisions for the provenance."""

    indices: list[int]
    all_indices: list[int]
    windows: dict[int, dict[int, float]]
    settings: TemporalSettings
    decisions: dict


@dataclass(frozen=True)
class Summary:
    """What the driver keeps of a run of frames: O(1) objects, plus 32 characters a frame."""

    frames: tuple[int, ...]
    digests: str                    # the frames' source digests, concatenated in frame order
    report: PixelReport
    valid_min: float
    timings: dict[str, float]
    first: FrameResult              # the first output (its texture name and SH)

    @classmethod
    def of(cls, results: Sequence[FrameResult]) -> "Summary":
        rs = sorted(results, key=lambda r: r.frame)
        return cls(tuple(r.frame for r in rs), "".join(r.digest for r in rs),
                   sum((r.report for r in rs), PixelReport()), min(r.valid_fraction for r in rs),
                   {k: float(sum(r.timings.get(k, 0.0) for r in rs)) for k in STAGES}, rs[0])

    @classmethod
    def join(cls, parts: Sequence["Summary"]) -> "Summary":
        """Summaries of consecutive runs of frames, in frame order."""
        return cls(tuple(f for p in parts for f in p.frames), "".join(p.digests for p in parts),
                   sum((p.report for p in parts), PixelReport()), min(p.valid_min for p in parts),
                   {k: float(sum(p.timings.get(k, 0.0) for p in parts)) for k in STAGES}, parts[0].first)


def time_code(frame: float, fps: float, fps_out: float | None, start: tuple[float, float] | None = None) -> float:
    """Time code of a capture frame in a layer written at ``fps_out`` (the capture's when None).

    ``frame * fps_out / fps``: seconds are kept (time code / timeCodesPerSecond), which is what
    USD itself does to a sublayer of another rate. Multiplying first keeps integer results exact.
    With ``start = (first, shot_frame)`` (``--start-frame``) the capture frame ``first`` lands
    on shot frame ``shot_frame``: ``shot_frame + (frame - first) * fps_out / fps``.
    """
    if start is not None:
        first, shot = float(start[0]), float(start[1])
        return shot + time_code(float(frame) - first, fps, fps_out)
    return float(frame) if fps_out is None else float(frame) * float(fps_out) / float(fps)


def fps_note(capture: Capture) -> str:
    """How the capture's frame rate was decided, for the run's summary line: empty when the
    manifest gives ``fps``, else a note that the default was assumed (never silent)."""
    import json

    try:
        given = "fps" in json.loads(capture.path.read_text(encoding="utf-8-sig"))
    except (OSError, ValueError):
        given = True   # the manifest parser read it a moment ago: nothing to add
    return "" if given else f"{capture.fps:g} fps ASSUMED (the manifest gives no fps; write it as \"fps\")"


def time_decisions(capture: Capture, fps_out: float | None, start: tuple[float, float] | None = None) -> dict:
    """The provenance's account of the output frame rate and alignment (empty at the capture's
    rate with no ``--start-frame``)."""
    if start is not None:
        rate = 1.0 if fps_out is None else float(fps_out) / float(capture.fps)
        return {"time_codes": {"capture_fps": float(capture.fps), "fps_out": float(fps_out or capture.fps),
                               "start": {"capture_frame": float(start[0]), "shot_frame": float(start[1])},
                               "rule": f"time code = {start[1]:g} + (frame - {start[0]:g}) * {rate:g}"}}
    if fps_out is None:
        return {}
    return {"time_codes": {"capture_fps": float(capture.fps), "fps_out": float(fps_out),
                           "rule": f"time code = frame * {float(fps_out):g} / {float(capture.fps):g}; at shot time "
                                   f"code t the capture frame held is the last f with f * {float(fps_out):g} / "
                                   f"{float(capture.fps):g} <= t"}}


def provenance_fields(capture: Capture, plan: TemporalPlan, frames: str | None, workers: int, command: str,
                      summary: Summary, extra: Mapping[str, Any], manifest_digest: str) -> dict:
    """The layer's provenance as ``usdibl.usd.stage.Provenance`` keyword arguments: settings,
    selection, workers (plus the scaling options in ``extra``); ``manifest_digest`` is the
    manifest file's digest (``usdibl.usd.stage.file_digest``, taken by the runner)."""
    report = summary.report
    frames_digest = hashlib.blake2b(summary.digests.encode(), digest_size=16).hexdigest()
    digested = plan.settings.digest != "none"
    return dict(
        command=command,
        parameters={**plan.settings.as_dict(), "frames": frames or "all", "workers": workers, **extra},
        inputs={"manifest": f"{capture.path.name} {manifest_digest}",
                "frames": f"{len(summary.frames)} frames blake2b:{frames_digest}" if digested
                else f"{len(summary.frames)} frames, not digested (--digest none)"},
        decisions={**plan.decisions, "pixel_policy": {**report.as_dict(), "policy": plan.settings.pixel_policy},
                   "measured_fraction_min": summary.valid_min})


def progress_bar(total: int, show: bool):
    """The frames' progress when ``show`` (usdibl.progress: a bar on a terminal, a line per step
    in a log, nothing with -q): an object with ``update(n)`` and ``close()``."""
    from ..progress import open_progress

    return open_progress(total, "temporal", unit="frame", enabled=show)


def native_threads(settings: TemporalSettings, threads_by_host: Mapping[str, int] | None) -> TemporalSettings:
    """On a Dask worker: native threads = the host's cores shared among the host's worker threads."""
    if settings.threads or threads_by_host is None:
        return settings
    from ..executor import threads_here

    return replace(settings, threads=threads_here(threads_by_host))


def local_threads(settings: TemporalSettings, processes: int) -> TemporalSettings:
    """With several local processes: this machine's cores shared among them (unless set)."""
    if processes <= 1:
        return settings
    return replace(settings, threads=settings.threads or max(1, (os.cpu_count() or 1) // processes))


def result_json(r: FrameResult) -> dict:
    """A frame result as the chunk marker stores it."""
    d = {"frame": r.frame, "texture": r.texture, "sh": np.asarray(r.sh, dtype=np.float64).tolist(),
         "report": r.report.as_dict(), "digest": r.digest, "valid_fraction": r.valid_fraction, "peak": r.peak}
    sources = getattr(r, "extra", None) or ()
    if sources:   # only with --sources (extra: the Sources found): other markers keep their bytes
        d["sources"] = [s.as_dict() for s in sources]
    return d


def result_from_json(d: Mapping) -> FrameResult:
    """:func:`result_json` read back."""
    result = FrameResult(int(d["frame"]), str(d["texture"]), np.asarray(d["sh"], dtype=np.float64),
                         PixelReport(**{k: int(v) for k, v in d["report"].items()}), str(d["digest"]),
                         float(d["valid_fraction"]), float(d["peak"]), {})
    if d.get("sources") and hasattr(result, "extra"):
        from .sources import Source

        result = replace(result, extra=tuple(Source.from_dict(s) for s in d["sources"]))
    return result
