"""``inproc``: a python-can interface for nodes in one process that shares frames instead of copying them.

python-can's ``virtual`` interface gives every receiving bus a ``deepcopy`` of every message and
puts it through a ``queue.Queue``: with the six buses of ``hil-launch`` (four emulators, the TCU,
the bus monitor) that is five deep copies and five locked queue operations a frame, 35 µs, which
was 35 % of the in-process lockstep loop (``benchmarks/bench_loop.py``). This interface copies a
frame once, when it is sent (the sender may reuse its message; the copy's fields are set directly,
not through ``can.Message``'s constructor), and puts that one copy in every other bus's
``collections.deque``; which buses get a frame of an id is worked out once per sender and id (its route,
worked out again when a bus opens, closes or sets its filters). :meth:`InProcessBus.send_frame` takes the
frame's fields and makes that one copy directly (the nodes' transmit path: no message built to be copied). Receivers must treat
received messages as read-only: every receiver on the channel holds the same object (the nodes of this project only read them).

Otherwise it behaves like ``virtual``: buses opened with the same ``channel`` in one process see
each other's frames in send order, never their own (unless ``receive_own_messages``); the frame's
``timestamp`` is the send time (``time.time()``) unless ``preserve_timestamps``. python-can's
acceptance filters (``can_filters``) are applied as a CAN controller does: a frame that does not
pass never reaches the receiver's queue, so ``recv(0)`` does not stop at it as with ``virtual``.
``recv(timeout)`` and ``can.Notifier`` threads work (a blocked ``recv`` is woken by the next frame).
It is registered as python-can's interface ``inproc`` (entry point ``can.interface`` in
``pyproject.toml``), so every command line takes ``-i inproc`` and config files ``interface = inproc``.
"""
from __future__ import annotations

import threading
import time
from collections import deque
from typing import Any

import can
from can.bus import BusABC

__all__ = ["InProcessBus"]

#: the attributes of a ``can.Message`` (its ``__slots__`` in python-can 4.6) that :func:`_copy` sets
_FIELDS = ("arbitration_id", "bitrate_switch", "channel", "data", "dlc", "error_state_indicator", "is_error_frame",
           "is_extended_id", "is_fd", "is_remote_frame", "is_rx", "timestamp")
_new = object.__new__


def _copy_fields(msg: can.Message, timestamp: float, channel: Any) -> can.Message:
    """The received copy of ``msg``: ``can.Message(...)`` with its fields, ``is_rx``, the data in a bytearray of
    its own, set directly (a third of the constructor's time: its keyword handling, per frame)."""
    m = _new(can.Message)
    m.timestamp, m.arbitration_id, m.is_extended_id = timestamp, msg.arbitration_id, msg.is_extended_id
    m.is_remote_frame, m.is_error_frame, m.channel = msg.is_remote_frame, msg.is_error_frame, channel
    m.dlc, m.data, m.is_fd, m.is_rx = msg.dlc, bytearray(msg.data), msg.is_fd, True
    m.bitrate_switch, m.error_state_indicator = msg.bitrate_switch, msg.error_state_indicator
    return m


def _copy_init(msg: can.Message, timestamp: float, channel: Any) -> can.Message:
    return can.Message(timestamp=timestamp, arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                       is_remote_frame=msg.is_remote_frame, is_error_frame=msg.is_error_frame, channel=channel,
                       dlc=msg.dlc, data=bytearray(msg.data), is_fd=msg.is_fd, is_rx=True,
                       bitrate_switch=msg.bitrate_switch, error_state_indicator=msg.error_state_indicator)


#: the direct copy where python-can's Message has exactly these slots, else its constructor
_copy = _copy_fields if set(getattr(can.Message, "__slots__", ())) - {"__weakref__"} == set(_FIELDS) else _copy_init

#: the buses on each channel, in the order they were opened
_channels: dict[Any, list["InProcessBus"]] = {}
_channels_lock = threading.Lock()


def _reroute(peers: list["InProcessBus"]) -> None:
    """Forget every bus's routes on a channel whose buses or filters changed (:meth:`InProcessBus._route`)."""
    for bus in peers:
        bus._routes = {}


class InProcessBus(BusABC):
    """A bus on an in-process channel: frames shared (one copy per send), delivered in order.

    Who receives a frame of an (id, extended) from this bus is worked out once, for the channel's buses and
    their acceptance filters as they are (:meth:`_route`): opening or shutting down a bus on the channel, or
    setting one's filters (``set_filters``), makes every bus on it work its routes out again.

    :param channel: any hashable; buses with the same channel see each other's frames.
    :param receive_own_messages: also deliver this bus's own frames to itself.
    :param preserve_timestamps: keep the sent message's ``timestamp`` instead of the send time.
    """

    def __init__(self, channel: Any = "channel-0", receive_own_messages: bool = False,
                 preserve_timestamps: bool = False, **kwargs: Any) -> None:
        #: (id, extended) -> the buses a frame of it goes to, in the channel's order
        self._routes: dict[tuple[int, bool], tuple[InProcessBus, ...]] = {}
        self._peers: list[InProcessBus] = []
        super().__init__(channel=channel, **kwargs)
        self.channel_id = channel
        self.channel_info = f"in-process bus channel {channel!r}"
        self.receive_own_messages = receive_own_messages
        self.preserve_timestamps = preserve_timestamps
        self._queue: deque[can.Message] = deque()
        self._cond = threading.Condition()
        self._waiting = False
        self._open = True
        with _channels_lock:
            self._peers = _channels.setdefault(channel, [])
            self._peers.append(self)
            _reroute(self._peers)

    def _apply_filters(self, filters: Any) -> None:
        """New acceptance filters (``set_filters``): the channel's routes are worked out again."""
        _reroute(self._peers)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if not self._open:
            raise can.CanOperationError("Cannot operate on a closed bus")
        self._deliver(_copy(msg, msg.timestamp if self.preserve_timestamps else time.time(), self.channel_id))

    def send_frame(self, arbitration_id: int, data: bytes, is_fd: bool, bitrate_switch: bool,
                   timestamp: float) -> None:
        """``send(can.Message(arbitration_id=..., data=data, is_extended_id=False, is_fd=..., bitrate_switch=...,
        timestamp=...))`` without the message the sender would build only to have it copied: the received copy
        is made from these fields at once, the same fields :meth:`send` gives it (the nodes' transmit path,
        :meth:`dbc.node.BusNode._put`)."""
        if _copy is not _copy_fields:  # another python-can's Message: through its constructor
            self.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False, is_fd=is_fd,
                                  bitrate_switch=bitrate_switch, timestamp=timestamp))
            return
        if not self._open:
            raise can.CanOperationError("Cannot operate on a closed bus")
        m = _new(can.Message)
        m.timestamp = timestamp if self.preserve_timestamps else time.time()
        m.arbitration_id, m.is_extended_id, m.is_remote_frame, m.is_error_frame = arbitration_id, False, False, False
        m.channel, m.data = self.channel_id, bytearray(data)
        m.dlc, m.is_fd, m.is_rx, m.bitrate_switch, m.error_state_indicator = len(m.data), is_fd, True, bitrate_switch, False
        self._deliver(m)

    def _deliver(self, shared: can.Message) -> None:
        """Put the one copy ``shared`` in the queue of every bus its route has (:meth:`_route`), waking a waiting one."""
        key = (shared.arbitration_id, shared.is_extended_id)
        route = self._routes.get(key)
        if route is None:
            route = self._routes[key] = self._route(shared)
        for bus in route:
            bus._queue.append(shared)
            if bus._waiting:
                with bus._cond:
                    bus._cond.notify()

    def _route(self, msg: can.Message) -> tuple["InProcessBus", ...]:
        """The buses a frame of ``msg``'s (id, extended) goes to: every other bus on the channel (this one too with
        ``receive_own_messages``) whose acceptance filters pass it (python-can's ``_matches_filters``, a pure
        function of the id and the filters), as a CAN controller applies them."""
        return tuple(bus for bus in self._peers
                     if (bus is not self or self.receive_own_messages)
                     and (bus._filters is None or bus._matches_filters(msg)))

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """The next frame, or ``None`` after ``timeout`` s (``None``: wait for ever).

        A frame that is already waiting is returned at once, and ``recv(0)`` on an empty queue
        returns ``None`` at once, without ``BusABC.recv``'s filter loop and debug log: filters
        were applied when the frame was delivered."""
        if self._open:
            q = self._queue
            if q:
                return q.popleft()
            if timeout is not None and timeout <= 0:
                return None
        return super().recv(timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if not self._open:
            raise can.CanOperationError("Cannot operate on a closed bus")
        q = self._queue
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            if q:
                return q.popleft(), True
            remaining = None if deadline is None else deadline - time.monotonic()
            if remaining is not None and remaining <= 0:
                return None, True
            with self._cond:
                self._waiting = True
                try:
                    self._cond.wait_for(lambda: q or not self._open, remaining)
                finally:
                    self._waiting = False
            if not self._open:
                return None, True

    def shutdown(self) -> None:
        super().shutdown()
        if self._open:
            self._open = False
            with self._cond:
                self._cond.notify_all()
            with _channels_lock:
                self._peers.remove(self)
                _reroute(self._peers)
                if not self._peers:
                    _channels.pop(self.channel_id, None)
