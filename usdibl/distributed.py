"""Scaling out (compatibility names): the executor, the Dask focal tasks, time codes.

What used to live here has moved to the module that owns each part:

* :mod:`usdibl.executor`: local processes and Dask (``connect``, ``scheduler_client``,
  ``SchedulerError``, ``CONNECT_TIMEOUT_S``);
* :mod:`usdibl.spatial.focal_tasks`: the focal volume as a reduction of tasks
  (``distributed_focal_partial``, ``distributed_focal_volume``);
* :mod:`usdibl.temporal.run`: the one temporal runner, whose ``scheduler``, ``chunk_frames``
  and ``fps_out`` options were ``run_temporal_scaled`` (:mod:`usdibl.temporal.clip_run` for the
  value clips, :func:`usdibl.temporal.outputs.time_code` for the time codes).

What crosses the wire, and why results do not depend on the cluster: see docs/scaling.md and
those modules' docstrings.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from .capture.manifest import Capture
from .executor import CONNECT_TIMEOUT_S, RETRIES, SchedulerError, connect, scheduler_client
from .spatial.focal_tasks import distributed_focal_partial, distributed_focal_volume
from .temporal.outputs import time_code
from .temporal.pipeline import TemporalSettings

__all__ = ["SchedulerError", "CONNECT_TIMEOUT_S", "RETRIES", "connect", "scheduler_client", "run_temporal_scaled",
           "distributed_focal_partial", "distributed_focal_volume", "time_code"]


def run_temporal_scaled(capture: Capture, out_dir: str | Path, settings: TemporalSettings, **kwargs: Any):
    """:func:`usdibl.temporal.run.run_temporal` (which takes ``scheduler``, ``chunk_frames`` and
    ``fps_out`` itself); kept for callers of the old name."""
    from .temporal.run import run_temporal

    return run_temporal(capture, out_dir, settings, **kwargs)
