"""``hil-launch``: the paper's launches, ICE against HEV, on a CAN bus in one process, recorded in Rerun.

The four emulators and the TCU run as separate bus nodes (each its own python-can bus
object) in lockstep on this project's in-process interface ``inproc`` (:mod:`dbc.inproc`), so it
needs no vcan and no root; ``-i virtual`` runs the same launch frame for frame on python-can's
own virtual bus, about half as fast. Each chosen scenario runs in each chosen mode; a bus logger
node sees every frame, and every figure of the summary comes from the plant's truth frames as
they crossed the bus.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
import uuid
from typing import Sequence
from pathlib import Path

from dbc.bus import BusOpenError, add_bus_arguments, bus_config, check_log_path, open_bus
from dbc.cli import (EXIT_FAILED, EXIT_USAGE, add_version, exit_status, plain, positive_seconds,
                     raise_if_stopped, stop_on_signals, default_signals)
from dbc.codec import Codec
from dbc.config import ConfigError
from dbc.recording import (ColumnRecorder, RecordingError, add_recording_arguments, close_recording, open_recording,
                           run_prefix)
from dbc.secoc import add_secoc_arguments, banner as secoc_banner, keys_from_args
from dbc.summary import compare, run_failed
from ecu_emulators.faults import check_within_run, parse_faults
from ecu_emulators.params import DEFAULT_VEHICLE, load_vehicle
from ecu_emulators.scenario import DEFAULT_SCENARIOS, load_scenarios
from tcu.control import CONTROLLERS, make_controller
from tcu.params import DEFAULT_TCU_PARAMS, load_tcu_params
from tcu.state import load_state, save_state

from tcu.diag.dtc import FaultMemory, load_dtc_table

from . import figures
from dbc.blueprint import launch_blueprint, log_series_styles
from .diag import UDSONCAN_MISSING, dtc_cell, udsoncan_available
from .launch import LaunchRun

PAPER_SCENARIOS = ("paper-1", "paper-2")
MODES = ("ice", "hev")
#: [P19]'s figures, for the table (rise in K; EM switch-on s; peak reduction K; rise reduction %)
PAPER = {"paper-1": "EM on at ~0.7 s, peak ~7 K lower, ~20 % less rise",
         "paper-2": "rise 33 K ICE / 18 K HEV, ~45 % less"}


def _run_paths(path: str | None, scenario: str, mode: str, several: bool, controller: str = "mpc") -> str | None:
    if path is None or not several:
        return path
    p = Path(path)
    tag = "" if controller == "mpc" else f"-{controller}"
    return str(p.with_name(f"{p.stem}-{scenario}-{mode}{tag}{''.join(p.suffixes)}"))


def compare_controllers(runs: list[dict]) -> list[dict]:
    """MPC against each other law per scenario and mode: the MPC's figure minus the other's."""
    by = {(r["scenario"], r["mode"], r.get("controller", "mpc")): r for r in runs}
    out = []
    for (scenario, mode, ctl), other in by.items():
        mpc = by.get((scenario, mode, "mpc"))
        if ctl == "mpc" or mpc is None:
            continue
        d = lambda k: None if mpc[k] is None or other[k] is None else round(mpc[k] - other[k], 2)
        out.append({"scenario": scenario, "mode": mode, "controller": ctl,
                    **{f"{k}_mpc_minus_{ctl}": d(k) for k in ("theta_cm_rise_C", "theta_cm_peak_C", "slip_energy_kJ",
                                                            "lockup_time_s", "lockup_jerk_m_s3", "omega_e_min_rad_s")}})
    return out


def format_table(runs: list[dict], comparisons: list[dict], controllers: Sequence[dict] = ()) -> str:
    head = (f"{'scenario':9s} {'ctl':3s} {'mode':4s} {'theta0':>7s} {'peak':>7s} {'rise':>6s} {'EM on':>6s} "
            f"{'EM max':>6s} {'lock-up':>7s} {'t_eng':>5s} {'E_slip':>7s} {'we_min':>7s} {'viol':>4s} "
            f"{'j_lock':>6s} {'lurch':>5s} {'j_slip':>6s}")
    lines = [head, f"{'':9s} {'':3s} {'':4s} {'degC':>7s} {'degC':>7s} {'K':>6s} {'s':>6s} {'N*m':>6s} {'s':>7s} "
                   f"{'s':>5s} {'kJ':>7s} {'rad/s':>7s} {'':>4s} {'m/s^3':>6s} {'m/s^2':>5s} {'m/s^3':>6s}"]
    fmt = lambda x, spec: "-" if x is None else format(x, spec)
    for r in runs:
        lines.append(f"{r['scenario']:9s} {r.get('controller', 'mpc'):3s} {r['mode']:4s} {r['theta_cm_initial_C']:7.1f} "
                     f"{r['theta_cm_peak_C']:7.1f} {r['theta_cm_rise_C']:6.1f} {fmt(r['em_on_time_s'], '6.2f'):>6s} "
                     f"{r['em_torque_max_Nm']:6.1f} {fmt(r['lockup_time_s'], '7.2f'):>7s} "
                     f"{fmt(r['engagement_time_s'], '5.2f'):>5s} {r['slip_energy_kJ']:7.1f} "
                     f"{r['omega_e_min_rad_s']:7.1f} {r['constraint_violations']:4d} "
                     f"{fmt(r['lockup_jerk_m_s3'], '6.1f'):>6s} {fmt(r['lurch_m_s2'], '5.2f'):>5s} "
                     f"{fmt(r['jerk_max_slip_m_s3'], '6.1f'):>6s}")
    if any("dtcs" in r for r in runs):  # the DTCs each run's TCU set, as a tester read them (SAE J2012 form)
        lines[0] += "  DTCs (read through UDS)"
        for i, r in enumerate(runs):
            lines[2 + i] += "  " + (dtc_cell(r) or "none")
    for r in runs:
        if r.get("failure"):
            lines.append(f"{r['scenario']} {r.get('controller', 'mpc')} {r['mode']}: {r['failure']}")
    for c in comparisons:
        tag = "" if c.get("controller", "mpc") == "mpc" else f" ({c['controller']})"
        if c.get("no_comparison"):
            lines.append(f"{c['scenario']}{tag}: no comparison: {c['no_comparison']}   [P19]: "
                         f"{PAPER.get(c['scenario'], '-')}")
            continue
        lines.append(f"{c['scenario']}{tag}: HEV heats {fmt(c['rise_reduction_pct'], '.1f')} % less than ICE, peak "
                     f"{c['peak_reduction_C']:.1f} K lower   [P19]: {PAPER.get(c['scenario'], '-')}")
    for c in controllers:
        o = c["controller"]
        lines.append(f"{c['scenario']} {c['mode']}: MPC - {o.upper()}: rise "
                     f"{fmt(c[f'theta_cm_rise_C_mpc_minus_{o}'], '+.1f')} K, "
                     f"E_slip {fmt(c[f'slip_energy_kJ_mpc_minus_{o}'], '+.1f')} kJ, lock-up "
                     f"{fmt(c[f'lockup_time_s_mpc_minus_{o}'], '+.2f')} s, lock-up jerk "
                     f"{fmt(c[f'lockup_jerk_m_s3_mpc_minus_{o}'], '+.1f')} m/s^3")
    hev = [r for r in runs if r["mode"] == "hev"]
    if hev:
        lines += ["", battery_table(hev)]
    for r in runs:
        if "launches" in r:
            lines += ["", launch_table(r)]
    return "\n".join(lines)


#: the columns of a stop-and-go cycle's per-launch table: (JSON key, heading, unit, format)
LAUNCH_COLUMNS = (("t_request_s", "t_req", "s", "7.1f"), ("theta_cm_peak_C", "peak", "degC", "7.1f"),
                  ("theta_cm_rise_C", "rise", "K", "6.1f"), ("lockup_time_s", "lock-up", "s", "7.2f"),
                  ("slip_energy_kJ", "E_slip", "kJ", "7.1f"), ("soc_end_pct", "SOC end", "%", "7.1f"),
                  ("em_winding_peak_C", "theta_w", "degC", "7.1f"), ("lockup_jerk_m_s3", "j_lock", "m/s^3", "6.1f"),
                  ("lurch_m_s2", "lurch", "m/s^2", "5.2f"), ("jerk_max_slip_m_s3", "j_slip", "m/s^3", "6.1f"))


def launch_table(run: dict) -> str:
    """A stop-and-go cycle's launches (issue 22), one row each: the time of its request, the clutch's peak and
    rise, lock-up, slip energy, SOC at its end, the winding's peak, the jerk at lock-up, the lurch and the jerk
    while slipping (a launch warned of fade from its start is shifted, ``[fade]``); then the cycle's regenerated energy and its
    simulated duration."""
    fmt = lambda x, spec: "-" if x is None else format(x, spec)  # noqa: E731
    w = lambda spec: int(spec.split(".")[0])  # noqa: E731
    title = f"{run['scenario']} {run.get('controller', 'mpc')} {run['mode']}"
    head = f"{'launch':>6s} " + " ".join(f"{h:>{w(f)}s}" for _, h, _, f in LAUNCH_COLUMNS)
    units = f"{'':6s} " + " ".join(f"{u:>{w(f)}s}" for _, _, u, f in LAUNCH_COLUMNS)
    rows = [f"{r['launch']:6d} " + " ".join(f"{fmt(r.get(k), f):>{w(f)}s}" for k, _, _, f in LAUNCH_COLUMNS)
            + ("  fade warning" + (" from its start" if r.get("fade_warning_at_start") else "")
               if r.get("fade_warning") else "")
            + (f"  waited {r['launch_inhibited_s']:.1f} s to cool" if r.get("launch_inhibited_s") else "")
            + (f"  {r['failure']}" if r.get("failure") else "") for r in run["launches"]]
    warned = run.get("overheat_warning_launch")
    tail = (f"{title}: {len(run['launches'])} launches in {run['duration_s']:.1f} s simulated, "
            f"regenerated {run['regen_energy_Wh']:.2f} Wh, fade warning "
            + ("never" if warned is None else f"from launch {warned}")
            + (" (interrupted)" if run.get("interrupted") else ""))
    return "\n".join([f"{title}: per launch", head, units, *rows, tail])


#: the battery & EM columns of the HEV runs: (JSON key, heading, unit, format)
BATTERY_COLUMNS = (("soc_initial_pct", "SOC0", "%", "6.1f"), ("soc_final_pct", "SOC end", "%", "7.1f"),
                   ("battery_energy_Wh", "E_bat", "Wh", "6.2f"), ("pack_voltage_min_V", "V_min", "V", "6.1f"),
                   ("pack_current_max_A", "I_max", "A", "6.0f"), ("em_winding_peak_C", "theta_w", "degC", "7.1f"),
                   ("em_assist_limited_s", "limited", "s", "7.2f"))


def battery_table(runs: list[dict]) -> str:
    """The 48 V pack and the EM of each run (issue 21): SOC at the start and the end, the energy drawn, the lowest
    pack voltage and the largest current, the winding's peak, the time the assist was cut by a limit."""
    fmt = lambda x, spec: "-" if x is None else format(x, spec)  # noqa: E731
    w = lambda spec: int(spec.split(".")[0])  # noqa: E731
    head = f"{'battery & EM':18s} " + " ".join(f"{h:>{w(f)}s}" for _, h, _, f in BATTERY_COLUMNS)
    units = f"{'':18s} " + " ".join(f"{u:>{w(f)}s}" for _, _, u, f in BATTERY_COLUMNS)
    rows = [f"{r['scenario']:9s} {r.get('controller', 'mpc'):3s} {r['mode']:4s} "
            + " ".join(f"{fmt(r.get(k), f):>{w(f)}s}" for k, _, _, f in BATTERY_COLUMNS) for r in runs]
    return "\n".join([head, units, *rows])


def fmt_rise(rise: float | None) -> str:
    """The clutch temperature rise for a progress line, K."""
    return "-" if rise is None else f"{rise:.1f} K"


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="hil-launch", description=plain(__doc__), formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="example: hil-launch --scenario paper-2 --json out.json --save out.rrd && rerun out.rrd\n\n"
               "exit status: 0 done, 1 a run failed (it raised, or without --fault a launch went to SafeState or did "
               "not lock up within the run, --duration's included: the table says why), 2 usage error, 130/143 "
               "stopped by SIGINT/SIGTERM (the "
               "finished runs' table, JSON and recording are complete)")
    add_version(p)
    p.add_argument("--scenario", default="all", metavar="NAME[,NAME...]|all",
                   help="comma-separated scenarios from the scenario file, or 'all' for the paper's (paper-1, "
                        "paper-2); default all. A stop-and-go cycle (stop-and-go: 20 uphill launches) prints a "
                        "table per launch and its JSON run gains launches, regen_energy_Wh, "
                        "overheat_warning_launch, duration_s")
    p.add_argument("--modes", default="ice,hev", help="comma-separated: ice (s = 0, no EM), hev (s = 1); default both")
    p.add_argument("--controllers", default="mpc", metavar="LIST",
                   help=f"comma-separated TCU Slipping-phase laws ({', '.join(CONTROLLERS)}); each runs every "
                        "scenario and mode, and the table compares them; default mpc")
    p.add_argument("--json", metavar="FILE", help="write the summary as JSON")
    p.add_argument("--log", metavar="FILE", help="CAN trace of every frame by python-can's loggers, format from the "
                   "extension (.blf, .asc, .log, .mf4, .csv, .trc); with several runs, one file per run named "
                   "FILE-<scenario>-<mode>.<ext>")
    p.add_argument("--duration", type=positive_seconds, metavar="SECONDS",
                   help="simulated seconds per run, finite and > 0 (default: the scenario's)")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="inject a fault in the emulators, repeatable (syntax: python -m ecu_emulators --help)")
    p.add_argument("--dtcs", action="store_true",
                   help="read the TCU's DTCs (and each emulated ECU's, JSON ecu_dtcs) through UDS at the end of "
                        "every run (a tester on the bus: "
                        "ReadDTCInformation by status mask 0xAF, the DTCs that failed since the last clear), also "
                        "without a fault: the table's DTC column and each JSON run's dtcs; with --fault (or a "
                        "scenario's faults) they are read anyway. Needs udsoncan (pip install -e '.[diag]')")
    p.add_argument("--figures", metavar="DIR", help="write the paper's Figs. 4-9 as PNG files into DIR (created if "
                   "missing; its parent must exist): per scenario the speeds with their set points, the torques "
                   "reduced to the engine shaft and the clutch temperature, ICE and HEV overlaid, of the first "
                   "controller (a stop-and-go cycle: one figure of theta_cm, SOC and the EM winding over the cycle, ICE "
                   "and HEV overlaid); needs matplotlib (pip install -e '.[figures]')")
    p.add_argument("--tcu-state", metavar="FILE", help="what the TCU learnt of the car (tcu --state's file: the "
                   "engine's torque build-up, the clutch's friction level and kiss point) and its fault memory "
                   "(each run an operation cycle of the DTCs): read before the first run if it exists, carried "
                   "from each run to the next in the order they run, written after each; without it every run's "
                   "TCU starts from its nominal models and a cleared fault memory")
    p.add_argument("--params", default=str(DEFAULT_VEHICLE), metavar="FILE", help="vehicle parameter file of the emulators")
    p.add_argument("--tcu-params", default=str(DEFAULT_TCU_PARAMS), metavar="FILE", help="TCU parameter file")
    p.add_argument("--scenarios", default=str(DEFAULT_SCENARIOS), metavar="FILE", help="scenario file")
    add_secoc_arguments(p)
    add_recording_arguments(p, save_default="launch.rrd")
    add_bus_arguments(p, title="bus arguments (python-can; default: this project's in-process interface inproc, "
                               "a new channel per run, whatever CAN_INTERFACE or a python-can config file say; "
                               "with -i the same job runs on that bus, its other options also from CAN_CHANNEL/"
                               "CAN_BITRATE or the config file; -i virtual: python-can's own in-process bus, the "
                               "same launch frame for frame, about half as fast)")
    return p


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    if not modes or any(m not in MODES for m in modes):
        parser.error(f"--modes: expected a comma-separated list of {', '.join(MODES)}, got {args.modes!r}")
    controllers = [c.strip() for c in args.controllers.split(",") if c.strip()]
    if not controllers or any(c not in CONTROLLERS for c in controllers):
        parser.error(f"--controllers: expected a comma-separated list of {', '.join(CONTROLLERS)}, "
                     f"got {args.controllers!r}")
    try:
        codec = Codec()
        vehicle = load_vehicle(args.params)
        tcu_params = load_tcu_params(args.tcu_params, codec)
        for c in controllers:  # what each run's TCU builds at its start (the MPC set up), here before any run
            for m in modes:
                make_controller(c, tcu_params, m)
        scenarios = load_scenarios(args.scenarios)
        names = list(PAPER_SCENARIOS) if args.scenario == "all" else \
            list(dict.fromkeys(n.strip() for n in args.scenario.split(",") if n.strip()))
        if not names:
            raise ConfigError("--scenario: name at least one scenario, or all")
        for n in names:
            if n not in scenarios:
                raise ConfigError(f"{args.scenarios}: unknown scenario {n!r} (expected one of "
                                  f"{', '.join(scenarios)} or all)")
        faults = tuple(parse_faults(args.fault, codec))
        for n in names:
            parse_faults(scenarios[n].faults, codec, f"{args.scenarios}: [{n}].faults:")
            check_within_run(faults, scenarios[n].duration_s if args.duration is None else args.duration, n)
        bus = None
        if "interface" in args:  # another bus than the embedded in-process one
            bus = bus_config(args)
            open_bus(bus).shutdown()  # fails here, before a recording file exists, if it cannot open
        if args.log:
            check_log_path(args.log, fd=not args.no_secoc)
        for out in (args.save, args.json, args.figures, args.tcu_state):
            if out and not Path(out).resolve().parent.exists():
                raise ConfigError(f"{out}: directory {Path(out).resolve().parent} does not exist")
        if args.figures:
            if Path(args.figures).exists() and not Path(args.figures).is_dir():
                raise ConfigError(f"--figures {args.figures}: not a directory")
            why = figures.missing()
            if why:
                raise ConfigError(why)
        keys = keys_from_args(args)
        if keys is not None:
            keys.require(codec, codec.by_name)
            if bus is not None:
                bus.setdefault("fd", True)  # the secured frames are CAN FD
        saved = load_state(args.tcu_state) if args.tcu_state else None
        learnt = saved.learnt if saved is not None else None
        dtcs = FaultMemory(load_dtc_table(), saved.dtcs if saved is not None else None) if args.tcu_state else None
        read_dtcs = udsoncan_available()
        if args.dtcs and not read_dtcs:
            raise ConfigError(f"--dtcs: {UDSONCAN_MISSING}")
        plan = [(s, m, c) for s in names for c in controllers for m in modes]
        rec = open_recording(args, args.recording_id or f"hil-launch-{uuid.uuid4().hex[:8]}",
                             launch_blueprint([(s, m) for s, m, c in plan if c == controllers[0]]), prog="hil-launch")
    except (ConfigError, BusOpenError, RecordingError) as exc:
        print(f"hil-launch: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    print(f"hil-launch: {secoc_banner(keys)}", file=sys.stderr)
    if not read_dtcs and (faults or any(scenarios[n].faults for n in names)):
        print(f"hil-launch: the DTCs are not read: {UDSONCAN_MISSING}", file=sys.stderr)

    stop_on_signals()
    runs: list[dict] = []
    drawn: dict[tuple[str, str], list] = {}  # (scenario, mode) -> frames of the first controller's runs
    cycles: dict[tuple[str, str], list] = {}  # the same of the stop-and-go cycles
    status = 0
    run = None
    try:
        for i, (s, m, c) in enumerate(plan, 1):
            raise_if_stopped()
            prefix = run_prefix(s, m, c)
            log_series_styles(rec, prefix, m)
            tag = "" if len(controllers) == 1 else f" {c}"
            print(f"[{i}/{len(plan)}] {s} {m}{tag}: running ...", end="", file=sys.stderr, flush=True)
            t0 = time.monotonic()
            run = LaunchRun(scenarios[s], m, vehicle, tcu_params, ColumnRecorder(rec, prefix), bus=bus, faults=faults,
                            trace_path=_run_paths(args.log, s, m, len(plan) > 1, c), duration_s=args.duration,
                            controller=c, keys=keys, tcu_learnt=learnt, tcu_dtcs=dtcs,
                            read_dtcs=read_dtcs and bool(faults or scenarios[s].faults or args.dtcs))
            summary = {**run.run(), "controller": c}
            raise_if_stopped()  # a signal whose exception the run swallowed: this run is not a finished one
            if args.tcu_state:
                learnt = run.learnt
                save_state(args.tcu_state, run.tcu_controller.observer.state, time.time(), learnt,
                           run.tcu.dtcs.as_dict())
            runs.append(summary)
            if args.figures and c == controllers[0]:
                (cycles if scenarios[s].cycle else drawn)[(s, m)] = run.frames
            t_lock, why = summary["lockup_time_s"], summary["failure"]
            print(f" done in {time.monotonic() - t0:.1f} s: rise {fmt_rise(summary['theta_cm_rise_C'])}, "
                  + (why if why else f"lock-up {t_lock} s"), file=sys.stderr)
            if run_failed(summary, bool(faults or scenarios[s].faults)):
                status = EXIT_FAILED  # a healthy car that did not launch: the run failed (--duration too short too)
    except KeyboardInterrupt as exc:
        kept = ""
        if run is not None and run.summary is not None and run.summary.get("interrupted"):
            runs.append({**run.summary, "controller": run.controller})  # a cycle: its finished launches
            kept = f" and the {len(run.summary['launches'])} finished launch(es) of the cycle under way"
        print(f" interrupted ({exc}): keeping the {len(runs) - bool(kept)} finished run(s){kept}", file=sys.stderr)
        status = exit_status(exc)
    except BusOpenError as exc:
        print(f"\nhil-launch: error: {exc}", file=sys.stderr)
        status = EXIT_USAGE
    except Exception as exc:  # a run that raised: say what, keep what finished
        print(f"\nhil-launch: error: run failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        status = EXIT_FAILED
    finally:
        default_signals()  # a second Ctrl-C while closing still stops
        close_recording(rec)
    comparisons = [{**cmp, "controller": c} for c in controllers
                   for cmp in compare([r for r in runs if r["controller"] == c])]
    versus = compare_controllers(runs)
    if runs:
        print(format_table(runs, comparisons, versus))
    if args.json:
        doc = {"runs": runs, "comparisons": comparisons, "controllers": versus}
        Path(args.json).write_text(json.dumps(doc, indent=2) + "\n")
    if args.save:
        print(f"recording: {args.save} (open it with: rerun {args.save})", file=sys.stderr)
    if drawn or cycles:
        d = vehicle.plant.driveline
        paths = figures.write_figures(drawn, args.figures, tcu_params.setpoints, d.r_2 / d.r_1) if drawn else []
        paths += figures.write_cycle_figures(cycles, args.figures) if cycles else []
        print(f"figures: {', '.join(str(p) for p in paths)}", file=sys.stderr)
    return status


if __name__ == "__main__":
    sys.exit(main())
