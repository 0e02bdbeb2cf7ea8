"""A node of the communication matrix on a python-can bus.

:class:`BusNode` is the thin layer every ECU (emulated or the TCU) shares: it drains
its bus, drops its own echoes (``udp_multicast`` hears itself), ignores frames of the
matrix meant for other nodes, checks the rest with :class:`dbc.codec.Receiver` and
hands valid signals to :meth:`BusNode.on_message`; :meth:`BusNode.send` encodes with
E2E protection. A node never raises on what it receives: every frame is counted.
"""
from __future__ import annotations

from typing import Iterable, Mapping

import can

from .codec import Codec, Receiver, Transmitter

__all__ = ["BusNode"]


class BusNode:
    """One ECU's view of the bus: what it receives (checked) and what it sends (protected).

    :param name: the node's name in the DBC (``BU_``), e.g. ``"ECM"``.
    :param rx_names: messages to receive; default: those whose receivers list ``name``.
    :param tx_names: messages to send; default: those ``name`` is the sender of.
    """

    def __init__(self, name: str, bus: can.BusABC, codec: Codec,
                 rx_names: Iterable[str] | None = None, tx_names: Iterable[str] | None = None) -> None:
        self.name = name
        self.bus = bus
        self.codec = codec
        rx = list(rx_names) if rx_names is not None else [s.name for s in codec.received_by(name)]
        tx = list(tx_names) if tx_names is not None else [s.name for s in codec.sent_by(name)]
        self.rx = Receiver(codec, rx)
        self.tx = Transmitter(codec, tx)
        self._own_ids = {codec.by_name[n].frame_id for n in tx}
        self._matrix_ids = set(codec.by_id)
        #: frames dropped unread that are not errors: the matrix's frames for other nodes, our
        #: own ids (echoes), error and remote frames
        self.ignored = 0
        #: the node's clock, s: stamped on transmitted frames and the time base of receive
        #: timeouts (sim time in lockstep, task time in real time)
        self.now = 0.0
        #: optional transmit-side fault injector: ``frames(tx, name, values, now) -> [(id, data)]``
        self.faults = None
        #: the latest valid signals of each received message (stale once it times out)
        self.latest: dict[str, Mapping[str, float]] = {}

    def signal(self, message: str, signal: str, default: float) -> float:
        """The latest valid value of ``message.signal``, or ``default`` before the first one."""
        values = self.latest.get(message)
        return default if values is None else values[signal]

    def fresh(self, message: str) -> bool:
        """A valid ``message`` arrived within its timeout (``RxTimeoutCycles`` cycles) on this node's clock."""
        return not self.rx.timed_out(message, self.now)

    # -- receive -----------------------------------------------------------------------------
    def on_message(self, name: str, values: Mapping[str, float], t: float) -> None:
        """Called with every valid received message, ``t`` on the node's clock; override in the adapter."""

    def on_frame(self, msg: can.Message) -> None:
        """Check one received frame and dispatch it; never raises on bad content."""
        fid = msg.arbitration_id
        if msg.is_error_frame or msg.is_remote_frame:
            self.ignored += 1
            return
        if msg.is_extended_id:
            self.rx.counts.unknown_id += 1
            return
        if fid in self._own_ids:
            self.ignored += 1  # our own echo (udp_multicast hears itself) or a spoof of our id
            return
        if fid not in self.rx.specs:
            if fid in self._matrix_ids:
                self.ignored += 1
            else:
                self.rx.counts.unknown_id += 1
            return
        checked = self.rx.check(fid, msg.data, self.now)
        if checked is not None:
            self.on_message(checked[0], checked[1], self.now)

    def poll(self) -> int:
        """Handle every frame already waiting on the bus; return how many there were."""
        n = 0
        recv = self.bus.recv
        while (msg := recv(0.0)) is not None:
            self.on_frame(msg)
            n += 1
        return n

    # -- transmit ----------------------------------------------------------------------------
    def send(self, name: str, values: Mapping[str, float]) -> None:
        """Encode ``name`` (counter, CRC, values clipped to range) and put it on the bus.

        With a fault injector attached (:attr:`faults`, the emulators' test harness), the
        injector decides what actually goes out: nothing, a corrupted or a delayed frame.
        """
        if self.faults is None:
            frames = (self.tx.encode(name, values),)
        else:
            frames = self.faults.frames(self.tx, name, values, self.now)
        for fid, data in frames:
            self.bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False, timestamp=self.now))
