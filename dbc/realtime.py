"""Real-time helpers every node shares: drift-free deadlines and the figures of a 10 ms task.

:class:`RtStats` collects, per node, the period jitter (deviation of each task start's
interval from the nominal period), the lateness of each start against its absolute
deadline, the task's execution time, overruns (a task still running at its next
deadline) and, for an event-triggered node like the TCU, the latency from a trigger
frame to the frames it sends. :meth:`RtStats.report` gives p50/p99/max.
"""
from __future__ import annotations

import gc
import time

import numpy as np

__all__ = ["sleep_until", "RtStats", "RealtimeGc"]

#: below this much time left, :func:`sleep_until` spins instead of sleeping, s. ``time.sleep``
#: overshoots by 0.09 ms at the median here (p90 0.12, p99 0.38 ms): 0.25 ms catches all but a few %
#: of the wake-ups, and the emulators' four deadlines a period spin 1 ms of it, not 3.
SPIN_S = 0.00025


def sleep_until(deadline: float) -> None:
    """Wait until ``time.monotonic()`` reaches ``deadline``: sleep, then spin the last ``SPIN_S``."""
    remaining = deadline - time.monotonic()
    if remaining > SPIN_S:
        time.sleep(remaining - SPIN_S)
    while time.monotonic() < deadline:
        pass


class RtStats:
    """Timing figures of one node's periodic (or triggered) task, in seconds internally."""

    def __init__(self, name: str, period_s: float) -> None:
        self.name = name
        self.period_s = period_s
        self.jitter: list[float] = []
        #: intervals between task starts, s
        self.intervals: list[float] = []
        self.lateness: list[float] = []
        self.exec_time: list[float] = []
        self.latency: list[float] = []
        self.overruns = 0
        #: tasks whose own CPU time exceeded the period: what the node's code costs, without the
        #: platform's stalls (a descheduled vCPU stretches wall time, not CPU time)
        self.cpu_overruns = 0
        self.cpu_time: list[float] = []
        self.ticks = 0
        self._cpu_start = 0.0
        self._last_start: float | None = None
        self._start = 0.0
        self._deadline: float | None = None

    def start(self, t: float, deadline: float | None = None) -> None:
        """The task starts at ``t`` (its absolute deadline was ``deadline``, if it has one)."""
        if self._last_start is not None:
            self.intervals.append(t - self._last_start)
            self.jitter.append(abs((t - self._last_start) - self.period_s))
        if deadline is not None:
            self.lateness.append(t - deadline)
        self._last_start = t
        self._start = t
        self._deadline = deadline
        self._cpu_start = time.thread_time()

    def end(self, t: float, cpu_s: float | None = None) -> None:
        """The task ends at ``t``; past the next deadline (or one period after its start) it overran.

        :param cpu_s: the task's CPU time, s, when the caller measured it itself (a task timed after it ran,
            as the TCU's step is: :attr:`tcu.bus_io.TcuNode.step_cpu_s`); default: since :meth:`start`."""
        self.ticks += 1
        self.exec_time.append(t - self._start)
        cpu = time.thread_time() - self._cpu_start if cpu_s is None else cpu_s
        self.cpu_time.append(cpu)
        if cpu > self.period_s:
            self.cpu_overruns += 1
        limit = (self._deadline if self._deadline is not None else self._start) + self.period_s
        if t > limit:
            self.overruns += 1

    def add_latency(self, seconds: float) -> None:
        self.latency.append(seconds)

    @staticmethod
    def _pct(xs: list[float]) -> dict[str, float] | None:
        if not xs:
            return None
        a = np.asarray(xs) * 1e6
        return {"p50": round(float(np.percentile(a, 50)), 1), "p99": round(float(np.percentile(a, 99)), 1),
                "max": round(float(a.max()), 1)}

    def report(self) -> dict:
        """Percentiles in µs, overrun and tick counts."""
        return {"node": self.name, "ticks": self.ticks, "overruns": self.overruns, "cpu_overruns": self.cpu_overruns,
                "task_cpu_us": self._pct(self.cpu_time),
                "period_jitter_us": self._pct(self.jitter), "lateness_us": self._pct(self.lateness),
                "exec_us": self._pct(self.exec_time), "latency_us": self._pct(self.latency)}

    def paced(self) -> bool:
        """The task started about once a period of wall time (median interval 0.5-1.5 periods): real
        time. A node triggered by a lockstep master runs as fast as the master ticks, and its jitter
        and overruns against the period mean nothing."""
        if not self.intervals:
            return True
        return 0.5 * self.period_s <= float(np.median(self.intervals)) <= 1.5 * self.period_s

    def report_line(self) -> str:
        r = self.report()
        if not self.paced():
            median_ms = float(np.median(self.intervals)) * 1e3
            cpu = r["task_cpu_us"]
            return (f"{self.name}: {r['ticks']} ticks, not paced by the wall clock (a median {median_ms:.2f} ms "
                    f"apart for a {self.period_s * 1e3:g} ms period: lockstep), so no real-time figures; "
                    f"{r['cpu_overruns']} overruns in CPU time"
                    + (f", task CPU p50/p99/max {cpu['p50']:.0f}/{cpu['p99']:.0f}/{cpu['max']:.0f} us" if cpu else ""))
        parts = [f"{self.name}: {r['ticks']} ticks, {r['overruns']} overruns ({r['cpu_overruns']} in CPU time)"]
        for key, label in (("period_jitter_us", "period jitter"), ("latency_us", "latency"), ("exec_us", "task"),
                           ("task_cpu_us", "task CPU")):
            p = r[key]
            if p:
                parts.append(f"{label} p50/p99/max {p['p50']:.0f}/{p['p99']:.0f}/{p['max']:.0f} us")
        return ", ".join(parts)


class RealtimeGc:
    """Keep the cyclic garbage collector out of the 10 ms tasks.

    A full collection of a process that keeps a recording's buffers costs tens of ms
    (measured: 28-32 ms in the emulators and the TCU). Inside ``with RealtimeGc() as gc_rt``
    automatic collection is off and everything allocated during start-up is frozen;
    call :meth:`after_task` when a task has sent its frames: it collects the young
    generation (≈0.1 ms), the middle one every ``gen1_every`` calls, never the old one.
    """

    def __init__(self, gen1_every: int = 10) -> None:
        self.gen1_every = gen1_every
        self._n = 0

    def __enter__(self) -> "RealtimeGc":
        gc.collect()
        gc.freeze()
        gc.disable()
        return self

    def __exit__(self, *exc) -> None:
        gc.enable()
        gc.unfreeze()

    def after_task(self) -> None:
        self._n += 1
        gc.collect(1 if self._n % self.gen1_every == 0 else 0)
