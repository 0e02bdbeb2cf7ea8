"""The TCU controller: [P19] Fig. 3 composed into one pure ``step(TcuMeasurement) -> TcuCommand``.

:class:`TcuController` is the launch supervisor (state machine, thermal observer, SafeState,
Locked phase, inversions, NaN guard); the Slipping phase is delegated to a pluggable law of
:mod:`tcu.control.laws` (the paper's MPC, or a conventional PI). The design (what each phase
outputs, the SafeState rule, input validity) is in ``docs/tcu.md``.

Plausibility (:mod:`tcu.control.plausibility`; the hook is :meth:`TcuController._plausibility`): a
measurement valid on the bus is checked against the TCU's own commands and models; a fault whose
reaction is SafeState is handled as an invalid measurement (the SafeState decisions then use the last
measurement nothing was suspect in, and the clutch is never held while the engine is below the
no-kill limit or its speed is implausible); an inverter fault or an EM that does not follow switches
the EM off for the rest of the launch (T_m^ref = 0, EM disabled at once, the law's EM bound 0, as in
ICE mode); lock-up is declared only with the checks' consent (small slip on two paths, nothing
suspect).
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from tcu.control.inversions import ClutchModelInverse, EngineMapInverse
from tcu.control.launch import LaunchInputs, next_phase
from tcu.control.laws import LAWS, SlipLaw, make_law
from tcu.control.plausibility import Plausibility, Verdict
from tcu.control.setpoints import setpoints
from tcu.control.thermal_observer import ThermalObserver
from tcu.interface import Controller, LaunchPhase, MpcStatus, TcuCommand, TcuMeasurement
from tcu.params import TcuParams

__all__ = ["TcuController", "make_controller", "CONTROLLERS"]

_MAX_DT_S = 1.0  # a longer gap (e.g. a stalled bus) advances the observer by at most this
#: the names :func:`make_controller` accepts
CONTROLLERS = tuple(LAWS)


class TcuController:
    """The whole TCU control law, without a bus (a :class:`tcu.interface.Controller`).

    :param params: TCU parameters (:func:`tcu.params.load_tcu_params`).
    :param mode: ``'hev'`` (EM may assist) or ``'ice'`` (s = 0, EM never used).
    :param theta_cm_0: initial clutch temperature estimate of the observer, °C: one value for all three
        nodes, or (θ_b, θ_cm, θ_fs) (a saved estimate, :mod:`tcu.state`).
    :param law: the Slipping-phase law, or its name (``'mpc'``, default, or ``'pi'``).
    :param plausibility: run the plausibility checks (default); False only for unit tests of the control
        law fed with synthetic measurements that no plant could produce.
    :raises ConfigError: (ValueError) on an unknown mode or law.
    """

    def __init__(self, params: TcuParams, mode: str = "hev", theta_cm_0: float | tuple[float, float, float] = 40.0,
                 law: SlipLaw | str = "mpc", plausibility: bool = True):
        self.law = make_law(law, params, mode) if isinstance(law, str) else law
        self.params = params
        self.mode = mode
        self.limits = params.limits
        self.max_bad = params.safe_state.max_bad
        self.period_s = params.mpc.Ts
        self.observer = ThermalObserver(params.observer, theta_cm_0, dt_nominal=params.mpc.Ts,
                                        tau_c=params.model.tau_c)
        self.engine = EngineMapInverse(params.engine_map)
        self.clutch = ClutchModelInverse(params.clutch_model)
        self.phase = LaunchPhase.Standby
        self.nonfinite_count = 0  #: command fields replaced by the NaN/inf guard, cumulative
        mdl = params.model
        self._s = 1 if mode == "hev" else 0
        self._r1rd = mdl.r_1 * mdl.r_d
        self._r2_r1 = mdl.r_2 / mdl.r_1
        self._J_lock = mdl.J_ef + mdl.J_v(self._s) / self._r1rd**2  # locked driveline at the engine shaft, kg·m²
        self._Ts = params.mpc.Ts
        self._t_prev: float | None = None
        self._t_launch = 0.0
        self._u_prev = (0.0, 0.0, 0.0)  # last commanded [T_e, T_fc, T_m], N·m
        self._obs_in = (0.0, 0.0, 0.0, False)  # (T_fc_ref, ω_e, ω_c, clamped) held since the last step
        self._theta_last = self.observer.theta_cm
        self._safe = params.safe_state
        self._x_prev = self.clutch.x_open_mm  # last commanded throwout position, mm
        self._last_valid: TcuMeasurement | None = None  # the SafeState decisions' measurement
        self._t_invalid = -math.inf  # time of the last invalid measurement, s
        self._t_first: float | None = None  # time of the first step (start-up window), s
        self._ever_valid = False
        self._armed = True  # a launch request may start a launch (cleared by a SafeState)
        self.checks = Plausibility(params, mode) if plausibility else None
        self.last_verdict = Verdict()
        self._last_cmd: TcuCommand | None = None
        self._em_off = False  # the EM is off for the rest of the launch
        self._force_open = False  # SafeState must open the clutch, never hold it
        self._engine_blind = False  # this step's engine speed is not known (ECM_Status lost, bad or awaited)
        #: while SafeState opens a clutch with the engine speed unknown: (until when, s; the pedal, %, and
        #: T_e^ref, N·m, kept until then)
        self._kept: tuple[float, float, float] | None = None

    @property
    def theta_cm_hat(self) -> float:
        """Current clutch-material estimate, °C."""
        return self.observer.theta_cm

    # ------------------------------------------------------------------ SafeState clutch rule
    def _safe_clutch(self, ref: TcuMeasurement | None) -> tuple[float, float, bool]:
        """SafeState clutch: ``(x_to_ref_mm, T_fc_ref, held)`` from the last valid measurement ``ref``:
        hold on a slope while slipping slowly, else open (docs/tcu.md, "SafeState")."""
        sp, eps = self._safe, self.params.launch.eps_lock
        hold = (ref is not None and abs(ref.slope_deg) >= sp.slope_hold and abs(ref.omega_e - ref.omega_c) > eps
                and ref.omega_c < sp.omega_c_safe and not self._force_open and not self._engine_blind)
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

    # ------------------------------------------------------------------ one step
    def step(self, meas: TcuMeasurement) -> TcuCommand:
        """One 10 ms step; never raises on bad data (an invalid measurement leads to SafeState)."""
        dt, theta = self._advance_observer(meas.t)
        valid, phase, prev = self._transition(meas)
        if phase is LaunchPhase.Slipping:
            out = self._slipping(meas, theta, prev is not LaunchPhase.Slipping)
        elif phase is LaunchPhase.Locked:
            out = self._locked(meas, dt)
        elif phase is LaunchPhase.SafeState:
            out = self._safe_state(meas.t)
        else:
            out = self._standby()
        out["theta_cm_hat"] = theta
        self._guard(out)
        obs_we, obs_wc = out.pop("_obs_speeds", (meas.omega_e, meas.omega_c))
        clamped = out.pop("_clamped")
        self._theta_last = out["theta_cm_hat"]
        self._u_prev = (out["T_e_ref"], out["T_fc_ref"], out["T_m_ref"])
        self._x_prev = out["x_to_ref_mm"]
        held = out["clutch_held"]
        self._obs_in = (out["T_fc_ref"], obs_we, obs_wc, clamped) if valid or held else (0.0, 0.0, 0.0, False)
        self._last_cmd = TcuCommand(phase=phase, invalid_inputs=meas.invalid_inputs,
                                    plausibility_faults=self.last_verdict.faults, em_inhibited=self._em_off, **out)
        return self._last_cmd

    def _advance_observer(self, t: float) -> tuple[float, float]:
        """Advance the thermal observer over the elapsed interval with what was commanded over it;
        return ``(dt, θ̂_cm)``."""
        first = self._t_prev is None
        dt = self._Ts if first or not math.isfinite(t) else min(max(t - self._t_prev, 0.0), _MAX_DT_S)
        if math.isfinite(t):
            self._t_prev = t
        if not first and dt > 0.0:
            self.observer.update(dt, *self._obs_in)
        return dt, self.observer.theta_cm

    def _plausibility(self, meas: TcuMeasurement) -> Verdict:
        """The plausibility hook: this measurement's :class:`Verdict` against the last command; keeps
        the EM off for the rest of a launch once a check switched it off."""
        if self.checks is None:
            v = Verdict(lock_ok=abs(meas.omega_e - meas.omega_c) < self.params.launch.eps_lock)
        else:
            v = self.checks.update(meas, self._last_cmd, self.phase)
        self.last_verdict = v
        self._force_open = v.open_clutch
        if v.em_off:
            self._em_off = True
        elif self.phase is LaunchPhase.Standby:
            self._em_off = False  # a new launch may use the EM again
        return v

    def _transition(self, meas: TcuMeasurement) -> tuple[bool, LaunchPhase, LaunchPhase]:
        """Input validity, plausibility and the state machine's step: ``(valid, phase, previous phase)``."""
        t = meas.t
        finite = all(map(math.isfinite, (t, meas.omega_e, meas.omega_c, meas.omega_w, meas.T_w)))
        valid = bool(meas.valid) and finite
        self._engine_blind = not valid and ("ECM_Status" in meas.invalid_inputs or not math.isfinite(meas.omega_e))
        if not self._engine_blind:
            self._kept = None
        verdict = self._plausibility(meas)
        plausible = not verdict.safe_state
        slip_locked = valid and verdict.lock_ok
        t_now = t if math.isfinite(t) else (self._t_prev if self._t_prev is not None else 0.0)
        if self._t_first is None:
            self._t_first = t_now
        if not (valid and plausible):
            self._t_invalid = t_now
        settled = valid and plausible and t_now - self._t_invalid >= self._safe.t_settle - 1e-9
        starting = (not self._ever_valid and finite and bool(meas.awaiting_inputs) and not meas.lost_inputs
                    and not meas.bad_inputs and t_now - self._t_first <= self._safe.t_startup + 1e-9)
        prev = self.phase
        if not meas.launch_request:
            self._armed = True
        phase = next_phase(prev, LaunchInputs(valid, bool(meas.launch_request), slip_locked, settled, starting,
                                              self._armed, plausible))
        if phase is LaunchPhase.SafeState:
            self._armed = False  # a request held through the fault must be released first
        self.phase = phase
        if valid and plausible and not verdict.suspects:
            self._last_valid = meas
        if valid:
            self._ever_valid = True
        return valid, phase, prev

    # ------------------------------------------------------------------ phases
    def _slipping(self, meas: TcuMeasurement, theta: float, starting: bool) -> dict[str, Any]:
        """The law's torques through the inversions: pedal from the engine map at the measured ω_e,
        throwout position from the nominal clutch model."""
        u_prev = self._u_prev
        if starting:  # the set points' time base is the Standby → Slipping transition
            self._t_launch = meas.t
            u_prev = (meas.T_e_actual if math.isfinite(meas.T_e_actual) else 0.0, 0.0, 0.0)
            self.law.start(meas)
        em_on = not self._em_off
        o = self.law.step(meas, meas.t - self._t_launch, theta, u_prev, em_on)
        T_m = o.T_m if em_on else 0.0
        return dict(accel_pedal_pct=self.engine.pedal(o.T_e, meas.omega_e), T_e_ref=o.T_e,
                    x_to_ref_mm=self.clutch.position(o.T_fc), T_fc_ref=o.T_fc, T_m_ref=T_m,
                    motor_enable=self._s == 1 and em_on and (o.em_assist or T_m > 0.0), em_assist_active=o.em_assist,
                    mpc_status=o.status, mpc_solve_time_us=o.solve_time_us, omega_e_ref=o.omega_e_ref,
                    omega_c_ref=o.omega_c_ref, omega_e_pred=o.omega_e_pred, omega_c_pred=o.omega_c_pred,
                    mpc_iterations=o.iterations, mpc_slack=o.slack, clutch_held=False, _clamped=o.T_fc > 0.0)

    def _locked(self, meas: TcuMeasurement, dt: float) -> dict[str, Any]:
        """Clutch to rest (fully engaged: T_fc^ref = T_fc,max, the actuator's lag is the observer's), EM
        ramped out, engine torque for the locked driveline: the set points' clutch acceleration (so the
        acceleration goes on through lock-up), the road load, and a slow pull to ω_lock (docs/tcu.md,
        "Locked")."""
        prm, lim, mdl = self.params, self.params.limits, self.params.model
        we, u_prev = meas.omega_e, self._u_prev
        T_m = max(0.0, u_prev[2] - prm.launch.em_rampout_rate * dt) if self._s and not self._em_off else 0.0
        ts = meas.t - self._t_launch
        w_c = setpoints(np.array((ts, ts + self._Ts)), prm.setpoints)[1]
        T_e = (self._J_lock * float(w_c[1] - w_c[0]) / self._Ts + meas.T_w / self._r1rd + (mdl.b_e + mdl.b_g) * we
               - self._s * self._r2_r1 * T_m + prm.launch.K_hold * (prm.setpoints.omega_lock - we))
        T_e = min(max(T_e, lim.T_e_min), lim.T_e_max)
        T_fc = lim.T_fc_max
        w_lock = prm.setpoints.omega_lock
        return dict(self._idle_fields(), accel_pedal_pct=self.engine.pedal(T_e, we), T_e_ref=T_e, x_to_ref_mm=0.0,
                    T_fc_ref=T_fc, T_m_ref=T_m, motor_enable=T_m > 0.0, omega_e_ref=w_lock, omega_c_ref=w_lock,
                    _clamped=True)

    def _safe_state(self, t: float) -> dict[str, Any]:
        """EM off, engine to idle, clutch held or opened by the SafeState rule; a held clutch keeps
        feeding the observer with the last valid speeds. With the engine speed unknown the clutch is
        opened, never held, and the engine keeps the torque it was asked for until the clutch, released
        through its actuator's lag, stops dragging it (docs/tcu.md, "SafeState")."""
        x_to, T_fc, held = self._safe_clutch(self._last_valid)
        out = dict(self._idle_fields(), x_to_ref_mm=x_to, T_fc_ref=T_fc, clutch_held=held, _clamped=held and T_fc > 0.0)
        last = self._last_cmd
        if self._engine_blind and last is not None:
            if self._kept is None:  # from the last position the clutch was seen at (or asked for), a cycle late
                ref = self._last_valid
                x = ref.x_to_actual_mm if ref is not None and math.isfinite(ref.x_to_actual_mm) else self._x_prev
                until = t + self._Ts + self.clutch.t_to_kiss(min(x, self._x_prev), self.params.model.tau_c)
                self._kept = (until, last.accel_pedal_pct, last.T_e_ref)
            until, pedal, T_e = self._kept
            if t <= until + 1e-9:
                out.update(accel_pedal_pct=pedal, T_e_ref=T_e)
        if "engine_underspeed" in self.last_verdict.suspects and last is not None:
            # anti-stall: while the clutch drags the engine towards no-kill, the engine keeps the torque it
            # was asked for (pedal 0 would take it away for the ECM's idle governor to give back later)
            out.update(accel_pedal_pct=last.accel_pedal_pct, T_e_ref=last.T_e_ref)
        if held:
            out["_obs_speeds"] = (self._last_valid.omega_e, self._last_valid.omega_c)
        return out

    def _standby(self) -> dict[str, Any]:
        """Clutch open, engine idling (pedal 0 %), EM off."""
        return dict(self._idle_fields(), _clamped=False)

    def _idle_fields(self) -> dict[str, Any]:
        return dict(accel_pedal_pct=0.0, T_e_ref=0.0, x_to_ref_mm=self.clutch.x_open_mm, T_fc_ref=0.0, T_m_ref=0.0,
                    motor_enable=False, em_assist_active=False, mpc_status=MpcStatus.Inactive, mpc_solve_time_us=0.0,
                    omega_e_ref=self.params.setpoints.omega_idle, omega_c_ref=0.0, omega_e_pred=(), omega_c_pred=(),
                    mpc_iterations=0, mpc_slack=0.0, clutch_held=False)

    # ------------------------------------------------------------------ NaN/inf guard
    def _guard(self, out: dict[str, Any]) -> None:
        """Replace every non-finite command field by its safe value (:meth:`_safe_values`), with the
        fields that act together: a non-finite pedal or engine torque idles the engine, a non-finite
        clutch field opens the clutch, a non-finite EM torque disables the EM."""
        bad = [k for k in _GUARDED if not math.isfinite(out[k])]
        for k in ("omega_e_pred", "omega_c_pred"):
            if not all(map(math.isfinite, out[k])):
                bad.append(k)
        if not bad:
            return
        self.nonfinite_count += len(bad)
        safe = self._safe_values()
        for k in bad:
            for f in _TOGETHER.get(k, (k,)):
                out[f] = safe[f]
        if any(_TOGETHER.get(k) is _CLUTCH for k in bad):
            out["_clamped"] = False  # an opened clutch: no slip power for the observer

    def _safe_values(self) -> dict[str, Any]:
        """The safe value of each guarded command field."""
        return dict(accel_pedal_pct=0.0, T_e_ref=0.0, x_to_ref_mm=self.clutch.x_open_mm, T_fc_ref=0.0, clutch_held=False,
                    T_m_ref=0.0, motor_enable=False, theta_cm_hat=self._theta_last, mpc_solve_time_us=0.0,
                    omega_e_ref=0.0, omega_c_ref=0.0, mpc_slack=0.0, omega_e_pred=(), omega_c_pred=())


#: numeric command fields the NaN/inf guard checks
_GUARDED = ("accel_pedal_pct", "T_e_ref", "x_to_ref_mm", "T_fc_ref", "T_m_ref", "theta_cm_hat", "mpc_solve_time_us",
            "omega_e_ref", "omega_c_ref", "mpc_slack")
_ENGINE = ("accel_pedal_pct", "T_e_ref")
_CLUTCH = ("x_to_ref_mm", "T_fc_ref", "clutch_held")
_EM = ("T_m_ref", "motor_enable")
_PRED = ("omega_e_pred", "omega_c_pred")
#: a field's group: replaced together when one of them is not finite
_TOGETHER = {f: g for g in (_ENGINE, _CLUTCH, _EM, _PRED) for f in g}


def make_controller(name: str, params: TcuParams, mode: str = "hev", theta_0: float = 40.0) -> Controller:
    """The TCU controller with the Slipping-phase law ``name`` (one of :data:`CONTROLLERS`).

    :raises ConfigError: (ValueError) on an unknown name or mode.
    """
    return TcuController(params, mode, theta_0, law=name)
