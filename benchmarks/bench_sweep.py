"""bench_sweep: campaign throughput of ``hil-sweep`` on 1 and N local workers and on a Dask LocalCluster,
and its overhead per run against a bare ``LaunchRun``.

The campaign is the options-only one of ``hil-sweep``: ``paper-2``, ICE and HEV, ``--runs / 2``
Monte Carlo samples of the plant's thermal alphas (the sigma of the vehicle file), each run one
in-process lockstep :class:`hil_bench.launch.LaunchRun` on ``-i inproc`` with logging off.

1. **bare**: the same runs' ``LaunchRun.run()`` one after the other in this process, each built
   from already loaded parameters (the build is not timed): what a run costs with no campaign.
2. **pool, 1 worker** and **pool, N workers** (``--workers``, default the CPU count):
   :func:`hil_bench.sweep.executors.execute` on a :class:`PoolBackend` (fork server started, worker
   processes, every task pickled there and every row back), from the call to the last row.
   ``startup_s``: the time to the first row minus that run's own wall time (worker start, the
   task's way there; the fork server, which imports the bench once per campaign, is started by an
   untimed warm-up run before, ``fork_server_start_s``). ``overhead_pct_per_run``: (wall - startup) / runs against the bare mean, in %
   of it; ``overhead_pct_incl_startup``: wall / runs against it. ``speedup``: runs/s on N over 1.
3. **dask LocalCluster, N workers** (single-threaded worker processes; skipped with ``--no-dask``
   or without ``distributed``): ``cluster_start_s`` (LocalCluster and Client), then the campaign as
   in 2. ``rows_identical``: the pool's and the cluster's rows equal (but wall times).

Run: ``python benchmarks/bench_sweep.py [--runs N] [--workers N] [--duration S] [--no-dask] [--table]``;
prints one JSON object on stdout (the table, with ``--table``, on stderr). Targets (reported, not
asserted): speed-up >= 1.8 on 2 workers; overhead per run < 10 %.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import threading
import time

from _common import emit, format_table, machine, version

from hil_bench.sweep.executors import DaskBackend, DaskMissing, PoolBackend, execute
from hil_bench.sweep.run import build_launch
from hil_bench.sweep.spec import DEFAULT_FILES, options_spec, plan

SPEEDUP_TARGET = 1.8
OVERHEAD_TARGET_PCT = 10.0


def _loadavg() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def bare(tasks) -> dict:
    """Each run's ``LaunchRun.run()`` alone, in this process."""
    walls = []
    for t in tasks:
        launch = build_launch(t)
        t0 = time.perf_counter()
        launch.run()
        walls.append(time.perf_counter() - t0)
    total = sum(walls)
    return {"runs": len(walls), "wall_s": round(total, 3), "runs_per_s": round(len(walls) / total, 3),
            "s_per_run_mean": round(statistics.fmean(walls), 4), "s_per_run_median": round(statistics.median(walls), 4)}


def campaign(tasks, backend, bare_s: float) -> tuple[dict, list[dict]]:
    """The tasks on ``backend`` through :func:`execute`; throughput, start-up and overhead per run."""
    t0 = time.perf_counter()
    first = None
    rows = []
    for result in execute(tasks, backend, threading.Event()):
        if first is None:
            first = time.perf_counter() - t0 - (result.row["wall_time_s"] or 0.0)
        rows.append(result.row)
    wall = time.perf_counter() - t0
    n = len(rows)
    steady = (wall - first) / n
    return {"runs": n, "wall_s": round(wall, 3), "runs_per_s": round(n / wall, 3), "startup_s": round(first, 3),
            "s_per_run": round(wall / n, 4), "s_per_run_steady": round(steady, 4),
            "run_wall_s_mean_in_worker": round(statistics.fmean(r["wall_time_s"] for r in rows), 4),
            "overhead_pct_per_run": round(100.0 * (steady * backend.workers / bare_s - 1.0), 1),
            "overhead_pct_incl_startup": round(100.0 * (wall / n * backend.workers / bare_s - 1.0), 1),
            "not_ok": sum(r["status"] != "ok" for r in rows)}, rows


def _key(rows: list[dict]) -> list[dict]:
    return sorted(({k: v for k, v in r.items() if k != "wall_time_s"} for r in rows), key=lambda r: r["run_key"])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", type=int, default=100, help="runs per configuration, an even number (default 100)")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="N (default: the CPU count)")
    p.add_argument("--duration", type=float, default=None, help="simulated seconds per run (default: paper-2's, 4 s)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--no-dask", action="store_true", help="skip the Dask LocalCluster")
    p.add_argument("--table", action="store_true", help="also print a readable table (on stderr)")
    args = p.parse_args(argv)
    if args.runs < 2 or args.runs % 2 or args.workers < 1:
        p.error("--runs must be an even number >= 2 and --workers >= 1")
    os.environ.setdefault("RERUN_TELEMETRY_ENABLED", "false")
    log = lambda msg: print(f"bench_sweep: {msg}", file=sys.stderr, flush=True)
    spec, inputs = options_spec("paper-2", "ice,hev", args.runs // 2, args.seed, args.duration, DEFAULT_FILES)
    tasks = plan(spec, inputs)
    result: dict = {"benchmark": "bench_sweep", "machine": {**machine(), "dask": version("dask"),
                                                             "distributed": version("distributed")},
                    "config": {"scenario": "paper-2", "modes": ["ice", "hev"], "runs": len(tasks),
                               "samples": args.runs // 2, "workers": args.workers, "interface": "inproc",
                               "duration_s": tasks[0].scenario_values["duration_s"], "logging": "off"}}
    load_before = _loadavg()
    log(f"bare LaunchRun, {len(tasks)} runs in this process ...")
    result["bare"] = b = bare(tasks)
    rows = {}
    log("warm-up: the pool's fork server (started once per campaign process, not in the figures below) ...")
    result["fork_server_start_s"] = campaign(tasks[:1], PoolBackend(1), b["s_per_run_mean"])[0]["startup_s"]
    for n in dict.fromkeys((1, args.workers)):
        log(f"pool, {n} worker(s) ...")
        result[f"pool_{n}"], rows[f"pool_{n}"] = campaign(tasks, PoolBackend(n), b["s_per_run_mean"])
    one, many = result["pool_1"], result[f"pool_{args.workers}"]
    result["speedup"] = round(many["runs_per_s"] / one["runs_per_s"], 3)
    if not args.no_dask:
        try:
            backend = DaskBackend("local", args.workers)
            log(f"dask LocalCluster, {args.workers} worker(s) ...")
            t0 = time.perf_counter()
            backend.start()
            start = time.perf_counter() - t0  # execute() finds it started
            result["dask"], rows["dask"] = campaign(tasks, backend, b["s_per_run_mean"])
            result["dask"]["cluster_start_s"] = round(start, 3)
            result["dask"]["speedup_vs_pool_1"] = round(result["dask"]["runs_per_s"] / one["runs_per_s"], 3)
        except DaskMissing as exc:
            result["dask"] = {"skipped": str(exc)}
    ref = _key(rows["pool_1"])
    result["rows_identical"] = {k: _key(v) == ref for k, v in rows.items()}
    result["machine"]["loadavg_before_after"] = [load_before, _loadavg()]
    result["targets"] = {
        "speedup_ge_1_8": {"value": result["speedup"], "workers": args.workers,
                           "met": result["speedup"] >= SPEEDUP_TARGET if args.workers == 2 else None},
        "overhead_lt_10_pct": {"value": one["overhead_pct_per_run"], "met": one["overhead_pct_per_run"] < OVERHEAD_TARGET_PCT}}
    emit(result, _table(result) if args.table else None)
    return 0


def _table(r: dict) -> str:
    cfg = r["config"]
    head = ["configuration", "runs/s", "s/run", "startup s", "overhead/run %", "incl. startup %", "speed-up"]
    b = r["bare"]
    rows = [["bare LaunchRun, this process", b["runs_per_s"], b["s_per_run_mean"], None, None, None, None]]
    for key in (k for k in r if k.startswith("pool_")):
        e = r[key]
        rows.append([f"pool, {key[5:]} worker(s)", e["runs_per_s"], e["s_per_run"], e["startup_s"],
                     e["overhead_pct_per_run"], e["overhead_pct_incl_startup"],
                     round(e["runs_per_s"] / r["pool_1"]["runs_per_s"], 2)])
    d = r.get("dask", {})
    if "runs_per_s" in d:
        rows.append([f"dask LocalCluster, {cfg['workers']} worker(s)", d["runs_per_s"], d["s_per_run"], d["startup_s"],
                     d["overhead_pct_per_run"], d["overhead_pct_incl_startup"], d["speedup_vs_pool_1"]])
    out = [format_table(head, rows, decimals=(0, 2, 3, 2, 1, 1, 2)),
           f"{cfg['runs']} runs ({cfg['scenario']}, ICE and HEV, {cfg['samples']} samples of the thermal alphas, "
           f"{cfg['duration_s']:g} s each, -i {cfg['interface']}, logging off); overhead: against the bare run's mean, "
           f"per worker; fork server start (once per campaign, not above) {r['fork_server_start_s']} s"]
    if "cluster_start_s" in d:
        out.append(f"dask: LocalCluster + Client start {d['cluster_start_s']} s (not in its runs/s)")
    elif d:
        out.append(f"dask: {d.get('skipped')}")
    t = r["targets"]
    met = lambda x: "-" if x is None else ("met" if x else "NOT met")
    out.append(f"targets: speed-up >= {SPEEDUP_TARGET} on 2 workers: {t['speedup_ge_1_8']['value']} "
               f"({met(t['speedup_ge_1_8']['met'])}); overhead per run < {OVERHEAD_TARGET_PCT:g} %: "
               f"{t['overhead_lt_10_pct']['value']} % ({met(t['overhead_lt_10_pct']['met'])})")
    out.append(f"rows identical (but wall times): {r['rows_identical']}; load average (1, 5, 15 min) before/after: "
               f"{r['machine']['loadavg_before_after']}")
    return "\n".join(out)


if __name__ == "__main__":
    sys.exit(main())
