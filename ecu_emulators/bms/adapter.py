"""BMS on the bus: the inverter's DC current (``INV_Status``) in, ``BMS_Status`` out every 100 ms."""
from __future__ import annotations

import math

from ..emulator import EmulatorNode
from .model import Battery


class BmsNode(EmulatorNode):
    model: Battery
    NODE = "BMS"

    def step(self, dt: float) -> None:
        # the pack's one load is the EM inverter: its DC current is the current sensor's reading (a silent
        # inverter draws nothing)
        I = self.signal("INV_Status", "DcCurrent", 0.0) if self.fresh("INV_Status") else 0.0
        self.model.step(dt, I)

    def publish(self) -> None:
        o = self.model.out
        res = self.codec.by_name["BMS_Status"].resolution
        # the limits rounded down to what the frame carries: a receiver never reads more than is allowed
        dis = math.floor(o.I_dis_lim / res["DischargeCurrentLimit"]) * res["DischargeCurrentLimit"]
        chg = math.floor(o.I_chg_lim / res["ChargeCurrentLimit"]) * res["ChargeCurrentLimit"]
        self.send("BMS_Status", {"StateOfCharge": o.soc_pct, "PackVoltage": o.V, "PackCurrent": o.I,
                                 "PackTemp": o.theta, "DischargeCurrentLimit": dis, "ChargeCurrentLimit": chg,
                                 "BmsFault": int(o.fault)})
