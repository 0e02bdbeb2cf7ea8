"""The bus adapter shared by the emulated actuator ECUs (engine ECU, clutch actuator, inverter).

An :class:`EmulatorNode` keeps the latest valid signals of each message it receives
and runs its model's 10 ms task either on the plant's ``HIL_Sync`` tick (lockstep:
one step per new ``SimTick``, a repeated tick is only answered again) or from a
wall-clock scheduler (real time, :meth:`task`). The subclasses map signals to the
model's inputs and its outputs to frames, nothing more.
"""
from __future__ import annotations

from typing import Mapping

import can

from dbc.codec import Codec
from dbc.node import BusNode


class EmulatorNode(BusNode):
    """Base of the ECM, CLUTCH_ACT and EM_INV adapters."""

    NODE = ""

    def __init__(self, bus: can.BusABC, codec: Codec, model) -> None:
        super().__init__(self.NODE, bus, codec)
        #: the pure model this adapter drives
        self.model = model
        self.dt = codec.period_s(self.NODE)
        self.last_tick: int | None = None

    def on_message(self, name: str, values: Mapping[str, float], t: float) -> None:
        if name == "HIL_Sync":
            tick = int(values["SimTick"])
            self.now = tick * self.dt
            if self.faults is not None and self.faults.dead(self.now):
                return  # a dead ECU neither computes nor answers
            if tick != self.last_tick:
                self.last_tick = tick
                self.step(self.dt)
            self.publish()
        else:
            self.latest[name] = values

    def task(self, dt: float, now: float) -> None:
        """The real-time 10 ms task: step the model with the latest inputs and transmit."""
        self.now = now
        if self.faults is not None and self.faults.dead(now):
            return
        self.step(dt)
        self.publish()

    def step(self, dt: float) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def publish(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError
