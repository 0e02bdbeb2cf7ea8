"""``python -m hil_bench.fault_report``: every fault kind against the TCU, and what it did.

Each case runs the ``paper-2`` launch in HEV mode in lockstep with one fault injected
mid-launch (1.0 s, while the clutch slips and the EM assists), and measures from the
frames as they crossed the bus: when the TCU went to ``SafeState``, when the EM torque
reached 0, when the TCU recovered, and how the launch ended. The tests
(``tests/test_faults.py``) run the same cases and check the documented bounds; this
script prints the README's table from them (``--markdown``) or JSON.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass

from dbc.codec import Codec
from ecu_emulators.faults import parse_fault
from ecu_emulators.params import load_vehicle
from ecu_emulators.scenario import get_scenario
from tcu.params import load_tcu_params

from .launch import LaunchRun

FAULT_AT_S = 1.0


@dataclass(frozen=True)
class FaultCase:
    """One row of the table: a fault and the reaction the bench documents for it."""

    spec: str
    expected: str
    #: the TCU must detect it: SafeState within 3 cycles after the input's timeout (or after
    #: the third bad frame in a row), EM torque to 0
    detected: bool


CASES = (
    FaultCase(f"drop:VEH_Speeds@{FAULT_AT_S}+0.2", "lost input: SafeState, EM 0; Standby after 0.5 s settled", True),
    FaultCase(f"drop:ECM_Status@{FAULT_AT_S}+0.2", "lost input: SafeState, EM 0; Standby after 0.5 s settled", True),
    FaultCase(f"drop:VEH_RoadLoad@{FAULT_AT_S}+0.2", "lost input: SafeState, EM 0; Standby after 0.5 s settled", True),
    FaultCase(f"freeze-counter:ECM_Status@{FAULT_AT_S}+0.2", "3 counter errors in a row: SafeState, EM 0; Standby", True),
    FaultCase(f"corrupt-crc:VEH_Speeds@{FAULT_AT_S}+0.2", "3 CRC errors in a row: SafeState, EM 0; Standby", True),
    FaultCase(f"flip-bits:DRV_Request@{FAULT_AT_S}+0.2,bits=1,seed=1", "3 CRC errors in a row: SafeState, EM 0; Standby", True),
    FaultCase(f"die:ecm@{FAULT_AT_S}+0.3", "ECM silent: SafeState, EM 0; Standby when it is back", True),
    FaultCase(f"delay:ECM_Status@{FAULT_AT_S}+0.5,delay=0.02", "20 ms late: within the timeout, tolerated", False),
    FaultCase(f"delay:ECM_Status@{FAULT_AT_S}+0.5,delay=0.05", "50 ms late: a gap past the timeout, SafeState", True),
    FaultCase(f"noise:ECM_Status.EngineSpeed@{FAULT_AT_S}+1,sigma=3,seed=1", "noisy speed: tolerated by the MPC", False),
    FaultCase(f"stuck:VEH_Speeds.WheelSpeed@{FAULT_AT_S}", "stuck wheel speed: valid frames, undetected", False),
    FaultCase(f"babble:0x001@{FAULT_AT_S}+1,rate=2000", "2000 foreign frames/s: dropped unread, tolerated", False),
)


def run_case(case: FaultCase, vehicle=None, tcu_params=None) -> dict:
    """Run one case; measure the reaction from the frames as they crossed the bus."""
    fault = parse_fault(case.spec, Codec())
    run = LaunchRun(get_scenario("paper-2"), "hev", vehicle or load_vehicle(), tcu_params or load_tcu_params(),
                    faults=(fault,))
    summary = run.run()
    t0, t1 = fault.start_s, fault.start_s + fault.duration_s
    phase = [(t, v["LaunchPhase"]) for t, n, v in run.frames if n == "TCU_EngineRequest"]
    motor = [(t, v["MotorTorqueActual"]) for t, n, v in run.frames if n == "INV_Status"]
    safe = next((t for t, p in phase if t >= t0 and p == 3), None)
    em_zero = next((t for t, m in motor if safe is not None and t >= safe and m < 0.5), None)
    recovered = next((t for t, p in phase if safe is not None and t > safe and p != 3), None)
    ms = lambda t, ref: None if t is None else round(1000.0 * (t - ref), 1)
    return {
        "fault": case.spec,
        "expected": case.expected,
        "detected": safe is not None,
        "safe_state_after_ms": ms(safe, t0),
        "em_zero_after_ms": ms(em_zero, t0),
        "recovered_after_fault_end_ms": ms(recovered, t1) if math.isfinite(t1) else None,
        "lockup_time_s": summary["lockup_time_s"],
        "theta_cm_rise_C": summary["theta_cm_rise_C"],
        "omega_e_min_rad_s": summary["omega_e_min_rad_s"],
        "tcu_rx_dropped": run.tcu.rx.counts.invalid,
        "tcu_unknown_id": run.tcu.rx.counts.unknown_id,
        "bus_unknown_id": run.monitor.rx.counts.unknown_id,
    }


def markdown(rows: list[dict]) -> str:
    f = lambda x: "-" if x is None else f"{x:g}"
    out = ["| fault | documented reaction | SafeState after | EM 0 after | recovered after fault end | lock-up | rise | TCU dropped |",
           "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| `{r['fault']}` | {r['expected']} | {f(r['safe_state_after_ms'])} ms | "
                   f"{f(r['em_zero_after_ms'])} ms | {f(r['recovered_after_fault_end_ms'])} ms | "
                   f"{f(r['lockup_time_s'])} s | {f(r['theta_cm_rise_C'])} K | {r['tcu_rx_dropped']} |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hil_bench.fault_report", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--markdown", action="store_true", help="print the README's Markdown table instead of JSON")
    args = p.parse_args(argv)
    rows = []
    for i, case in enumerate(CASES, 1):
        print(f"[{i}/{len(CASES)}] {case.spec} ...", file=sys.stderr, flush=True)
        rows.append(run_case(case))
    print(markdown(rows) if args.markdown else json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
