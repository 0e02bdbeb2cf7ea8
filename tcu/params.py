"""The TCU's nominal parameters, read from ``tcu/data/tcu.toml``.

The TCU owns its models: the prediction model of the MPC (eq. (6) of [P19]), the limits
(7)-(11), the MPC tuning, the thermal observer of eq. (5), the engine map and the simplified
clutch model it inverts, the launch set points and the launch logic. These are *nominal*
values, read from the TCU's own file and never from the emulators' data, so the TCU runs
unchanged against real ECUs and the plant/model mismatch stays part of the test.

Every entry is ``{ value, unit, source }`` (see :mod:`dbc.config`); :func:`load_tcu_params`
checks units, ranges, integer and cross-field conditions and raises :class:`ConfigError`
naming the file, the key and what was expected.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from dbc.codec import Codec
from dbc.config import ConfigError, load_section, param, read_toml, text
from dbc.table import interp
from tcu.control.setpoints import setpoints

__all__ = [
    "DEFAULT_TCU_PARAMS", "ConfigError", "TcuParams", "ModelParams", "LimitParams", "MpcParams",
    "ThermalParams", "EngineMapParams", "ClutchModelParams", "SetpointParams", "LaunchParams",
    "SafeStateParams", "PiParams", "PlausibilityParams", "BatteryParams", "EnvelopeParams", "load_tcu_params", "check_horizons",
    "check_against_dbc", "SOLVERS",
]

DEFAULT_TCU_PARAMS = Path(__file__).with_name("data") / "tcu.toml"
#: lock-up must not be possible before this fraction of the planned slipping phase: eps_lock stays
#: below the set points' slip omega_e^ref - omega_c^ref up to it (parameters.md section 3)
LOCK_EARLIEST_FRACTION = 0.9
#: eps_lock spans at least this many resolution steps of the measured slip omega_e - omega_c (the
#: DBC's EngineSpeed and ClutchSpeed scales), so that quantisation cannot decide the lock-up: the
#: rounding of the two speeds moves the measured slip by at most one step (0.03 rad/s). Two, not ten
#: (the hostile-configuration rule's first value): the no-lurch lock-up crosses eps_lock at
#: 2 eps_lock/T_sync, so its threshold is small (0.06 rad/s, docs/tcu.md "Lock-up without lurch"),
#: and one step of rounding then shifts the decision by at most half a sample
EPS_LOCK_MIN_STEPS = 2

_KGM2, _NM, _RADS = "kg*m^2", "N*m", "rad/s"


@dataclass(frozen=True)
class ModelParams:
    """Prediction model of eq. (6) of [P19] (eqs. (1)-(2), first gear, slipping)."""

    J_e: float = param(_KGM2, 0.0, 10.0, "engine inertia")
    J_f: float = param(_KGM2, 0.0, 10.0, "flywheel inertia")
    J_w: float = param(_KGM2, 0.0, 1e4, "wheels incl. the vehicle's m R_w^2")
    J_d: float = param(_KGM2, 0.0, 10.0, "differential")
    J_g1: float = param(_KGM2, 0.0, 10.0, "gearbox primary shaft")
    J_g2: float = param(_KGM2, 0.0, 10.0, "gearbox secondary shaft")
    J_g3: float = param(_KGM2, 0.0, 10.0, "EM-side gear")
    J_c: float = param(_KGM2, 0.0, 10.0, "clutch disc")
    J_m: float = param(_KGM2, 0.0, 10.0, "EM rotor")
    b_e: float = param("N*m*s/rad", 0.0, 10.0, "engine viscous damping")
    b_g: float = param("N*m*s/rad", 0.0, 10.0, "gearbox damping, primary-shaft referred")
    r_1: float = param("-", 0.1, 20.0, "1st-gear reduction ratio")
    r_2: float = param("-", 0.1, 20.0, "EM-side reduction ratio")
    r_d: float = param("-", 0.1, 20.0, "final drive ratio")
    tau_c: float = param("s", 1e-3, 1.0, "clutch actuator time constant (a first-order lag: > 0)")
    tau_m: float = param("s", 1e-3, 1.0, "EM time constant (a first-order lag: > 0)")

    @property
    def J_ef(self) -> float:
        """J_ef = J_e + J_f, kg·m²."""
        return self.J_e + self.J_f

    def J_v(self, s: int) -> float:
        """J_v of eq. (2) at the wheels for mode s (0 ICE, 1 HEV), kg·m²."""
        return (self.J_w + self.J_d + self.J_g2 * self.r_d**2 + (self.J_g1 + self.J_c) * (self.r_1 * self.r_d) ** 2
                + (self.J_g3 + s * self.J_m) * (self.r_2 * self.r_d) ** 2)


@dataclass(frozen=True)
class LimitParams:
    """Hard input limits (7)-(9) and soft output limits (10)-(11) of [P19]."""

    T_e_min: float = param(_NM, -1000.0, 1000.0, "eq (7) lower")
    T_e_max: float = param(_NM, -1000.0, 1000.0, "eq (7) upper")
    T_fc_min: float = param(_NM, 0.0, 2000.0, "eq (8) lower")
    T_fc_max: float = param(_NM, 0.0, 2000.0, "eq (8) upper")
    T_m_min: float = param(_NM, 0.0, 1000.0, "eq (9) lower")
    T_m_max: float = param(_NM, 0.0, 1000.0, "eq (9) upper, also the EM target")
    omega_e_min: float = param(_RADS, 0.0, 1000.0, "eq (10) lower (no-kill)")
    omega_e_max: float = param(_RADS, 0.0, 1000.0, "eq (10) upper")
    omega_c_min: float = param(_RADS, -100.0, 1000.0, "eq (11)")


#: ``[mpc] solver``: the QP solvers :class:`tcu.control.mpc.LaunchMpc` has a backend for
SOLVERS = ("osqp", "daqp")


@dataclass(frozen=True)
class MpcParams:
    """MPC tuning of [P19] section "Optimization problem and tuning", plus solver settings.

    ``w_m`` is the EM weight of W_u above θ_on: [P19] prints W_u = diag(0, 0, 0) for both cases
    (digits lost), a zero weight would remove the pull of T_m towards T_m,max that the text
    describes; the file's source says why its value makes the target win.
    """

    Ts: float = param("s", 1e-4, 1.0, "sampling time")
    p: int = param("-", 1, 500, "prediction horizon")
    m: int = param("-", 1, 100, "control horizon")
    W_y_e: float = param("-", 0.0, 1e4)
    W_y_c: float = param("-", 0.0, 1e4)
    W_du_e: float = param("-", 0.0, 1e4)
    W_du_fc: float = param("-", 0.0, 1e4)
    W_du_m: float = param("-", 0.0, 1e4)
    w_m: float = param("-", 0.0, 1e4, "W_u = diag(0, 0, w_m) at/above theta_on (the EM's pull to T_m,max)")
    slack_lin: float = param("-", 0.0, 1e8)
    slack_quad: float = param("-", 1e-6, 1e8)
    dist_gain: float = param("-", 0.0, 1.0, "disturbance observer gain per sample")
    omega_w_hold: float = param(_RADS, 0.0, 10.0, "hill-holder detection speed")
    eps_abs: float = param("-", 1e-9, 1e-2)
    eps_rel: float = param("-", 1e-9, 1e-2)
    max_iter: int = param("-", 10, 100000)
    check_termination: int = param("-", 1, 1000)
    polish: int = param("-", 0, 1)
    scaling: int = param("-", 0, 100)
    rho: float = param("-", 1e-6, 1e6, "OSQP's initial ADMM step size")
    adaptive_rho_interval: int = param("-", 0, 10000, "OSQP iterations between step-size updates (0: automatic)")
    step_budget: float = param("-", 0.01, 1.0, "fraction of the period the median control step may take "
                               "(CPU, timed at start-up by tcu)")
    solver: str = text("the QP solver of the MPC: 'osqp' (shipped) or 'daqp' (the optional extra daqp)")


@dataclass(frozen=True)
class ThermalParams:
    """Eq. (5) of [P19], reconstructed in parameters.md §1.5."""

    alpha_1: float = param("1/s", 0.0, 10.0)
    alpha_2: float = param("1/s", 0.0, 10.0)
    alpha_3: float = param("K/J", 0.0, 1.0)
    alpha_4: float = param("1/s", 0.0, 10.0)
    alpha_5: float = param("1/s", 0.0, 10.0)
    alpha_6: float = param("1/s", 0.0, 10.0)
    alpha_7: float = param("K/J", 0.0, 1.0)
    alpha_8: float = param("1/s", 0.0, 10.0)
    alpha_9: float = param("1/s", 0.0, 10.0)
    theta_h: float = param("degC", -40.0, 200.0, "ambient")


@dataclass(frozen=True)
class EngineMapParams:
    """Nominal engine map T_e = T_0(ω) + α_p (T_fl(ω) − T_0(ω)), parameters.md §1.6."""

    omega_fl: tuple[float, ...] = param(_RADS, 0.0, 1000.0, "full-load breakpoints")
    T_fl: tuple[float, ...] = param(_NM, 0.0, 2000.0, "full-load torque")
    T0_c0: float = param(_NM, 0.0, 500.0, "motoring constant")
    T0_c2: float = param("N*m*s^2/rad^2", 0.0, 1.0, "motoring quadratic coefficient")
    T_NA: float = param(_NM, 0.0, 2000.0, "naturally aspirated torque, available without boost")
    tau_tb: float = param("s", 1e-3, 10.0, "turbo torque build-up time constant")
    T_limit_tol: float = param(_NM, 0.0, 100.0, "the engine counts as boost-limited when it delivers this much "
                               "less than asked")


@dataclass(frozen=True)
class ClutchModelParams:
    """TCU simplified clutch model (no thermal effects), parameters.md §1.4."""

    mu_nom: float = param("-", 0.01, 1.0)
    n: float = param("-", 1.0, 20.0)
    R_m: float = param("m", 0.01, 1.0)
    F_max: float = param("N", 1.0, 1e5)
    delta_max: float = param("mm", 0.01, 10.0)
    kappa: float = param("-", 1e-6, 20.0)
    g_0: float = param("mm", 1e-3, 10.0, "pressure-plate gap open -> kiss (> 0: a released clutch is open)")
    i_lev: float = param("-", 0.1, 20.0)
    x_stroke: float = param("mm", 0.1, 50.0)


@dataclass(frozen=True)
class SetpointParams:
    """Launch set points of parameters.md §3."""

    omega_idle: float = param(_RADS, 0.0, 1000.0)
    omega_lock: float = param(_RADS, 0.0, 1000.0)
    t_lock: float = param("s", 0.05, 60.0)
    A_s: float = param(_RADS, 0.0, 1e4)
    T_sync: float = param("s", 1e-3, 10.0, "time constant of the slip's final approach (no-lurch lock-up)")
    T_sync_max: float = param("s", 1e-3, 10.0, "the final approach's slowest time constant: it starts once the slip, "
                              "at the rate it closes, is gone within this time")
    K_plan: float = param("1/s", 0.0, 1e3, "the final approach pulls a slip that lags its plan back at this rate")


@dataclass(frozen=True)
class LaunchParams:
    """Launch state machine and locked-phase hand-back."""

    eps_lock: float = param(_RADS, 0.0, 100.0, "lock-up detection threshold")
    em_rampout_rate: float = param("N*m/s", 1e-3, 1e5, "EM ramp-out after lock")
    K_hold: float = param("N*m*s/rad", 0.0, 100.0, "locked-phase speed-hold gain")
    T_accel: float = param("s", 1e-3, 10.0, "the acceleration at lock-up fades out with this time constant")
    jerk_max: float = param("m/s^3", 0.1, 100.0, "or slower: the car's jerk while it fades stays under this")
    theta_on: float = param("degC", -40.0, 600.0, "EM assist threshold on the estimate (both control laws)")
    theta_hyst: float = param("K", 0.0, 100.0, "switch-off hysteresis of the EM assist")
    omega_open: float = param(_RADS, 0.0, 1000.0, "Locked, off the accelerator: the clutch opens at this engine speed")
    pedal_off: float = param("%", 0.0, 100.0, "the driver counts as off the accelerator below this pedal")
    pedal_handover: float = param("%", 0.0, 100.0, "Locked: the driver takes the engine back by moving the pedal this "
                                  "far from where it was at lock-up (or by braking)")


@dataclass(frozen=True)
class PiParams:
    """Gains of the conventional (PI) Slipping-phase law, :class:`tcu.control.laws.PiLaw`."""

    K_p_e: float = param("N*m*s/rad", 0.0, 1e3, "engine-speed PI, proportional")
    K_i_e: float = param("N*m/rad", 0.0, 1e4, "engine-speed PI, integral")
    K_p_slip: float = param("N*m*s/rad", 0.0, 1e3, "slip-speed PI, proportional")
    K_i_slip: float = param("N*m/rad", 0.0, 1e4, "slip-speed PI, integral")
    T_e_follow: float = param("N*m", 0.0, 1e3, "engine counted as saturated when it delivers this much less than asked")
    omega_floor: float = param("rad/s", 0.0, 100.0, "the no-kill floor lies this far above omega_e_min")
    K_floor: float = param("1/s", 0.0, 1e3, "the engine approaches the floor at most as exp(-K_floor t)")
    a_climb: float = param("rad/s^2", 0.0, 1e3, "a short engine below its set point is let climb at least this fast")
    tau_rho: float = param("s", 1e-3, 10.0, "low-pass of the clutch's felt over commanded torque (eq. (1) inverted)")
    slip_rho: float = param("rad/s", 0.0, 500.0, "the felt clutch torque is estimated only above this slip")
    T_fc_rho: float = param("N*m", 0.0, 1e3, "... and above this commanded clutch torque")


@dataclass(frozen=True)
class SafeStateParams:
    """Input monitoring, SafeState reaction and recovery (issue 6; see :mod:`tcu.control.controller`)."""

    max_bad: int = param("-", 1, 100, "E2E-failed frames of one input in a row that make it invalid")
    t_startup: float = param("s", 0.0, 60.0, "power-up window in which a never-received input is awaited, "
                             "not a fault")
    slope_hold: float = param("deg", 0.0, 30.0, "|slope| at/above which SafeState may hold the clutch")
    omega_c_safe: float = param(_RADS, 0.0, 1000.0, "clutch speed below which SafeState holds a slipping "
                                "clutch on a slope")
    t_settle: float = param("s", 0.0, 60.0, "inputs valid this long before SafeState may recover")


@dataclass(frozen=True)
class PlausibilityParams:
    """Plausibility checks of the measurements (issue 12; :mod:`tcu.control.plausibility`)."""

    x_to_tol: float = param("mm", 0.0, 10.0, "throwout position tolerance on the lag band")
    x_to_debounce: float = param("s", 0.0, 10.0, "throwout position out of band this long is a fault")
    T_m_tol: float = param("N*m", 0.0, 1000.0, "EM torque tolerance on the lag band")
    T_m_debounce: float = param("s", 0.0, 10.0, "EM torque out of band this long is a fault")
    T_e_tol: float = param("N*m", 0.0, 1000.0, "engine torque tolerance on the map and turbo band")
    omega_governor: float = param("rad/s", 0.0, 1000.0, "idle governor's reach above omega_idle")
    T_e_debounce: float = param("s", 0.0, 10.0, "engine torque out of band this long is a fault")
    gear_tol: float = param("rad/s", 0.0, 1000.0, "omega_c - r_1 r_d omega_w tolerance")
    gear_rel: float = param("-", 0.0, 1.0, "relative part of the gear tolerance")
    gear_debounce: float = param("s", 0.0, 10.0, "speeds out of gear this long are a fault")
    R_w: float = param("m", 0.05, 2.0, "rolling radius of the vehicle speed check")
    v_tol: float = param("km/h", 0.0, 100.0, "vehicle speed tolerance")
    v_rel: float = param("-", 0.0, 1.0, "relative part of the vehicle speed tolerance")
    v_debounce: float = param("s", 0.0, 10.0, "vehicle speed out of band this long is a fault")
    locked_debounce: float = param("s", 0.0, 10.0, "slip above eps_lock in Locked this long is a fault")
    T_fc_tol: float = param("N*m", 0.0, 1000.0, "absolute clutch torque margin")
    adapted_T_fc_lo: float = param("-", 0.0, 1.0, "the no-kill prediction trusts a learnt clutch down to this x its model")
    adapted_kiss_mm: float = param("mm", 0.0, 5.0, "and its kiss point this much later")
    T_w_tol: float = param("N*m", 0.0, 1e5, "road-load torque tolerance at the wheels")
    window_e: float = param("s", 1e-3, 10.0, "window of the engine acceleration check")
    window_w: float = param("s", 1e-3, 10.0, "window of the wheel acceleration check")
    accel_debounce: float = param("s", 0.0, 10.0, "an acceleration window out of band this long is a fault")
    omega_e_margin: float = param("rad/s", 0.0, 100.0, "rounding margin of the engine speed change over a window")
    omega_w_margin: float = param("rad/s", 0.0, 10.0, "rounding margin of the wheel speed change over a window")
    speed_limit_debounce: float = param("s", 0.0, 10.0, "over-speed this long is a fault")
    underspeed_debounce: float = param("s", 0.0, 10.0, "a no-kill violation, now or predicted, this long is a fault")
    frozen_window: float = param("s", 0.01, 1.0, "omega_e unchanged this long while slipping engaged is suspect")
    frozen_debounce: float = param("s", 0.01, 10.0, "omega_e unchanged this long while slipping engaged is a fault")
    frozen_ref_change: float = param(_RADS, 0.0, 100.0, "... only while the engine speed asked moved this much over the window")
    I_dc_tol: float = param("A", 0.0, 1000.0, "DC current against T_m omega_m / (eta V): absolute tolerance")
    I_dc_rel: float = param("-", 0.0, 1.0, "... plus this fraction of the expected current")
    I_dc_debounce: float = param("s", 0.0, 10.0, "DC current out of band this long is a fault")
    soc_tol: float = param("%", 0.0, 100.0, "the change of the SOC against the integrated current: absolute tolerance")
    soc_rel: float = param("-", 0.0, 1.0, "... plus this fraction of the integrated change")
    soc_window: float = param("s", 0.1, 3600.0, "the SOC's change is checked over this window")
    soc_debounce: float = param("s", 0.0, 10.0, "SOC out of band this long is a fault")
    V_pack_tol: float = param("V", 0.0, 100.0, "pack voltage against OCV(SOC) - I R_i: absolute tolerance")
    R_i_rel: float = param("-", 0.0, 10.0, "... plus this fraction of I R_i")
    V_pack_debounce: float = param("s", 0.0, 10.0, "pack voltage out of band this long is a fault")


@dataclass(frozen=True)
class BatteryParams:
    """The TCU's nominal copy of the 48 V pack and of the EM's efficiency (issue 21): the EM torque bound of
    each step (:mod:`tcu.control.em_limits`), its SOC reserve, and the pack model the plausibility checks
    compare ``BMS_Status`` with (:mod:`tcu.control.plausibility`)."""

    eta_em: float = param("-", 0.1, 1.0, "EM and inverter efficiency, shaft power over DC power, of the battery bound")
    omega_m_min: float = param(_RADS, 1e-3, 100.0, "the battery bound divides by the EM speed, never by less than this")
    soc_reserve: float = param("%", 0.0, 100.0, "below this state of charge the assist shrinks")
    soc_assist_min: float = param("%", 0.0, 100.0, "at and below this state of charge, no assist")
    n_s: float = param("-", 1, 100, "cells in series")
    Q_Ah: float = param("A*h", 0.1, 1000.0, "pack capacity")
    soc_table: tuple[float, ...] = param("%", 0.0, 100.0, "SOC points of the cell's open-circuit voltage table")
    ocv_table: tuple[float, ...] = param("V", 1.0, 5.0, "cell open-circuit voltage at each SOC point")
    R_25: float = param("ohm", 1e-4, 1.0, "pack internal resistance at 25 degC")
    B_R: float = param("K", 0.0, 20000.0, "Arrhenius temperature coefficient of the internal resistance")

    def ocv(self, soc_pct: float) -> float:
        """Pack open-circuit voltage at ``soc_pct``, V: ``n_s`` times the cell's table (linear, held at its ends)."""
        return self.n_s * interp(soc_pct, self.soc_table, self.ocv_table)

    def R_i(self, theta_C: float) -> float:
        """Pack internal resistance at ``theta_C``, Ω: R_25 exp(B_R (1/T − 1/T_25)) (Arrhenius, T in K)."""
        return self.R_25 * math.exp(self.B_R * (1.0 / (theta_C + 273.15) - 1.0 / 298.15))

    def assist(self, soc_pct: float) -> float:
        """The SOC reserve's share of the assist at ``soc_pct``: 1 at and above ``soc_reserve``, 0 at and below
        ``soc_assist_min``, linear between; 1 for an unknown (NaN) state of charge."""
        if not math.isfinite(soc_pct):
            return 1.0
        return min(1.0, max(0.0, (soc_pct - self.soc_assist_min) / (self.soc_reserve - self.soc_assist_min)))


@dataclass(frozen=True)
class EnvelopeParams:
    """The cars and conditions the TCU launches without retuning (``docs/envelope.md``): the plausibility
    bands are derived from these ranges (:mod:`tcu.control.plausibility`), the adaptation is bounded by
    them (:mod:`tcu.control.adaptation`), and the envelope campaign draws its cars from them. The
    nominal models of the other sections are one point inside."""

    T_NA_min: float = param(_NM, 0.0, 2000.0, "lowest torque the engine delivers at once, without boost")
    T_NA_max: float = param(_NM, 0.0, 2000.0, "highest torque the engine delivers at once, without boost")
    tau_tb_min: float = param("s", 1e-3, 10.0, "fastest turbo torque build-up")
    tau_tb_max: float = param("s", 1e-3, 10.0, "slowest turbo torque build-up")
    T_fl_rel: float = param("-", 0.0, 0.9, "full-load curve: +- this fraction of [engine_map].T_fl")
    J_ef_rel: float = param("-", 0.0, 0.9, "engine and flywheel inertia: +- this fraction of [model] J_e + J_f")
    mu_level_rel: float = param("-", 0.0, 0.9, "the clutch's friction level: +- this fraction (mu_min, mu_max "
                                "include it)")
    mu_min: float = param("-", 0.01, 1.0, "lowest friction coefficient of the clutch up to theta_fade_C[0]")
    mu_max: float = param("-", 0.01, 1.0, "highest friction coefficient of the clutch")
    theta_fade_C: tuple[float, ...] = param("degC", -40.0, 600.0, "facing temperatures of the fade table")
    fade: tuple[float, ...] = param("-", 0.0, 1.0, "lowest friction at theta_fade_C, a fraction of mu_min")
    theta_fade_margin: float = param("K", 0.0, 200.0, "the fade is read at the estimate + this margin")
    F_max_rel: float = param("-", 0.0, 0.9, "the clamp load's scale: +- this fraction (clamp_lo, clamp_hi include it)")
    clamp_lo: float = param("-", 0.0, 1.0, "lowest clamp load at a cushion-spring deflection, x the nominal curve")
    clamp_hi: float = param("-", 1.0, 10.0, "highest clamp load at a cushion-spring deflection, x the nominal curve")
    kiss_mm: float = param("mm", 0.0, 5.0, "kiss point: +- this bearing travel from [clutch_model]'s")
    kiss_hot_mm: float = param("mm", 0.0, 5.0, "and a hot cushion spring's earlier contact")
    tau_c_rel: float = param("-", 0.0, 0.9, "clutch actuator lag: +- this fraction of [model].tau_c")
    tau_m_rel: float = param("-", 0.0, 0.9, "EM lag: +- this fraction of [model].tau_m")
    m_nominal: float = param("kg", 1.0, 1e5, "the vehicle mass [model].J_w holds (as m R_w^2)")
    m_min: float = param("kg", 1.0, 1e5, "lightest vehicle")
    m_max: float = param("kg", 1.0, 1e5, "heaviest vehicle")
    slope_min_deg: float = param("deg", -30.0, 30.0, "road slope, lowest")
    slope_max_deg: float = param("deg", -30.0, 30.0, "road slope, highest")
    theta_0_min_C: float = param("degC", -40.0, 400.0, "clutch temperature at the launch, lowest")
    theta_0_max_C: float = param("degC", -40.0, 400.0, "clutch temperature at the launch, highest")
    alpha_n_sigma: float = param("-", 0.0, 10.0, "thermal alphas: +- this many of their standard deviations")
    offset_omega_e: float = param(_RADS, 0.0, 100.0, "sensor offset of ECM_Status.EngineSpeed, +-")
    offset_omega_c: float = param(_RADS, 0.0, 100.0, "sensor offset of VEH_Speeds.ClutchSpeed, +-")
    offset_omega_w: float = param(_RADS, 0.0, 10.0, "sensor offset of VEH_Speeds.WheelSpeed, +-")
    offset_x_to: float = param("mm", 0.0, 10.0, "sensor offset of CLU_Status.ThrowoutPosActual, +-")
    offset_T_e: float = param(_NM, 0.0, 100.0, "estimate offset of ECM_Status.EngineTorqueActual, +-")
    offset_T_m: float = param(_NM, 0.0, 100.0, "estimate offset of INV_Status.MotorTorqueActual, +-")
    offset_T_w: float = param(_NM, 0.0, 1000.0, "estimate offset of VEH_RoadLoad.RoadLoadTorque, +-")

    def fade_at(self, theta_C: float) -> float:
        """The fade table's factor at ``theta_C`` + ``theta_fade_margin`` (linear, held beyond its ends)."""
        th, f = self.theta_fade_C, self.fade
        x = theta_C + self.theta_fade_margin
        if math.isnan(x):  # no estimate: the hottest, lowest factor
            return f[-1]
        if x <= th[0]:
            return f[0]
        if x >= th[-1]:
            return f[-1]
        i = next(k for k in range(1, len(th)) if x < th[k])
        return f[i - 1] + (f[i] - f[i - 1]) * (x - th[i - 1]) / (th[i] - th[i - 1])


@dataclass(frozen=True)
class RegenParams:
    """Regenerative braking (issue 22; :meth:`tcu.control.em_limits.EmLimits.regen`): outside a launch, while the
    driver brakes, the EM brakes the car as a generator inside the BMS's charge current limit; the car's brake
    system blends the friction brakes in for the rest."""

    T_regen_max: float = param(_NM, 0.0, 1000.0, "the largest generating torque the TCU asks of the EM")
    brake_gain: float = param("N*m/%", 0.0, 1000.0, "the brake system's torque at the wheels per % of brake pedal")
    v_regen_off: float = param("km/h", 0.0, 100.0, "below this vehicle speed no regeneration")
    v_regen_full: float = param("km/h", 0.0, 100.0, "above this vehicle speed the whole regeneration")


@dataclass(frozen=True)
class FadeParams:
    """Fade protection (issue 22): thresholds on the thermal observer's estimate θ̂_cm."""

    theta_warn: float = param("degC", -40.0, 400.0, "at and above: TCU_EngineRequest.FadeWarning")
    theta_crit: float = param("degC", -40.0, 400.0, "at and above: no launch starts (TCU_EngineRequest.LaunchInhibited)")
    theta_resume: float = param("degC", -40.0, 400.0, "a launch inhibited by theta_crit is allowed again below this")
    shift: int = param("-", 0, 1, "1: a launch that starts warned is shifted towards the EM and engaged sooner; 0: not")
    t_lock_factor: float = param("-", 0.05, 1.0, "a launch that starts warned plans its lock-up at t_lock x this (ICE)")
    t_lock_factor_hev: float = param("-", 0.05, 1.0, "the same in HEV mode (the EM carries the road load's part)")

    def factor(self, mode: str) -> float:
        """The warned launch's lock-up factor of ``mode`` (``'ice'`` or ``'hev'``)."""
        return self.t_lock_factor_hev if mode == "hev" else self.t_lock_factor

    def setpoints(self, sp: SetpointParams, mode: str) -> SetpointParams:
        """The set points of a launch that starts warned in ``mode``: ``sp`` with ``t_lock`` x its factor
        (:meth:`factor`; with ``shift`` 0: ``sp`` itself; a factor of 1 gives set points equal to ``sp``)."""
        return replace(sp, t_lock=sp.t_lock * self.factor(mode)) if self.shift else sp


@dataclass(frozen=True)
class TcuParams:
    """All TCU parameters, one field per TOML section."""

    model: ModelParams
    limits: LimitParams
    mpc: MpcParams
    observer: ThermalParams
    engine_map: EngineMapParams
    clutch_model: ClutchModelParams
    setpoints: SetpointParams
    launch: LaunchParams
    safe_state: SafeStateParams
    pi: PiParams
    plausibility: PlausibilityParams
    battery: BatteryParams
    envelope: EnvelopeParams
    regen: RegenParams
    fade: FadeParams
    path: str = ""


#: section -> its parameter dataclass (each a different class: the loaded section is typed where it is used)
_SECTIONS: dict[str, type[Any]] = {
    "model": ModelParams, "limits": LimitParams, "mpc": MpcParams, "observer": ThermalParams,
    "engine_map": EngineMapParams, "clutch_model": ClutchModelParams, "setpoints": SetpointParams,
    "launch": LaunchParams, "safe_state": SafeStateParams, "pi": PiParams, "plausibility": PlausibilityParams,
    "battery": BatteryParams, "envelope": EnvelopeParams, "regen": RegenParams,
    "fade": FadeParams,
}
_INTEGERS = {"mpc": ("p", "m", "max_iter", "check_termination", "polish", "scaling", "adaptive_rho_interval"),
             "safe_state": ("max_bad",), "battery": ("n_s",), "fade": ("shift",)}


def check_horizons(p: int, m: int, tau_c: float, tau_m: float, Ts: float, where: str = "MPC horizons") -> None:
    """Eq. (12) of [P19]: p − m > max(τ_c, τ_m)/T_s (the extraction prints the denominator T_c),
    and 1 ≤ m ≤ p.

    :param where: the prefix of the error (the file and key when loading).
    :raises ConfigError: (a ValueError) naming eq. (12) when the horizons are too short.
    """
    _check(1 <= m <= p, where, f"1 <= m <= p, got p = {p}, m = {m}")
    bound = max(tau_c, tau_m) / Ts
    _check(p - m > bound, where, f"p - m > max(tau_c, tau_m)/Ts = {bound:g} (eq. (12) of [P19]), got p - m = {p - m}")


def _check(cond: bool, where: str, expectation: str) -> None:
    if not cond:
        raise ConfigError(f"{where}: expected {expectation}")


def _check_semantics(prm: dict, path: Path) -> None:
    """Values each in its range that together make nonsense (issue 12, item 6)."""
    fd: FadeParams = prm["fade"]
    _check_setpoints(prm["setpoints"], prm["mpc"], prm["launch"].eps_lock, path, "")
    # a launch that starts warned runs on set points of its own: the same conditions, named by its factor's key
    for mode, key in (("ice", "t_lock_factor"), ("hev", "t_lock_factor_hev")):
        _check_setpoints(fd.setpoints(prm["setpoints"], mode), prm["mpc"], prm["launch"].eps_lock, path, f"[fade].{key}")
    lim: LimitParams = prm["limits"]
    eng: EngineMapParams = prm["engine_map"]
    _check_envelope(prm, path)
    _check_battery(prm["battery"], path)
    _check(fd.theta_warn <= fd.theta_resume < fd.theta_crit, f"{path}: [fade].theta_resume",
           f"theta_warn = {fd.theta_warn:g} <= theta_resume < theta_crit = {fd.theta_crit:g} degC, got "
           f"{fd.theta_resume:g} degC")
    rg: RegenParams = prm["regen"]
    _check(rg.v_regen_off < rg.v_regen_full, f"{path}: [regen].v_regen_off",
           f"a speed below v_regen_full = {rg.v_regen_full:g} km/h (the regeneration fades in between), got "
           f"{rg.v_regen_off:g} km/h")
    _check(max(eng.T_fl) >= lim.T_e_max, f"{path}: [engine_map].T_fl",
           f"a full-load curve that reaches the engine torque limit [limits].T_e_max = {lim.T_e_max:g} N*m (eq. "
           f"(7) of [P19]: the limits are the engine map's extremes; below it the MPC plans torque the engine "
           f"cannot give), got a maximum of {max(eng.T_fl):g} N*m")


def _check_setpoints(sp: SetpointParams, mpc: MpcParams, eps: float, path: Path, key: str) -> None:
    """The set points ``sp`` against the horizon and the lock-up threshold; ``key``: the key an error names
    instead of ``[mpc].p`` and ``[launch].eps_lock`` (the warned launch's ``[fade].t_lock_factor``), empty for
    those."""
    _check(mpc.p * mpc.Ts <= sp.t_lock + 1e-9, f"{path}: {key or '[mpc].p'}",
           f"a prediction horizon p Ts within the planned slipping phase t_lock = {sp.t_lock:g} s (eq. (6) of "
           f"[P19] is the slipping-phase model: past lock-up it predicts a slip the clutch no longer has), "
           f"got p Ts = {mpc.p} x {mpc.Ts:g} s = {mpc.p * mpc.Ts:g} s")
    t_early = LOCK_EARLIEST_FRACTION * sp.t_lock
    w_e, w_c = setpoints(t_early, sp)
    slip_early = float(w_e - w_c)
    _check(eps < slip_early, f"{path}: {key or '[launch].eps_lock'}",
           f"a lock-up threshold below the set points' slip at {LOCK_EARLIEST_FRACTION:g} t_lock "
           f"({slip_early:.3g} rad/s; a larger one declares lock-up before the speeds are synchronised, "
           f"at the start when above omega_idle = {sp.omega_idle:g} rad/s), got {eps:g} rad/s")


def _check_battery(b: BatteryParams, path: Path) -> None:
    """The SOC reserve's two points in order, the OCV table a table rising with the state of charge."""
    where = f"{path}: [battery]"
    _check(b.soc_assist_min < b.soc_reserve, f"{where}.soc_assist_min",
           f"a state of charge below soc_reserve = {b.soc_reserve:g} % (the assist shrinks between them), got "
           f"{b.soc_assist_min:g} %")
    soc, ocv = b.soc_table, b.ocv_table
    _check(len(soc) == len(ocv) >= 2, f"{where}.ocv_table",
           f"as many entries as soc_table (>= 2), got {len(ocv)} and {len(soc)}")
    _check(all(y > x for x, y in zip(soc, soc[1:])), f"{where}.soc_table", "strictly increasing SOC points")
    _check(all(y > x for x, y in zip(ocv, ocv[1:])), f"{where}.ocv_table", "an open-circuit voltage rising with SOC")


def _check_envelope(prm: dict, path: Path) -> None:
    """The envelope's ranges in order, the nominal models inside them, its fade table a table."""
    env: EnvelopeParams = prm["envelope"]
    where = f"{path}: [envelope]"
    for lo_key, hi_key in (("T_NA_min", "T_NA_max"), ("tau_tb_min", "tau_tb_max"), ("mu_min", "mu_max"),
                           ("m_min", "m_max"), ("slope_min_deg", "slope_max_deg"), ("theta_0_min_C", "theta_0_max_C")):
        _check(getattr(env, lo_key) <= getattr(env, hi_key), f"{where}.{lo_key}",
               f"{lo_key} <= {hi_key} = {getattr(env, hi_key):g}, got {getattr(env, lo_key):g}")
    eng: EngineMapParams = prm["engine_map"]
    cl: ClutchModelParams = prm["clutch_model"]
    for key, v, lo, hi in (("T_NA", eng.T_NA, env.T_NA_min, env.T_NA_max),
                           ("tau_tb", eng.tau_tb, env.tau_tb_min, env.tau_tb_max)):
        _check(lo <= v <= hi, f"{path}: [engine_map].{key}",
               f"the nominal engine inside the envelope, [envelope] {lo:g}..{hi:g}, got {v:g}")
    _check(env.mu_min <= cl.mu_nom <= env.mu_max, f"{path}: [clutch_model].mu_nom",
           f"the nominal friction inside the envelope, [envelope] mu_min..mu_max = {env.mu_min:g}..{env.mu_max:g}, "
           f"got {cl.mu_nom:g}")
    _check(env.m_min <= env.m_nominal <= env.m_max, f"{where}.m_nominal",
           f"m_min <= m_nominal <= m_max, got {env.m_nominal:g} kg")
    th, f = env.theta_fade_C, env.fade
    _check(len(th) == len(f) >= 1, f"{where}.fade", f"as many entries as theta_fade_C (>= 1), got {len(f)} and {len(th)}")
    _check(all(b > a for a, b in zip(th, th[1:])), f"{where}.theta_fade_C", "strictly increasing temperatures")
    _check(all(b <= a for a, b in zip(f, f[1:])), f"{where}.fade", "a factor that does not rise with the temperature")


def check_against_dbc(prm: TcuParams, codec: Codec) -> None:
    """The parameters against the communication matrix the TCU runs on.

    :raises ConfigError: naming the parameter file, the key and the DBC file, when the sampling time
        is not the cycle time of the TCU's messages, eps_lock is below ``EPS_LOCK_MIN_STEPS``
        resolution steps of the measured slip, a plausibility margin is below the rounding of the
        speed it is for, or a limit of (7)-(9) or the clutch stroke does not fit the range of the
        signal that carries it.
    """
    path, dbc = prm.path, codec.path
    period = codec.period_s("TCU")
    _check(abs(prm.mpc.Ts - period) <= 1e-9, f"{path}: [mpc].Ts",
           f"the TCU's period, GenMsgCycleTime of the messages it sends = {period:g} s in {dbc} (it steps "
           f"once per plant speed frame), got {prm.mpc.Ts:g} s")
    res = codec.by_name["ECM_Status"].resolution["EngineSpeed"] + codec.by_name["VEH_Speeds"].resolution["ClutchSpeed"]
    eps = prm.launch.eps_lock
    _check(eps >= EPS_LOCK_MIN_STEPS * res - 1e-12, f"{path}: [launch].eps_lock",
           f"at least {EPS_LOCK_MIN_STEPS} resolution steps of the measured slip (EngineSpeed + ClutchSpeed "
           f"scales in {dbc}: {res:g} rad/s) = {EPS_LOCK_MIN_STEPS * res:g} rad/s, got {eps:g} rad/s")
    lim, cl = prm.limits, prm.clutch_model
    for lo, hi, msg, sig in (("T_e_min", "T_e_max", "TCU_EngineRequest", "EngineTorqueRef"),
                             ("T_fc_min", "T_fc_max", "TCU_ClutchRequest", "ClutchTorqueRef"),
                             ("T_m_min", "T_m_max", "TCU_MotorRequest", "MotorTorqueRequest")):
        a, b = codec.by_name[msg].limits[sig]
        for key in (lo, hi):
            v = getattr(lim, key)
            _check(a <= v <= b, f"{path}: [limits].{key}",
                   f"a value inside the range of {msg}.{sig} that carries it, [{a:g}, {b:g}] in {dbc}, got {v:g}")
    pl = prm.plausibility
    for key, msg, sig in (("omega_e_margin", "ECM_Status", "EngineSpeed"), ("omega_w_margin", "VEH_Speeds", "WheelSpeed")):
        step = codec.by_name[msg].resolution[sig]
        _check(getattr(pl, key) >= 2 * step - 1e-12, f"{path}: [plausibility].{key}",
               f"at least the rounding of a change between two samples of {msg}.{sig}, 2 x {step:g} rad/s in "
               f"{dbc}, got {getattr(pl, key):g} rad/s")
    a, b = codec.by_name["TCU_ClutchRequest"].limits["ThrowoutPosRequest"]
    _check(a <= cl.x_stroke <= b, f"{path}: [clutch_model].x_stroke",
           f"a released position the bus can carry, inside TCU_ClutchRequest.ThrowoutPosRequest [{a:g}, {b:g}] "
           f"mm in {dbc}, got {cl.x_stroke:g} mm")


def load_tcu_params(path: str | Path = DEFAULT_TCU_PARAMS, codec: Codec | None = None) -> TcuParams:
    """Read and check the TCU parameter file.

    :param path: a TOML file with the sections ``model, limits, mpc, observer, engine_map,
        clutch_model, setpoints, launch, safe_state, pi, plausibility, battery, envelope``.
    :raises ConfigError: on a missing/unknown section or key, a wrong unit, a value out of its
        range, a non-integer horizon, a lower limit above its upper limit, a full-load table that
        is not strictly increasing in speed or whose arrays differ in length, or horizons that
        violate eq. (12) of [P19], values that make nonsense together (a horizon past the planned
        lock-up, a lock-up threshold the set points reach before the speeds are synchronised, an
        engine torque limit above the engine map), or that do not fit the DBC (``codec``, default
        the project's; :func:`check_against_dbc`); the message names the file and the key.
    """
    path = Path(path)
    doc = read_toml(path)
    unknown = sorted(set(doc) - set(_SECTIONS))
    if unknown:
        raise ConfigError(f"{path}: unknown section [{unknown[0]}] (expected {', '.join(_SECTIONS)})")
    sections = {}
    for name, cls in _SECTIONS.items():
        if name not in doc:
            raise ConfigError(f"{path}: missing section [{name}]")
        sec = load_section(cls, doc[name], f"{path}: [{name}]")
        ints = {}
        for key in _INTEGERS.get(name, ()):
            v = getattr(sec, key)
            _check(float(v).is_integer(), f"{path}: [{name}].{key}", f"an integer, got {v!r}")
            ints[key] = int(v)
        if ints:
            sec = cls(**{**sec.__dict__, **ints})
        sections[name] = sec
    lim: LimitParams = sections["limits"]
    where = f"{path}: [limits]"
    for lo, hi in (("T_e_min", "T_e_max"), ("T_fc_min", "T_fc_max"), ("T_m_min", "T_m_max"),
                   ("omega_e_min", "omega_e_max")):
        _check(getattr(lim, lo) < getattr(lim, hi), f"{where}.{lo}", f"{lo} < {hi}")
    eng: EngineMapParams = sections["engine_map"]
    where = f"{path}: [engine_map]"
    _check(len(eng.omega_fl) == len(eng.T_fl) >= 2, f"{where}.T_fl",
           f"as many entries as omega_fl (>= 2), got {len(eng.T_fl)} and {len(eng.omega_fl)}")
    _check(all(b > a for a, b in zip(eng.omega_fl, eng.omega_fl[1:])), f"{where}.omega_fl",
           "strictly increasing speeds")
    mpc: MpcParams = sections["mpc"]
    mdl: ModelParams = sections["model"]
    check_horizons(mpc.p, mpc.m, mdl.tau_c, mdl.tau_m, mpc.Ts, f"{path}: [mpc].p")
    _check(mpc.solver in SOLVERS, f"{path}: [mpc].solver", f"one of {', '.join(SOLVERS)}, got {mpc.solver!r}")
    cl: ClutchModelParams = sections["clutch_model"]
    _check(cl.i_lev * (cl.g_0 + cl.delta_max) <= cl.x_stroke, f"{path}: [clutch_model].x_stroke",
           "x_stroke >= i_lev (g_0 + delta_max) (full clamp reachable within the stroke)")
    _check(math.isfinite(mdl.J_v(1)) and mdl.J_ef > 0 and mdl.J_v(0) > 0, f"{path}: [model].J_e",
           "positive J_ef and J_v")
    _check_semantics(sections, path)
    prm = TcuParams(**sections, path=str(path))
    check_against_dbc(prm, codec or Codec())
    return prm
