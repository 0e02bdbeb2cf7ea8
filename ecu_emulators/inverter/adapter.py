"""EM inverter on the bus: ``TCU_MotorRequest`` and wheel speed in, ``INV_Status`` out."""
from __future__ import annotations

from ..emulator import EmulatorNode
from .model import Inverter


class InverterNode(EmulatorNode):
    model: Inverter
    NODE = "EM_INV"

    def step(self, dt: float) -> None:
        if self.fresh("TCU_MotorRequest"):
            self.model.step(dt, self.signal("TCU_MotorRequest", "MotorTorqueRequest", 0.0),
                            self.signal("TCU_MotorRequest", "MotorEnable", 0.0) >= 0.5)
        else:
            self.model.ramp_out(dt)  # request lost: torque ramps to 0

    def publish(self) -> None:
        omega_w = self.signal("VEH_Speeds", "WheelSpeed", 0.0)
        self.send("INV_Status", {"MotorTorqueActual": self.model.T_m,
                                 "MotorSpeed": max(0.0, self.model.motor_speed(omega_w)), "InverterFault": 0})
