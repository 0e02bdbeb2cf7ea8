"""``python -m hil_bench.fault_report``: every fault kind and every attack against the bench, and what it did.

Each fault case runs the ``paper-2`` launch in HEV mode in lockstep with one fault injected
mid-launch (1.0 s, while the clutch slips and the EM assists), and measures from the
frames as they crossed the bus: when the TCU reacted (SafeState, or the EM disabled), when
the EM torque reached 0, when the TCU recovered, how the launch ended, the engine's lowest
true speed and the true slip when the TCU declared lock-up; the TCU's own commands say which
check detected it (:mod:`tcu.control.plausibility`). Each attack case
(:data:`hil_bench.attacks.ATTACKS`) runs the launch with a rogue node on the bus and measures
what the nodes accepted and rejected. The tests (``tests/test_faults.py``, ``tests/test_attacks.py``)
run the same cases and check the documented bounds and reactions; this script prints docs/faults.md's
two tables from them (``--markdown``) or JSON.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass, replace

from dbc.codec import Codec
from ecu_emulators.diag import emulator_dtc_table
from ecu_emulators.faults import parse_fault
from ecu_emulators.params import load_vehicle
from ecu_emulators.scenario import get_scenario
from tcu.interface import Controller, LaunchPhase, TcuCommand, TcuMeasurement
from tcu.params import load_tcu_params

from tcu.diag.dtc import TFSLC

from .attacks import ATTACKS, run_attack
from .diag import dtc_cell, udsoncan_available
from .launch import LaunchRun

FAULT_AT_S = 1.0
#: what the TCU is expected to do: go to SafeState, switch the EM off and go on, or nothing
SAFE_STATE, EM_OFF, NONE = "safe_state", "em_off", "none"
#: the E2E and timeout faults: 3 missed cycles (or 3 bad frames in a row), then 3 cycles more
BUS_BOUND_MS = 60.0
#: an actuator stuck where it is cannot be told from one that follows until its request moves away
#: from the stuck value by more than the band: at the latest when the launch ends (lock-up ~1.7 s after
#: the fault: the clutch request goes to 0 mm, the EM's is ramped out)
STUCK_BOUND_MS = 2000.0
#: one control step, ms
CYCLE_MS = 10.0
#: BMS_Status's cycle time and timeout (GenMsgCycleTime, RxTimeoutCycles x it), ms: a lie shows at its next frame
_BMS = Codec().by_name["BMS_Status"]
BMS_CYCLE_MS, BMS_TIMEOUT_MS = 1000.0 * _BMS.cycle_time_s, 1000.0 * _BMS.timeout_s


@dataclass(frozen=True)
class FaultCase:
    """One row of the table: a fault and the reaction the bench documents for it.

    :param reaction: :data:`SAFE_STATE`, :data:`EM_OFF` or :data:`NONE` (tolerated).
    :param bound_ms: the documented detection bound, from the fault's start, ms.
    :param by: the plausibility checks expected to detect it (one of them among the first step's
        faults); empty for a bus fault (E2E or timeout).
    :param sets: the monitors (:mod:`tcu.diag.dtc`) of which one at least must set its DTC, for a bus fault;
        a plausibility fault's are its ``by`` checks' (:attr:`dtc_monitors`).
    """

    spec: str
    expected: str
    reaction: str
    bound_ms: float = BUS_BOUND_MS
    by: tuple[str, ...] = ()
    sets: tuple[str, ...] = ()

    @property
    def detected(self) -> bool:
        return self.reaction != NONE

    @property
    def dtc_monitors(self) -> tuple[str, ...]:
        """The monitors whose DTC the fault is documented to set (one of them at least); none for a tolerated one."""
        return self.sets + tuple(f"plausibility:{b}" for b in self.by)

    @property
    def ecu_dtc_monitors(self) -> tuple[str, ...]:
        """The emulated ECU's monitors (``ecu_emulators/data/dtcs.toml``) whose DTC the fault sets: a fault bit
        stuck set (the ECU's own diagnosis failing); none for every other fault."""
        fault = parse_fault(self.spec, Codec())
        monitor = f"fault_bit:{fault.target}"
        if fault.kind == "stuck" and fault.params.get("value", 0.0) >= 0.5 and monitor in _ECU_MONITORS:
            return (monitor,)
        return ()


#: the emulated ECUs' DTC monitors (their fault bits)
_ECU_MONITORS = frozenset(d.monitor for d in emulator_dtc_table(Codec()).dtcs)

F = FAULT_AT_S
CASES = (
    FaultCase(f"drop:VEH_Speeds@{F}+0.2", "lost input: SafeState, EM 0; Standby after 0.5 s settled", SAFE_STATE,
              sets=("timeout:VEH_Speeds",)),
    FaultCase(f"drop:ECM_Status@{F}+0.2", "lost input: SafeState, EM 0; Standby after 0.5 s settled", SAFE_STATE,
              sets=("timeout:ECM_Status",)),
    FaultCase(f"drop:VEH_RoadLoad@{F}+0.2", "lost input: SafeState, EM 0; Standby after 0.5 s settled", SAFE_STATE,
              sets=("timeout:VEH_RoadLoad",)),
    FaultCase(f"freeze-counter:ECM_Status@{F}+0.2", "3 counter errors in a row: SafeState, EM 0; Standby", SAFE_STATE,
              sets=("e2e_bad:ECM_Status",)),
    FaultCase(f"corrupt-crc:VEH_Speeds@{F}+0.2", "3 CRC errors in a row: SafeState, EM 0; Standby", SAFE_STATE,
              sets=("e2e_bad:VEH_Speeds",)),
    FaultCase(f"flip-bits:DRV_Request@{F}+0.2,bits=1,seed=1", "3 CRC errors in a row: SafeState, EM 0; Standby",
              SAFE_STATE, sets=("e2e_bad:DRV_Request",)),
    FaultCase(f"die:ecm@{F}+0.3", "ECM silent: SafeState, EM 0; Standby when it is back", SAFE_STATE,
              sets=("timeout:ECM_Status",)),
    FaultCase(f"delay:ECM_Status@{F}+0.5,delay=0.02", "20 ms late: within the timeout, tolerated", NONE),
    FaultCase(f"delay:ECM_Status@{F}+0.5,delay=0.05", "50 ms late: a gap past the timeout, SafeState", SAFE_STATE,
              sets=("timeout:ECM_Status",)),
    FaultCase(f"noise:ECM_Status.EngineSpeed@{F}+1,sigma=3,seed=1", "noisy engine speed (3 rad/s): within the "
              "acceleration band, tolerated", NONE),
    FaultCase(f"babble:0x001@{F}+1,rate=2000", "2000 foreign frames/s: dropped unread, tolerated", NONE),
    # -- what a valid frame can still lie about (issue 12)
    FaultCase(f"stuck:INV_Status.InverterFault@{F},value=1", "inverter fault bit: EM 0 and disabled at once, the "
              "launch goes on as ICE to lock-up", EM_OFF, 10.0, ("inverter_fault",)),
    FaultCase(f"stuck:CLU_Status.ActuatorFault@{F},value=1", "clutch actuator fault bit: SafeState at once",
              SAFE_STATE, 10.0, ("actuator_fault",)),
    FaultCase(f"stuck:VEH_Speeds.WheelSpeed@{F}", "stuck wheel speed: omega_c != r1 rd omega_w, SafeState, no "
              "false lock-up", SAFE_STATE, 100.0, ("gear_speeds",)),
    FaultCase(f"stuck:VEH_Speeds.ClutchSpeed@{F}", "stuck clutch speed: out of gear, SafeState", SAFE_STATE, 100.0,
              ("gear_speeds",)),
    FaultCase(f"stuck:VEH_Speeds.WheelSpeed@{F},value=40", "wheel speed spoofed to 40 rad/s: out of gear at once, "
              "SafeState", SAFE_STATE, 40.0, ("gear_speeds",)),
    FaultCase(f"offset:VEH_Speeds.ClutchSpeed@{F},offset=-8", "clutch speed 8 rad/s low: out of gear, SafeState",
              SAFE_STATE, 40.0, ("gear_speeds",)),
    FaultCase(f"stuck:VEH_Speeds.VehicleSpeed@{F}", "stuck vehicle speed: against 3.6 R_w omega_w, SafeState",
              SAFE_STATE, 300.0, ("vehicle_speed",)),
    FaultCase(f"stuck:ECM_Status.EngineSpeed@{F}", "stuck engine speed: unchanged while the clutch slips, or the "
              "torques move the engine; SafeState, clutch opened (no over-speed)", SAFE_STATE, 250.0,  # frozen_debounce 0.2 s
              ("engine_speed_frozen", "engine_acceleration")),
    FaultCase(f"stuck:ECM_Status.EngineSpeed@{F},value=510", "engine speed above 500 rad/s: over-speed, pedal to 0 "
              "(SafeState)", SAFE_STATE, 20.0, ("engine_overspeed",)),
    FaultCase(f"offset:CLU_Status.ThrowoutPosActual@{F},offset=-2.5", "clutch clamps 2.5 mm further than asked: eq. "
              "(1) with its position sees the engine fall towards no-kill in the step it arrives, clutch opened",
              SAFE_STATE, 10.0,
              ("engine_underspeed", "clutch_position")),
    FaultCase(f"stuck:CLU_Status.ThrowoutPosActual@{F},value=9.5", "clutch actuator stuck open: does not follow "
              "its request, SafeState", SAFE_STATE, 60.0, ("clutch_position",)),
    FaultCase(f"stuck:CLU_Status.ThrowoutPosActual@{F}", "clutch actuator stuck where it is: SafeState once the "
              "request moves away, before lock-up", SAFE_STATE, STUCK_BOUND_MS, ("clutch_position",)),
    FaultCase(f"stuck:INV_Status.MotorTorqueActual@{F},value=0", "EM gives nothing: EM off, the launch goes on to "
              "lock-up", EM_OFF, 40.0, ("motor_torque",)),
    FaultCase(f"stuck:INV_Status.MotorTorqueActual@{F}", "EM stuck where it is: EM off once the request moves "
              "away, the launch goes on to lock-up", EM_OFF, STUCK_BOUND_MS, ("motor_torque",)),
    FaultCase(f"stuck:ECM_Status.EngineTorqueActual@{F}", "engine torque stuck where it is: SafeState once the "
              "pedal request moves away", SAFE_STATE, STUCK_BOUND_MS, ("engine_torque",)),
    # -- the 48 V battery and the EM's limits (issue 21): each a lie of a valid frame, the EM off for the launch
    FaultCase(f"stuck:BMS_Status.BmsFault@{F},value=1", "BMS fault bit: EM 0 and disabled at its frame, the launch "
              "goes on as ICE", EM_OFF, BMS_CYCLE_MS, ("bms_fault",)),
    FaultCase(f"die:bms@{F}", "BMS silent: its status lost after its timeout (300 ms) is a BMS fault (the DBC's "
              "SafeValue), EM off", EM_OFF, BMS_TIMEOUT_MS + BMS_CYCLE_MS, ("bms_fault",)),
    FaultCase(f"stuck:INV_Status.DcCurrent@{F},value=0", "DC current 0 while the EM drives: against T_m omega_m / "
              "(eta V), EM off", EM_OFF, 40.0, ("dc_current",)),
    FaultCase(f"offset:BMS_Status.StateOfCharge@{F},offset=5", "SOC 5 % high: its change against the integrated "
              "current, EM off", EM_OFF, BMS_CYCLE_MS + 200.0 + CYCLE_MS, ("state_of_charge",)),
    FaultCase(f"stuck:BMS_Status.StateOfCharge@{F}", "SOC stuck: EM off once the integrated current says it moved by "
              "more than the band (0.5 % + 25 %)", EM_OFF, STUCK_BOUND_MS, ("state_of_charge",)),
    FaultCase(f"offset:BMS_Status.PackVoltage@{F},offset=-5", "pack voltage 5 V low: against OCV(SOC) - I R_i, EM "
              "off", EM_OFF, BMS_CYCLE_MS + 200.0 + CYCLE_MS, ("pack_voltage",)),
)


#: the per-frame series :func:`run_case` returns beside its figures (for checks on the whole run)
SERIES = ("phases", "slip", "omega_e", "x_to")


def table_row(r: dict) -> dict:
    """A :func:`run_case` result without its per-frame :data:`SERIES`: the table's row."""
    return {k: v for k, v in r.items() if k not in SERIES}


class ClutchOpenedFrom:
    """A reference reaction to compare the TCU's with: the TCU as it is, with its clutch request fully
    open from ``t_s`` on (the first step a fault shows in the frames, :func:`first_shown_s`), whatever
    its checks say. A TCU that reads the bus cannot open the clutch earlier, and the clutch then opens
    only as fast as its actuator: where this reference stalls the engine, no clutch reaction saves it."""

    def __init__(self, controller: Controller, t_s: float, x_open_mm: float) -> None:
        self._controller, self._t_s, self._x_open = controller, t_s, x_open_mm

    def step(self, meas: TcuMeasurement) -> TcuCommand:
        cmd = self._controller.step(meas)
        return replace(cmd, x_to_ref_mm=self._x_open) if meas.t >= self._t_s - 1e-6 else cmd

    def __getattr__(self, name: str):
        return getattr(self._controller, name)


def first_shown_s(spec: str) -> float:
    """The first step at which the fault ``spec`` shows in a frame, s: its start, or its message's next
    cycle for an offset ramped in at ``slew`` (:meth:`~ecu_emulators.faults.Fault.offset_at`: zero at the
    start)."""
    codec = Codec()
    fault = parse_fault(spec, codec)
    if fault.kind == "offset" and fault.offset_at(fault.start_s) == 0.0:
        return fault.start_s + codec.by_name[fault.message].cycle_time_s
    return fault.start_s


def run_case(case: FaultCase, vehicle=None, tcu_params=None, scenario: str = "paper-2", mode: str = "hev",
             controller: str = "mpc", open_clutch_at: float | None = None) -> dict:
    """Run one case (the table's launch, or ``scenario`` in ``mode`` with the TCU's law ``controller``);
    measure the reaction from the frames as they crossed the bus.

    :param open_clutch_at: run the reference reaction :class:`ClutchOpenedFrom` from this time, s,
        instead of the TCU as it is.
    """
    fault = parse_fault(case.spec, Codec())
    tcu_params = tcu_params or load_tcu_params()
    x_open = tcu_params.clutch_model.x_stroke
    wrap = None if open_clutch_at is None else (lambda c: ClutchOpenedFrom(c, open_clutch_at, x_open))
    run = LaunchRun(get_scenario(scenario), mode, vehicle or load_vehicle(), tcu_params,
                    faults=(fault,), controller=controller, wrap_controller=wrap, read_dtcs=udsoncan_available())
    summary = run.run()
    t0, t1 = fault.start_s, fault.start_s + fault.duration_s
    phase = [(t, v["LaunchPhase"]) for t, n, v in run.frames if n == "TCU_EngineRequest"]
    motor = [(t, v["MotorTorqueActual"]) for t, n, v in run.frames if n == "INV_Status"]
    slip = {round(t, 6): v["SlipSpeed"] for t, n, v in run.frames if n == "HIL_ClutchTorque"}
    omega_e = {round(t, 6): v["CrankSpeed"] for t, n, v in run.frames if n == "HIL_EngineShaft"}
    x_to = {round(t, 6): v["ThrowoutPosActual"] for t, n, v in run.frames if n == "CLU_Status"}
    safe = next((t for t, p in phase if t >= t0 and p == LaunchPhase.SafeState), None)
    cmds = [(k * 0.01, c) for k, c in enumerate(run.commands)]
    # the EM off for the launch: the TCU's degraded mode (its bus frames then ask 0 N*m, disabled)
    em_off = next((t for t, c in cmds if t >= t0 - 1e-9 and c.em_inhibited), None)
    reacted = min((t for t in (safe, em_off) if t is not None), default=None)
    em_zero = next((t for t, m in motor if reacted is not None and t >= reacted and m < 0.5), None)
    recovered = next((t for t, p in phase if safe is not None and t > safe and p != LaunchPhase.SafeState), None)
    by = next((c.plausibility_faults for t, c in cmds if reacted is not None and abs(t - reacted) < 1e-6), ())
    # the last step before the recovery with something amiss (a bus fault or a plausibility fault)
    amiss = max((t for t, c in cmds if (c.plausibility_faults or c.invalid_inputs)
                 and (recovered is None or t < recovered)), default=None)
    locked = next((t for t, p in phase if p == LaunchPhase.Locked), None)
    ms = lambda t, ref: None if t is None else round(1000.0 * (t - ref), 1)  # noqa: E731
    return {
        "fault": case.spec,
        "expected": case.expected,
        "detected": reacted is not None,
        "detected_by": list(by),
        "safe_state_after_ms": ms(safe, t0),
        "em_off_after_ms": ms(em_off, t0),
        "reaction_after_ms": ms(reacted, t0),
        "em_zero_after_ms": ms(em_zero, t0),
        "recovered_after_fault_end_ms": ms(recovered, t1) if math.isfinite(t1) else None,
        "recovered_after_last_fault_ms": ms(recovered, amiss) if amiss is not None else None,
        "lockup_time_s": summary["lockup_time_s"],
        "tcu_lockup_slip_rad_s": None if locked is None else slip.get(round(locked, 6)),
        "locked_slip_max_rad_s": max((abs(slip.get(round(t, 6), 0.0)) for t, p in phase if p == LaunchPhase.Locked),
                                     default=None),
        "theta_cm_rise_C": summary["theta_cm_rise_C"],
        "omega_e_min_rad_s": summary["omega_e_min_rad_s"],
        # the DTCs a tester read through UDS at the run's end (None without udsoncan), and the snapshot of each
        "dtcs": summary.get("dtcs"),
        # and each emulated ECU's (its fault bits' DTCs), by DBC node
        "ecu_dtcs": summary.get("ecu_dtcs"),
        "dtc_snapshots": {f"0x{c:06X}": run.tcu.dtcs.records[c].snapshot for c, _ in run.tcu.dtcs.matching(TFSLC)},
        "tcu_rx_dropped": run.tcu.rx.counts.invalid,
        "tcu_unknown_id": run.tcu.rx.counts.unknown_id,
        "bus_unknown_id": run.monitor.rx.counts.unknown_id,
        "phases": phase,
        "slip": slip,
        "omega_e": omega_e,
        "x_to": x_to,
    }


def markdown(rows: list[dict]) -> str:
    f = lambda x: "-" if x is None else f"{x:g}"  # noqa: E731
    out = ["| fault | documented reaction | detected by | reaction after | EM 0 after | recovered after fault end "
           "| lock-up | slip at TCU lock-up | ω_e min | rise | TCU dropped | DTCs (UDS) |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        by = ", ".join(r["detected_by"]) or ("bus (E2E/timeout)" if r["detected"] else "-")
        dtcs = "not read" if r["dtcs"] is None else dtc_cell(r) or "-"
        out.append(f"| `{r['fault']}` | {r['expected']} | {by} | {f(r['reaction_after_ms'])} ms | "
                   f"{f(r['em_zero_after_ms'])} ms | {f(r['recovered_after_fault_end_ms'])} ms | "
                   f"{f(r['lockup_time_s'])} s | {f(r['tcu_lockup_slip_rad_s'])} rad/s | "
                   f"{f(r['omega_e_min_rad_s'])} rad/s | {f(r['theta_cm_rise_C'])} K | {r['tcu_rx_dropped']} | {dtcs} |")
    return "\n".join(out)


def attack_markdown(rows: list[dict]) -> str:
    """The attack table of docs/security.md."""
    f = lambda x, unit="": "-" if x is None else f"{x:g}{unit}"
    out = ["| attack | documented reaction | rejected, by kind | TCU SafeState | EM max while attacked | "
           "ω_e while attacked | lock-up | rise |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r["error"] is not None:
            out.append(f"| {r['attack']} | {r['expected']} | run stopped: *{r['error']}* | - | - | - | - | - |")
            continue
        rejected = ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in r["rejected"].items()) or "-"
        out.append(f"| {r['attack']} | {r['expected']} | {rejected} | {'yes' if r['safe_state'] else 'no'} | "
                   f"{f(r['em_max_nm'], ' N·m')} | {r['omega_e_min_rad_s']:g}-{r['omega_e_max_rad_s']:g} rad/s | "
                   f"{f(r['lockup_time_s'], ' s')} | {f(r['theta_cm_rise_C'], ' K')} |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hil_bench.fault_report", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--markdown", action="store_true",
                   help="print the Markdown tables of docs/faults.md and docs/security.md instead of JSON")
    args = p.parse_args(argv)
    rows, attacks = [], []
    for i, case in enumerate(CASES, 1):
        print(f"[{i}/{len(CASES) + len(ATTACKS)}] {case.spec} ...", file=sys.stderr, flush=True)
        rows.append(table_row(run_case(case)))
    for i, attack in enumerate(ATTACKS, len(CASES) + 1):
        print(f"[{i}/{len(CASES) + len(ATTACKS)}] {attack.name} ...", file=sys.stderr, flush=True)
        r = run_attack(attack)
        r.pop("summary", None)
        attacks.append(r)
    if args.markdown:
        print(markdown(rows) + "\n\n" + attack_markdown(attacks))
    else:
        print(json.dumps({"faults": rows, "attacks": attacks}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
