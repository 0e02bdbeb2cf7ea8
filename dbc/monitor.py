"""A listen-only logger node: every frame to a CAN trace, decoded with the DBC to the recording.

Used by the in-process bench (``hil-launch``) and by ``python -m ecu_emulators --log/--json``:
it is a node of the matrix like any other, only it sends nothing. With SecOC keys it checks the
authenticator of every secured frame, so what it records is what an ECU would have accepted; being
listen-only it never asks for freshness, it takes the first authentic sync of each message it hears
(``trust_first_sync``, :mod:`dbc.secoc`).
"""
from __future__ import annotations

import time
from typing import Callable, Iterable

import can

from .codec import Codec, Receiver
from .node import dispatch_waiting, frame_fault
from .recording import ColumnRecorder
from .secoc import KeyRing, SecOC
from .summary import Frame

__all__ = ["BusMonitor", "CanTrace", "TRACE_CHANNEL"]

#: the channel every frame of a trace is written on: python-can's writers take the number from the
#: name's trailing digits (``can0`` -> channel 1 in .blf/.asc/.trc, ``can0`` in .log), so a trace's
#: channel never depends on the bus it was heard on (a virtual channel's random name, a multicast group)
TRACE_CHANNEL = "can0"


class CanTrace:
    """A CAN trace by python-can's own writer for the file's extension (``can.Logger``).

    :param simulated_time: ``False`` keeps each frame's own timestamp (real time: when it arrived);
        ``True`` stamps each frame ``epoch + t`` with ``t`` the simulated time it was heard at (lockstep
        and in-process runs, on any interface) and :attr:`epoch` the wall clock once the writer is open,
        so replaying the trace takes the simulated time and the file's start time (MF4's header, which
        python-can's writer takes from the clock as it opens; BLF's, from the first frame) is at or
        before the first frame.
    """

    def __init__(self, path: str, simulated_time: bool = False) -> None:
        self.writer = can.Logger(path)
        self.path = path
        self.epoch: float | None = time.time() if simulated_time else None

    def write(self, msg: can.Message, t: float) -> None:
        """Write one frame heard at simulated time ``t`` (s); ``msg`` is not changed (it may be shared)."""
        self.writer.on_message_received(can.Message(
            timestamp=msg.timestamp if self.epoch is None else self.epoch + t,
            arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
            is_remote_frame=msg.is_remote_frame, is_error_frame=msg.is_error_frame, channel=TRACE_CHANNEL,
            dlc=msg.dlc, data=msg.data, is_fd=msg.is_fd, is_rx=msg.is_rx, bitrate_switch=msg.bitrate_switch,
            error_state_indicator=msg.error_state_indicator, check=False))

    def flush(self) -> None:
        """Put what is written so far into the file, so a killed process leaves a readable trace up to
        here. BLF keeps frames in a container buffer (python-can's ``BLFWriter`` writes it in its
        private ``_flush``; no public call does); MF4 is only written at :meth:`stop` (asammdf)."""
        w = self.writer
        if isinstance(w, can.MF4Writer):
            return
        if isinstance(w, can.BLFWriter):
            w._flush()
        f = getattr(w, "file", None)
        if f is not None and not f.closed:
            f.flush()

    def stop(self) -> None:
        """Close the file (the format's end block, MF4's whole content)."""
        self.writer.stop()

class BusMonitor:
    """Listen-only: every frame to the CAN trace, decoded with the DBC to the recording and the summary.

    :param clock: the current sim time (the plant's), s; decoded frames are filed under it,
        so the recording is the same on any interface.
    :param keep: keep the decoded frames in :attr:`frames` (for the summary).
    :param messages: decode only these (the others are counted as unknown, unread); default every one.
    """

    def __init__(self, bus: can.BusABC, codec: Codec, clock: Callable[[], float],
                 recorder: ColumnRecorder | None = None, trace: CanTrace | None = None, keep: bool = True,
                 keys: KeyRing | None = None, messages: Iterable[str] | None = None) -> None:
        self.bus = bus
        wanted = None if messages is None else set(messages)
        matrix = [s for s in codec.by_name.values() if s.management is None and (wanted is None or s.name in wanted)]
        self.secoc = (SecOC(codec, keys, "MONITOR", (), matrix, trust_first_sync=True) if keys is not None else None)
        self.rx = Receiver(codec, [s.name for s in matrix], secoc=self.secoc)
        self._syncs = {s.frame_id for s in codec.by_name.values() if s.management == "FvSync"}
        self.clock = clock
        self.recorder = recorder
        self.trace = trace
        self.keep = keep
        self.frames: list[Frame] = []

    def on_frame(self, msg: can.Message) -> None:
        fault = frame_fault(msg)
        if fault is not None:  # not a valid CAN frame: counted, and kept out of the trace (python-can's writers
            setattr(self.rx.counts, fault, getattr(self.rx.counts, fault) + 1)  # cannot encode it)
            return
        t = self.clock()
        if self.trace is not None:
            try:
                self.trace.write(msg, t)
            except Exception:  # a writer that cannot take a frame: counted, the monitor lives on
                self.rx.counts.undecodable += 1
        if msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
            return
        if msg.arbitration_id in self._syncs:
            if self.secoc is not None:
                self.secoc.on_sync(msg.arbitration_id, bytes(msg.data))
            return
        checked = self.rx.check(msg.arbitration_id, msg.data, 0.0, msg.is_fd)
        if checked is not None:
            if self.keep:
                self.frames.append((t, checked[0], checked[1]))
            if self.recorder is not None:
                self.recorder.signals(t, checked[0], checked[1])

    def poll(self) -> int:
        return dispatch_waiting(self.bus, self.rx.counts, self.on_frame)
