"""bench_sweep: campaign throughput of ``hil-sweep`` on 1 and N local workers and on a Dask LocalCluster,
and its overhead per run against a bare ``LaunchRun``.

The campaign is the options-only one of ``hil-sweep``: ``paper-2``, ICE and HEV, ``--runs / 2``
Monte Carlo samples of the plant's thermal alphas (the sigma of the vehicle file), each run one
in-process lockstep :class:`hil_bench.launch.LaunchRun` on ``-i inproc`` with logging off and
SecOC on (the demo keys; ``--no-secoc``: off), as ``hil-sweep`` runs them.

The runs are split into ``--rounds`` rounds (default 4); each round is timed on every configuration
in turn, so a change of the machine's load (it is shared) hits them alike. The pools are started
once, before the rounds (their start-up is reported apart). In each round:

0. **machine**: fixed pure-Python work on 1 and on N processes: the speed-up the (shared) machine
   gives at that moment (``machine_speedup``, median of the rounds), against which the campaign's
   is to be read (``speedup_over_machine_speedup``).
1. **bare**: the round's ``LaunchRun.run()`` one after the other in a process of their own (started
   like the pools' workers, not the benchmark's), each built beforehand (not timed): what a run
   costs with no campaign around it. ``bare_parallel``: the same runs in N equal shares at once in N
   processes: the most N processes do with these launches here (``speedup_over_bare``); the
   campaign's speed-up over it is ``speedup_over_bare_parallel_speedup``.
2. **pool, 1 worker** and **pool, N workers** (``--workers``, default the CPU count):
   :func:`hil_bench.sweep.executors.execute` on a :class:`PoolBackend` (every task pickled to a
   worker process and every row back), from the call to the last row. ``startup_s``: the time to
   the first row minus that run's own wall time (the fork server, which imports the bench once per
   campaign, is started by an untimed warm-up run before: ``fork_server_start_s``).
   ``overhead_pct_per_run``: (wall - start-up) / runs x workers against the bare mean, in % of it;
   ``overhead_pct_incl_startup``: the same with the start-up. ``speedup``: runs/s on N over 1.
3. **dask LocalCluster, N workers** (single-threaded worker processes; skipped with ``--no-dask``
   or without ``distributed``), started for its part of the round and closed after it, so its
   scheduler's threads do not share this process with the others: ``cluster_start_s`` (mean, not
   in its runs/s), then the campaign as in 2.

``rows_identical``: every configuration's rows equal the 1-worker pool's but the wall times.

Run: ``python benchmarks/bench_sweep.py [--runs N] [--rounds K] [--workers N] [--duration S]
[--no-dask] [--no-secoc] [--table]``; prints one JSON object on stdout (the table, with ``--table``,
on stderr). Targets (reported, not asserted): speed-up >= 1.8 on 2 workers; overhead per run < 10 %.
"""
from __future__ import annotations

import argparse
import multiprocessing
import os
import statistics
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor

from _common import emit, format_table, machine, version

from dbc.secoc import KeyRing
from hil_bench.sweep.executors import DaskBackend, DaskMissing, PoolBackend, execute
from hil_bench.sweep.run import build_launch
from hil_bench.sweep.spec import DEFAULT_FILES, options_spec, plan

SPEEDUP_TARGET = 1.8
#: the calibration: a task of ~0.15 s of pure Python, 4 per worker
BURN_ITERATIONS = 2_000_000
BURN_TASKS_PER_WORKER = 4
OVERHEAD_TARGET_PCT = 10.0


def _loadavg() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def bare(tasks) -> list[float]:
    """Each run's ``LaunchRun.run()`` alone, one after the other (each built beforehand): its wall s.

    Run in a worker process of its own (:func:`bare_in_worker`), so that it shares nothing with
    the benchmark's process (the LocalCluster's scheduler and the client's threads live there)."""
    walls = []
    for t in tasks:
        launch = build_launch(t)
        t0 = time.perf_counter()
        launch.run()
        walls.append(time.perf_counter() - t0)
    return walls


def burn(n: int) -> int:
    """Pure-Python work of a fixed size (no I/O, no allocation to speak of): the calibration task."""
    x = 0
    for i in range(n):
        x += i * i
    return x


def machine_speedup(one: ProcessPoolExecutor, many: ProcessPoolExecutor, workers: int) -> float:
    """What this machine gives now: the same fixed work (``BURN_TASKS_PER_WORKER`` x ``workers`` tasks)
    on 1 process over on ``workers``; below ``workers`` when the (shared) cores are busy."""
    tasks = [BURN_ITERATIONS] * (BURN_TASKS_PER_WORKER * workers)
    times = []
    for pool in (one, many):
        t0 = time.perf_counter()
        list(pool.map(burn, tasks))
        times.append(time.perf_counter() - t0)
    return times[0] / times[1]


def bare_in_worker(pool: ProcessPoolExecutor, tasks) -> float:
    """:func:`bare` on ``tasks`` in ``pool``'s one process: the wall time of the runs, s."""
    return sum(pool.submit(bare, tasks).result())


def bare_parallel(pool: ProcessPoolExecutor, tasks, workers: int) -> float:
    """:func:`bare` on ``workers`` equal shares of ``tasks`` at once, one per process of ``pool``: the wall
    time until all are done, s. The most N processes can do with these launches on this machine, with
    no campaign around them (no task handed over, no row sent back, no scheduling)."""
    t0 = time.perf_counter()
    for f in [pool.submit(bare, tasks[i::workers]) for i in range(workers)]:
        f.result()
    return time.perf_counter() - t0


def campaign(tasks, backend) -> tuple[float, float, list[dict]]:
    """The tasks on a started ``backend`` through :func:`execute`: (wall s, start-up s, rows)."""
    t0 = time.perf_counter()
    first = None
    rows = []
    for result in execute(tasks, backend, threading.Event(), close=False):
        if first is None:
            first = time.perf_counter() - t0 - (result.row["wall_time_s"] or 0.0)
        rows.append(result.row)
    return time.perf_counter() - t0, first, rows


def figures(walls: list[float], startups: list[float], rows: list[dict], workers: int, bare_s_per_run: float) -> dict:
    """Throughput and overhead of one configuration over every round."""
    n, wall = len(rows), sum(walls)
    steady = (wall - sum(startups)) / n
    return {"runs": n, "wall_s": round(wall, 3), "runs_per_s": round(n / wall, 3), "s_per_run": round(wall / n, 4),
            "startup_s": round(statistics.fmean(startups), 3), "s_per_run_steady": round(steady, 4),
            "run_wall_s_mean_in_worker": round(statistics.fmean(r["wall_time_s"] for r in rows), 4),
            "overhead_pct_per_run": round(100.0 * (steady * workers / bare_s_per_run - 1.0), 1),
            "overhead_pct_incl_startup": round(100.0 * (wall / n * workers / bare_s_per_run - 1.0), 1),
            "runs_per_s_each_round": [round(len(r) / w, 3) for r, w in zip(_chunks_of(rows, len(walls)), walls)],
            "not_ok": sum(r["status"] != "ok" for r in rows)}


def _chunks_of(rows: list, k: int) -> list[list]:
    size = -(-len(rows) // k)
    return [rows[i:i + size] for i in range(0, len(rows), size)]


def _key(rows: list[dict]) -> list[dict]:
    return sorted(({k: v for k, v in r.items() if k != "wall_time_s"} for r in rows), key=lambda r: r["run_key"])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", type=int, default=100, help="runs per configuration, an even number (default 100)")
    p.add_argument("--rounds", type=int, default=None, help="the runs are split into this many rounds, each timed on "
                   "every configuration in turn, so a change of the machine's load hits all alike (default 4, at most "
                   "runs / 2)")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="N (default: the CPU count)")
    p.add_argument("--duration", type=float, default=None, help="simulated seconds per run (default: paper-2's, 4 s)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--no-dask", action="store_true", help="skip the Dask LocalCluster")
    p.add_argument("--no-secoc", action="store_true", help="runs without SecOC (default: on, the demo keys, as "
                   "hil-sweep)")
    p.add_argument("--table", action="store_true", help="also print a readable table (on stderr)")
    args = p.parse_args(argv)
    if args.rounds is None:
        args.rounds = max(1, min(4, args.runs // 2))
    if args.runs < 2 or args.runs % 2 or args.workers < 1 or not 1 <= args.rounds <= args.runs // 2:
        p.error("--runs must be an even number >= 2, --workers >= 1, 1 <= --rounds <= runs / 2")
    os.environ.setdefault("RERUN_TELEMETRY_ENABLED", "false")
    log = lambda msg: print(f"bench_sweep: {msg}", file=sys.stderr, flush=True)
    keys = None if args.no_secoc else KeyRing.load()  # hil-sweep's default: the demo keys
    spec, inputs = options_spec("paper-2", "ice,hev", args.runs // 2, args.seed, args.duration, DEFAULT_FILES,
                                keys=keys)
    tasks = plan(spec, inputs)
    result: dict = {"benchmark": "bench_sweep", "machine": {**machine(), "dask": version("dask"),
                                                             "distributed": version("distributed")},
                    "config": {"scenario": "paper-2", "modes": ["ice", "hev"], "runs": len(tasks),
                               "samples": args.runs // 2, "rounds": args.rounds, "workers": args.workers,
                               "interface": "inproc", "duration_s": tasks[0].scenario_values["duration_s"],
                               "logging": "off", "secoc": keys is not None}}
    load_before = _loadavg()
    backends = {"pool_1": PoolBackend(1)}
    if args.workers != 1:
        backends[f"pool_{args.workers}"] = PoolBackend(args.workers)
    log("start-up: the pool's fork server (once per campaign process) and the pools ...")
    backends["pool_1"].start()
    result["fork_server_start_s"] = round(campaign(tasks[:1], backends["pool_1"])[1], 3)  # untimed warm-up run
    methods = multiprocessing.get_all_start_methods()
    ctx = multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")
    bare_pool = ProcessPoolExecutor(1, mp_context=ctx)
    bare_in_worker(bare_pool, tasks[:1])  # its process started and warm, as the pools' are
    burn_many = ProcessPoolExecutor(args.workers, mp_context=ctx)
    list(burn_many.map(burn, [1] * args.workers))
    machine_each: list[float] = []
    cluster_starts: list[float] = []
    if not args.no_dask:
        try:
            backends["dask"] = DaskBackend("local", args.workers)
        except DaskMissing as exc:
            result["dask"] = {"skipped": str(exc)}  # never added to backends
    bare_walls: list[float] = []
    bare_n_walls: list[float] = []
    walls = {k: [] for k in backends}
    startups = {k: [] for k in backends}
    rows = {k: [] for k in backends}
    chunks = _chunks_of(tasks, args.rounds)
    try:
        for i, chunk in enumerate(chunks, 1):
            log(f"round {i}/{len(chunks)}: {len(chunk)} runs bare, then on {', '.join(backends)} ...")
            machine_each.append(machine_speedup(bare_pool, burn_many, args.workers))
            bare_walls.append(bare_in_worker(bare_pool, chunk))
            bare_n_walls.append(bare_parallel(burn_many, chunk, args.workers))
            for k, b in backends.items():
                t0 = time.perf_counter()
                b.start()  # the pools are up already; the LocalCluster lives only for its own part
                if k == "dask":
                    cluster_starts.append(time.perf_counter() - t0)
                w, first, r = campaign(chunk, b)
                walls[k].append(w)
                startups[k].append(first)
                rows[k] += r
                if k == "dask":
                    b.close()
    finally:
        bare_pool.shutdown()
        burn_many.shutdown()
        for b in backends.values():
            b.close()
    bare_mean = sum(bare_walls) / len(tasks)
    result["bare"] = {"runs": len(tasks), "wall_s": round(sum(bare_walls), 3),
                      "runs_per_s": round(len(tasks) / sum(bare_walls), 3),
                      "s_per_run_mean": round(bare_mean, 4),
                      "runs_per_s_each_round": [round(len(c) / w, 3) for c, w in zip(chunks, bare_walls)]}
    for k, b in backends.items():
        result[k] = figures(walls[k], startups[k], rows[k], b.workers, bare_mean)
    one, many = result["pool_1"], result[f"pool_{args.workers}"]
    result["speedup"] = round(many["runs_per_s"] / one["runs_per_s"], 3)
    result["speedup_each_round"] = [round(a / b, 3) for a, b in zip(many["runs_per_s_each_round"],
                                                                     one["runs_per_s_each_round"])]
    result["bare_parallel"] = {"runs": len(tasks), "processes": args.workers, "wall_s": round(sum(bare_n_walls), 3),
                               "runs_per_s": round(len(tasks) / sum(bare_n_walls), 3),
                               "speedup_over_bare": round(sum(bare_walls) / sum(bare_n_walls), 3),
                               "runs_per_s_each_round": [round(len(c) / w, 3) for c, w in zip(chunks, bare_n_walls)]}
    result["speedup_over_bare_parallel_speedup"] = round(
        result["speedup"] / result["bare_parallel"]["speedup_over_bare"], 3)
    result["machine_speedup_each_round"] = [round(x, 3) for x in machine_each]
    result["machine_speedup"] = round(statistics.median(machine_each), 3)
    result["speedup_over_machine_speedup"] = round(result["speedup"] / result["machine_speedup"], 3)
    if "dask" in backends:
        result["dask"]["cluster_start_s"] = round(statistics.fmean(cluster_starts), 3)
        result["dask"]["speedup_vs_pool_1"] = round(result["dask"]["runs_per_s"] / one["runs_per_s"], 3)
    ref = _key(rows["pool_1"])
    result["rows_identical"] = {k: _key(v) == ref for k, v in rows.items()}
    result["machine"]["loadavg_before_after"] = [load_before, _loadavg()]
    result["targets"] = {
        "speedup_ge_1_8": {"value": result["speedup"], "workers": args.workers,
                           "met": result["speedup"] >= SPEEDUP_TARGET if args.workers == 2 else None},
        "overhead_lt_10_pct": {"value": one["overhead_pct_per_run"],
                               "met": one["overhead_pct_per_run"] < OVERHEAD_TARGET_PCT}}
    emit(result, _table(result) if args.table else None)
    return 0


def _table(r: dict) -> str:
    cfg = r["config"]
    head = ["configuration", "runs/s", "s/run", "startup s", "overhead/run %", "incl. startup %", "speed-up"]
    b = r["bare"]
    bp = r["bare_parallel"]
    rows = [["bare LaunchRun, a process of its own", b["runs_per_s"], b["s_per_run_mean"], None, None, None, None],
            [f"bare LaunchRun, {bp['processes']} processes at once", bp["runs_per_s"],
             round(1 / bp["runs_per_s"], 3), None,
             None, None, bp["speedup_over_bare"]]]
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
           f"speed-up of each round: {r['speedup_each_round']}; what the machine gave in each round (fixed pure-Python "
           f"work on 1 and {cfg['workers']} processes): {r['machine_speedup_each_round']}, median "
           f"{r['machine_speedup']}; campaign over machine: {r['speedup_over_machine_speedup']}; campaign over "
           f"bare launches on {cfg['workers']} processes: {r['speedup_over_bare_parallel_speedup']}",
           f"{cfg['runs']} runs ({cfg['scenario']}, ICE and HEV, {cfg['samples']} samples of the thermal alphas, "
           f"{cfg['duration_s']:g} s each, -i {cfg['interface']}, SecOC {'on' if cfg['secoc'] else 'off'}, "
           f"logging off); "
           f"overhead: against the bare run's mean, "
           f"per worker; fork server start (once per campaign, not above) {r['fork_server_start_s']} s"]
    if "cluster_start_s" in d:
        out.append(f"dask: LocalCluster + Client start {d['cluster_start_s']} s per round (not in its runs/s)")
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
