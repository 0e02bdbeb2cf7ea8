"""Clutch actuator on the bus: ``TCU_ClutchRequest`` in, ``CLU_Status`` out."""
from __future__ import annotations

from ..emulator import EmulatorNode
from .model import ClutchActuator


class ClutchActuatorNode(EmulatorNode):
    model: ClutchActuator
    NODE = "CLUTCH_ACT"

    #: time since the last valid request (or power-up), s
    lost_s = 0.0

    def step(self, dt: float) -> None:
        # before the first request, and when the request is lost: held, then opened slowly (the model's
        # command_lost, the vehicle file's [clutch_actuator] hold_s and open_rate)
        if self.fresh("TCU_ClutchRequest"):
            self.lost_s = 0.0
            self.model.step(dt, self.signal("TCU_ClutchRequest", "ThrowoutPosRequest", self.model.x_to_mm))
        else:
            self.lost_s += dt
            self.model.command_lost(dt, self.lost_s)

    def publish(self) -> None:
        self.send("CLU_Status", {"ThrowoutPosActual": self.model.x_to_mm, "ActuatorFault": 0})
