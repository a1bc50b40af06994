"""Progress of long work, reported through a callback so the algorithms know nothing of bars.

A stage takes a ``progress`` callable (``step(n=1)``: ``n`` more units done) and calls it; the
runner that owns the terminal makes one with :func:`progress` and passes it down::

    with progress(len(frames), "temporal", unit="frame") as step:
        for f in frames:
            ...
            step(1)

Where the report goes (decided once per process by :func:`configure`, which the CLI calls with
``-q``; otherwise by what stderr is):

* stderr a terminal: a tqdm bar on stderr, removed when the work ends;
* stderr not a terminal (a farm log, CI, a pipe): one line per step on stderr,
  ``usdibl NAME: 3/10 frame (30%) 1.2 s``, at most :data:`LINE_STEPS` lines per task (every
  step when there are fewer), so a log of a million frames stays readable;
* quiet (``-q``), or ``enabled=False``: nothing; the callback still counts.

Nothing here writes to stdout: that belongs to the command's summary (``--json``).
"""
from __future__ import annotations

import sys
import threading
import time
from contextlib import contextmanager
from typing import Callable, Iterator, Sequence, TextIO

__all__ = ["Step", "Report", "progress", "open_progress", "configure", "is_quiet", "LINE_STEPS", "null_step"]

#: A progress callback: ``step(n)`` says ``n`` more units of the task are done.
Step = Callable[[int], None]
#: Most lines the line form writes per task (about one per 5%): enough to see a farm job move,
#: few enough that the log of a long task is not mostly progress.
LINE_STEPS = 20

_state = {"quiet": False}


def configure(*, quiet: bool) -> None:
    """Set, for this process, whether progress is reported at all (the CLI's ``-q``)."""
    _state["quiet"] = bool(quiet)


def is_quiet() -> bool:
    """Whether :func:`configure` turned progress off."""
    return bool(_state["quiet"])


def null_step(n: int = 1) -> None:
    """A callback that ignores its argument (for callers that want no report)."""


def _line_step(total: int | None, name: str, unit: str, stream: TextIO,
               labels: Sequence[str] = ()) -> tuple[Step, Callable[[], None]]:
    """The line-per-step form: the callback and the closing function (each line ends with the
    label of the last unit done, where ``labels`` names the units: a stage's phases)."""
    done = [0, 0, 0]  # units done, last reported bucket, units done at the last report
    t0 = time.perf_counter()
    every = max(1, -(-(total or 0) // LINE_STEPS))  # ceil: at most LINE_STEPS lines

    def report() -> None:
        frac = f" ({100.0 * done[0] / total:.0f}%)" if total else ""
        of = f"/{total}" if total else ""
        label = f" ({labels[done[0] - 1]} done)" if 0 < done[0] <= len(labels) else ""
        stream.write(f"usdibl {name}: {done[0]}{of} {unit}{frac} {time.perf_counter() - t0:.1f} s{label}\n")
        stream.flush()
        done[2] = done[0]

    def step(n: int = 1) -> None:
        done[0] += int(n)
        bucket = done[0] // every
        if bucket != done[1]:
            done[1] = bucket
            report()

    def close() -> None:
        if done[0] != done[2]:
            report()  # the last units, when they fell inside a bucket already reported

    return step, close


class Report:
    """An open progress report: ``update(n)`` as units finish (from any thread), ``close()``
    at the end (idempotent). Made by :func:`open_progress`; the tqdm-like face of
    :func:`progress` for runners that hand ``update`` to an executor's callbacks."""

    def __init__(self, step: Step, close: Callable[[], None]) -> None:
        self._step, self._close, self._lock, self._closed = step, close, threading.Lock(), False

    def update(self, n: int = 1) -> None:
        with self._lock:
            if not self._closed:
                self._step(n)

    def close(self) -> None:
        with self._lock:
            if not self._closed:
                self._closed = True
                self._close()


def open_progress(total: int | None, name: str, *, unit: str = "step", enabled: bool = True,
                  stream: TextIO | None = None, labels: Sequence[str] = ()) -> Report:
    """A :class:`Report` for ``total`` units of ``name`` (where it goes: see the module notes);
    ``labels``: the units' names, in order, for the line form (``geometry done``)."""
    out = sys.stderr if stream is None else stream
    if not enabled or is_quiet():
        return Report(null_step, lambda: None)
    if getattr(out, "isatty", lambda: False)():
        from tqdm import tqdm

        bar = tqdm(total=total, desc=name, unit=unit, file=out, leave=False)
        return Report(lambda n=1: bar.update(n), bar.close)
    step, close = _line_step(total, name, unit, out, labels)
    return Report(step, close)


@contextmanager
def progress(total: int | None, name: str, *, unit: str = "step", enabled: bool = True,
             stream: TextIO | None = None, labels: Sequence[str] = ()) -> Iterator[Step]:
    """A progress callback for ``total`` units of work named ``name`` (see the module notes).

    Parameters
    ----------
    total : int or None
        Units the task will take (None: unknown; the report shows the count only).
    name : str
        The task, as the report names it (``temporal``, ``render``).
    unit : str
        What one unit is (``frame``, ``tile``).
    enabled : bool
        False: no report (the caller's own quiet flag).
    stream : file, optional
        Where the report goes; default ``sys.stderr`` (read at call time).
    labels : sequence of str, optional
        The units' names in order (a stage's phases): the line form names the one just done.

    Yields
    ------
    Step
        ``step(n=1)``; call it as units finish.
    """
    report = open_progress(total, name, unit=unit, enabled=enabled, stream=stream, labels=labels)
    try:
        yield report.update
    finally:
        report.close()
