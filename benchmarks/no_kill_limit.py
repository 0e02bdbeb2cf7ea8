"""The no-kill limit (issue 12): how far a clutch may close beyond its request before no clutch reaction
saves the engine.

``CLU_Status.ThrowoutPosActual`` is the plant's clutch position as well as what the TCU reads: an
``offset`` of it moves the clutch, at once or ramped in at the clutch actuator's top speed (its lag on a
full-stroke step, x_max / τ_c = 95 mm/s). Each case closes the clutch by OFFSET beyond the request at a
time of the launch where the engine runs nearest to no-kill, for every scenario, mode and control law,
and measures the engine's lowest true speed (``hil_bench.fault_report.run_case``) for:

* the TCU as it is;
* the reference reaction (``hil_bench.fault_report.ClutchOpenedFrom``): the same TCU with the clutch
  request fully open from the first step the fault shows in a frame. No TCU that reads the bus opens it
  earlier, and the clutch then opens only through its actuator's lag;
* the reference a step *before* the fault shows (knowing the future), to see what one cycle is worth.

A launch is counted as a stall below 40 rad/s (the tests' threshold, ``tests/test_faults.py``); for the
stalls, the TCU's reaction is given after the first step the fault shows (0: in that step). Where the
engine is in no danger the TCU need not open at once (``clutch_position`` sees the actuator 50 ms later).
Prints one JSON object on stdout; ``--table`` adds the table of docs/faults.md on stderr. The default grid
(4 offsets x 2 onsets x 7 times x 12 launches, and 2 reference runs more for each stall) takes about
2 min on 2 workers.

    python benchmarks/no_kill_limit.py --table > no_kill_limit.json
"""
from __future__ import annotations

import argparse
import itertools
import multiprocessing
import os
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import emit, format_table, machine  # noqa: E402

from dbc.codec import Codec  # noqa: E402
from ecu_emulators.faults import parse_fault  # noqa: E402
from ecu_emulators.params import load_vehicle  # noqa: E402
from ecu_emulators.scenario import load_scenarios  # noqa: E402
from hil_bench.fault_report import FaultCase, first_shown_s, run_case  # noqa: E402
from hil_bench.sweep.executors import SINGLE_THREADED_BLAS  # noqa: E402
from tcu.params import load_tcu_params  # noqa: E402

OMEGA_STALL = 40.0
OFFSETS = (-2.0, -2.5, -2.75, -3.0)
TIMES = (0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2)


def one(args: tuple) -> dict:
    spec, scenario, mode, law = args
    vehicle, tcu = load_vehicle(), load_tcu_params()
    case, t_show = FaultCase(spec, "", "x"), first_shown_s(spec)
    r = run_case(case, vehicle, tcu, scenario, mode, law)
    row = {"fault": spec, "scenario": scenario, "mode": mode, "controller": law,
           "reaction_after_shown_ms": None if r["reaction_after_ms"] is None
           else round(r["reaction_after_ms"] - 1000.0 * (t_show - parse_fault(spec, Codec()).start_s), 1) + 0.0,
           "omega_e_min_rad_s": r["omega_e_min_rad_s"], "reference_omega_e_min_rad_s": None,
           "reference_a_step_sooner_omega_e_min_rad_s": None}
    if r["omega_e_min_rad_s"] <= OMEGA_STALL:
        row["reference_omega_e_min_rad_s"] = run_case(case, vehicle, tcu, scenario, mode, law,
                                                      open_clutch_at=t_show)["omega_e_min_rad_s"]
        row["reference_a_step_sooner_omega_e_min_rad_s"] = run_case(
            case, vehicle, tcu, scenario, mode, law, open_clutch_at=t_show - tcu.mpc.Ts)["omega_e_min_rad_s"]
    return row


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--offsets", default=",".join(map(str, OFFSETS)), help="clutch offsets, mm (negative: closing)")
    ap.add_argument("--times", default=",".join(map(str, TIMES)), help="fault start times, s")
    ap.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    ap.add_argument("--table", action="store_true", help="also print the table on stderr")
    a = ap.parse_args(argv)
    try:
        offsets = [float(x) for x in a.offsets.split(",")]
        times = [float(x) for x in a.times.split(",")]
    except ValueError as e:
        ap.error(f"--offsets/--times: expected comma-separated numbers ({e})")
    if a.workers < 1:
        ap.error("--workers: expected at least 1")
    v = load_vehicle().clutch_actuator
    top = v.x_max / v.tau_c
    onsets = {"at once": "", f"{top:g} mm/s": f",slew={top:g}"}
    specs = [(f"offset:CLU_Status.ThrowoutPosActual@{t},offset={o}{extra}", onset, o)
             for o, (onset, extra), t in itertools.product(offsets, onsets.items(), times)]
    launches = list(itertools.product([n for n, s in load_scenarios().items() if not s.cycle], ("ice", "hev"), ("mpc", "pi")))
    jobs = [(s, *la) for (s, _, _) in specs for la in launches]
    keys = [(o, onset) for (_, onset, o) in specs for _ in launches]
    rows = []
    for key, value in SINGLE_THREADED_BLAS.items():  # one launch a core (hil_bench/sweep/executors.py)
        os.environ.setdefault(key, value)
    with ProcessPoolExecutor(a.workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        for i, row in enumerate(pool.map(one, jobs), 1):
            rows.append(row)
            if i % 24 == 0 or i == len(jobs):
                print(f"{i}/{len(jobs)} launches", file=sys.stderr, flush=True)
    groups = []
    for o, onset in dict.fromkeys(keys):
        rs = [r for r, k in zip(rows, keys) if k == (o, onset)]
        stalls = [r for r in rs if r["omega_e_min_rad_s"] <= OMEGA_STALL]
        shown = [r["reaction_after_shown_ms"] for r in stalls if r["reaction_after_shown_ms"] is not None]
        groups.append({
            "offset_mm": o, "onset": onset, "launches": len(rs),
            "omega_e_min_rad_s": min(r["omega_e_min_rad_s"] for r in rs),
            "stalls": len(stalls),
            "stalls_the_reference_has_too": sum(r["reference_omega_e_min_rad_s"] <= OMEGA_STALL for r in stalls),
            "stalls_a_step_sooner_saves": sum(r["reference_a_step_sooner_omega_e_min_rad_s"] > OMEGA_STALL
                                              for r in stalls),
            "stalled_laws": sorted({r["controller"] for r in stalls}),
            "stalls_reaction_after_shown_ms_max": max(shown, default=None),
        })
    table = format_table(
        ["offset", "onset", "launches", "omega_e min", "stalls", "reference too", "a step sooner saves", "laws",
         "stalls: reaction after shown"],
        [[f"{g['offset_mm']:g} mm", g["onset"], g["launches"], g["omega_e_min_rad_s"], g["stalls"],
          g["stalls_the_reference_has_too"], g["stalls_a_step_sooner_saves"], ",".join(g["stalled_laws"]) or "-",
          g["stalls_reaction_after_shown_ms_max"]] for g in groups], decimals=[0, 0, 0, 1])
    emit({"machine": machine(), "stall_rad_s": OMEGA_STALL, "times_s": times, "groups": groups, "rows": rows},
         table if a.table else None)
    return 0


if __name__ == "__main__":
    sys.exit(main())
