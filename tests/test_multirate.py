"""A bus with more than one rate: the tick (10 ms) is the bench's clock, each message comes on its own
cycle time (DESIGN.md section 5).

The matrix here is the shipped one with one emulator's status slower than the tick (``CLU_Status`` every
30 ms): the node still steps every tick, sends its status at every third, and a lockstep tick waits only
for what is due at it. Every count comes from the DBC (``GenMsgCycleTime``) and the registry.
"""
from __future__ import annotations

import json
import math
import re

import can
import pytest

from dbc import DBC_PATH
from dbc.codec import Codec
from ecu_emulators.lockstep import Lockstep, phase_answers
from ecu_emulators.params import load_vehicle
from ecu_emulators.registry import NODE_NAMES, by_dbc_node
from ecu_emulators.runner import build_nodes, run_lockstep, run_realtime
from ecu_emulators.scenario import get_scenario
from tests.test_open_loop import OpenLoopTester

SLOW, SLOW_MS = "CLU_Status", 30  # a test matrix; the shipped one has the BMS at 100 ms (the last test)
VEHICLE = load_vehicle()


def matrix_with(tmp_path, message: str, ms: int) -> Codec:
    """The shipped DBC with ``message``'s ``GenMsgCycleTime`` set to ``ms``."""
    fid = Codec().by_name[message].frame_id
    text, n = re.subn(rf'BA_ "GenMsgCycleTime" BO_ {fid} \d+;', f'BA_ "GenMsgCycleTime" BO_ {fid} {ms};',
                      DBC_PATH.read_text())
    assert n == 1
    path = tmp_path / f"slow_{message}.dbc"
    path.write_text(text)
    return Codec(str(path))


class Listener:
    """Every frame on the bus in order, as ``(frame id, bytes)``."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus, self.frames = bus, []

    def poll(self) -> int:
        n = 0
        while (msg := self.bus.recv(0)) is not None:
            self.frames.append((msg.arbitration_id, bytes(msg.data)))
            n += 1
        return n


def open_loop(codec: Codec, duration_s: float, channel: str, first: str | None = None):
    """The emulators of the registry in lockstep with the open-loop stand-in TCU; ``first``: the node put first
    in the runner's dict (a runner that took its tick from the first node would take that one's)."""
    buses = []

    def open_bus(_name=None):
        buses.append(can.Bus(interface="virtual", channel=channel, preserve_timestamps=True))
        return buses[-1]

    scenario = get_scenario("paper-2")
    nodes = build_nodes(NODE_NAMES, VEHICLE, scenario, open_bus, codec)
    if first is not None:
        nodes = {first: nodes[first], **{k: v for k, v in nodes.items() if k != first}}
    tester = OpenLoopTester(open_bus(), codec, scenario.launch_time_s)
    listener = Listener(open_bus())
    try:
        ticks = run_lockstep(nodes, duration_s, extra=[tester, listener])
    finally:
        for b in buses:
            b.shutdown()
    return ticks, nodes, tester, listener.frames


def test_the_tick_is_the_shortest_cycle_time_and_each_message_is_due_on_its_own(tmp_path):
    codec = matrix_with(tmp_path, SLOW, SLOW_MS)
    cycles = {s.name: round(s.cycle_time_s * 1000) for s in codec.by_name.values() if s.cycle_time_s > 0}
    assert codec.tick_s == pytest.approx(math.gcd(*cycles.values()) / 1000) == pytest.approx(0.01)
    assert codec.every(SLOW) == SLOW_MS // 10 and all(codec.every(m) == c // 10 for m, c in cycles.items())
    sender = codec.by_name[SLOW].sender
    assert codec.period_s(sender) == pytest.approx(SLOW_MS / 1000)  # its only message's cycle time
    # the lockstep master waits at each tick for the answers due at it: the slow one at every third tick
    plant = build_nodes(["plant"], VEHICLE, get_scenario("paper-2"),
                        lambda _n: can.Bus(interface="virtual", channel="multirate-due"), codec)["plant"]
    try:
        ls = Lockstep(plant)
        a, b = phase_answers(codec)
        fid = codec.by_name[SLOW].frame_id
        for k in range(31):
            due = ls.due(0, k)
            assert (fid in due) == (k % codec.every(SLOW) == 0)
            assert set(due) - {fid} == {codec.by_name[m].frame_id for m in a if m != SLOW and k % codec.every(m) == 0}
            assert set(ls.due(1, k)) == {codec.by_name[m].frame_id for m in b}
    finally:
        plant.bus.shutdown()


def test_a_node_slower_than_the_tick_steps_every_tick_and_sends_on_its_cycle_time(tmp_path):
    """In process, lockstep: the slow clutch actuator's status every third tick (the count from the DBC), the
    lockstep master not held at the other ticks, the launch still made; the actuator's model stepped every
    tick, so its position is the one it has with the 10 ms matrix (the stand-in TCU's ramp is open loop)."""
    duration = 4.0
    slow = matrix_with(tmp_path, SLOW, SLOW_MS)
    sender = by_dbc_node()[slow.by_name[SLOW].sender].name
    ticks, nodes, tester, frames = open_loop(slow, duration, "multirate-slow", first=sender)
    n = round(duration / slow.tick_s)
    assert ticks == n == len(tester.samples)  # the tick is the bench's, not the first node's period
    by_id = {}
    for fid, _ in frames:
        by_id[fid] = by_id.get(fid, 0) + 1
    for spec in slow.by_name.values():
        if spec.cycle_time_s > 0 and spec.sender != "TCU":  # every emulator's message, on its own cycle time
            assert by_id.get(spec.frame_id, 0) == math.ceil(n / slow.every(spec.name)), spec.name
    # each slow status follows the sync of a tick it is due at (0, 3, 6, ...)
    sync_id, slow_id = slow.by_name["HIL_Sync"].frame_id, slow.by_name[SLOW].frame_id
    tick, due_ticks = -1, []
    for fid, _ in frames:
        if fid == sync_id:
            tick += 1
        elif fid == slow_id:
            due_ticks.append(tick)
    assert due_ticks == list(range(0, n, slow.every(SLOW)))
    # the car launched and locked up on a position heard every 30 ms
    assert tester.samples[-1]["WheelSpeed"] > 1.0 and abs(tester.samples[-1]["SlipSpeed"]) < 0.03
    _, fast_nodes, _, fast_frames = open_loop(Codec(), duration, "multirate-fast")
    assert nodes[sender].model.x_to_mm == fast_nodes[sender].model.x_to_mm
    assert sum(fid == slow_id for fid, _ in fast_frames) == n
    # and lockstep stays deterministic with two rates
    assert open_loop(slow, duration, "multirate-slow-2", first=sender)[3] == frames


def test_real_time_runs_every_task_once_a_tick_and_sends_what_is_due(tmp_path):
    """In process, real time: every local node's task once a tick; the slow status at every third task."""
    slow = matrix_with(tmp_path, SLOW, SLOW_MS)
    buses = []

    def open_bus(_name=None):
        buses.append(can.Bus(interface="virtual", channel="multirate-rt"))
        return buses[-1]

    nodes = build_nodes(NODE_NAMES, VEHICLE, get_scenario("paper-2"), open_bus, slow)
    sender = by_dbc_node()[slow.by_name[SLOW].sender].name
    nodes = {sender: nodes[sender], **{k: v for k, v in nodes.items() if k != sender}}
    listener = Listener(open_bus())
    try:
        periods = run_realtime(nodes, 0.3, extra=[listener])
        listener.poll()
    finally:
        for b in buses:
            b.shutdown()
    assert periods == round(0.3 / slow.tick_s)
    counts = {}
    for fid, _ in listener.frames:
        counts[fid] = counts.get(fid, 0) + 1
    assert counts[slow.by_name[SLOW].frame_id] == math.ceil(periods / slow.every(SLOW))
    assert counts[slow.by_name["VEH_Speeds"].frame_id] == periods


@pytest.mark.realtime
def test_a_node_slower_than_the_tick_in_its_own_process_lockstep_and_real_time(tmp_path):
    """Across processes on udp_multicast (a private network namespace): the BMS, whose only message comes every
    100 ms, alone in a process of its own; lockstep gives the in-process summary to the last digit (the master
    waits for its status only at the ticks it is due), and in both modes its frames come on their cycle time."""
    from netns import run_in_netns

    from hil_bench.launch import LaunchRun
    from tcu.params import load_tcu_params

    slow = by_dbc_node()["BMS"].name
    rest = ",".join(n for n in NODE_NAMES if n != slow)
    tcu = "$PY -m tcu $BUS --mode hev --theta-0 210"
    emu = "$PY -m ecu_emulators $BUS --scenario paper-2"
    r = run_in_netns(f"""
        trap 'kill $(jobs -p) 2> /dev/null || true' EXIT
        {tcu} --lockstep 2> tcu.err & T=$!
        {emu} --lockstep --nodes {slow} 2> slow.err & S=$!
        {emu} --lockstep --nodes {rest} --json emu.json --log lockstep.blf 2> emu.err
        stop $T tcu.err; wait $T || test $? -eq 143
        stop $S slow.err; wait $S || true
        {tcu} 2> tcu_rt.err & T=$!
        {emu} --realtime --duration 30 --nodes {slow} 2> slow_rt.err & S=$!   # before and after the others' 2 s
        sleep 1
        {emu} --realtime --duration 2 --nodes {rest} --log realtime.blf 2> emu_rt.err || test $? -eq 1  # 2 s: no lock-up
        stop $T tcu_rt.err; wait $T || test $? -eq 143
        stop $S slow_rt.err; wait $S || true
        cat emu.err slow.err tcu.err emu_rt.err slow_rt.err >&2
    """, tmp_path, timeout=400.0)
    assert r.returncode == 0, r.stderr
    (across,) = json.loads((tmp_path / "emu.json").read_text())["runs"]
    inproc = LaunchRun(get_scenario("paper-2"), "hev", VEHICLE, load_tcu_params()).run()
    assert {k: v for k, v in across.items() if k != "mode"} == {k: v for k, v in inproc.items() if k != "mode"}
    codec = Codec()
    bms_id, speeds_id = codec.by_name["BMS_Status"].frame_id, codec.by_name["VEH_Speeds"].frame_id
    for trace, exact in (("lockstep.blf", True), ("realtime.blf", False)):
        # each frame once: a lockstep phase re-sent while the nodes join is the same bytes again
        frames = {(m.arbitration_id, bytes(m.data)): m.timestamp for m in can.LogReader(str(tmp_path / trace))}
        speeds = [t for (fid, _), t in frames.items() if fid == speeds_id]
        # the BMS runs on before and after the others: its frames while the plant ran (the trace also holds
        # those of the others' start-up, 1-2 s on a loaded machine)
        ids = [fid for (fid, _), t in frames.items() if min(speeds) - 0.05 <= t <= max(speeds) + 0.05]
        n_speeds, n_bms = ids.count(speeds_id), ids.count(bms_id)
        if exact:  # lockstep: at ticks 0, 10, 20, ...
            assert n_bms == math.ceil(n_speeds / codec.every("BMS_Status")), (n_bms, n_speeds)
        else:  # real time: one every 100 ms of its own clock while the others ran (their 200 ticks take longer
            # than 2 s of wall time on a loaded machine: measured 5.7 s)
            window = max(speeds) - min(speeds)
            assert abs(n_bms - window / codec.by_name["BMS_Status"].cycle_time_s) <= 2, (n_bms, window)
        assert n_bms > 15
