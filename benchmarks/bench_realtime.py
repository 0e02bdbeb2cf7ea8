"""bench_realtime: the bench as separate processes over udp_multicast, in real time, against a baseline.

Inside a private network namespace (the script re-runs itself under ``unshare -n``; there it sets
``ip link set lo up`` and ``ip route add 224.0.0.0/4 dev lo`` and refuses to go on unless ``lo`` is
the only interface, so no multicast frame can reach a real interface), at the same time:

* the **TCU** process: ``python -m tcu -i udp_multicast -c GROUP --mode hev --theta-0 <scenario's>``
  (started first; the benchmark waits for its start-up line);
* the **emulators** process: ``python -m ecu_emulators -i udp_multicast -c GROUP --scenario paper-2
  --realtime --duration D --json emu.json`` (plant, engine ECU, clutch actuator, inverter: every
  node's 10 ms task on absolute deadlines);
* a **baseline**: this script in ``--_baseline`` mode, a trivial Python process that only sleeps to
  10 ms absolute deadlines with :func:`dbc.realtime.sleep_until` and times itself with the same
  :class:`dbc.realtime.RtStats`. Whatever it sees (a descheduled vCPU: 40-140 ms on this VM) is the
  platform's, not the project's.

Then, from what the programs print and write (nothing in the project is extended):

* per node (``plant``, ``ecm``, ``clutch``, ``inverter`` from ``emu.json``'s ``"rt"``; ``tcu`` from its
  ``tcu: N ticks, K overruns, period jitter p50/p99/max ...`` line; ``baseline``): ticks, overruns,
  period jitter p50/p99/max (µs: |interval between task starts − 10 ms|), lateness of the start
  against its deadline, task time, and for the TCU the latency from the ``VEH_Speeds`` frame (its
  kernel receive time stamp) to its command frames sent;
* frames lost: each node's ``rx ok N, lost L, repeats R, dropped: KIND N, ...`` line (``RxCounters.line``)
  (``lost``: frames missing in an alive-counter gap; ``invalid``: crc + counter + dlc + range);
  the TCU's steps against the plant's ticks;
* per process: CPU time and voluntary/involuntary context switches (``os.wait4``);
* the baseline's stalls: a stall makes a run of late starts (the loop then catches up on the
  missed deadlines at once), counted once, by size; and the CPU steal time of ``/proc/stat`` over
  the run (what the guest kernel is told of the hypervisor's preemption: here far less than the
  stalls the baseline sees).

``--sched-fifo PRIO`` runs the three processes under ``chrt -f PRIO``: with no preemption by the
guest's other tasks (involuntary context switches drop to ~0), what stalls is the vCPU itself.

Run: ``python benchmarks/bench_realtime.py [--duration S] [--sched-fifo PRIO] [--table]`` (default
30 s); needs ``unshare`` and ``ip`` and the right to create a network namespace. Prints one JSON object on stdout
(the table, with ``--table``, on stderr). Targets (reported, not asserted): period jitter p99 <= 1 ms,
no overruns, no lost frames.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import emit, format_table, machine, version

from dbc.codec import REJECT_KINDS

GROUP = "239.74.163.2"
JITTER_P99_TARGET_US = 1000.0
EMU_NODES = ("plant", "ecm", "clutch", "inverter")
_RX = re.compile(r"rx ok (\d+), lost (\d+), repeats (\d+), dropped: (.*)$")
_FIG = re.compile(r"(period jitter|latency|task) p50/p99/max (\d+)/(\d+)/(\d+) us")
_FIG_KEYS = {"period jitter": "period_jitter_us", "latency": "latency_us", "task": "exec_us"}


# --------------------------------------------------------------------------- the baseline process
def baseline(duration_s: float, out: str, period_s: float = 0.01) -> int:
    """Sleep to absolute ``period_s`` deadlines for ``duration_s``; write the figures as JSON."""
    from dbc.realtime import RealtimeGc, RtStats, sleep_until

    st = RtStats("baseline", period_s)
    stalls: list[list[float]] = []  # [s since start, lateness ms] of starts more than 2 ms late
    n = int(round(duration_s / period_s))
    with RealtimeGc() as gc_rt:
        t0 = time.monotonic()
        for k in range(n):
            deadline = t0 + (k + 1) * period_s
            sleep_until(deadline)
            now = time.monotonic()
            st.start(now, deadline)
            st.end(time.monotonic())
            if now - deadline > 0.002:
                stalls.append([round(now - t0, 3), round((now - deadline) * 1e3, 2)])
            gc_rt.after_task()
    late = [x * 1e3 for x in st.lateness]
    doc = {"rt": st.report(), "t0_monotonic": t0, "stalls_over_2ms": stalls, "stall_events": stall_events(late),
           "late_starts": {f"over_{ms:g}ms": sum(x > ms for x in late) for ms in (0.5, 1, 2, 5, 10, 40)}}
    Path(out).write_text(json.dumps(doc) + "\n")
    return 0


def stall_events(late_ms: list[float], threshold_ms: float = 2.0) -> dict:
    """Group late starts into stalls: one stall makes a run of late starts (the loop catches up on the
    missed deadlines at once, each a period less late), so a stall is where the lateness jumps up
    by more than ``threshold_ms``; its size is that start's lateness."""
    sizes, prev = [], 0.0
    for x in late_ms:
        if x > threshold_ms and x > prev + threshold_ms:
            sizes.append(x)
        prev = x
    bins = ((2, 10), (10, 40), (40, 100), (100, float("inf")))
    return {"n": len(sizes), "total_ms": round(sum(sizes), 1), "max_ms": round(max(sizes, default=0.0), 1),
            "by_size_ms": {f"{lo:g}-{hi:g}": sum(lo < x <= hi for x in sizes) for lo, hi in bins}}


def cpu_steal() -> dict[str, float] | None:
    """Steal time per CPU (``/proc/stat``), s: time the hypervisor ran something else on our vCPU."""
    try:
        with open("/proc/stat") as f:
            lines = [ln.split() for ln in f if ln.startswith("cpu")]
    except OSError:
        return None
    hz = os.sysconf("SC_CLK_TCK")
    return {ln[0]: int(ln[8]) / hz for ln in lines if len(ln) > 8}


# --------------------------------------------------------------------------- parsing
def parse_rx(text: str) -> dict[str, dict[str, int]]:
    """``{node: {ok, lost, crc, counter, dlc, range, unknown_id, invalid}}`` from the rx lines."""
    out = {}
    for line in text.splitlines():
        m = _RX.search(line)
        if not m:
            continue
        head = line[:m.start()].strip()
        name = "tcu" if head.startswith("tcu:") else head.split()[0] if head else "?"
        c = {"ok": int(m.group(1)), "lost": int(m.group(2)), "repeat": int(m.group(3)), **dict.fromkeys(REJECT_KINDS, 0)}
        for kind, n in re.findall(r"([a-z ]+?) (\d+)(?:,|$)", m.group(4)):
            c[kind.strip().replace(" ", "_")] = int(n)
        c["invalid"] = sum(c[k] for k in REJECT_KINDS if k != "unknown_id")
        out[name] = c
    return out


def parse_tcu(text: str) -> dict:
    """The TCU's figures: its ``tcu: N ticks, K overruns, ...`` line and its step counts."""
    out: dict = {}
    m = re.search(r"^tcu: (\d+) ticks, (\d+) overruns(.*)$", text, re.M)
    if m:
        out.update(node="tcu", ticks=int(m.group(1)), overruns=int(m.group(2)))
        for f in _FIG.finditer(m.group(3)):
            out[_FIG_KEYS[f.group(1)]] = {"p50": float(f.group(2)), "p99": float(f.group(3)), "max": float(f.group(4))}
    m = re.search(r"tcu: (\d+) control steps(?: \((\d+) on DRV_Request, (\d+) by the watchdog\))?", text)
    if m:
        out["control_steps"] = int(m.group(1))
        if m.group(2) is not None:
            out["steps_on_drv_request"], out["watchdog_steps"] = int(m.group(2)), int(m.group(3))
    return out


def _usage(ru) -> dict:
    return {"cpu_s": round(ru.ru_utime + ru.ru_stime, 3), "max_rss_MB": round(ru.ru_maxrss / 1024, 1),
            "voluntary_ctx_switches": ru.ru_nvcsw, "involuntary_ctx_switches": ru.ru_nivcsw}


def _wait(p: subprocess.Popen, timeout: float) -> tuple[int | None, dict]:
    """Wait up to ``timeout`` s for ``p`` (then kill it: exit code None); its resource usage (``os.wait4``)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        pid, status, ru = os.wait4(p.pid, os.WNOHANG)
        if pid:
            p.returncode = os.waitstatus_to_exitcode(status)
            return p.returncode, _usage(ru)
        time.sleep(0.05)
    p.kill()
    _, status, ru = os.wait4(p.pid, 0)
    p.returncode = os.waitstatus_to_exitcode(status)
    return None, _usage(ru)


# --------------------------------------------------------------------------- inside the namespace
def _netns_setup() -> None:
    """Loopback up, multicast to it; refuse unless lo is the only interface (a private namespace)."""
    subprocess.run(["ip", "link", "set", "lo", "up"], check=True)
    links = subprocess.run(["ip", "-o", "link", "show"], check=True, capture_output=True, text=True).stdout
    names = [line.split(":")[1].strip().split("@")[0] for line in links.splitlines() if line.strip()]
    if names != ["lo"]:
        raise SystemExit(f"bench_realtime: refusing to send multicast: interfaces {names} (expected only lo in a "
                         "private network namespace)")
    subprocess.run(["ip", "route", "add", "224.0.0.0/4", "dev", "lo"], check=True)
    route = subprocess.run(["ip", "route", "get", GROUP], check=True, capture_output=True, text=True).stdout
    if " dev lo" not in route:
        raise SystemExit(f"bench_realtime: multicast route is not to lo: {route.strip()}")


def run_inside(args) -> int:
    from ecu_emulators.scenario import get_scenario

    _netns_setup()
    log = lambda msg: print(f"bench_realtime: {msg}", file=sys.stderr, flush=True)
    sc = get_scenario(args.scenario)
    env = {**os.environ, "RERUN_TELEMETRY_ENABLED": "false"}
    bus = ["-i", "udp_multicast", "-c", GROUP]
    py = sys.executable
    tcu_cmd = [py, "-m", "tcu", *bus, "--mode", args.mode, "--theta-0", f"{sc.theta_0_C:g}"]
    emu_cmd = [py, "-m", "ecu_emulators", *bus, "--scenario", sc.name, "--realtime", "--duration",
               f"{args.duration:g}", "--json", "emu.json"]
    base_cmd = [py, str(Path(__file__).resolve()), "--_baseline", "--duration", f"{args.duration:g}", "--_out",
                "baseline.json"]
    if args.sched_fifo:  # all three alike: an experiment on what the guest's scheduler contributes
        tcu_cmd, emu_cmd, base_cmd = ([shutil.which("chrt") or "chrt", "-f", str(args.sched_fifo), *c]
                                      for c in (tcu_cmd, emu_cmd, base_cmd))
    load_before = _loadavg()
    steal_before = cpu_steal()
    result: dict = {"benchmark": "bench_realtime",
                    "machine": {**machine(), "python_can": version("python-can"), "rerun_sdk": version("rerun-sdk")},
                    "config": {"duration_s": args.duration, "scenario": sc.name, "mode": args.mode,
                               "bus": f"udp_multicast {GROUP} in a private network namespace (unshare -n, lo only)",
                               "tcu_cmd": _shown(tcu_cmd, py),
                               "emulators_cmd": _shown(emu_cmd, py),
                               "baseline": "python: sleep_until 10 ms absolute deadlines, RtStats, RealtimeGc",
                               "sched_fifo_priority": args.sched_fifo}}
    with tempfile.TemporaryDirectory(prefix="bench_realtime-") as tmp:
        d = Path(tmp)
        files = {k: open(d / f"{k}.err", "w") for k in ("tcu", "emu", "baseline")}
        procs: dict[str, subprocess.Popen] = {}
        ru: dict[str, dict] = {}
        rc: dict[str, int | None] = {}
        try:
            procs["tcu"] = subprocess.Popen(tcu_cmd, cwd=d, env=env, stdout=subprocess.DEVNULL, stderr=files["tcu"])
            end = time.monotonic() + 60.0
            while "mode on udp_multicast" not in (d / "tcu.err").read_text():
                if os.waitpid(procs["tcu"].pid, os.WNOHANG)[0] or time.monotonic() > end:
                    raise SystemExit("bench_realtime: the TCU did not start:\n" + (d / "tcu.err").read_text())
                time.sleep(0.05)
            time.sleep(0.3)  # its bus is open; let it settle in recv
            log(f"TCU up; emulators and baseline for {args.duration:g} s ...")
            procs["baseline"] = subprocess.Popen(base_cmd, cwd=d, env=env, stdout=subprocess.DEVNULL,
                                                 stderr=files["baseline"])
            procs["emu"] = subprocess.Popen(emu_cmd, cwd=d, env=env, stdout=subprocess.DEVNULL, stderr=files["emu"])
            t_start = time.monotonic()
            rc["emu"], ru["emu"] = _wait(procs["emu"], args.duration + 120.0)
            result["emulators_wall_s"] = round(time.monotonic() - t_start, 2)
            steal_after = cpu_steal()
            rc["baseline"], ru["baseline"] = _wait(procs["baseline"], 60.0)
            if procs["tcu"].returncode is None:
                os.kill(procs["tcu"].pid, signal.SIGTERM)  # not Popen.send_signal: its poll() would reap the child
            rc["tcu"], ru["tcu"] = _wait(procs["tcu"], 30.0)
        finally:
            for p in procs.values():
                if p.returncode is None:
                    p.kill()
                    with contextlib.suppress(ChildProcessError):
                        os.wait4(p.pid, 0)
            for f in files.values():
                f.close()
        err = {k: (d / f"{k}.err").read_text() for k in files}
        result["exit_codes"] = rc
        result["process"] = ru
        result["warnings"] = [f"{k} exited with {c}: " + (err[k].strip().splitlines() or ["(no output)"])[-1]
                              for k, c in rc.items() if c != 0]
        emu = json.loads((d / "emu.json").read_text()) if (d / "emu.json").exists() else {}
        # status 1 for a launch that did not lock up (a run too short, a TCU cut by a stall) ran to its end:
        # its real-time figures keep their meaning, and the launch's failure is said with them
        launch_failed = rc.get("emu") == 1 and emu.get("complete") and str(emu.get("failure")).startswith("the launch")
        if not emu or not (rc.get("emu") == 0 or launch_failed):
            result["error"] = "the emulators failed"
            result["stderr_tail"] = {k: v[-3000:] for k, v in err.items()}
            emit(result)
            return 1
        result["launch_failure"] = emu.get("failure")
        base = json.loads((d / "baseline.json").read_text()) if (d / "baseline.json").exists() else None
        if result["warnings"]:
            result["stderr_tail"] = {k: v[-1500:] for k, v in err.items()}
    nodes: dict = {r["node"]: r for r in emu.get("rt", [])}
    tcu = parse_tcu(err["tcu"])
    if tcu.get("ticks") is not None:
        nodes["tcu"] = {k: tcu.get(k)
                        for k in ("node", "ticks", "overruns", "period_jitter_us", "latency_us", "exec_us")}
    if base is not None:
        nodes["baseline"] = base["rt"]
    rx = parse_rx(err["emu"])
    rx.update({k: v for k, v in parse_rx(err["tcu"]).items() if k == "tcu"})
    m = re.search(r"ran (\d+) ticks in ([\d.]+) s wall", err["emu"])
    plant_ticks = int(m.group(1)) if m else None
    result["nodes"] = nodes
    result["rx"] = rx
    result["frames"] = {
        "lost_total": sum(c["lost"] for c in rx.values()), "invalid_total": sum(c["invalid"] for c in rx.values()),
        "plant_ticks": plant_ticks, "tcu_control_steps": tcu.get("control_steps"),
        "tcu_watchdog_steps": tcu.get("watchdog_steps"), "tcu_steps_on_drv_request": tcu.get("steps_on_drv_request")}
    on_frames = None if tcu.get("control_steps") is None else tcu["control_steps"] - (tcu.get("watchdog_steps") or 0)
    # plant ticks the TCU ran no frame-triggered step for (its trigger lost); watchdog steps are extra
    result["frames"]["tcu_ticks_without_step"] = None if plant_ticks is None or on_frames is None \
        else plant_ticks - on_frames
    if base is not None:
        result["baseline"] = {"stall_events": base["stall_events"], "late_starts": base["late_starts"],
                              "stalls_over_2ms": base["stalls_over_2ms"][:50],
                              "stalls_over_2ms_n": len(base["stalls_over_2ms"])}
    if steal_before and steal_after:
        result["cpu_steal_s_during_run"] = {k: round(steal_after[k] - steal_before[k], 2) for k in steal_after
                                            if k in steal_before}
    result["launch"] = (emu.get("runs") or [None])[0]
    result["machine"]["loadavg_before_after"] = [load_before, _loadavg()]
    result["targets"] = _targets(result)
    emit(result, _table(result) if args.table else None)
    return 0


def _shown(cmd: list[str], py: str) -> str:
    """The command as a user would type it: ``python`` for this interpreter, ``chrt`` by name."""
    return " ".join("python" if c == py else Path(c).name if c == shutil.which("chrt") else c for c in cmd)


def _targets(r: dict) -> dict:
    project = {k: v for k, v in r["nodes"].items() if k != "baseline"}
    p99 = {k: (v.get("period_jitter_us") or {}).get("p99") for k, v in project.items()}
    over = {k: v.get("overruns") for k, v in project.items()}
    base = r["nodes"].get("baseline", {})
    return {
        "jitter_p99_le_1ms": {"met": all(x is not None and x <= JITTER_P99_TARGET_US for x in p99.values()),
                              "p99_us": p99, "baseline_p99_us": (base.get("period_jitter_us") or {}).get("p99")},
        "no_overruns": {"met": not any(over.values()), "overruns": over, "baseline_overruns": base.get("overruns")},
        "no_lost_frames": {"met": r["frames"]["lost_total"] == 0 and r["frames"]["invalid_total"] == 0
                           and not r["frames"]["tcu_ticks_without_step"],
                           "lost": r["frames"]["lost_total"], "invalid": r["frames"]["invalid_total"],
                           "tcu_ticks_without_step": r["frames"]["tcu_ticks_without_step"]},
    }


def _table(r: dict) -> str:
    rows = []
    for name, v in r["nodes"].items():
        j, lat, ex, late = (v.get(k) or {} for k in ("period_jitter_us", "latency_us", "exec_us", "lateness_us"))
        c = r["rx"].get(name, {})
        rows.append([name, v.get("ticks"), v.get("overruns"), j.get("p50"), j.get("p99"), j.get("max"), late.get("p99"),
                     late.get("max"), ex.get("p99"), lat.get("p50"), lat.get("p99"), lat.get("max"), c.get("lost"),
                     c.get("invalid")])
    head = ["node", "ticks", "overruns", "jit p50", "jit p99", "jit max", "late p99", "late max", "task p99",
            "lat p50", "lat p99", "lat max", "lost", "invalid"]
    t = r["targets"]
    f = r["frames"]
    notes = [f"us; {r['config']['duration_s']:g} s real time over udp_multicast in a private namespace; lat = TCU "
             "latency from VEH_Speeds (kernel rx stamp) to its command frames sent",
             f"plant ticks {f['plant_ticks']}, TCU steps {f['tcu_control_steps']} (watchdog {f['tcu_watchdog_steps']}, "
             f"ticks without a step {f['tcu_ticks_without_step']}); launch lock-up "
             f"{(r.get('launch') or {}).get('lockup_time_s')} s",
             f"baseline stalls {(r.get('baseline') or {}).get('stall_events')}; CPU steal during the run "
             f"{r.get('cpu_steal_s_during_run')} s",
             f"targets: jitter p99 <= 1 ms {'met' if t['jitter_p99_le_1ms']['met'] else 'NOT met'}; no overruns "
             f"{'met' if t['no_overruns']['met'] else 'NOT met'}; no lost frames "
             f"{'met' if t['no_lost_frames']['met'] else 'NOT met'}",
             "process CPU s / involuntary ctx switches: " + ", ".join(
                 f"{k} {v['cpu_s']} / {v['involuntary_ctx_switches']}" for k, v in r["process"].items()),
             f"load average (1, 5, 15 min) before/after: {r['machine']['loadavg_before_after']}"]
    notes += [f"WARNING: {w}" for w in r.get("warnings", [])]
    return format_table(head, rows, decimals=(0,) * 3 + (1,) * 9 + (0, 0)) + "\n" + "\n".join(notes)


def _loadavg() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


# --------------------------------------------------------------------------- main
def netns_unavailable() -> str | None:
    """``None`` when a private network namespace can be made here, else why not (as tests/netns.py)."""
    if not shutil.which("unshare") or not shutil.which("ip"):
        return "unshare/ip not installed"
    r = subprocess.run(["unshare", "-n", "sh", "-c", "ip link set lo up"], capture_output=True, text=True)
    return None if r.returncode == 0 else f"cannot create a network namespace: {r.stderr.strip()}"


def rerun_in_netns(prog: str, script: str, argv: list[str]) -> int:
    """Run ``script`` again with ``--_in-netns`` and ``argv`` under ``unshare -n``: its status, or 2 (said on
    stderr as ``prog``) when no private network namespace can be made here."""
    reason = netns_unavailable()
    if reason:
        print(f"{prog}: error: {reason}", file=sys.stderr)
        return 2
    inner = [sys.executable, str(Path(script).resolve()), "--_in-netns", *argv]
    return subprocess.run(["unshare", "-n", *inner]).returncode


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="bench_realtime", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--duration", type=float, default=30.0, metavar="S", help="real-time seconds (default 30)")
    p.add_argument("--scenario", default="paper-2", help="launch scenario (default paper-2)")
    p.add_argument("--mode", choices=("hev", "ice"), default="hev", help="TCU mode (default hev)")
    p.add_argument("--sched-fifo", type=int, default=None, metavar="PRIO",
                   help="run the three processes under chrt -f PRIO (SCHED_FIFO; needs the right to): shows what the "
                        "guest's scheduler contributes to the stalls (default: normal scheduling)")
    p.add_argument("--table", action="store_true", help="also print a readable table (on stderr)")
    p.add_argument("--_in-netns", dest="in_netns", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--_baseline", dest="baseline", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--_out", dest="out", help=argparse.SUPPRESS)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    argv = sys.argv[1:] if argv is None else argv
    args = parser.parse_args(argv)
    if not args.duration > 0:
        parser.error("--duration must be > 0")
    if args.sched_fifo is not None and not 1 <= args.sched_fifo <= 99:
        parser.error("--sched-fifo: a priority from 1 to 99")
    if args.baseline:
        return baseline(args.duration, args.out)
    if args.in_netns:
        return run_inside(args)
    return rerun_in_netns("bench_realtime", __file__, argv)


if __name__ == "__main__":
    sys.exit(main())
