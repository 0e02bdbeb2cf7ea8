"""The emulated ECUs when their request from the TCU is lost (3 missed 10 ms cycles)."""
from __future__ import annotations

import can
import pytest

from dbc.codec import Codec, Transmitter
from ecu_emulators.runner import build_nodes
from ecu_emulators.params import load_vehicle
from ecu_emulators.scenario import get_scenario

CODEC = Codec()
V = load_vehicle()


@pytest.fixture
def rig(open_virtual):
    def make(kind):
        node = build_nodes([kind], V, get_scenario("paper-2"), lambda _n: open_virtual(), CODEC)[kind]
        return node, open_virtual(), Transmitter(CODEC, ["TCU_EngineRequest", "TCU_ClutchRequest", "TCU_MotorRequest",
                                                         "HIL_Sync"])
    return make


def tick(node, tester, k, request=None, tx=None):
    """One lockstep tick as the node sees it: the TCU's request of the last tick (if any), then HIL_Sync."""
    if request is not None:
        fid, data = tx.encode(*request)
        tester.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
    fid, data = tx.encode("HIL_Sync", {"SimTick": k})
    tester.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
    node.poll()


def test_inverter_ramps_to_zero_when_its_request_is_lost(rig):
    inv, tester, tx = rig("inverter")
    req = ("TCU_MotorRequest", {"MotorTorqueRequest": 140.0, "MotorEnable": 1})
    for k in range(1, 60):
        tick(inv, tester, k, req, tx)
    assert inv.model.T_m == pytest.approx(140.0, abs=0.1)
    torque = []
    for k in range(60, 120):  # the TCU is gone
        tick(inv, tester, k, tx=tx)
        torque.append(inv.model.T_m)
    lost_at = 2  # the requests of ticks 60, 61, 62 are missing: lost at the third
    assert torque[lost_at - 1] == pytest.approx(140.0, abs=0.1) and torque[lost_at] < 139.0
    ramp_ticks = 140.0 / V.inverter.ramp_out_rate / 0.01
    zero_at = next(i for i, t in enumerate(torque) if t == 0.0)
    assert zero_at == pytest.approx(lost_at + ramp_ticks, abs=1.5)
    ramp = torque[lost_at - 1:]
    assert all(b <= a for a, b in zip(ramp, ramp[1:]))  # a ramp, never a bump
    assert inv.rx.counts.invalid == 0


def test_clutch_actuator_holds_its_position_when_its_request_is_lost(rig):
    act, tester, tx = rig("clutch")
    for k in range(1, 40):
        tick(act, tester, k, ("TCU_ClutchRequest", {"ThrowoutPosRequest": 3.0, "ClutchTorqueRef": 80.0}), tx)
    x = act.model.x_to_mm
    for k in range(40, 100):
        tick(act, tester, k, tx=tx)
    assert act.model.x_to_mm == pytest.approx(x, abs=0.05)  # held, not released nor engaged
    assert 3.0 < x < 4.0


def test_engine_falls_back_to_idle_when_its_request_is_lost(rig):
    ecm, tester, tx = rig("ecm")
    crank = lambda w: can.Message(arbitration_id=0x400, data=plant_tx.encode("HIL_EngineShaft", {"CrankSpeed": w})[1],
                                  is_extended_id=False)
    plant_tx = Transmitter(CODEC, ["HIL_EngineShaft"])
    for k in range(1, 200):
        tester.send(crank(150.0))
        tick(ecm, tester, k, ("TCU_EngineRequest", {"AccelPedalRequest": 60.0, "EngineTorqueRef": 150.0,
                                                    "LaunchPhase": 1}), tx)
    assert ecm.model.out.pedal_pct == pytest.approx(60.0)
    for k in range(200, 210):
        tester.send(crank(150.0))
        tick(ecm, tester, k, tx=tx)
    assert ecm.model.out.pedal_pct == 0.0  # above idle speed the governor adds nothing
    assert ecm.model.out.T_e < 0.0  # motoring: the engine falls toward idle


def test_a_real_time_ecm_sends_no_status_before_its_crank_speed(rig):
    # the plant's first crank speed may come after the ECM's first real-time task: a status then would say
    # 0 rad/s, a stalled engine, which the TCU's plausibility took for a jump to idle (a bus flood showed it)
    ecm, tester, _ = rig("ecm")
    ecm.enter_realtime()
    ecm.task(0.01, 0.01)
    assert tester.recv(0.05) is None
    fid, data = Transmitter(CODEC, ["HIL_EngineShaft"]).encode("HIL_EngineShaft", {"CrankSpeed": 84.5})
    tester.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
    ecm.poll()
    ecm.task(0.01, 0.02)
    msg = tester.recv(0.5)
    assert msg is not None and CODEC.by_id[msg.arbitration_id].name == "ECM_Status"
    assert CODEC.by_name["ECM_Status"].message.decode(bytes(msg.data[:8]))["EngineSpeed"] == pytest.approx(84.5)
