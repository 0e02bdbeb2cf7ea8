"""The EM torque bound of each step: constraint (9) of [P19] inside the EM's and the 48 V battery's limits.

[P19]'s constraint (9) is 0 ≤ T_m ≤ T_m,max. With the EM's heat and the battery on the bus (issue 21) the
upper bound of each step is ::

    T_m ≤ f_SOC(SOC) · min(T_m,max,  T_m,avail,  I_dis,max V η_em / max(|ω_m|, ω_m,min))          (9')

* T_m,avail: the torque the inverter can deliver now (``INV_Thermal.MotorTorqueAvailable``: its winding's
  derating, within the BMS's limit at the speed the inverter last saw);
* I_dis,max V η_em / |ω_m|: the torque whose shaft power is the discharge current the BMS allows
  (``BMS_Status.DischargeCurrentLimit``) at the pack voltage it reports (``PackVoltage``) through the EM's
  efficiency η_em, at this step's rotor speed ω_m (``INV_Status.MotorSpeed``, the EM's own sensor, every
  10 ms: the inverter's available torque is up to 100 ms old; r₂ r_d ω_w for a measurement without it,
  :func:`rotor_speed`). Dividing by no less than ω_m,min keeps a standstill finite (there
  the bound is far above T_m,max); a BMS that allows no discharge current (or a voltage not known) allows
  no torque at any speed (the copper loss alone draws current);
* f_SOC: the TCU's SOC reserve (``[battery]`` of ``tcu.toml``, :meth:`tcu.params.BatteryParams.assist`): the
  whole assist at and above ``soc_reserve``, none at and below ``soc_assist_min``, linear between.

Regenerative braking (issue 22, ``[regen]`` of ``tcu.toml``, :meth:`EmLimits.regen`): outside a launch, while the
driver brakes, the EM brakes the car as a generator, ::

    T_m = −f_v(v) · min(B · b / (r₂ r_d),  T_regen,max,  I_chg,max V / (η_em max(|ω_m|, ω_m,min)))

with b the brake pedal (%), B the brake system's torque per % (``brake_gain``), I_chg,max the charge current the
BMS allows (``BMS_Status.ChargeCurrentLimit``; the generator's DC power is η_em times its shaft power), f_v
rising linearly from 0 at ``v_regen_off`` to 1 at ``v_regen_full``; the car's brake system gives the rest of
the driver's demand by friction. A BMS in fault, or an EM switched off, regenerates nothing (the controller).

The bound acts on the EM's move of every law (the MPC's upper bound of its T_m moves, the PI law's assist
torque) and on the held EM torque of the final approach and the Locked phase's ramp-out. In ICE mode the EM
has no torque (T_m ≤ T_m,min = 0) and nothing here is read.
"""
from __future__ import annotations

import math

from tcu.interface import TcuMeasurement
from tcu.params import TcuParams

__all__ = ["EmLimits", "LIMITED_TOL_NM", "rotor_speed"]

#: the assist counts as cut by a limit while its request lies within this of a bound this far below T_m,max, N·m
LIMITED_TOL_NM = 1.0


def rotor_speed(m: TcuMeasurement, r2rd: float) -> float:
    """The EM rotor speed of ``m``, rad/s: the inverter's (``MotorSpeed``), or ``r2rd`` = r₂ r_d times the wheel
    speed where it has none (a measurement built without it)."""
    return m.omega_m if math.isfinite(m.omega_m) else r2rd * m.omega_w


class EmLimits:
    """(9') of the module doc for one measurement: :meth:`bound`.

    :param params: TCU parameters (``[limits]`` T_m,max, ``[model]`` r₂ r_d, ``[battery]``).
    :param mode: ``'hev'`` or ``'ice'`` (the bound is T_m,min = 0).
    """

    def __init__(self, params: TcuParams, mode: str) -> None:
        self.hev = mode == "hev"
        self.battery = params.battery
        self.T_m_max, self.T_m_min = params.limits.T_m_max, params.limits.T_m_min
        self.r2rd = params.model.r_2 * params.model.r_d
        self.eta, self.omega_min = params.battery.eta_em, params.battery.omega_m_min
        self.regen_p = params.regen

    def bound(self, m: TcuMeasurement) -> float:
        """The EM torque bound (9') of this measurement, N·m, in [T_m,min, T_m,max]."""
        if not self.hev:
            return self.T_m_min
        T = self.T_m_max
        avail = m.T_m_available
        if not avail >= T:  # NaN: not known, no torque
            T = avail if avail > 0.0 else 0.0
        if math.isfinite(m.I_dis_max):  # inf: no limit reported
            P = m.I_dis_max * m.V_pack * self.eta
            if not P > 0.0:
                return self.T_m_min
            T = min(T, P / max(abs(rotor_speed(m, self.r2rd)), self.omega_min))
        T *= self.battery.assist(m.soc_pct)
        return max(self.T_m_min, T)

    def regen(self, m: TcuMeasurement) -> float:
        """The regenerative braking torque of ``m`` (module doc), N·m, <= 0; 0 in ICE mode, without a brake pedal
        or a vehicle speed, below ``v_regen_off``, or with the BMS's fault bit set."""
        rg = self.regen_p
        b, v = m.brake_pedal_pct, m.v_kmh
        if not (self.hev and b > 0.0 and v > rg.v_regen_off) or m.bms_fault:
            return 0.0
        f_v = min(1.0, (v - rg.v_regen_off) / (rg.v_regen_full - rg.v_regen_off))
        T = min(rg.brake_gain * b / self.r2rd, rg.T_regen_max)
        P = m.I_chg_max * m.V_pack * (1.0 / self.eta if m.I_chg_max > 0.0 else 0.0)
        if not P > 0.0:  # NaN voltage, no charge current allowed: none
            return 0.0
        T = min(T, P / max(abs(rotor_speed(m, self.r2rd)), self.omega_min))
        return -f_v * T

    def limited(self, bound: float, T_m_ref: float, assist: bool) -> bool:
        """The assist is cut by a limit: on, with a request at a ``bound`` below T_m,max (within
        :data:`LIMITED_TOL_NM`)."""
        return assist and bound < self.T_m_max - LIMITED_TOL_NM and T_m_ref >= bound - LIMITED_TOL_NM
