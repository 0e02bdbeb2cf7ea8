"""``tcu``: the transmission control unit, the paper's MPC launch controller, on a CAN bus.

It reads engine, clutch and wheel speeds and the road load from the bus (never the bench's ``HIL_*``
truth frames; a lockstep master's ``HIL_Sync`` only to know it is waited for), runs the 10 ms control
task on each ``VEH_Speeds`` frame and sends engine-torque/pedal, throwout-bearing and EM-torque
requests. An input lost or failing its E2E checks puts it in SafeState (EM off, engine idle, clutch
held or opened); if the plant falls silent for more than 3 periods, a watchdog runs the task every
period anyway. Behind a lockstep time master (an authentic ``HIL_Sync`` heard, or ``--lockstep``) its
inputs age in the master's ticks and no watchdog step runs: a master slower than real time changes
nothing, one silent is said every 2 s. It runs until interrupted (Ctrl-C, SIGTERM) and leaves a safe
command (EM torque 0) on the bus. What it detects goes into its fault memory (DTCs, kept with --state),
which a diagnostic tester reads over UDS on ISO-TP on the same bus (TCU_DiagRequest 0x7E1 /
TCU_DiagResponse 0x7E9, DIAG_Functional 0x7DF; docs/diagnostics.md).
"""
from __future__ import annotations

import sys

if __name__ == "__main__":  # ``python -m tcu``: a SocketCAN device that is not there said before the imports below
    from dbc.busprobe import said_missing_socketcan  # (python-can's and this package's: seconds on a small machine)

    if said_missing_socketcan("tcu"):
        sys.exit(2)  # dbc.cli.EXIT_USAGE

import argparse
import re
import signal
import time
from typing import Callable

import can

from dbc.blueprint import launch_blueprint, log_series_styles
from dbc.bus import BusOpenError, add_bus_arguments, bus_config, open_bus
from dbc.cli import EXIT_OK, EXIT_USAGE, add_version, bounded, plain
from dbc.codec import Codec
from dbc.config import ConfigError
from dbc.node import drain, receive
from dbc.realtime import RealtimeGc, RtStats
from dbc.recording import (DEFAULT_RECORDING_ID, ColumnRecorder, RecordingError, add_recording_arguments,
                            close_recording, open_recording, record_rx_counts, run_prefix, viewer_address)
from dbc.secoc import add_secoc_arguments, banner as secoc_banner, keys_from_args

from .budget import check_step_budget
from .bus_io import TRIGGER, TcuNode, bus_filter_kwargs
from .control.controller import CONTROLLERS, make_controller
from .diag.dtc import FaultMemory, load_dtc_table
from .interface import LaunchPhase
from .params import DEFAULT_TCU_PARAMS, load_tcu_params
from .recording import record_command
from .state import SavedEstimate, cooled, load_state, save_state

#: the watchdog runs a step when no step ran for this many periods of wall time
WATCHDOG_PERIODS = 3
#: while no trigger frame comes, what the TCU waits for is said this often, s
WAIT_REPORT_S = 2.0
#: longest single wait in ``recv``, s (how soon a stop request is seen)
_POLL_S = 0.1
#: longest single wait in ``recv`` while an ISO-TP transfer is under way, s (its STmin resolution)
_DIAG_POLL_S = 0.001
#: steps between two flushes of the recording (0.2 s) and two saves of the --state file (1 s)
FLUSH_STEPS, STATE_STEPS = 20, 100


def serve(node: TcuNode, bus: can.BusABC, should_stop: Callable[[], bool],
          on_step: Callable[[can.Message | None, float], None] | None = None,
          clock: Callable[[], float] = time.monotonic, max_steps: int | None = None,
          on_wait: Callable[[str], None] | None = None, use_watchdog: bool = True) -> int:
    """The TCU's real-time loop: every received frame to ``node`` (which steps on its
    triggers), plus a watchdog; returns the number of watchdog steps.

    Watchdog: when no step ran for more than :data:`WATCHDOG_PERIODS` periods of wall time
    (``clock``), the task runs anyway (the plant died or its trigger frames are lost: the step
    sees the inputs time out and goes to SafeState), and again every period while the trigger
    stays silent; a step on a frame re-arms it. The TCU clock stays ``steps × period``.

    The watchdog keeps that clock from falling behind *real time*, so it fires only when the
    clock is also more than :data:`WATCHDOG_PERIODS` periods behind the wall time elapsed since
    the first step. In real time the plant's ticks follow the wall clock and this is the same
    condition. In lockstep the plant is the time master and runs faster than real time: the TCU
    clock is ahead of the wall clock, and a pause of the master (a slow node, a restart, a
    garbage collection) is not a missed deadline; a step there would break the determinism of
    lockstep (an extra TCU step shifts the set points); a lockstep master that really died is
    seen once the wall clock has caught up with the TCU clock. At a due deadline the frames
    already queued are handled first: a gap in this loop's own scheduling is not the plant's
    silence. Before the first step the TCU waits for the bus (the watchdog is not armed:
    nothing was lost yet); frames that queued before it was ready are dropped.

    :param on_step: called after every step with the frame that triggered it (``None``
        for a watchdog step) and the clock at which the step started.
    :param on_wait: called every :data:`WAIT_REPORT_S` while no trigger frame comes (before the first
        step, or the plant silent since), with what the TCU waits for and what it did hear.
    :param use_watchdog: False (``tcu --lockstep``): no watchdog step ever; a lockstep master waits for
        this TCU, so a master slower than real time, paused or gone is waited for and said by ``on_wait``.
        The same from the first authentic lockstep tick the node takes (:attr:`TcuNode.lockstep`).
    """
    period = node.period_s
    t0: float | None = None  # wall time of the first step: the TCU clock's origin
    deadline = 0.0  # the watchdog's next step, once armed
    watchdog = 0
    waiting_since = last_report = clock()  # no trigger frame since, and when that was last said
    # what queued while the TCU was setting up is stale (a step on it would run late: SafeState at
    # power-up); it starts from the frames that come once it is ready (a lockstep master resends its tick)
    for _ in drain(bus, node.rx.counts):  # through the node's safe path: a malformed datagram is counted, not raised
        pass

    trigger = node.codec.by_name[TRIGGER]
    trigger_id = trigger.frame_id

    def handle(msg: can.Message) -> bool:
        """One received frame to the node; True if it ran a step (which re-arms the watchdog)."""
        nonlocal t0, deadline, waiting_since, last_report
        t_rx, steps = clock(), node.steps
        node.on_frame(msg)
        if node.steps == steps:
            return False
        if on_step is not None:
            on_step(msg, t_rx)
        if msg.arbitration_id == trigger_id:
            waiting_since = last_report = t_rx
        if t0 is None:
            t0 = t_rx - steps * period
        # more than WATCHDOG_PERIODS after this step, and the clock as far behind the wall
        deadline = max(t_rx, t0 + (node.steps - 1) * period) + WATCHDOG_PERIODS * period
        return True

    while not should_stop() and (max_steps is None or node.steps < max_steps):
        now = clock()
        if on_wait is not None and now - last_report >= WAIT_REPORT_S:
            heard = [n for n, c in node.rx.per_message.items() if c.ok]
            master = (f"the lockstep time master {trigger.sender} has sent no tick for {now - waiting_since:.0f} s "
                      f"(it waits for this TCU; nothing is lost, nothing ages)" if node.lockstep and t0 is not None
                      else None)
            on_wait(master or
                    f"waiting for {TRIGGER} from {trigger.sender} (its speed frame triggers each control step): "
                    f"{'none yet' if t0 is None else f'none for {now - waiting_since:.0f} s'}; heard "
                    + (", ".join(heard) if heard else "no frame of the matrix") + " so far")
            last_report = now
        watching = use_watchdog and not node.lockstep
        if watching and t0 is not None and now >= deadline:
            # the plant's silence is judged by what has arrived, not by this loop's own delays:
            # frames that queued up while the TCU itself was not scheduled are handled first
            if any(handle(m) for m in drain(bus, node.rx.counts)):
                continue
            node.control_step()
            watchdog += 1
            if on_step is not None:
                on_step(None, now)
            # every period while silent (never a burst: from now, not from the missed deadline)
            deadline = max(now + period, t0 + (node.steps + WATCHDOG_PERIODS - 1) * period)
            continue
        wait = _POLL_S if t0 is None or not watching else min(_POLL_S, deadline - now)
        if node.diag.busy:  # an ISO-TP transfer under way (STmin, a timer): its stack runs every turn
            node.diag.process()
            wait = min(wait, _DIAG_POLL_S)
        msg = receive(bus, wait, node.rx.counts)
        if msg is not None:
            handle(msg)
    return watchdog


def _run_name(text: str) -> str:
    """A scenario's name as a recording path takes it: letters, digits, ``-``, ``_``, ``.``."""
    if not re.fullmatch(r"[A-Za-z0-9_.-]+", text):
        raise argparse.ArgumentTypeError(f"expected a scenario name of letters, digits, '-', '_', '.', got {text!r}")
    return text


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="tcu", description=plain(__doc__), formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="example (paper-2, the clutch at 210 degC):\n"
               "  python -m ecu_emulators --scenario paper-2 --lockstep &\n"
               "  tcu --channel vcan0 --mode hev --theta-0 210\n"
               "or let the TCU carry its estimate from one run to the next: tcu ... --state tcu-state.json\n\n"
               "initial clutch estimate: --theta-0 if given, else the --state file's (cooled over the time the TCU "
               "was off), else the parameter file's ambient; the TCU says at start-up which it took.\n"
               "exit status: 0 (never: it runs until stopped), 2 usage error, 130/143 stopped by SIGINT/SIGTERM "
               "after leaving a safe command on the bus")
    add_version(p)
    p.add_argument("--mode", choices=("hev", "ice"), default="hev",
                   help="hev: the EM assists when the clutch estimate reaches 200 degC (s = 1, default); "
                        "ice: the EM is never used (s = 0)")
    p.add_argument("--controller", choices=CONTROLLERS, default="mpc",
                   help="Slipping-phase control law: mpc, the paper's MPC (default); pi, the conventional "
                        "PI launch control (engine-speed and slip-speed loops with feed-forward), same limits, "
                        "state machine and SafeState")
    p.add_argument("--scenario", type=_run_name, default="paper-2", metavar="NAME",
                   help="the scenario the emulators run (python -m ecu_emulators --scenario), to name this run's "
                        "recording by: its paths /<scenario>/<mode>/ and blueprint tab, as the emulators' (the TCU "
                        "reads nothing of it: it knows only the bus); default paper-2")
    p.add_argument("--params", default=str(DEFAULT_TCU_PARAMS), metavar="FILE",
                   help="TCU parameter file (TOML, every value with unit and source); default: the shipped one")
    p.add_argument("--theta-0", type=bounded(-40.0, 400.0, "degC"), default=None, metavar="DEGC",
                   help="initial clutch-temperature estimate of the thermal observer, degC, in the range of "
                        "TCU_Status.ClutchTempEstimate (-40..400); overrides --state")
    p.add_argument("--state", metavar="FILE",
                   help="carry the clutch estimate, what the TCU learnt and its fault memory (DTCs) across runs as "
                        "a real TCU does across key cycles: read at start (the estimate cooled for the time since "
                        "it was saved, clutch open, by the observer's own eq. (5); each run is an operation cycle "
                        "of the DTCs), written every second and at the end")
    p.add_argument("--lockstep", action="store_true",
                   help="the bus's time master waits for this TCU (python -m ecu_emulators --lockstep, the "
                        "emulators' default): its inputs age in the plant's ticks, not in wall time, and no "
                        "watchdog step runs, so a master slower than real time or paused changes nothing (a "
                        "silent one is said every 2 s). Not needed: the TCU switches to it at the first "
                        "authentic HIL_Sync it hears (and says so); until then, and against real ECUs, it judges "
                        "its inputs on the monotonic clock")
    p.add_argument("--max-steps", type=int, default=None, help=argparse.SUPPRESS)
    add_secoc_arguments(p)
    add_recording_arguments(p)
    add_bus_arguments(p)
    return p


def initial_estimate(args, params, saved: SavedEstimate | None) -> tuple[float | tuple[float, float, float], str]:
    """The observer's initial estimate and where it came from: ``--theta-0``, the ``--state`` file's
    (``saved``, cooled for the time the TCU was off) or the parameter file's ambient."""
    if args.theta_0 is not None:
        return args.theta_0, f"{args.theta_0:g} degC from --theta-0"
    if saved is not None:
        now = time.time()
        theta = cooled(saved, now, params.observer)
        return theta, (f"{theta[1]:.1f} degC from {args.state} (saved {now - saved.saved_at:.0f} s ago at "
                       f"{saved.theta[1]:.1f} degC, cooled by the observer's eq. (5) with the clutch open)")
    theta_h = params.observer.theta_h
    first = f"{args.state} does not exist yet, so " if args.state else ""
    return theta_h, f"{theta_h:g} degC, {first}the ambient theta_h of {params.path} (no --theta-0, no saved state)"


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        codec = Codec()
        params = load_tcu_params(args.params, codec)
        cfg = bus_config(args)
        saved = load_state(args.state) if args.state else None
        theta_0, origin = initial_estimate(args, params, saved)
        learnt = saved.learnt if saved is not None else None
        dtcs = FaultMemory(load_dtc_table(), saved.dtcs if saved is not None else None)
        if args.connect:
            viewer_address(args.connect)
        keys = keys_from_args(args)
        if keys is not None:
            cfg.setdefault("fd", True)  # the secured frames are CAN FD
            keys.require(codec, [s.name for s in codec.sent_by("TCU") + codec.received_by("TCU")])
    except (ConfigError, BusOpenError, RecordingError) as exc:
        print(f"tcu: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    try:
        bus = open_bus(cfg, **bus_filter_kwargs(cfg["interface"], codec))
    except BusOpenError as exc:
        print(f"tcu: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    try:
        controller = make_controller(args.controller, params, args.mode, theta_0, learnt)
        # input ages on the monotonic clock, or in ticks behind a lockstep master
        node = TcuNode(bus, codec, controller, clock=time.monotonic, keys=keys, lockstep=args.lockstep, dtcs=dtcs)
        check_step_budget(params, args.controller, args.mode, node.period_s)
    except ConfigError as exc:
        bus.shutdown()
        print(f"tcu: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    stopped: list[int] = []

    def _stop(signum, frame):
        stopped.append(signum)

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    rec = open_recording(args, args.recording_id or DEFAULT_RECORDING_ID, launch_blueprint([(args.scenario, args.mode)]),
                         prog="tcu")
    log_series_styles(rec, run_prefix(args.scenario, args.mode), args.mode)
    recorder = ColumnRecorder(rec, run_prefix(args.scenario, args.mode), background=True) if rec is not None else None
    stats = RtStats("tcu", node.period_s)
    print(f"tcu: {args.controller} controller, {args.mode} mode on {cfg['interface']} {cfg.get('channel')}; "
          f"initial clutch estimate {origin}",
          file=sys.stderr)
    print(f"tcu: {secoc_banner(keys)}", file=sys.stderr)
    announced = time.monotonic()
    node.announce()
    gc_rt = RealtimeGc().__enter__()

    last_phase = [LaunchPhase.Standby]

    def keep_state() -> None:
        if args.state:
            save_state(args.state, controller.observer.state, time.time(), controller.learnt, node.dtcs.as_dict())

    said_lockstep = [args.lockstep]

    def _on_step(msg: can.Message | None, t_start: float) -> None:
        # a control step ran: from the speed frame's arrival (or the watchdog) to the command frames sent
        t_done = time.monotonic()
        meas, cmd = node.last_measurement, node.last_command
        assert meas is not None and cmd is not None  # the step that calls back has set both
        if node.lockstep and not said_lockstep[0]:
            said_lockstep[0] = True
            print(f"tcu: lockstep: an authentic HIL_Sync after {node.lockstep_since} steps; the inputs age in the "
                  f"master's ticks, no watchdog step", file=sys.stderr)
        phase = cmd.phase
        if phase is LaunchPhase.SafeState and last_phase[0] is not LaunchPhase.SafeState:
            why = ", ".join([f"lost {n}" for n in meas.lost_inputs]
                            + [f"masquerade of {n}" if n in node.masquerade_t else f"E2E-bad {n}" for n in meas.bad_inputs]
                            + [f"awaited {n}" for n in meas.awaiting_inputs]
                            + [f"implausible: {n}" for n in cmd.plausibility_faults]) or "invalid measurement"
            print(f"tcu: SafeState at t={meas.t:.2f} s ({'watchdog' if msg is None else 'frame'} step): {why}",
                  file=sys.stderr)
        last_phase[0] = phase
        stats.start(t_start)
        stats.end(t_done, cpu_s=node.step_cpu_s)
        if msg is not None:
            wall_rx = time.time() - (t_done - t_start)
            queued = wall_rx - msg.timestamp if abs(wall_rx - msg.timestamp) < 1.0 else 0.0
            stats.add_latency(max(0.0, queued) + (t_done - t_start))
        if recorder is not None:
            t = (node.steps - 1) * node.period_s
            record_command(recorder, t, cmd, node.period_s)
            if stats.latency and msg is not None:
                recorder.scalar("/rt/tcu/latency_us", t, stats.latency[-1] * 1e6)
            if stats.jitter:
                recorder.scalar("/rt/tcu/period_jitter_us", t, stats.jitter[-1] * 1e6)
            recorder.scalar("/rt/tcu/watchdog_step", t, float(msg is None))
            for name in node.required:  # why SafeState: 0 ok, 1 awaited, 2 lost, 3 E2E bad
                code = (3 if name in meas.bad_inputs else 2 if name in meas.lost_inputs
                        else 1 if name in meas.awaiting_inputs else 0)
                recorder.scalar(f"/tcu/inputs/{name}", t, float(code))
            if node.steps % 10 == 0:
                record_rx_counts(recorder, t, "tcu", node.rx.counts, node.security_events())
            if node.steps % FLUSH_STEPS == 0:
                recorder.flush()
        if node.steps % STATE_STEPS == 0:
            keep_state()
        gc_rt.after_task()

    watchdog_steps = 0
    try:
        watchdog_steps = serve(node, bus, lambda: bool(stopped), _on_step, max_steps=args.max_steps,
                               on_wait=lambda text: print(f"tcu: {text}, on {cfg['interface']} channel "
                                                          f"{cfg.get('channel')}", file=sys.stderr),
                               use_watchdog=not args.lockstep)
    finally:
        gc_rt.__exit__()
        node.leave_safe()
        keep_state()
        print(f"tcu: {node.steps} control steps ({node.fallback_steps} on DRV_Request, {watchdog_steps} by the "
              f"watchdog); {node.rx.counts.line()}", file=sys.stderr)
        print(stats.report_line(), file=sys.stderr)
        d = node.diag
        if d.frames_in:
            errors = ", ".join(f"{k} {n}" for k, n in sorted(d.errors.items())) or "none"
            print(f"tcu: diagnostics: {d.frames_in} frames in, {d.frames_out} out, {node.uds.requests} UDS requests; "
                  f"ISO-TP errors: {errors}; longest turn {d.cpu_max_s * 1e6:.0f} us CPU", file=sys.stderr)
        if keys is not None:
            print("tcu: SecOC: " + (f"the freshness of every input known {1000 * (node.synced_at - announced):.0f} ms "
                                    f"after start-up" if node.synced_at is not None else
                                    "the freshness of some input never known"), file=sys.stderr)
        if recorder is not None:
            recorder.close()
        close_recording(rec)
        bus.shutdown()
    return 128 + stopped[0] if stopped else EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
