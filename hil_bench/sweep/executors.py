"""Where a campaign's runs go: a local process pool, or a Dask distributed cluster.

Both run :func:`~hil_bench.sweep.run.run_one` on each :class:`~hil_bench.sweep.spec.RunTask` and
hand back its :class:`~hil_bench.sweep.run.RunResult` as it finishes; a run's row depends only on
its task, never on where or in which order it ran. :func:`execute` keeps a bounded number of runs
in flight (two per worker), so a stop request waits for little, and it turns a lost worker into
a row: a pool whose process died (``BrokenProcessPool``) is
restarted and the runs that were in flight are run again one by one, so only the run that kills
its worker again gets status ``worker_lost``; Dask retries a run whose worker died on another one
itself and reports ``KilledWorker`` at last.
"""
from __future__ import annotations

import logging
import multiprocessing
import os
import queue
import signal
import threading
from collections import deque
from concurrent.futures import CancelledError, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Callable, Iterator, Sequence

from .run import RunResult, run_one
from .spec import RunTask

__all__ = ["DaskMissing", "WorkersDying", "PoolBackend", "DaskBackend", "execute", "lost_row"]

#: runs kept in flight per worker: one running, one queued, so no worker waits for the next
IN_FLIGHT_PER_WORKER = 2
#: a worker runs one launch on one core: numpy's OpenBLAS otherwise keeps threads of its own spinning
#: after each of the TCU's small matrix products (a launch took 1.4 cores of CPU for 1 of wall time
#: here), which the other workers' launches need; Dask's nanny sets the same (pre-spawn-environ)
SINGLE_THREADED_BLAS = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


#: runs in a row that each killed its worker alone: the workers cannot run at all, the campaign stops
LOST_IN_A_ROW = 3


class WorkersDying(RuntimeError):
    """Worker processes die whatever they run (e.g. they cannot start): the campaign cannot go on."""


class DaskMissing(RuntimeError):
    """``--scheduler`` needs Dask's distributed package; the message says what to install."""


def lost_row(task: RunTask, why: str) -> RunResult:
    """The row of a run whose worker died under it."""
    return RunResult({**task.row(), "status": "worker_lost", "error": why, "wall_time_s": None})


def _error_row(task: RunTask, exc: BaseException) -> RunResult:
    return RunResult({**task.row(), "status": "error", "error": f"{type(exc).__name__}: {exc}", "wall_time_s": None})


def _worker_init() -> None:
    # the campaign (the parent) decides what SIGINT means: finish the runs in flight, then stop
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


class PoolBackend:
    """A local pool of worker processes (``concurrent.futures.ProcessPoolExecutor``).

    Workers start from a fork server that has imported the bench once (``forkserver``: no fork of
    a process with threads, and each worker costs a fork, not an import), with BLAS single-threaded
    (:data:`SINGLE_THREADED_BLAS`, set in this process's environment unless already set).
    """

    name = "pool"

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self.window = IN_FLIGHT_PER_WORKER * workers
        # read by OpenBLAS as the fork server imports numpy, so set before the first pool starts it
        # (the user's own setting wins)
        for key, value in SINGLE_THREADED_BLAS.items():
            os.environ.setdefault(key, value)
        methods = multiprocessing.get_all_start_methods()
        self._ctx = multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")
        if "forkserver" in methods:
            self._ctx.set_forkserver_preload(["hil_bench.sweep.run"])
        self._pool: ProcessPoolExecutor | None = None

    def start(self) -> None:
        """Start the pool (once; again after :meth:`close`)."""
        if self._pool is None:
            self._pool = ProcessPoolExecutor(self.workers, mp_context=self._ctx, initializer=_worker_init)

    def submit(self, fn: Callable[[RunTask], RunResult], task: RunTask, done: Callable[[Any], None]) -> Any:
        assert self._pool is not None  # start() first
        fut = self._pool.submit(fn, task)
        fut.add_done_callback(done)
        return fut

    def outcome(self, fut: Any, task: RunTask) -> RunResult | str | None:
        """The run's result; ``"broken"`` when the pool lost a process; ``None`` when cancelled."""
        try:
            return fut.result()
        except BrokenProcessPool:
            return "broken"
        except CancelledError:
            return None
        except Exception as exc:  # e.g. a result that cannot be sent back
            return _error_row(task, exc)

    def restart(self) -> None:
        assert self._pool is not None  # start() first
        self._pool.shutdown(wait=True, cancel_futures=True)
        self._pool = None
        self.start()

    def close(self, abandon: bool = False) -> None:
        if self._pool is None:
            return
        if abandon:  # our own worker processes, by their pids
            for p in list(getattr(self._pool, "_processes", {}).values()):
                p.terminate()
        self._pool.shutdown(wait=not abandon, cancel_futures=True)
        self._pool = None


class DaskBackend:
    """A Dask distributed cluster: an existing scheduler's address, or ``"local"`` for a
    ``LocalCluster`` of ``workers`` single-threaded worker processes started here.

    :param in_flight: runs in flight per worker thread. Two keep the workers busy (with one, each
        waits for the round trip of its result and next run: ~15 % of a 0.2 s launch here); but Dask
        holds a worker's death against every run assigned to it, so a run queued behind one that
        kills its worker is suspect too, and lost only after ``distributed.scheduler.allowed-failures``
        (default 3) such deaths.

    :raises DaskMissing: when ``distributed`` is not installed.
    """

    name = "dask"

    def __init__(self, address: str, workers: int, in_flight: int = IN_FLIGHT_PER_WORKER) -> None:
        try:
            import distributed
        except ImportError:
            raise DaskMissing("--scheduler needs Dask's distributed package: pip install -e '.[sweep]' "
                              "(or pip install 'dask[distributed]')") from None
        self._distributed = distributed
        self.address, self.workers, self.in_flight = address, workers, in_flight
        self._cluster: Any = None  # dask.distributed's LocalCluster and Client once started (dask: no type information)
        self.client: Any = None
        self.window = 0

    def start(self) -> None:
        """Connect (once; again after :meth:`close`), starting the LocalCluster for ``"local"``.

        :raises OSError: when the scheduler cannot be reached.
        """
        if self.client is not None:
            return
        d = self._distributed
        if self.address == "local":
            self._cluster = d.LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                           dashboard_address=None, silence_logs=logging.ERROR)
            self.client = d.Client(self._cluster)
        else:
            self.client = d.Client(self.address)
        self.window = self.in_flight * (sum(self.client.nthreads().values()) or 1)

    def submit(self, fn: Callable[[RunTask], RunResult], task: RunTask, done: Callable[[Any], None]) -> Any:
        fut = self.client.submit(fn, task, pure=False, key=f"hil-sweep-{task.key}-{os.urandom(4).hex()}")
        fut.add_done_callback(done)
        return fut

    def outcome(self, fut: Any, task: RunTask) -> RunResult | str | None:
        if fut.status == "cancelled":
            return None
        if fut.status == "error":
            exc = fut.exception()
            if isinstance(exc, self._distributed.KilledWorker):
                return lost_row(task, f"its Dask worker died under it, on every retry ({type(exc).__name__}: {exc})")
            return _error_row(task, exc)
        return fut.result()

    def restart(self) -> None:  # a cluster replaces lost workers itself
        pass

    def close(self, abandon: bool = False) -> None:
        if self.client is not None:
            self.client.close()
        if self._cluster is not None:
            self._cluster.close()
        self.client = self._cluster = None


def execute(tasks: Sequence[RunTask], backend: PoolBackend | DaskBackend, stop: threading.Event,
            abandon: threading.Event | None = None, fn: Callable[[RunTask], RunResult] = run_one,
            close: bool = True) -> Iterator[RunResult]:
    """Run ``tasks`` on ``backend``, yielding each result as it finishes (in no fixed order).

    :param stop: once set, no run is started; the runs in flight finish and are yielded.
    :param abandon: once set, the runs in flight are given up too.
    :param fn: what a worker runs on a task (tests: one that kills its worker).
    :param close: close the backend at the end (else it stays started for more, unless runs were
        given up).
    """
    abandon = abandon or threading.Event()
    pending = deque(tasks)
    finished: queue.Queue = queue.Queue()
    inflight: dict[Any, RunTask] = {}
    suspects: list[RunTask] = []  # in flight when a pool process died
    isolate = 0  # the next runs go one at a time, to find the one that kills its worker
    lost_in_a_row = 0
    broken = False
    backend.start()
    try:
        while True:
            limit = 1 if isolate else backend.window
            while pending and not broken and not stop.is_set() and len(inflight) < limit:
                task = pending.popleft()
                try:
                    inflight[backend.submit(fn, task, finished.put)] = task
                except BrokenProcessPool:  # a process died before this run was handed over
                    suspects.append(task)
                    broken = True
            if not inflight:
                if broken:  # every run in flight has come back: a fresh pool, the suspects one by one
                    backend.restart()
                    broken = False
                    pending.extendleft(reversed(suspects))
                    isolate, suspects = len(suspects), []
                    continue
                return
            try:
                fut = finished.get(timeout=0.2)
            except queue.Empty:
                if abandon.is_set():
                    return
                continue
            task = inflight.pop(fut)
            out = backend.outcome(fut, task)
            if isinstance(out, str):  # "broken", the one string outcome() gives
                if isolate and not broken and not inflight:  # alone in the pool, and it died
                    isolate -= 1
                    lost_in_a_row += 1
                    if lost_in_a_row >= LOST_IN_A_ROW:
                        raise WorkersDying(f"{lost_in_a_row} runs in a row killed their worker process, each run "
                                           "alone: the worker processes cannot run (every finished row is kept)")
                    if not stop.is_set():
                        yield lost_row(task, "its worker process died under it (BrokenProcessPool), run alone twice")
                else:
                    suspects.append(task)
                broken = True
                continue
            lost_in_a_row = 0
            if isolate:
                isolate -= 1
            if out is not None and not (stop.is_set() and out.row.get("status") == "worker_lost"):
                yield out
    finally:
        if close or abandon.is_set() or inflight:
            backend.close(abandon=abandon.is_set() or bool(inflight))
