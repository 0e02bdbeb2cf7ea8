"""Build the emulated nodes (from :data:`ecu_emulators.registry.NODES`) and run them, in lockstep or in real time.

Each node gets its own bus object (one ECU, one CAN controller), opened by the caller's
``open_bus(node_name)``; the models are built from the vehicle file and the scenario.
"""
from __future__ import annotations

import time
from typing import Callable, Iterable, Mapping, Sequence

import can

from dbc.codec import Codec
from dbc.node import BusNode
from dbc.realtime import RealtimeGc, RtStats, sleep_until
from dbc.secoc import KeyRing

from .emulator import EmulatorNode
from .faults import Babbler, Fault, FaultInjector, parse_faults
from .lockstep import SYNC, WAIT_REPORT_S, Lockstep, Pollable
from .params import VehicleParams
from .plant.adapter import PlantNode
from .registry import NODE_NAMES, NODES, task_offset
from .scenario import Scenario


#: a node the runners run: an emulator of the registry or the babbler (each has ``task``, its real-time step)
Emulator = EmulatorNode | PlantNode | Babbler


def plant_node(nodes: Mapping[str, Emulator]) -> PlantNode | None:
    """The plant among ``nodes`` (the lockstep time master), or None when it runs elsewhere."""
    plant = nodes.get("plant")
    assert plant is None or isinstance(plant, PlantNode)  # the registry's "plant" builds a PlantNode
    return plant


def build_nodes(names: Iterable[str], vehicle: VehicleParams, scenario: Scenario,
                open_bus: Callable[[str], can.BusABC], codec: Codec | None = None,
                faults: Sequence[Fault] = (), keys: KeyRing | None = None) -> dict[str, Emulator]:
    """Create the requested emulated nodes, each on its own bus, keyed by command-line name.

    ``keys``: the SecOC key ring (``None``: a bus without SecOC).

    ``faults`` (and the scenario's own) are attached to the nodes that send the faulty
    messages; a ``babble`` fault adds a babbling node ``"babbler"`` with a bus of its own.
    """
    codec = codec or Codec()
    faults = [*parse_faults(scenario.faults, codec, f"scenario {scenario.name}: fault"), *faults]
    wanted = list(names)
    unknown = [n for n in wanted if n not in NODE_NAMES]
    if unknown:
        raise ValueError(f"unknown node {unknown[0]!r} (expected some of {', '.join(NODE_NAMES)})")
    nodes: dict[str, Emulator] = {}
    for spec in NODES:
        if spec.name in wanted:
            nodes[spec.name] = spec.build(open_bus(spec.name), codec, vehicle, scenario, keys)
            nodes[spec.name].filter_bus()  # its acceptance filter, where the interface has one
    for node in nodes.values():
        injector = FaultInjector(node.name, faults, codec)
        node.faults = injector if injector.faults else None
    if any(f.kind == "babble" for f in faults):
        plant = plant_node(nodes)
        clock = (lambda: plant.model.outputs.t) if plant is not None else (lambda: max(n.now for n in nodes.values()))
        nodes["babbler"] = Babbler(open_bus("babbler"), codec, faults, clock)
    return nodes


def tick_s(nodes: Mapping[str, BusNode]) -> float:
    """The bench's tick, s, from the nodes' matrix (:attr:`dbc.codec.Codec.tick_s`): not any one node's period
    (a 100 ms node steps on the 10 ms tick and sends when its message is due)."""
    return next(iter(nodes.values())).codec.tick_s


def silencer(nodes: Mapping[str, BusNode]) -> Callable[[str, float], bool]:
    """``silenced(message, t)``: an injected fault keeps ``message`` off the bus at sim time ``t``."""
    injectors = [n.faults for n in nodes.values() if n.faults is not None]
    return lambda message, t: any(i.silenced(message, t) for i in injectors)


def run_lockstep(nodes: dict[str, Emulator], duration_s: float, extra: Sequence[Pollable] = (),
                 on_tick: Callable[[int], None] | None = None, on_wait: Callable[[str], None] | None = None,
                 until: Callable[[], bool] | None = None, **lockstep_kw) -> int:
    """Run ``duration_s`` of simulated time; return the number of ticks.

    :param until: with the plant local, the run also ends after the first tick this returns True (a
        stop-and-go cycle whose driver is done).

    With the plant local, it is the time master (:class:`Lockstep`). Without it, the
    local nodes just answer the remote plant's ticks until ``duration_s`` of sim time
    has passed (or forever when ``duration_s`` is infinite).

    :param on_wait: called every :data:`~ecu_emulators.lockstep.WAIT_REPORT_S` of waiting with what
        is waited for (the plant for the other nodes' answers, or the local nodes for the remote
        plant's tick).
    """
    others: list[Pollable] = [n for k, n in nodes.items() if k != "plant"] + list(extra)
    plant = plant_node(nodes)
    dt = tick_s(nodes)
    if plant is not None:
        ls = Lockstep(plant, others, silenced=silencer(nodes), on_wait=on_wait, **lockstep_kw)
        ls.start()
        k = 0
        while k * dt < duration_s - dt / 2:
            ls.tick()
            if on_tick:
                on_tick(k)
            k += 1
            if until is not None and until():
                break
        return k
    for n in others:  # SecOC: each local node announces its freshness and asks for what it receives
        announce = getattr(n, "announce", None)
        if announce is not None:
            announce()
    master = next(iter(nodes.values())).codec.by_name[SYNC].sender
    quiet_since = last_report = time.monotonic()
    while True:
        progressed = sum(n.poll() for n in others)
        now = max((getattr(n, "now", 0.0) for n in others), default=0.0)
        if now >= duration_s:
            return int(round(now / dt))
        wall = time.monotonic()
        if progressed:
            quiet_since = last_report = wall
        else:
            if on_wait is not None and wall - last_report >= WAIT_REPORT_S:
                on_wait(f"{', '.join(nodes)} wait{'s' if len(nodes) == 1 else ''} for {SYNC} from {master}, the "
                        f"lockstep time master: nothing heard for {wall - quiet_since:.0f} s")
                last_report = wall
            time.sleep(0.0005)


def silent_inputs(nodes: Mapping[str, BusNode]) -> list[str]:
    """What the local nodes wait for in real time: ``'<node>: no <message> from <sender> (<since>)'`` for
    each message a node receives that has no valid frame within its timeout (of what it reads in real
    time: ``HIL_Sync`` is out of its receive set, :meth:`~ecu_emulators.emulator.EmulatorNode.enter_realtime`)."""
    out = []
    for name, n in nodes.items():
        rx = n.rx
        for spec in rx.specs.values():
            msg = spec.name
            if n.fresh(msg):
                continue
            last = rx.last_ok_t.get(msg)
            since = "never heard" if last is None else f"none for {n.now - last:.1f} s"
            out.append(f"{name}: no {msg} from {spec.sender} ({since})")
    return out


def run_realtime(nodes: dict[str, Emulator], duration_s: float, dt: float | None = None, extra: Sequence[Pollable] = (),
                 on_tick: Callable[[int], None] | None = None, stats: dict[str, RtStats] | None = None,
                 on_wait: Callable[[str], None] | None = None, until: Callable[[], bool] | None = None) -> int:
    """Run every local node's task once a tick (:func:`tick_s`, 10 ms) on absolute wall-clock deadlines (no drift);
    each node sends each message on its own cycle time (:meth:`dbc.node.BusNode.due`).

    Each node has its own deadline in the period, its registry ``task_offset_s`` after the period's start:
    at it the node first reads what arrived on its bus since its last task (a real ECU's mailbox),
    then runs its task; the plant integrates with the latest inputs and never waits. One thread
    runs them all, so a task that starts on its own deadline does not start when the one before
    it happens to end. ``stats`` (filled per node) gets each task's timing. ``on_wait`` is told every
    :data:`~ecu_emulators.lockstep.WAIT_REPORT_S` what the nodes wait for (:func:`silent_inputs`), if
    anything. ``until``: the run also ends after the first period this returns True (a stop-and-go cycle
    whose driver is done, as :func:`run_lockstep`). Returns the number of periods run.
    """
    dt = dt or tick_s(nodes)  # the bench's tick: every node's task runs once a tick, sends what is due
    order = sorted((task_offset(name), name, n) for name, n in nodes.items())
    for _, _, n in order:
        for start in (getattr(n, "enter_realtime", None), getattr(n, "announce", None)):
            if start is not None:  # its clock is its own (HIL_Sync is not read); SecOC's freshness, announced
                start()
    if stats is not None:
        for _, name, _ in order:
            stats.setdefault(name, RtStats(name, dt))
    k = 0
    report_every = max(1, round(WAIT_REPORT_S / dt))
    with RealtimeGc() as gc_rt:
        t0 = time.monotonic()
        while k * dt < duration_s - dt / 2:
            start = t0 + (k + 1) * dt
            for offset, name, n in order:
                deadline = start + offset
                sleep_until(deadline)
                st = stats[name] if stats is not None else None
                if st is not None:
                    st.start(time.monotonic(), deadline)
                n.poll()
                n.task(dt, (k + 1) * dt)
                if st is not None:
                    st.end(time.monotonic())
            for x in extra:
                x.poll()
            k += 1
            if on_tick:
                on_tick(k - 1)
            if on_wait is not None and k % report_every == 0 and (silent := silent_inputs(nodes)):
                on_wait("; ".join(silent))
            gc_rt.after_task()
            if until is not None and until():
                break
    return k
