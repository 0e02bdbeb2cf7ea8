"""The TCU controller: [P19] Fig. 3 composed into one pure ``step(TcuMeasurement) -> TcuCommand``.

:class:`TcuController` is the launch supervisor (state machine, thermal observer, SafeState,
Locked phase, inversions, NaN guard); the Slipping phase is delegated to a pluggable law of
:mod:`tcu.control.laws` (the paper's MPC, or a conventional PI). The design (what each phase
outputs, the SafeState rule, input validity) is in ``docs/tcu.md``.

Plausibility (:mod:`tcu.control.plausibility`; the hook is :meth:`TcuController._plausibility`): a
measurement valid on the bus is checked against the TCU's own commands and models; a fault whose
reaction is SafeState is handled as an invalid measurement (the SafeState decisions then use the last
measurement nothing was suspect in, and the clutch is never held while the engine is below the
no-kill limit or its speed is implausible); an inverter or a BMS fault, an EM that does not follow or a
battery value that does not fit switches the EM off for the rest of the launch (T_m^ref = 0, EM disabled
at once, the law's EM bound 0, as in ICE mode); lock-up is declared only with the checks' consent (small
slip on two paths, nothing suspect).

Each step the EM's torque is bounded by the EM's and the battery's limits and the SOC reserve
(:mod:`tcu.control.em_limits`): the law's EM move, the torque the final approach holds and the Locked
phase's ramp-out.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any


from tcu.control.adaptation import BuildUpFit, ClutchCharacteristic, EngineMapOffset, Learnt
from tcu.control.em_limits import EmLimits
from tcu.control.final_approach import FinalApproach
from tcu.control.inversions import ClutchModelInverse, EngineMapInverse
from tcu.control.launch import LaunchInputs, next_phase
from tcu.control.laws import LAWS, SlipLaw, make_law
from tcu.control.plausibility import CHECKS, OPEN_CLUTCH, SAFE_STATE, Plausibility, Verdict
from tcu.control.thermal_observer import ThermalObserver
from tcu.interface import LaunchPhase, MpcStatus, TcuCommand, TcuMeasurement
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
    :param learnt: what an earlier TCU learnt of this car (:class:`tcu.control.adaptation.Learnt`, the
        ``--state`` file's); default: nothing, the nominal models.
    :raises ConfigError: (ValueError) on an unknown mode or law.
    """

    def __init__(self, params: TcuParams, mode: str = "hev", theta_cm_0: float | tuple[float, float, float] = 40.0,
                 law: SlipLaw | str = "mpc", plausibility: bool = True, learnt: Learnt | None = None):
        self.law = make_law(law, params, mode) if isinstance(law, str) else law
        self.params = params
        self.mode = mode
        self.limits = params.limits
        self.max_bad = params.safe_state.max_bad
        self.period_s = params.mpc.Ts
        self.observer = ThermalObserver(params.observer, theta_cm_0, dt_nominal=params.mpc.Ts,
                                        tau_c=params.model.tau_c)
        self.engine = EngineMapInverse(params.engine_map)
        #: the engine's torque beyond the nominal map, learnt every step of a launch (tcu.control.adaptation)
        self.engine_offset = EngineMapOffset(self.engine, params.envelope,
                                             params.setpoints.omega_idle + params.plausibility.omega_governor,
                                             params.mpc.Ts)
        self.clutch = ClutchModelInverse(params.clutch_model)
        #: what was learnt of the car (bounded by the envelope), carried from launch to launch
        self.learnt = (learnt or Learnt.nominal(params)).bounded(params)
        self.clutch_fit = ClutchCharacteristic(self.clutch, params)
        self.buildup_fit = BuildUpFit(self.engine, params.envelope, params.mpc.Ts, params.engine_map.T_limit_tol)
        #: the end of every launch's slip, whatever the law (tcu.control.final_approach): of a launch, and of a launch
        #: that starts warned of fade (its own set points, ``[fade].t_lock_factor``)
        warned_sp = params.fade.setpoints(params.setpoints, mode)
        self._finals = (FinalApproach(params),) * 2 if warned_sp == params.setpoints else (
            FinalApproach(params), FinalApproach(params, warned_sp))
        self.final = self._finals[0]
        #: this (or the last) launch started warned of fade and is shifted towards the EM and engaged sooner
        self.launch_warned = False
        #: the EM torque bound of each step inside the EM's and the battery's limits (tcu.control.em_limits)
        self.em_limits = EmLimits(params, mode)
        self._T_m_bound = params.limits.T_m_min  # this step's bound, N·m
        # (t, ω_e, ω̇_c, the locked model's miss of the last request, N·m) at lock-up, while Locked
        self._lock: tuple[float, float, float, float] | None = None
        self._pedal_lock = math.nan  # the driver's pedal at lock-up, %
        self._handed = False  # Locked: the driver has taken the engine back
        self._prev_meas: TcuMeasurement | None = None  # the last step's measurement, when trusted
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
        self._inhibited = False  # fade protection: θ̂_cm reached [fade].theta_crit, not yet below theta_resume
        self.checks = Plausibility(params, mode) if plausibility else None
        self.last_verdict = Verdict()
        self._last_cmd: TcuCommand | None = None
        self._em_off = False  # the EM is off for the rest of the launch
        self._force_open = False  # SafeState must open the clutch, never hold it
        self._safe_cause = ""  # why SafeState was entered, held while in it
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
        self._T_m_bound = bound = self.em_limits.bound(meas)
        self._learn(meas, valid, phase, prev)
        if phase is not LaunchPhase.Locked:
            self._lock = None
        if phase is LaunchPhase.Slipping:
            out = self._slipping(meas, theta, prev is not LaunchPhase.Slipping)
        elif phase is LaunchPhase.Locked:
            out = self._locked(meas, dt)
        elif phase is LaunchPhase.SafeState:
            out = self._safe_state(meas.t)
        else:
            out = self._standby(meas)
        out["theta_cm_hat"] = theta
        self._guard(out)
        obs_we, obs_wc = out.pop("_obs_speeds", (meas.omega_e, meas.omega_c))
        clamped = out.pop("_clamped")
        self._theta_last = out["theta_cm_hat"]
        self._u_prev = (out["T_e_ref"], out["T_fc_ref"], out["T_m_ref"])
        self._x_prev = out["x_to_ref_mm"]
        held = out["clutch_held"]
        self._obs_in = (out["T_fc_ref"], obs_we, obs_wc, clamped) if valid or held else (0.0, 0.0, 0.0, False)
        limited = self.em_limits.limited(bound, out["T_m_ref"], out["em_assist_active"] and not self._em_off)
        self._last_cmd = TcuCommand(phase=phase, invalid_inputs=meas.invalid_inputs,
                                    plausibility_faults=self.last_verdict.faults, em_inhibited=self._em_off,
                                    safe_state_cause=self._safe_cause, adaptation=self._adaptation(),
                                    T_m_bound=bound, em_limited=limited,
                                    fade_warning=theta >= self.params.fade.theta_warn,
                                    launch_inhibited=self._inhibited, **out)
        return self._last_cmd

    def _advance_observer(self, t: float) -> tuple[float, float]:
        """Advance the thermal observer over the elapsed interval with what was commanded over it;
        return ``(dt, θ̂_cm)``."""
        first = self._t_prev is None
        dt = self._Ts if self._t_prev is None or not math.isfinite(t) else min(max(t - self._t_prev, 0.0), _MAX_DT_S)
        if math.isfinite(t):
            self._t_prev = t
        if not first and dt > 0.0:
            self.observer.update(dt, *self._obs_in)
        return dt, self.observer.theta_cm

    def _adaptation(self) -> tuple[tuple[str, float], ...]:
        """What the TCU knows of the car now (:attr:`TcuCommand.adaptation`)."""
        return (("T_NA", self.learnt.T_NA), ("tau_tb", self.learnt.tau_tb), ("clutch_scale", self.clutch.scale),
                ("kiss_shift_mm", self.clutch.shift_mm), ("engine_offset_Nm", self.engine_offset.dT))

    def _learn(self, meas: TcuMeasurement, valid: bool, phase: LaunchPhase, prev: LaunchPhase) -> None:
        """Adaptation (:mod:`tcu.control.adaptation`), from valid measurements nothing is suspect in: at a
        launch's start the models take what was learnt before; while it slips, the engine's answer to the
        last pedal and the clutch's characteristic from eq. (1); at its lock-up, the launch's lesson is
        kept in :attr:`learnt`."""
        launching = (LaunchPhase.Slipping, LaunchPhase.Locked)
        trusted = valid and not self.last_verdict.suspects
        last, self._prev_meas = self._prev_meas, meas if trusted else None
        if self.buildup_fit.pending:  # the last launch's build-up fit, a few rows a step after its lock-up
            fit = self.buildup_fit
            self._learnt_buildup(fit.finish() if phase is LaunchPhase.Slipping else fit.advance(fit.ROWS_PER_STEP))
        if phase is LaunchPhase.Slipping and prev is not LaunchPhase.Slipping:
            self.engine_offset.reset()
            self.clutch.adapt(self.learnt.clutch_scale, self.learnt.kiss_shift_mm)
            self.clutch_fit.reset(self.learnt.clutch_scale, self.learnt.kiss_shift_mm)
            self.buildup_fit.reset()
            self.law.adapt(self.learnt.engine_map(self.params.engine_map))
            return
        if not (trusted and phase in launching and prev in launching and self._last_cmd is not None):
            return
        self.engine_offset.observe(meas.T_e_actual, meas.omega_e, self._last_cmd.accel_pedal_pct)
        if phase is LaunchPhase.Slipping and last is not None:
            self.clutch_fit.observe(last, meas)
            self.clutch.adapt(*self.clutch_fit.estimate())
            self.buildup_fit.observe(self._last_cmd.T_e_ref, meas.T_e_actual, meas.omega_e)
        elif phase is LaunchPhase.Locked and prev is LaunchPhase.Slipping:
            scale, shift = self.clutch_fit.estimate()
            self.learnt = Learnt(self.learnt.T_NA, self.learnt.tau_tb, scale, shift,
                                 self.learnt.launches + 1).bounded(self.params)
            self.buildup_fit.start()  # T_NA and tau_tb follow from the steps after lock-up (BuildUpFit.advance)

    def _learnt_buildup(self, fit: tuple[float, float] | None) -> None:
        """The engine's build-up fitted to the last launch, once its fit is over (None: not yet)."""
        if fit is not None:
            self.learnt = dataclasses.replace(self.learnt, T_NA=fit[0], tau_tb=fit[1]).bounded(self.params)

    def _plausibility(self, meas: TcuMeasurement) -> Verdict:
        """The plausibility hook: this measurement's :class:`Verdict` against the last command; keeps
        the EM off for the rest of a launch once a check switched it off."""
        if self.checks is None:
            v = Verdict(lock_ok=abs(meas.omega_e - meas.omega_c) < self.params.launch.eps_lock)
        else:
            self.checks.theta_hat = self.observer.theta_cm  # the clutch's fade is read at the estimate
            learnt = self.clutch_fit.samples >= self.clutch_fit.N_MIN or self.learnt.launches > 0
            self.checks.adapted = self.clutch if learnt else None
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
        lp = self.params.launch
        # a stop in Locked: off the accelerator, the engine down to the opening speed (NaN pedal: not stopping)
        stopping = prev is LaunchPhase.Locked and meas.driver_pedal_pct < lp.pedal_off and meas.omega_e <= lp.omega_open
        fd, theta = self.params.fade, self.observer.theta_cm
        if theta >= fd.theta_crit:
            self._inhibited = True
        elif theta < fd.theta_resume:
            self._inhibited = False
        # an inhibited launch is not started (a launch under way goes on: aborting it on a hill is worse)
        phase = next_phase(prev, LaunchInputs(valid, bool(meas.launch_request), slip_locked, settled, starting,
                                              self._armed and not self._inhibited, plausible, stopping))
        if stopping and phase is LaunchPhase.Standby:
            self._armed = False  # the request still held rolls the car to its stop: the next launch is a new press
        if phase is LaunchPhase.SafeState:
            self._armed = False  # a request held through the fault must be released first
            if prev is not LaunchPhase.SafeState:
                self._safe_cause = self._cause(meas, valid, verdict)
        else:
            self._safe_cause = ""
        self.phase = phase
        if valid and plausible and not verdict.suspects:
            self._last_valid = meas
        if valid:
            self._ever_valid = True
        return valid, phase, prev

    @staticmethod
    def _cause(meas: TcuMeasurement, valid: bool, verdict: Verdict) -> str:
        """Why this step enters SafeState (``TCU_EngineRequest.SafeStateCause``): with the measurement invalid, the
        first input lost, bad or missing (or a non-finite value); else the first plausibility fault whose
        reaction is SafeState."""
        if not valid:
            for kind, names in (("lost", meas.lost_inputs), ("bad", meas.bad_inputs), ("missing", meas.awaiting_inputs)):
                if names:
                    return f"{names[0]}_{kind}"
            return "measurement_nonfinite"
        return next((f for f in verdict.faults if CHECKS[f].reaction in (SAFE_STATE, OPEN_CLUTCH)), "")

    # ------------------------------------------------------------------ phases
    def _slipping(self, meas: TcuMeasurement, theta: float, starting: bool) -> dict[str, Any]:
        """The law's torques through the inversions: pedal from the engine map at the measured ω_e,
        throwout position from the nominal clutch model."""
        u_prev = self._u_prev
        if starting:  # the set points' time base is the Standby → Slipping transition
            self._t_launch = meas.t
            u_prev = (meas.T_e_actual if math.isfinite(meas.T_e_actual) else 0.0, 0.0, 0.0)
            # fade protection: a launch that starts warned is shifted for its whole length; one that becomes warned
            # on its way is not changed (docs/tcu.md, "Fade protection")
            fd = self.params.fade
            self.launch_warned = warned = bool(fd.shift) and theta >= fd.theta_warn
            self.law.start(meas, warned)
            self.final = self._finals[warned]
            self.final.reset()
        em_on = not self._em_off
        ts = meas.t - self._t_launch
        if self.final.update(ts, meas) and not starting:
            return self._final_approach(meas, em_on)
        o = self.law.step(meas, ts, theta, u_prev, em_on, self._T_m_bound)
        # within this step's EM bound; a non-finite torque is the NaN guard's (it disables the EM)
        T_m = (min(o.T_m, self._T_m_bound) if math.isfinite(o.T_m) else o.T_m) if em_on else 0.0
        return dict(accel_pedal_pct=self.engine_offset.pedal(o.T_e, meas.omega_e), T_e_ref=o.T_e,
                    x_to_ref_mm=self.clutch.position(o.T_fc), T_fc_ref=o.T_fc, T_m_ref=T_m,
                    # an EM its bound allows no torque is not enabled either (the inverter's losses would drain the pack)
                    motor_enable=self._s == 1 and em_on and ((o.em_assist and self._T_m_bound > 0.0) or T_m > 0.0),
                    em_assist_active=o.em_assist,
                    mpc_status=o.status, mpc_solve_time_us=o.solve_time_us, omega_e_ref=o.omega_e_ref,
                    omega_c_ref=o.omega_c_ref, omega_e_pred=o.omega_e_pred, omega_c_pred=o.omega_c_pred,
                    mpc_iterations=o.iterations, mpc_slack=o.slack, clutch_held=False, _clamped=o.T_fc > 0.0)

    def _final_approach(self, meas: TcuMeasurement, em_on: bool) -> dict[str, Any]:
        """The end of the slip (:mod:`tcu.control.final_approach`): the clutch and the EM held at their last
        requests, the engine alone bringing ω_e onto ω_c along the plan; an engine that cannot give what the
        plan asks (boost-limited: it gave less than the last request) has the clutch released by what it
        lacks, so the plan still holds (the engine decelerating faster than planned closed the slip at
        200 rad/s² into the lock-up otherwise)."""
        lim, last = self.limits, self._last_cmd
        ts = meas.t - self._t_launch
        T_e = min(max(self.final.engine_torque(ts, meas), lim.T_e_min), lim.T_e_max)
        T_m = min(last.T_m_ref, self._T_m_bound) if em_on and last is not None else 0.0
        x, T_fc = (last.x_to_ref_mm, last.T_fc_ref) if last is not None else (self.clutch.position(0.0), 0.0)
        tol = self.params.engine_map.T_limit_tol
        if last is not None and math.isfinite(meas.T_e_actual) and meas.T_e_actual < last.T_e_ref - tol:
            T_fc = max(0.0, T_fc - max(0.0, T_e - meas.T_e_actual - tol))
            x = self.clutch.position(T_fc)
        if last is not None and math.isfinite(meas.T_e_actual):
            # the pedal moved by the torque still missing, through the map's slope: the engine's own answer to
            # the last pedal is the base, not the nominal map (which misses another engine by up to 10 %)
            pedal = self.engine.pedal_step(last.accel_pedal_pct, T_e - meas.T_e_actual, meas.omega_e)
        else:
            pedal = self.engine_offset.pedal(T_e, meas.omega_e)
        return dict(accel_pedal_pct=pedal, T_e_ref=T_e, x_to_ref_mm=x,
                    T_fc_ref=T_fc, T_m_ref=T_m, motor_enable=self._s == 1 and em_on and T_m > 0.0,
                    em_assist_active=last.em_assist_active if last is not None else False,
                    mpc_status=MpcStatus.Solved, mpc_solve_time_us=0.0, omega_c_ref=meas.omega_c,
                    omega_e_ref=meas.omega_c + self.final.plan(ts)[0], omega_e_pred=(),
                    omega_c_pred=(), mpc_iterations=0, mpc_slack=0.0, clutch_held=False, _clamped=T_fc > 0.0)

    def _locked(self, meas: TcuMeasurement, dt: float) -> dict[str, Any]:
        """Clutch to rest (fully engaged: T_fc^ref = T_fc,max, the actuator's lag is the observer's), EM
        ramped out, engine torque for the locked driveline (parameters.md §1.2): the road load and an
        acceleration that goes on from the one the car had at lock-up and fades out with ``T_accel`` (or
        slower, so the car's jerk stays under ``jerk_max``), with what this model missed of the last
        Slipping request at lock-up (another car's mass, engine, road load estimate) fading as well,
        held to the speed that acceleration leads to by a slow ``K_hold`` (docs/tcu.md, "Locked"): the
        driver gets the engine back without a torque step at the lock-up."""
        prm, lim, mdl = self.params, self.params.limits, self.params.model
        we, u_prev = meas.omega_e, self._u_prev
        T_m = (min(max(0.0, u_prev[2] - prm.launch.em_rampout_rate * dt), self._T_m_bound)
               if self._s and not self._em_off else 0.0)
        T_regen = self._regen(meas)
        if T_regen < 0.0:  # the driver brakes: the EM's assist is over, it regenerates
            T_m = T_regen
        locked = lambda a, w_ref: (self._J_lock * a + meas.T_w / self._r1rd + (mdl.b_e + mdl.b_g) * we  # noqa: E731
                                   - self._s * self._r2_r1 * T_m + prm.launch.K_hold * (w_ref - we))
        if self._lock is None:  # the first Locked step: the acceleration and speed at lock-up, and what the
            a_L = self.final.clutch_acceleration()  # model of the locked driveline misses of the last request
            T_off = u_prev[0] - locked(a_L, we) if math.isfinite(u_prev[0]) else 0.0
            self._lock = (meas.t, we, a_L, T_off)
            self._pedal_lock, self._handed = meas.driver_pedal_pct, False
        t_L, w_L, a_L, T_off = self._lock
        # no faster than the jerk limit: the vehicle's acceleration a_L R_w/(r_1 r_d) fades within T_a
        T_a = max(prm.launch.T_accel, abs(a_L) * prm.plausibility.R_w / self._r1rd / prm.launch.jerk_max)
        fade = math.exp(-max(meas.t - t_L, 0.0) / T_a)
        w_ref = w_L + a_L * T_a * (1.0 - fade)
        T_e = locked(a_L * fade, w_ref) + T_off * fade  # the model's miss fades with the acceleration: no step
        T_e = min(max(T_e, lim.T_e_min), lim.T_e_max)
        handover = self._handover(meas, dt)
        if handover is not None:
            T_e, pedal = handover
        else:
            pedal = self.engine_offset.pedal(T_e, we)
        return dict(self._idle_fields(), accel_pedal_pct=pedal, T_e_ref=T_e, x_to_ref_mm=0.0,
                    T_fc_ref=lim.T_fc_max, T_m_ref=T_m, motor_enable=T_m != 0.0, omega_e_ref=w_ref, omega_c_ref=w_ref,
                    _clamped=True)

    def _handover(self, meas: TcuMeasurement, dt: float) -> tuple[float, float] | None:
        """Locked, the engine back to the driver (issue 22): once the driver's pedal has moved
        ``[launch].pedal_handover`` from where it was at lock-up, or the driver brakes, the engine torque goes
        to the driver's (the forward engine map at the driver's pedal, the motoring torque with the foot off) no
        faster than ``jerk_max`` allows, Ṫ_e ≤ jerk_max r₁ r_d J_lock / R_w (the car's jerk R_w ω̈_e /(r₁ r_d),
        with J_lock ω̈_e = Ṫ_e); ``(T_e^ref, pedal %)``, or None while the TCU keeps the engine (a single
        launch's driver holds the pedal: always)."""
        prm, drv = self.params, meas.driver_pedal_pct
        if not self._handed:
            brake = meas.brake_pedal_pct > 0.0
            self._handed = math.isfinite(drv) and (brake or abs(drv - self._pedal_lock) > prm.launch.pedal_handover)
            if not self._handed:
                return None
        drv = drv if math.isfinite(drv) else 0.0
        T_drv = self.engine.torque(drv, meas.omega_e)
        rate = prm.launch.jerk_max * self._r1rd * self._J_lock / prm.plausibility.R_w * dt
        T_prev = self._u_prev[0] if math.isfinite(self._u_prev[0]) else T_drv
        T_e = min(max(T_drv, T_prev - rate, self.limits.T_e_min), T_prev + rate, self.limits.T_e_max)
        if drv < prm.launch.pedal_off and T_e <= T_drv + 1e-9:
            return T_e, 0.0  # the foot off, the torque down to the motoring: pedal 0 (the ECM's own motoring)
        return T_e, self.engine_offset.pedal(T_e, meas.omega_e)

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
        if held and self._last_valid is not None:  # held only from a valid measurement
            out["_obs_speeds"] = (self._last_valid.omega_e, self._last_valid.omega_c)
        return out

    def _standby(self, meas: TcuMeasurement) -> dict[str, Any]:
        """Clutch open, engine idling (pedal 0 %), EM off, or braking the car as a generator while the driver
        brakes (:meth:`tcu.control.em_limits.EmLimits.regen`)."""
        T_regen = self._regen(meas)
        return dict(self._idle_fields(), T_m_ref=T_regen, motor_enable=T_regen < 0.0, _clamped=False)

    def _regen(self, meas: TcuMeasurement) -> float:
        """This step's regenerative braking torque, N·m (<= 0): none with the EM off or the measurement invalid."""
        if self._s == 0 or self._em_off or not meas.valid:
            return 0.0
        return self.em_limits.regen(meas)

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


def make_controller(name: str, params: TcuParams, mode: str = "hev",
                    theta_0: float | tuple[float, float, float] = 40.0, learnt: Learnt | None = None) -> TcuController:
    """The TCU controller with the Slipping-phase law ``name`` (one of :data:`CONTROLLERS`), starting from
    what an earlier TCU learnt of the car (``learnt``; default: nothing).

    :raises ConfigError: (ValueError) on an unknown name or mode.
    """
    return TcuController(params, mode, theta_0, law=name, learnt=learnt)
