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

    def limited(self, bound: float, T_m_ref: float, assist: bool) -> bool:
        """The assist is cut by a limit: on, with a request at a ``bound`` below T_m,max (within
        :data:`LIMITED_TOL_NM`)."""
        return assist and bound < self.T_m_max - LIMITED_TOL_NM and T_m_ref >= bound - LIMITED_TOL_NM
