"""Slipping-phase control laws: what computes [T_e, T_fc, T_m] while the clutch slips.

The launch supervisor (:class:`tcu.control.controller.TcuController`) owns everything else (state
machine, observer, SafeState, Locked phase, inversions, NaN guard); a law only maps this step's
measurement, set points and thermal estimate to three torques inside (7)-(9). See ``docs/tcu.md``
for what each law is and what the MPC buys over the PI.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable, Protocol

from dbc.config import ConfigError
from tcu.control.engine_torque import EngineTorqueModel
from tcu.control.launch import EmSwitch
from tcu.control.mpc import LaunchMpc, MpcResult
from tcu.control.setpoints import SetpointTable
from tcu.interface import MpcStatus, TcuMeasurement
from tcu.params import EngineMapParams, TcuParams

__all__ = ["SlipOutput", "SlipLaw", "MpcLaw", "PiLaw", "LAWS", "make_law"]


@dataclass(frozen=True, slots=True)
class SlipOutput:
    """One Slipping-phase step of a law.

    Attributes:
        T_e, T_fc, T_m: references, N·m, inside (7)-(9).
        omega_e_ref, omega_c_ref: the set points of this step, rad/s.
        em_assist: the EM-assist switch is on (θ̂_cm ≥ θ_on, HEV).
        status, solve_time_us, iterations, slack, omega_e_pred, omega_c_pred: the MPC's internals
            (a PI reports ``Solved``, its run time, and no prediction).
    """

    T_e: float
    T_fc: float
    T_m: float
    omega_e_ref: float
    omega_c_ref: float
    em_assist: bool
    status: MpcStatus = MpcStatus.Solved
    solve_time_us: float = 0.0
    iterations: int = 0
    slack: float = 0.0
    omega_e_pred: tuple[float, ...] = ()
    omega_c_pred: tuple[float, ...] = ()


class SlipLaw(Protocol):
    """A Slipping-phase control law."""

    name: str

    def start(self, meas: TcuMeasurement, warned: bool = False) -> None:
        """A new slipping phase starts with this measurement (reset integrators, warm starts); ``warned``: a launch
        that starts warned of fade (``[fade]``, issue 22): the EM assist from its first step, the set points of
        ``[fade].t_lock_factor`` or ``t_lock_factor_hev`` (:meth:`tcu.params.FadeParams.setpoints`)."""
        ...

    def step(self, meas: TcuMeasurement, ts: float, theta_cm_hat: float, u_prev: tuple[float, float, float],
             em_available: bool = True, T_m_max: float = math.inf) -> SlipOutput:
        """One step at ``ts`` s after the launch start; ``u_prev`` = last commanded [T_e, T_fc, T_m], N·m;
        ``em_available`` False while the EM is off (a fault): T_m = 0, as in ICE mode; ``T_m_max``: this step's
        EM torque bound inside the EM's and the battery's limits (:mod:`tcu.control.em_limits`), N·m."""
        ...

    def adapt(self, engine_map: EngineMapParams) -> None:
        """The engine as learnt (its torque build-up, :mod:`tcu.control.adaptation`), from the next launch."""
        ...


class MpcLaw:
    """The MPC of eq. (6) of [P19] (:class:`tcu.control.mpc.LaunchMpc`) on the launch set points, with
    the engine torque bounded by what the engine can deliver (:class:`EngineTorqueModel`): the request
    sent to the ECM is what the launch needs, the clutch and EM moves are planned with the torque the
    engine will deliver (docs/tcu.md, "Engine torque")."""

    name = "mpc"

    def __init__(self, params: TcuParams, mode: str):
        self.mpc = LaunchMpc(params, mode)
        #: the set points of a launch and of a launch that starts warned of fade
        self._tables = _setpoint_tables(params, mode, self.mpc.p)
        self._sp = self._tables[0]
        self._lim = params.limits
        self.engine = EngineTorqueModel(params.engine_map, params.mpc.Ts)
        #: the last solve's full result (prediction, disturbance estimate, raw move)
        self.last: MpcResult | None = None

    def start(self, meas: TcuMeasurement, warned: bool = False) -> None:
        self.mpc.reset(0.0, 0.0, warned)
        self._sp = self._tables[warned]
        self.engine.reset()

    def adapt(self, engine_map: EngineMapParams) -> None:
        self.engine = EngineTorqueModel(engine_map, self.mpc.Ts)

    def step(self, meas, ts, theta_cm_hat, u_prev, em_available=True, T_m_max=math.inf) -> SlipOutput:
        r_e, r_c = self._sp.window(ts)
        eng, we = self.engine, meas.omega_e
        eng.observe(meas.T_e_actual, we)
        res = self.mpc.solve((we, meas.omega_w), u_prev, meas.T_w, r_e[1:], r_c[1:], theta_cm_hat,
                             meas.T_e_actual, em_available, engine_cap=lambda T: eng.available(T, we), T_m_max=T_m_max)
        T_e = res.T_e_request
        eng.commit(T_e)
        self.last = res
        return SlipOutput(
            T_e, float(res.u[1]), float(res.u[2]), float(r_e[0]), float(r_c[0]), res.em_assist,
            res.status, res.solve_time_us, res.iterations, res.slack,
            tuple(res.y_pred[:, 0].tolist()), tuple(res.y_pred[:, 1].tolist()))


class PiLaw:
    """The conventional launch control an OEM ships without MPC: two PI loops with feed-forward.

    With e_e = ω_e^ref − ω_e, e_s = (ω_e − ω_c) − (ω_e^ref − ω_c^ref), the set points' rates ω̇^ref
    and the clutch torque the vehicle needs to follow ω_c^ref (eq. (2) solved for T_fc, with the
    measured T_w and EM torque)::

        T_fc,need = (J_v ω̇_c^ref / (r₁r_d) + T_w − s r₂r_d T_m,actual) / (r₁r_d) + b_g ω_c^ref
        T_e  = J_ef ω̇_e^ref + b_e ω_e^ref + T_fc,need + K_p,e e_e + K_i,e ∫e_e    (set-point feed-forward, eq. (1))
        T_fc = T_e,actual − J_ef ω̇_e^ref − b_e ω_e + K_p,s e_s + K_i,s ∫e_s       (engine torque as feed-forward)
        T_m  = min(T_m,max, the step's EM bound) while the EM-assist switch is on (HEV), else 0

    and T_fc ≤ (T_e,actual − b_e ω_e + J_ef K_floor (ω_e − ω_e,min − omega_floor)) / max(1, ρ̂) (eq. (1)): the
    clutch drags the engine towards a floor ``omega_floor`` above the no-kill limit of eq. (10) no faster than
    e^(−K_floor t), ρ̂ the clutch's torque as the engine feels it (eq. (1) inverted, T_e,actual − b_e ω_e
    − J_ef ω̇_e) over the torque commanded (through the actuator's lag τ_c), low-passed over ``tau_rho``, so a
    clutch stronger than the TCU's model (μ, clamp load, kiss point) drags no faster either; and while the
    engine is short of torque below its set point it lets it climb at
    ``a_climb`` (an envelope car too heavy for its weak, slow engine was otherwise dragged at 100 rad/s²
    onto the limit, or bogged down where the engine has least torque); clipped to (7)-(9). An integrator does
    not integrate further into a saturated output (conditional integration, anti-windup), and the engine's
    does not while the engine delivers more than ``T_e_follow`` less than was asked (its turbo build-up).
    """

    name = "pi"

    def __init__(self, params: TcuParams, mode: str):
        self._pi, self._lim, self._mdl = params.pi, params.limits, params.model
        self._Ts = params.mpc.Ts
        self._tables = _setpoint_tables(params, mode, 1)
        self._sp = self._tables[0]
        self.em = EmSwitch(params.launch.theta_on, params.launch.theta_hyst, mode == "hev")
        self._i_e = self._i_s = 0.0
        s = 1 if mode == "hev" else 0
        self._r1rd = self._mdl.r_1 * self._mdl.r_d
        self._sr2rd = s * self._mdl.r_2 * self._mdl.r_d
        self._J_v = self._mdl.J_v(s)
        self._a_lag = 1.0 - math.exp(-self._Ts / self._mdl.tau_c)
        self._a_rho = 1.0 - math.exp(-self._Ts / self._pi.tau_rho)
        self.start(None)

    def start(self, meas: TcuMeasurement | None, warned: bool = False) -> None:
        self._i_e = self._i_s = 0.0
        self.em.reset(warned)
        self._sp = self._tables[warned]
        #: the commanded clutch torque through the actuator's lag, N·m; the last engine speed, rad/s
        self._T_fc_lag, self._we_prev = 0.0, math.nan
        #: the clutch's torque as the engine feels it over the commanded one (eq. (1) inverted), low-passed
        self.rho = 1.0

    def adapt(self, engine_map: EngineMapParams) -> None:
        """The PI law has no engine model: nothing to adapt."""

    def step(self, meas, ts, theta_cm_hat, u_prev, em_available=True, T_m_max=math.inf) -> SlipOutput:
        t0 = time.perf_counter()
        g, lim, J_ef, b_e, Ts = self._pi, self._lim, self._mdl.J_ef, self._mdl.b_e, self._Ts
        r_e, r_c = self._sp.window(ts)
        re0, rc0 = float(r_e[0]), float(r_c[0])
        dre, drc = (float(r_e[1]) - re0) / Ts, (float(r_c[1]) - rc0) / Ts
        we, wc = meas.omega_e, meas.omega_c
        e_e = re0 - we
        e_s = (we - wc) - (re0 - rc0)
        T_e_act = meas.T_e_actual if math.isfinite(meas.T_e_actual) else u_prev[0]
        on = self.em.update(theta_cm_hat, em_available)
        T_m = max(lim.T_m_min, min(lim.T_m_max, T_m_max)) if on else lim.T_m_min
        T_fc_raw = T_e_act - J_ef * dre - b_e * we + g.K_p_slip * e_s + g.K_i_slip * self._i_s
        # the clutch never drags the engine towards its floor faster than exp(-K_floor t) (eq. (1)), and lets it
        # climb at a_climb while it is short of torque below its set point (it bogged down where it has least)
        engine_short = T_e_act < u_prev[0] - self._pi.T_e_follow
        a = g.K_floor * (we - lim.omega_e_min - g.omega_floor)
        if engine_short and e_e > 0.0:
            a = min(a, -g.a_climb)
        self._T_fc_lag += self._a_lag * (u_prev[1] - self._T_fc_lag)
        if we - wc > g.slip_rho and self._T_fc_lag > g.T_fc_rho and math.isfinite(self._we_prev):
            T_fc_seen = T_e_act - b_e * we - J_ef * (we - self._we_prev) / Ts  # eq. (1) inverted
            rho = min(max(T_fc_seen / self._T_fc_lag, 0.5), 2.0)
            self.rho += self._a_rho * (rho - self.rho)
        self._we_prev = we
        T_fc_raw = min(T_fc_raw, (T_e_act - b_e * we + J_ef * a) / max(1.0, self.rho))
        T_fc = min(max(T_fc_raw, lim.T_fc_min), lim.T_fc_max)
        T_m_act = meas.T_m_actual if math.isfinite(meas.T_m_actual) else u_prev[2]
        r1rd = self._r1rd
        T_fc_need = (self._J_v * drc / r1rd + meas.T_w - self._sr2rd * T_m_act) / r1rd + self._mdl.b_g * rc0
        T_e_raw = J_ef * dre + b_e * re0 + T_fc_need + g.K_p_e * e_e + g.K_i_e * self._i_e
        T_e = min(max(T_e_raw, lim.T_e_min), lim.T_e_max)
        if (T_fc_raw < lim.T_fc_max or e_s < 0.0) and (T_fc_raw > lim.T_fc_min or e_s > 0.0):
            self._i_s += e_s * Ts
        # the engine's own limit counts as a saturation too: while it delivers less than asked (turbo
        # build-up), more integral would only be released as a torque spike once it catches up
        if (T_e_raw < lim.T_e_max and not engine_short or e_e < 0.0) and (T_e_raw > lim.T_e_min or e_e > 0.0):
            self._i_e += e_e * Ts
        return SlipOutput(T_e, T_fc, T_m, re0, rc0, on, solve_time_us=(time.perf_counter() - t0) * 1e6)


def _setpoint_tables(params: TcuParams, mode: str, n: int) -> tuple[SetpointTable, SetpointTable]:
    """The set points of a launch and of a launch that starts warned of fade (``[fade]``) in ``mode``, each a
    :class:`SetpointTable` of ``n`` samples ahead (the same table twice with ``[fade].shift`` 0 or a factor of 1)."""
    sp, Ts = params.setpoints, params.mpc.Ts
    warned = params.fade.setpoints(sp, mode)
    table = SetpointTable(sp, Ts, n)
    return table, (SetpointTable(warned, Ts, n) if warned != sp else table)


#: the laws :func:`make_law` builds, by name
LAWS: dict[str, Callable[[TcuParams, str], SlipLaw]] = {"mpc": MpcLaw, "pi": PiLaw}


def make_law(name: str, params: TcuParams, mode: str) -> SlipLaw:
    """The Slipping-phase law ``name`` (``'mpc'`` or ``'pi'``).

    :raises ConfigError: (ValueError) on an unknown name or mode.
    """
    if name not in LAWS:
        raise ConfigError(f"controller: expected one of {', '.join(LAWS)}, got {name!r}")
    if mode not in ("hev", "ice"):
        raise ConfigError(f"mode: expected 'hev' or 'ice', got {mode!r}")
    return LAWS[name](params, mode)
