"""bench_cycle: the in-process stop-and-go cycle (issue 22) against real time, SecOC and Rerun on.

Issue 22 item 5 asks for the cycle in process at >= 20x real time with SecOC and Rerun on. This runs
``hil-launch --scenario stop-and-go``'s :class:`hil_bench.launch.LaunchRun` for each ``--modes`` on the
``inproc`` interface (``hil-launch``'s in-process default) through ``bench_loop``'s :class:`Bench`: the demo
SecOC keys on every node, the recording through a real ``rerun.RecordingStream`` to a temporary ``.rrd``
(the blueprint and series styles ``hil-launch`` logs). The cycle ends when its driver is done, so the
simulated time is the ticks run times the tick (10 ms), not the scenario's ``duration_s`` (an upper bound).

Figures per mode (median over ``--runs``): ``rtf`` (simulated s over the wall time of ``LaunchRun.run()``: the
nodes' set-up, the loop, the per-launch summary), ``rtf_loop`` (over the loop alone), ``simulated_s``,
``wall_s``, ``loop_s``, ``summary_s`` (what ``run()`` spent outside the loop), ``cpu_s`` and ``rtf_cpu`` (the
process's CPU seconds for the run, every thread's and the ``.rrd``'s flush included: on a machine shared with
other jobs less disturbed than the wall time, which counts the time the process waited for a core), and whether
every run gave the same summary. ``--launches N`` runs a shorter cycle of N launches (the same driver, gaps and seed: the
first N launches of the default cycle), for a quicker figure.

``--bus-only`` measures what the bus costs without the physics and the control (what is left to win outside them):
after each mode's cycle, the same number of ticks again with every model's step and the TCU's controller made free
(``VehiclePlant``, ``EngineEcu``, ``ClutchActuator``, ``Inverter``, ``Battery`` and ``TcuController`` each return
their first step's result again, so the car stands still and the TCU in Standby): every frame of the matrix still
goes out on its cycle, encoded with E2E and SecOC, checked and decoded by every receiver and the monitor, and
recorded. ``bus_only`` gives its real-time factor and median tick, and ``bus_share_pct`` the bus's share of the
cycle's median tick. The cycle's own run is unchanged by it.

Run: ``python benchmarks/bench_cycle.py [--modes ice,hev] [--runs N] [--launches N] [--table]``; prints one JSON
object on stdout (the table on stderr with ``--table``). Its figures are the machine's at its load: compare
two trees in one run (``bench_compare.py``, or this script with ``PYTHONPATH`` at each tree, alternated).
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

from _common import emit, format_table, machine, version
from bench_loop import Bench, _loadavg

from ecu_emulators.bms.model import Battery
from ecu_emulators.clutch_actuator.model import ClutchActuator
from ecu_emulators.ecm.model import EngineEcu
from ecu_emulators.inverter.model import Inverter
from ecu_emulators.plant.model import VehiclePlant
from tcu.control import TcuController

import dbc
from dbc.codec import Codec

SCENARIO = "stop-and-go"
#: the steps ``--bus-only`` makes free: the physics of every emulator and the TCU's controller
FREE_STEPS = (VehiclePlant, EngineEcu, ClutchActuator, Inverter, Battery, TcuController)


def _first_result(step):
    """``step`` that computes once per object and returns that first result ever after (``--bus-only``)."""
    first: dict[int, object] = {}

    def free_step(self, *args, **kwargs):
        key = id(self)
        if key not in first:
            first[key] = step(self, *args, **kwargs)
        return first[key]
    return free_step


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="bench_cycle", description=__doc__.split("\n\n")[0])
    p.add_argument("--modes", default="ice,hev", help="comma-separated TCU modes, of ice, hev (default both)")
    p.add_argument("--runs", type=int, default=1, help="timed runs of each mode, alternated; median (default 1)")
    p.add_argument("--launches", type=int, default=0,
                   help="launches of the cycle (default 0: the scenario's, 20); fewer for a quicker figure")
    p.add_argument("--no-secoc", action="store_true", help="no SecOC (default: the demo keys on every node)")
    p.add_argument("--no-logging", action="store_true",
                   help="no Rerun stream (ColumnRecorder(None)); default: a RecordingStream to a temporary .rrd")
    p.add_argument("--bus-only", action="store_true",
                   help="also run as many ticks with the models and the TCU's controller made free: the bus's cost alone")
    p.add_argument("--table", action="store_true", help="also print a readable table (on stderr)")
    return p


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    if not modes or any(m not in ("ice", "hev") for m in modes):
        parser.error(f"--modes: expected a comma-separated list of ice, hev, got {args.modes!r}")
    if args.runs < 1 or args.launches < 0:
        parser.error("--runs must be >= 1 and --launches >= 0")
    os.environ.setdefault("RERUN_TELEMETRY_ENABLED", "false")
    log = lambda msg: print(f"bench_cycle: {msg}", file=sys.stderr, flush=True)
    load_before = _loadavg()
    result: dict = {"benchmark": "bench_cycle", "machine": {**machine(), "python_can": version("python-can"),
                                                             "rerun_sdk": version("rerun-sdk")},
                    "config": {"scenario": SCENARIO, "modes": modes, "runs": args.runs, "interface": "inproc",
                               "launches": args.launches or "the scenario's", "secoc": not args.no_secoc,
                               "logging": "ColumnRecorder(None)" if args.no_logging else
                               "rerun RecordingStream + FileSink to a temporary .rrd (open_recording)"},
                    "imports_from": str(Path(dbc.__file__).resolve().parent.parent), "by_mode": {}}
    dt = Codec().tick_s  # the bench's tick, s (one TCU command a tick)
    with tempfile.TemporaryDirectory(prefix="bench_cycle-") as tmp:
        benches = {}
        for m in modes:
            b = Bench(SCENARIO, m, 0.0, Path(tmp), "inproc")
            if args.launches:
                b.scenario = dataclasses.replace(b.scenario, n_launches=float(args.launches))
            b.duration_s = float(b.scenario.duration_s)  # an upper bound: the cycle ends with its driver
            benches[m] = b
        runs: dict[str, list[dict]] = {m: [] for m in modes}
        for i in range(args.runs):
            for m in modes:
                log(f"run {i + 1}/{args.runs}: {m} ...")
                c0 = time.process_time()
                r = benches[m].run(not args.no_logging, secoc=not args.no_secoc)
                r["cpu_s"] = time.process_time() - c0  # every thread's (Rerun's too), the .rrd's flush included
                runs[m].append(r)
        bus_only: dict[str, list[dict]] = {m: [] for m in modes}
        if args.bus_only:
            for i in range(args.runs):
                for m in modes:
                    b = benches[m]  # its cycle runs are done: from here on it runs the same ticks, the bus alone
                    log(f"run {i + 1}/{args.runs}: {m}, the bus alone ({runs[m][i]['ticks']} ticks) ...")
                    b.duration_s = runs[m][i]["ticks"] * dt
                    bus_only[m].append(b.run(not args.no_logging, patches=[(c, "step", _first_result) for c in FREE_STEPS],
                                             secoc=not args.no_secoc))
    for m in modes:
        rs = runs[m]
        sim = [r["ticks"] * dt for r in rs]
        med = lambda xs: statistics.median(xs)
        result["by_mode"][m] = {
            "simulated_s": round(med(sim), 2),
            "wall_s": round(med([r["run_s"] for r in rs]), 2),
            "loop_s": round(med([r["loop_s"] for r in rs]), 2),
            "summary_s": round(med([r["run_s"] - r["loop_s"] for r in rs]), 2),
            "rtf": round(med([s / r["run_s"] for s, r in zip(sim, rs)]), 2),
            "rtf_loop": round(med([s / r["loop_s"] for s, r in zip(sim, rs)]), 2),
            "rtf_each_run": [round(s / r["run_s"], 2) for s, r in zip(sim, rs)],
            "cpu_s": round(med([r["cpu_s"] for r in rs]), 2),
            "rtf_cpu": round(med([s / r["cpu_s"] for s, r in zip(sim, rs)]), 2),
            "launches_done": len(rs[0]["summary"].get("launches", [])),
            "launches": rs[0]["summary"].get("launches", []),  # the per-launch table (hil-launch's), the first run's
            "summary_identical_in_every_run": all(r["summary"] == rs[0]["summary"] for r in rs),
            "tick_median_us": round(med([statistics.median(r["tick_s"]) for r in rs]) * 1e6, 1),
        }
        if bus_only[m]:
            bo = bus_only[m]
            tick_bus = med([statistics.median(r["tick_s"]) for r in bo]) * 1e6
            result["by_mode"][m]["bus_only"] = {
                "ticks": bo[0]["ticks"],
                "rtf": round(med([r["ticks"] * dt / r["run_s"] for r in bo]), 2),
                "rtf_loop": round(med([r["ticks"] * dt / r["loop_s"] for r in bo]), 2),
                "tick_median_us": round(tick_bus, 1),
                "launches_done": len(bo[0]["summary"].get("launches", [])),  # 0: the car stood still
            }
            result["by_mode"][m]["bus_share_pct"] = round(100 * tick_bus / result["by_mode"][m]["tick_median_us"], 1)
    result["machine"]["loadavg_before_after"] = [load_before, _loadavg()]
    emit(result, _table(result) if args.table else None)
    return 0


def _table(r: dict) -> str:
    head = ["mode", "simulated s", "wall s", "loop s", "outside loop s", "rtf", "rtf loop", "CPU s", "rtf CPU",
            "tick us", "launches", "same"]
    rows = [[m, f["simulated_s"], f["wall_s"], f["loop_s"], f["summary_s"], f["rtf"], f["rtf_loop"], f["cpu_s"],
             f["rtf_cpu"], f["tick_median_us"], f["launches_done"], f["summary_identical_in_every_run"]]
            for m, f in r["by_mode"].items()]
    out = format_table(head, rows)
    bus = [[m, f["bus_only"]["ticks"], f["bus_only"]["rtf"], f["bus_only"]["rtf_loop"], f["bus_only"]["tick_median_us"],
            f["bus_share_pct"]] for m, f in r["by_mode"].items() if "bus_only" in f]
    if bus:
        out += "\n\nthe bus alone (every model's step and the TCU's controller free, the same ticks):\n" + format_table(
            ["mode", "ticks", "rtf", "rtf loop", "tick us", "% of the cycle's tick"], bus)
    return (out + f"\nstop-and-go in process (inproc), SecOC {'on' if r['config']['secoc'] else 'off'}"
            f", logging: {r['config']['logging']}; imported from {r['imports_from']}; load average before/after: "
            f"{r['machine']['loadavg_before_after']}")


if __name__ == "__main__":
    sys.exit(main())
