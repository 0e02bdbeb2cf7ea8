"""Engine ECU on the bus: pedal request and crank speed in, ``ECM_Status`` out."""
from __future__ import annotations

from ..emulator import EmulatorNode
from .model import EngineEcu, EngineInputs


class EcmNode(EmulatorNode):
    model: EngineEcu
    NODE = "ECM"

    def step(self, dt: float) -> None:
        # a lost request falls back to idle: pedal 0, the idle governor holds the engine
        pedal = self.signal("TCU_EngineRequest", "AccelPedalRequest", 0.0) if self.fresh("TCU_EngineRequest") else 0.0
        self.model.step(dt, EngineInputs(
            pedal_pct=pedal,
            omega_e=self.signal("HIL_EngineShaft", "CrankSpeed", 0.0),
        ))

    def task(self, dt: float, now: float) -> None:
        # real time: the plant's first crank speed may come after the first task; without it the status
        # would say 0 rad/s (a stalled engine), so the ECM waits for its sensor (lockstep: the plant's
        # tick comes first)
        if "HIL_EngineShaft" in self.latest:
            super().task(dt, now)

    def publish(self) -> None:
        out = self.model.out
        self.send("ECM_Status", {"EngineSpeed": out.omega_e, "EngineTorqueActual": out.T_e,
                                 "AccelPedalActual": out.pedal_pct})
