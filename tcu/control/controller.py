"""The TCU controller: [P19] Fig. 3 composed into one pure ``step(TcuMeasurement) -> TcuCommand``.

Per step (10 ms): launch state machine → (Slipping) set points, MPC of eq. (6) with the thermal
estimate of eq. (5), engine-map and clutch-model inversions → NaN/inf guard → command. The
thermal observer is advanced every step, in every phase, with the clutch torque reference the
TCU itself commanded over the elapsed interval (exact ZOH of the commanded slip power).

Phase outputs:

* **Standby**: clutch open (x_to^ref = x_stroke = 9.5 mm, fully released), pedal 0 % (the engine
  ECU's idle governor holds ω_idle), T_e^ref = T_fc^ref = T_m^ref = 0, EM disabled.
* **Slipping**: MPC; T_e^ref → pedal through the inverted engine map at the measured ω_e,
  T_fc^ref → x_to^ref through the inverted nominal clutch model, T_m^ref to the inverter. The time
  base of the set points is meas.t at the Standby → Slipping transition.
* **Locked**: x_to^ref = 0 mm (rest, fully engaged), MPC off. T_m^ref is ramped out at
  ``em_rampout_rate``; the engine gets a torque that holds ω_lock with the driveline locked
  (rigid-driveline steady state of [P19] §"locked-up model" plus a slow proportional loop)::

      T_e^ref = T_w/(r₁r_d) + (b_e + b_g) ω_e − s (r₂/r₁) T_m^ref + K_hold (ω_lock − ω_e)

  so the engine takes over the EM's share as it ramps out. T_fc^ref reports the clutch torque
  capacity the TCU expects while the actuator closes: it rises from the last MPC value towards
  T_fc,max with the actuator time constant τ_c (this is also what the observer is fed, so a residual
  slip after the lock-up decision is accounted for, conservatively).
* **SafeState** (entered from any phase when the measurement is invalid: an input lost, failing
  E2E ``max_bad`` times in a row, or missing after the start-up window; see :mod:`tcu.control.launch`):
  T_m^ref = 0 and EM disabled at once (the inverter ramps its actual torque out itself), pedal 0 %
  and T_e^ref = 0 (the engine ECU's idle governor holds ω_idle), and the clutch by this rule::

      hold  if |slope| ≥ slope_hold (3°)  and  |ω_e − ω_c| > ε_lock (slipping)  and  ω_c < ω_c,safe (90 rad/s)
      open  otherwise (flat road, fast enough, or locked): x_to^ref = x_stroke = 9.5 mm, T_fc^ref = 0

  *Hold* keeps x_to^ref (and T_fc^ref) at the previous step's command. Why: slipping slowly uphill,
  the clutch torque is what keeps the car from rolling back; opening it there lets the car roll
  back before the hill holder (it acts at standstill) or the driver's brake (~1 s) catches it,
  while a held clutch keeps the car where it is (the engine at idle governor; at worst it stalls
  and the car stays in gear). Fast enough (ω_c ≥ ω_c,safe, 6.8 km/h) an opened car coasts about
  1 s before it stops at 10°, time for the driver to brake, and holding a slipping clutch there
  would heat it and drag the idling engine down; on a flat road an open clutch lets nothing
  happen; a locked clutch is opened because with the engine torque going to idle it would drag
  the engine below idle (stall) and jerk the car. Holding is one-way: a later step that opens the
  clutch makes 9.5 mm the "previous command", so the clutch is never re-closed in SafeState.

  The decision uses the *last valid measurement*: with an input lost its value in the current
  measurement is stale (frozen at its last valid frame, or a power-up default), so while the
  inputs are invalid the decision stays the one the last valid measurement gave; once they are
  valid again (the settle interval) it follows the fresh measurement. The thermal observer keeps
  running in SafeState: a held clutch is fed with the held T_fc^ref and the last valid speeds (the
  slip power it last knew: heat is not forgotten while the bus is down), an open one with P = 0.
  Recovery to Standby after ``t_settle`` (0.5 s) of valid inputs, never straight back into a
  launch: the request held through the fault must be released and pressed again.
"""
from __future__ import annotations

import math

import numpy as np

from tcu.control.inversions import ClutchModelInverse, EngineMapInverse
from tcu.control.launch import LaunchInputs, next_phase
from tcu.control.mpc import LaunchMpc, MpcResult
from tcu.control.setpoints import setpoints
from tcu.control.thermal_observer import ThermalObserver
from tcu.interface import LaunchPhase, MpcStatus, TcuCommand, TcuMeasurement
from tcu.params import TcuParams

__all__ = ["TcuController"]

_MAX_DT_S = 1.0  # a longer gap (e.g. a stalled bus) advances the observer by at most this


class TcuController:
    """The whole TCU control law, without a bus.

    :param params: TCU parameters (:func:`tcu.params.load_tcu_params`).
    :param mode: ``'hev'`` (EM may assist) or ``'ice'`` (s = 0, EM never used).
    :param theta_cm_0: initial clutch temperature estimate of the observer, °C: one value for all three
        nodes, or (θ_b, θ_cm, θ_fs) (a saved estimate, :mod:`tcu.state`).
    :raises ConfigError: (ValueError) on an unknown mode or inconsistent MPC horizons.
    """

    def __init__(self, params: TcuParams, mode: str = "hev", theta_cm_0: float | tuple[float, float, float] = 40.0):
        self.params = params
        self.mpc = LaunchMpc(params, mode)
        self.mode = mode
        self.observer = ThermalObserver(params.observer, theta_cm_0, dt_nominal=params.mpc.Ts)
        self.engine = EngineMapInverse(params.engine_map)
        self.clutch = ClutchModelInverse(params.clutch_model)
        self.phase = LaunchPhase.Standby
        self.nonfinite_count = 0  #: command fields replaced by the NaN/inf guard, cumulative
        self.last_mpc: MpcResult | None = None
        mdl = params.model
        self._s = 1 if mode == "hev" else 0
        self._r1rd = mdl.r_1 * mdl.r_d
        self._r2_r1 = mdl.r_2 / mdl.r_1
        self._Ts = params.mpc.Ts
        self._offsets = np.arange(self.mpc.p + 1) * self._Ts  # now, k+1 .. k+p
        # set points sampled on the Ts grid since the launch start (the bus side steps the clock
        # by exactly Ts); off-grid times fall back to evaluating :func:`setpoints`
        n_grid = int(math.ceil(params.setpoints.t_lock / self._Ts)) + 2 * (self.mpc.p + 1)
        self._sp_grid = setpoints(np.arange(n_grid) * self._Ts, params.setpoints)
        self._sp_last = n_grid - self.mpc.p - 1
        self._t_prev: float | None = None
        self._t_launch = 0.0
        self._u_prev = [0.0, 0.0, 0.0]  # last commanded [T_e, T_fc, T_m], N·m
        self._obs_in = (0.0, 0.0, 0.0, False)  # (T_fc_ref, ω_e, ω_c, clamped) held since the last step
        self._theta_last = self.observer.theta_cm
        self._safe = params.safe_state
        self._x_prev = self.clutch.x_open_mm  # last commanded throwout position, mm
        self._last_valid: TcuMeasurement | None = None  # the SafeState decisions' measurement
        self._t_invalid = -math.inf  # time of the last invalid measurement, s
        self._t_first: float | None = None  # time of the first step (start-up window), s
        self._ever_valid = False
        self._armed = True  # a launch request may start a launch (cleared by a SafeState)

    @property
    def theta_cm_hat(self) -> float:
        """Current clutch-material estimate, °C."""
        return self.observer.theta_cm

    def _safe_clutch(self, ref: TcuMeasurement | None) -> tuple[float, float, bool]:
        """SafeState clutch: ``(x_to_ref_mm, T_fc_ref, held)`` from the last valid measurement ``ref``."""
        sp, eps = self._safe, self.params.launch.eps_lock
        hold = (ref is not None and abs(ref.slope_deg) >= sp.slope_hold and abs(ref.omega_e - ref.omega_c) > eps
                and ref.omega_c < sp.omega_c_safe)
        if hold:
            return self._x_prev, self._u_prev[1], True
        return self.clutch.x_open_mm, 0.0, False

    def safe_command(self) -> TcuCommand:
        """The SafeState command for the current state, without stepping anything (the TCU's
        last word on the bus when it stops)."""
        x_to, T_fc, held = self._safe_clutch(self._last_valid)
        return TcuCommand(phase=LaunchPhase.SafeState, accel_pedal_pct=0.0, T_e_ref=0.0, x_to_ref_mm=x_to,
                          T_fc_ref=T_fc, T_m_ref=0.0, motor_enable=False, theta_cm_hat=self._theta_last,
                          omega_e_ref=self.params.setpoints.omega_idle, omega_c_ref=0.0, clutch_held=held)

    def _setpoints(self, ts: float) -> tuple[np.ndarray, np.ndarray]:
        """Set points at ts, ts + Ts, ..., ts + p Ts (ts = time since the launch start, s)."""
        k = round(ts / self._Ts)
        if abs(ts - k * self._Ts) < 1e-9 and 0 <= k:
            k = min(k, self._sp_last)  # past t_lock + p Ts the set points are constant
            return self._sp_grid[0][k:k + self.mpc.p + 1], self._sp_grid[1][k:k + self.mpc.p + 1]
        return setpoints(ts + self._offsets, self.params.setpoints)

    def step(self, meas: TcuMeasurement) -> TcuCommand:
        """One 10 ms step; never raises on bad data (an invalid measurement leads to SafeState)."""
        prm = self.params
        t = meas.t
        first = self._t_prev is None
        dt = self._Ts if first or not math.isfinite(t) else min(max(t - self._t_prev, 0.0), _MAX_DT_S)
        if math.isfinite(t):
            self._t_prev = t
        # thermal observer: advance over the elapsed interval with what was commanded over it
        if not first and dt > 0.0:
            self.observer.update(dt, *self._obs_in)
        theta = self.observer.theta_cm
        we, wc, ww, Tw = meas.omega_e, meas.omega_c, meas.omega_w, meas.T_w
        finite = all(map(math.isfinite, (t, we, wc, ww, Tw)))
        valid = bool(meas.valid) and finite
        slip_locked = valid and abs(we - wc) < prm.launch.eps_lock
        t_now = t if math.isfinite(t) else (self._t_prev if self._t_prev is not None else 0.0)
        if self._t_first is None:
            self._t_first = t_now
        if not valid:
            self._t_invalid = t_now
        settled = valid and t_now - self._t_invalid >= self._safe.t_settle - 1e-9
        starting = (not self._ever_valid and finite and bool(meas.awaiting_inputs) and not meas.lost_inputs
                    and not meas.bad_inputs and t_now - self._t_first <= self._safe.t_startup + 1e-9)
        prev = self.phase
        if not meas.launch_request:
            self._armed = True
        phase = next_phase(prev, LaunchInputs(valid, bool(meas.launch_request), slip_locked, settled, starting,
                                              self._armed))
        if phase is LaunchPhase.SafeState:
            self._armed = False  # a request held through the fault must be released first
        self.phase = phase
        if valid:
            self._last_valid = meas
            self._ever_valid = True
        held = False
        obs_we, obs_wc = we, wc  # the speeds the observer integrates the slip power with
        sp = prm.setpoints
        status, solve_us, em_on, iters, slack = MpcStatus.Inactive, 0.0, False, 0, 0.0
        pred_e: tuple[float, ...] = ()
        pred_c: tuple[float, ...] = ()
        u_prev = self._u_prev
        if phase is LaunchPhase.Slipping:
            if prev is not LaunchPhase.Slipping:
                self._t_launch = t
                T_e0 = meas.T_e_actual if math.isfinite(meas.T_e_actual) else 0.0
                u_prev = [T_e0, 0.0, 0.0]
                self.mpc.reset(0.0, 0.0)
            r_e, r_c = self._setpoints(t - self._t_launch)
            res = self.mpc.solve((we, ww), u_prev, Tw, r_e[1:], r_c[1:], theta)
            self.last_mpc = res
            T_e, T_fc, T_m = float(res.u[0]), float(res.u[1]), float(res.u[2])
            pedal = self.engine.pedal(T_e, we)
            x_to = self.clutch.position(T_fc)
            motor = self._s == 1 and (res.em_assist or T_m > 0.0)
            w_e_ref, w_c_ref = float(r_e[0]), float(r_c[0])
            status, solve_us, em_on, iters, slack = res.status, res.solve_time_us, res.em_assist, res.iterations, res.slack
            pred_e, pred_c = tuple(res.y_pred[:, 0].tolist()), tuple(res.y_pred[:, 1].tolist())
            clamped = T_fc > 0.0
        elif phase is LaunchPhase.Locked:
            lim, mdl = prm.limits, prm.model
            T_m = max(0.0, u_prev[2] - prm.launch.em_rampout_rate * dt) if self._s else 0.0
            T_e = (Tw / self._r1rd + (mdl.b_e + mdl.b_g) * we - self._s * self._r2_r1 * T_m
                   + prm.launch.K_hold * (sp.omega_lock - we))
            T_e = min(max(T_e, lim.T_e_min), lim.T_e_max)
            T_fc = lim.T_fc_max + (u_prev[1] - lim.T_fc_max) * math.exp(-dt / mdl.tau_c)
            pedal = self.engine.pedal(T_e, we)
            x_to = 0.0
            motor = T_m > 0.0
            w_e_ref = w_c_ref = sp.omega_lock
            clamped = True
        elif phase is LaunchPhase.SafeState:
            T_e = T_m = 0.0
            pedal, motor = 0.0, False
            x_to, T_fc, held = self._safe_clutch(self._last_valid)
            clamped = held and T_fc > 0.0
            if held:
                obs_we, obs_wc = self._last_valid.omega_e, self._last_valid.omega_c
            w_e_ref, w_c_ref = (sp.omega_idle, 0.0)
        else:  # Standby
            T_e = T_fc = T_m = 0.0
            pedal, x_to, motor, clamped = 0.0, self.clutch.x_open_mm, False, False
            w_e_ref, w_c_ref = (sp.omega_idle, 0.0)
        # NaN/inf guard: replace every non-finite numeric output by a safe value
        vals = [pedal, T_e, x_to, T_fc, T_m, theta, solve_us, w_e_ref, w_c_ref, slack]
        if not all(map(math.isfinite, vals)):
            safe = [0.0, 0.0, self.clutch.x_open_mm, 0.0, 0.0, self._theta_last, 0.0, 0.0, 0.0, 0.0]
            bad = [i for i, v in enumerate(vals) if not math.isfinite(v)]
            self.nonfinite_count += len(bad)
            for i in bad:
                vals[i] = safe[i]
            pedal, T_e, x_to, T_fc, T_m, theta, solve_us, w_e_ref, w_c_ref, slack = vals
            if 2 in bad or 3 in bad:  # clutch command replaced: open it entirely
                x_to, T_fc, clamped, held = self.clutch.x_open_mm, 0.0, False, False
            if 4 in bad:
                motor = False
        if pred_e and not (all(map(math.isfinite, pred_e)) and all(map(math.isfinite, pred_c))):
            self.nonfinite_count += 1
            pred_e = pred_c = ()
        self._theta_last = theta
        self._u_prev = [T_e, T_fc, T_m]
        self._x_prev = x_to
        self._obs_in = (T_fc, obs_we, obs_wc, clamped) if valid or held else (0.0, 0.0, 0.0, False)
        return TcuCommand(
            phase=phase, accel_pedal_pct=pedal, T_e_ref=T_e, x_to_ref_mm=x_to, T_fc_ref=T_fc, T_m_ref=T_m,
            motor_enable=bool(motor), theta_cm_hat=theta, em_assist_active=bool(em_on), mpc_status=status,
            mpc_solve_time_us=solve_us, omega_e_ref=w_e_ref, omega_c_ref=w_c_ref,
            omega_e_pred=pred_e, omega_c_pred=pred_c, mpc_iterations=iters, mpc_slack=slack,
            clutch_held=held, invalid_inputs=meas.invalid_inputs,
        )
