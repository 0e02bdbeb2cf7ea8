"""The bench's listen-only logger node and the plant's truth for the recording."""
from __future__ import annotations

from typing import Callable

import can

from dbc.codec import Codec, Receiver
from dbc.recording import ColumnRecorder

from .plant.adapter import PlantNode
from .summary import Frame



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


def record_plant(rec: ColumnRecorder, plant: PlantNode) -> None:
    """Record the plant's truth and the actuals it integrates with under ``/plant/``."""
    o, u = plant.model.outputs, plant.inputs()
    d = plant.model.params.driveline
    for name in ("omega_e", "omega_c", "omega_w", "T_fc", "theta_cm", "theta_b", "theta_fs", "P_sl", "T_w", "v_kmh"):
        rec.scalar(f"/plant/{name}", o.t, getattr(o, name))
    rec.scalar("/plant/T_e", o.t, u.T_e)
    rec.scalar("/plant/T_m", o.t, u.T_m)
    rec.scalar("/plant/T_m_engine_shaft", o.t, u.T_m * d.r_2 / d.r_1)  # [P19] Figs. 5, 8
    rec.scalar("/plant/x_to_mm", o.t, u.x_to_mm)
    rec.scalar("/plant/locked", o.t, float(o.locked))
