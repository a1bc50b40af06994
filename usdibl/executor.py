"""The one executor: tasks in this process, in a pool of local processes, or on a Dask cluster.

:func:`make_executor` gives an object with ``map(fn, args, done, name)`` (results in
submission order, whatever finishes first), ``put(obj)`` (scatter once to every worker, or the
object itself locally), ``slots`` (how many tasks run at once), ``threads_by_host`` (Dask:
worker threads per host, so a task can share its host's cores) and ``close()``.

Local worker processes die with the process that started them (``PR_SET_PDEATHSIG`` on Linux,
a watchdog thread on ``os.getppid()`` elsewhere), so a killed run leaves no worker (nor, with
them gone, the multiprocessing resource tracker) behind. Their number is capped by the CPUs
and by the work (one process per task at most), and the cap is logged.
"""
from __future__ import annotations

import ctypes
import logging
import os
import signal
import sys
import threading
import time
import uuid
from concurrent.futures import CancelledError
from contextlib import contextmanager
from typing import Any, Callable, Iterator, Mapping, Sequence

from .errors import UsdiblError
from .resources import usable_cpus

__all__ = ["SchedulerError", "CONNECT_TIMEOUT_S", "RETRIES", "normalise_address", "connect", "scheduler_client",
           "LocalExecutor", "DaskExecutor", "make_executor", "threads_here", "local_processes"]

log = logging.getLogger(__name__)

#: Seconds to wait for a scheduler before giving up with a :class:`SchedulerError`.
CONNECT_TIMEOUT_S = 5.0
#: Dask retries of a task that raised (a task whose worker died is rescheduled by Dask itself,
#: up to ``distributed.scheduler.allowed-failures`` times).
RETRIES = 2
#: Seconds between the watchdog's checks that the parent still lives (where there is no
#: ``PR_SET_PDEATHSIG``): a killed run's workers are gone within this time.
WATCHDOG_PERIOD_S = 1.0
_PR_SET_PDEATHSIG = 1


class SchedulerError(UsdiblError):
    """The Dask scheduler cannot be reached, or a task kept killing its workers."""


# ---------------------------------------------------------------------------------------------
# Dask connections

def normalise_address(address: str) -> str:
    """``tcp://HOST:PORT`` from ``HOST:PORT`` or ``tcp://HOST:PORT``, or :class:`SchedulerError`."""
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
    addr = normalise_address(address)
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


# ---------------------------------------------------------------------------------------------
# local processes

def _watch_parent(parent: int) -> None:
    while True:
        if os.getppid() != parent:
            os._exit(1)
        time.sleep(WATCHDOG_PERIOD_S)


def die_with_parent(parent: int) -> None:
    """Worker initializer: end this process when ``parent`` (the run) dies, however it dies."""
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            if libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) == 0:
                if os.getppid() != parent:     # the parent died before the prctl
                    os._exit(1)
                return
        except (OSError, AttributeError):  # pragma: no cover - no prctl: fall back to the watchdog
            pass
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True, name="usdibl-watchdog").start()


def local_processes(requested: int, tasks: int) -> int:
    """Worker processes for ``tasks`` tasks: ``requested``, at most the CPUs and the tasks (logged)."""
    requested = max(1, int(requested))
    cpus = usable_cpus()
    n = max(1, min(requested, cpus, max(1, int(tasks))))
    if n < requested:
        log.info("--workers %d: using %d process%s (%d CPUs, %d task%s)", requested, n, "es" if n > 1 else "",
                 cpus, tasks, "s" if tasks != 1 else "")
    return n


class LocalExecutor:
    """Tasks in this process (one worker, or a single task) or in a pool of spawned processes."""

    kind = "local"

    def __init__(self, workers: int):
        self.workers = max(1, int(workers))
        self.slots = self.workers
        self.threads_by_host: Mapping[str, int] | None = None
        self.description = f"local, {self.workers} process{'es' if self.workers > 1 else ''}"

    def processes(self, tasks: int) -> int:
        """How many processes ``tasks`` tasks would run on (1: in this process)."""
        return 1 if self.workers <= 1 or tasks <= 1 else local_processes(self.workers, tasks)

    def put(self, obj: Any) -> Any:
        return obj

    def map(self, fn: Callable, args: Sequence[tuple], done: Callable[[int], None], name: str = "task") -> list:
        """``fn(*a)`` for each ``a``, results in order; ``done(i)`` as task ``i`` finishes."""
        n = self.processes(len(args))
        if n <= 1:
            out = []
            for i, a in enumerate(args):
                out.append(fn(*a))
                done(i)
            return out
        from concurrent.futures import ProcessPoolExecutor, as_completed
        from multiprocessing import get_context

        results: dict[int, Any] = {}
        with ProcessPoolExecutor(max_workers=n, mp_context=get_context("spawn"), initializer=die_with_parent,
                                 initargs=(os.getpid(),)) as pool:
            futures = {pool.submit(fn, *a): i for i, a in enumerate(args)}
            for fut in as_completed(futures):
                results[futures[fut]] = fut.result()
                done(futures[fut])
        return [results[i] for i in range(len(args))]

    def close(self) -> None:
        pass


# ---------------------------------------------------------------------------------------------
# Dask

class DaskExecutor:
    """Tasks on a Dask cluster; results returned in submission order whatever finishes first."""

    kind = "dask"

    def __init__(self, client, own: bool):
        from distributed.comm import get_address_host

        self.client = client
        self.own = own
        nthreads = client.nthreads()
        if not nthreads:
            raise SchedulerError(f"the Dask scheduler at {client.scheduler.address} has no workers")
        self.slots = int(sum(nthreads.values()))
        self.workers = self.slots
        hosts: dict[str, int] = {}
        for addr, n in nthreads.items():
            h = get_address_host(addr)
            hosts[h] = hosts.get(h, 0) + int(n)
        self.threads_by_host = hosts
        self.description = f"dask {client.scheduler.address}, {len(nthreads)} workers, {self.slots} threads"
        self.token = uuid.uuid4().hex[:8]

    def processes(self, tasks: int) -> int:
        return self.slots

    def put(self, obj: Any) -> Any:
        return self.client.scatter(obj, broadcast=True, hash=False)

    def submit(self, fn: Callable, *args: Any, key: str) -> Any:
        """One task (pure=False, with :data:`RETRIES`) under a key unique to this executor."""
        return self.client.submit(fn, *args, key=f"{key}-{self.token}", pure=False, retries=RETRIES)

    def map(self, fn: Callable, args: Sequence[tuple], done: Callable[[int], None], name: str = "task") -> list:
        """``fn(*a)`` for each ``a`` as tasks, results in order; ``done(i)`` as task ``i`` finishes."""
        from distributed import KilledWorker, as_completed

        futures = [self.submit(fn, *a, key=f"usdibl-{name}-{i:05d}") for i, a in enumerate(args)]
        index = {f.key: i for i, f in enumerate(futures)}
        results: dict[int, Any] = {}
        lost = dict.fromkeys(range(len(args)), 0)
        try:
            pending = as_completed(futures, loop=self.client.loop, with_results=True)
            for fut, res in pending:
                i = index[fut.key]
                if isinstance(res, CancelledError):
                    # the cluster dropped the task (we cancel only in `finally`): submit it again
                    futures.append(self._resubmit(fn, args[i], name, i, lost, res))
                    index[futures[-1].key] = i
                    pending.add(futures[-1])
                    continue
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

    def _resubmit(self, fn: Callable, args: tuple, name: str, i: int, lost: dict[int, int], why: BaseException):
        """Task ``i`` again after the cluster cancelled it (a worker lost mid-task under load), at
        most :data:`RETRIES` times; then a :class:`SchedulerError`."""
        lost[i] += 1
        if lost[i] > RETRIES:
            raise SchedulerError(f"the Dask cluster cancelled {name} task {i} {lost[i]} times; giving up ({why})")
        log.warning("%s task %d was cancelled by the cluster (%s); submitting it again (%d of %d)",
                    name, i, why, lost[i], RETRIES)
        return self.submit(fn, *args, key=f"usdibl-{name}-{i:05d}-again{lost[i]}")

    def close(self) -> None:
        if self.own:
            self.client.close()


def make_executor(scheduler: Any, workers: int) -> LocalExecutor | DaskExecutor:
    """Local processes (``scheduler`` None), or Dask (an address, or a connected client)."""
    if scheduler is None:
        return LocalExecutor(workers)
    if not isinstance(scheduler, str):  # an already connected Client (benchmarks, notebooks)
        return DaskExecutor(scheduler, own=False)
    return DaskExecutor(connect(scheduler), own=True)


def threads_here(threads_by_host: Mapping[str, int] | None) -> int:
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
