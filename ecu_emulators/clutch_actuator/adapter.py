"""Clutch actuator on the bus: ``TCU_ClutchRequest`` in, ``CLU_Status`` out."""
from __future__ import annotations

from ..emulator import EmulatorNode
from .model import ClutchActuator


class ClutchActuatorNode(EmulatorNode):
    model: ClutchActuator
    NODE = "CLUTCH_ACT"

    def step(self, dt: float) -> None:
        # before the first request, and when the request is lost, the actuator holds where it is
        if self.fresh("TCU_ClutchRequest"):
            self.model.step(dt, self.signal("TCU_ClutchRequest", "ThrowoutPosRequest", self.model.x_to_mm))
        else:
            self.model.step(dt, self.model.x_to_mm)

    def publish(self) -> None:
        self.send("CLU_Status", {"ThrowoutPosActual": self.model.x_to_mm, "ActuatorFault": 0})
