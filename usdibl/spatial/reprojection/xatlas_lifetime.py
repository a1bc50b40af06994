"""Keeping xatlas' thread-pool teardown out of its lost-wakeup race.

``xatlas.Atlas`` (the Python binding of xatlas) owns a thread pool: ``xatlas::Create`` starts
``hardware_concurrency() - 1`` workers and ``xatlas::Destroy`` (the binding's destructor, run
when the last Python reference goes, with the GIL held) stops them. The stop is racy in xatlas
itself (``TaskScheduler::~TaskScheduler``, xatlas.cpp at jpcy/xatlas f700c77, the newest
upstream): it sets the worker's ``wakeup`` flag and calls ``notify_one`` *without* taking the
worker's mutex. A worker that has just tested the flag (false) in ``cv.wait(lock, pred)`` but
not yet blocked misses the notification, blocks for ever, and ``join`` waits for it for ever:
the whole process hangs, GIL held. We saw it once in four full test runs (gdb: main thread in
``xatlas::Destroy -> ~TaskScheduler -> std::thread::join``, a worker in its condition wait).

A worker stands in that window only for the microseconds after it finishes a burst of tasks
(``Atlas.generate``) or starts, while it goes back to sleep. So an atlas is never destroyed
right after use: :func:`retire` parks it, and it is destroyed once it is at least
:data:`RETIRE_AGE_S` old (at the next :func:`retire` or :func:`reap`, and at interpreter exit,
which waits for the youngest to come of age). By then every worker has long been asleep in the
wait, where the notification reaches it. At most the atlases of the last second stay alive.

References
----------
Young, J. (2018-). xatlas: mesh parameterization / UV unwrapping library.
https://github.com/jpcy/xatlas (source/xatlas/xatlas.cpp, class TaskScheduler).
"""
from __future__ import annotations

import atexit
import collections
import os
import threading
import time
from typing import Any, Callable

__all__ = ["RETIRE_AGE_S", "retire", "reap", "retired_count", "drain"]

#: An atlas is destroyed no sooner than this (s) after its last use. The race window is the
#: few microseconds a worker takes to go back to its wait; one second covers any scheduling
#: delay short of a stalled machine (the hang was seen at load 9-16 on 2 cores).
RETIRE_AGE_S = 1.0

_lock = threading.Lock()
_parked: collections.deque[tuple[float, Any]] = collections.deque()


def reap(now: float | None = None, *, clock: Callable[[], float] = time.monotonic) -> int:
    """Destroy the parked atlases that are at least :data:`RETIRE_AGE_S` old; how many went."""
    t = clock() if now is None else now
    gone = []
    with _lock:
        while _parked and t - _parked[0][0] >= RETIRE_AGE_S:
            gone.append(_parked.popleft()[1])
    n = len(gone)
    del gone  # the destructors run here, outside the lock
    return n


def retire(atlas: Any, *, clock: Callable[[], float] = time.monotonic) -> None:
    """Park ``atlas`` (drop every other reference to it) for destruction once it is old enough."""
    t = clock()
    with _lock:
        _parked.append((t, atlas))
    reap(t)


def retired_count() -> int:
    """Atlases parked and not yet destroyed."""
    with _lock:
        return len(_parked)


def drain(*, sleep: Callable[[float], None] = time.sleep, clock: Callable[[], float] = time.monotonic) -> None:
    """Destroy every parked atlas, first waiting until the youngest is :data:`RETIRE_AGE_S` old."""
    with _lock:
        youngest = _parked[-1][0] if _parked else None
    if youngest is None:
        return
    wait = RETIRE_AGE_S - (clock() - youngest)
    if wait > 0:
        sleep(wait)
    reap(youngest + RETIRE_AGE_S)


def _after_fork_in_child() -> None:
    # A forked child has none of the parent's xatlas worker threads: destroying an inherited
    # atlas would join threads that do not exist there. Keep them, never destroyed.
    global _lock
    _lock = threading.Lock()
    _inherited.extend(atlas for _, atlas in _parked)
    _parked.clear()


#: Atlases a forked child inherited from its parent (never destroyed; see above).
_inherited: list[Any] = []
atexit.register(drain)
if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_after_fork_in_child)
