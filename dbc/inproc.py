"""``inproc``: a python-can interface for nodes in one process that shares frames instead of copying them.

python-can's ``virtual`` interface gives every receiving bus a ``deepcopy`` of every message and
puts it through a ``queue.Queue``: with the six buses of ``hil-launch`` (four emulators, the TCU,
the bus monitor) that is five deep copies and five locked queue operations a frame, 35 µs, which
was 35 % of the in-process lockstep loop (``benchmarks/bench_loop.py``). This interface copies a
frame once, when it is sent (the sender may reuse its message; the copy's fields are set directly,
not through ``can.Message``'s constructor), and puts that one copy in every other bus's
``collections.deque``; a receiver's acceptance filters are worked out once per id. Receivers must treat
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


class InProcessBus(BusABC):
    """A bus on an in-process channel: frames shared (one copy per send), delivered in order.

    :param channel: any hashable; buses with the same channel see each other's frames.
    :param receive_own_messages: also deliver this bus's own frames to itself.
    :param preserve_timestamps: keep the sent message's ``timestamp`` instead of the send time.
    """

    def __init__(self, channel: Any = "channel-0", receive_own_messages: bool = False,
                 preserve_timestamps: bool = False, **kwargs: Any) -> None:
        super().__init__(channel=channel, **kwargs)
        self.channel_id = channel
        self.channel_info = f"in-process bus channel {channel!r}"
        self.receive_own_messages = receive_own_messages
        self.preserve_timestamps = preserve_timestamps
        self._queue: deque[can.Message] = deque()
        #: (id, extended) -> the acceptance filters' verdict, for the filters object it was worked out for
        self._accepts: dict[tuple[int, bool], bool] = {}
        self._accepts_for: object = None
        self._cond = threading.Condition()
        self._waiting = False
        self._open = True
        with _channels_lock:
            self._peers = _channels.setdefault(channel, [])
            self._peers.append(self)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if not self._open:
            raise can.CanOperationError("Cannot operate on a closed bus")
        shared = _copy(msg, msg.timestamp if self.preserve_timestamps else time.time(), self.channel_id)
        key = (shared.arbitration_id, shared.is_extended_id)
        for bus in self._peers:
            if bus is self and not self.receive_own_messages:
                continue
            if bus._filters is not None and not bus._accepts_frame(key, shared):
                continue  # the receiver's acceptance filter, as a CAN controller applies it
            bus._queue.append(shared)
            if bus._waiting:
                with bus._cond:
                    bus._cond.notify()

    def _accepts_frame(self, key: tuple[int, bool], msg: can.Message) -> bool:
        """python-can's ``_matches_filters(msg)``, worked out once per (id, extended) for the current filters
        (a pure function of those, and ``set_filters`` replaces the filters object)."""
        if self._accepts_for is not self._filters:
            self._accepts, self._accepts_for = {}, self._filters
        ok = self._accepts.get(key)
        if ok is None:
            ok = self._accepts[key] = self._matches_filters(msg)
        return ok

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
                if not self._peers:
                    _channels.pop(self.channel_id, None)
