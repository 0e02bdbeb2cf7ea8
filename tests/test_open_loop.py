"""Open loop on the bus: the test plays the TCU with frames encoded from the DBC.

It ramps the throwout bearing from just above the kiss point to 0 mm (rest = engaged)
with a fixed pedal, and reads the plant's frames: the car starts moving, the slip falls
to zero, the clutch locks up, and the clutch heats while it slips. The emulators run as
bus nodes in lockstep; from them the test uses only their public start-up API.
"""
from __future__ import annotations

import can
import pytest

from dbc.codec import Codec, Receiver, Transmitter
from ecu_emulators.registry import NODE_NAMES
from ecu_emulators.runner import build_nodes, run_lockstep
from ecu_emulators.params import load_vehicle
from ecu_emulators.scenario import get_scenario

PEDAL_PCT, X_START_MM, RAMP_S = 30.0, 4.6, 2.5


class OpenLoopTester:
    """A stand-in TCU: answers every VEH_Speeds frame with a fixed pedal and a bearing ramp."""

    def __init__(self, bus: can.BusABC, codec: Codec, launch_time_s: float) -> None:
        self.bus = bus
        self.tx = Transmitter(codec, ["TCU_EngineRequest", "TCU_ClutchRequest", "TCU_MotorRequest"])
        self.rx = Receiver(codec, ["VEH_Speeds", "ECM_Status", "HIL_ClutchTorque", "HIL_ClutchThermal"])
        self.launch_time_s = launch_time_s
        self.latest: dict[str, dict] = {}
        self.samples: list[dict] = []

    def poll(self) -> int:
        n = 0
        while (msg := self.bus.recv(0)) is not None:
            n += 1
            checked = self.rx.check(msg.arbitration_id, msg.data)
            if checked is None:
                continue
            self.latest[checked[0]] = checked[1]
            if checked[0] == "VEH_Speeds":
                self.answer()
        return n

    def answer(self) -> None:
        t = len(self.samples) * 0.01
        launched = t >= self.launch_time_s
        x = 9.5 if not launched else max(0.0, X_START_MM * (1 - (t - self.launch_time_s) / RAMP_S))
        for name, values in (
            ("TCU_EngineRequest", {"AccelPedalRequest": PEDAL_PCT if launched else 0.0, "EngineTorqueRef": 0.0,
                                   "LaunchPhase": 1 if launched else 0, "SafeStateCause": 0,
                                   "FadeWarning": 0, "LaunchInhibited": 0}),
            ("TCU_ClutchRequest", {"ThrowoutPosRequest": x, "ClutchTorqueRef": 0.0}),
            ("TCU_MotorRequest", {"MotorTorqueRequest": 0.0, "MotorEnable": 0}),
        ):
            fid, data = self.tx.encode(name, values)
            self.bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
        s = {"t": t}
        for msg in ("VEH_Speeds", "ECM_Status", "HIL_ClutchTorque", "HIL_ClutchThermal"):
            s.update(self.latest.get(msg, {}))
        self.samples.append(s)


@pytest.fixture(scope="module")
def launch():
    channel = "open-loop-paper-2"
    buses = []

    def open_bus(_name=None):
        buses.append(can.Bus(interface="virtual", channel=channel, preserve_timestamps=True))
        return buses[-1]

    codec = Codec()
    scenario = get_scenario("paper-2")
    nodes = build_nodes(NODE_NAMES, load_vehicle(), scenario, open_bus, codec)
    tester = OpenLoopTester(open_bus(), codec, scenario.launch_time_s)
    try:
        run_lockstep(nodes, 4.0, extra=[tester])
    finally:
        for b in buses:
            b.shutdown()
    return scenario, tester.samples, nodes


def test_open_loop_launch_moves_slips_locks_and_heats(launch):
    scenario, samples, nodes = launch
    assert len(samples) == 400
    slip = [s["SlipSpeed"] for s in samples]
    moving = [s["t"] for s in samples if s["VehicleSpeed"] > 0.5]
    assert moving, "the car never moved"
    t_move = moving[0]
    assert scenario.launch_time_s < t_move < 3.0
    # slip falls to zero and stays there: lock-up, engine and clutch shafts together
    locked = [i for i, s in enumerate(slip) if abs(s) < 0.03]
    assert locked, "no lock-up"
    i_lock = next(i for i in locked if all(abs(x) < 0.03 for x in slip[i:]))
    t_lock = samples[i_lock]["t"]
    assert t_move < t_lock < 3.5
    end = samples[-1]
    assert end["ClutchSpeed"] == pytest.approx(end["EngineSpeed"], abs=0.1)
    assert end["WheelSpeed"] > 1.0
    # the clutch heats while it slips, and only then
    theta = [s["ClutchMaterialTemp"] for s in samples]
    i_move = next(i for i, s in enumerate(samples) if s["VehicleSpeed"] > 0.5)
    assert max(theta[i_move:i_lock + 1]) > scenario.theta_0_C + 10.0
    assert max(theta[i_lock + 5:]) <= theta[i_lock] + 0.05
    # slip energy from the truth frames as they crossed the bus matches the plant's own integral
    E_bus_kJ = sum(s["SlipPower"] * 0.01 for s in samples)
    E_plant_kJ = nodes["plant"].model.outputs.E_sl / 1000.0
    assert E_bus_kJ == pytest.approx(E_plant_kJ, rel=0.02)
    print(f"\nopen-loop paper-2: moving at {t_move:.2f} s, lock-up at {t_lock:.2f} s, "
          f"slip {t_lock - scenario.launch_time_s:.2f} s after the request, theta_cm "
          f"{scenario.theta_0_C:.1f} -> peak {max(theta):.1f} degC (+{max(theta) - scenario.theta_0_C:.1f} K), "
          f"E_slip {E_bus_kJ:.1f} kJ")


def test_every_node_saw_only_valid_frames(launch):
    _, _, nodes = launch
    for name, node in nodes.items():
        c = node.rx.counts
        assert c.invalid == 0 and c.lost == 0, (name, c)
        assert c.ok > 300, (name, c)
