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
                                                         "HIL_Sync", "BMS_Status"])
    return make


#: the BMS's status at 70 % SOC, 25 degC: the inverter may draw 300 A at 46.8 V (far beyond 140 N m)
BMS_OK = ("BMS_Status", {"StateOfCharge": 70.0, "PackVoltage": 46.8, "PackCurrent": 0.0, "PackTemp": 25.0,
                         "DischargeCurrentLimit": 300.0, "ChargeCurrentLimit": 144.0, "BmsFault": 0})


def tick(node, tester, k, request=None, tx=None):
    """One lockstep tick as the node sees it: the TCU's request of the last tick (if any), then HIL_Sync (an
    inverter also gets the BMS's status, every tenth tick as on the bus)."""
    if node.NODE == "EM_INV" and k % CODEC.every("BMS_Status") == 1:
        fid, data = tx.encode(*BMS_OK)
        tester.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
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


def test_clutch_actuator_holds_then_opens_slowly_when_its_request_is_lost(rig):
    """Loss of command, as a real actuator's limp-home: the position held for ``hold_s`` after the request's
    timeout (a TCU that resets may be back), then the clutch released towards the end of stroke at
    ``open_rate``, a ramp, never a jump (issue 24: it held for ever, the clutch slipping with the engine at
    idle, heating without bound)."""
    act, tester, tx = rig("clutch")
    p = V.clutch_actuator
    for k in range(1, 40):
        tick(act, tester, k, ("TCU_ClutchRequest", {"ThrowoutPosRequest": 3.0, "ClutchTorqueRef": 80.0}), tx)
    x0 = act.model.x_to_mm
    assert 3.0 < x0 < 4.0
    xs = []
    for k in range(40, 400):  # the TCU is gone
        tick(act, tester, k, tx=tx)
        xs.append(act.model.x_to_mm)
    lost_at = 2  # the requests of ticks 39 (its last), 40, 41 missing: lost at the third tick
    opens_at = lost_at + round(p.hold_s / 0.01)
    assert all(x == pytest.approx(x0, abs=0.05) for x in xs[:opens_at + 1])  # held
    steps = [b - a for a, b in zip(xs[opens_at:], xs[opens_at + 1:])]
    assert all(0.0 <= d <= p.open_rate * 0.01 + 1e-9 for d in steps)  # released, never faster than open_rate
    assert max(steps) == pytest.approx(p.open_rate * 0.01)
    assert xs[-1] == pytest.approx(p.x_max, abs=0.05)  # open, in the end
    kiss = next(i for i, x in enumerate(xs) if x >= 5.0)  # past the kiss point: no torque any more
    assert (kiss - opens_at) * 0.01 == pytest.approx((5.0 - x0) / p.open_rate, abs=0.02)


def test_engine_falls_back_to_idle_when_its_request_is_lost(rig):
    ecm, tester, tx = rig("ecm")
    crank = lambda w: can.Message(arbitration_id=0x400, is_extended_id=False,
                                  data=plant_tx.encode("HIL_EngineShaft", {"CrankSpeed": w, "ClutchShaftSpeed": 0.0})[1])
    plant_tx = Transmitter(CODEC, ["HIL_EngineShaft"])
    for k in range(1, 200):
        tester.send(crank(150.0))
        tick(ecm, tester, k, ("TCU_EngineRequest", {"AccelPedalRequest": 60.0, "EngineTorqueRef": 150.0,
                                                    "LaunchPhase": 1, "SafeStateCause": 0, "FadeWarning": 0,
                                                    "LaunchInhibited": 0}), tx)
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
    fid, data = Transmitter(CODEC, ["HIL_EngineShaft"]).encode("HIL_EngineShaft", {"CrankSpeed": 84.5, "ClutchShaftSpeed": 0.0})
    tester.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
    ecm.poll()
    ecm.task(0.01, 0.02)
    msg = tester.recv(0.5)
    assert msg is not None and CODEC.by_id[msg.arbitration_id].name == "ECM_Status"
    assert CODEC.by_name["ECM_Status"].message.decode(bytes(msg.data[:8]))["EngineSpeed"] == pytest.approx(84.5)


def _tcu_dies(vehicle, t_die: float, duration_s: float, open_bus) -> list:
    """``paper-2`` in HEV mode in lockstep with the TCU gone from ``t_die`` on (no frame of it after: a TCU
    whose power failed); the plant's outputs and the clutch actuator's position at every tick."""
    from ecu_emulators.lockstep import Lockstep
    from ecu_emulators.registry import NODE_NAMES
    from tcu.bus_io import TX_MESSAGES, TcuNode
    from tcu.control import make_controller
    from tcu.params import load_tcu_params

    scenario = get_scenario("paper-2")
    nodes = build_nodes(NODE_NAMES, vehicle, scenario, lambda _n: open_bus(), CODEC)
    tcu = TcuNode(open_bus(), CODEC, make_controller("mpc", load_tcu_params(), "hev", scenario.theta_0_C))
    plant = nodes["plant"]

    class Until:  # the TCU, polled until it dies
        def poll(self) -> int:
            return tcu.poll() if plant.model.outputs.t < t_die - 1e-9 else 0

    gone = lambda message, t: message in TX_MESSAGES and t >= t_die - 1e-9  # noqa: E731 (waited for no more)
    ls = Lockstep(plant, [n for k, n in nodes.items() if k != "plant"] + [Until()], silenced=gone)
    ls.start()
    out = []
    for _ in range(round(duration_s / 0.01)):
        ls.tick()
        out.append((plant.model.outputs, nodes["clutch"].model.x_to_mm))
    return out


def test_after_the_tcu_dies_mid_launch_the_clutch_stops_heating(open_virtual):
    """Issue 24: the TCU gone while the clutch slips uphill, the actuator held 3.4 mm, partly engaged, the
    engine's governor held idle: the clutch slipped on at ~5 kW, heating without bound. Now it is held
    ``hold_s`` and opened at ``open_rate``: the slip power is 0 once it has passed its kiss point, and the
    clutch temperature rise after the TCU's death is bounded; the old hold, for the same time, keeps heating."""
    import dataclasses

    p = V.clutch_actuator
    t_die, duration = 1.0, 8.0
    now = _tcu_dies(V, t_die, duration, open_virtual)
    held = _tcu_dies(dataclasses.replace(V, clutch_actuator=dataclasses.replace(p, hold_s=10.0)), t_die, duration,
                     open_virtual)
    k_die = round(t_die / 0.01)
    x_die = held[k_die][1]
    assert 3.0 < x_die < 4.5 and held[k_die][0].P_sl > 2000.0  # slipping when it died
    # out of the kiss point after the timeout (3 cycles), hold_s and (5 mm - x) / open_rate; no slip after
    t_out = t_die + 0.03 + p.hold_s + (5.0 - x_die) / p.open_rate + 0.05
    assert all(o.P_sl < 1.0 for o, _ in now if o.t > t_out)
    assert now[-1][1] == pytest.approx(p.x_max, abs=0.01)
    rise = max(o.theta_cm for o, _ in now) - now[k_die][0].theta_cm
    rise_held = held[-1][0].theta_cm - held[k_die][0].theta_cm
    assert rise < 5.0 and rise_held > 4 * rise and held[-1][0].P_sl > 2000.0  # held: still slipping at the end
    print(f"\nTCU dead at {t_die} s (clutch at {x_die:.2f} mm): clutch temperature +{rise:.2f} K after, slip ends "
          f"at {max(o.t for o, _ in now if o.P_sl >= 1.0):.2f} s (held for ever: +{rise_held:.2f} K in "
          f"{duration - t_die:g} s and still {held[-1][0].P_sl / 1000:.1f} kW)")
