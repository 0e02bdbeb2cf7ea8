"""The bus adapter shared by the emulated actuator ECUs (engine ECU, clutch actuator, inverter).

An :class:`EmulatorNode` keeps the latest valid signals of each message it receives and runs its
model's task once a tick (the bench's clock, :attr:`dbc.codec.Codec.tick_s`, 10 ms) either on the
plant's ``HIL_Sync`` (lockstep) or from a wall-clock scheduler (real time, :meth:`task`); each message
it sends goes out on its own cycle time, at the ticks it is due (:meth:`dbc.node.BusNode.due`: a
100 ms message every tenth tick, from tick 0). The subclasses map signals to the model's inputs and its
outputs to frames, nothing more.

Lockstep: one step per tick, and only for the next tick: a ``SimTick`` one above the last one (or
any, for the first sync a node sees: it joins) steps the model and answers; anything else (a tick
skipped, repeated in a new frame, or going back: a second time master) is counted (``tick``) and
ignored. The master's re-send of a tick is the same frame, dropped as a repeat by the receiver
(:class:`dbc.codec.Receiver`); the node answers it again with the same frames, in case its answer
was what got lost. Real time: ``HIL_Sync`` is not read at all (:meth:`enter_realtime`), the node's
clock is its own: a spoofed sync can neither step it nor keep its inputs from timing out.

Diagnostics: a node with diagnostic ids in the DBC answers a tester (:class:`ecu_emulators.diag.EmulatorDiag`;
as the TCU's, :attr:`EmulatorNode.diag` its ISO-TP link, :attr:`~EmulatorNode.uds` its UDS server and
:attr:`~EmulatorNode.dtcs` its fault memory): its requests are taken before the matrix's checks (ISO-TP, no
E2E, no SecOC), its ISO-TP link runs on each poll while a transfer is under way, and each frame it sends with
a fault bit is a report to its fault memory.
"""
from __future__ import annotations

from typing import Mapping

import can

from dbc.codec import Codec
from dbc.diag.dtc import FaultMemory
from dbc.diag.link import DiagLink
from dbc.diag.uds import UdsServer
from dbc.node import BusNode
from dbc.secoc import KeyRing

from .diag import EmulatorDiag

#: the lockstep tick of the time master
SYNC = "HIL_Sync"


class SeenFrames(BusNode):
    """A node on a lockstep tick: :attr:`seen`, the ids of the frames it took from its bus since the master's
    phase began, valid or not; the master clears it at each phase and ends the phase once the plant and every
    local node have the answers they receive (:mod:`ecu_emulators.lockstep`)."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.seen: set[int] = set()

    def on_frame(self, msg: can.Message) -> None:
        self.seen.add(msg.arbitration_id)
        super().on_frame(msg)


class EmulatorNode(SeenFrames):
    """Base of the ECM, CLUTCH_ACT and EM_INV adapters."""

    NODE = ""

    def __init__(self, bus: can.BusABC, codec: Codec, model, keys: KeyRing | None = None) -> None:
        super().__init__(self.NODE, bus, codec, keys=keys)
        #: the pure model this adapter drives
        self.model = model
        #: the step of its model: the bench's tick, not its messages' cycle times
        self.dt = codec.tick_s
        #: real time: tasks run so far (its step count :attr:`k`, its own clock)
        self.tasks = 0
        self.last_tick: int | None = None
        #: the frames of the last answer to a tick (re-sent, the same bytes, on a re-sent tick)
        self._answer: list[tuple[int, bytes]] = []
        #: its diagnostics (fault memory, UDS server, ISO-TP link), None for a node the DBC gives no diagnostic ids
        self.diagnostics = EmulatorDiag(codec, self.NODE, self.send_message, lambda: self.now) if codec.diagnostics(
            self.NODE) else None
        d = self.diagnostics
        #: as the TCU's (:class:`tcu.bus_io.TcuNode`): the ISO-TP link, the UDS server, the fault memory
        self.diag: DiagLink | None = d.link if d is not None else None
        self.uds: UdsServer | None = d.uds if d is not None else None
        self.dtcs: FaultMemory | None = d.memory if d is not None else None
        self._fault_bits = d.bits if d is not None else {}

    def on_frame(self, msg: can.Message) -> None:
        if self.diag is not None and self.diag.take(msg):  # a tester's request or flow control
            return
        super().on_frame(msg)

    def poll(self) -> int:
        n = super().poll()
        if self.diag is not None and self.diag.busy:
            self.diag.process()
        return n

    def send(self, name: str, values: Mapping[str, float]) -> None:
        super().send(name, values)
        if name in self._fault_bits and self.diagnostics is not None and self.due(name):  # its fault bits as sent
            self.diagnostics.sent(name, values if self.faults is None else self.faults.sent_values(name, values, self.now))

    def enter_realtime(self) -> None:
        """Real time: from now on ``HIL_Sync`` is not read (a frame of the matrix for other nodes)."""
        self.rx.specs.pop(self.codec.by_name[SYNC].frame_id, None)

    def on_message(self, name: str, values: Mapping[str, float], t: float) -> None:
        if name != SYNC:
            self.latest[name] = values
            return
        tick = int(values["SimTick"])
        if self.last_tick is not None and tick != self.last_tick + 1:
            self.rx.counts.tick += 1
            self.rx.per_message[SYNC].tick += 1
            return
        self.last_tick = self.k = tick
        self.now = tick * self.dt
        if self.faults is not None and self.faults.dead(self.now):
            self._answer = []
            return  # a dead ECU neither computes nor answers
        self.step(self.dt)
        self.outbox = []
        self.publish()
        self._answer, self.outbox = self.outbox, None
        if self._fault_bits and self.diagnostics is not None:
            self.diagnostics.end_of_tick()

    def on_repeat(self, name: str) -> None:
        if name == SYNC:
            self.resend(self._answer)

    def task(self, dt: float, now: float) -> None:
        """The real-time task, once a tick: step the model with the latest inputs and transmit what is due."""
        self.now = now
        self.k = self.tasks
        self.tasks += 1
        if self.faults is not None and self.faults.dead(now):
            return
        self.step(dt)
        self.publish()
        if self._fault_bits and self.diagnostics is not None:
            self.diagnostics.end_of_tick()

    def step(self, dt: float) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def publish(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError
