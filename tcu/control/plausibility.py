"""Plausibility of the TCU's measurements: what a frame with a good CRC can still lie about (issue 12).

E2E (CRC, alive counter, timeouts: :mod:`tcu.bus_io`) says a frame arrived intact and in time; it says
nothing of a stuck sensor, an actuator that does not follow or a spoofed speed. :class:`Plausibility`
checks every valid measurement against what the TCU's own commands and models let it expect, one 10 ms
step at a time, pure (no bus, no clock: the step time is the measurement's). Each check has a band, a
debounce and a reaction (:data:`CHECKS`); out of its band it is *suspect* (lock-up is refused while
anything is suspect), out for longer than its debounce it is a *fault*:

=====================  ===========================================================  ==============
check                  fault when, for longer than its debounce                     reaction
=====================  ===========================================================  ==============
actuator_fault         ``CLU_Status.ActuatorFault`` is set (the actuator's own       SafeState
                       diagnosis; at once)
inverter_fault         ``INV_Status.InverterFault`` is set (at once)                 EM off
clutch_position        ``ThrowoutPosActual`` outside the band of the requests        SafeState
                       through the actuator lag τ_c (0.05 s)
motor_torque           ``MotorTorqueActual`` outside the band of the EM requests     EM off
                       through the EM lag τ_m (0.03 s)
engine_torque          ``EngineTorqueActual`` outside the band of the pedal          SafeState
                       requests through the nominal map and turbo build-up (0.1 s)
gear_speeds            ω_c ≠ r₁ r_d ω_w (first gear; 0.03 s)                        SafeState
vehicle_speed          ``VehicleSpeed`` ≠ 3.6 R_w ω_w (0.03 s)                      SafeState
locked_slip            |ω_e − ω_c| > ε_lock (+ a sample of skew between the two     SafeState
                       speeds) while Locked with the clutch clamped
                       in full (the actual past the cushion spring's full
                       compression; 0.03 s)
engine_acceleration    the change of ω_e over 50 ms outside what eq. (1) allows     SafeState, the
                       with the engine and clutch torques (0.03 s)                   clutch opened
wheel_acceleration     the change of ω_w over 100 ms outside what eq. (2) (or the   SafeState
                       locked driveline) allows (0.03 s)
engine_speed_frozen    ω_e unchanged, to its resolution, for 30 ms while Slipping    SafeState, the
                       with the clutch past its kiss point and the engine speed      clutch opened
                       asked moving (suspect: lock-up refused); 200 ms is a fault
engine_overspeed       ω_e > ω_e,max = 500 rad/s, eq. (10) (0.02 s)                 SafeState: pedal 0
engine_underspeed      ω_e below ω_e,min = 80 rad/s (no-kill, eq. (10)), now or     SafeState, the
                       before a clutch released now stops dragging it (a cycle       clutch opened,
                       and the lag τ_c to the kiss point), at the faster of its      the engine's
                       measured deceleration and eq. (1)'s with the actual clutch    torque kept
                       position; with the clutch closed beyond the kiss point
                       (0.01 s)
bms_fault              ``BMS_Status.BmsFault`` is set, or the status is lost, bad   EM off
                       or awaited (its ``SafeValue``; at once)
dc_current             ``INV_Status.DcCurrent`` ≠ T_m ω_m / (η_em V_pack), the      EM off
                       actual torque's shaft power at the reported pack voltage
                       (0.03 s)
state_of_charge        the change of ``StateOfCharge`` over 10 s ≠ the integral of  EM off
                       the DC current over the pack's capacity (0.2 s)
pack_voltage           ``PackVoltage`` ≠ OCV(SOC) − I R_i(θ) of the nominal pack    EM off
                       with the frame's own SOC, current and temperature (0.2 s)
=====================  ===========================================================  ==============

*SafeState* is the TCU's (:mod:`tcu.control.controller`): EM off, pedal 0 (idle governor; the last
pedal while ``engine_underspeed`` is out: the engine keeps its torque while the clutch drags it), the clutch
held or opened by its rule, which uses the last measurement nothing was suspect in, and which never
holds a clutch that drags the engine below the no-kill limit, or while the engine speed that would
show it is implausible. *EM off* is the degraded mode: EM request
0 and disabled at once, for the rest of the launch, which goes on as in ICE mode (the MPC keeps the HEV
model, the EM rotor still turns with the wheels, but its torque bound is 0). A fault clears when its
check is back in its band; SafeState recovers like for a bus fault, after ``t_settle`` of nothing amiss.

Bands (the numbers and their reasons are in ``tcu/data/tcu.toml``, ``[plausibility]``):

* **Actuators** (:class:`LagBand`): the actual must lie between a first-order lag τ(1 − spread) acting
  on the last request and a lag τ(1 + spread) acting on the one before (the request a task late: a
  real-time jitter), ± a sensor tolerance. τ is the lag the MPC already models (τ_c = 0.1 s clutch,
  τ_m = 0.05 s EM, [P19]).
* **Engine torque** (:class:`EngineBand`): the nominal map of the inverted pedal request (the TCU's own
  :class:`EngineMapInverse`), the part above the naturally aspirated level T_NA (``[engine_map]``, the
  nominal engine the MPC's engine cap uses too) built up by a turbo lag between ``tau_tb_min`` and
  ``tau_tb_max`` (parameters.md §1.6), ± ``T_e_tol``; below ω_idle +
  ``omega_governor`` the ECM's idle governor may add torque, up to the full-load curve.
* **Speeds**: the gear ratio, the rolling radius; in Locked the slip the lock-up decision allowed.
* **Accelerations** (:class:`Window`): the measured change of ω_e over ``window_e`` must lie within the
  sum of what eq. (1), J_ef dω_e/dt = T_e − b_e ω_e − T_fc, allows one step at a time with T_e =
  ``EngineTorqueActual`` ± ``T_e_tol`` and T_fc = the nominal clutch model at ``ThrowoutPosActual``
  times [``T_fc_ratio_lo``, ``T_fc_ratio_hi``] ± ``T_fc_tol`` (sign of the slip): checked while the
  clutch is clearly slipping (|slip| > ε_lock) or open. The same for ω_w over ``window_w`` with eq. (2),
  J_v dω_w/dt = r₁r_d T_fc + s r₂r_d T_m − b_g (r₁r_d)² ω_w − T_w, J_v ± ``J_v_rel`` and T_w ±
  ``T_w_tol``, or the locked driveline when Locked (§1.2 of parameters.md); a wheel at rest stays at rest
  (the hill holder of eq. (3)). Each actual (and the road load) is taken between its values of the last
  two steps: in real time the bus does not order the ECUs' frames, so an actual may be a tick older or
  newer than the speeds (a 10 N·m-per-tick EM ramp, or the hill holder's reaction in T_w rising 90 N·m
  a tick, one tick off tripped the wheel check under a bus flood).
* **The 48 V battery** (HEV mode, issue 21): the DC current the inverter reports against the shaft power of
  its actual torque, T_m ω_m / (η_em V_pack) (ω_m its ``MotorSpeed``, the same frame's; η_em of
  ``[battery]``) ± ``I_dc_tol`` + ``I_dc_rel`` of it (the losses that do not scale with the shaft power, the
  efficiency's spread, a voltage up to 100 ms old); the BMS's state of charge, its change over
  ``soc_window`` against the integral of that current over the nominal capacity (coulomb counting: ±
  ``soc_tol`` + ``soc_rel`` of the integral); its pack voltage against n_s OCV(SOC) − I R_i(θ) of the TCU's
  nominal pack (``[battery]``) with the frame's own SOC, current and temperature (± ``V_pack_tol`` +
  ``R_i_rel`` I R_i). A lost, bad or awaited ``BMS_Status`` checks none of them (its values are stale) and
  is a BMS fault (its ``BmsFault``'s ``SafeValue``).

Lock-up needs two independent paths ([P19]'s threshold on each): |ω_e − ω_c| < ε_lock *and*
|ω_e − r₁r_d ω_w| < ε_lock, and nothing suspect (but the EM: it is off, the launch goes on). Both
paths share ω_e, which has no second sensor while the clutch slips. What they cannot see: a constant
offset of ω_e alone (its derivative is right): the TCU then locks up with the offset in its slip, and
the locked_slip check sees it once locked. A stuck ω_e is refused once it has not moved for
``frozen_window`` (30 ms): near the end of the slip the engine is nearly balanced, its acceleration
(≈ 40 rad/s²) lies well inside eq. (1)'s band, so the acceleration check alone does not see it; stuck
in the last 30 ms before lock-up, the TCU locks up with the slip the engine moved meanwhile (at most
|dω_e/dt| × 30 ms, ≈ 1.5 rad/s) and locked_slip sees it 30 ms after.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from tcu.control.em_limits import rotor_speed
from tcu.control.inversions import ClutchModelInverse, EngineMapInverse
from tcu.interface import LaunchPhase, TcuCommand, TcuMeasurement
from tcu.params import EPS_LOCK_MIN_STEPS, TcuParams

#: steps in a row the lock-up through the skewed pair (:meth:`PlausibilityChecks._locked_skewed`) must hold
SKEW_STEPS = 4

__all__ = ["Check", "CHECKS", "SAFE_STATE", "OPEN_CLUTCH", "EM_OFF", "Verdict", "Plausibility", "LagBand",
           "EngineBand", "Debounce", "Window"]

#: reactions: SafeState; SafeState with the clutch opened, never held; the EM off for the launch
SAFE_STATE, OPEN_CLUTCH, EM_OFF = "SafeState", "SafeState, clutch opened", "EM off, launch goes on as ICE"


@dataclass(frozen=True, slots=True)
class Check:
    """One plausibility check: its name (in :attr:`Verdict.faults`), reaction and what it compares."""

    name: str
    reaction: str
    description: str


CHECKS: dict[str, Check] = {c.name: c for c in (
    Check("actuator_fault", SAFE_STATE, "CLU_Status.ActuatorFault set"),
    Check("inverter_fault", EM_OFF, "INV_Status.InverterFault set"),
    Check("clutch_position", SAFE_STATE, "ThrowoutPosActual against the requests through the actuator lag"),
    Check("motor_torque", EM_OFF, "MotorTorqueActual against the EM requests through the EM lag"),
    Check("engine_torque", SAFE_STATE, "EngineTorqueActual against the pedal requests through the nominal map "
                                       "and turbo build-up"),
    Check("gear_speeds", SAFE_STATE, "omega_c against r_1 r_d omega_w"),
    Check("vehicle_speed", SAFE_STATE, "VehicleSpeed against 3.6 R_w omega_w"),
    Check("locked_slip", SAFE_STATE, "|omega_e - omega_c| against eps_lock while Locked, the clutch clamped"),
    Check("engine_acceleration", OPEN_CLUTCH, "the change of omega_e against eq. (1) with the measured torques"),
    Check("wheel_acceleration", SAFE_STATE, "the change of omega_w against eq. (2) with the measured torques"),
    Check("engine_speed_frozen", OPEN_CLUTCH, "omega_e unchanged while the clutch slips engaged"),
    Check("engine_overspeed", SAFE_STATE, "omega_e against omega_e_max of eq. (10)"),
    Check("engine_underspeed", OPEN_CLUTCH, "omega_e, and where its deceleration takes it before the clutch can "
                                            "open, against the no-kill omega_e_min of eq. (10), clutch closed"),
    Check("bms_fault", EM_OFF, "BMS_Status.BmsFault set (or the status lost, bad or awaited: its SafeValue)"),
    Check("dc_current", EM_OFF, "INV_Status.DcCurrent against T_m omega_m / (eta_em V_pack)"),
    Check("state_of_charge", EM_OFF, "the change of BMS_Status.StateOfCharge against the integrated DC current"),
    Check("pack_voltage", EM_OFF, "BMS_Status.PackVoltage against OCV(SOC) - I R_i of the nominal pack"),
)}


@dataclass(frozen=True, slots=True)
class Verdict:
    """The plausibility of one measurement.

    Attributes:
        faults: checks out of their band for longer than their debounce, in :data:`CHECKS` order.
        suspects: checks out of their band now (the faults among them).
        safe_state: a fault whose reaction is SafeState.
        open_clutch: the clutch must be opened, not held (the engine below the no-kill limit).
        em_off: a fault whose reaction is the EM off.
        lock_ok: the slip is below ε_lock on both paths (ω_e − ω_c and ω_e − r₁r_d ω_w) and nothing is
            suspect but the EM (with the EM off the launch goes on to lock-up): lock-up may be declared.
    """

    faults: tuple[str, ...] = ()
    suspects: tuple[str, ...] = ()
    safe_state: bool = False
    open_clutch: bool = False
    em_off: bool = False
    lock_ok: bool = False


class Debounce:
    """A condition that must hold ``n`` steps in a row to count (``n`` ≥ 1)."""

    def __init__(self, n: int) -> None:
        self.n = max(1, int(n))
        self.count = 0

    def update(self, out: bool) -> bool:
        """Feed this step's condition; True once it has held ``n`` steps in a row."""
        self.count = self.count + 1 if out else 0
        return self.count >= self.n


class LagBand:
    """Where a unit-gain first-order lag τ (exact ZOH, like the actuators of [P19]) can be: between a
    lag τ(1 − spread) on the last request and a lag τ(1 + spread) on the one before."""

    def __init__(self, tau: float, spread: float, Ts: float) -> None:
        self.a_fast = 1.0 - math.exp(-Ts / (tau * (1.0 - spread)))
        self.a_slow = 1.0 - math.exp(-Ts / (tau * (1.0 + spread)))
        self.fast = self.slow = math.nan

    def reset(self, y: float) -> None:
        """Start both bounds at the measured actual ``y``."""
        self.fast = self.slow = y

    def step(self, u_last: float, u_before: float) -> tuple[float, float]:
        """Advance one step with the last request and the one before; return ``(low, high)``."""
        self.fast += self.a_fast * (u_last - self.fast)
        self.slow += self.a_slow * (u_before - self.slow)
        return (self.fast, self.slow) if self.fast <= self.slow else (self.slow, self.fast)


class EngineBand:
    """Where the engine torque can be for the pedal requests, for any engine of the envelope: the nominal
    map at the measured ω_e with its full-load curve ± ``T_fl_rel``, the part above T_NA built up by a
    turbo lag (parameters.md §1.6); the low bound with the envelope's lowest T_NA, slowest lag and
    lowest full-load curve, the high bound with the highest T_NA, quickest lag and highest curve."""

    def __init__(self, engine: EngineMapInverse, T_NA: tuple[float, float], tau_tb: tuple[float, float],
                 T_fl_rel: float, Ts: float) -> None:
        self.engine = engine
        self.T_NA_lo, self.T_NA_hi = T_NA
        self.k_lo, self.k_hi = 1.0 - T_fl_rel, 1.0 + T_fl_rel
        self.a_fast = 1.0 - math.exp(-Ts / tau_tb[0])
        self.a_slow = 1.0 - math.exp(-Ts / tau_tb[1])
        self.reset()

    def reset(self) -> None:
        """Start with the widest band: a turbo fully built up (high bound) or not at all (low bound)."""
        self.z_fast, self.z_slow = 1.0, 0.0

    def step(self, pedal_last: float, pedal_before: float, omega_e: float) -> tuple[float, float]:
        """Advance one step; return ``(low, high)`` of the engine torque, N·m."""
        e = self.engine
        t0, fl = e.motoring(omega_e), e.full_load(omega_e)
        a_hi = min(max(max(pedal_last, pedal_before), 0.0), 100.0) / 100.0
        a_lo = min(max(min(pedal_last, pedal_before), 0.0), 100.0) / 100.0
        fl_lo, fl_hi = self.k_lo * fl, self.k_hi * fl
        t_hi, t_lo = t0 + a_hi * (fl_hi - t0), t0 + a_lo * (fl_lo - t0)
        return (self._lagged(t_lo, fl_lo, self.T_NA_lo, "z_slow", self.a_slow),
                self._lagged(t_hi, fl_hi, self.T_NA_hi, "z_fast", self.a_fast))

    def _lagged(self, t_cmd: float, t_fl: float, T_NA: float, z: str, a: float) -> float:
        """The torque an engine of full load ``t_fl`` and naturally aspirated level ``T_NA`` delivers for
        ``t_cmd``, its boost state ``z`` (an attribute) advanced by the lag ``a``."""
        t_na = min(T_NA, t_fl)
        span = t_fl - t_na
        if span <= 1e-9:
            return t_cmd
        zz = getattr(self, z) + a * (min(max((t_cmd - t_na) / span, 0.0), 1.0) - getattr(self, z))
        setattr(self, z, zz)
        return min(t_cmd, t_na + zz * span)


class Window:
    """Sums over the last ``n`` steps of a measured change and of its allowed ``[low, high]``."""

    def __init__(self, n: int) -> None:
        self.n = max(1, int(n))
        self.clear()

    def clear(self) -> None:
        self._rows: list[tuple[float, float, float]] = []
        self.meas = self.low = self.high = 0.0

    def push(self, meas: float, low: float, high: float) -> bool:
        """Add one step; True when the window is full and its measured sum lies outside its band."""
        self._rows.append((meas, low, high))
        self.meas += meas
        self.low += low
        self.high += high
        if len(self._rows) > self.n:
            m, lo, hi = self._rows.pop(0)
            self.meas -= m
            self.low -= lo
            self.high -= hi
        return len(self._rows) == self.n and not self.low <= self.meas <= self.high


class Plausibility:
    """The TCU's plausibility checks (module docstring), one :meth:`update` per control step.

    :param params: TCU parameters (``[plausibility]``, the prediction model, the limits, ε_lock, ω_idle).
    :param mode: ``'hev'`` or ``'ice'`` (in ICE mode the EM is never used: its checks are off).
    """

    def __init__(self, params: TcuParams, mode: str) -> None:
        pl, mdl, lim = params.plausibility, params.model, params.limits
        self.p, self.mdl, self.lim = pl, mdl, lim
        self.T_m_regen = -params.regen.T_regen_max  # the lowest EM request: regenerative braking, N·m
        self.Ts = Ts = params.mpc.Ts
        self.hev = mode == "hev"
        self.eps_lock = params.launch.eps_lock
        env = params.envelope
        #: the lock-up's second path, ω_e − r₁r_d ω_w, seen through the wheel speed: ε_lock plus what the
        #: envelope's wheel-speed bias and half its rounding (half of ``omega_w_margin``) make of it at the clutch
        self.eps_lock_wheel = self.eps_lock + params.model.r_1 * params.model.r_d * (
            env.offset_omega_w + 0.5 * pl.omega_w_margin)
        #: one resolution step of the measured slip ω_e − ω_c: how flat a locked clutch's skewed pair is
        self.skew_flat = self.eps_lock / EPS_LOCK_MIN_STEPS
        self.omega_gov = params.setpoints.omega_idle + pl.omega_governor
        self.clutch = ClutchModelInverse(params.clutch_model)
        self.engine = EngineMapInverse(params.engine_map)
        self.r1rd = mdl.r_1 * mdl.r_d
        self.r2rd = mdl.r_2 * mdl.r_d if self.hev else 0.0
        self.env = env
        self.J_ef, self.J_v = mdl.J_ef, mdl.J_v(1 if self.hev else 0)
        #: J_ef and J_v of the envelope's lightest and heaviest car (J_v: its mass as m R_w² at the wheels)
        self.J_ef_range = (mdl.J_ef * (1.0 - env.J_ef_rel), mdl.J_ef * (1.0 + env.J_ef_rel))
        dJ = lambda m: (m - env.m_nominal) * pl.R_w ** 2  # noqa: E731
        self.J_v_range = (self.J_v + dJ(env.m_min), self.J_v + dJ(env.m_max))
        self.J_lock_range = tuple(J + J_ef * self.r1rd ** 2 for J, J_ef in zip(self.J_v_range, self.J_ef_range))
        self.x_band = LagBand(mdl.tau_c, env.tau_c_rel, Ts)
        self.m_band = LagBand(mdl.tau_m, env.tau_m_rel, Ts)
        self.e_band = EngineBand(self.engine, (env.T_NA_min, env.T_NA_max), (env.tau_tb_min, env.tau_tb_max),
                                 env.T_fl_rel, Ts)
        mu = params.clutch_model.mu_nom
        #: the true clutch torque against the nominal model's, at most and at least (before the fade)
        self.T_fc_ratio = (env.mu_min / mu * env.clamp_lo, env.mu_max / mu * env.clamp_hi)
        self.theta_hat = math.nan  # the thermal estimate the fade is read at, °C (set by the controller)
        self._fade_at = (math.nan, math.nan)  # (theta_hat, the lowest clutch ratio faded at it) of the last band
        #: the clutch model as learnt of this car (:mod:`tcu.control.adaptation`), once learnt; None: not yet
        self.adapted: ClutchModelInverse | None = None
        c = self.clutch
        #: the kiss point of the envelope's earliest-touching clutch (hot), the latest one's, and where the
        #: latest one is clamped in full, mm of bearing travel
        self.x_kiss_early = c.x_kiss_mm + env.kiss_mm + env.kiss_hot_mm
        self.x_kiss_late = c.x_kiss_mm - env.kiss_mm
        self.x_full_clamp_late = c.x_full_clamp_mm - env.kiss_mm
        n = lambda t: round(t / Ts)  # noqa: E731 - cycles of a duration
        self.win_e, self.win_w = Window(n(pl.window_e)), Window(n(pl.window_w))
        self.q_e, self.q_w = pl.omega_e_margin, pl.omega_w_margin  # the speeds' rounding over a window
        self.n_frozen = max(1, n(pl.frozen_window))
        self._hist_n = max(self.win_e.n, self.n_frozen) + 1
        self._deb = {
            "actuator_fault": Debounce(1), "inverter_fault": Debounce(1),
            "clutch_position": Debounce(n(pl.x_to_debounce)), "motor_torque": Debounce(n(pl.T_m_debounce)),
            "engine_torque": Debounce(n(pl.T_e_debounce)), "gear_speeds": Debounce(n(pl.gear_debounce)),
            "vehicle_speed": Debounce(n(pl.v_debounce)), "locked_slip": Debounce(n(pl.locked_debounce)),
            "engine_acceleration": Debounce(n(pl.accel_debounce)), "wheel_acceleration": Debounce(n(pl.accel_debounce)),
            "engine_speed_frozen": Debounce(n(pl.frozen_debounce - pl.frozen_window) + 1),
            "engine_overspeed": Debounce(n(pl.speed_limit_debounce)),
            "engine_underspeed": Debounce(n(pl.underspeed_debounce)),
            "bms_fault": Debounce(1), "dc_current": Debounce(n(pl.I_dc_debounce)),
            "state_of_charge": Debounce(n(pl.soc_debounce)), "pack_voltage": Debounce(n(pl.V_pack_debounce)),
        }
        #: (name, its debounce, its reaction) of every check, in CHECKS order
        self._checks = tuple((name, self._deb[name], CHECKS[name].reaction) for name in CHECKS)
        self.battery = params.battery
        #: % of SOC per A·s of the nominal pack
        self.soc_per_As = 100.0 / (3600.0 * params.battery.Q_Ah)
        #: (StateOfCharge %, the DC current's integral A·s) of the last soc_window, one a step
        self._soc_hist: deque[tuple[float, float]] = deque(maxlen=n(pl.soc_window) + 1)
        self._charge_As = 0.0
        self._prev: TcuMeasurement | None = None
        self._prev2: TcuMeasurement | None = None  # the measurement before _prev
        #: ω_e(k) − ω_c(k−1) and ω_e(k) − r₁r_d ω_w(k−1) of the last SKEW_STEPS steps, rad/s
        self._skew_hist: deque[tuple[float, float]] = deque(maxlen=SKEW_STEPS)
        self._omega_e_hist: list[float] = []  # the last max(window_e, frozen_window) + 1 engine speeds, rad/s
        self._ref_hist: list[float] = []  # the engine speeds asked for them (the last commands' omega_e_ref), rad/s
        self.q_ref = pl.frozen_ref_change
        self._cmds: tuple[TcuCommand | None, TcuCommand | None] = (None, None)  # last, before
        #: bands of the last update, for recording and tests: name -> (low, high)
        self.bands: dict[str, tuple[float, float]] = {}

    def reset(self) -> None:
        """Forget the history (after invalid inputs): the next update starts the predictions afresh."""
        self._prev = self._prev2 = None
        self._skew_hist.clear()
        self._omega_e_hist = []
        self._ref_hist = []
        self._cmds = (None, None)
        self.win_e.clear()
        self.win_w.clear()
        self._soc_hist.clear()
        for d in self._deb.values():
            d.count = 0

    def update(self, meas: TcuMeasurement, last_cmd: TcuCommand | None, phase: LaunchPhase) -> Verdict:
        """Check one measurement.

        :param meas: this step's measurement; an invalid one (the bus checks already put the TCU in
            SafeState) only for the engine's speed limits, when the engine's and the clutch actuator's
            status are valid (the no-kill reaction must work while, say, the speed frame is lost), and
            the rest is :meth:`reset`.
        :param last_cmd: the command of the previous step (what the actuators acted on since), or None.
        :param phase: the phase of the previous step (the one ``last_cmd`` was computed in).
        """
        finite = all(map(math.isfinite, (meas.omega_e, meas.omega_c, meas.omega_w, meas.T_w, meas.T_e_actual,
                                         meas.x_to_actual_mm, meas.T_m_actual)))
        if not (meas.valid and finite):
            return self._engine_limits_only(meas)
        out: dict[str, bool] = {}
        prev, before = self._prev, self._cmds[0]
        c1, c2 = last_cmd, before if before is not None else last_cmd
        self._cmds = (c1, c2)
        self._push_omega_e(meas.omega_e)
        self._ref_hist = (self._ref_hist + [c1.omega_e_ref if c1 is not None else math.nan])[-(self.n_frozen + 1):]
        self._actuators(meas, prev, c1, c2, out)
        if self.hev:
            self._battery(meas, out)
        self._speeds(meas, phase, out)
        if prev is not None:
            self._accelerations(meas, prev, phase, out)
        else:
            self.win_e.clear()
            self.win_w.clear()
        self._prev, self._prev2 = meas, prev
        lock_ok = self._locked_in_step(meas) or self._locked_skewed(meas, prev)
        return self._verdict(out, lock_ok)

    def _locked_skewed(self, meas: TcuMeasurement, prev: TcuMeasurement | None) -> bool:
        """The lock-up seen through an engine speed a sample older than the clutch's. In real time the ECM
        samples the engine a task before the plant sends the clutch speed, and a clutch locked while the
        driveline accelerates at α shows α·T_s of slip, beyond ε_lock from 6 rad/s² (paper-1, PI law,
        EngineSpeed a tick older: the engine fell onto a clutch whose speed was falling, the TCU saw +0.9
        rad/s on the locked clutch, kept closing it with the engine and drove the car down to the no-kill
        limit). So ω_e(k) − ω_c(k−1) is also taken: below ε_lock and flat, within one resolution step of
        the measured slip (ε_lock / ``EPS_LOCK_MIN_STEPS``), over ``SKEW_STEPS`` steps; through the wheel
        speed below its bound. A locked clutch then shows 0 up to the speeds' rounding, whatever the
        driveline's acceleration; a slip that closes through that pair's zero (a PI launch whose car
        decelerates into the lock-up: 0.13, 0.04, 0.00, −0.06 rad/s with 0.42 rad/s of true slip; taken
        after two steps below ε_lock, lurch up to 0.27 m/s² over the envelope) moves by more, unless it
        closes slower than ~1 rad/s². A clutch that truly slips by minus one step of its own motion,
        steadily, is taken for locked too (from the speeds alone the two are the same): declared with at
        most ε_lock plus a step of ω_c's motion of slip, which Locked's clamp closes and its checks allow."""
        hist = self._skew_hist
        if prev is None:
            hist.clear()
            return False
        hist.append((meas.omega_e - prev.omega_c, meas.omega_e - self.r1rd * prev.omega_w))
        if len(hist) < SKEW_STEPS:
            return False
        sc = [h[0] for h in hist]
        return (max(map(abs, sc)) < self.eps_lock and max(abs(h[1]) for h in hist) < self.eps_lock_wheel
                and max(sc) - min(sc) <= self.skew_flat + 1e-9)

    def _locked_in_step(self, m: TcuMeasurement) -> bool:
        """The lock-up condition |ω_e − ω_c| < ε_lock, and through the wheel speed, of one measurement."""
        return (abs(m.omega_e - m.omega_c) < self.eps_lock
                and abs(m.omega_e - self.r1rd * m.omega_w) < self.eps_lock_wheel)

    def _verdict(self, out: dict[str, bool], lock_ok: bool) -> Verdict:
        # one pass over the checks in CHECKS order (this runs every step): each debounced, its reaction noted
        faults: list[str] = []
        suspects: list[str] = []
        reactions = set()
        get = out.get
        for name, deb, reaction in self._checks:
            if get(name, False):
                suspects.append(name)
                if reaction != EM_OFF:
                    lock_ok = False
                deb.count += 1  # Debounce.update, inline (17 checks a step): held one step more
                if deb.count >= deb.n:
                    faults.append(name)
                    reactions.add(reaction)
            else:
                deb.count = 0  # not held: the count starts again (and n >= 1: no fault)
        return Verdict(tuple(faults), tuple(suspects), SAFE_STATE in reactions or OPEN_CLUTCH in reactions,
                       OPEN_CLUTCH in reactions, EM_OFF in reactions, lock_ok)

    def _engine_limits_only(self, meas: TcuMeasurement) -> Verdict:
        """An invalid measurement: the over-speed and no-kill checks where their inputs are valid."""
        bad = set(meas.invalid_inputs)
        keep = {"engine_overspeed": self._deb["engine_overspeed"].count,
                "engine_underspeed": self._deb["engine_underspeed"].count}
        ecm_ok = "ECM_Status" not in bad and math.isfinite(meas.omega_e)
        hist = self._omega_e_hist
        self.reset()
        out: dict[str, bool] = {}
        if ecm_ok:
            self._omega_e_hist = hist
            self._deb["engine_overspeed"].count = keep["engine_overspeed"]
            self._push_omega_e(meas.omega_e)
            out["engine_overspeed"] = meas.omega_e > self.lim.omega_e_max
            if "CLU_Status" not in bad and math.isfinite(meas.x_to_actual_mm):
                self._deb["engine_underspeed"].count = keep["engine_underspeed"]
                out["engine_underspeed"] = self._underspeed(meas)
        return self._verdict(out, False)

    def _push_omega_e(self, omega_e: float) -> None:
        self._omega_e_hist.append(omega_e)
        if len(self._omega_e_hist) > self._hist_n:
            del self._omega_e_hist[0]

    def _underspeed(self, m: TcuMeasurement) -> bool:
        """The engine below the no-kill limit, now or before a clutch released now stops dragging it,
        with the clutch closed beyond the envelope's earliest kiss point. The deceleration is the faster of the measured one
        and the one eq. (1) gives with this step's actuals (:meth:`_omega_e_rate_eq1`): a clutch that
        clamps deeper at once is seen in the step its position arrives, a cycle before its first effect
        on ω_e, and a clutch only opens through its lag. A slipping clutch drags the engine down to the
        clutch's speed at most (then it locks): eq. (1)'s prediction stops at ω_c, so a locked clutch
        whose two speeds a jitter moves ε_lock apart predicts nothing."""
        w_min = self.lim.omega_e_min
        if not m.x_to_actual_mm < self.x_kiss_early:
            return False
        t = self._t_release(m)
        eq1 = max(m.omega_c, m.omega_e + self._omega_e_rate_eq1(m) * t)
        return m.omega_e < w_min or m.omega_e + self._omega_e_rate() * t < w_min or eq1 < w_min

    def _omega_e_rate_eq1(self, m: TcuMeasurement) -> float:
        """The engine's deceleration eq. (1) gives at least, J_ef dω_e/dt = T_e − b_e ω_e − T_fc, with the
        clutch slipping (ω_e > ω_c + ε_lock: locked, the clutch carries what the driveline asks, not its
        capacity), the engine torque at its actual + ``T_e_tol``, the clutch torque at the low end of its
        band at the actual position (:meth:`_clutch_band`, as ``engine_acceleration``; once the TCU has
        learnt this clutch, :attr:`adapted`, no lower than ``adapted_T_fc_lo`` × the learnt model with its
        kiss point ``adapted_kiss_mm`` later) and the envelope's heaviest engine; 0 when that is no
        deceleration, rad/s²."""
        if not m.omega_e - m.omega_c > self.eps_lock:
            return 0.0
        x = m.x_to_actual_mm
        if self._prev is not None:  # a clutch closing goes on closing until a release reaches it
            x += min(0.0, x - self._prev.x_to_actual_mm) * (self._deb["engine_underspeed"].n + 1)
        fc_lo, _ = self._clutch_band(x, x)
        if self.adapted is not None:  # what was learnt of this clutch, its own spread around it, within the envelope
            p = self.p
            fc_lo = max(fc_lo, p.adapted_T_fc_lo * self.adapted.torque(x + p.adapted_kiss_mm) - p.T_fc_tol)
        return min(0.0, (m.T_e_actual + self.p.T_e_tol - self.mdl.b_e * m.omega_e - fc_lo) / self.J_ef_range[1])

    def _clutch_band(self, x_open_mm: float, x_closed_mm: float) -> tuple[float, float]:
        """The slipping clutch's torque band over the envelope, N·m: the nominal model's torque at the more
        open position with the kiss point ``kiss_mm`` later, times the lowest friction and clamp load
        (``mu_min`` faded at the thermal estimate, ``clamp_lo``), − ``T_fc_tol`` (not below 0), to the
        torque at the more closed position with the kiss point ``kiss_mm`` + ``kiss_hot_mm`` earlier,
        times the highest (``mu_max``, ``clamp_hi``), + ``T_fc_tol``."""
        p, env, (r_lo, r_hi) = self.p, self.env, self.T_fc_ratio
        if self.theta_hat != self._fade_at[0]:  # the faded factor once per estimate (twice a step otherwise)
            self._fade_at = (self.theta_hat, r_lo * env.fade_at(self.theta_hat))
        lo = self._fade_at[1] * self.clutch.torque_nominal(x_open_mm + env.kiss_mm) - p.T_fc_tol
        return max(0.0, lo), r_hi * self.clutch.torque_nominal(x_closed_mm - env.kiss_mm - env.kiss_hot_mm) + p.T_fc_tol

    # ------------------------------------------------------------------ actuators
    def _actuators(self, m: TcuMeasurement, prev: TcuMeasurement | None, c1: TcuCommand | None,
                   c2: TcuCommand | None, out: dict[str, bool]) -> None:
        p, bands = self.p, self.bands
        out["actuator_fault"] = bool(m.actuator_fault)
        out["inverter_fault"] = self.hev and bool(m.inverter_fault)
        if prev is None or c1 is None or c2 is None:  # c2 is c1 when there was no command before it
            self.x_band.reset(m.x_to_actual_mm)
            self.m_band.reset(m.T_m_actual)
            self.e_band.reset()
            return
        x_max = self.clutch.x_open_mm
        lo, hi = self.x_band.step(min(max(c1.x_to_ref_mm, 0.0), x_max), min(max(c2.x_to_ref_mm, 0.0), x_max))
        bands["clutch_position"] = (lo - p.x_to_tol, hi + p.x_to_tol)
        out["clutch_position"] = not lo - p.x_to_tol <= m.x_to_actual_mm <= hi + p.x_to_tol
        if self.hev:
            em = lambda c: min(max(c.T_m_ref, self.T_m_regen), self.lim.T_m_max) if c.motor_enable else 0.0  # noqa: E731
            lo, hi = self.m_band.step(em(c1), em(c2))
            bands["motor_torque"] = (lo - p.T_m_tol, hi + p.T_m_tol)
            out["motor_torque"] = not lo - p.T_m_tol <= m.T_m_actual <= hi + p.T_m_tol
        lo, hi = self.e_band.step(c1.accel_pedal_pct, c2.accel_pedal_pct, m.omega_e)
        if m.omega_e < self.omega_gov:  # the idle governor may add torque up to full load
            hi = max(hi, self.engine.full_load(m.omega_e))
        bands["engine_torque"] = (lo - p.T_e_tol, hi + p.T_e_tol)
        out["engine_torque"] = not lo - p.T_e_tol <= m.T_e_actual <= hi + p.T_e_tol

    # ------------------------------------------------------------------ the 48 V battery
    def _battery(self, m: TcuMeasurement, out: dict[str, bool]) -> None:
        """The BMS's fault bit, the inverter's DC current against its torque's shaft power, the BMS's state of
        charge against the integrated current and its pack voltage against the nominal pack (module doc)."""
        p, b, bands = self.p, self.battery, self.bands
        out["bms_fault"] = bool(m.bms_fault)
        hist = self._soc_hist
        if "BMS_Status" in m.degraded_inputs or not math.isfinite(m.I_dc):
            hist.clear()
            return
        V = m.V_pack
        if V > 0.0:
            P = m.T_m_actual * rotor_speed(m, self.r2rd)  # the EM's shaft power, W
            I = P / (b.eta_em * V) if P >= 0.0 else P * b.eta_em / V
            tol = p.I_dc_tol + p.I_dc_rel * abs(I)
            bands["dc_current"] = (I - tol, I + tol)
            out["dc_current"] = not I - tol <= m.I_dc <= I + tol
        soc = m.soc_pct
        if not math.isfinite(soc):
            hist.clear()
            return
        if hist:
            self._charge_As += m.I_dc * self.Ts
        hist.append((soc, self._charge_As))
        soc_0, q_0 = hist[0]
        d_int = -(self._charge_As - q_0) * self.soc_per_As  # what coulomb counting says of the SOC's change, %
        tol = p.soc_tol + p.soc_rel * abs(d_int)
        bands["state_of_charge"] = (soc_0 + d_int - tol, soc_0 + d_int + tol)
        out["state_of_charge"] = abs(soc - soc_0 - d_int) > tol
        if math.isfinite(m.I_pack) and math.isfinite(m.theta_bat) and math.isfinite(V):
            IR = m.I_pack * b.R_i(m.theta_bat)
            V_exp = b.ocv(soc) - IR
            tol = p.V_pack_tol + p.R_i_rel * abs(IR)
            bands["pack_voltage"] = (V_exp - tol, V_exp + tol)
            out["pack_voltage"] = not V_exp - tol <= V <= V_exp + tol

    # ------------------------------------------------------------------ speeds
    def _speeds(self, m: TcuMeasurement, phase: LaunchPhase, out: dict[str, bool]) -> None:
        p, lim = self.p, self.lim
        out["gear_speeds"] = abs(m.omega_c - self.r1rd * m.omega_w) > p.gear_tol + p.gear_rel * abs(m.omega_c)
        if math.isfinite(m.v_kmh):
            v_w = 3.6 * p.R_w * m.omega_w
            out["vehicle_speed"] = abs(m.v_kmh - v_w) > p.v_tol + p.v_rel * abs(v_w)
        # once the clutch is clamped in full (the cushion spring compressed: its whole capacity), not while
        # it closes (the engine may flare while the clutch's capacity builds up)
        out["locked_slip"] = (phase is LaunchPhase.Locked and m.x_to_actual_mm <= self.x_full_clamp_late
                              and abs(m.omega_e - m.omega_c) > self.eps_lock + self._skew(m, self._prev))
        out["engine_speed_frozen"] = phase is LaunchPhase.Slipping and self._frozen(m)
        out["engine_overspeed"] = m.omega_e > lim.omega_e_max
        out["engine_underspeed"] = self._underspeed(m)

    @staticmethod
    def _skew(m: TcuMeasurement, before: TcuMeasurement | None) -> float:
        """What a sample of skew between ``EngineSpeed`` and ``ClutchSpeed`` makes of a locked clutch's slip,
        rad/s: the larger change of either over the last step. In real time the ECM samples the engine a
        task before the plant sends the clutch speed (its ω_e is a tick older: ≈ 0.09 rad/s of slip after
        paper-1's lock-up under the PI law, beyond ε_lock = 0.06). The Locked checks allow it; the lock-up
        decision takes the skewed pair only where it is flat (:meth:`_locked_skewed`)."""
        if before is None:
            return 0.0
        return max(abs(m.omega_e - before.omega_e), abs(m.omega_c - before.omega_c))

    def _frozen(self, m: TcuMeasurement) -> bool:
        """ω_e the same sample after sample over ``frozen_window`` with the clutch past its kiss point: an
        engine the clutch drags and the TCU pushes moves by more than the EngineSpeed resolution every
        10 ms. Both lock-up paths share ω_e, so a stuck ω_e would let ω_c rise to its frozen value and
        lock up with the slip the engine moved since; refused while suspect, a fault after
        ``frozen_debounce``. Not while the engine speed the TCU asked for moved less than
        ``frozen_ref_change`` over the window: an engine held on its plateau is what was asked (a stuck
        value is then found once the request moves on)."""
        h = self._omega_e_hist[-(self.n_frozen + 1):]
        if not (m.x_to_actual_mm < self.x_kiss_late and len(h) == self.n_frozen + 1 and max(h) == min(h)):
            return False
        r = self._ref_hist  # held where it was asked to be held (a set point's crest, a balanced final approach)?
        return not (len(r) == len(h) and all(map(math.isfinite, r)) and max(r) - min(r) < self.q_ref)

    def _omega_e_rate(self) -> float:
        """The engine's deceleration over the last ``window_e`` (0 when accelerating or unknown), rad/s²."""
        h = self._omega_e_hist
        if len(h) < 2:
            return 0.0
        return min(0.0, (h[-1] - h[0]) / ((len(h) - 1) * self.Ts))

    def _t_release(self, m: TcuMeasurement) -> float:
        """Time from now until a clutch released now stops dragging the engine, s: this check's debounce
        and one cycle for the request to reach the actuator, then the envelope's slowest lag τ_c from the
        actual position to its earliest kiss point, x(t) = x_open − (x_open − x) e^(−t/τ_c)."""
        c = self.clutch
        gap, travel = c.x_open_mm - m.x_to_actual_mm, c.x_open_mm - self.x_kiss_early
        tau = self.mdl.tau_c * (1.0 + self.env.tau_c_rel)
        lag = tau * math.log(gap / travel) if gap > travel > 0.0 else 0.0
        return (self._deb["engine_underspeed"].n + 1) * self.Ts + lag

    # ------------------------------------------------------------------ accelerations
    def _accelerations(self, m: TcuMeasurement, prev: TcuMeasurement, phase: LaunchPhase,
                       out: dict[str, bool]) -> None:
        """One step of eq. (1) and eq. (2) from the previous step's actuals (what the plant integrated
        over the step with), against the measured change of ω_e and ω_w. In real time the bus does not
        order the ECUs' frames: an actual may be a 10 ms tick older or newer than the speeds it is
        checked with, so each torque is taken between its values of the last two steps."""
        p, mdl, Ts = self.p, self.mdl, self.Ts
        q = self._prev2 if self._prev2 is not None else prev
        slip = prev.omega_e - prev.omega_c
        x_open, x_closed = max(prev.x_to_actual_mm, q.x_to_actual_mm), min(prev.x_to_actual_mm, q.x_to_actual_mm)
        is_open = x_closed >= self.x_kiss_early  # open for every clutch of the envelope
        eps = self.eps_lock + self._skew(prev, q)  # a locked clutch's slip may show a sample of skew
        locked = phase is LaunchPhase.Locked and abs(slip) <= eps
        if is_open:
            fc_lo = fc_hi = 0.0
        elif abs(slip) > eps:
            fc_lo, fc_hi = self._clutch_band(x_open, x_closed)
            if slip < 0.0:
                fc_lo, fc_hi = -fc_hi, -fc_lo
        else:  # near lock-up the clutch may carry anything up to its capacity: the slipping model does not hold
            fc_lo = fc_hi = math.nan
        te_lo = min(prev.T_e_actual, q.T_e_actual) - p.T_e_tol
        te_hi = max(prev.T_e_actual, q.T_e_actual) + p.T_e_tol
        # engine shaft, eq. (1): slipping or open, for the envelope's lightest and heaviest engine
        if math.isnan(fc_lo) or locked:
            self.win_e.clear()
            out["engine_acceleration"] = False
        else:
            damp = mdl.b_e * prev.omega_e
            lo, hi = _accel_band(te_lo - damp - fc_hi, te_hi - damp - fc_lo, self.J_ef_range, Ts)
            lo = max(lo, -prev.omega_e)  # the engine does not turn backwards
            hi = max(hi, lo)
            win = self.win_e
            out["engine_acceleration"] = win.push(m.omega_e - prev.omega_e, lo - self.q_e / win.n, hi + self.q_e / win.n)
            self.bands["engine_acceleration"] = (win.low, win.high)
        # wheel shaft, eq. (2), or the locked driveline of parameters.md 1.2
        tm_a, tm_b = (prev.T_m_actual, q.T_m_actual) if self.hev else (0.0, 0.0)
        tm_lo, tm_hi = self.r2rd * (min(tm_a, tm_b) - p.T_m_tol), self.r2rd * (max(tm_a, tm_b) + p.T_m_tol)
        tw_lo, tw_hi = min(prev.T_w, q.T_w) - p.T_w_tol, max(prev.T_w, q.T_w) + p.T_w_tol
        if locked:
            J = self.J_lock_range
            damp = (mdl.b_e + mdl.b_g) * self.r1rd ** 2 * prev.omega_w
            n_lo = self.r1rd * te_lo + tm_lo - damp - tw_hi
            n_hi = self.r1rd * te_hi + tm_hi - damp - tw_lo
        elif math.isnan(fc_lo):
            self.win_w.clear()
            out["wheel_acceleration"] = False
            return
        else:
            J = self.J_v_range
            damp = mdl.b_g * self.r1rd ** 2 * prev.omega_w
            n_lo = self.r1rd * fc_lo + tm_lo - damp - tw_hi
            n_hi = self.r1rd * fc_hi + tm_hi - damp - tw_lo
        lo, hi = _accel_band(n_lo, n_hi, J, Ts)
        # the hill holder of eq. (3): the true speed (the shown one ± the envelope's bias) rolls back no further
        # than to rest, and a wheel that may be at rest may stay there
        off = self.env.offset_omega_w
        lo = max(lo, -(prev.omega_w + off))
        hi = max(hi, lo, min(0.0, -(prev.omega_w - off)))
        win = self.win_w
        out["wheel_acceleration"] = win.push(m.omega_w - prev.omega_w, lo - self.q_w / win.n, hi + self.q_w / win.n)
        self.bands["wheel_acceleration"] = (win.low, win.high)


def _accel_band(n_lo: float, n_hi: float, J: tuple[float, float], Ts: float) -> tuple[float, float]:
    """The speed change over one step ``Ts`` of a shaft of inertia in ``J`` = (lightest, heaviest), kg·m²,
    under a net torque between ``n_lo`` and ``n_hi``, N·m: (low, high), rad/s."""
    return (Ts * min(n_lo / J[0], n_lo / J[1]), Ts * max(n_hi / J[0], n_hi / J[1]))
