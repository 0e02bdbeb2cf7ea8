"""The final approach: the last part of the slip, the same for every Slipping-phase law.

Near lock-up [P19]'s set points close the slip as (1 − τ)²: a law that lags them by a fraction of a
rad/s closes the last rad/s at 20-30 rad/s², and a launch behind its schedule (a heavy car, a weak
or slow engine: the envelope, ``docs/envelope.md``) closes tens of rad/s in its last 0.3 s at
100-200 rad/s² (the lurch: the engine and clutch accelerations still differ at lock-up, the
no-lurch condition of Glielmo and Vasca missed). So the end of every launch is this one law:

* **When.** Once the set points' slip closes faster than e^(−t/T_sync) (about 2 T_sync before
  t_lock) with the measured slip near theirs, once the measured slip is below the set points' slip
  there, or, wherever the set points are, once the measured slip at the rate it closes (over
  ``_RATE_N`` samples) would be gone within ``T_sync_max``. Latched until the launch ends.
* **The plan.** The slip decays from where it was at the start towards −ε_lock (+ε_lock for a negative
  slip, the clutch overtaking the engine) with the time constant T = (|s| + ε_lock)/|ṡ| at the
  trigger, within T_sync..T_sync_max: it goes on closing at the rate it had, ever slower, and crosses
  ε_lock at 2 ε_lock/T whatever the tracking before was; a slip that lags the plan is pulled back onto
  it with ``K_plan`` (re-planned from the measured slip each step instead, the slip followed any bias
  of the law and crossed ε_lock at 4-8 rad/s² on a PI launch of the envelope).
* **Who moves.** The clutch and the EM are held where they were (the clutch is the slow, nonlinear
  actuator, τ_c = 0.1 s through the cushion spring; moving it and the engine together let a
  prediction that missed the clutch's torque by a few N·m close the slip at 100 rad/s²), so the car
  keeps its acceleration, and the engine alone follows the plan by eq. (1) of [P19]:

      T_e = T_fc + b_e ω_e + J_ef (ω̇_c + ṡ_plan − K_plan (s − s_plan)),
      T_fc = T_e,actual − b_e ω_e − J_ef ω̇_e (measured)

  the clutch torque read off the engine's own balance over the last ``_RATE_N`` steps, so a bias of the
  models (J_ef ±20 %, the clutch's friction) only scales the correction of the next step, and an
  engine torque report a step older or newer than the speeds (real time, another ECM's timing) leaves
  the loop stable (over one step its error, the last change of T_e, made the loop oscillate).
"""
from __future__ import annotations

import math

import numpy as np

from tcu.control.setpoints import setpoints
from tcu.interface import TcuMeasurement
from tcu.params import SetpointParams, TcuParams

__all__ = ["FinalApproach"]

#: the slip rate and the clutch's acceleration are measured over this many samples (the speeds'
#: rounding, 0.01 and 0.02 rad/s, is 2-3 rad/s² over one sample, under 1 rad/s² over three)
_RATE_N = 3
#: at t_final the approach starts only with the slip within this many of the set points' there (≈ 1 rad/s):
#: a launch far behind (a heavy car under the PI law: 90 rad/s of slip at t_final) goes on with its law
#: until its slip closes, instead of being asked to close it at thousands of rad/s²
_DUE_SLIPS = 10.0


class FinalApproach:
    """When the final approach starts (:meth:`update`) and the engine torque that follows it (:meth:`engine_torque`).

    :param params: the TCU's parameters (``[setpoints]``, ε_lock, the model's J_ef and b_e, the period).
    :param sp: the launch's set points, if not ``[setpoints]`` (a launch that starts warned of fade:
        :meth:`tcu.params.FadeParams.setpoints`).
    """

    def __init__(self, params: TcuParams, sp: SetpointParams | None = None):
        sp, self._Ts = sp or params.setpoints, params.mpc.Ts
        self._eps = params.launch.eps_lock
        self._T_min, self._T_max = sp.T_sync, max(sp.T_sync, sp.T_sync_max)
        self._J_ef, self._b_e = params.model.J_ef, params.model.b_e
        self._K_plan = sp.K_plan
        grid = np.arange(int(math.ceil(sp.t_lock / self._Ts)) + 2) * self._Ts
        w_e, w_c = setpoints(grid, sp)
        slip = w_e - w_c
        q = math.exp(-self._Ts / sp.T_sync)
        # after its maximum, the first sample where the set points' slip closes faster than the
        # exponential: the final approach starts there, or earlier if the measured slip is already below
        # the set points' slip there (a launch that closes its slip ahead of them)
        k0 = int(np.argmax(slip))
        faster = np.flatnonzero(slip[k0 + 1:] < slip[k0:-1] * q)
        k_f = k0 + int(faster[0]) if faster.size else len(slip) - 1
        #: time (s) and set-point slip (rad/s) at which the final approach starts at the latest
        self.t_final, self.slip_final = k_f * self._Ts, float(slip[k_f])
        self._t_peak = k0 * self._Ts
        self.reset()

    def reset(self) -> None:
        """A new launch: no final approach yet."""
        self.active = False  #: the final approach has started (latched until :meth:`reset`)
        self.T = self._T_min  #: its time constant, s (set when it starts)
        self._t0, self._s0, self._target = 0.0, 0.0, -self._eps  # the plan's start, size and end (rad/s)
        self._hist: list[tuple[float, float, float]] = []  # the last _RATE_N + 1 (ω_e, ω_c, T_e actual)

    def update(self, ts: float, meas: TcuMeasurement) -> bool:
        """Feed this step's measurement at ``ts`` s after the launch start; True while the final approach is on."""
        self._hist = (self._hist + [(meas.omega_e, meas.omega_c, meas.T_e_actual)])[-(_RATE_N + 1):]
        if self.active or not ts > self._t_peak:
            return self.active
        slip, rate = meas.omega_e - meas.omega_c, self._rate(0) - self._rate(1)
        closing = rate * slip < 0.0 and abs(slip) < abs(rate) * self._T_max
        due = ts >= self.t_final - 1e-9 and abs(slip) < _DUE_SLIPS * self.slip_final
        if due or slip < self.slip_final or closing:
            self.active = True
            T = (abs(slip) + self._eps) / abs(rate) if rate * slip < 0.0 else self._T_max
            self.T = min(max(T, self._T_min), self._T_max)
            self._t0, self._target = ts, -self._eps if slip >= 0.0 else self._eps
            self._s0 = slip - self._target  # the plan: slip = target + s0 e^(-(t - t0)/T)
        return self.active

    def plan(self, ts: float) -> tuple[float, float]:
        """The plan's slip (rad/s) and slip rate (rad/s²) at ``ts`` s after the launch start."""
        e = self._s0 * math.exp(-max(ts - self._t0, 0.0) / self.T)
        return self._target + e, -e / self.T

    def _rate(self, i: int) -> float:
        """d/dt of ω_e (i = 0) or ω_c (i = 1) over the last samples, rad/s² (0 before two)."""
        h = self._hist
        return (h[-1][i] - h[0][i]) / ((len(h) - 1) * self._Ts) if len(h) > 1 else 0.0

    def clutch_acceleration(self) -> float:
        """ω̇_c over the last samples, rad/s² (0 before two)."""
        return self._rate(1)

    def engine_torque(self, ts: float, meas: TcuMeasurement) -> float:
        """The engine torque that follows the plan at ``ts`` s after the launch start, N·m (module doc): eq. (1)
        with the clutch torque measured over the last samples, the plan's slip rate a step ahead (the ECM
        answers from the next step) and ``K_plan`` times the slip's lag behind the plan."""
        h = self._hist
        if len(h) < 2 or not math.isfinite(meas.T_e_actual):
            return meas.T_e_actual if math.isfinite(meas.T_e_actual) else 0.0
        n = len(h) - 1  # the balance over the window: a report a tick older or newer than the speeds (real time,
        T_e = sum(x[2] for x in h[:-1]) / n  # another ECM's timing) only errs by a step's change / n: stable
        w_e = sum(x[0] for x in h[:-1]) / n
        T_fc = T_e - self._b_e * w_e - self._J_ef * (h[-1][0] - h[0][0]) / (n * self._Ts)
        a_c = self.clutch_acceleration()
        s_plan, _ = self.plan(ts)
        _, rate = self.plan(ts + self._Ts)
        lag = (meas.omega_e - meas.omega_c) - s_plan
        return T_fc + self._b_e * meas.omega_e + self._J_ef * (a_c + rate - self._K_plan * lag)
