"""bench_compare: a git revision against the working tree, side by side in one run.

The figures of issue 26's table, for a reference revision (default ``844be04``, the first wave's main)
and for the working tree this script sits in, measured in the same run on the same machine:

* **TCU step** median (``bench_mpc.py --peers none``: ``tcu_step_us``), the OSQP ``solve()`` alone
  (``qp_alone.osqp_solve_wall_us``) and its iterations (``qp_alone.iterations``);
* **in-process loop**, real-time factor with logging on (``bench_loop.py --no-split``, each of
  ``--interface``: ``by_interface.<name>.logging_on.rtf``, and the one from the median tick); the
  working tree's figures are with SecOC on (as ``hil-launch`` runs), and without it where its
  ``bench_loop`` reports that (``secoc_off``); a revision without SecOC has only the one figure.

How: the revision is exported with ``git archive`` into a temporary directory (nothing of the
repository changes: no worktree entry, no checkout), and each side's own benchmark scripts run there
in a process of their own, with ``PYTHONPATH`` at that side's tree (so its ``tcu``, ``dbc``, ...
are imported whatever the venv's editable install points at: checked, ``imports_from``).
The rounds alternate the sides (A B, then B A, ...), benchmark by benchmark, so a change of the
shared machine's load hits both alike. Each figure is the median over the rounds of each side; the
ratio is working tree over revision (``ratio``: of the medians; ``ratio_each_round``: of each round's
pair). Speed-ups are written so that > 1 is better for the working tree (``speedup``: the revision's
step time over ours; the real-time factor ours over the revision's).

Where a revision's benchmark lacks an option or a key, the figure is ``null`` and ``missing`` says
which; a benchmark that fails is reported with its exit status and the end of its stderr.

Run from anywhere in the repository: ``python benchmarks/bench_compare.py [--rev 844be04] [--table]``;
prints one JSON object on stdout (the table, with ``--table``, on stderr).
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import emit, format_table, machine

HERE = Path(__file__).resolve().parent
TREE = HERE.parent  # the working tree measured: the one this script is in
DEFAULT_REV = "844be04"


# --------------------------------------------------------------------------- the two sides
def _fail(msg: str) -> None:
    """A clear one-line error, exit status 2."""
    print(f"bench_compare: {msg}", file=sys.stderr)
    raise SystemExit(2)


def export_rev(rev: str, dest: Path) -> str:
    """Export ``rev`` of the repository this script is in into ``dest``; its full commit id."""
    try:
        commit = subprocess.run(["git", "-C", str(TREE), "rev-parse", "--verify", f"{rev}^{{commit}}"],
                                capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError) as exc:
        why = (getattr(exc, "stderr", "") or str(exc)).strip().splitlines()
        _fail(f"--rev {rev}: expected a commit of the repository at {TREE} ({why[0] if why else 'git failed'})")
    archive = subprocess.Popen(["git", "-C", str(TREE), "archive", "--format=tar", commit], stdout=subprocess.PIPE)
    untar = subprocess.run(["tar", "-x", "-C", str(dest)], stdin=archive.stdout)
    archive.stdout.close()
    if archive.wait() != 0 or untar.returncode != 0:
        _fail(f"--rev {rev}: could not export {commit[:12]} with git archive")
    return commit


def tree_state() -> dict:
    """The working tree's HEAD and whether it has uncommitted changes (its figures are the tree's)."""
    run = lambda *a: subprocess.run(["git", "-C", str(TREE), *a], capture_output=True, text=True).stdout.strip()
    return {"head": run("rev-parse", "HEAD") or None,
            "uncommitted_changes": bool(run("status", "--porcelain", "--untracked-files=no"))}


def side_env(root: Path) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(root), *filter(None, [os.environ.get("PYTHONPATH")])])
    env.setdefault("RERUN_TELEMETRY_ENABLED", "false")
    return env


def imports_from(root: Path) -> dict:
    """Where the side's processes import the project's packages from (each must be under ``root``): the
    top-level packages the tree has (a revision may lack one the installed project has)."""
    pkgs = sorted(d.name for d in root.iterdir() if d.is_dir() and d.name not in ("tests", "benchmarks")
                  and ((d / "__init__.py").is_file() or (d / "__main__.py").is_file()))
    # a namespace package (no __init__.py) has no __file__: the first portion of its __path__
    code = ("import importlib, json, os, sys; ms = {n: importlib.import_module(n) for n in sys.argv[1:]}; "
            "print(json.dumps({n: m.__file__ or os.path.join(list(m.__path__)[0], '__init__.py') "
            "for n, m in ms.items()}))")
    p = subprocess.run([sys.executable, "-c", code, *pkgs], capture_output=True, text=True, env=side_env(root),
                       cwd=root)
    if p.returncode != 0:
        _fail(f"cannot import the project from {root}: {(p.stderr.strip().splitlines() or ['?'])[-1]}")
    files = json.loads(p.stdout)
    bad = {m: f for m, f in files.items() if not Path(f).resolve().is_relative_to(root.resolve())}
    if bad:
        _fail(f"{root}: PYTHONPATH did not win, {bad} imported from elsewhere")
    return {m: str(Path(f).resolve().parent) for m, f in files.items()}


def run_bench(root: Path, script: str, args: list[str], timeout: float) -> dict:
    """Run ``root/benchmarks/script args``; its JSON, or ``{"error": ...}``."""
    path = root / "benchmarks" / script
    if not path.exists():
        return {"error": f"{script} does not exist in this tree"}
    t0 = time.perf_counter()
    try:
        p = subprocess.run([sys.executable, str(path), *args], capture_output=True, text=True, env=side_env(root),
                           cwd=root, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"error": f"{script} timed out after {timeout:g} s"}
    if p.returncode != 0:
        return {"error": f"{script} {' '.join(args)}: exit status {p.returncode}: {p.stderr.strip()[-1500:]}"}
    try:
        out = json.loads(p.stdout)
    except json.JSONDecodeError as exc:
        return {"error": f"{script}: no JSON on stdout ({exc})"}
    out["_wall_s"] = round(time.perf_counter() - t0, 2)
    return out


def dig(d: dict, *path: str):
    for k in path:
        if not isinstance(d, dict) or k not in d:
            return None
        d = d[k]
    return d


# --------------------------------------------------------------------------- the figures
#: figure -> (key path in its JSON, lower is better); the loop's under by_interface.<name>
MPC_FIGURES = {
    "tcu_step_median_us": (("tcu_step_us", "median"), True),
    "tcu_step_p99_us": (("tcu_step_us", "p99"), True),
    "tcu_step_max_us": (("tcu_step_us", "max"), True),
    "tcu_step_cpu_median_us": (("tcu_step_thread_cpu_us", "median"), True),
    "osqp_solve_alone_median_us": (("qp_alone", "osqp_solve_wall_us", "median"), True),
    "osqp_iterations_median": (("qp_alone", "iterations", "median"), True),
    "osqp_iterations_max": (("qp_alone", "iterations", "max"), True),
}
LOOP_FIGURES = {
    "rtf_logging_on": (("logging_on", "rtf"), False),
    "rtf_logging_on_from_median_tick": (("logging_on", "rtf_from_median_tick"), False),
    "rtf_logging_on_secoc_off": (("secoc_off", "logging_on", "rtf"), False),
    "rtf_logging_off": (("logging_off", "rtf"), False),
    "us_per_tick_logging_on": (("logging_on", "us_per_tick_loop"), True),
}


def figure_specs(interfaces: list[str], mpc: bool = True, loop: bool = True
                 ) -> dict[str, tuple[str, tuple[str, ...], bool]]:
    """figure -> (benchmark, key path in its JSON, lower is better), of the benchmarks that run."""
    out = {name: ("bench_mpc.py", path, low) for name, (path, low) in MPC_FIGURES.items()} if mpc else {}
    for iface in interfaces if loop else ():
        for name, (path, low) in LOOP_FIGURES.items():
            out[f"loop_{iface}_{name}"] = ("bench_loop.py", ("by_interface", iface, *path), low)
    return out


def figures(got: dict[str, dict], specs: dict) -> dict[str, float | None]:
    return {name: dig(got.get(bench, {}), *path) for name, (bench, path, _) in specs.items()}


def _loadavg() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def compare(rounds: list[dict[str, dict]], specs: dict) -> dict:
    """Per figure: each side's values and median, ratio (tree over rev), speed-up (> 1: the tree better)."""
    names = list(specs)
    out = {}
    med = lambda xs: round(statistics.median(xs), 3) if xs else None
    for name in names:
        a = [r["rev"]["figures"].get(name) for r in rounds]
        b = [r["tree"]["figures"].get(name) for r in rounds]
        ma, mb = med([x for x in a if x is not None]), med([x for x in b if x is not None])
        e = {"rev": ma, "tree": mb, "rev_each_round": a, "tree_each_round": b}
        if ma is None or mb is None:
            e["missing"] = [s for s, m in (("rev", ma), ("tree", mb)) if m is None]
            e["ratio"] = e["speedup"] = None
        else:
            e["ratio"] = round(mb / ma, 3) if ma else None
            pairs = [y / x for x, y in zip(a, b) if x and y is not None]
            e["ratio_each_round"] = [round(x, 3) for x in pairs]
            e["ratio_median_of_rounds"] = med(pairs)
            low = specs[name][2]
            e["speedup"] = (round(ma / mb, 3) if mb else None) if low else e["ratio"]
            e["lower_is_better"] = low
            # each side's best round (least disturbed by the machine's other jobs) against the other's
            best = min if low else max
            ba, bb = best(x for x in a if x is not None), best(x for x in b if x is not None)
            e["ratio_of_best_rounds"] = round(bb / ba, 3) if ba else None
        out[name] = e
    return out



# --------------------------------------------------------------------------- the paired probe
#: run in a process of each side (its tree on PYTHONPATH): one launch, or one replay of the TCU's slipping
#: steps, per command on stdin, its times as one JSON line on stdout. Written against the API that
#: revisions since 844be04 share (LaunchRun, open_recording, the blueprint, _common.record_launch).
PROBE = """
import argparse, gc, json, os, sys, tempfile, time, uuid
sys.path.insert(0, os.path.join(os.getcwd(), "benchmarks"))
try:
    from hil_bench.launch import LaunchRun
    try:
        from dbc.blueprint import launch_blueprint, series_styles
    except ImportError:
        from hil_bench.blueprint import launch_blueprint, series_styles
except ImportError:
    from ecu_emulators.hil_launch import LaunchRun
    from ecu_emulators.blueprint import launch_blueprint, series_styles
from dbc.recording import ColumnRecorder, open_recording
from ecu_emulators.params import load_vehicle
from ecu_emulators.scenario import get_scenario
from tcu.control import TcuController
from tcu.interface import LaunchPhase
from tcu.params import load_tcu_params
from _common import record_launch
sc, veh, prm = get_scenario("paper-2"), load_vehicle(), load_tcu_params()
tmp = tempfile.mkdtemp(prefix="bench_compare-probe-")
rec_launch = None
out = sys.stdout
sys.stdout = sys.stderr  # anything the project prints stays off the protocol
for line in sys.stdin:
    cmd = json.loads(line)
    gc.collect()
    if cmd["op"] == "loop":
        path = os.path.join(tmp, "run.rrd")
        rr = open_recording(argparse.Namespace(save=path), "probe-" + uuid.uuid4().hex[:8],
                            launch_blueprint([(sc.name, "hev")]))
        for p, style in series_styles(f"/{sc.name}/hev", "hev"):
            rr.log(p, style, static=True)
        run = LaunchRun(sc, "hev", veh, prm, ColumnRecorder(rr, f"/{sc.name}/hev"), duration_s=cmd["duration"],
                        bus={"interface": cmd["interface"], "channel": "probe-" + uuid.uuid4().hex,
                             "preserve_timestamps": True})
        c0, t0 = time.process_time(), time.perf_counter()
        run.run()
        t1, c1 = time.perf_counter(), time.process_time()
        rr.flush(timeout_sec=60.0)
        rr.disconnect()
        os.unlink(path)
        res = {"wall_s": t1 - t0, "cpu_s": c1 - c0, "ticks": len(run.commands)}
    else:
        if rec_launch is None:
            rec_launch = record_launch("paper-2", "hev")
        steps, wall, cpu = rec_launch.steps, [], []
        slip = [i for i, (_, c) in enumerate(steps) if c.phase is LaunchPhase.Slipping]
        ctl = TcuController(prm, rec_launch.mode, rec_launch.theta_0_C)
        clock, tclock = time.perf_counter_ns, time.thread_time_ns
        for i, (meas, _) in enumerate(steps[:slip[-1] + 1]):
            a, b = tclock(), clock()
            c = ctl.step(meas)
            d, e = clock(), tclock()
            if c.phase is LaunchPhase.Slipping:
                wall.append((d - b) / 1e3)
                cpu.append((e - a) / 1e3)
        res = {"step_us": wall, "step_cpu_us": cpu}
    out.write(json.dumps(res) + "\\n")
    out.flush()
"""


class Probe:
    """One side's probe process."""

    def __init__(self, root: Path, script: Path, side: str) -> None:
        self.side, self.err = side, script.with_name(f"probe-{side}.err")
        with self.err.open("w") as err:
            self.proc = subprocess.Popen([sys.executable, str(script)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                         stderr=err, text=True, env=side_env(root), cwd=root)

    def ask(self, cmd: dict) -> dict:
        self.proc.stdin.write(json.dumps(cmd) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            why = (self.err.read_text(errors="replace").strip().splitlines() or ["?"])[-1]
            raise RuntimeError(f"{self.side}'s probe stopped (exit status {self.proc.wait()}): {why}")
        return json.loads(line)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.stdin.close()
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()


def paired(sides: dict[str, Path], tmp: Path, pairs: int, duration: float, interfaces: list[str], log) -> dict:
    """Both sides' probes in turn, one launch (and one TCU replay) at a time, the order alternating, so the
    machine's load hits both alike: per figure the median of each side and of the pair ratios."""
    script = tmp / "probe.py"
    script.write_text(PROBE)
    probes = {s: Probe(root, script, s) for s, root in sides.items()}
    samples: dict[str, dict[str, list[float]]] = {}
    try:
        jobs = [("tcu_step_median_us", {"op": "tcu"})] + [
            (f"loop_{i}_rtf_logging_on", {"op": "loop", "interface": i, "duration": duration}) for i in interfaces]
        for name, cmd in jobs:  # warm-up: imports, the recorded launch, the first recording
            for p in probes.values():
                p.ask(cmd)
        for k in range(pairs):
            log(f"paired {k + 1}/{pairs} ...")
            for name, cmd in jobs:
                order = ("rev", "tree") if k % 2 == 0 else ("tree", "rev")
                for side in order:
                    r = probes[side].ask(cmd)
                    fig = samples.setdefault(name, {"rev": [], "tree": []})
                    cpu = samples.setdefault(name.replace("_rtf_", "_rtf_cpu_") if "rtf" in name
                                             else "tcu_step_cpu_median_us", {"rev": [], "tree": []})
                    if cmd["op"] == "tcu":
                        fig[side].append(statistics.median(r["step_us"]))
                        cpu[side].append(statistics.median(r["step_cpu_us"]))
                    else:
                        fig[side].append(cmd["duration"] / r["wall_s"])
                        cpu[side].append(cmd["duration"] / r["cpu_s"])
    finally:
        for p in probes.values():
            p.close()
    out = {}
    for name, v in samples.items():
        low = not name.startswith("loop_")
        ratios = [b / a for a, b in zip(v["rev"], v["tree"])]
        out[name] = {"rev": round(statistics.median(v["rev"]), 3), "tree": round(statistics.median(v["tree"]), 3),
                     "ratio": round(statistics.median(ratios), 3), "ratio_each_pair": [round(x, 3) for x in ratios],
                     "lower_is_better": low}
        out[name]["speedup"] = round(1 / out[name]["ratio"], 3) if low else out[name]["ratio"]
    return out


# --------------------------------------------------------------------------- main
def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="bench_compare", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rev", default=DEFAULT_REV, help=f"git revision to compare the working tree with (default "
                   f"{DEFAULT_REV}, the first wave's main)")
    p.add_argument("--rounds", type=int, default=3, help="rounds, each running every benchmark script once per side, "
                   "the order of the sides alternating (default 3; 0: the paired probe only)")
    p.add_argument("--steps", type=int, default=2000, help="bench_mpc --steps (default 2000)")
    p.add_argument("--warmup", type=int, default=200, help="bench_mpc --warmup (default 200)")
    p.add_argument("--loop-runs", type=int, default=3, help="bench_loop --runs (default 3)")
    p.add_argument("--duration", type=float, default=5.0, metavar="S", help="bench_loop --duration (default 5)")
    p.add_argument("--interface", "-i", default="inproc,virtual", metavar="LIST",
                   help="bench_loop -i: the interfaces, comma-separated (default inproc,virtual)")
    p.add_argument("--no-loop", action="store_true", help="skip bench_loop (the TCU step only)")
    p.add_argument("--no-mpc", action="store_true", help="skip bench_mpc (the loop only)")
    p.add_argument("--pairs", type=int, default=10, help="paired probe: launches (and TCU replays) of each side in "
                   "turn, one at a time (default 10; 0: none)")
    p.add_argument("--table", action="store_true", help="also print a readable table (on stderr)")
    return p


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if (args.rounds < 0 or args.pairs < 0 or args.rounds + args.pairs == 0 or args.steps < 1 or args.warmup < 0
            or args.loop_runs < 1 or not args.duration > 0):
        parser.error("--rounds and --pairs must be >= 0, not both 0; --steps, --loop-runs >= 1, --warmup >= 0, "
                     "--duration > 0")
    interfaces = [x.strip() for x in args.interface.split(",") if x.strip()]
    if not interfaces:
        parser.error("--interface: expected a comma-separated list of interfaces")
    log = lambda msg: print(f"bench_compare: {msg}", file=sys.stderr, flush=True)
    mpc_args = ["--peers", "none", "--steps", str(args.steps), "--warmup", str(args.warmup)]
    loop_args = ["--runs", str(args.loop_runs), "--duration", f"{args.duration:g}", "--no-split",
                 "-i", ",".join(interfaces)]
    timeout = 1800.0
    result: dict = {"benchmark": "bench_compare", "machine": machine(),
                    "config": {"rev": args.rev, "rounds": args.rounds, "bench_mpc_args": mpc_args,
                               "bench_loop_args": loop_args, "interfaces": interfaces,
                               "order": "per benchmark, the sides alternate: rev, tree in even rounds, tree, rev "
                                        "in odd ones"}}
    load = [_loadavg()]
    specs = figure_specs(interfaces, not args.no_mpc, not args.no_loop)
    with tempfile.TemporaryDirectory(prefix="bench_compare-") as tmp:
        rev_root = Path(tmp) / "rev"
        rev_root.mkdir()
        commit = export_rev(args.rev, rev_root)
        sides = {"rev": rev_root, "tree": TREE}
        result["sides"] = {"rev": {"rev": args.rev, "commit": commit, "imports_from": imports_from(rev_root)},
                           "tree": {"path": str(TREE), **tree_state(), "imports_from": imports_from(TREE)}}
        rounds: list[dict] = []
        for k in range(args.rounds):
            order = ("rev", "tree") if k % 2 == 0 else ("tree", "rev")
            got: dict[str, dict] = {s: {} for s in sides}
            for bench, bargs, skip in (("bench_mpc.py", mpc_args, args.no_mpc), ("bench_loop.py", loop_args,
                                                                                  args.no_loop)):
                if skip:
                    continue
                for s in order:
                    log(f"round {k + 1}/{args.rounds}: {bench} on {s} ...")
                    got[s][bench] = run_bench(sides[s], bench, bargs, timeout)
            load.append(_loadavg())
            rnd = {}
            for s in sides:
                mpc, loop = got[s].get("bench_mpc.py", {}), got[s].get("bench_loop.py", {})
                rnd[s] = {"figures": figures(got[s], specs),
                          "errors": {b: r["error"] for b, r in got[s].items() if "error" in r},
                          "wall_s": {b: r.get("_wall_s") for b, r in got[s].items()},
                          "launch_summary_identical_in_every_run": dig(loop, "launch",
                                                                        "summary_identical_in_every_run"),
                          "mpc_status": dig(mpc, "tcu_mpc_status")}
            rounds.append(rnd)
        if args.pairs:
            try:
                result["paired"] = paired(sides, Path(tmp), args.pairs, args.duration, interfaces, log)
            except (RuntimeError, OSError, ValueError) as exc:  # a side whose probe cannot run: said, not a traceback
                result["paired_error"] = f"paired probe: {exc}"
    result["rounds"] = rounds
    result["figures"] = compare(rounds, specs)
    result["errors"] = sorted({f"{s}: {e}" for r in rounds for s in r for e in r[s]["errors"].values()})
    if "paired_error" in result:
        result["errors"].append(result["paired_error"])
    result["machine"]["loadavg_before_each_round_after"] = load
    result["targets"] = targets(result["figures"], rounds, result.get("paired"))
    emit(result, _table(result) if args.table else None)
    return 1 if result["errors"] and all(r[s]["errors"] for r in rounds for s in r) else 0


def targets(f: dict, rounds: list[dict], pair: dict | None = None) -> dict:
    """Issue 26's done criteria against the revision (844be04, the first wave's main), reported, not asserted:
    TCU step median <= 0.8 x the revision's, in-process real-time factor with logging on >= 1.5 x (from the
    paired probe where it ran: the median of the pair ratios, else the scripts' medians), and no QP of the
    TCU's replay at the iteration limit (bench_mpc's statuses, every round)."""
    out = {}
    step, rtf = f.get("tcu_step_median_us", {}), f.get("loop_inproc_rtf_logging_on", {})
    if pair:
        step, rtf = pair.get("tcu_step_median_us", step), pair.get("loop_inproc_rtf_logging_on", rtf)
    if step.get("ratio") is not None:
        out["tcu_step_median_le_0_8x_rev"] = {"ratio": step["ratio"], "met": step["ratio"] <= 0.8}
    if rtf.get("ratio") is not None:
        out["inproc_rtf_logging_on_ge_1_5x_rev"] = {"ratio": rtf["ratio"], "met": rtf["ratio"] >= 1.5}
    hits = [sum(n for k, n in (r["tree"]["mpc_status"] or {}).items() if k != "Solved") for r in rounds
            if r["tree"]["mpc_status"] is not None]
    if hits:
        out["tree_qps_not_solved"] = {"each_round": hits, "met": not any(hits)}
    return out


#: the table's rows: (figure, label)
ROWS = [("tcu_step_median_us", "TCU step median, us (bench_mpc --peers none)"),
        ("tcu_step_p99_us", "TCU step p99, us"),
        ("tcu_step_max_us", "TCU step max, us (the lock-up step's build-up fit was 8-12 ms)"),
        ("tcu_step_cpu_median_us", "TCU step median, thread CPU time, us"),
        ("osqp_solve_alone_median_us", "OSQP solve() alone median, us"),
        ("osqp_iterations_median", "OSQP iterations median"),
        ("osqp_iterations_max", "OSQP iterations max")]
LOOP_ROWS = [("rtf_logging_on", "real-time factor, logging on"),
             ("rtf_logging_on_from_median_tick", "  the same from the median tick"),
             ("rtf_logging_on_secoc_off", "  the same without SecOC"),
             ("rtf_logging_off", "real-time factor, logging off"),
             ("us_per_tick_logging_on", "loop us per tick, logging on")]


def _table(r: dict) -> str:
    f = r["figures"]
    rev = r["sides"]["rev"]
    tree = r["sides"]["tree"]
    rows_spec = list(ROWS) + [(f"loop_{i}_{k}", f"-i {i}: {label.strip()}" if not label.startswith("  ")
                               else f"  {label.strip()}") for i in r["config"]["interfaces"] for k, label in LOOP_ROWS]
    script_rows = rows = []
    for key, label in rows_spec:
        if key not in f:
            continue
        e = f[key]
        spread = e.get("ratio_each_round")
        rows.append([label, e["rev"], e["tree"], e["ratio"], e["speedup"], e.get("ratio_of_best_rounds"),
                     " ".join(f"{x:.2f}" for x in spread) if spread else "-"])
    state = f"HEAD {tree['head'][:12] if tree['head'] else '?'}" + (" + uncommitted changes"
                                                                     if tree["uncommitted_changes"] else "")
    notes = [f"rev {rev['rev']} = {rev['commit'][:12]}; tree {tree['path']} ({state}); {r['config']['rounds']} "
             f"round(s), sides alternated; median over the rounds",
             "speed-up > 1: the working tree is faster (step times: rev over tree; real-time factors: tree over rev); "
             "best/best: the tree's best round over the rev's (the least disturbed by other jobs); "
             "the tree's loop figures are with SecOC on unless marked",
             f"load average (1, 5, 15 min) before, after each round: {r['machine']['loadavg_before_each_round_after']}"]
    if r.get("paired"):
        rows = [[name, e["rev"], e["tree"], e["ratio"], e["speedup"],
                 " ".join(f"{x:.2f}" for x in e["ratio_each_pair"])] for name, e in r["paired"].items()]
        head = ["paired probe (one launch / replay at a time)", f"rev {rev['rev']}", "tree", "tree/rev",
                "speed-up", "ratio each pair"]
        notes = [format_table(head, rows, decimals=(1, 2, 2, 3, 3)),
                 "paired: medians of each side, tree/rev the median of the pair ratios; rtf: simulated s over wall "
                 "s of LaunchRun.run() (paper-2 HEV, logging on to a .rrd, the tree's default SecOC), rtf_cpu: over "
                 "the process's CPU s; TCU step: median of one replay's slipping steps, CPU: thread CPU time"] + notes
    for name, t in r["targets"].items():
        notes.append(f"target {name}: {t.get('ratio', t.get('each_round'))} ({'met' if t['met'] else 'NOT met'})")
    notes += [f"ERROR {e}" for e in r["errors"]]
    missing = [f"{k}: missing on {', '.join(e['missing'])}" for k, e in f.items() if e.get("missing")]
    if missing and r["rounds"]:
        notes.append("figures a side does not report: " + "; ".join(missing))
    scripts = format_table(["figure", f"rev {rev['rev']}", "tree", "tree/rev", "speed-up", "best/best",
                            "ratio each round"], script_rows, decimals=(1, 2, 2, 3, 3, 3)) + "\n" if r["rounds"] else ""
    return scripts + "\n".join(notes)


if __name__ == "__main__":
    sys.exit(main())
