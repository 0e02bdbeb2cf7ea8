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

    def publish(self) -> None:
        out = self.model.out
        self.send("ECM_Status", {"EngineSpeed": out.omega_e, "EngineTorqueActual": out.T_e,
                                 "AccelPedalActual": out.pedal_pct})
