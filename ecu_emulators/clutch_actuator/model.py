"""Clutch actuator model: throwout-bearing position through a unit-gain first-order lag.

[P19] section "Dry clutch model": "discrete-time model with unitary gain first-order
transfer and 0.1 s time constant". Position is the bearing's travel from its rest
position: 0 mm = rest = clutch fully engaged, ``x_stroke`` = fully released.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from dbc.config import param

from ..lag import first_order_lag


@dataclass(frozen=True)
class ClutchActuatorParams:
    """Section ``[clutch_actuator]`` of the vehicle file."""

    tau_c: float = param("s", 1e-3, 10.0, "actuator time constant")
    x_min: float = param("mm", 0.0, 0.0, "rest position = clutch fully engaged")
    x_max: float = param("mm", 0.0, 20.0, "end of stroke = clutch fully released")
    x_0: float = param("mm", 0.0, 20.0, "position at power-up")
    hold_s: float = param("s", 0.0, 10.0, "loss of command: the position is held this long after the request "
                          "times out, then the clutch is opened at open_rate")
    open_rate: float = param("mm/s", 0.1, 1000.0, "loss of command: the rate the clutch is opened at after hold_s")


class ClutchActuator:
    """``step(dt, x_to_ref_mm) -> x_to_mm``: request clipped to the stroke, then lagged. Without a request
    (:meth:`command_lost`): held for ``hold_s``, then opened towards ``x_max`` at ``open_rate``."""

    def __init__(self, p: ClutchActuatorParams) -> None:
        self.p = p
        self.x_to_mm = min(p.x_max, max(p.x_min, p.x_0))

    def step(self, dt: float, x_to_ref_mm: float) -> float:
        p = self.p
        if not math.isfinite(x_to_ref_mm):
            x_to_ref_mm = self.x_to_mm  # hold on garbage
        ref = min(p.x_max, max(p.x_min, x_to_ref_mm))
        self.x_to_mm = first_order_lag(self.x_to_mm, ref, dt, p.tau_c)
        return self.x_to_mm

    def command_lost(self, dt: float, lost_s: float) -> float:
        """One step without a valid request, ``lost_s`` (s) after the last one (or power-up): hold the position
        for ``hold_s`` (the TCU may be back, e.g. after a reset), then release the clutch towards the end of
        stroke at ``open_rate`` and no faster than the lag (a clutch let go at once would jerk the car and,
        uphill, drop it back; held for ever it slips with the engine at idle and heats without bound)."""
        p = self.p
        if lost_s > p.hold_s + 1e-9:
            target = first_order_lag(self.x_to_mm, p.x_max, dt, p.tau_c)
            self.x_to_mm = min(target, self.x_to_mm + p.open_rate * dt)
        return self.x_to_mm
