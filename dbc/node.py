"""A node of the communication matrix on a python-can bus.

:class:`BusNode` is the thin layer every ECU (emulated or the TCU) shares: it drains its bus
(:func:`receive`: an interface that raises on what it received, as ``udp_multicast`` does on a
malformed datagram, costs a count, never the node), drops what is not a valid CAN frame
(:func:`frame_fault`), tells its own echoes (``udp_multicast`` hears itself) from a masquerade (a
frame on an id only it sends that it did not send), ignores frames of the matrix meant for other
nodes, answers the SecOC freshness protocol (:mod:`dbc.secoc`), checks the rest with
:class:`dbc.codec.Receiver` and hands valid signals to :meth:`BusNode.on_message`;
:meth:`BusNode.send` encodes with E2E protection and, secured messages with SecOC on, the
authenticator. A node never raises on what it receives: every frame is counted.
"""
from __future__ import annotations

from typing import Callable, Iterable, Iterator, Mapping, Protocol

import can
from can.interfaces.udp_multicast import UdpMulticastBus
from can.interfaces.virtual import VirtualBus
from can.typechecking import CanFilter

from .codec import MAX_COUNTER_DELTA, Codec, Receiver, RxCounters, Transmitter, profile2_crc
from .inproc import InProcessBus
from .secoc import KeyRing, SecOC

__all__ = ["BusNode", "frame_fault", "receive", "drain", "dispatch_waiting", "acceptance_filters", "SECURITY_EVENTS",
           "SOFTWARE_FILTERED"]

#: frames a node keeps of each id it sends, to recognise their echoes on a bus that hears itself
#: (udp_multicast returns them late, after a burst: the freshness syncs answering several challenges
#: at once). A copy of one of them is taken for its echo once; a second copy, or a copy of an older
#: frame, is a masquerade. On a bus that does not hear itself every frame on an own id is one.
ECHOES = 64
#: receive errors in a row after which a poll gives up until the next one (a bus that is gone)
MAX_RECV_ERRORS = 64
#: the drop kinds (:data:`dbc.codec.REJECT_KINDS`) that are security events: a frame that failed
#: verification (format, length, authenticator, freshness, E2E, range) or a masquerade. Not: an id foreign
#: to the matrix (any bus carries those), a secured frame before its freshness is known (``unsynced``)
SECURITY_EVENTS = frozenset(("bad_id", "dlc", "fd", "masquerade", "auth", "replay", "crc", "counter", "range",
                             "undecodable", "tick"))
#: interfaces on which python-can filters in software, inside ``recv``: there an acceptance filter buys
#: nothing over the node's own id check, and it makes ``recv(0)`` return ``None`` at the first filtered
#: frame although more are queued (inproc filters on delivery, socketcan in the kernel)
SOFTWARE_FILTERED = frozenset({"virtual", "udp_multicast"})
_SOFTWARE_FILTERED_BUSES = (VirtualBus, UdpMulticastBus)


def acceptance_filters(codec: Codec, rx_names: Iterable[str], tx_names: Iterable[str]) -> list[CanFilter]:
    """python-can ``can_filters`` that pass exactly what a node must see, as its CAN controller's
    acceptance filter: the messages it receives, its own ids (a frame there it did not send is a
    masquerade) and every SecOC management frame (the freshness challenge and syncs); not the matrix's
    frames for other nodes, ``HIL_*`` or ids foreign to the matrix."""
    names = dict.fromkeys([*rx_names, *tx_names, *(s.name for s in codec.by_name.values() if s.management)])
    return [{"can_id": codec.by_name[n].frame_id, "can_mask": 0x7FF, "extended": False} for n in names]


def frame_fault(msg: can.Message) -> str | None:
    """Why ``msg`` is not a valid CAN frame (a :class:`~dbc.codec.RxCounters` kind), or ``None``.

    ``bad_id``: an id outside 0..0x7FF (standard) or 0..0x1FFFFFFF (extended); ``dlc``: the DLC is
    not the data's length, or a classic frame carries more than 8 bytes (an FD one more than 64);
    ``fd``: bit-rate switch or error state indicator on a classic frame. python-can's ``virtual``
    bus delivers such frames as they were sent, its ``udp_multicast`` refuses them in ``recv``.
    """
    fid, n = msg.arbitration_id, len(msg.data)
    if msg.is_fd:
        if msg.dlc == n <= 64 and type(fid) is int and 0 <= fid <= (0x1FFFFFFF if msg.is_extended_id else 0x7FF):
            return None  # the common case first: one test per condition
    elif (msg.dlc == n <= 8 and type(fid) is int and 0 <= fid <= (0x1FFFFFFF if msg.is_extended_id else 0x7FF)
          and not (msg.bitrate_switch or msg.error_state_indicator)):
        return None
    if not isinstance(fid, int) or not 0 <= fid <= (0x1FFFFFFF if msg.is_extended_id else 0x7FF):
        return "bad_id"
    if msg.dlc != n or n > (64 if msg.is_fd else 8):
        return "dlc"
    return "fd"


def receive(bus: can.BusABC, timeout: float | None, counts: RxCounters) -> can.Message | None:
    """``bus.recv(timeout)`` that never raises: what the interface could not make a frame of (python-can's
    ``udp_multicast`` raises ``CanOperationError`` on a malformed datagram, after reading it) is
    counted as ``undecodable`` and ``None`` returned."""
    try:
        return bus.recv(timeout)
    except Exception:  # any interface, any reason: the node lives on
        counts.undecodable += 1
        return None


def drain(bus: can.BusABC, counts: RxCounters) -> Iterator[can.Message]:
    """Every frame already waiting on ``bus`` (``recv(0)`` until empty), errors counted as in :func:`receive`
    and skipped (:data:`MAX_RECV_ERRORS` in a row end it: a bus that is gone)."""
    errors = 0
    recv = bus.recv
    while True:
        try:
            msg = recv(0.0)
        except Exception:  # see receive()
            counts.undecodable += 1
            errors += 1
            if errors >= MAX_RECV_ERRORS:
                return
            continue
        if msg is None:
            return
        errors = 0
        yield msg


def dispatch_waiting(bus: can.BusABC, counts: RxCounters, on_frame: Callable[[can.Message], object]) -> int:
    """``on_frame`` of every frame already waiting on ``bus`` (:func:`drain`); how many there were. On an open
    ``inproc`` bus straight from its queue (what its ``recv(0)`` pops, which never raises there): no generator
    step and no ``recv`` call a frame, the same frames in the same order."""
    n = 0
    if type(bus) is InProcessBus:
        q = bus._queue
        while q and bus._open:
            on_frame(q.popleft())
            n += 1
        if bus._open:
            return n
    for msg in drain(bus, counts):  # any other interface, and a closed inproc bus (recv's errors counted)
        on_frame(msg)
        n += 1
    return n


class FaultInjection(Protocol):
    """A transmit-side fault injector a node may carry (:attr:`BusNode.faults`: the emulators' test harness,
    :class:`ecu_emulators.faults.FaultInjector`)."""

    def frames(self, tx: Transmitter, name: str, values: Mapping[str, float], t: float) -> list[tuple[int, bytes]]:
        """What goes on the bus for one transmission of ``name`` at time ``t``: 0, 1 or more frames."""
        ...

    def dead(self, t: float) -> bool:
        """The node is dead at ``t``: it neither computes nor sends."""
        ...

    def silenced(self, message: str, t: float) -> bool:
        """``message`` will not be taken at ``t`` (dropped, delayed, corrupted or its sender dead)."""
        ...

    def sent_values(self, name: str, values: Mapping[str, float], t: float) -> Mapping[str, float]:
        """The signals of ``name`` as they went out at ``t`` (``values`` as the active faults changed them)."""
        ...


class BusNode:
    """One ECU's view of the bus: what it receives (checked) and what it sends (protected).

    :param name: the node's name in the DBC (``BU_``), e.g. ``"ECM"``.
    :param rx_names: messages to receive; default: those whose receivers list ``name``.
    :param tx_names: messages to send; default: those ``name`` is the sender of.
    :param keys: SecOC keys; ``None``: a bus without SecOC (secured messages as their authentic
        PDU alone, classic frames).
    """

    def __init__(self, name: str, bus: can.BusABC, codec: Codec,
                 rx_names: Iterable[str] | None = None, tx_names: Iterable[str] | None = None,
                 keys: KeyRing | None = None) -> None:
        self.name = name
        self.bus = bus
        self.codec = codec
        rx = list(rx_names) if rx_names is not None else [s.name for s in codec.received_by(name)]
        tx = list(tx_names) if tx_names is not None else [s.name for s in codec.sent_by(name)]
        #: the node's SecOC layer (freshness values, the sync protocol), ``None`` without SecOC
        self.secoc = (SecOC(codec, keys, name, [codec.by_name[n] for n in tx], [codec.by_name[n] for n in rx])
                      if keys is not None else None)
        self.rx = Receiver(codec, rx, secoc=self.secoc)
        self.tx = Transmitter(codec, tx, secoc=self.secoc)
        #: ids only this node sends: its messages and its freshness syncs
        self._own = {codec.by_name[n].frame_id: n for n in tx}
        if self.secoc is not None and self.secoc.own_sync is not None:
            self._own[self.secoc.own_sync.frame_id] = self.secoc.own_sync.name
        #: on a bus that hears itself: the last frames sent on each own id and how many copies of each
        #: (insertion order: the oldest first)
        hears_itself = isinstance(bus, UdpMulticastBus) or bool(getattr(bus, "receive_own_messages", False))
        self._sent: dict[int, dict[bytes, int]] = {fid: {} for fid in self._own} if hears_itself else {}
        self._matrix_ids = set(codec.by_id)
        self._management = {s.frame_id: s.management for s in codec.by_name.values() if s.management}
        #: (is_fd, bitrate_switch) of every id this node puts on the bus, with its SecOC setting
        self._format = {s.frame_id: (s.wire(self.secoc is not None)[1], s.brs) for s in codec.by_name.values()}
        #: frames dropped unread that are not errors: the matrix's frames for other nodes, our
        #: own echoes, error and remote frames
        self.ignored = 0
        #: masquerades by message: a frame on one of our ids that we did not send
        self.masquerades: dict[str, int] = {}
        #: the node's clock when each message was last masqueraded, s
        self.masquerade_t: dict[str, float] = {}
        #: the node's clock, s: stamped on transmitted frames and the time base of receive
        #: timeouts (sim time in lockstep, task time in real time)
        self.now = 0.0
        #: the node's step on the bench's tick (:attr:`dbc.codec.Codec.tick_s`), for a node that steps on it
        #: (the emulators): a message is sent only at the steps it is due (:meth:`due`); ``None`` (the TCU,
        #: stepped by its trigger frame at its own period): every message it is asked to send
        self.k: int | None = None
        #: ticks between two frames of each message it sends (:meth:`dbc.codec.Codec.every`)
        self._every = {n: codec.every(n) for n in tx}
        #: optional transmit-side fault injector: ``frames(tx, name, values, now) -> [(id, data)]``
        self.faults: FaultInjection | None = None
        #: when a list, every frame put on the bus is also appended to it, ``(id, data)`` (a re-send is the same bytes)
        self.outbox: list[tuple[int, bytes]] | None = None
        #: the latest valid signals of each received message (stale once it times out)
        self.latest: dict[str, Mapping[str, float]] = {}
        #: security events (:data:`SECURITY_EVENTS`) by (frame id, kind), and in all
        self.events: dict[tuple[int, str], int] = {}
        self.event_count = 0
        #: the kind of the last security event ("" before the first)
        self.last_event = ""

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

    def on_repeat(self, name: str) -> None:
        """Called when a re-send of the last valid ``name`` (the same bytes) was dropped; override to act."""

    def on_masquerade(self, name: str) -> None:
        """Called when a frame on ``name``'s id arrived that this node did not send; the count and time
        are kept (:attr:`masquerades`, :attr:`masquerade_t`); override to react."""

    def on_frame(self, msg: can.Message) -> None:
        """Check one received frame and dispatch it; never raises on bad content."""
        if msg.is_error_frame or msg.is_remote_frame:
            self.ignored += 1
            return
        rx = self.rx
        fid = msg.arbitration_id
        n = len(msg.data)
        if msg.is_fd:
            valid = msg.dlc == n <= 64 and type(fid) is int and 0 <= fid <= 0x7FF  # the common cases, inline
        else:
            valid = (msg.dlc == n <= 8 and type(fid) is int and 0 <= fid <= 0x7FF
                     and not (msg.bitrate_switch or msg.error_state_indicator))
        if not valid or msg.is_extended_id:
            fault = frame_fault(msg)  # which fault (or a valid extended frame)
            if fault is not None:
                setattr(rx.counts, fault, getattr(rx.counts, fault) + 1)
                self._event(fid, fault)
                return
            if msg.is_extended_id:
                rx.counts.unknown_id += 1
                return
        own = self._own.get(fid)
        if own is not None:
            self._own_id(fid, own, bytes(msg.data), msg.is_fd)
            return
        if fid not in rx.specs:
            role = self._management.get(fid)
            if role is not None and self.secoc is not None:
                self._management_frame(fid, role, bytes(msg.data))
            elif fid in self._matrix_ids:
                self.ignored += 1
            else:
                rx.counts.unknown_id += 1
            return
        checked = rx.check(fid, msg.data, self.now, msg.is_fd)
        if checked is not None:
            self.on_message(checked[0], checked[1], self.now)
            return
        why = rx.rejected
        if why == "repeat":
            self.on_repeat(rx.specs[fid].name)
            return
        if why in SECURITY_EVENTS:
            self._event(fid, why)
        # no freshness yet, or lost track of it (frames fail authentication and none has passed within the
        # message's timeout: not while the sender's frames get through, whatever else fails): ask (paced)
        if self.secoc is not None and (why == "unsynced" or (why == "auth" and rx.timed_out(rx.specs[fid].name,
                                                                                           self.now))):
            for frame in self.secoc.challenge():
                self._put(*frame)

    def security_events(self) -> dict[tuple[str, str], int]:
        """:attr:`events` by (message name, or the id in hex for one outside the matrix, kind)."""
        by_id = self.codec.by_id
        return {(by_id[fid].name if fid in by_id else f"0x{fid:03X}", kind): n for (fid, kind), n in self.events.items()}

    def _event(self, fid: int, kind: str) -> None:
        """Count one security event: a frame on ``fid`` dropped for ``kind`` (:data:`SECURITY_EVENTS`)."""
        key = (fid, kind)
        self.events[key] = self.events.get(key, 0) + 1
        self.event_count += 1
        self.last_event = kind

    def _own_id(self, fid: int, name: str, data: bytes, is_fd: bool) -> None:
        sent = self._sent.get(fid)
        copies = sent.get(data) if sent else None
        if sent and copies:  # our own echo (udp_multicast hears itself): each frame sent excuses one copy of itself
            if copies == 1:
                del sent[data]
            else:
                sent[data] = copies - 1
            self.ignored += 1
            return
        kind = self._own_kind(fid, name, data, is_fd)
        counts = self.rx.counts
        setattr(counts, kind, getattr(counts, kind) + 1)
        self._event(fid, kind)
        if kind != "masquerade":
            return  # a frame no receiver of ours takes: forged, malformed, or our own played again
        self.masquerades[name] = self.masquerades.get(name, 0) + 1
        self.masquerade_t[name] = self.now
        self.on_masquerade(name)

    def _own_kind(self, fid: int, name: str, data: bytes, is_fd: bool) -> str:
        """What a frame on one of our ids that we did not send is: ``"masquerade"`` when our receivers would
        take it (with SecOC: authentic and fresh, a holder of our key, :attr:`dbc.secoc.SecOC.rival`; without:
        of the right format with a valid CRC and an alive counter 1..MAX_COUNTER_DELTA after our last frame's),
        else why they would not (``fd``, ``dlc``, ``auth``, ``replay``, ``crc``, ``counter``): those move
        nothing."""
        spec = self.codec.by_name[name]
        secoc = self.secoc
        if spec.management == "FvSync":  # only with SecOC: ours are the only management ids we own
            assert secoc is not None
            outcome = secoc.on_sync(fid, data)
            return "masquerade" if outcome == "rival" else outcome if outcome in ("auth", "replay") else "auth"
        length, fd = spec.wire(secoc is not None)
        if is_fd != fd:
            return "fd"
        if len(data) != length:
            return "dlc"
        if secoc is not None and spec.secoc is not None:
            return "masquerade" if secoc.fresh_own(name, data) else "auth"
        if spec.data_id is not None:  # without SecOC: what E2E lets through, after the frame we sent last
            if data[0] != profile2_crc(data, spec.data_ids[data[1] & 0xF]):
                return "crc"
            if not 1 <= ((data[1] & 0xF) - self.tx.counters.get(name, 0) + 1) & 0xF <= MAX_COUNTER_DELTA:
                return "counter"
        return "masquerade"

    def _management_frame(self, fid: int, role: str, data: bytes) -> None:
        secoc = self.secoc
        assert secoc is not None  # management frames are handled with SecOC on only
        if role == "Challenge":
            outcome, frames = secoc.on_challenge(data)
            for frame in frames:
                self._put(*frame)
        else:
            outcome = secoc.on_sync(fid, data)
        if outcome in ("auth", "replay"):
            setattr(self.rx.counts, outcome, getattr(self.rx.counts, outcome) + 1)
            self._event(fid, outcome)
        else:
            self.rx.counts.secoc += 1

    def filter_bus(self) -> None:
        """Set the bus's acceptance filter to :func:`acceptance_filters` of this node (and its diagnostic
        requests, physical and functional, for a node that answers a tester), where the interface
        filters before the node (inproc on delivery, socketcan in the kernel, a vendor's CAN controller):
        the frames for other nodes (on the default bench two in three of a node's frames) are not copied
        to it at all. Not on :data:`SOFTWARE_FILTERED` interfaces."""
        if not isinstance(self.bus, _SOFTWARE_FILTERED_BUSES):
            diag = [s.name for role, s in self.codec.diagnostics(self.name).items() if role != "Response"]
            self.bus.set_filters(acceptance_filters(self.codec, [*(s.name for s in self.rx.specs.values()), *diag],
                                                    list(self._own.values())))

    def recv(self, timeout: float | None) -> can.Message | None:
        """One frame from the bus within ``timeout`` s, or ``None`` (see :func:`receive`)."""
        return receive(self.bus, timeout, self.rx.counts)

    def poll(self) -> int:
        """Handle every frame already waiting on the bus; return how many there were."""
        return dispatch_waiting(self.bus, self.rx.counts, self.on_frame)

    # -- transmit ----------------------------------------------------------------------------
    def due(self, name: str) -> bool:
        """``name`` is due at this node's step :attr:`k`: every :meth:`~dbc.codec.Codec.every` ticks from
        tick 0 (always, for a node without a step count)."""
        return self.k is None or self.k % self._every[name] == 0

    def send(self, name: str, values: Mapping[str, float]) -> None:
        """Encode ``name`` (counter, CRC, values clipped to range; SecOC) and put it on the bus, if it is
        due at this step (:meth:`due`: each message on its own cycle time; else nothing).

        With a fault injector attached (:attr:`faults`, the emulators' test harness), the
        injector decides what actually goes out: nothing, a corrupted or a delayed frame.
        """
        if self.k is not None and self.k % self._every[name]:
            return
        if self.faults is None:
            self._put(*self.tx.encode(name, values))
        else:
            for fid, data in self.faults.frames(self.tx, name, values, self.now):
                self._put(fid, data)

    def resend(self, frames: Iterable[tuple[int, bytes]]) -> None:
        """Put ``frames`` (from :attr:`outbox`) on the bus again, the same bytes: a re-send, which a
        receiver that has them drops and a receiver that missed them takes."""
        for fid, data in frames:
            self._put(fid, data)

    def announce(self) -> None:
        """SecOC at start-up: the freshness of what this node sends, unasked (for receivers that kept
        theirs across its restart), a challenge for what it receives, and a question to its receivers
        for the freshness they hold of what it sends (a restart with the clock gone back)."""
        if self.secoc is None:
            return
        for frame in self.secoc.sync_frames(0) + self.secoc.challenge(paced=False) + self.secoc.ask_receivers():
            self._put(*frame)

    def send_message(self, msg: can.Message) -> None:
        """Put a frame built outside the matrix on the bus (a diagnostic response: ISO-TP, no E2E, no SecOC),
        stamped with the node's time."""
        msg.timestamp = self.now
        self.bus.send(msg)

    def _put(self, fid: int, data: bytes) -> None:
        fd, brs = self._format[fid]
        bus = self.bus
        send_frame = getattr(bus, "send_frame", None)
        if send_frame is not None:  # inproc: the received copy made from the fields, no message built to be copied
            send_frame(fid, data, fd, fd and brs, self.now)
        else:
            bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False, is_fd=fd,
                                 bitrate_switch=fd and brs, timestamp=self.now))
        sent = self._sent.get(fid)
        if sent is not None:
            sent[data] = sent.pop(data, 0) + 1  # the same bytes again (a re-send): one more copy excused
            if len(sent) > ECHOES:
                del sent[next(iter(sent))]
        if self.outbox is not None:
            self.outbox.append((fid, data))
