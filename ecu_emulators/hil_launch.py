"""``hil-launch``: the paper's launches, ICE against HEV, on a CAN bus in one process, recorded in Rerun.

The four emulators and the TCU run as separate bus nodes (each its own python-can bus
object) in lockstep on python-can's ``virtual`` bus, so it needs no vcan and no root.
Each chosen scenario runs in each chosen mode; a bus logger node sees every frame, and
every figure of the summary comes from the plant's truth frames as they crossed the bus.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import can
import rerun as rr

from dbc.bus import BusOpenError, add_bus_arguments, bus_config, check_log_path, open_bus
from dbc.codec import Codec, Receiver
from dbc.config import ConfigError
from dbc.recording import APP_ID, ColumnRecorder
from tcu.bus_io import TcuNode, rx_filters
from tcu.control import TcuController
from tcu.params import DEFAULT_TCU_PARAMS, TcuParams, load_tcu_params

from .bench import build_nodes, run_lockstep
from .blueprint import launch_blueprint, series_styles
from .params import DEFAULT_VEHICLE, VehicleParams, load_vehicle
from .scenario import DEFAULT_SCENARIOS, Scenario, load_scenarios
from .summary import compare, summarize

PAPER_SCENARIOS = ("paper-1", "paper-2")
MODES = ("ice", "hev")
#: [P19]'s figures, for the table (rise in K; EM switch-on s; peak reduction K; rise reduction %)
PAPER = {"paper-1": "EM on at ~0.7 s, peak ~7 K lower, ~20 % less rise",
         "paper-2": "rise 33 K ICE / 18 K HEV, ~45 % less"}


class BusMonitor:
    """A listen-only node: every frame, decoded with the DBC, to the recording and the summary.

    :param clock: the current sim time (the plant's), s; frames are filed under it, so the
        recording is the same on any interface.
    """

    def __init__(self, bus: can.BusABC, codec: Codec, clock: Callable[[], float],
                 recorder: ColumnRecorder, trace: can.Listener | None = None) -> None:
        self.bus = bus
        self.rx = Receiver(codec, codec.by_name)
        self.clock = clock
        self.recorder = recorder
        self.trace = trace
        self.frames: list[tuple[float, str, Mapping[str, float]]] = []

    def poll(self) -> int:
        n = 0
        while (msg := self.bus.recv(0.0)) is not None:
            n += 1
            if self.trace is not None:
                self.trace.on_message_received(msg)
            checked = self.rx.check(msg.arbitration_id, msg.data) if not msg.is_extended_id else None
            if checked is not None:
                t = self.clock()
                self.frames.append((t, checked[0], checked[1]))
                self.recorder.signals(t, checked[0], checked[1])
        return n


@dataclass
class LaunchRun:
    """One scenario in one mode: a self-contained run with its own buses and recorder.

    :param bus: ``can.Bus`` keyword arguments; default: a virtual channel of its own.
    :param suppress: plant frames not to send (e.g. the HIL truth frames), for tests.
    """

    scenario: Scenario
    mode: str
    vehicle: VehicleParams
    tcu_params: TcuParams
    recorder: ColumnRecorder = field(default_factory=lambda: ColumnRecorder(None))
    bus: dict[str, Any] | None = None
    trace_path: str | Path | None = None
    suppress: frozenset[str] = frozenset()
    duration_s: float | None = None
    summary: dict | None = None
    commands: list = field(default_factory=list)

    def run(self) -> dict:
        cfg = self.bus or {"interface": "virtual", "channel": f"hil-{uuid.uuid4().hex}", "preserve_timestamps": True}
        codec = Codec()
        buses: list[can.BusABC] = []

        def new_bus(**kw) -> can.BusABC:
            buses.append(open_bus(cfg, **kw))
            return buses[-1]

        trace = can.Logger(str(self.trace_path)) if self.trace_path else None
        try:
            nodes = build_nodes(("plant", "ecm", "clutch", "inverter"), self.vehicle, self.scenario,
                                lambda _n: new_bus(), codec)
            plant = nodes["plant"]
            if self.suppress:
                send = plant.send
                plant.send = lambda name, values: None if name in self.suppress else send(name, values)
            tcu = TcuNode(new_bus(can_filters=rx_filters(codec)), codec,
                          TcuController(self.tcu_params, self.mode, self.scenario.theta_0_C))
            monitor = BusMonitor(new_bus(), codec, lambda: plant.tick * plant.dt, self.recorder, trace)
            r_21 = self.vehicle.plant.driveline.r_2 / self.vehicle.plant.driveline.r_1
            rec = self.recorder

            def on_tick(k: int) -> None:
                c = tcu.last_command
                self.commands.append(c)
                t = k * plant.dt
                for name in ("omega_e_ref", "omega_c_ref", "theta_cm_hat", "T_e_ref", "T_fc_ref", "T_m_ref",
                             "accel_pedal_pct", "x_to_ref_mm"):
                    rec.scalar(f"/tcu/{name}", t, getattr(c, name))
                rec.scalar("/tcu/phase", t, int(c.phase))
                rec.scalar("/tcu/em_assist_active", t, float(c.em_assist_active))
                rec.scalar("/tcu/mpc/solve_time_us", t, c.mpc_solve_time_us)
                rec.scalar("/tcu/mpc/iterations", t, c.mpc_iterations)
                rec.scalar("/tcu/mpc/slack", t, c.mpc_slack)
                for q, pred in (("omega_e", c.omega_e_pred), ("omega_c", c.omega_c_pred)):
                    # the prediction made now for 10 steps (the clutch delay) and for the horizon's end
                    for j in (10, len(pred)):
                        if len(pred) >= j > 0:
                            rec.scalar(f"/tcu/mpc/{q}_pred_{j}", t + j * plant.dt, pred[j - 1])
                o, u = plant.model.outputs, plant.inputs()
                for name in ("omega_e", "omega_c", "omega_w", "T_fc", "theta_cm", "theta_b", "theta_fs", "P_sl",
                             "T_w", "v_kmh"):
                    rec.scalar(f"/plant/{name}", o.t, getattr(o, name))
                rec.scalar("/plant/T_e", o.t, u.T_e)
                rec.scalar("/plant/T_m", o.t, u.T_m)
                rec.scalar("/plant/T_m_engine_shaft", o.t, u.T_m * r_21)
                rec.scalar("/plant/x_to_mm", o.t, u.x_to_mm)
                rec.scalar("/plant/locked", o.t, float(o.locked))
                if k % 100 == 99:
                    rec.flush()

            duration = self.scenario.duration_s if self.duration_s is None else self.duration_s
            run_lockstep(nodes, duration, extra=[tcu, monitor], on_tick=on_tick)
            monitor.poll()
            rec.flush()
            self.summary = summarize(monitor.frames, self.scenario.name, self.mode)
            self.frames = monitor.frames
            self.tcu = tcu
            self.nodes = nodes
            return self.summary
        finally:
            if trace is not None:
                trace.stop()
            for b in buses:
                b.shutdown()


def _run_paths(path: str | None, scenario: str, mode: str, several: bool) -> str | None:
    if path is None or not several:
        return path
    p = Path(path)
    return str(p.with_name(f"{p.stem}-{scenario}-{mode}{''.join(p.suffixes)}"))


def format_table(runs: list[dict], comparisons: list[dict]) -> str:
    head = (f"{'scenario':9s} {'mode':4s} {'theta0':>7s} {'peak':>7s} {'rise':>6s} {'EM on':>6s} "
            f"{'lock-up':>7s} {'E_slip':>7s} {'we_min':>7s} {'viol':>4s}")
    lines = [head, f"{'':9s} {'':4s} {'degC':>7s} {'degC':>7s} {'K':>6s} {'s':>6s} {'s':>7s} {'kJ':>7s} "
                   f"{'rad/s':>7s} {'':>4s}"]
    fmt = lambda x, spec: "-" if x is None else format(x, spec)
    for r in runs:
        lines.append(f"{r['scenario']:9s} {r['mode']:4s} {r['theta_cm_initial_C']:7.1f} {r['theta_cm_peak_C']:7.1f} "
                     f"{r['theta_cm_rise_C']:6.1f} {fmt(r['em_on_time_s'], '6.2f'):>6s} "
                     f"{fmt(r['lockup_time_s'], '7.2f'):>7s} {r['slip_energy_kJ']:7.1f} "
                     f"{r['omega_e_min_rad_s']:7.1f} {r['constraint_violations']:4d}")
    for c in comparisons:
        lines.append(f"{c['scenario']}: HEV heats {fmt(c['rise_reduction_pct'], '.1f')} % less than ICE, peak "
                     f"{c['peak_reduction_C']:.1f} K lower   [P19]: {PAPER.get(c['scenario'], '-')}")
    return "\n".join(lines)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="hil-launch", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="example: hil-launch --scenario paper-2 --json out.json --save out.rrd && rerun out.rrd")
    p.add_argument("--scenario", default="all", metavar="NAME|all",
                   help="scenario from the scenario file, or 'all' for the paper's (paper-1, paper-2); default all")
    p.add_argument("--modes", default="ice,hev", help="comma-separated: ice (s = 0, no EM), hev (s = 1); default both")
    p.add_argument("--save", default="launch.rrd", metavar="FILE.rrd", help="Rerun recording to write (default launch.rrd)")
    view = p.add_mutually_exclusive_group()
    view.add_argument("--connect", metavar="URL", nargs="?", const="rerun+http://127.0.0.1:9876/proxy",
                      help="also stream live to a running Rerun viewer (default URL rerun+http://127.0.0.1:9876/proxy)")
    view.add_argument("--spawn", action="store_true", help="also start a Rerun viewer and stream to it")
    p.add_argument("--json", metavar="FILE", help="write the summary as JSON")
    p.add_argument("--log", metavar="FILE", help="CAN trace of every frame by python-can's loggers, format from the "
                   "extension (.blf, .asc, .log, .mf4, .csv, .trc); with several runs, one file per run named "
                   "FILE-<scenario>-<mode>.<ext>")
    p.add_argument("--duration", type=float, metavar="SECONDS", help="simulated seconds per run (default: the scenario's)")
    p.add_argument("--params", default=str(DEFAULT_VEHICLE), metavar="FILE", help="vehicle parameter file of the emulators")
    p.add_argument("--tcu-params", default=str(DEFAULT_TCU_PARAMS), metavar="FILE", help="TCU parameter file")
    p.add_argument("--scenarios", default=str(DEFAULT_SCENARIOS), metavar="FILE", help="scenario file")
    add_bus_arguments(p, default_interface="virtual", default_channel="(a new one per run)")
    return p


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    if not modes or any(m not in MODES for m in modes):
        parser.error(f"--modes: expected a comma-separated list of {', '.join(MODES)}, got {args.modes!r}")
    if args.duration is not None and not args.duration > 0:
        parser.error("--duration: expected a positive number of seconds")
    try:
        vehicle = load_vehicle(args.params)
        tcu_params = load_tcu_params(args.tcu_params)
        scenarios = load_scenarios(args.scenarios)
        names = list(PAPER_SCENARIOS) if args.scenario == "all" else [args.scenario]
        for n in names:
            if n not in scenarios:
                raise ConfigError(f"{args.scenarios}: unknown scenario {n!r} (expected one of "
                                  f"{', '.join(scenarios)} or all)")
        bus = None
        if "interface" in args:  # another bus than the embedded virtual one
            bus = bus_config(args)
        if args.log:
            check_log_path(args.log)
        for out in (args.save, args.json):
            if out and not Path(out).parent.exists():
                raise ConfigError(f"{out}: directory {Path(out).parent} does not exist")
    except (ConfigError, BusOpenError) as exc:
        print(f"hil-launch: error: {exc}", file=sys.stderr)
        return 2

    plan = [(s, m) for s in names for m in modes]
    rec = rr.RecordingStream(APP_ID, recording_id=f"hil-launch-{uuid.uuid4().hex[:8]}")
    sinks: list = [rr.FileSink(args.save)]
    if args.spawn:
        rr.spawn(connect=False)
        sinks.append(rr.GrpcSink())
    elif args.connect:
        sinks.append(rr.GrpcSink(args.connect))
    rec.set_sinks(*sinks, default_blueprint=launch_blueprint(plan))

    runs: list[dict] = []
    status = 0
    try:
        for i, (s, m) in enumerate(plan, 1):
            prefix = f"/{s}/{m}"
            for path, style in series_styles(prefix, m):
                rec.log(path, style, static=True)
            print(f"[{i}/{len(plan)}] {s} {m}: running ...", end="", file=sys.stderr, flush=True)
            t0 = time.monotonic()
            run = LaunchRun(scenarios[s], m, vehicle, tcu_params, ColumnRecorder(rec, prefix), bus=bus,
                            trace_path=_run_paths(args.log, s, m, len(plan) > 1), duration_s=args.duration)
            summary = run.run()
            runs.append(summary)
            print(f" done in {time.monotonic() - t0:.1f} s: rise {summary['theta_cm_rise_C']:.1f} K, "
                  f"lock-up {summary['lockup_time_s']} s", file=sys.stderr)
    except KeyboardInterrupt:
        print(" interrupted", file=sys.stderr)
        status = 130
    except BusOpenError as exc:
        print(f"\nhil-launch: error: {exc}", file=sys.stderr)
        status = 2
    finally:
        rec.flush()
        rec.disconnect()
    comparisons = compare(runs)
    if runs:
        print(format_table(runs, comparisons))
    if args.json:
        Path(args.json).write_text(json.dumps({"runs": runs, "comparisons": comparisons}, indent=2) + "\n")
    print(f"recording: {args.save} (open it with: rerun {args.save})", file=sys.stderr)
    return status


if __name__ == "__main__":
    sys.exit(main())
