"""``tcu``: the transmission control unit, the paper's MPC launch controller, on a CAN bus.

It reads engine, clutch and wheel speeds and the road load from the bus (never the
bench's ``HIL_*`` frames), runs the 10 ms control task on each ``VEH_Speeds`` frame and
sends engine-torque/pedal, throwout-bearing and EM-torque requests. It runs until
interrupted (Ctrl-C, SIGTERM) and leaves a safe command (EM torque 0) on the bus.
"""
from __future__ import annotations

import argparse
import signal
import sys
import time

from dbc.bus import BusOpenError, add_bus_arguments, bus_config, open_bus
from dbc.codec import Codec
from dbc.config import ConfigError
from dbc.realtime import RealtimeGc, RtStats
from dbc.recording import DEFAULT_RECORDING_ID, ColumnRecorder, add_recording_arguments, open_recording

from .bus_io import TcuNode, bus_filter_kwargs
from .control.controller import TcuController
from .params import DEFAULT_TCU_PARAMS, load_tcu_params
from .recording import record_command


def _parser() -> argparse.ArgumentParser:
    lines = __doc__.splitlines()
    p = argparse.ArgumentParser(prog="tcu", description="\n".join(lines),
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="example: python -m ecu_emulators --lockstep & tcu --channel vcan0 --mode hev")
    p.add_argument("--mode", choices=("hev", "ice"), default="hev",
                   help="hev: the EM assists when the clutch estimate reaches 200 degC (s = 1, default); "
                        "ice: the EM is never used (s = 0)")
    p.add_argument("--params", default=str(DEFAULT_TCU_PARAMS), metavar="FILE",
                   help="TCU parameter file (TOML, every value with unit and source); default: the shipped one")
    p.add_argument("--theta-0", type=float, default=None, metavar="DEGC",
                   help="initial clutch-temperature estimate of the thermal observer, degC (a real TCU carries "
                        "it over from the previous engagement); default: the parameter file's ambient")
    p.add_argument("--max-steps", type=int, default=None, help=argparse.SUPPRESS)
    add_recording_arguments(p)
    add_bus_arguments(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        params = load_tcu_params(args.params)
        cfg = bus_config(args)
    except (ConfigError, BusOpenError) as exc:
        print(f"tcu: error: {exc}", file=sys.stderr)
        return 2
    theta_0 = params.observer.theta_h if args.theta_0 is None else args.theta_0
    codec = Codec()
    try:
        bus = open_bus(cfg, **bus_filter_kwargs(cfg["interface"], codec))
    except BusOpenError as exc:
        print(f"tcu: error: {exc}", file=sys.stderr)
        return 2
    node = TcuNode(bus, codec, TcuController(params, args.mode, theta_0))
    stop = False

    def _stop(signum, frame):
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    rec = open_recording(args, args.recording_id or DEFAULT_RECORDING_ID)
    recorder = ColumnRecorder(rec, background=True) if rec is not None else None
    stats = RtStats("tcu", node.period_s)
    print(f"tcu: {args.mode} mode on {cfg['interface']} {cfg.get('channel')}, theta_0 = {theta_0:g} degC",
          file=sys.stderr)
    gc_rt = RealtimeGc().__enter__()
    try:
        while not stop and (args.max_steps is None or node.steps < args.max_steps):
            msg = bus.recv(timeout=0.1)
            if msg is None:
                continue
            t_rx, steps = time.monotonic(), node.steps
            wall_rx = time.time()
            node.on_frame(msg)
            if node.steps == steps:
                continue
            # a control step ran: from the speed frame's arrival to the command frames sent
            t_done = time.monotonic()
            stats.start(t_rx)
            stats.end(t_done)
            queued = wall_rx - msg.timestamp if abs(wall_rx - msg.timestamp) < 1.0 else 0.0
            stats.add_latency(max(0.0, queued) + (t_done - t_rx))
            if recorder is not None:
                t = (node.steps - 1) * node.period_s
                record_command(recorder, t, node.last_command, node.period_s)
                recorder.scalar("/rt/tcu/latency_us", t, stats.latency[-1] * 1e6)
                if stats.jitter:
                    recorder.scalar("/rt/tcu/period_jitter_us", t, stats.jitter[-1] * 1e6)
                if node.steps % 100 == 0:
                    recorder.flush()
            gc_rt.after_task()
    finally:
        gc_rt.__exit__()
        node.leave_safe()
        c = node.rx.counts
        print(f"tcu: {node.steps} control steps; rx ok {c.ok}, lost {c.lost}, dropped: crc {c.crc}, "
              f"counter {c.counter}, dlc {c.dlc}, range {c.range}, unknown id {c.unknown_id}", file=sys.stderr)
        print(stats.report_line(), file=sys.stderr)
        if recorder is not None:
            recorder.close()
            rec.flush()
            rec.disconnect()
        bus.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
