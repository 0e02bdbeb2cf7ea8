"""Every fault kind against the TCU in lockstep: the documented reaction within its bound, and recovery."""
from __future__ import annotations

import can
import pytest
from cantools.autosar.end_to_end import compute_profile2_crc

from dbc.codec import Codec
from dbc.config import ConfigError
from hil_bench.fault_report import CASES, EM_OFF, SAFE_STATE, run_case, table_row
from ecu_emulators.diag import emulator_dtc_table
from tcu.diag.dtc import TFSLC, load_dtc_table
from ecu_emulators.faults import parse_fault
from hil_bench.launch import LaunchRun
from ecu_emulators.params import load_vehicle
from ecu_emulators.scenario import get_scenario
from tcu.interface import LaunchPhase as P
from tcu.params import load_tcu_params

VEHICLE, TCU = load_vehicle(), load_tcu_params()
CYCLE_MS = 10.0
#: EM request 0 at the reaction, then the inverter's 0.05 s lag from 140 N*m to under 0.5 N*m
EM_LAG_MS = 1000 * 0.05 * 6.0
#: inputs valid again for the settle interval, plus a cycle for the counter to resynchronise
RECOVERY_BOUND_MS = 1000 * TCU.safe_state.t_settle + 5 * CYCLE_MS
EPS_LOCK = TCU.launch.eps_lock
#: a stall: the true crank speed below 40 rad/s (380 rpm), where a diesel no longer fires (idle is
#: 85 rad/s, the no-kill limit 80); the engine ECU's model has no stall of its own, so it is judged here
OMEGA_STALL = 40.0
#: the longest the TCU may stay Locked, its clutch clamped, while the true slip exceeds eps_lock: the
#: locked_slip debounce and a cycle to act
LOCKED_SLIP_BOUND_TICKS = round(TCU.plausibility.locked_debounce / 0.01) + 1
#: the actuator past the cushion spring's full compression, x_stroke - i_lev (g_0 + delta_max)
#: (parameters.md 1.4: 9.5 - 4.5 x 1.8 = 1.4 mm): the clutch clamped with its whole capacity
X_CLAMPED_MM = 1.4


def locked_with_slip_ticks(r) -> int:
    """The longest run of ticks the TCU said Locked with the clutch clamped (CLU_Status) while the
    plant's true slip exceeded eps_lock (while the clutch closes after the decision the engine may flare)."""
    run = longest = 0
    for t, p in r["phases"]:
        clamped = r["x_to"].get(round(t, 6), 9.5) <= X_CLAMPED_MM
        run = run + 1 if p == P.Locked and clamped and abs(r["slip"].get(round(t, 6), 0.0)) > EPS_LOCK else 0
        longest = max(longest, run)
    return longest

DTC_TABLE = load_dtc_table()


@pytest.mark.parametrize("case", CASES, ids=[c.spec.split("@")[0] + ("-" + c.spec.split(",")[-1] if "," in c.spec else "")
                                             for c in CASES])
def test_fault_reaction(case):
    r = run_case(case, VEHICLE, TCU)
    summary = table_row(r)
    if case.detected:
        assert r["detected"], summary
        assert r["reaction_after_ms"] <= case.bound_ms, summary
        if case.by:
            assert set(r["detected_by"]) & set(case.by), summary
        else:
            assert r["detected_by"] == [], summary  # a bus fault, not a plausibility check
    else:
        assert not r["detected"] and r["detected_by"] == [], summary
        assert r["lockup_time_s"] is not None and r["lockup_time_s"] < 3.0, summary
    if case.reaction == SAFE_STATE:
        assert r["safe_state_after_ms"] == r["reaction_after_ms"], summary
        assert r["em_zero_after_ms"] is not None and r["em_zero_after_ms"] <= case.bound_ms + EM_LAG_MS, summary
        if r["recovered_after_fault_end_ms"] is not None or "+" in case.spec.split(",")[0]:
            # Standby t_settle after the last step with anything amiss: the fault's end, or a
            # plausibility fault during the settling (the engine dragged by a held clutch: no-kill)
            assert r["recovered_after_fault_end_ms"] is not None, summary
            assert r["recovered_after_last_fault_ms"] <= RECOVERY_BOUND_MS, summary
    if case.reaction == EM_OFF:
        assert r["safe_state_after_ms"] is None, summary  # degraded, not stopped
        assert r["lockup_time_s"] is not None and r["lockup_time_s"] < 3.0, summary  # as in ICE mode
    assert r["omega_e_min_rad_s"] > OMEGA_STALL, summary  # never a stall
    if r["tcu_lockup_slip_rad_s"] is not None:
        assert abs(r["tcu_lockup_slip_rad_s"]) <= EPS_LOCK, summary  # never locked up with slip
    assert locked_with_slip_ticks(r) <= LOCKED_SLIP_BOUND_TICKS, summary
    # the fault memory as a tester reads it through UDS at the run's end: the documented DTC, with its snapshot
    monitors = {f"0x{d.code:06X}": d.monitor for d in DTC_TABLE.dtcs}
    failed = {monitors[d["code"]] for d in r["dtcs"] if d["status"] & TFSLC}
    if case.detected:
        assert failed & set(case.dtc_monitors), (failed, summary)
        assert all(r["dtc_snapshots"][f"0x{DTC_TABLE.by_monitor()[m].code:06X}"] is not None
                   for m in failed & set(case.dtc_monitors)), summary
    else:  # tolerated: no DTC of a reaction; a bus-security one only for frames the TCU dropped as such
        # (delay:ECM_Status 20 ms: the late frames fail SecOC's freshness window, counted as auth events)
        assert all(m.startswith("security:") for m in failed), (failed, summary)
        assert not failed or summary["tcu_rx_dropped"] > 0, (failed, summary)
    # the emulated ECUs' memories: a fault bit stuck set sets that ECU's documented DTC (its own diagnosis), and
    # nothing else sets any
    ecu_monitors = {f"0x{d.code:06X}": d.monitor for d in emulator_dtc_table(Codec()).dtcs}
    ecu_failed = {ecu_monitors[d["code"]] for found in r["ecu_dtcs"].values() for d in found if d["status"] & TFSLC}
    assert ecu_failed == set(case.ecu_dtc_monitors), (ecu_failed, summary)
    if case.spec.startswith("babble"):
        # every foreign frame was on the bus; the TCU's acceptance filter (inproc applies it on delivery,
        # as a CAN controller does) kept them all out of its receive path
        assert r["bus_unknown_id"] >= 2000 - 50 and r["tcu_unknown_id"] == 0


def test_the_em_off_degraded_mode_never_asks_the_em_again_in_that_launch():
    case = next(c for c in CASES if c.spec.startswith("stuck:INV_Status.InverterFault"))
    fault = parse_fault(case.spec, Codec())
    run = LaunchRun(get_scenario("paper-2"), "hev", VEHICLE, TCU, faults=(fault,))
    run.run()
    after = [(t, v) for t, n, v in run.frames if n == "TCU_MotorRequest" and t >= fault.start_s]
    before = [v for t, n, v in run.frames if n == "TCU_MotorRequest" and fault.start_s - 0.2 <= t < fault.start_s]
    assert max(v["MotorTorqueRequest"] for v in before) > 50.0  # the EM was assisting
    assert all(v["MotorTorqueRequest"] == 0.0 and v["MotorEnable"] == 0 for _, v in after)
    phases = {v["LaunchPhase"] for t, n, v in run.frames if n == "TCU_EngineRequest" and t >= fault.start_s}
    assert P.SafeState not in phases and P.Locked in phases


def _spoofer(kind: str, codec: Codec):
    """A rogue node: after each real TCU_MotorRequest, a copy asking for 140 N*m, with a wrong CRC
    or with the real frame's (now stale) counter and a correct CRC."""
    spec = codec.by_name["TCU_MotorRequest"]

    class Spoofer:
        bus: can.BusABC
        sent = 0

        def poll(self):
            n = 0
            while (msg := self.bus.recv(0.0)) is not None:
                n += 1
                if msg.arbitration_id != spec.frame_id:
                    continue
                counter = msg.data[1] & 0xF
                raw = bytearray(codec.encode("TCU_MotorRequest", {"MotorTorqueRequest": 140.0, "MotorEnable": 1},
                                             counter))
                if kind == "crc":
                    raw[0] ^= 0xA5
                else:
                    raw[0] = compute_profile2_crc(bytes(raw), spec.data_id)
                self.bus.send(can.Message(arbitration_id=spec.frame_id, data=bytes(raw), is_extended_id=False))
                self.sent += 1
            return n

    return Spoofer()


@pytest.mark.parametrize("kind", ["crc", "stale-counter"])
def test_spoofed_motor_request_never_moves_the_em_in_ice_mode_even_without_secoc(kind):
    """E2E alone (--no-secoc) catches these two naive spoofs; a spoofer that follows the counter is
    SecOC's (tests/test_attacks.py)."""
    spoofer = _spoofer(kind, Codec())

    def attach(bus):
        spoofer.bus = bus
        return spoofer

    run = LaunchRun(get_scenario("paper-2"), "ice", VEHICLE, TCU, extra_nodes=(attach,), keys=None)
    summary = run.run()
    assert spoofer.sent >= 390
    motor = [v["MotorTorqueActual"] for _, n, v in run.frames if n == "INV_Status"]
    assert max(motor) == 0.0
    inv = run.nodes["inverter"].rx.per_message["TCU_MotorRequest"]
    assert (inv.crc if kind == "crc" else inv.counter) >= spoofer.sent - 2
    # the TCU sees its own id sent by another node, but no frame its receiver takes (a wrong CRC, or the alive
    # counter of the frame it sent last): counted by kind, no masquerade, and the launch goes on (before issue
    # 24 a masquerade each: SafeState for as long as it lasted, no lock-up)
    fid = Codec().by_name["TCU_MotorRequest"].frame_id
    assert run.tcu.events.get((fid, "crc" if kind == "crc" else "counter"), 0) >= spoofer.sent - 2
    assert not run.tcu.masquerades and 3 not in {v["LaunchPhase"] for _, n, v in run.frames if n == "TCU_EngineRequest"}
    assert summary["lockup_time_s"] is not None


def test_flood_of_foreign_frames_keeps_every_tcu_deadline_in_lockstep():
    run = LaunchRun(get_scenario("paper-2"), "hev", VEHICLE, TCU, faults=(parse_fault("babble:0x001@0+4", Codec()),))
    summary = run.run()
    assert run.tcu.steps == 400  # one control step every 10 ms tick, none skipped
    assert run.monitor.rx.counts.unknown_id >= 8000 - 50  # 2000 foreign frames per second on the bus
    assert run.tcu.rx.counts.unknown_id == 0  # filtered out before the TCU's receive path
    assert summary["lockup_time_s"] is not None and summary["theta_cm_rise_C"] < 25.0


def test_an_offset_ramped_in_at_a_slew_rate_moves_the_signal_no_faster():
    ramp = parse_fault("offset:CLU_Status.ThrowoutPosActual@1.0,offset=-3,slew=95", Codec())
    assert [round(ramp.offset_at(t), 6) for t in (1.0, 1.01, 1.02, 1.03, 1.04, 2.0)] == [0.0, -0.95, -1.9, -2.85, -3.0,
                                                                                         -3.0]
    assert parse_fault("offset:CLU_Status.ThrowoutPosActual@1.0,offset=-3", Codec()).offset_at(1.0) == -3.0
    with pytest.raises(ConfigError, match="option slew=0: expected a slew rate > 0"):
        parse_fault("offset:CLU_Status.ThrowoutPosActual@1.0,offset=-3,slew=0", Codec())
    # on the bus: the actuator's actual (the plant's clutch position) leaves the healthy launch's by the ramp
    x = {}
    for name, faults in (("healthy", ()), ("ramp", (ramp,))):
        run = LaunchRun(get_scenario("paper-1"), "ice", VEHICLE, TCU, faults=faults, duration_s=1.03)
        run.run()
        x[name] = {round(t, 2): v["ThrowoutPosActual"] for t, n, v in run.frames if n == "CLU_Status"}
    assert [round(x["ramp"][t] - x["healthy"][t], 2) for t in (0.99, 1.0, 1.01)] == [0.0, 0.0, -0.95]


@pytest.mark.parametrize("scenario", ["paper-1", "paper-2"])
@pytest.mark.parametrize("kind", ["drop", "corrupt-crc"])
@pytest.mark.slow
def test_safe_state_never_lets_the_engine_below_no_kill_for_want_of_its_speed(scenario, kind):
    """Issue 24: with ECM_Status lost or bad mid-launch, SafeState took the pedal to 0 and held (uphill) or opened
    (flat) the clutch: the clutch dragged the idling engine down, to 63 rad/s under the PI law (12 of 80 such runs
    below the 80 rad/s no-kill limit). Now the clutch is opened and the engine keeps its torque request until
    the clutch has passed its kiss point: the plant's true crank speed stays at or above no-kill, every mode and
    law, the fault at any time of the slipping phase."""
    no_kill = TCU.limits.omega_e_min
    worst = []
    for mode in ("ice", "hev"):
        for law in ("mpc", "pi"):
            for t0 in (0.6, 0.8, 1.0, 1.2, 1.5):
                run = LaunchRun(get_scenario(scenario), mode, VEHICLE, TCU, controller=law,
                                faults=(parse_fault(f"{kind}:ECM_Status@{t0}+0.3", Codec()),))
                s = run.run()
                assert any(c.phase == P.SafeState for c in run.commands), (mode, law, t0)
                worst.append((s["omega_e_min_rad_s"], mode, law, t0))
    assert min(worst)[0] >= no_kill, min(worst)
    print(f"\n{scenario} {kind}:ECM_Status: omega_e min {min(worst)}")


def test_a_plant_dead_from_the_start_is_a_run_without_a_launch_not_a_crash():
    """The TCU never steps (no VEH_Speeds, no DRV_Request): the run records no command and ends, not launched."""
    run = LaunchRun(get_scenario("paper-2"), "hev", VEHICLE, TCU, faults=(parse_fault("die:plant", Codec()),),
                    duration_s=0.5)
    summary = run.run()
    assert run.commands and all(c is None for c in run.commands)
    assert summary["lockup_time_s"] is None
    assert not any(n.startswith("TCU_") for _, n, _ in run.frames)
