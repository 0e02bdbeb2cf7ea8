"""The real-time loop: every emulator task on its own deadline in the period, the actuators before the plant."""
from __future__ import annotations

import pytest

from dbc.realtime import RtStats
from ecu_emulators.registry import NODE_NAMES, task_offset
from ecu_emulators.runner import run_realtime


class _Node:
    """Stands in for a node: records the order its task ran in and the clock it was given."""

    def __init__(self, name: str, log: list) -> None:
        self.name, self.log = name, log

    def poll(self) -> int:
        return 0

    def task(self, dt: float, now: float) -> None:
        self.log.append((self.name, now))


class _Stats(RtStats):
    """RtStats that also keeps each task's absolute deadline."""

    def __init__(self, name: str, period_s: float) -> None:
        super().__init__(name, period_s)
        self.deadlines: list[float] = []

    def start(self, t: float, deadline: float | None = None) -> None:
        super().start(t, deadline)
        self.deadlines.append(deadline)


def test_each_task_starts_on_its_own_deadline_actuators_first():
    log: list = []
    names = NODE_NAMES
    nodes = {n: _Node(n, log) for n in names}
    stats = {n: _Stats(n, 0.01) for n in names}
    periods = run_realtime(nodes, 0.05, dt=0.01, stats=stats)
    per = len(names)
    assert periods == 5 and len(log) == per * periods
    order = sorted(names, key=task_offset)
    assert order[-1] == "plant" and order[0] == "ecm"
    for k in range(periods):
        # the actuators run on the TCU's requests of the last period, then the plant integrates with their status
        assert [name for name, _ in log[per * k:per * k + per]] == order
        assert all(now == pytest.approx((k + 1) * 0.01) for _, now in log[per * k:per * k + per])  # the node clock
        start = stats["ecm"].deadlines[k] - task_offset("ecm")
        for n in names:  # each its own deadline: the period's start plus its offset, drift-free
            assert stats[n].deadlines[k] == pytest.approx(start + task_offset(n), abs=1e-9), (k, n)
            assert stats[n].deadlines[k] == pytest.approx(stats[n].deadlines[0] + k * 0.01, abs=1e-9), (k, n)
    for n, st in stats.items():
        assert st.ticks == periods and min(st.lateness) >= 0.0, n  # never started before its deadline
    assert task_offset("ecm") < task_offset("clutch") < task_offset("inverter") < task_offset("plant")


def test_the_loop_ends_after_the_period_its_until_turns_true():
    """A stop-and-go cycle whose driver is done ends the real-time run (python -m ecu_emulators --realtime), not its
    duration: the run stops after the period ``until`` first says True."""
    log: list = []
    nodes = {n: _Node(n, log) for n in NODE_NAMES}
    per = len(NODE_NAMES)
    periods = run_realtime(nodes, 10.0, dt=0.01, until=lambda: len(log) >= 3 * per)
    assert periods == 3 and len(log) == 3 * per
