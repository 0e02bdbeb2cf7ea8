"""Vehicle plant on the bus: actuator actuals in, speeds, road load, driver and HIL truth out.

The plant is the time master in lockstep. One tick is two phases (see
:mod:`ecu_emulators.lockstep`): phase A sends the harness frames and ``HIL_Sync`` (the
actuator ECUs step and answer), phase B sends the car frames the TCU is triggered by
(``VEH_RoadLoad``, ``DRV_Request``, then ``VEH_Speeds`` last); then the plant integrates one tick
with the actuals it holds. In real time :meth:`task` integrates and sends all frames.
"""
from __future__ import annotations

from typing import Mapping

import can

from dbc.codec import Codec
from dbc.secoc import KeyRing

from ..emulator import SeenFrames
from .model import PlantInputs, VehiclePlant


class PlantNode(SeenFrames):
    NODE = "PLANT"
    #: phase B, in the order sent: the TCU's trigger (``VEH_Speeds``) last
    CAR_FRAMES = ("VEH_RoadLoad", "DRV_Request", "VEH_Speeds")

    def __init__(self, bus: can.BusABC, codec: Codec, model: VehiclePlant, keys: KeyRing | None = None) -> None:
        super().__init__(self.NODE, bus, codec, keys=keys)
        self.model = model
        #: one tick: the bench's clock (:attr:`dbc.codec.Codec.tick_s`); each frame goes out on its own cycle
        #: time, at the ticks it is due (:meth:`dbc.node.BusNode.due`)
        self.dt = codec.tick_s
        self.tick = self.k = 0

    @property
    def rival(self) -> str | None:
        """Why another plant is on the bus (an authentic frame of this plant's own, a freshness sync of its
        messages or one of them, fresher than its own and not sent by it: a holder of its keys), or ``None``.
        A replayed one is not fresher (:meth:`dbc.secoc.SecOC.on_sync`): counted, not a rival."""
        r = self.secoc.rival if self.secoc is not None else None
        if r is None:
            return None
        frame, message, _ = r
        return (f"an authentic {frame}{'' if frame == message else f' for {message}'} that this plant did not send, "
                f"with a freshness value above its own")

    def filter_bus(self) -> None:
        """No acceptance filter: the time master hears every answer of a lockstep tick, the TCU's requests
        to the ECUs too (:mod:`ecu_emulators.lockstep`), which it does not receive."""

    def on_message(self, name: str, values: Mapping[str, float], t: float) -> None:
        self.latest[name] = values

    def inputs(self) -> PlantInputs:
        """The actuators' latest valid actuals (their power-up values before the first frame)."""
        d = PlantInputs()
        return PlantInputs(
            T_e=self.signal("ECM_Status", "EngineTorqueActual", d.T_e),
            x_to_mm=self.signal("CLU_Status", "ThrowoutPosActual", d.x_to_mm),
            T_m=self.signal("INV_Status", "MotorTorqueActual", d.T_m),
        )

    # -- frames ------------------------------------------------------------------------------
    def publish_harness(self) -> None:
        """Phase A: the HIL frames (crank speed for the ECM, truth for the recording)."""
        o = self.model.outputs
        self.now = o.t
        self.send("HIL_EngineShaft", {"CrankSpeed": o.omega_e, "ClutchShaftSpeed": o.omega_c})
        self.send("HIL_ClutchThermal", {"ClutchMaterialTemp": o.theta_cm, "ClutchBodyTemp": o.theta_b,
                                        "CushionSpringTemp": o.theta_fs})
        self.send("HIL_ClutchTorque", {"ClutchTorqueTrue": o.T_fc, "SlipSpeed": o.omega_sl,
                                       "SlipPower": o.P_sl / 1000.0})

    def publish_sync(self) -> None:
        """Phase A, last: the lockstep tick."""
        self.send("HIL_Sync", {"SimTick": self.tick})

    def publish_car(self) -> None:
        """Phase B: the frames a real car's bus carries (the TCU's trigger is ``VEH_Speeds``)."""
        o = self.model.outputs
        self.now = o.t
        self.send("VEH_RoadLoad", {"RoadLoadTorque": o.T_w, "RoadSlope": o.slope_deg})
        self.send("DRV_Request", {"LaunchRequest": int(o.launch_request), "DriverPedal": o.driver_pedal_pct,
                                  "BrakePedal": o.brake_pedal_pct})
        # last: the TCU's trigger, so the road load and driver request it uses are this tick's
        self.send("VEH_Speeds", {"ClutchSpeed": o.omega_c, "WheelSpeed": o.omega_w, "VehicleSpeed": o.v_kmh})

    def integrate(self, dt: float | None = None) -> None:
        """Advance the plant one tick (``dt``, default the lockstep tick) with the actuals it holds."""
        self.model.step(self.dt if dt is None else dt, self.inputs())
        self.tick += 1
        self.k = self.tick

    def task(self, dt: float, now: float) -> None:
        """Real-time task, once a tick: integrate with the latest inputs, then send every frame due (those of
        the tick just integrated's end, ``k`` = the ticks run before it, as in lockstep)."""
        self.integrate(dt)
        self.k = self.tick - 1
        self.publish_harness()
        self.publish_car()
