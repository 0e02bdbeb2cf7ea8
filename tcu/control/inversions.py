"""The TCU's static inversions ([P19] section "Control Unit", Fig. 3).

* Engine: the MPC's engine torque reference and the measured ω_e give the accelerator pedal through
  the inverted nominal engine map (parameters.md §1.6). The map is linear in the pedal,
  ``T_e = T_0(ω) + α_p (T_fl(ω) − T_0(ω))``, so the inverse is closed form:
  ``α_p = clip((T_e^ref − T_0)/(T_fl − T_0), 0, 1)``, returned in %.
* Clutch: the MPC's clutch torque reference T_fc^ref gives the throwout-bearing position request
  through the TCU's simplified clutch model (eq. (4) without thermal effects, μ = μ_nom,
  parameters.md §1.4)::

      F_ref  = T_fc^ref / (n μ_nom R_m)
      δ      = (δ_max/κ) ln(1 + (F_ref/F_max)(e^κ − 1))          (cushion curve inverse, F_ref ≤ F_max)
      x_to   = x_stroke − i_lev (g_0 + δ)                          mm

  x_to = 0 mm is the rest position (fully engaged, normally closed clutch), x_stroke = 9.5 mm
  fully released, x_to = x_stroke − i_lev g_0 = 5.0 mm the kiss point. T_fc^ref ≤ 0 gives the
  kiss point (the clutch stays ready to transmit; the controller asks for x_stroke itself when it
  wants the clutch open). F_ref ≥ F_max gives full cushion-spring compression
  (x_to = x_stroke − i_lev (g_0 + δ_max) = 1.4 mm): past it the clamp load stays F_max.
"""
from __future__ import annotations

import bisect
import math

import numpy as np

from tcu.params import ClutchModelParams, EngineMapParams

__all__ = ["EngineMapInverse", "ClutchModelInverse"]


class EngineMapInverse:
    """Nominal engine map and its closed-form inverse (parameters.md §1.6)."""

    def __init__(self, prm: EngineMapParams):
        self._w_list, self._t_list = list(prm.omega_fl), list(prm.T_fl)
        self._c0, self._c2 = prm.T0_c0, prm.T0_c2
        #: (ω_e, T_fl(ω_e)) of the last :meth:`full_load`: a TCU step asks it ~8 times at one measured ω_e
        self._fl_last = (math.nan, math.nan)

    def motoring(self, omega_e: float) -> float:
        """Motoring (closed-throttle) torque T_0(ω_e) = −(c0 + c2 ω_e²), N·m."""
        return -(self._c0 + self._c2 * omega_e * omega_e)

    def full_load(self, omega_e: float) -> float:
        """Full-load torque T_fl(ω_e), linear in the table, held constant outside it, N·m."""
        last = self._fl_last
        if omega_e == last[0]:  # (never for NaN)
            return last[1]
        w, t = self._w_list, self._t_list
        if omega_e <= w[0]:
            T = t[0]
        elif omega_e >= w[-1]:
            T = t[-1]
        else:
            i = bisect.bisect_left(w, omega_e) - 1  # np.searchsorted on a scalar costs ~3 µs, bisect 0.2
            T = t[i] + (t[i + 1] - t[i]) * (omega_e - w[i]) / (w[i + 1] - w[i])
        self._fl_last = (omega_e, T)
        return T

    def torque(self, pedal_pct: float, omega_e: float) -> float:
        """Forward map: engine torque at pedal % and speed rad/s, N·m."""
        t0 = self.motoring(omega_e)
        return t0 + min(max(pedal_pct, 0.0), 100.0) / 100.0 * (self.full_load(omega_e) - t0)

    def pedal(self, T_e_ref: float, omega_e: float) -> float:
        """Inverse map: pedal % (0..100) that gives ``T_e_ref`` (N·m) at the measured ``omega_e`` (rad/s).

        Clipped to 0 % below the motoring curve and to 100 % above the full-load curve; a
        non-finite input gives 0 %.
        """
        t0 = self.motoring(omega_e)
        span = self.full_load(omega_e) - t0
        a = (T_e_ref - t0) / span if span > 0.0 else 0.0
        if not math.isfinite(a):
            return 0.0
        return 100.0 * min(max(a, 0.0), 1.0)


    def pedal_step(self, pedal_pct: float, dT: float, omega_e: float) -> float:
        """The pedal (%) that changes the engine's torque by ``dT`` N·m from what ``pedal_pct`` gives, at
        ``omega_e`` rad/s: the map's slope (T_fl − T_0)/100 per %, clipped to 0..100 %."""
        slope = (self.full_load(omega_e) - self.motoring(omega_e)) / 100.0
        p = pedal_pct + dT / slope if slope > 0.0 else pedal_pct
        return min(max(p, 0.0), 100.0) if math.isfinite(p) else 0.0


class ClutchModelInverse:
    """Simplified (nominal, thermally blind) clutch model and its inverse, parameters.md §1.4.

    With an adapted characteristic (:meth:`adapt`: what :mod:`tcu.control.adaptation` learnt of the
    car's clutch) the model is ``T(x) = scale · T_nom(x − shift)``: the friction level ``scale`` times
    the nominal curve moved by ``shift`` mm of bearing travel (positive: the clutch touches at a larger
    travel, earlier); :meth:`torque_nominal` stays the nominal curve.
    """

    def __init__(self, prm: ClutchModelParams):
        self._gain = prm.n * prm.mu_nom * prm.R_m  # N·m per N of clamp load
        self._F_max, self._k, self._d_max = prm.F_max, prm.kappa, prm.delta_max
        self._ek1 = math.expm1(prm.kappa)
        self._x_stroke, self._i_lev, self._g0 = prm.x_stroke, prm.i_lev, prm.g_0
        self.x_open_mm = prm.x_stroke
        self.x_kiss_nominal_mm = prm.x_stroke - prm.i_lev * prm.g_0
        self.x_kiss_mm = self.x_kiss_nominal_mm
        self.x_full_clamp_mm = prm.x_stroke - prm.i_lev * (prm.g_0 + prm.delta_max)
        self.T_capacity = self._gain * prm.F_max
        self.scale, self.shift_mm = 1.0, 0.0

    def adapt(self, scale: float, shift_mm: float) -> None:
        """Use the characteristic ``scale · T_nom(x − shift_mm)`` (1, 0: the nominal model)."""
        self.scale, self.shift_mm = float(scale), float(shift_mm)
        self.x_kiss_mm = self.x_kiss_nominal_mm + self.shift_mm

    def position(self, T_fc_ref: float) -> float:
        """Throwout-bearing position request (mm from rest) for a clutch torque reference (N·m).

        T_fc_ref ≤ 0 (or non-finite) gives the kiss point; the result lies in
        [x_full_clamp_mm, x_kiss_mm] ⊂ [0, x_stroke] (the adapted shift added) and decreases
        monotonically with T_fc_ref.
        """
        if not T_fc_ref > 0.0:  # also catches NaN
            return min(max(self.x_kiss_mm, 0.0), self._x_stroke)
        f = min(T_fc_ref / (self._gain * self.scale), self._F_max) / self._F_max
        delta = self._d_max / self._k * math.log1p(f * self._ek1)
        return min(max(self._x_stroke - self._i_lev * (self._g0 + delta) + self.shift_mm, 0.0), self._x_stroke)

    def t_to_kiss(self, x_to_mm: float, tau_c: float) -> float:
        """How long a clutch at ``x_to_mm`` (mm), released now, still transmits torque, s: its actuator's
        first-order lag τ_c (s) to the kiss point, x(t) = x_open − (x_open − x) e^(−t/τ_c); 0 past it."""
        gap, travel = self.x_open_mm - x_to_mm, self.x_open_mm - self.x_kiss_mm
        return tau_c * math.log(gap / travel) if gap > travel > 0.0 else 0.0

    def torque(self, x_to_mm: float) -> float:
        """Forward model: clutch torque capacity (N·m) at a throwout-bearing position (mm), adapted."""
        return self.scale * self.torque_nominal(x_to_mm - self.shift_mm)

    def torque_nominal(self, x_to_mm: float) -> float:
        """The nominal curve (no adaptation): torque capacity (N·m) at a bearing position (mm)."""
        delta = (self._x_stroke - x_to_mm) / self._i_lev - self._g0
        if delta <= 0.0:
            return 0.0
        if delta >= self._d_max:
            return self.T_capacity
        return self._gain * self._F_max * math.expm1(self._k * delta / self._d_max) / self._ek1

    def torque_nominal_array(self, x_to_mm: np.ndarray) -> np.ndarray:
        """:meth:`torque_nominal` of an array of positions, N·m."""
        delta = np.minimum(np.maximum((self._x_stroke - x_to_mm) / self._i_lev - self._g0, 0.0), self._d_max)
        return self._gain * self._F_max * np.expm1(self._k * delta / self._d_max) / self._ek1
