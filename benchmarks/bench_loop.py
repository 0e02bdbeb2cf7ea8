"""bench_loop: the in-process lockstep loop of ``hil-launch`` against real time, and its cost per tick by node.

One ``paper-2`` HEV launch of ``duration_s`` simulated seconds (default 5 s, 500 ticks of 10 ms) is
:class:`hil_bench.launch.LaunchRun`: the emulators of the registry (plant, engine ECU, clutch actuator,
inverter, BMS) and the TCU in lockstep (each node its own bus object, every frame DBC-encoded with E2E
counter and CRC and checked and decoded by every receiver), plus the bus monitor that decodes every
frame into the recording. Everything below is measured on each ``--interface`` in turn and reported
under ``by_interface.<name>``: python-can's ``virtual`` (``hil-launch``'s default) and this
project's ``inproc`` (:mod:`dbc.inproc`: one copy a frame instead of one per receiver).

1. **Real-time factor** (simulated seconds per wall second), ``--runs`` runs of each, alternated, with
   SecOC on (the demo keys, as ``hil-launch`` runs by default: the figures under ``logging_on``/``logging_off``)
   and, in the same run, off (``secoc_off.logging_on``/``secoc_off.logging_off``; ``secoc_cost_pct``: how much
   lower the real-time factor is with SecOC, median over the runs):

   * logging **on**: the recording goes through a real ``rerun.RecordingStream`` to a temporary
     ``.rrd`` file (``dbc.recording.open_recording`` with ``--save``, the blueprint and the series
     styles ``hil-launch`` logs, the run's :class:`ColumnRecorder` under ``/<scenario>/<mode>``);
   * logging **off**: ``ColumnRecorder(None)`` (the samples are buffered, never sent).

   ``rtf`` is ``duration_s`` over the wall time of ``LaunchRun.run()`` (bus set-up, the five nodes'
   construction including the TCU's OSQP set-up, the loop, the summary); ``rtf_loop`` over the loop
   alone (``run_lockstep``); ``rtf_with_rrd_flush`` adds the wait until the Rerun sink has written
   everything (``RecordingStream.flush``). Median over the runs; a warm-up run of each comes first.
   Every tick is also time-stamped (one wrapper on ``Lockstep.tick``): ``tick_us`` (median, p99,
   max of the tick-to-tick wall time, all runs pooled) and ``rtf_from_median_tick`` (10 ms over the
   median tick) are blind to this VM's stalls (its vCPU is descheduled for 40-140 ms now and then,
   a few % of the wall time) and to the recording's flush every 100 ticks; ``ticks_over_20ms``
   counts the stalled ticks.
2. **Cost per tick by node** (instrumented runs of each, ``SPLIT_RUNS`` = 3, or ``--runs`` if
   fewer; the one with the median total is reported, so one preempted run does not skew the
   split): the benchmark wraps the nodes' methods (class attributes, restored afterwards; no
   project code changes) with ``time.perf_counter`` timers that account *exclusive* time (a wrapped
   call inside another is subtracted from its parent), so the parts add up to the loop's wall time:

   * ``plant``: ``tx`` (``publish_harness``/``publish_sync``/``publish_car``: encode, E2E, send),
     ``model`` (``integrate``: one step of the vehicle model), ``rx`` (``poll``/``on_frame``);
   * ``ecm``, ``clutch``, ``inverter``: ``rx`` (``poll``: receive, E2E check, decode, dispatch),
     ``model`` (``step``), ``tx`` (``publish``);
   * ``tcu``: ``rx`` (``poll``), ``io`` (``control_step`` itself: input validity, measurement),
     ``control`` (``TcuController.step``: observer, MPC, inversions), ``tx`` (``send_command``);
   * ``monitor``: ``rx`` (``BusMonitor.poll``: receive, check, decode every frame), ``record_bus``
     (``ColumnRecorder.signals``), ``record_tcu``/``record_plant`` (``record_command``,
     ``record_plant`` of the tick callback), ``flush`` (``ColumnRecorder.flush``: ``send_columns``);
   * ``scheduler``: ``lockstep`` (``Lockstep.tick``'s own time: phases, acknowledgement checks,
     polling loop) and ``loop`` (``run_lockstep``'s own time: the loop, the tick callback's rest).

   In µs per tick: ``mean`` is the part's whole time in the loop over the ticks (the parts add up
   to the loop's wall time); ``mean_calm`` and ``share_pct`` the same over the ticks without a
   stall (a tick longer than the median + ``STALL_S`` = 20 ms; also additive); median, p99 and max
   are over the complete ticks (a tick and its callback).

   As many more instrumented runs split the same time by **layer** instead: ``dbc.encode``
   (``Codec.encode``: cantools + E2E CRC), ``dbc.check`` (``Receiver.check``: CRC, counter, cantools
   decode, range), ``dbc.secoc`` (``SecOC.protect``/``verify``: freshness and the CMAC, in ``dbc.check`` and
   the transmit path otherwise), ``bus.send`` (``VirtualBus.send``: a ``deepcopy`` of the message per receiving
   bus, queue put; on inproc ``InProcessBus.send``/``send_frame``: one copy, its route's queues), ``bus.recv``
   (the bus's ``recv``), ``tcu.control``, ``models`` (the
   emulator models' steps), ``record.buffer`` (the ``ColumnRecorder`` calls), ``record.flush`` and
   ``other`` (the glue: node dispatch, message construction, scheduler). The timers cost about
   0.5 µs per wrapped call; ``instrumentation_overhead_us_per_tick`` is the instrumented median
   tick minus the uninstrumented one.

Run: ``python benchmarks/bench_loop.py [--runs N] [--duration S] [--no-split] [--table]``; prints one
JSON object on stdout (the table, with ``--table``, on stderr). Its figures are the machine's, at its
load: ``bench_compare.py`` runs it for a git revision and the working tree in one run and gives the ratios.
"""
from __future__ import annotations

import argparse
import contextlib
import gc
import os
import statistics
import sys
import tempfile
import time
import uuid
from collections import defaultdict
from pathlib import Path
from typing import Callable, Iterator

import can.interfaces.virtual as can_virtual
import numpy as np

from _common import emit, format_table, machine, version

import hil_bench.launch as hil_launch
from dbc.codec import Codec, Receiver, Transmitter
from dbc.node import BusNode
from dbc.inproc import InProcessBus
from dbc.recording import ColumnRecorder, open_recording
from dbc.secoc import KeyRing, SecOC
from dbc.blueprint import launch_blueprint, series_styles
from ecu_emulators.emulator import EmulatorNode
from hil_bench.diag import LockstepTester
from hil_bench.launch import LaunchRun
from ecu_emulators.lockstep import Lockstep
from dbc.monitor import BusMonitor
from ecu_emulators.params import load_vehicle
from ecu_emulators.plant.adapter import PlantNode
from ecu_emulators.registry import NODES
from ecu_emulators.scenario import get_scenario
from tcu.bus_io import TcuNode
from tcu.control import TcuController
from tcu.params import load_tcu_params

#: the python-can interfaces the loop can run on, and their bus classes (the ``bus.send`` layer)
INTERFACES = {"virtual": can_virtual.VirtualBus, "inproc": InProcessBus}
#: instrumented runs of each kind (by node, by layer) and logging state; the median-total one is reported
SPLIT_RUNS = 3
#: a tick this much longer than the median tick was stalled (the VM's vCPU descheduled: 40-140 ms; a
#: flush of the recording every 100 ticks costs ~10 ms and stays in), s
STALL_S = 0.02
#: the emulators but the plant, from the registry: (adapter class, name)
EMULATORS = [(n.adapter, n.name) for n in NODES if n.name != "plant"]
#: node groups of the per-node split: group -> its exclusive-time keys
NODE_GROUPS = {
    "plant": ("plant.tx", "plant.model", "plant.rx"),
    **{n.name: (f"{n.name}.rx", f"{n.name}.model", f"{n.name}.tx") for n in NODES if n.name != "plant"},
    "tcu": ("tcu.rx", "tcu.io", "tcu.control", "tcu.tx"),
    "monitor_recording": ("monitor.rx", "monitor.record_bus", "monitor.record_tcu", "monitor.record_plant",
                          "monitor.flush"),
    "scheduler": ("scheduler.lockstep", "scheduler.loop"),
}
LAYERS = ("dbc.encode", "dbc.check", "dbc.secoc", "bus.send", "bus.recv", "tcu.control", "models", "record.buffer",
          "record.flush", "node.rx", "node.tx", "node.app", "other")


# --------------------------------------------------------------------------- instrumentation
class Profiler:
    """Exclusive wall time per key, from wrapped callables; per-tick snapshots at each ``Lockstep.tick``."""

    def __init__(self, outer_key: str) -> None:
        #: the key of the outermost wrapped call (``run_lockstep``), still open while the ticks run
        self.outer_key = outer_key
        self.acc: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)
        self._stack = [0.0]  # child time of the open wrapped calls; [0] is the outermost sentinel
        self.marks: list[tuple[float, dict[str, float]]] = []

    def wrap(self, fn: Callable, key: str, mark: bool = False) -> Callable:
        acc, calls, stack, pc = self.acc, self.calls, self._stack, time.perf_counter
        marks = self.marks

        def timed(*a, **kw):
            if mark:  # a tick starts: snapshot what the previous tick (and its callback) cost
                marks.append((pc(), dict(acc)))
            stack.append(0.0)
            t0 = pc()
            try:
                return fn(*a, **kw)
            finally:
                el = pc() - t0
                child = stack.pop()
                acc[key] += el - child
                stack[-1] += el
                calls[key] += 1
        return timed

    def per_tick(self) -> list[dict[str, float]]:
        """The cost of each complete tick (from tick k's ``Lockstep.tick`` to tick k+1's: the tick and
        its callback), per key, s. The outer call's own time in it is the rest of the interval."""
        out = []
        keys = set(self.acc) | {self.outer_key}
        for (ta, a), (tb, b) in zip(self.marks, self.marks[1:]):
            d = {k: b.get(k, 0.0) - a.get(k, 0.0) for k in keys}
            d[self.outer_key] += (tb - ta) - sum(d.values())
            out.append(d)
        return out


@contextlib.contextmanager
def patched(patches: list[tuple[object, str, Callable[[Callable], Callable]]]) -> Iterator[None]:
    """Replace ``owner.attr`` by ``make(original)`` for the block; restore in any case.

    ``owner`` is a class (an inherited method is shadowed on that class and the shadow removed
    afterwards) or a module."""
    saved = []
    try:
        for owner, attr, make in patches:
            own = attr in vars(owner)
            original = vars(owner)[attr] if own else getattr(owner, attr)
            saved.append((owner, attr, own, original))
            setattr(owner, attr, make(getattr(owner, attr)))
        yield
    finally:
        for owner, attr, own, original in reversed(saved):
            if own:
                setattr(owner, attr, original)
            else:
                delattr(owner, attr)


def node_patches(prof: Profiler) -> list:
    w = lambda key, mark=False: (lambda fn: prof.wrap(fn, key, mark))
    p = [(PlantNode, m, w("plant.tx")) for m in ("publish_harness", "publish_sync", "publish_car")]
    p += [(PlantNode, "integrate", w("plant.model")), (PlantNode, "poll", w("plant.rx")),
          (PlantNode, "on_frame", w("plant.rx"))]
    for cls, name in EMULATORS:
        p += [(cls, "poll", w(f"{name}.rx")), (cls, "step", w(f"{name}.model")), (cls, "publish", w(f"{name}.tx"))]
    p += [(TcuNode, "poll", w("tcu.rx")), (TcuNode, "control_step", w("tcu.io")),
          (TcuController, "step", w("tcu.control")), (TcuNode, "send_command", w("tcu.tx"))]
    p += [(BusMonitor, "poll", w("monitor.rx")), (ColumnRecorder, "signals", w("monitor.record_bus")),
          (hil_launch, "record_command", w("monitor.record_tcu")),
          (hil_launch, "record_plant", w("monitor.record_plant")), (ColumnRecorder, "flush", w("monitor.flush"))]
    p += [(Lockstep, "tick", w("scheduler.lockstep", mark=True)), (hil_launch, "run_lockstep", w("scheduler.loop"))]
    return p


def layer_patches(prof: Profiler, interface: str) -> list:
    w = lambda key, mark=False: (lambda fn: prof.wrap(fn, key, mark))
    bus_cls = INTERFACES[interface]
    p = [(Codec, "encode", w("dbc.encode")), (Receiver, "check", w("dbc.check")),
         (SecOC, "protect", w("dbc.secoc")), (SecOC, "verify", w("dbc.secoc")),
         (bus_cls, "send", w("bus.send")), (bus_cls, "recv", w("bus.recv")), (TcuController, "step", w("tcu.control")),
         (PlantNode, "integrate", w("models"))]
    if hasattr(bus_cls, "send_frame"):  # inproc: the nodes' frames go out through it, not send
        p.append((bus_cls, "send_frame", w("bus.send")))
    p += [(cls, "step", w("models")) for cls, _ in EMULATORS]
    p += [(ColumnRecorder, "signals", w("record.buffer")), (hil_launch, "record_command", w("record.buffer")),
          (hil_launch, "record_plant", w("record.buffer")), (hil_launch, "record_rx_counts", w("record.buffer")),
          (ColumnRecorder, "flush", w("record.flush"))]
    # what was "other": the nodes' receive dispatch, their transmit path around the codec, their own code
    p += [(cls, m, w("node.rx")) for cls, m in ((BusNode, "on_frame"), (BusNode, "poll"), (PlantNode, "on_frame"),
                                               (TcuNode, "on_frame"), (BusMonitor, "on_frame"), (BusMonitor, "poll"))]
    p += [(cls, m, w("node.tx")) for cls, m in ((BusNode, "send"), (BusNode, "_put"), (Transmitter, "encode"),
                                               (Transmitter, "encode_pdu"))]
    p += [(cls, m, w("node.app")) for cls, m in (
        (EmulatorNode, "on_message"), (PlantNode, "on_message"), (TcuNode, "on_message"), (TcuNode, "control_step"),
        (TcuNode, "send_command"), *((cls, "publish") for cls, _ in EMULATORS),
        (PlantNode, "publish_harness"), (PlantNode, "publish_sync"), (PlantNode, "publish_car"))]
    p += [(Lockstep, "tick", w("other", mark=True)), (hil_launch, "run_lockstep", w("other"))]
    return p


# --------------------------------------------------------------------------- one launch
class Bench:
    def __init__(self, scenario: str, mode: str, duration_s: float, tmp: Path, interface: str = "virtual",
                 tester_hz: float = 0.0) -> None:
        self.scenario = get_scenario(scenario)
        self.mode, self.duration_s, self.tmp = mode, duration_s, tmp
        self.tester_hz = tester_hz
        self.vehicle, self.tcu_params = load_vehicle(), load_tcu_params()
        self.n = 0
        self.interface = interface
        self.keys = KeyRing.load()

    def _tester(self, bus):
        """A diagnostic tester polling the TCU at ``tester_hz`` (issue 25): TesterPresent and a ReadDataByIdentifier
        of the clutch estimate and the two speeds (a 9-byte response: two frames and a flow control), alternated."""
        n = int(self.duration_s * self.tester_hz)
        return LockstepTester(bus, script=[(k / self.tester_hz, b"\x3e\x00" if k % 2 else b"\x22\xd1\x01\xd1\x10\xd1\x11")
                                           for k in range(n)])

    def run(self, logging: bool, patches: list = (), secoc: bool = True) -> dict:
        """One launch; wall times in s. With ``logging``, through a Rerun stream to a fresh .rrd; with ``secoc``,
        every node with the demo keys (else none)."""
        self.n += 1
        rec = None
        out: dict = {"logging": logging, "secoc": secoc}
        prefix = f"/{self.scenario.name}/{self.mode}"
        if logging:
            path = self.tmp / f"run{self.n}.rrd"
            t0 = time.perf_counter()
            rec = open_recording(argparse.Namespace(save=str(path)), f"bench-loop-{uuid.uuid4().hex[:8]}",
                                 launch_blueprint([(self.scenario.name, self.mode)]))
            for p, style in series_styles(prefix, self.mode):
                rec.log(p, style, static=True)
            out["rrd_open_s"] = time.perf_counter() - t0
        recorder = ColumnRecorder(rec, prefix)
        run = LaunchRun(self.scenario, self.mode, self.vehicle, self.tcu_params, recorder, duration_s=self.duration_s,
                        bus={"interface": self.interface, "channel": f"bench-{uuid.uuid4().hex}",
                             "preserve_timestamps": True}, keys=self.keys if secoc else None,
                        extra_nodes=(self._tester,) if self.tester_hz > 0 else ())
        loop_s = []

        def timed_loop(fn):
            def run_lockstep(*a, **kw):
                t = time.perf_counter()
                try:
                    return fn(*a, **kw)
                finally:
                    loop_s.append(time.perf_counter() - t)
            return run_lockstep

        starts: list[float] = []

        def stamped_tick(fn):  # one time stamp per tick: the wall time of every tick (and its callback)
            pc = time.perf_counter

            def tick(self):
                starts.append(pc())
                return fn(self)
            return tick

        gc.collect()
        # the loop timer and the tick stamps sit outside any instrumentation (patched last: they wrap the wrappers)
        with patched([*patches, (hil_launch, "run_lockstep", timed_loop), (Lockstep, "tick", stamped_tick)]):
            t0 = time.perf_counter()
            summary = run.run()
            t1 = time.perf_counter()
        out.update(run_s=t1 - t0, loop_s=loop_s[0], ticks=len(run.commands), summary=summary,
                   tick_s=[b - a for a, b in zip(starts, starts[1:])])
        if rec is not None:
            t2 = time.perf_counter()
            rec.flush(timeout_sec=60.0)
            out["rrd_flush_s"] = time.perf_counter() - t2
            rec.disconnect()
            out["rrd_bytes"] = path.stat().st_size
            out["scalars_sent"] = recorder.sent
            path.unlink()
        return out


# --------------------------------------------------------------------------- figures
def _stats(xs_s: list[float], digits: int = 1) -> dict:
    a = np.asarray(xs_s, float) * 1e6
    if a.size == 0:
        return {"n": 0}
    r = lambda x: round(float(x), digits)
    return {"mean": r(a.mean()), "median": r(np.median(a)), "p99": r(np.percentile(a, 99)), "max": r(a.max()),
            "n": int(a.size)}


def rtf_figures(runs: list[dict], duration_s: float) -> dict:
    med = lambda xs: round(statistics.median(xs), 2)
    rtf = [duration_s / r["run_s"] for r in runs]
    out = {"runs": len(runs), "rtf": med(rtf), "rtf_min": round(min(rtf), 2), "rtf_max": round(max(rtf), 2),
           "rtf_loop": med([duration_s / r["loop_s"] for r in runs]),
           "run_wall_s": med([r["run_s"] for r in runs]), "loop_wall_s": med([r["loop_s"] for r in runs]),
           "ticks": runs[0]["ticks"],
           "us_per_tick_loop": round(statistics.median(r["loop_s"] / r["ticks"] for r in runs) * 1e6, 1),
           "rtf_each_run": [round(x, 2) for x in rtf]}
    # per tick, all runs pooled: the median is blind to the VM's stalls (40-140 ms, a few % of the wall time)
    # and to the flush every 100 ticks; rtf_from_median_tick is the real-time factor without either
    tick = _stats([x for r in runs for x in r["tick_s"]])
    out["tick_us"] = tick
    out["rtf_from_median_tick"] = round(1e4 / tick["median"], 2)
    out["ticks_over_20ms"] = sum(x > 0.02 for r in runs for x in r["tick_s"])
    if "rrd_flush_s" in runs[0]:
        out["rtf_with_rrd_flush"] = med([duration_s / (r["run_s"] + r["rrd_flush_s"]) for r in runs])
        out["rrd_flush_wall_s"] = round(statistics.median(r["rrd_flush_s"] for r in runs), 4)
        out["rrd_open_wall_s"] = round(statistics.median(r["rrd_open_s"] for r in runs), 4)
        out["rrd_bytes"] = runs[0]["rrd_bytes"]
        out["scalars_sent"] = runs[0]["scalars_sent"]
    return out


def split_figures(prof: Profiler, run: dict, groups: dict[str, tuple[str, ...]] | None, keys: tuple[str, ...],
                  uninstrumented: dict) -> dict:
    ticks = prof.per_tick()
    total_s = sum(prof.acc.values())
    n = run["ticks"]
    parts: dict = {}
    med = float(np.median([sum(t.values()) for t in ticks])) if ticks else 0.0
    calm = [t for t in ticks if sum(t.values()) <= med + STALL_S]  # ticks the VM did not stall
    calm_s = sum(sum(t.values()) for t in calm)

    def entry(ks: tuple[str, ...]) -> dict:
        # mean: the whole loop's time (set-up, every tick, every flush) over the ticks, so the parts add up
        # to the loop's wall time; mean_calm: the same over the ticks without a stall (also additive);
        # median, p99, max: over the complete ticks (tick + its callback)
        e = {"mean": round(sum(prof.acc.get(k, 0.0) for k in ks) / n * 1e6, 1),
             "mean_calm": round(sum(t.get(k, 0.0) for t in calm for k in ks) / max(1, len(calm)) * 1e6, 1)}
        e.update({k: v for k, v in _stats([sum(t.get(k, 0.0) for k in ks) for t in ticks]).items() if k != "mean"})
        e["share_pct"] = round(100 * sum(t.get(k, 0.0) for t in calm for k in ks) / calm_s, 1) if calm_s else None
        e["calls_per_tick"] = round(sum(prof.calls.get(k, 0) for k in ks) / n, 2)
        return e

    if groups:
        for g, ks in groups.items():
            parts[g] = entry(ks)
            parts[g]["parts"] = {k.split(".", 1)[1]: entry((k,)) for k in ks}
    else:
        for k in keys:
            parts[k] = entry((k,))
    total = {"mean": round(total_s / n * 1e6, 1),
             "mean_calm": round(sum(sum(t.values()) for t in calm) / max(1, len(calm)) * 1e6, 1)}
    total.update({k: v for k, v in _stats([sum(t.values()) for t in ticks]).items() if k != "mean"})
    return {"us_per_tick": parts, "total_us_per_tick": total, "stalled_ticks": len(ticks) - len(calm),
            "stalled_tick_rule": f"a tick longer than the median tick + {STALL_S * 1e3:g} ms",
            "uninstrumented_tick_median_us": uninstrumented["median"],
            # the timers' own cost: the instrumented median tick against the uninstrumented one (all runs)
            "instrumentation_overhead_us_per_tick": round(total["median"] - uninstrumented["median"], 1),
            "wrapped_calls_per_tick": round(sum(prof.calls.values()) / n, 1)}


def _loadavg() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


# --------------------------------------------------------------------------- main
def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="bench_loop", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", type=int, default=5, help="timed runs of each (logging on, off), alternated; median "
                   "(default 5)")
    p.add_argument("--duration", type=float, default=5.0, metavar="S", help="simulated seconds per launch (default 5)")
    p.add_argument("--scenario", default="paper-2", help="launch scenario (default paper-2)")
    p.add_argument("--mode", choices=("hev", "ice"), default="hev", help="TCU mode (default hev)")
    p.add_argument("--no-warmup", action="store_true", help="skip the untimed warm-up run of each")
    p.add_argument("--tester-hz", type=float, default=0.0, metavar="HZ",
                   help="a diagnostic tester on the bus asks the TCU this often (UDS over ISO-TP: TesterPresent and a "
                        "ReadDataByIdentifier, alternated); default 0, none")
    p.add_argument("--no-split", action="store_true", help="skip the instrumented runs (cost per tick by node, layer)")
    p.add_argument("--interface", "-i", type=_interfaces, default=list(INTERFACES), metavar="LIST",
                   help=f"python-can interfaces to run the nodes on, comma-separated, of {', '.join(INTERFACES)} "
                   f"(default: {','.join(INTERFACES)})")
    p.add_argument("--table", action="store_true", help="also print a readable table (on stderr)")
    return p


def _interfaces(text: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    bad = [n for n in names if n not in INTERFACES]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"unknown interface {', '.join(bad) or '(none)'}; expected a comma-separated "
                                         f"list of {', '.join(INTERFACES)}")
    return names


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if args.runs < 1 or not args.duration > 0:
        parser.error("--runs must be >= 1 and --duration > 0")
    os.environ.setdefault("RERUN_TELEMETRY_ENABLED", "false")
    log = lambda msg: print(f"bench_loop: {msg}", file=sys.stderr, flush=True)
    load_before = _loadavg()
    result: dict = {"benchmark": "bench_loop", "machine": {**machine(), "python_can": version("python-can"),
                                                            "cantools": version("cantools"),
                                                            "rerun_sdk": version("rerun-sdk")}}
    summaries: list[dict] = []
    result["config"] = {"scenario": args.scenario, "mode": args.mode, "duration_s": args.duration,
                        "ticks_expected": int(round(args.duration / 0.01)), "runs": args.runs,
                        "warmup": not args.no_warmup, "tester_hz": args.tester_hz, "interfaces": args.interface,
                        "bus": "one python-can bus object per node on one channel, preserve_timestamps",
                        "logging_on": "rerun RecordingStream + FileSink to a temporary .rrd (open_recording)",
                        "logging_off": "ColumnRecorder(None)", "timer": "time.perf_counter",
                        "gc": "Python's default (enabled), collected before each run"}
    result["by_interface"] = {}
    with tempfile.TemporaryDirectory(prefix="bench_loop-") as tmp:
        for iface in args.interface:
            res: dict = {}
            result["by_interface"][iface] = res
            b = Bench(args.scenario, args.mode, args.duration, Path(tmp), iface, args.tester_hz)
            if not args.no_warmup:
                log(f"-i {iface}: warm-up ...")
                b.run(False)
                b.run(True)
            on, off, on_plain, off_plain = [], [], [], []
            for i in range(args.runs):
                log(f"-i {iface}: run {i + 1}/{args.runs}: logging off, on; SecOC on, off ...")
                off.append(b.run(False))
                off_plain.append(b.run(False, secoc=False))
                on.append(b.run(True))
                on_plain.append(b.run(True, secoc=False))
            res["logging_on"] = rtf_figures(on, args.duration)
            res["logging_off"] = rtf_figures(off, args.duration)
            res["secoc_off"] = {"logging_on": rtf_figures(on_plain, args.duration),
                                "logging_off": rtf_figures(off_plain, args.duration)}
            # how much lower the real-time factor is with SecOC: the median rtf of each, and the median of the
            # pairwise ratios (run i with SecOC against run i without, one right after the other)
            res["secoc_cost_pct"] = {
                name: {"from_median_rtf": round(100 * (1 - res[name]["rtf"] / res["secoc_off"][name]["rtf"]), 1),
                       "from_median_tick": round(100 * (1 - res[name]["rtf_from_median_tick"]
                                                        / res["secoc_off"][name]["rtf_from_median_tick"]), 1),
                       "median_of_pairs": round(100 * statistics.median(1 - p["loop_s"] / r["loop_s"]
                                                                        for r, p in zip(runs, plain)), 1)}
                for name, runs, plain in (("logging_on", on, on_plain), ("logging_off", off, off_plain))}
            res["logging_cost_us_per_tick"] = round(res["logging_on"]["us_per_tick_loop"]
                                                    - res["logging_off"]["us_per_tick_loop"], 1)
            if not args.no_split:
                res["split_by_node"], res["split_by_layer"] = {}, {}
                n_split = min(SPLIT_RUNS, args.runs)
                for logging, name in ((True, "logging_on"), (False, "logging_off")):
                    log(f"-i {iface}: instrumented runs, {name.replace('_', ' ')}: {n_split} by node, "
                        f"{n_split} by layer ...")
                    ref = res[name]["tick_us"]
                    kinds = (("split_by_node", "scheduler.loop", node_patches, NODE_GROUPS, ()),
                             ("split_by_layer", "other", lambda prof: layer_patches(prof, iface), None, LAYERS))
                    for key, outer, make, groups, keys in kinds:
                        done = []
                        for _ in range(n_split):
                            prof = Profiler(outer)
                            r = b.run(logging, make(prof))
                            done.append((sum(prof.acc.values()), prof, r))
                            summaries.append(r["summary"])  # for the summary check only
                        done.sort(key=lambda x: x[0])
                        _, prof, r = done[len(done) // 2]  # the run with the median total: additive, robust to a stall
                        res[key][name] = split_figures(prof, r, groups, keys, ref)
                        res[key][name]["instrumented_runs"] = n_split
                        res[key][name]["reported_run"] = "the one with the median total"
            summaries += [r["summary"] for r in on + off + on_plain + off_plain]
    # timed and instrumented runs alike, on every interface: the same launch to the last digit
    result["launch"] = {**summaries[0], "summary_identical_in_every_run": all(s == summaries[0] for s in summaries)}
    result["machine"]["loadavg_before_after"] = [load_before, _loadavg()]
    emit(result, _table(result) if args.table else None)
    return 0


def _table(r: dict) -> str:
    out = [_interface_table(r, iface, res) for iface, res in r["by_interface"].items()]
    out.append(f"launch summary identical in every run: {r['launch']['summary_identical_in_every_run']}; "
               f"load average (1, 5, 15 min) before/after: {r['machine']['loadavg_before_after']}")
    return "\n\n".join(out)


def _interface_table(r: dict, iface: str, res: dict) -> str:
    head = [f"-i {iface}", "logging on", "logging off"]
    on, off = res["logging_on"], res["logging_off"]
    rng = lambda f: f"{f['rtf_min']:.2f} .. {f['rtf_max']:.2f}"
    rows = [["real-time factor (LaunchRun.run), median", on["rtf"], off["rtf"]],
            ["  min .. max", rng(on), rng(off)],
            ["real-time factor, loop only", on["rtf_loop"], off["rtf_loop"]],
            ["real-time factor, incl. .rrd flush", on.get("rtf_with_rrd_flush"), None],
            ["real-time factor from the median tick", on["rtf_from_median_tick"], off["rtf_from_median_tick"]],
            ["loop us per tick (wall / ticks), median", on["us_per_tick_loop"], off["us_per_tick_loop"]],
            ["us per tick: median of all ticks", on["tick_us"]["median"], off["tick_us"]["median"]],
            ["us per tick: p99 of all ticks", on["tick_us"]["p99"], off["tick_us"]["p99"]],
            ["ticks over 20 ms (stalls)", on["ticks_over_20ms"], off["ticks_over_20ms"]],
            ["without SecOC: real-time factor, median", res["secoc_off"]["logging_on"]["rtf"],
             res["secoc_off"]["logging_off"]["rtf"]],
            ["without SecOC: rtf from the median tick", res["secoc_off"]["logging_on"]["rtf_from_median_tick"],
             res["secoc_off"]["logging_off"]["rtf_from_median_tick"]],
            ["SecOC's cost, % of rtf (median rtf)", res["secoc_cost_pct"]["logging_on"]["from_median_rtf"],
             res["secoc_cost_pct"]["logging_off"]["from_median_rtf"]],
            ["SecOC's cost, % of rtf (median tick)", res["secoc_cost_pct"]["logging_on"]["from_median_tick"],
             res["secoc_cost_pct"]["logging_off"]["from_median_tick"]],
            ["SecOC's cost, % (median of run pairs)", res["secoc_cost_pct"]["logging_on"]["median_of_pairs"],
             res["secoc_cost_pct"]["logging_off"]["median_of_pairs"]]]
    out = [format_table(head, rows, decimals=(2, 2, 2)),
           f"{r['config']['runs']} runs of {r['config']['duration_s']:g} s ({on['ticks']} ticks) each; .rrd "
           f"{on.get('rrd_bytes')} bytes (absolute figures are this machine's at its load: compare revisions with "
           f"bench_compare.py)"]
    if "split_by_node" in res:
        s_on, s_off = res["split_by_node"]["logging_on"], res["split_by_node"]["logging_off"]
        rows = []
        for g, e in s_on["us_per_tick"].items():
            f = s_off["us_per_tick"][g]
            rows.append([g, e["mean_calm"], e["median"], e["p99"], e["share_pct"], f["mean_calm"], f["median"],
                         f["p99"]])
            for k, pe in e["parts"].items():
                pf = f["parts"][k]
                rows.append([f"  {k}", pe["mean_calm"], pe["median"], pe["p99"], pe["share_pct"], pf["mean_calm"],
                             pf["median"], pf["p99"]])
        t_on, t_off = s_on["total_us_per_tick"], s_off["total_us_per_tick"]
        rows.append(["total (instrumented)", t_on["mean_calm"], t_on["median"], t_on["p99"], 100.0, t_off["mean_calm"],
                     t_off["median"], t_off["p99"]])
        head = ["us per tick, by node", "on mean", "on p50", "on p99", "on %", "off mean", "off p50", "off p99"]
        out += ["", format_table(head, rows, decimals=(1, 1, 1, 1, 1, 1, 1, 1)),
                f"mean and %: over the ticks without a stall ({s_on['stalled_tick_rule']}; left out: "
                f"{s_on['stalled_ticks']} on, {s_off['stalled_ticks']} off); instrumentation overhead (median tick): "
                f"{s_on['instrumentation_overhead_us_per_tick']:+} us on, "
                f"{s_off['instrumentation_overhead_us_per_tick']:+} off, {s_on['wrapped_calls_per_tick']} wrapped "
                "calls per tick"]
        l_on, l_off = res["split_by_layer"]["logging_on"], res["split_by_layer"]["logging_off"]
        rows = [[k, e["mean_calm"], e["share_pct"], e["calls_per_tick"], l_off["us_per_tick"][k]["mean_calm"],
                 l_off["us_per_tick"][k]["share_pct"]] for k, e in l_on["us_per_tick"].items()]
        rows.append(["total (instrumented)", l_on["total_us_per_tick"]["mean_calm"], 100.0, None,
                     l_off["total_us_per_tick"]["mean_calm"], 100.0])
        head = ["us per tick, by layer", "on mean", "on %", "calls/tick", "off mean", "off %"]
        out += ["", format_table(head, rows, decimals=(1, 1, 1, 1, 1, 1)),
                f"instrumentation overhead (median tick): {l_on['instrumentation_overhead_us_per_tick']:+} us on, "
                f"{l_off['instrumentation_overhead_us_per_tick']:+} off, {l_on['wrapped_calls_per_tick']} wrapped calls "
                "per tick: a wrapped call's timer lands in its caller's exclusive time (node.rx and node.tx hold most "
                "of the calls)"]
    return "\n".join(out)


if __name__ == "__main__":
    sys.exit(main())
