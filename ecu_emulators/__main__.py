"""``python -m ecu_emulators``: the emulated engine ECU, clutch actuator, EM inverter and plant.

Runs all four nodes, or a subset (``--nodes``) so that a real ECU can take the place of
one, on any python-can bus (default socketcan ``vcan0``), in lockstep with the plant as
time master or in real time.
"""
from __future__ import annotations

import sys

if __name__ == "__main__":  # ``python -m ecu_emulators``: a SocketCAN device that is not there said before the imports below
    from dbc.busprobe import said_missing_socketcan  # (python-can's and this package's: seconds on a small machine)

    if said_missing_socketcan("ecu_emulators"):
        sys.exit(2)  # dbc.cli.EXIT_USAGE

import argparse
import json
import os
import time
from pathlib import Path

import can

from dbc.blueprint import launch_blueprint, log_series_styles
from dbc.bus import BusOpenError, add_bus_arguments, bus_config, check_log_path, open_bus
from dbc.cli import (EXIT_FAILED, EXIT_USAGE, add_version, exit_status, plain, positive_seconds, raise_if_stopped,
                     stop_on_signals, default_signals)
from dbc.codec import Codec
from dbc.config import ConfigError
from dbc.monitor import BusMonitor, CanTrace
from dbc.realtime import RtStats
from dbc.recording import (DEFAULT_RECORDING_ID, ColumnRecorder, RecordingError, add_recording_arguments,
                            close_recording, open_recording, record_rx_counts, run_prefix, viewer_address)
from dbc.secoc import add_secoc_arguments, banner as secoc_banner, keys_from_args
from dbc.summary import VERDICT_MESSAGES, CycleSummary, RunSummary, paper_constraints, run_failed

from .faults import __doc__ as _FAULTS_DOC, check_within_run, parse_faults
from .lockstep import LockstepError
from .params import DEFAULT_VEHICLE, VehicleParams, load_vehicle
from .recording import record_plant
from .registry import NODE_NAMES, NODES
from .runner import build_nodes, plant_node, run_lockstep, run_realtime
from .scenario import DEFAULT_SCENARIOS, load_scenarios

#: ticks between flushes of the recording and the trace: 0.2 s of simulated time
FLUSH_TICKS = 20
#: ticks between two writes of the --json summary so far: 1 s of simulated time
JSON_TICKS = 100

FAULT_HELP = "faults:\n" + _FAULTS_DOC.split("\n\n", 1)[1]

EPILOG = "nodes:\n" + "".join(f"  {n.name:9s} {n.description}\n" for n in NODES) + """\
The TCU is a separate program: `tcu --channel vcan0`.

examples:
  python -m ecu_emulators --scenario paper-2 --lockstep          # all four on vcan0, waits for the TCU
  python -m ecu_emulators --nodes plant,ecm,inverter --realtime  # a real clutch actuator on the bus
  python -m ecu_emulators -i udp_multicast -c 239.74.163.2 --realtime --duration 30 --log bench.blf
  python -m ecu_emulators --fault drop:VEH_Speeds@1.0+0.2 --fault noise:ECM_Status.EngineSpeed@0.5,sigma=5

exit status: 0 done, 1 a node stayed silent in lockstep, or (with the plant here and no fault injected, by
--fault or by the scenario) the launch did not lock up within the run or the TCU went to SafeState (the
--json summary's "failure" says why), 2 usage error, 130/143 stopped by SIGINT/SIGTERM
(the recording, the trace and the --json summary are complete up to the stop)

""" + FAULT_HELP


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m ecu_emulators", description=plain(__doc__),
                                epilog=plain(EPILOG), formatter_class=argparse.RawDescriptionHelpFormatter)
    add_version(p)
    p.add_argument("--nodes", default=",".join(NODE_NAMES),
                   help=f"comma-separated nodes to run here (default: all of {','.join(NODE_NAMES)})")
    p.add_argument("--scenario", default="paper-2",
                   help="launch scenario from the scenario file: paper-1 (clutch at 190 degC, 10 deg slope), "
                        "paper-2 (210 degC, 10 deg), flat (40 degC, 0 deg); default paper-2")
    p.add_argument("--mode", choices=("hev", "ice"), default=None,
                   help="the TCU's mode on this bus (tcu --mode), to name this run by: the --json summary's mode "
                        "(null without it: the emulators run the same either way) and the recording's paths "
                        "/<scenario>/<mode>/ (hev without it, the TCU's default)")
    p.add_argument("--scenarios", default=str(DEFAULT_SCENARIOS), metavar="FILE",
                   help="scenario file (TOML, every value with unit and source); default: the shipped one")
    p.add_argument("--params", default=str(DEFAULT_VEHICLE), metavar="FILE",
                   help="vehicle parameter file (TOML, every value with unit and source); default: the shipped one")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", dest="lockstep", action="store_true", default=True,
                      help="deterministic: the plant advances a 10 ms tick only when every node (the TCU too) "
                           "has answered; runs as fast as the slowest node (default)")
    mode.add_argument("--realtime", dest="lockstep", action="store_false",
                      help="10 ms tasks on wall-clock deadlines; the plant integrates with whatever it last received")
    p.add_argument("--duration", type=positive_seconds, default=None, metavar="SECONDS",
                   help="simulated seconds to run, finite and > 0 (default: the scenario's duration)")
    p.add_argument("--join-timeout", type=positive_seconds, default=30.0, metavar="SECONDS",
                   help="lockstep: how long the first tick waits for every node (the TCU too) to answer (default 30)")
    p.add_argument("--tick-timeout", type=positive_seconds, default=5.0, metavar="SECONDS",
                   help="lockstep: how long a later tick waits for a node's answer before the run stops with "
                        "status 1 (default 5; a TCU restarted mid-run needs its start-up time, 2-3 s on 2 cores)")
    p.add_argument("--log", metavar="FILE", help="CAN trace of everything on the bus by python-can's loggers, format "
                   "from the extension (.blf, .asc, .log, .mf4, .csv, .trc)")
    p.add_argument("--json", metavar="FILE", help="write the launch summary, from the frames as they crossed the bus "
                   "(needs the plant here; its mode is null: the emulators do not know the TCU's), and the "
                   "real-time figures of every node")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="inject a fault, repeatable: KIND:TARGET[@START[+DURATION]][,KEY=VALUE...], kinds "
                        "drop, freeze-counter, corrupt-crc, flip-bits (MESSAGE); stuck, noise, offset (MESSAGE.SIGNAL); "
                        "delay (MESSAGE, delay=s); babble (CAN id, rate=frames/s); die (NODE). Times in s of "
                        "sim time. E.g. drop:VEH_Speeds@1.0+0.2  stuck:VEH_Speeds.WheelSpeed@0.8,value=0  "
                        "babble:0x001@1+2,rate=2000  die:ecm@1.5+0.5")
    add_secoc_arguments(p)
    add_recording_arguments(p)
    add_bus_arguments(p)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    names = [n.strip() for n in args.nodes.split(",") if n.strip()]
    bad = [n for n in names if n not in NODE_NAMES]
    if bad or not names:
        parser.error(f"--nodes: unknown node {bad[0]!r}; expected some of {','.join(NODE_NAMES)}" if bad
                     else "--nodes: name at least one node")
    if args.json and "plant" not in names:
        parser.error("--json needs the plant in --nodes (the summary comes from its truth frames)")
    try:
        vehicle = load_vehicle(args.params)
        scenarios = load_scenarios(args.scenarios)
        if args.scenario not in scenarios:
            raise ConfigError(f"{args.scenarios}: unknown scenario {args.scenario!r} "
                              f"(expected one of {', '.join(scenarios)})")
        scenario = scenarios[args.scenario]
        codec = Codec()
        faults = parse_faults(args.fault, codec)
        parse_faults(scenario.faults, codec, f"{args.scenarios}: [{scenario.name}].faults:")
        cfg = bus_config(args)
        if args.log:
            check_log_path(args.log, fd=not args.no_secoc)
        if args.connect:
            viewer_address(args.connect)
        duration = scenario.duration_s if args.duration is None else args.duration
        check_within_run(faults, duration, scenario.name)
        keys = keys_from_args(args)
        if keys is not None:  # the nodes' messages, and every one when a bus monitor checks them all
            cfg.setdefault("fd", True)  # the secured frames are CAN FD
            dbc_nodes = [n.dbc_node for n in NODES if n.name in names]
            monitored = args.log or args.json or args.save or args.connect or args.spawn
            # the plant's monitor judges the launch (exit status 1), the TCU's phase too
            verdict = list(VERDICT_MESSAGES) if "plant" in names else []
            keys.require(codec, list(codec.by_name) if monitored else
                         [s.name for d in dbc_nodes for s in codec.sent_by(d) + codec.received_by(d)] + verdict)
    except (ConfigError, BusOpenError, RecordingError) as exc:
        print(f"ecu_emulators: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    stop_on_signals()
    if cfg["interface"] in ("virtual", "inproc") and args.lockstep:
        cfg.setdefault("preserve_timestamps", True)

    nodes: dict = {}
    extra_buses: list[can.BusABC] = []
    trace = rec = monitor = recorder = plant = None
    stats: dict[str, RtStats] = {}
    ticks = None
    status = 0
    why: str | None = None  # why the status is 1, in the JSON
    faulted = bool(faults or scenario.faults)
    t0 = time.monotonic()
    constraints = emulator_constraints(vehicle, codec, scenario.cycle)

    # the summary as a fold (dbc.summary): each launch() sums the frames since the last, so the summary so far
    # written every second costs no more at the end of a long real-time run than at its start; a stop-and-go
    # cycle's, each launch too (dbc.summary.cycle_summary)
    fold = (CycleSummary(scenario.name, args.mode, constraints, int(scenario.n_launches)) if scenario.cycle
            else RunSummary(scenario.name, args.mode, constraints))
    taken = 0  # the monitor's frames the fold has

    def launch() -> dict | None:
        """The launch as its frames crossed the bus so far (the plant's monitor), or ``None`` without the plant."""
        nonlocal taken
        if monitor is None or plant is None or not monitor.frames:
            return None
        n = len(monitor.frames)
        row = fold.update(monitor.frames[taken:n])
        taken = n
        return row

    def write_json(run: dict | None, complete: bool, final: bool = False) -> None:
        """The summary so far (every second of simulated time, so a killed run leaves one) and at the end
        (``final``: with the exit status, in ``failure`` why it is 1, and the real-time figures in ``rt``: their
        percentiles cost every sample of the run, 5 nodes x 4 figures, tens of ms at the end of a ten-minute cycle,
        which the summary so far must not take from the 10 ms loop every second; null before)."""
        if not args.json or run is None:
            return
        doc = {"complete": complete, "status": status if final else None, "failure": why if final else None,
               "runs": [run], "rt": [s.report() for s in stats.values()] if final else None}
        tmp = Path(args.json).with_name(Path(args.json).name + ".tmp")
        tmp.write_text(json.dumps(doc, indent=2) + "\n")
        os.replace(tmp, args.json)

    try:
        nodes = build_nodes(names, vehicle, scenario, lambda _n: open_bus(cfg), codec, faults, keys)
        mode = args.mode or "hev"
        rec = open_recording(args, args.recording_id or DEFAULT_RECORDING_ID, launch_blueprint([(scenario.name, mode)]),
                             prog="ecu_emulators")
        log_series_styles(rec, run_prefix(scenario.name, mode), mode)
        # lockstep has no deadline: hand each batch over in the loop, so a SIGKILL loses at most the last
        # 0.2 s; real time keeps the 10 ms task free of it (a worker thread)
        recorder = (ColumnRecorder(rec, run_prefix(scenario.name, mode), background=not args.lockstep)
                    if rec is not None else None)
        plant = plant_node(nodes)
        full = args.log or args.json or recorder is not None
        if full or plant is not None:  # with the plant at least the launch's verdict: the messages it is judged on
            extra_buses.append(open_bus(cfg))
            # lockstep: frames on the simulated time (from the run's wall-clock start); real time: as they came
            trace = CanTrace(args.log, simulated_time=args.lockstep) if args.log else None
            clock = (lambda: plant.tick * plant.dt) if plant is not None else (lambda: max(n.now for n in nodes.values()))
            monitor = BusMonitor(extra_buses[-1], codec, clock, recorder, trace, keep=plant is not None, keys=keys,
                                 messages=None if full else VERDICT_MESSAGES)
        mode = "lockstep" if args.lockstep else "real time"
        print(f"ecu_emulators: {','.join(nodes)} on {cfg['interface']} {cfg.get('channel')}, "
              f"scenario {scenario.name}, {mode}, {duration:g} s", file=sys.stderr)
        print(f"ecu_emulators: {secoc_banner(keys)}", file=sys.stderr)
        progress = _progress(nodes, duration)
        dt = codec.tick_s

        def on_tick(k: int) -> None:
            t = (k + 1) * dt
            if recorder is not None:
                if plant is not None:
                    record_plant(recorder, plant)
                for name, st in stats.items():
                    if st.jitter:
                        recorder.scalar(f"/rt/{name}/period_jitter_us", t, st.jitter[-1] * 1e6)
                        recorder.scalar(f"/rt/{name}/exec_us", t, st.exec_time[-1] * 1e6)
                if k % 10 == 9:
                    for name, n in nodes.items():
                        record_rx_counts(recorder, t, name, n.rx.counts, n.security_events())
            if k % 10 == 9:
                raise_if_stopped()  # a signal whose exception was swallowed somewhere in the tick
            if k % FLUSH_TICKS == FLUSH_TICKS - 1:  # a killed process loses at most 0.2 s
                if recorder is not None:
                    recorder.flush()
                if trace is not None:
                    trace.flush()
            if args.json and k % JSON_TICKS == JSON_TICKS - 1:
                write_json(launch(), complete=False)
            progress(k)

        extra = [monitor] if monitor is not None else []

        def on_wait(text: str) -> None:  # nothing heard: say what for, where
            print(f"ecu_emulators: {text}, on {cfg['interface']} channel {cfg.get('channel')}", file=sys.stderr)

        driver = plant.model.driver if plant is not None else None  # a cycle ends when its driver is done
        until = None if driver is None else (lambda: driver.done)
        if args.lockstep:
            ticks = run_lockstep(nodes, duration, extra=extra, on_tick=on_tick, on_wait=on_wait,
                                 join_timeout_s=args.join_timeout, timeout_s=args.tick_timeout, until=until)
        else:
            ticks = run_realtime(nodes, duration, extra=extra, on_tick=on_tick, stats=stats, on_wait=on_wait,
                                 until=until)
    except BusOpenError as exc:
        print(f"ecu_emulators: error: {exc}", file=sys.stderr)
        status = EXIT_USAGE
    except LockstepError as exc:
        print(f"ecu_emulators: error: {exc}", file=sys.stderr)
        status, why = EXIT_FAILED, str(exc)
    except KeyboardInterrupt as exc:
        print(f"interrupted ({exc}): stopping cleanly", file=sys.stderr)
        status = exit_status(exc)
    finally:
        default_signals()
        if monitor is not None:
            monitor.poll()
        _summary(nodes, ticks, time.monotonic() - t0, stats)
        complete, run = status == 0, launch()
        if complete and run is not None and (failed := run_failed(run, faulted)):
            why, status = f"the launch failed: {failed}", EXIT_FAILED  # a healthy car that did not launch
            print(f"ecu_emulators: {why} (no fault injected): exit status 1", file=sys.stderr)
        write_json(run, complete, final=True)
        if trace is not None:
            trace.stop()
        if recorder is not None:
            recorder.close()
        close_recording(rec)
        for b in [n.bus for n in nodes.values()] + extra_buses:
            b.shutdown()
    return status


def emulator_constraints(vehicle: VehicleParams, codec: Codec, cycle: bool = False):
    """Constraints (7)-(11) of [P19] as the emulators know them: the engine's and the EM's torque
    range and the engine's speed range from the vehicle file, the clutch torque request's range
    from the DBC (the clutch actuator takes a position; its torque limit is the matrix's). The EM's lowest
    torque is 0 in a launch ((9) of [P19]); in a stop-and-go ``cycle`` the inverter's, a generator's (issue 22)."""
    e, inv = vehicle.engine, vehicle.inverter
    T_fc = codec.by_name["TCU_ClutchRequest"].limits["ClutchTorqueRef"]
    T_m_min = inv.T_m_min if cycle else max(inv.T_m_min, 0.0)
    return paper_constraints((e.T_min, e.T_max), T_fc, (T_m_min, inv.T_m_max), (e.omega_min, e.omega_max), 0.0)


def _progress(nodes, duration):
    plant = nodes.get("plant")

    def on_tick(k: int) -> None:
        if plant is not None and (k + 1) % 100 == 0:
            o = plant.model.outputs
            print(f"  t={o.t:6.2f}/{duration:g} s  omega_e={o.omega_e:6.1f} omega_c={o.omega_c:6.1f} rad/s  "
                  f"theta_cm={o.theta_cm:6.1f} degC  {'locked' if o.locked else 'slipping' if o.P_sl > 0 else ''}",
                  file=sys.stderr)
    return on_tick


def _summary(nodes, ticks, wall, stats) -> None:
    if ticks is not None:
        print(f"ran {ticks} ticks in {wall:.2f} s wall", file=sys.stderr)
    for name, n in nodes.items():
        print(f"  {name:9s} {n.rx.counts.line()}", file=sys.stderr)
    for st in stats.values():
        print(f"  {st.report_line()}", file=sys.stderr)
    plant = nodes.get("plant")
    if plant is not None:
        o = plant.model.outputs
        print(f"  plant: t={o.t:.2f} s, theta_cm={o.theta_cm:.2f} degC, E_slip={o.E_sl / 1000:.2f} kJ, "
              f"{'locked' if o.locked else 'not locked'}", file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
