"""The TCU under lost and corrupted inputs, at bus level, on python-can ``virtual`` buses.

The test plays the plant, the three actuator ECUs and the BMS itself (frames encoded with
:class:`dbc.codec.Transmitter`, nothing from ``ecu_emulators``) and drives a real
:class:`tcu.bus_io.TcuNode` with the real controller, one 10 ms tick at a time in the plant's
order: ECM_Status, CLU_Status, INV_Status, INV_Thermal and BMS_Status (every 100 ms, their cycle time in
the DBC), VEH_RoadLoad, DRV_Request, then VEH_Speeds (the trigger). Reaction times are counted in ticks from
the last valid frame of the faulty input. Its frames are static (a launch starting, the speeds held): the
controllers run without the plausibility checks, which tests/tcu/test_tcu_plausibility.py covers.
"""
from __future__ import annotations

import math
import threading
import time
from collections import defaultdict

import can
import pytest

from dbc.codec import Codec, Transmitter
from tcu.__main__ import WATCHDOG_PERIODS, serve
from tcu.bus_io import LIMITS_HEV, REQUIRED, RX_MESSAGES, TcuNode, required_inputs
from tcu.control import TcuController
from tcu.interface import LaunchPhase as P
from tcu.params import load_tcu_params

PRM = load_tcu_params()
CODEC = Codec()
ORDER = ("ECM_Status", "CLU_Status", "INV_Status", "INV_Thermal", "BMS_Status", "VEH_RoadLoad", "DRV_Request",
         "VEH_Speeds")
TX_NAMES = ("TCU_EngineRequest", "TCU_ClutchRequest", "TCU_MotorRequest", "TCU_Status")
SETTLE_TICKS = round(PRM.safe_state.t_settle / 0.01)


def kept_ticks(x_to_mm: float) -> int:
    """SafeState steps in which the engine keeps its request when its speed is lost with the clutch asked at
    ``x_to_mm``: a cycle for the request to reach the actuator, then τ_c ln((x_open − x)/(x_open − x_kiss))
    to the kiss point (9.5 and 5.0 mm, parameters.md §1.4)."""
    t_out = 0.01 + PRM.model.tau_c * math.log(max(1.0, (9.5 - x_to_mm) / (9.5 - 5.0)))
    return math.floor(t_out / 0.01 + 1e-9) + 1
#: a launch starting uphill: engine at idle speed, car at standstill, 10 deg, clutch slipping
VALUES = {
    "ECM_Status": {"EngineSpeed": 85.0, "EngineTorqueActual": 20.0, "AccelPedalActual": 0.0},
    "CLU_Status": {"ThrowoutPosActual": 9.5, "ActuatorFault": 0},
    "INV_Status": {"MotorTorqueActual": 0.0, "MotorSpeed": 0.0, "InverterFault": 0, "DcCurrent": 0.0},
    "INV_Thermal": {"MotorTorqueAvailable": 140.0, "WindingTemp": 60.0, "HousingTemp": 60.0},
    "BMS_Status": {"StateOfCharge": 70.0, "PackVoltage": 46.8, "PackCurrent": 0.0, "PackTemp": 25.0,
                   "DischargeCurrentLimit": 300.0, "ChargeCurrentLimit": 200.0, "BmsFault": 0},
    "VEH_RoadLoad": {"RoadLoadTorque": 902.0, "RoadSlope": 10.0},
    "DRV_Request": {"LaunchRequest": 1, "DriverPedal": 40.0, "BrakePedal": 0.0},
    "VEH_Speeds": {"ClutchSpeed": 0.0, "WheelSpeed": 0.0, "VehicleSpeed": 0.0},
}


def corrupt_crc(data: bytes) -> bytes:
    return bytes([data[0] ^ 0x5A]) + data[1:]


class Bench:
    """The plant and the actuators (one bus) around a TcuNode (its own bus)."""

    def __init__(self, open_virtual, mode: str = "hev", **node_kw) -> None:
        self.bus = open_virtual()
        self.tcu = TcuNode(open_virtual(), CODEC, TcuController(PRM, mode, 210.0, plausibility=False), **node_kw)
        self.tx = Transmitter(CODEC, ORDER)
        self.values = {k: dict(v) for k, v in VALUES.items()}
        self.k = 0
        self.log: list[dict[str, dict]] = []  # per tick: the TCU frames it answered with (last of each)
        self.counts: list[dict[str, int]] = []  # per tick: how many of each TCU frame

    def send(self, name: str, data_fn=None) -> None:
        fid, data = self.tx.encode(name, self.values[name])
        if data_fn is not None:
            data = data_fn(data)
        self.bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False, timestamp=self.k * 0.01))

    def tick(self, drop=(), mangle=None, only=None) -> dict[str, dict]:
        """One plant tick: the frames in ORDER due at this tick (minus ``drop``; ``mangle`` maps a name to a
        function of the encoded bytes), then the TCU handles them; returns its answer."""
        mangle = mangle or {}
        for name in ORDER if only is None else only:
            if name not in drop and self.k % CODEC.every(name) == 0:
                self.send(name, mangle.get(name))
        self.tcu.poll()
        got, n = {}, defaultdict(int)
        while (msg := self.bus.recv(0)) is not None:
            spec = CODEC.by_id[msg.arbitration_id]
            got[spec.name] = CODEC.db.decode_message(msg.arbitration_id, decode_choices=False, data=bytes(msg.data),
                                                    allow_truncated=True)
            n[spec.name] += 1
        self.log.append(got)
        self.counts.append(dict(n))
        self.k += 1
        return got

    def run(self, n: int, **kw) -> None:
        for _ in range(n):
            self.tick(**kw)

    def phase(self, k: int) -> P | None:
        f = self.log[k].get("TCU_EngineRequest")
        return None if f is None else P(int(f["LaunchPhase"]))

    def first(self, phase: P, since: int) -> int:
        return next(k for k in range(since, len(self.log)) if self.phase(k) is phase)


def launched(open_virtual, n: int = 20, **kw) -> Bench:
    b = Bench(open_virtual, **kw)
    b.run(n)
    assert all(b.phase(k) is not P.SafeState for k in range(n))
    assert b.phase(n - 1) is P.Slipping
    return b


# ------------------------------------------------------------------------------- lost inputs
@pytest.mark.parametrize("name", ["ECM_Status", "CLU_Status", "INV_Status", "VEH_RoadLoad", "DRV_Request"])
def test_a_lost_input_gives_safe_state_within_3_cycles_of_its_timeout_and_em_off(open_virtual, name):
    b = launched(open_virtual)
    last = b.k - 1  # the last tick with a valid frame of `name`
    assert float(b.log[last]["TCU_MotorRequest"]["MotorTorqueRequest"]) > 50.0  # the EM was assisting
    b.run(10, drop=(name,))
    s = b.first(P.SafeState, last)
    react = s - last
    print(f"\n{name} lost: SafeState {react} cycles after its last frame (timeout: 3 cycles)")
    assert 3 <= react <= 6  # not before its 3-cycle timeout, within 3 cycles after it
    assert all(b.phase(k) is P.Slipping for k in range(last, s))
    # pedal 0, but without the engine speed the engine keeps its request while the clutch is being opened
    kept = kept_ticks(b.log[s - 1]["TCU_ClutchRequest"]["ThrowoutPosRequest"]) if name == "ECM_Status" else 0
    for k in range(s, b.k):  # every tick answered, SafeState, EM 0
        assert b.phase(k) is P.SafeState
        assert b.log[k]["TCU_MotorRequest"]["MotorTorqueRequest"] == 0.0
        assert b.log[k]["TCU_MotorRequest"]["MotorEnable"] == 0
        pedal = b.log[s - 1]["TCU_EngineRequest"]["AccelPedalRequest"] if k < s + kept else 0.0
        assert b.log[k]["TCU_EngineRequest"]["AccelPedalRequest"] == pedal
    assert b.tcu.last_measurement.lost_inputs == (name,) and not b.tcu.last_measurement.valid
    assert b.tcu.last_command.invalid_inputs == (name,)


def test_the_required_inputs_and_inv_status_only_in_hev_mode(open_virtual):
    limits = set(LIMITS_HEV)  # received, not required: without them the EM is off (the tests below)
    assert limits == {"INV_Thermal", "BMS_Status"}
    received_only = limits | {"HIL_Sync"}  # and the lockstep tick (none in real time)
    assert set(required_inputs("hev")) == set(RX_MESSAGES) - received_only
    assert set(required_inputs("ice")) == set(RX_MESSAGES) - {"INV_Status"} - received_only == set(REQUIRED)
    b = launched(open_virtual, mode="ice")
    b.run(30, drop=("INV_Status",))  # the EM is never requested in ICE mode: its status does not matter
    assert all(b.phase(k) is P.Slipping for k in range(b.k))


def test_safe_state_holds_the_clutch_uphill_and_opens_it_on_the_flat(open_virtual):
    b = launched(open_virtual, n=25)
    last = b.k - 1
    b.run(8, drop=("VEH_RoadLoad",))
    s = b.first(P.SafeState, last)
    x_last = b.log[s - 1]["TCU_ClutchRequest"]["ThrowoutPosRequest"]  # the last command before SafeState
    assert x_last < 4.5  # engaging, well past the kiss point (5 mm)
    for k in range(s, b.k):
        assert b.log[k]["TCU_ClutchRequest"]["ThrowoutPosRequest"] == x_last
    flat = Bench(open_virtual)
    flat.values["VEH_RoadLoad"]["RoadSlope"] = 0.0
    flat.run(25)
    flat.run(6, drop=("VEH_RoadLoad",))
    assert flat.phase(flat.k - 1) is P.SafeState
    assert flat.log[-1]["TCU_ClutchRequest"]["ThrowoutPosRequest"] == 9.5


def test_without_the_engine_speed_safe_state_opens_the_clutch_uphill_and_keeps_the_engine_torque(open_virtual):
    """Issue 24: SafeState held the slipping clutch uphill with the pedal at 0 while the TCU could not see
    the engine speed, and the clutch dragged the engine below no-kill (80 rad/s). Without ECM_Status the
    clutch is opened, never held, and the engine keeps the torque it was asked for until the clutch,
    released from where it was through its actuator's lag, has passed the kiss point; then idle."""
    b = launched(open_virtual, n=25)
    b.run(8, drop=("ECM_Status",))
    s = b.first(P.SafeState, 25)
    before = b.log[s - 1]
    x = before["TCU_ClutchRequest"]["ThrowoutPosRequest"]
    assert x < 4.5 and before["TCU_EngineRequest"]["AccelPedalRequest"] > 0.0  # engaging, the engine pushed
    for k in range(s, b.k):
        assert b.log[k]["TCU_ClutchRequest"]["ThrowoutPosRequest"] == 9.5  # opened at once: the actuator's lag is its rate
    kept = [k for k in range(s, b.k) if b.log[k]["TCU_EngineRequest"]["AccelPedalRequest"] > 0.0]
    assert kept == list(range(s, s + len(kept))) and len(kept) == kept_ticks(x) >= 3
    for k in kept:
        assert b.log[k]["TCU_EngineRequest"]["AccelPedalRequest"] == before["TCU_EngineRequest"]["AccelPedalRequest"]
        assert b.log[k]["TCU_EngineRequest"]["EngineTorqueRef"] == before["TCU_EngineRequest"]["EngineTorqueRef"]
    assert b.log[-1]["TCU_EngineRequest"]["AccelPedalRequest"] == 0.0  # then idle: an open clutch drags nothing


# ------------------------------------------------------------------------------- the EM's limits
def em_request(b: Bench, k: int) -> float:
    return float(b.log[k]["TCU_MotorRequest"]["MotorTorqueRequest"])


@pytest.mark.parametrize("name", LIMITS_HEV)
def test_a_lost_em_limit_takes_the_em_torque_to_0_after_its_timeout_and_the_launch_goes_on(open_virtual, name):
    """BMS_Status and INV_Thermal come every 100 ms: lost for their DBC timeout (RxTimeoutCycles x GenMsgCycleTime,
    300 ms) their signals are the DBC's SafeValue (no torque available, no discharge current): the EM's bound is 0.
    No SafeState: the launch goes on as in ICE mode."""
    spec = CODEC.by_name[name]
    assert spec.timeout_s == pytest.approx(0.3) and CODEC.every(name) == 10
    b = launched(open_virtual)
    last = max(k for k in range(b.k) if k % CODEC.every(name) == 0)  # the tick of its last frame
    assert em_request(b, b.k - 1) > 50.0
    b.run(40, drop=(name,))
    s = next(k for k in range(b.k, 0, -1) if em_request(b, k - 1) > 0.0)  # the first tick of no EM torque
    react = s - last
    print(f"\n{name} lost: EM torque 0 {react} cycles after its last frame (timeout: {spec.timeout_s * 100:.0f} cycles)")
    assert round(spec.timeout_s / 0.01) <= react <= round(spec.timeout_s / 0.01) + 3
    assert all(em_request(b, k) > 50.0 for k in range(last, s)) and all(em_request(b, k) == 0.0 for k in range(s, b.k))
    assert all(b.phase(k) is P.Slipping for k in range(b.k))
    m = b.tcu.last_measurement
    assert m.valid and m.degraded_inputs == (name,) and b.tcu.last_command.T_m_bound == 0.0
    safe = spec.safe
    assert (m.I_dis_max, m.bms_fault) == (safe["DischargeCurrentLimit"], True) if name == "BMS_Status" \
        else m.T_m_available == safe["MotorTorqueAvailable"] == 0.0


def test_em_limits_awaited_at_power_up_give_no_em_torque_and_it_comes_with_them(open_virtual):
    b = Bench(open_virtual)
    b.run(20, drop=LIMITS_HEV)
    assert all(b.phase(k) is P.Slipping for k in range(1, b.k)) and all(em_request(b, k) == 0.0 for k in range(b.k))
    assert b.tcu.last_measurement.degraded_inputs == LIMITS_HEV and b.tcu.last_measurement.valid
    b.run(21)  # the next frames of both come at tick 20: the EM's torque with them
    assert em_request(b, b.k - 1) > 50.0 and b.tcu.last_measurement.degraded_inputs == ()


def test_ice_mode_does_not_read_the_em_limits(open_virtual):
    def frames(b: Bench) -> list:  # what it sent, but the solve time (the CPU's) and the CRC over it
        return [{n: {k: v for k, v in f.items() if k not in ("MpcSolveTime", "CRC")} for n, f in tick.items()}
                for tick in b.log]

    with_them = Bench(open_virtual, mode="ice")
    with_them.run(60)
    without = Bench(open_virtual, mode="ice")  # on the channel after the first one's run: they never cross
    without.run(60, drop=LIMITS_HEV)
    assert frames(with_them) == frames(without)
    assert without.tcu.last_measurement.degraded_inputs == () and without.tcu.last_command.T_m_bound == 0.0


# ------------------------------------------------------------------------------- E2E failures
BAD = {
    "crc": corrupt_crc,
    "dlc": lambda d: d[:7],
}


@pytest.mark.parametrize("kind", sorted(BAD))
@pytest.mark.parametrize("name", ["ECM_Status", "VEH_RoadLoad"])
def test_three_bad_frames_in_a_row_give_safe_state(open_virtual, name, kind):
    """Every frame of the message bad for 3 cycles: CRC errors (the sender's frames gone bad) make the input
    bad; frames of the wrong length, which anyone could send, make nothing bad, but then no valid frame has
    come for the input's timeout: lost, at the same step."""
    b = launched(open_virtual)
    last = b.k - 1
    b.run(3, mangle={name: BAD[kind]})
    assert b.phase(b.k - 1) is P.SafeState and b.phase(b.k - 2) is P.Slipping
    m = b.tcu.last_measurement
    assert m.bad_inputs == ((name,) if kind == "crc" else ()) and m.lost_inputs == (name,)
    assert b.log[-1]["TCU_MotorRequest"]["MotorTorqueRequest"] == 0.0
    print(f"\n{name} {kind} x3: SafeState {b.k - 1 - last} cycles after the last valid frame")


def test_a_frozen_alive_counter_three_times_gives_safe_state(open_virtual):
    b = launched(open_virtual)
    for i in range(3):
        b.tx.counters["ECM_Status"] = (b.tx.counters["ECM_Status"] - 1) & 0xF  # repeat the last counter ...
        ecm = b.values["ECM_Status"]
        b.values["ECM_Status"] = {**ecm, "EngineSpeed": ecm["EngineSpeed"] + 0.5}  # ... on new data
        b.tick()
    assert b.phase(b.k - 1) is P.SafeState and b.tcu.last_measurement.bad_inputs == ("ECM_Status",)
    assert b.tcu.rx.per_message["ECM_Status"].counter == 3


def test_two_bad_frames_are_tolerated(open_virtual):
    b = launched(open_virtual)
    b.run(2, mangle={"ECM_Status": corrupt_crc})
    b.run(20)
    assert all(b.phase(k) is P.Slipping for k in range(b.k))
    assert b.tcu.rx.per_message["ECM_Status"].crc == 2


def test_e2e_detection_does_not_wait_for_the_timeout(open_virtual):
    # with max_bad = 1 the first corrupted frame alone is a fault, well before any timeout
    b = launched(open_virtual, max_bad=1)
    b.tick(mangle={"VEH_RoadLoad": corrupt_crc})
    assert b.phase(b.k - 1) is P.SafeState and b.tcu.last_measurement.lost_inputs == ()
    assert b.tcu.last_measurement.bad_inputs == ("VEH_RoadLoad",)


# ------------------------------------------------------------------------------- recovery
def test_resumed_inputs_recover_to_standby_after_the_settle_interval(open_virtual):
    b = launched(open_virtual)
    b.run(3, mangle={"ECM_Status": corrupt_crc})
    assert b.phase(b.k - 1) is P.SafeState
    b.values["DRV_Request"]["LaunchRequest"] = 0  # the driver lets go
    resume = b.k
    b.run(SETTLE_TICKS + 10)
    standby = b.first(P.Standby, resume)
    print(f"\nrecovery: Standby {standby - resume + 1} valid cycles after the inputs resumed")
    assert SETTLE_TICKS - 1 <= standby - resume <= SETTLE_TICKS + 1  # 0.5 s, not before
    assert all(b.phase(k) is P.SafeState for k in range(resume, standby))
    assert all(b.phase(k) is P.Standby for k in range(standby, b.k))


def test_a_request_held_through_the_fault_waits_for_release_then_a_new_launch(open_virtual):
    b = launched(open_virtual)
    b.run(5, drop=("DRV_Request",))
    assert b.phase(b.k - 1) is P.SafeState
    b.run(2 * SETTLE_TICKS)  # valid again and settled: recovered, but the held request launches nothing
    assert b.phase(b.k - 1) is P.Standby
    b.values["DRV_Request"]["LaunchRequest"] = 0
    b.tick()
    assert b.phase(b.k - 1) is P.Standby
    b.values["DRV_Request"]["LaunchRequest"] = 1
    b.tick()
    assert b.phase(b.k - 1) is P.Slipping


# ------------------------------------------------------------------------------- the trigger
def test_without_speed_frames_the_tcu_steps_on_drv_request_and_goes_to_safe_state(open_virtual):
    b = launched(open_virtual)
    last = b.k - 1
    steps0 = b.tcu.steps
    b.run(20, drop=("VEH_Speeds",))
    # the tick whose speed frame is missing is detected at the next DRV_Request: from then on one
    # answer per tick, on DRV_Request
    assert b.counts[last + 1] == {}
    assert all(b.counts[k] == {n: 1 for n in TX_NAMES} for k in range(last + 2, b.k))
    assert b.tcu.fallback_steps == b.tcu.steps - steps0 == 19
    s = b.first(P.SafeState, last)
    print(f"\nVEH_Speeds lost: SafeState {s - last} cycles after its last frame")
    assert 3 <= s - last <= 6
    assert all(b.phase(k) is P.SafeState for k in range(s, b.k))
    assert b.tcu.last_measurement.lost_inputs == ("VEH_Speeds",)
    assert b.log[-1]["TCU_MotorRequest"]["MotorTorqueRequest"] == 0.0
    b.run(5)  # speed frames back: exactly one step per tick again, no double step
    assert all(b.counts[k] == {n: 1 for n in TX_NAMES} for k in range(b.k - 5, b.k))
    assert b.tcu.fallback_steps == 20


def test_one_missed_speed_frame_costs_one_step_and_no_double_step(open_virtual):
    b = launched(open_virtual)
    steps0 = b.tcu.steps
    b.tick(drop=("VEH_Speeds",))
    b.run(10)
    assert b.counts[-11] == {} and all(c == {n: 1 for n in TX_NAMES} for c in b.counts[-10:])
    assert b.tcu.steps - steps0 == 10 and b.tcu.fallback_steps == 1
    assert all(b.phase(k) is P.Slipping for k in range(b.k - 10, b.k))  # one stale speed: no fault


def test_corrupted_speed_frames_also_fall_back_to_drv_request(open_virtual):
    b = launched(open_virtual)
    b.run(4, mangle={"VEH_Speeds": corrupt_crc})
    assert all(c == {n: 1 for n in TX_NAMES} for c in b.counts[-3:])
    assert b.phase(b.k - 1) is P.SafeState
    assert set(b.tcu.last_measurement.bad_inputs) == {"VEH_Speeds"}


# ------------------------------------------------------------------------------- power-up
def test_actuators_joining_a_tick_late_are_awaited_not_a_fault(open_virtual):
    b = Bench(open_virtual)
    b.values["DRV_Request"]["LaunchRequest"] = 0
    b.tick(only=("VEH_RoadLoad", "DRV_Request", "VEH_Speeds"))  # the plant first, as in real time
    assert b.phase(0) is P.Standby
    assert set(b.tcu.last_measurement.awaiting_inputs) == {"ECM_Status", "CLU_Status", "INV_Status"}
    b.run(5)
    b.values["DRV_Request"]["LaunchRequest"] = 1
    b.run(3)
    assert [b.phase(k) for k in range(b.k)] == [P.Standby] * 6 + [P.Slipping] * 3


def test_an_ecu_that_never_comes_up_is_a_fault_after_the_start_up_window(open_virtual):
    b = Bench(open_virtual)
    n = round(PRM.safe_state.t_startup / 0.01)
    b.run(n + 3, drop=("INV_Status",))
    phases = [b.phase(k) for k in range(b.k)]
    assert phases[:n + 1] == [P.Standby] * (n + 1)  # waiting, launch refused
    assert phases[n + 1:] == [P.SafeState] * 2
    assert b.tcu.last_measurement.awaiting_inputs == ("INV_Status",)


# ------------------------------------------------------------------------------- watchdog
class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


class ScriptedBus:
    """``recv`` on a fake clock: the scripted frames at their times, else the timeout passes."""

    def __init__(self, clock: FakeClock, frames: list[tuple[float, can.Message]]) -> None:
        self.clock, self.frames = clock, frames
        self.calls = 0

    def recv(self, timeout: float | None = None) -> can.Message | None:
        self.calls += 1
        assert timeout is not None and timeout >= 0.0, timeout  # 0: a non-blocking poll
        if self.frames and self.frames[0][0] <= self.clock.t + timeout:
            t, msg = self.frames.pop(0)
            self.clock.t = max(self.clock.t, t)
            return msg
        self.clock.t += timeout
        return None


def plant_frames(ticks, t0: float = 0.0, dt: float = 0.01, tx: Transmitter | None = None
                 ) -> list[tuple[float, can.Message]]:
    """Every plant and actuator frame of ``ticks``, tick k at ``t0 + k dt`` (wall)."""
    tx = tx or Transmitter(CODEC, ORDER)
    out = []
    for k in ticks:
        for name in ORDER:
            fid, data = tx.encode(name, VALUES[name])
            out.append((t0 + k * dt + 1e-4, can.Message(arbitration_id=fid, data=data, is_extended_id=False)))
    return out


def test_watchdog_steps_every_period_when_the_plant_dies_and_goes_to_safe_state(open_virtual):
    period = 0.01
    clock = FakeClock()
    node = TcuNode(open_virtual(), CODEC, TcuController(PRM, "hev", 210.0, plausibility=False))
    # silence first (the watchdog is not armed before the first step), 30 ticks, the plant dies,
    # 0.3 s later it comes back for 10 ticks
    alive, back = range(30, 60), range(90, 100)
    frames = plant_frames(alive) + plant_frames(back)
    steps: list[tuple[float, bool, P, float]] = []

    def on_step(msg, t):
        c = node.last_command
        steps.append((t, msg is None, c.phase, c.T_m_ref))

    bus = ScriptedBus(clock, frames)
    n_wd = serve(node, bus, lambda: clock.t > 1.1 or bus.calls > 10_000, on_step, clock=clock)
    t_first = alive[0] * period
    assert steps[0][0] >= t_first and not steps[0][1]  # nothing ran in the initial silence
    trig = [s for s in steps if not s[1]]
    wd = [s for s in steps if s[1]]
    assert len(trig) == len(alive) + len(back) and n_wd == len(wd)
    t_dead = (alive[-1]) * period + 1e-4  # the last trigger frame
    t_back = back[0] * period + 1e-4
    wd_dead = [s for s in wd if t_dead < s[0] < t_back]
    # first watchdog step WATCHDOG_PERIODS after the last step, then one per period while silent
    assert wd_dead[0][0] == pytest.approx(t_dead + WATCHDOG_PERIODS * period, abs=1e-6)
    gaps = [b[0] - a[0] for a, b in zip(wd_dead, wd_dead[1:])]
    assert all(g == pytest.approx(period, abs=1e-6) for g in gaps)
    assert len(wd_dead) == round((t_back - t_dead) / period) - WATCHDOG_PERIODS
    safe = next(s for s in steps if s[2] is P.SafeState)
    react = (safe[0] - t_dead) / period
    print(f"\nplant died: SafeState {react:.1f} periods (wall) after its last frame, by the watchdog")
    assert safe[1] and react <= 6.0 + 1e-6 and safe[3] == 0.0
    assert all(s[2] is P.SafeState for s in wd_dead[wd_dead.index(safe):])
    t_end = back[-1] * period + 1e-4
    assert not any(s[1] for s in steps if t_back <= s[0] <= t_end)  # back: triggered steps only
    assert sum(s[1] for s in steps if s[0] > t_end) >= 5  # and after it dies again, the watchdog again
    # the TCU clock is steps x period
    assert node.last_measurement.t == pytest.approx((node.steps - 1) * period)


def test_no_watchdog_step_while_the_plant_runs_ahead_of_real_time_as_in_lockstep(open_virtual):
    """Lockstep: 100 ticks in 0.2 s of wall time (5x real time), then the time master pauses for
    0.3 s (a slow node, a restart): the TCU's clock (1 s) is still ahead of the wall clock, nothing
    was missed, no step. Only a pause longer than that lead plus 3 periods is a dead plant."""
    clock, tx = FakeClock(), Transmitter(CODEC, ORDER)
    node = TcuNode(open_virtual(), CODEC, TcuController(PRM, "hev", 210.0, plausibility=False))
    frames = plant_frames(range(100), dt=0.002, tx=tx) + plant_frames(range(100), t0=0.5, dt=0.002, tx=tx)
    wd_times = []
    bus = ScriptedBus(clock, frames)
    serve(node, bus, lambda: clock.t > 3.0 or bus.calls > 10_000,
          lambda m, t: wd_times.append(t) if m is None else None, clock=clock)
    assert node.steps - len(wd_times) == 200
    # the first watchdog step: when the wall clock (origin: the first frame at 0.1 ms) is more than
    # 3 periods past the last step's TCU time (199 x 10 ms), 1.3 s after the last frame
    assert wd_times and min(wd_times) == pytest.approx(1e-4 + (199 + WATCHDOG_PERIODS) * 0.01, abs=1e-6)
    assert node.last_command.phase is P.SafeState  # and then it is a dead plant


@pytest.mark.parametrize("ticked", [True, False], ids=["with its ticks", "without"])
def test_behind_a_master_slower_than_real_time_the_tcu_that_hears_its_ticks_ages_its_inputs_in_ticks(
        open_virtual, ticked):
    """A lockstep master at a third of real time (a tick every 30 ms of wall time: a loaded machine) that
    stops for 1 s after 40 ticks. A TCU on the monotonic clock, not told ``--lockstep``, that hears the
    master's ``HIL_Sync`` before each tick switches to lockstep at the first one: its inputs age in ticks,
    no watchdog step, never SafeState. The same frames without the ticks are a plant three times late:
    its inputs time out on the monotonic clock and the watchdog steps through the pause, SafeState."""
    clock, tx = FakeClock(), Transmitter(CODEC, ORDER + ("HIL_Sync",))
    node = TcuNode(open_virtual(), CODEC, TcuController(PRM, "hev", 210.0, plausibility=False), clock=clock,
                   wall=clock)
    ticks = [(k, k * 0.03 + (1.0 if k >= 40 else 0.0)) for k in range(60)]
    frames = []
    for k, t in ticks:
        if ticked:
            fid, data = tx.encode("HIL_Sync", {"SimTick": k})
            frames.append((t + 5e-5, can.Message(arbitration_id=fid, data=data, is_extended_id=False)))
        frames += plant_frames([k], t0=t - k * 0.01, tx=tx)
    bus = ScriptedBus(clock, _stamped(frames))
    steps = []
    serve(node, bus, lambda: not bus.frames or bus.calls > 10_000,
          lambda m, t: steps.append((m is None, node.last_command.phase)), clock=clock)
    safe = any(p is P.SafeState for _, p in steps)
    watchdog = sum(wd for wd, _ in steps)
    assert node.lockstep is ticked and node.lockstep_since == (0 if ticked else None)
    if ticked:
        assert node.steps == 60 and watchdog == 0 and not safe
    else:
        assert watchdog > 0 and safe


def test_the_tcus_own_scheduling_gap_is_not_a_dead_plant(open_virtual):
    """The TCU process itself is not scheduled for 50 ms while the plant keeps sending: at the
    overdue deadline the frames queued meanwhile are handled first, no watchdog step."""
    clock = FakeClock()
    node = TcuNode(open_virtual(), CODEC, TcuController(PRM, "hev", 210.0, plausibility=False))

    class PausingBus(ScriptedBus):
        paused = False

        def recv(self, timeout=None):
            msg = super().recv(timeout)
            if msg is not None and not self.paused and self.clock.t > 0.2:
                self.paused = True
                self.clock.t += 0.05  # descheduled right after this frame
            return msg

    bus = PausingBus(clock, plant_frames(range(40)))
    wd = []
    serve(node, bus, lambda: clock.t > 0.395 or bus.calls > 10_000,
          lambda m, t: wd.append(t) if m is None else None, clock=clock)
    assert bus.paused and wd == [] and node.steps == 40
    assert node.last_command.phase is not P.SafeState


def send_ticks_in_real_time(plant: can.BusABC, ticks: int) -> float:
    """The plant's and the actuators' frames of ``ticks`` ticks, one tick every 10 ms of wall time, time
    stamped as an interface does; returns the wall time after the last frame."""
    tx = Transmitter(CODEC, ORDER)
    t0 = t_last = time.monotonic()
    for k in range(ticks):
        for name in ORDER:
            fid, data = tx.encode(name, VALUES[name])
            plant.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False, timestamp=time.time()))
        t_last = time.monotonic()
        while time.monotonic() < t0 + (k + 1) * 0.01:
            time.sleep(0.001)
    return t_last


@pytest.mark.realtime
def test_watchdog_in_real_time_on_a_virtual_bus(open_virtual):
    """The real loop in a thread, wall clock: the plant sends 20 ticks and dies; the TCU keeps
    answering about every 10 ms and ends in SafeState with the EM off."""
    plant = open_virtual()
    tcu_bus = open_virtual()
    node = TcuNode(tcu_bus, CODEC, TcuController(PRM, "hev", 210.0, plausibility=False))
    stop = threading.Event()
    times: list[tuple[float, bool]] = []
    th = threading.Thread(target=serve, args=(node, tcu_bus, stop.is_set, lambda m, t: times.append((t, m is None))))
    th.start()
    try:
        t_dead = send_ticks_in_real_time(plant, 20)  # after the last frame
        time.sleep(0.3)
    finally:
        stop.set()
        th.join(5)
    wd = [t for t, w in times if w and t > t_dead]
    assert len(wd) >= 15  # ~27 expected in 0.3 s; loose for a loaded machine
    assert wd[0] - t_dead >= WATCHDOG_PERIODS * 0.01 - 0.005
    assert node.last_command.phase is P.SafeState and node.last_command.T_m_ref == 0.0
    last = {}
    while (msg := plant.recv(0)) is not None:
        last[msg.arbitration_id] = CODEC.db.decode_message(msg.arbitration_id, decode_choices=False, data=bytes(msg.data),
                                                    allow_truncated=True)
    assert last[CODEC.by_name["TCU_EngineRequest"].frame_id]["LaunchPhase"] == int(P.SafeState)
    assert last[CODEC.by_name["TCU_MotorRequest"].frame_id]["MotorTorqueRequest"] == 0.0


# ------------------------------------------------------------------------------- stale inputs in real time
class SlowController:
    """The real controller whose every step costs ``cost_s`` of the fake clock (a slow control law)."""

    def __init__(self, clock: FakeClock, cost_s: float) -> None:
        self.inner = TcuController(PRM, "hev", 210.0, plausibility=False)
        self.clock, self.cost_s = clock, cost_s
        self.mode, self.max_bad, self.period_s, self.limits = "hev", PRM.safe_state.max_bad, 0.01, PRM.limits

    def step(self, meas):
        self.clock.t += self.cost_s
        return self.inner.step(meas)

    def safe_command(self):
        return self.inner.safe_command()


def _stamped(frames):
    """The frames with their time stamp on the (fake) wall clock, as an interface stamps them."""
    for t, msg in frames:
        msg.timestamp = t
    return frames


@pytest.mark.parametrize("cost_ms,real_time,safe", [(25.0, True, True), (25.0, False, False), (2.0, True, False)])
def test_a_tcu_whose_steps_fall_late_sees_its_inputs_age_on_the_monotonic_clock(open_virtual, cost_ms, real_time,
                                                                                 safe):
    """Each step costs 25 ms of a 10 ms period: the plant's frames queue up and the TCU handles each
    ever later. Judged on the monotonic clock (real time) its inputs are soon older than their 3-cycle
    timeout: SafeState. Judged on its step count (lockstep) it would never notice; a 2 ms step is fine."""
    clock = FakeClock()
    ctl = SlowController(clock, cost_ms / 1000.0)
    node = TcuNode(open_virtual(), CODEC, ctl, clock=clock if real_time else None, wall=clock)
    bus = ScriptedBus(clock, _stamped(plant_frames(range(60))))
    serve(node, bus, lambda: not bus.frames or bus.calls > 10_000, clock=clock)  # until every frame is handled
    assert node.steps >= 50
    lost = node.last_measurement.lost_inputs
    assert (ctl.inner.phase is P.SafeState) is safe, lost
    if safe:
        assert "VEH_Speeds" in lost  # the very frame the step ran on was already too old


@pytest.mark.realtime
def test_a_slow_tcu_goes_to_safe_state_in_real_time_on_a_virtual_bus(open_virtual):
    """The real loop in a thread on the wall clock; the plant sends every 10 ms and each TCU step takes
    40 ms: within a few steps the TCU answers with SafeState and the EM off."""
    plant, tcu_bus = open_virtual(), open_virtual()

    class Sleepy(SlowController):
        def step(self, meas):
            time.sleep(self.cost_s)
            return self.inner.step(meas)

    ctl = Sleepy(FakeClock(), 0.04)
    node = TcuNode(tcu_bus, CODEC, ctl, clock=time.monotonic)
    stop = threading.Event()
    th = threading.Thread(target=serve, args=(node, tcu_bus, stop.is_set))
    th.start()
    try:
        send_ticks_in_real_time(plant, 60)
    finally:
        stop.set()
        th.join(5)
    assert node.steps >= 5
    assert node.last_command.phase is P.SafeState and node.last_command.T_m_ref == 0.0
    assert "VEH_Speeds" in node.last_measurement.lost_inputs


@pytest.mark.parametrize("dt,safe", [(0.01, True), (0.002, False)])
def test_a_pause_of_the_tcu_is_lateness_in_real_time_not_in_lockstep(open_virtual, dt, safe):
    """The TCU is not scheduled for 50 ms. In real time (the plant's ticks 10 ms apart on the wall
    clock) the frames it then handles waited 50 ms: its inputs are older than their timeout, SafeState.
    A lockstep master running 5x faster than real time keeps the TCU's step clock ahead of the wall
    clock: the same pause is no lateness (and no watchdog step)."""
    clock = FakeClock()
    node = TcuNode(open_virtual(), CODEC, TcuController(PRM, "hev", 210.0, plausibility=False), clock=clock,
                   wall=clock)

    class PausingBus(ScriptedBus):
        paused = False

        def recv(self, timeout=None):
            msg = super().recv(timeout)
            if msg is not None and not self.paused and node.steps >= 20:
                self.paused = True
                self.clock.t += 0.05  # descheduled right after this frame
            return msg

    frames = _stamped(plant_frames(range(40), dt=dt))
    bus = PausingBus(clock, frames)
    phases = []
    serve(node, bus, lambda: not bus.frames or bus.calls > 10_000,
          lambda m, t: phases.append((m is None, node.last_command.phase)), clock=clock)
    assert bus.paused and not any(wd for wd, _ in phases)
    assert any(p is P.SafeState for _, p in phases) is safe


class GarbledBus(can.BusABC):
    """A bus whose ``recv()`` raises as python-can's ``udp_multicast`` does on a malformed datagram, ``n`` times."""

    def __init__(self, n: int) -> None:
        super().__init__(channel="garbled")
        self.n = n

    def _recv_internal(self, timeout):
        if self.n:
            self.n -= 1
            raise can.CanOperationError("could not unpack a received datagram (13 bytes): extra data")
        if timeout:
            time.sleep(min(timeout, 0.001))
        return None, False

    def send(self, msg, timeout=None) -> None:
        pass


def test_malformed_datagrams_queued_at_start_up_and_later_are_counted_not_raised():
    # CI found the TCU's start-up drain reading the raw bus: a datagram arriving while it set up killed it
    bus = GarbledBus(5)
    node = TcuNode(bus, CODEC, TcuController(PRM, "hev", 210.0, plausibility=False))
    serve(node, bus, lambda: False, max_steps=0)  # the start-up drain only
    assert bus.n == 0 and node.rx.counts.undecodable == 5
    bus.n, calls = 7, iter(range(50))
    serve(node, bus, lambda: next(calls, None) is None)  # the loop as well, until told to stop
    assert bus.n == 0 and node.rx.counts.undecodable == 12
    bus.shutdown()
