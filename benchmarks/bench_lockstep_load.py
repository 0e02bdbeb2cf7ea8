"""Lockstep across processes on a loaded machine: does it still give the in-process result?

Starts ``--hogs`` CPU hogs (``while True: pass`` processes; 6 on 2 cores is a load of ~8), then, inside a
private network namespace (the script re-runs itself under ``unshare -n`` and refuses to send multicast
unless ``lo`` is its only interface, as ``bench_realtime.py``), runs the two-process flow of the README
``--runs`` times: ``tcu`` (not told ``--lockstep``: it hears the master's ticks) and ``python -m
ecu_emulators --lockstep --json``, over ``udp_multicast``. Each run's summary is compared with the
in-process run of the same scenario (``hil_bench.launch.LaunchRun``) key by key; the table gives lock-up
time, rise, whether all keys are equal, the TCU's watchdog steps and SafeStates, and the wall time of the
run (how far below real time the master was pushed). Prints one JSON object (``--table``: and a table).
Needs ``unshare`` and ``ip`` and the right to create a network namespace.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import emit, format_table, machine
from bench_realtime import GROUP, _netns_setup, rerun_in_netns


def run_inside(args) -> int:
    from ecu_emulators.params import load_vehicle
    from ecu_emulators.scenario import get_scenario
    from hil_bench.launch import LaunchRun
    from tcu.params import load_tcu_params

    _netns_setup()
    sc = get_scenario(args.scenario)
    inproc = LaunchRun(sc, args.mode, load_vehicle(), load_tcu_params()).run()
    env = {**os.environ, "RERUN_TELEMETRY_ENABLED": "false"}
    bus = ["-i", "udp_multicast", "-c", GROUP]
    py = sys.executable
    runs = []
    for k in range(args.runs):
        with tempfile.TemporaryDirectory() as d:
            tcu_err = Path(d, "tcu.err")
            with tcu_err.open("w") as err:
                tcu = subprocess.Popen([py, "-m", "tcu", *bus, "--mode", args.mode, "--theta-0",
                                        f"{sc.theta_0_C:g}"], stderr=err, env=env, cwd=d)
            t0 = time.monotonic()
            emu = subprocess.run([py, "-m", "ecu_emulators", *bus, "--scenario", sc.name, "--lockstep", "--json",
                                  "emu.json"], capture_output=True, text=True, env=env, cwd=d)
            wall = time.monotonic() - t0
            tcu.terminate()
            tcu.wait(30)
            text = tcu_err.read_text()
            doc = json.loads(Path(d, "emu.json").read_text()) if Path(d, "emu.json").exists() else {"runs": [{}]}
        (across,) = doc["runs"] or [{}]
        same = {k_: v for k_, v in across.items() if k_ != "mode"} == {k_: v for k_, v in inproc.items() if k_ != "mode"}
        wd = re.search(r"tcu: \d+ control steps \(\d+ on DRV_Request, (\d+) by the watchdog\)", text)
        runs.append({"run": k + 1, "status": emu.returncode, "equal": same, "lockup_time_s": across.get("lockup_time_s"),
                     "theta_cm_rise_C": across.get("theta_cm_rise_C"), "wall_s": round(wall, 2),
                     "tcu_heard_ticks": "tcu: lockstep: an authentic HIL_Sync after 0 steps" in text,
                     "watchdog_steps": int(wd.group(1)) if wd else None,
                     "safe_states": len(re.findall(r"tcu: SafeState at", text))})
        print(f"bench_lockstep_load: run {k + 1}/{args.runs}: equal {same}, lock-up {runs[-1]['lockup_time_s']} s, "
              f"{wall:.1f} s of wall time", file=sys.stderr, flush=True)
    result = {"scenario": sc.name, "mode": args.mode, "hogs": args.hogs, "load_avg": os.getloadavg(),
              "inproc": {"lockup_time_s": inproc["lockup_time_s"], "theta_cm_rise_C": inproc["theta_cm_rise_C"]},
              "equal_runs": sum(r["equal"] for r in runs), "runs": runs, "machine": machine()}
    table = format_table(("run", "equal", "lock-up s", "rise K", "TCU heard ticks", "watchdog", "SafeStates", "wall s"),
                         [(r["run"], r["equal"], r["lockup_time_s"], r["theta_cm_rise_C"], r["tcu_heard_ticks"],
                           r["watchdog_steps"], r["safe_states"], r["wall_s"]) for r in runs])
    emit(result, (f"{sc.name} {args.mode}, in process: lock-up {inproc['lockup_time_s']} s, rise "
                  f"{inproc['theta_cm_rise_C']} K; {args.hogs} CPU hogs, load {os.getloadavg()[0]:.1f}\n" + table)
         if args.table else None)
    return 0 if result["equal_runs"] == args.runs else 1


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--hogs", type=int, default=6, help="CPU hogs beside the runs (default 6)")
    p.add_argument("--runs", type=int, default=5, help="two-process lockstep runs (default 5)")
    p.add_argument("--scenario", default="paper-2")
    p.add_argument("--mode", choices=("ice", "hev"), default="hev")
    p.add_argument("--table", action="store_true", help="also print a table")
    p.add_argument("--_in-netns", dest="in_netns", action="store_true", help=argparse.SUPPRESS)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args = _parser().parse_args(argv)
    if args.in_netns:
        return run_inside(args)
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.hogs)]
    try:
        return rerun_in_netns("bench_lockstep_load", __file__, argv)
    finally:
        for h in hogs:
            h.kill()
            h.wait()


if __name__ == "__main__":
    sys.exit(main())
