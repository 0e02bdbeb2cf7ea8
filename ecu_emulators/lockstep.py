"""Lockstep: the plant is the time master and advances only when every node has answered.

One tick (the bench's clock, :attr:`dbc.codec.Codec.tick_s`: 10 ms of simulated time, ``HIL_Sync``'s cycle
time) in two phases on the one bus; each node steps once a tick and sends each message at the ticks it is
due on its own cycle time, and a phase waits only for the answers due at that tick:

1. the plant sends its harness frames and ``HIL_Sync(k)``; the engine ECU, the clutch
   actuator and the inverter step their models and answer with their status frames;
2. the plant sends ``VEH_Speeds``, ``VEH_RoadLoad`` and ``DRV_Request``; the TCU, triggered
   by the speed frame exactly as in real time, answers with its three request frames;

then the plant integrates the tick. Local nodes (same process) are polled in this fixed
order; remote ones answer over the bus. CAN delivers frames in order, so each node sees
the same sequence in every run: two runs of one scenario give identical results, in one
process or across processes. A phase ends once the plant has every answer *and* every local node
the answers it receives: across processes each node reads its own socket, which may get a frame
later than the plant's (the kernel hands a datagram to each in turn; a VM's vCPU descheduled between
them), and an actuator that took the next ``HIL_Sync`` before the TCU's request would step on the old
one (tests/test_lockstep_late_delivery.py). A node that stays silent is named in a
:class:`LockstepError`. While the first tick waits for late starters its frames are sent
again every ``resend_s``, and later every ``rejoin_resend_s``, so that a node that
restarts mid-run gets its trigger again and rejoins. A re-send is the very frames of the
phase, the same bytes (:attr:`dbc.node.BusNode.outbox`): a node that has them drops them as a
repeat, so no node steps twice on one tick, and a node that joins late takes them.

The clock has one master: a plant that sees an authentic freshness sync of its own messages it did
not send (another plant holding its keys, :attr:`PlantNode.rival`) stops the run with a
:class:`LockstepError` rather than let two clocks change its result; an unauthenticated ``HIL_Sync``
from another node is a masquerade, counted, and rejected by every emulator.
"""
from __future__ import annotations

import time
from typing import Callable, Protocol, Sequence

from dbc.codec import Codec

from .emulator import SYNC, EmulatorNode
from .plant.adapter import PlantNode

#: while a tick waits for an answer, what it waits for is said this often, s
WAIT_REPORT_S = 2.0


def stepping_nodes(codec: Codec) -> frozenset[str]:
    """The nodes that step on the lockstep tick: the receivers of ``HIL_Sync``'s ``SimTick`` (the TCU
    receives the frame too, to know it is in lockstep, but steps on ``VEH_Speeds``)."""
    return frozenset(codec.db.get_message_by_name(SYNC).get_signal_by_name("SimTick").receivers)


def phase_answers(codec: Codec) -> tuple[dict[str, str], dict[str, str]]:
    """The frames that complete each phase of a tick, ``{message: sender}``, from the DBC.

    Phase A: every message sent by a node that steps on ``HIL_Sync`` (:func:`stepping_nodes`: the
    actuator ECUs step on the sync and answer with their status). Phase B: every message those ECUs
    receive from a node other than the time master (the TCU's requests, its answer to the car frames).
    """
    master = codec.by_name[SYNC].sender
    stepping = stepping_nodes(codec)
    # not SecOC's own messages, not a tester's requests and the ECUs' answers (event-triggered, no part of a tick)
    matrix = [s for s in codec.by_name.values() if s.management is None and s.diag is None]
    a = {s.name: s.sender for s in matrix if s.sender in stepping}
    b = {s.name: s.sender for s in matrix if s.receivers & stepping and s.sender != master and s.sender not in stepping}
    return a, b


class LockstepError(RuntimeError):
    """A node did not answer a lockstep tick in time."""


class Pollable(Protocol):
    def poll(self) -> int: ...


class Lockstep:
    """Drive ``plant`` and the local nodes ``others`` tick by tick.

    :param timeout_s: how long a tick waits for a remote answer once every node has joined.
    :param join_timeout_s: how long the first tick waits for all nodes to appear.
    :param on_wait: called every :data:`WAIT_REPORT_S` while a tick waits, with what it waits for.
    """

    def __init__(self, plant: PlantNode, others: Sequence[Pollable] = (), timeout_s: float = 5.0,
                 join_timeout_s: float = 30.0, resend_s: float = 0.25, rejoin_resend_s: float = 0.5,
                 silenced=None, on_wait: Callable[[str], None] | None = None) -> None:
        self.plant = plant
        self.others = list(others)
        self.timeout_s = timeout_s
        self.join_timeout_s = join_timeout_s
        self.resend_s = resend_s
        self.rejoin_resend_s = rejoin_resend_s
        #: ``silenced(message, t)``: an injected fault keeps the message off the bus, so no
        #: answer is waited for (without a speed frame the TCU has no trigger either)
        self.silenced = silenced
        self.on_wait = on_wait
        codec = plant.codec
        if abs(codec.by_name[SYNC].cycle_time_s - codec.tick_s) > 1e-9:
            raise LockstepError(f"{codec.path}: {SYNC}: expected a GenMsgCycleTime of one tick, "
                                f"{codec.tick_s * 1e3:g} ms (the shortest cycle time), got "
                                f"{codec.by_name[SYNC].cycle_time_s * 1e3:g} ms")
        #: per phase: ``{frame id: (message, sender, every)}``, ``every``: how many ticks apart the message is due
        self._sync_id = codec.by_name[SYNC].frame_id
        self._sync: list[tuple[int, bytes]] = []  # this tick's HIL_Sync frame, as phase A sent it
        self._acks = [{codec.by_name[m].frame_id: (m, node, codec.every(m)) for m, node in phase.items()}
                      for phase in phase_answers(codec)]
        #: the local nodes that receive answers (an actuator the TCU's requests), each with the ids it receives
        self._receivers = [(n, frozenset(n.rx.specs)) for n in self.others if isinstance(n, EmulatorNode)]

    def start(self) -> None:
        """Before the first tick: every local node announces its freshness values and asks for those
        it receives (:meth:`dbc.node.BusNode.announce`), and the answers go round until all is quiet,
        so that the first tick's frames are taken by every local node."""
        nodes = [self.plant, *self.others]
        for n in nodes:
            announce = getattr(n, "announce", None)
            if announce is not None:
                announce()
        while sum(n.poll() for n in nodes):
            self._check_rival()

    def _check_rival(self) -> None:
        rival = self.plant.rival
        if rival is not None:
            raise LockstepError(f"a second time master on the bus: {rival}; the run stops rather than "
                                f"follow two clocks")

    def tick(self) -> None:
        """Run one full tick: both phases, then the plant's integration."""
        p = self.plant

        def harness_then_sync() -> None:
            p.publish_harness()
            p.publish_sync()

        self._phase(0, harness_then_sync)
        self._phase(1, p.publish_car)
        p.integrate()

    def due(self, phase: int, tick: int) -> dict[int, tuple[str, str]]:
        """The answers phase ``phase`` of tick ``tick`` waits for: the messages due at it (each on its own
        cycle time, :meth:`dbc.codec.Codec.every`; a 100 ms status every tenth tick, from tick 0),
        ``{frame id: (message, sender)}``."""
        return {fid: (m, node) for fid, (m, node, every) in self._acks[phase].items() if tick % every == 0}

    def _missing(self, acks: dict[int, tuple[str, str]]) -> str:
        """``'<node> sent no <messages>; ...'`` for the answers of ``acks`` not seen yet, then
        ``'<node> has not received <messages>'`` for a local node still without an answer the plant has."""
        missing: dict[str, list[str]] = {}
        for fid, (m, node) in acks.items():
            if fid not in self.plant.seen:
                missing.setdefault(node, []).append(m)
        out = [f"{node} sent no {', '.join(sorted(ms))}" for node, ms in sorted(missing.items())]
        for n, waits in self._waiting(acks):
            if sent := waits & self.plant.seen:  # an answer not sent at all is said once, above
                out.append(f"{n.name} has not received {', '.join(sorted(acks[f][0] for f in sent))}")
        return "; ".join(out)

    def _waiting(self, acks: dict[int, tuple[str, str]]) -> list[tuple[EmulatorNode, set[int]]]:
        """The local nodes that have not yet taken an answer of ``acks`` they receive, with those answers' ids."""
        out = []
        for n, ids in self._receivers:
            waits = {fid for fid in acks if fid in ids and fid not in n.seen}
            if waits:
                out.append((n, waits))
        return out

    def _phase(self, phase: int, publish) -> None:
        p = self.plant
        acks = self.due(phase, p.tick)
        if self.silenced is not None:
            t = p.model.outputs.t
            if self.silenced(SYNC if phase == 0 else p.CAR_FRAMES[-1], t):  # the phase's trigger will not be taken
                acks = {}
            else:
                acks = {fid: a for fid, a in acks.items() if not self.silenced(a[0], t)}
        p.seen.clear()
        for r, _ in self._receivers:
            r.seen.clear()
        p.outbox = []
        publish()
        frames, p.outbox = p.outbox, None
        if phase == 0:
            self._sync = [f for f in frames if f[0] == self._sync_id]
        resent = frames if phase == 0 else self._sync + frames
        joining = p.tick == 0
        start = last_send = last_report = time.monotonic()
        limit = self.join_timeout_s if joining else self.timeout_s
        while True:
            progressed = 0
            for n in self.others:
                progressed += n.poll()
            p.poll()
            self._check_rival()
            if acks.keys() <= p.seen and not (self._receivers and self._waiting(acks)):
                return
            if progressed:
                continue
            now = time.monotonic()
            if now - start > limit:
                raise LockstepError(f"lockstep tick {p.tick}: {self._missing(acks)} within {limit:g} s"
                                    + (" (is that node running on this bus?)" if joining else ""))
            if self.on_wait is not None and now - last_report >= WAIT_REPORT_S:
                self.on_wait(f"lockstep tick {p.tick} waits {now - start:.0f} s: {self._missing(acks)} yet "
                             f"(gives up after {limit:g} s)")
                last_report = now
            if now - last_send > (self.resend_s if joining else self.rejoin_resend_s):
                # a late starter (first tick) or a node that restarted missed this phase's frames: the same
                # frames again, which a node that has them drops; phase B's with the tick's HIL_Sync before
                # them, so a TCU that starts or restarts here knows at its first step that it is in lockstep
                p.resend(resent)
                last_send = now
                continue
            wait = 0.05 if joining or not self.others else 0.0005
            msg = p.recv(wait)
            if msg is not None:
                p.on_frame(msg)
                self._check_rival()
