"""One launch on a CAN bus in one process: the four emulators and the TCU in lockstep.

:class:`LaunchRun` is self-contained (its own virtual bus channel, recorder and parameters, no
module-level state), so runs go in parallel in worker processes unchanged.
"""
from __future__ import annotations

import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import can

from dbc.bus import open_bus
from dbc.cli import raise_if_stopped
from dbc.codec import Codec
from dbc.monitor import BusMonitor, CanTrace
from dbc.recording import ColumnRecorder, record_rx_counts
from dbc.secoc import KeyRing
from dbc.summary import cycle_summary, paper_constraints, summarize
from ecu_emulators.params import VehicleParams
from ecu_emulators.recording import record_plant
from ecu_emulators.registry import NODE_NAMES
from ecu_emulators.lockstep import Pollable
from ecu_emulators.runner import build_nodes, plant_node, run_lockstep
from ecu_emulators.scenario import Scenario
from tcu.bus_io import TcuNode, bus_filter_kwargs
from tcu.control import make_controller
from tcu.control.adaptation import Learnt
from tcu.diag.dtc import FaultMemory
from tcu.interface import Controller
from tcu.params import TcuParams
from tcu.recording import record_command

from .diag import read_dtcs_after_run

__all__ = ["LaunchRun", "tcu_constraints", "FLUSH_TICKS"]

#: ticks between two hand-overs of the buffered signals to Rerun: each costs one send_columns
#: per entity (~10 ms in all), so rarely; an interrupted run loses at most this much
FLUSH_TICKS = 500
#: ticks between two flushes of the CAN trace to its file (0.2 s of simulated time)
TRACE_FLUSH_TICKS = 20


def tcu_constraints(tcu_params: TcuParams, cycle: bool = False):
    """Constraints (7)-(11) of [P19] with the limits of the TCU's parameter file; ``cycle``: a stop-and-go cycle,
    whose EM also brakes (T_m down to -[regen].T_regen_max, issue 22)."""
    lim = tcu_params.limits
    T_m_min = -tcu_params.regen.T_regen_max if cycle else lim.T_m_min
    return paper_constraints((lim.T_e_min, lim.T_e_max), (lim.T_fc_min, lim.T_fc_max), (T_m_min, lim.T_m_max),
                             (lim.omega_e_min, lim.omega_e_max), lim.omega_c_min)


@dataclass
class LaunchRun:
    """One scenario in one mode: a self-contained run with its own buses and recorder.

    :param bus: ``can.Bus`` keyword arguments; default: a channel of its own on this project's
        ``inproc`` interface (the same launch frame for frame as python-can's ``virtual``, about
        twice as fast: it shares each frame among the receivers instead of deep-copying it).
    :param suppress: plant frames not to send (e.g. the HIL truth frames), for tests.
    :param keys: the SecOC keys of every node (default: the bench's demo keys); ``None``: no SecOC.

    A stop-and-go cycle (``scenario.n_launches`` >= 1) ends when its driver is done (or at the duration) and is
    summarized launch by launch; stopped by a signal, its :attr:`summary` still holds the finished launches
    (``interrupted``: True) before the interrupt goes on.
    """

    scenario: Scenario
    mode: str
    vehicle: VehicleParams
    tcu_params: TcuParams
    recorder: ColumnRecorder = field(default_factory=lambda: ColumnRecorder(None))
    bus: dict[str, Any] | None = None
    trace_path: str | Path | None = None
    suppress: frozenset[str] = frozenset()
    faults: tuple = ()
    #: more nodes on the run's bus (tests: a rogue sender): factories given a bus of their own
    extra_nodes: tuple = ()
    duration_s: float | None = None
    #: the TCU's Slipping-phase law (``tcu --controller``)
    controller: str = "mpc"
    #: wraps the TCU's controller (a reference reaction to compare the TCU with:
    #: :class:`hil_bench.fault_report.ClutchOpenedFrom`); None: the TCU as it is
    wrap_controller: Callable[[Controller], Controller] | None = None
    #: the SecOC keys of every node (default: the bench's demo keys); ``None``: no SecOC
    keys: KeyRing | None = field(default_factory=KeyRing.load)
    #: what an earlier TCU learnt of this car (:class:`tcu.control.adaptation.Learnt`); None: nothing yet.
    #: After the run, :attr:`learnt` holds what this run's TCU knows
    tcu_learnt: Learnt | None = None
    #: the TCU's fault memory to run with (a new operation cycle; :mod:`tcu.diag.dtc`); None: a new one
    tcu_dtcs: FaultMemory | None = None
    #: at the end of the run a tester reads the TCU's DTCs through UDS: the summary's ``dtcs``, and each emulated
    #: ECU's: ``ecu_dtcs`` by DBC node (:func:`hil_bench.diag.read_dtcs_after_run`; needs udsoncan, the ``diag`` extra)
    read_dtcs: bool = False
    summary: dict | None = None
    commands: list = field(default_factory=list)

    def _summarize(self, frames: list) -> dict:
        """The run's summary: :func:`dbc.summary.summarize`, or for a stop-and-go cycle
        :func:`dbc.summary.cycle_summary` (each finished launch, the regenerated energy, the duration)."""
        sc = self.scenario
        constraints = tcu_constraints(self.tcu_params, sc.cycle)
        if sc.cycle:
            return cycle_summary(frames, sc.name, self.mode, constraints, int(sc.n_launches))
        return summarize(frames, sc.name, self.mode, constraints)

    def run(self) -> dict:
        cfg = self.bus or {"interface": "inproc", "channel": f"hil-{uuid.uuid4().hex}", "preserve_timestamps": True}
        codec = Codec()
        buses: list[can.BusABC] = []

        def new_bus(**kw) -> can.BusABC:
            buses.append(open_bus(cfg, **kw))
            return buses[-1]

        # simulated time on a wall-clock base from the run's start, whatever the interface stamps
        trace = CanTrace(str(self.trace_path), simulated_time=True) if self.trace_path else None
        try:
            nodes = build_nodes(NODE_NAMES, self.vehicle, self.scenario,
                                lambda _n: new_bus(), codec, self.faults, self.keys)
            plant = plant_node(nodes)
            assert plant is not None  # NODE_NAMES builds it
            if self.suppress:
                send = plant.send
                # the instance's own send, filtered (the node is built by the registry, not subclassed here)
                plant.send = lambda name, values: None if name in self.suppress else send(name, values)  # type: ignore[method-assign]
            tcu_controller = make_controller(self.controller, self.tcu_params, self.mode, self.scenario.theta_0_C,
                                             self.tcu_learnt)
            controller: Controller = (tcu_controller if self.wrap_controller is None
                                      else self.wrap_controller(tcu_controller))
            tcu = TcuNode(new_bus(**bus_filter_kwargs(cfg["interface"], codec)), codec, controller, keys=self.keys,
                          dtcs=self.tcu_dtcs)
            monitor = BusMonitor(new_bus(), codec, lambda: plant.tick * plant.dt, self.recorder, trace, keys=self.keys)
            rec = self.recorder

            def on_tick(k: int) -> None:
                cmd = tcu.last_command  # None until the TCU's first step (a plant dead from the start: never)
                self.commands.append(cmd)
                if cmd is not None:
                    record_command(rec, k * plant.dt, cmd, plant.dt)
                record_plant(rec, plant)
                if k % 10 == 9:
                    raise_if_stopped()  # a signal whose exception was swallowed somewhere in the tick
                    for name, n in (*nodes.items(), ("tcu", tcu)):
                        record_rx_counts(rec, k * plant.dt, name, n.rx.counts, n.security_events())
                if k % FLUSH_TICKS == FLUSH_TICKS - 1:
                    rec.flush()
                if trace is not None and k % TRACE_FLUSH_TICKS == TRACE_FLUSH_TICKS - 1:
                    trace.flush()

            duration = self.scenario.duration_s if self.duration_s is None else self.duration_s
            extra: list[Pollable] = [tcu, monitor, *(make(new_bus()) for make in self.extra_nodes)]
            driver = plant.model.driver
            try:
                run_lockstep(nodes, duration, extra=extra, on_tick=on_tick, until=lambda: driver.done)
            except KeyboardInterrupt:
                if self.scenario.cycle:  # a cycle stopped mid-way keeps its finished launches
                    monitor.poll()
                    self.frames = monitor.frames
                    self.summary = {**self._summarize(monitor.frames), "interrupted": True}
                raise
            monitor.poll()
            self.summary = self._summarize(monitor.frames)
            if self.read_dtcs:
                self.summary["dtcs"] = read_dtcs_after_run(new_bus, tcu, codec)
                # and every emulated ECU's that answers a tester (its fault bits' DTCs), by DBC node
                self.summary["ecu_dtcs"] = {n.name: read_dtcs_after_run(new_bus, n, codec, node=n.name)
                                            for n in nodes.values() if getattr(n, "diag", None) is not None}
            self.frames = monitor.frames
            self.tcu = tcu
            self.tcu_controller = tcu_controller  # the TCU's own, under any wrap_controller
            self.learnt = tcu_controller.learnt
            self.nodes = nodes
            self.monitor = monitor
            return self.summary
        finally:
            # also when interrupted: what was recorded so far reaches Rerun, the trace gets its end
            self.recorder.close()
            if trace is not None:
                trace.stop()
            for b in buses:
                b.shutdown()


