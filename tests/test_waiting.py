"""Waiting is said (issue 12, item 7): a TCU or an emulator that hears nothing says, every few seconds,
what it waits for, from whom, on which bus and channel, instead of waiting in silence."""
from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time

import can
import pytest

import ecu_emulators.lockstep as lockstep_mod
import ecu_emulators.runner as runner_mod
import tcu.__main__ as tcu_main
from dbc.codec import Codec, Transmitter
from ecu_emulators.registry import NODE_NAMES
from ecu_emulators.lockstep import LockstepError
from ecu_emulators.params import load_vehicle
from ecu_emulators.runner import build_nodes, run_lockstep, run_realtime
from ecu_emulators.scenario import get_scenario
from tcu.bus_io import TcuNode
from tcu.control import TcuController
from tcu.params import load_tcu_params
from test_tcu_timeouts import FakeClock, ScriptedBus, plant_frames

CODEC = Codec()


def test_a_lone_tcu_says_every_few_seconds_what_it_waits_for_and_what_it_heard(open_virtual):
    clock = FakeClock()
    node = TcuNode(open_virtual(), CODEC, TcuController(load_tcu_params(), "hev", 40.0), clock=clock, wall=clock)
    said: list[tuple[float, str]] = []
    # 5 s of silence, then 10 plant ticks, then the plant dies for 5 s
    bus = ScriptedBus(clock, [(t + 5.0, m) for t, m in plant_frames(range(10))])
    tcu_main.serve(node, bus, lambda: clock.t > 10.5 or bus.calls > 100_000,
                   on_wait=lambda text: said.append((clock.t, text)), clock=clock)
    before = [(t, s) for t, s in said if t < 5.0]
    after = [(t, s) for t, s in said if t > 5.2]
    assert len(before) == 2 and all("waiting for VEH_Speeds from PLANT" in s and "none yet" in s
                                    and "heard no frame" in s for _, s in before)
    assert [round(t) for t, _ in before] == [2, 4]  # every WAIT_REPORT_S
    assert after and all("none for" in s and "ECM_Status" in s for _, s in after)  # what it did hear
    assert len(after) == 2


def test_the_lockstep_master_says_which_node_it_waits_for(monkeypatch):
    monkeypatch.setattr(lockstep_mod, "WAIT_REPORT_S", 0.1)
    codec = Codec()
    buses = []

    def open_bus(_name):
        buses.append(can.Bus(interface="virtual", channel="waiting-lockstep", preserve_timestamps=True))
        return buses[-1]

    nodes = build_nodes(NODE_NAMES, load_vehicle(), get_scenario("paper-2"), open_bus,
                        codec)
    said: list[str] = []
    try:
        with pytest.raises(LockstepError, match="TCU sent no"):
            run_lockstep(nodes, 1.0, on_wait=said.append, join_timeout_s=0.35)
    finally:
        for b in buses:
            b.shutdown()
    assert len(said) >= 2 and all("lockstep tick 0 waits" in s and "TCU sent no TCU_ClutchRequest, TCU_EngineRequest, "
                                  "TCU_MotorRequest yet" in s for s in said)


def test_emulators_without_their_plant_say_they_wait_for_its_tick(monkeypatch, open_virtual):
    monkeypatch.setattr(runner_mod, "WAIT_REPORT_S", 0.1)
    nodes = build_nodes(["ecm", "clutch"], load_vehicle(), get_scenario("paper-2"), lambda _n: open_virtual())
    said: list[str] = []
    th = threading.Thread(target=run_lockstep, args=(nodes, 0.05), kwargs={"on_wait": said.append}, daemon=True)
    th.start()
    time.sleep(0.35)
    assert said and "ecm, clutch wait for HIL_Sync from PLANT, the lockstep time master" in said[0]
    # then the tick comes and they finish
    tx = Transmitter(CODEC, ["HIL_Sync"])
    plant_bus = open_virtual()
    for k in range(6):
        fid, data = tx.encode("HIL_Sync", {"SimTick": k})
        plant_bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
    th.join(2)
    assert not th.is_alive()


def test_real_time_emulators_say_which_inputs_they_miss(monkeypatch, open_virtual):
    monkeypatch.setattr(runner_mod, "WAIT_REPORT_S", 0.05)
    nodes = build_nodes(NODE_NAMES, load_vehicle(), get_scenario("paper-2"),
                        lambda _n: open_virtual())
    said: list[str] = []
    run_realtime(nodes, 0.12, on_wait=said.append)
    assert said
    for node, msg in (("ecm", "TCU_EngineRequest"), ("clutch", "TCU_ClutchRequest"), ("inverter", "TCU_MotorRequest")):
        assert f"{node}: no {msg} from TCU (never heard)" in said[-1]
    assert "plant:" not in said[-1]  # the actuators answer it: it misses nothing


@pytest.mark.parametrize("prog,argv,expect", [
    ("tcu", ["-m", "tcu", "-i", "virtual", "-c", "lonely"],
     "tcu: waiting for VEH_Speeds from PLANT (its speed frame triggers each control step): none yet; heard no "
     "frame of the matrix so far, on virtual channel lonely"),
    ("emulators", ["-m", "ecu_emulators", "-i", "virtual", "-c", "lonely", "--lockstep", "--join-timeout", "3"],
     "ecu_emulators: lockstep tick 0 waits 2 s: TCU sent no TCU_ClutchRequest, TCU_EngineRequest, TCU_MotorRequest "
     "yet (gives up after 3 s), on virtual channel lonely"),
])
@pytest.mark.slow
def test_the_programs_alone_on_a_bus_say_what_they_wait_for(prog, argv, expect):
    p = subprocess.Popen([sys.executable, *argv], stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30.0
        lines = []
        while time.monotonic() < deadline:
            line = p.stderr.readline()
            lines.append(line)
            if expect in line or not line:
                break
        assert any(expect in line for line in lines), "".join(lines)
    finally:
        p.send_signal(signal.SIGINT)
        p.communicate(timeout=30)
