"""EM inverter on the bus: ``TCU_MotorRequest``, wheel speed and ``BMS_Status`` in, ``INV_Status``
(with the DC current, every 10 ms) and ``INV_Thermal`` (available torque, winding, every 100 ms) out."""
from __future__ import annotations

from ..emulator import EmulatorNode
from .model import Inverter


class InverterNode(EmulatorNode):
    model: Inverter
    NODE = "EM_INV"

    def battery(self) -> tuple[float, float, float]:
        """``(V_pack, I_dis_lim, I_chg_lim)`` from the BMS's latest status: ``(0, 0, 0)`` without a valid one within
        its timeout (no pack voltage known, nothing allowed) and no current allowed while the BMS reports a fault."""
        if not self.fresh("BMS_Status"):
            return 0.0, 0.0, 0.0
        ok = self.signal("BMS_Status", "BmsFault", 1.0) < 0.5
        return (self.signal("BMS_Status", "PackVoltage", 0.0),
                self.signal("BMS_Status", "DischargeCurrentLimit", 0.0) if ok else 0.0,
                self.signal("BMS_Status", "ChargeCurrentLimit", 0.0) if ok else 0.0)

    def step(self, dt: float) -> None:
        omega_m = self.model.motor_speed(self.signal("VEH_Speeds", "WheelSpeed", 0.0))
        V_pack, I_lim, I_chg = self.battery()
        if self.fresh("TCU_MotorRequest"):
            self.model.step(dt, self.signal("TCU_MotorRequest", "MotorTorqueRequest", 0.0),
                            self.signal("TCU_MotorRequest", "MotorEnable", 0.0) >= 0.5, omega_m, V_pack, I_lim, I_chg)
        else:
            self.model.ramp_out(dt, omega_m, V_pack, I_lim)  # request lost: torque ramps to 0

    def publish(self) -> None:
        m = self.model
        omega_w = self.signal("VEH_Speeds", "WheelSpeed", 0.0)
        self.send("INV_Status", {"MotorTorqueActual": m.T_m, "MotorSpeed": max(0.0, m.motor_speed(omega_w)),
                                 "InverterFault": 0, "DcCurrent": m.I_dc})
        self.send("INV_Thermal", {"MotorTorqueAvailable": m.T_avail, "WindingTemp": m.theta_w,
                                  "HousingTemp": m.theta_h})
