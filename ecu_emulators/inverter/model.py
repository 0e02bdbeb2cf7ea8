"""EM inverter model: torque through a unit-gain first-order lag, 0..T_max.

[P19] section "Electric motor model": "a simple unitary gain, first-order transfer
function with a time constant equal to 0.05 s"; constraint (9) bounds 0 ≤ T_m ≤ 140 N·m
(no regeneration). The rotor turns at ``r_2 r_d ω_w`` (the EM drives the secondary shaft).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from dbc.config import param

from ..lag import first_order_lag


@dataclass(frozen=True)
class InverterParams:
    """Section ``[inverter]`` of the vehicle file."""

    tau_m: float = param("s", 1e-3, 10.0, "EM torque time constant")
    T_m_min: float = param("N*m", 0.0, 0.0, "lowest EM torque, constraint (9): no regeneration")
    T_m_max: float = param("N*m", 0.0, 1000.0, "highest EM torque, constraint (9)")
    ramp_out_rate: float = param("N*m/s", 1.0, 1e5, "torque ramp to 0 when the torque request is lost")


class Inverter:
    """``step(dt, T_m_ref, enable) -> T_m``; ``motor_speed(omega_w)`` gives the rotor speed."""

    def __init__(self, p: InverterParams, r_2: float, r_d: float) -> None:
        self.p = p
        self.r_2r_d = r_2 * r_d
        self.T_m = 0.0

    def step(self, dt: float, T_m_ref: float, enable: bool) -> float:
        p = self.p
        if not enable or not math.isfinite(T_m_ref):
            T_m_ref = 0.0
        ref = min(p.T_m_max, max(p.T_m_min, T_m_ref))
        self.T_m = first_order_lag(self.T_m, ref, dt, p.tau_m)
        return self.T_m

    def ramp_out(self, dt: float) -> float:
        """The request is lost: ramp the torque to 0 at ``ramp_out_rate``."""
        self.T_m = max(0.0, self.T_m - self.p.ramp_out_rate * dt)
        return self.T_m

    def motor_speed(self, omega_w: float) -> float:
        """EM rotor speed for wheel speed ``omega_w``, rad/s."""
        return self.r_2r_d * omega_w
