"""A listen-only logger node: every frame to a CAN trace, decoded with the DBC to the recording.

Used by the in-process bench (``hil-launch``) and by ``python -m ecu_emulators --log/--json``:
it is a node of the matrix like any other, only it sends nothing.
"""
from __future__ import annotations

from typing import Callable

import can

from .codec import Codec, Receiver
from .recording import ColumnRecorder
from .summary import Frame

__all__ = ["BusMonitor"]

class BusMonitor:
    """Listen-only: every frame to the CAN trace, decoded with the DBC to the recording and the summary.

    :param clock: the current sim time (the plant's), s; decoded frames are filed under it,
        so the recording is the same on any interface.
    :param keep: keep the decoded frames in :attr:`frames` (for the summary).
    """

    def __init__(self, bus: can.BusABC, codec: Codec, clock: Callable[[], float],
                 recorder: ColumnRecorder | None = None, trace: can.Listener | None = None, keep: bool = True) -> None:
        self.bus = bus
        self.rx = Receiver(codec, codec.by_name)
        self.clock = clock
        self.recorder = recorder
        self.trace = trace
        self.keep = keep
        self.frames: list[Frame] = []

    def on_frame(self, msg: can.Message) -> None:
        if self.trace is not None:
            self.trace.on_message_received(msg)
        if msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
            return
        checked = self.rx.check(msg.arbitration_id, msg.data)
        if checked is not None:
            t = self.clock()
            if self.keep:
                self.frames.append((t, checked[0], checked[1]))
            if self.recorder is not None:
                self.recorder.signals(t, checked[0], checked[1])

    def poll(self) -> int:
        n = 0
        while (msg := self.bus.recv(0.0)) is not None:
            self.on_frame(msg)
            n += 1
        return n
