"""Launch MPC: eq. (6) of [P19] with actuator lags, constraints (7)-(11), solved by OSQP (or by DAQP, a dense
active-set solver, with ``[mpc] solver = "daqp"`` and the optional extra ``daqp``).

Prediction model (continuous time, mode s = 1 HEV / s = 0 ICE), augmented state
z = [ω_e, ω_w, T_fc,a, T_m,a] (rad/s, rad/s, N·m, N·m), inputs u = [T_e, T_fc, T_m] (N·m),
disturbances w = [T_w, d_e, d_w] (N·m)::

    J_ef dω_e/dt = T_e − b_e ω_e − T_fc,a + d_e                                 (1)
    J_v  dω_w/dt = r₁r_d T_fc,a + s r₂r_d T_m,a − b_g (r₁r_d)² ω_w − T_w + d_w   (2)
    τ_c dT_fc,a/dt = T_fc − T_fc,a,    τ_m dT_m,a/dt = T_m − T_m,a              (actuator delays)
    y = [ω_e, ω_c] = [ω_e, r₁r_d ω_w]

* **Actuator delays** u_{k−τ(k)} of eq. (6) are modelled as the two first-order lags of [P19]
  (τ_c = 0.1 s clutch, τ_m = 0.05 s EM) augmenting the state, as parameters.md §1.8 says its check
  used; the engine torque acts without delay in the prediction. Its turbo build-up is not left to
  the disturbance estimate: the one-step prediction of the observer takes the torque the ECM
  reported (``EngineTorqueActual``), so d_e does not wind up while the engine delivers less than
  asked. The lag states are not measured: the MPC propagates them from the inputs it is told were
  applied (``u_prev``).
* **ZOH** discretisation at T_s: [A_d B_d E_d; 0 I] = expm([A B E; 0 0] T_s).
* **Offset-free tracking**: d_e, d_w are integrating input disturbances on the engine and wheel
  shafts. Each step the one-step prediction error e of the measured speeds updates
  d ← d + L e with L = g · diag(E_d[ω_e, d_e], E_d[ω_w, d_w])⁻¹, i.e. a fraction g (0.3 [A])
  of the speed error is explained by a torque step. d is held constant over the horizon.
* **Hill-holder** (eq. (3), T_brake): while |ω_w| ≤ ω_w,hold the brake reacts the road load, so the
  prediction uses T_w,eff = min(T_w, r₁r_d T_fc,a + s r₂r_d T_m,a), starts the wheel at max(ω_w, 0) (the
  held wheel does not roll back: a speed below 0 is the sensor's offset) and the wheel-side disturbance
  is frozen (the held wheel carries no information about it). If the bus already reports T_w with
  the brake reaction (eq. (3) with T_brake), this changes nothing.

Cost ([P19], "Optimization problem and tuning"), over p steps with m moves (u blocked after m)::

    J = Σ_{j=1..p} ||W_y (y_j − r_j)||² + Σ_{i=0..p−1} ||W_u (u_i − u_target)||²
        + Σ_{i=0..m−1} ||W_Δu (u_i − u_{i−1})||² + ρ₁ ε + ρ₂ ε²

W_y = diag(1, 1), W_Δu = diag(0.15, 0.10, 0.20), u_target = [0, 0, T_m,max]. W_u = diag(0, 0, w_m), squared and
summed over the p steps as MATLAB does for MV targets (w_m and why: ``tcu.toml``, docs/tcu.md). Below θ_on (or in
ICE mode) W_u = diag(0, 0, 0) and the EM upper bound is T_m,min = 0, so the EM stays off
([P19] Fig. 6); at/above θ_on in HEV mode W_u = diag(0, 0, w_m) and T_m ≤ T_m,max, or the step's bound inside the EM's
and the battery's limits when lower (``solve``'s ``T_m_max``, :mod:`tcu.control.em_limits`: the T_m rows of u,
nothing else). The switch turns off again only below θ_on − θ_hyst. Constraints (7)-(9) are hard bounds on the moves,
(10)-(11) are softened with one slack ε ≥ 0 (rad/s) shared by all predicted outputs, so the QP is
always feasible. The slack is penalised as MATLAB MPC's ECR slack, ρ₂ ε² with ρ₂ = 1e5 (the
optional exact-penalty term ρ₁ ε is 0 by default: it made the cold-started ADMM 5-10x slower), so
at the optimum ε is the largest predicted violation. The moves are clipped to (7)-(9) after the
solve (OSQP meets bounds only to its tolerance).

QP (OSQP form ½ xᵀPx + qᵀx, l ≤ Ax ≤ u), set up once. Decision vector layout::

    x = [ T_e(0) T_fc(0) T_m(0)  ...  T_e(m−1) T_fc(m−1) T_m(m−1)  ε ]      (3m + 1)

Constraint rows: 3m input bounds (7)-(9) | ε ≥ 0 | p rows ω_e,j + ε ≥ 80 | p rows ω_e,j − ε ≤ 500 |
p rows ω_c,j + ε ≥ 0. A is constant; each step only q, l, u change. P changes only at the W_u
switch: both P's are precomputed with the same (dense upper-triangle) pattern and swapped with
``update(Px=...)``.
"""
from __future__ import annotations

import math
import signal
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
import osqp
import scipy.sparse as sp
from scipy.linalg import expm

from dbc.config import ConfigError
from tcu.control.launch import EmSwitch
from tcu.interface import MpcStatus
from tcu.params import SOLVERS, TcuParams, check_horizons

__all__ = ["LaunchMpc", "MpcResult", "SOLVERS"]

_STATUS = {
    osqp.SolverStatus.OSQP_SOLVED: MpcStatus.Solved,
    osqp.SolverStatus.OSQP_SOLVED_INACCURATE: MpcStatus.SolvedInaccurate,
    osqp.SolverStatus.OSQP_MAX_ITER_REACHED: MpcStatus.MaxIterReached,
}
_INF = float(osqp.constant("OSQP_INFTY"))
#: a solve that OSQP's interrupt listener ended on a SIGINT (see :meth:`_OsqpQp.solve`)
_OSQP_SIGINT = osqp.SolverStatus.OSQP_SIGINT
#: the engine cap binds (second solve) when the first solution asks for more than this above it, N·m
_CAP_TOL_NM = 0.5


@dataclass(slots=True)
class MpcResult:
    """Outcome of one :meth:`LaunchMpc.solve`.

    Attributes:
        u: [T_e, T_fc, T_m] to apply now, N·m, inside (7)-(9).
        status: solver outcome (``Solved``/``SolvedInaccurate`` use the solution; ``MaxIterReached``
            and ``Failed`` hold the previous input, clipped).
        iterations: OSQP iterations.
        solve_time_us: OSQP solve time (``info.solve_time``), µs.
        slack: soft-constraint slack ε of (10)-(11), rad/s: the solver's ε when ``Solved`` (at the
            optimum the largest predicted violation), else the largest violation of ``y_pred``.
        y_pred: (p, 2) predicted [ω_e, ω_c] at k+1..k+p for the applied moves, rad/s.
        u_raw: first move as returned by the solver, before the final clip to the box, N·m.
        em_assist: the W_u switch was on (θ̂_cm ≥ θ_on, HEV).
        disturbance: (d_e, d_w) estimate used in the prediction, N·m.
        T_e_request: the engine torque to ask of the ECM, N·m: ``u[0]``, or, when the engine cap bound
            the move, the move of the solve without the cap (what the launch needs: the boost builds
            towards it while the plan counts on the torque the engine can deliver).
        engine_capped: the engine cap bound the move (a second solve with T_e ≤ cap).
    """

    u: np.ndarray
    status: MpcStatus
    iterations: int
    solve_time_us: float
    slack: float
    y_pred: np.ndarray
    u_raw: np.ndarray
    em_assist: bool
    disturbance: tuple[float, float]
    T_e_request: float = math.nan
    engine_capped: bool = False


class LaunchMpc:
    """The MPC of eq. (6) of [P19].

    :param params: TCU parameters.
    :param mode: ``'hev'`` (s = 1) or ``'ice'`` (s = 0: EM never used, T_m ≡ 0, its B column zero).
    :param p: prediction horizon (default from the parameters, [P19] 25).
    :param m: control horizon (default from the parameters, [P19] 1).
    :raises ConfigError: on an unknown mode, horizons violating eq. (12), a non-positive time constant.
    """

    def __init__(self, params: TcuParams, mode: str = "hev", p: int | None = None, m: int | None = None):
        if mode not in ("hev", "ice"):
            raise ConfigError(f"MPC mode: expected 'hev' or 'ice', got {mode!r}")
        mdl, mp = params.model, params.mpc
        self.p = int(mp.p if p is None else p)
        self.m = int(mp.m if m is None else m)
        self.Ts = mp.Ts
        if p is not None or m is not None:  # the file's own horizons were checked when it was loaded
            check_horizons(self.p, self.m, mdl.tau_c, mdl.tau_m, self.Ts)
        if mdl.tau_c <= 0.0 or mdl.tau_m <= 0.0:
            raise ConfigError("MPC: tau_c and tau_m must be > 0 (first-order actuator lags)")
        self.mode, self.s = mode, 1 if mode == "hev" else 0
        #: the W_u switch (θ_on with hysteresis)
        self.em = EmSwitch(params.launch.theta_on, params.launch.theta_hyst, self.s == 1)
        self._params = params
        self._omega_w_hold = mp.omega_w_hold
        self._r1rd = mdl.r_1 * mdl.r_d
        self._r2rd = mdl.r_2 * mdl.r_d * self.s
        self._build_model()
        self._build_qp()
        self.reset()

    # ------------------------------------------------------------------ model
    def _build_model(self) -> None:
        mdl, s = self._params.model, self.s
        J_ef, J_v = mdl.J_ef, mdl.J_v(s)
        Ac = np.array([
            [-mdl.b_e / J_ef, 0.0, -1.0 / J_ef, 0.0],
            [0.0, -mdl.b_g * self._r1rd**2 / J_v, self._r1rd / J_v, self._r2rd / J_v],
            [0.0, 0.0, -1.0 / mdl.tau_c, 0.0],
            [0.0, 0.0, 0.0, -1.0 / mdl.tau_m],
        ])
        Bc = np.array([[1.0 / J_ef, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 1.0 / mdl.tau_c, 0.0], [0.0, 0.0, 1.0 / mdl.tau_m]])
        Ec = np.array([[0.0, 1.0 / J_ef, 0.0], [-1.0 / J_v, 0.0, 1.0 / J_v], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
        M = np.zeros((10, 10))
        M[:4, :4], M[:4, 4:7], M[:4, 7:] = Ac, Bc, Ec
        Md = expm(M * self.Ts)
        self.Ad, self.Bd, self.Ed = Md[:4, :4].copy(), Md[:4, 4:7].copy(), Md[:4, 7:].copy()
        if not self.s:  # s = 0: the EM is decoupled, keep the column exactly zero
            self.Ad[:2, 3] = 0.0
        self.C = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, self._r1rd, 0.0, 0.0]])
        p, m = self.p, self.m
        Psi = np.zeros((2 * p, 4))
        Gam = np.zeros((2 * p, 3 * m))
        The = np.zeros((2 * p, 3))
        Apow = np.eye(4)
        # z_j = A^j z0 + sum_{i<j} A^{j-1-i} (B u_min(i,m-1) + E w)
        CAB = [self.C @ np.linalg.matrix_power(self.Ad, k) @ self.Bd for k in range(p)]
        CAE = [self.C @ np.linalg.matrix_power(self.Ad, k) @ self.Ed for k in range(p)]
        for j in range(1, p + 1):
            Apow = self.Ad @ Apow
            rows = slice(2 * (j - 1), 2 * j)
            Psi[rows] = self.C @ Apow
            for i in range(j):
                blk = min(i, m - 1)
                Gam[rows, 3 * blk:3 * blk + 3] += CAB[j - 1 - i]
                The[rows] += CAE[j - 1 - i]
        if not self.s:
            Gam[:, 2::3] = 0.0
        self.Psi, self.Gamma, self.Theta = Psi, Gam, The
        # disturbance observer gain: speed error -> torque, per shaft
        # (Python floats: the observer's update runs on them every step)
        self._L = tuple((self._params.mpc.dist_gain / np.array([self.Ed[0, 1], self.Ed[1, 2]])).tolist())
        lim, r1rd = self._params.limits, self._r1rd
        self._d_max = (lim.T_e_max - lim.T_e_min, r1rd * lim.T_fc_max + abs(self._r2rd) * lim.T_m_max)

    def predict(self, z0: np.ndarray, U: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Condensed prediction: (p, 2) outputs [ω_e, ω_c] at k+1..k+p.

        :param z0: augmented state [ω_e, ω_w, T_fc,a, T_m,a].
        :param U: (m, 3) moves [T_e, T_fc, T_m] (held after the m-th).
        :param w: [T_w, d_e, d_w].
        """
        Y = self.Psi @ np.asarray(z0, float) + self.Gamma @ np.asarray(U, float).ravel() + self.Theta @ np.asarray(w, float)
        return Y.reshape(self.p, 2)

    # ------------------------------------------------------------------ QP
    def qp_structure(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The constant matrices of the condensed QP, dense: ``(P_off, P_on, A)``, P without and with
        the W_u term (below / at or above θ_on), A the constraint rows of the module doc."""
        mp = self._params.mpc
        p, m = self.p, self.m
        nu = 3 * m
        ns = 1  # one slack for all soft output constraints (as MATLAB's ECR slack)
        n = nu + ns
        Q = np.tile([mp.W_y_e**2, mp.W_y_c**2], p)  # diagonal of blockdiag(W_y²)
        H = (self.Gamma.T * Q) @ self.Gamma
        D = np.eye(nu) - np.eye(nu, k=-3)  # u_i − u_{i−1} (u_{−1} = u_prev enters q)
        wdu2 = np.tile([mp.W_du_e**2, mp.W_du_fc**2, mp.W_du_m**2], m)
        H += D.T @ (wdu2[:, None] * D)
        P_off = np.zeros((n, n))
        P_off[:nu, :nu] = 2.0 * H
        P_off[nu:, nu:] = 2.0 * mp.slack_quad * np.eye(ns)
        P_on = P_off.copy()
        P_on[:nu, :nu] += 2.0 * np.diag(self._wu_on())
        Ge, Gc = self.Gamma[0::2], self.Gamma[1::2]
        S = np.concatenate([np.ones(p), -np.ones(p), np.ones(p)])[:, None]  # ε column of the soft rows
        A = np.vstack([
            np.hstack([np.eye(nu), np.zeros((nu, ns))]),
            np.hstack([np.zeros((ns, nu)), np.eye(ns)]),
            np.hstack([np.vstack([Ge, Ge, Gc]), S]),
        ])
        A[np.abs(A) < 1e-14] = 0.0
        return P_off, P_on, A

    def _wu_on(self) -> np.ndarray:
        """Diagonal of W_u² over the moves, summed over the p steps (u blocked after m)."""
        reps = np.ones(self.m)
        reps[-1] = self.p - self.m + 1
        wu_on = np.zeros(3 * self.m)
        wu_on[2::3] = reps * self._params.mpc.w_m**2 if self.s else 0.0
        return wu_on

    def _build_qp(self) -> None:
        mp, lim = self._params.mpc, self._params.limits
        p, m = self.p, self.m
        nu = 3 * m
        ns = 1
        n = nu + ns
        P_off, P_on, A = self.qp_structure()
        Q = np.tile([mp.W_y_e**2, mp.W_y_c**2], p)
        GtQ = self.Gamma.T * Q
        wdu2 = np.tile([mp.W_du_e**2, mp.W_du_fc**2, mp.W_du_m**2], m)
        wu_on = self._wu_on()
        # v = [z0 (4), w (3), u_prev (3), R (2p, interleaved r_e, r_c), 1]: q, l and u are each one product
        # K v (the trailing 1 carries their constant parts), the free response F = Psi z0 + Theta w another
        KR = 2.0 * GtQ
        Mq = np.hstack([KR @ self.Psi, KR @ self.Theta, np.zeros((nu, 3)), -KR])
        Mq[:3, 7:10] = -2.0 * np.diag(wdu2[:3])  # Δu of the first move against u_prev
        MF = np.hstack([self.Psi, self.Theta, np.zeros((2 * p, 3 + 2 * p))])
        nv = 10 + 2 * p + 1
        self._v = np.zeros(nv)
        self._v[-1] = 1.0
        self._v_prev = np.zeros(10)
        self._MF = np.ascontiguousarray(np.hstack([MF, np.zeros((2 * p, 1))]))
        self._nan_F = np.full(2 * p, np.nan)
        self._G1 = np.ascontiguousarray(np.hstack([self.Ad, self.Ed, self.Bd]))  # z_k = G1 @ [z, w, u]_{k-1}
        self._Gamma = np.ascontiguousarray(self.Gamma)
        u_t = np.array([0.0, 0.0, lim.T_m_max])
        q_on = -2.0 * wu_on * np.tile(u_t, m)
        self._u_lo = np.array([lim.T_e_min, lim.T_fc_min, lim.T_m_min])
        self._u_hi_on = np.array([lim.T_e_max, lim.T_fc_max, lim.T_m_max if self.s else lim.T_m_min])
        self._u_hi_off = np.array([lim.T_e_max, lim.T_fc_max, lim.T_m_min])
        nrow = A.shape[0]
        o = nu + ns
        elo, ehi, clo = slice(o, o + p), slice(o + p, o + 2 * p), slice(o + 2 * p, o + 3 * p)
        Fe, Fc = MF[0::2], MF[1::2]
        Kq = np.zeros((n, nv))
        Kq[:nu, :-1] = Mq
        Kq[nu:, -1] = mp.slack_lin
        Kq_on = Kq.copy()
        Kq_on[:nu, -1] = q_on
        Kl = np.zeros((nrow, nv))
        Kl[:nu, -1] = np.tile(self._u_lo, m)
        Kl[elo, :-1], Kl[elo, -1] = -Fe, lim.omega_e_min  # (10) ω_e,j + ε ≥ ω_e,min
        Kl[ehi, -1] = -_INF
        Kl[clo, :-1], Kl[clo, -1] = -Fc, lim.omega_c_min  # (11) ω_c,j + ε ≥ ω_c,min
        Ku = np.zeros((nrow, nv))
        Ku[nu:, -1] = _INF
        Ku[ehi, :-1], Ku[ehi, -1] = -Fe, lim.omega_e_max  # (10) ω_e,j − ε ≤ ω_e,max
        Ku_on = Ku.copy()
        Ku[:nu, -1], Ku_on[:nu, -1] = np.tile(self._u_hi_off, m), np.tile(self._u_hi_on, m)
        self._Kq = (np.ascontiguousarray(Kq), np.ascontiguousarray(Kq_on))  # by the W_u switch: off, on
        self._Kl = np.ascontiguousarray(Kl)
        self._Ku = (np.ascontiguousarray(Ku), np.ascontiguousarray(Ku_on))
        self._q, self._l, self._u = np.dot(Kq, self._v), np.dot(Kl, self._v), np.dot(Ku, self._v)
        self._lim = (lim.omega_e_min, lim.omega_e_max, lim.omega_c_min)
        self._n, self._nu = n, nu
        # the QP with the engine cap (``solve``'s engine_cap): T_e fixed at the cap, its columns moved into
        # q, l and u, a second solver instance over the other variables. Each instance keeps its own warm
        # start: the cap as a bound row of the one instance took 100-350 ADMM iterations (the bound's
        # multiplier rebuilt from the other solve's point), the reduced QP converges like the free one
        te = np.arange(0, nu, 3)
        keep = np.setdiff1d(np.arange(n), te)
        rows_k = np.flatnonzero(np.any(A[:, keep] != 0.0, axis=1))  # the T_e box rows drop out
        self._cap_idx = (te, keep, rows_k)
        # with T_e fixed at one value T in every move, its columns contribute T times their row sums (for
        # m = 1 the one column itself, exactly)
        self._cap_Pk1 = np.ascontiguousarray(P_off[np.ix_(keep, te)].sum(axis=1))  # W_u acts on T_m only
        self._cap_At1 = np.ascontiguousarray(A[np.ix_(rows_k, te)].sum(axis=1))
        # the reduced vectors, written in place every capped step (a slice where the indices are contiguous)
        self._cap_keep = _as_slice(keep)
        self._cap_rows = _as_slice(rows_k)
        self._cap_q, self._cap_pq = np.empty(keep.size), np.empty(keep.size)
        self._cap_l, self._cap_u, self._cap_shift = np.empty(rows_k.size), np.empty(rows_k.size), np.empty(rows_k.size)
        self._cap_x = np.empty(n)
        Pk_off, Pk_on, Ak = P_off[np.ix_(keep, keep)], P_on[np.ix_(keep, keep)], A[np.ix_(rows_k, keep)]
        backend = _BACKENDS.get(mp.solver)
        if backend is None:
            raise ConfigError(f"MPC: [mpc] solver: expected one of {', '.join(_BACKENDS)}, got {mp.solver!r}")
        try:
            self._qp_free = backend(P_off, P_on, A, self._q, self._l, self._u, mp)
            self._qp_cap = backend(Pk_off, Pk_on, Ak, self._q[keep], self._l[rows_k], self._u[rows_k], mp)
        except ImportError as exc:
            raise ConfigError(f"{self._params.path or 'the TCU parameters'}: [mpc].solver = {mp.solver!r} needs the "
                              f"{exc.name or mp.solver} package (pip install -e '.[{mp.solver}]'), not installed") from None
        self._P_is_on = False
        self._lo_tiled = np.tile(self._u_lo, m)
        self._x0 = np.zeros(n)
        self._y0 = np.zeros(nrow)
        self._y0[nu:nu + ns] = -mp.slack_lin

    # ------------------------------------------------------------------ runtime
    def reset(self, T_fc_act: float = 0.0, T_m_act: float = 0.0, warned: bool = False) -> None:
        """Start a new slipping phase: actuator-lag states, disturbance estimate, warm start; ``warned``: a launch
        that starts warned of fade, the W_u switch on from its first step (:meth:`EmSwitch.reset`)."""
        self._lag0 = (float(T_fc_act), float(T_m_act) if self.s else 0.0)
        self._lag = self._lag0
        self._d = (0.0, 0.0)
        self._have_prev = False
        self._T_e_applied: float | None = None  # engine torque over the last sample, as the ECM reported it
        self.em.reset(warned)
        self._reset_warm_start(np.zeros(3))

    def _reset_warm_start(self, u: np.ndarray) -> None:
        """Warm start from the given input with ε = 0 and the ε ≥ 0 multiplier at −ρ₁ (the value it
        has when no soft constraint is active); starting that dual from 0 costs ADMM hundreds of
        iterations."""
        self._x0[:self._nu] = np.tile(u, self.m)
        self._qp_free.warm_start(self._x0, self._y0)
        _, keep, rows_k = self._cap_idx
        self._qp_cap.warm_start(self._x0[keep], self._y0[rows_k])

    @property
    def actuator_state(self) -> tuple[float, float]:
        """Modelled actuator outputs (T_fc,a, T_m,a), N·m, at the last solve."""
        return self._lag

    @property
    def disturbance(self) -> tuple[float, float]:
        """Input-disturbance estimate (d_e, d_w): engine shaft and wheel shaft, N·m."""
        return self._d

    def solve(self, x_meas, u_prev, T_w: float, r_e, r_c, theta_cm_hat: float,
              T_e_actual: float = math.nan, em_available: bool = True,
              engine_cap: Callable[[float], float] | None = None, T_m_max: float = math.inf) -> MpcResult:
        """One MPC step. Never raises on numerical trouble (falls back instead).

        :param x_meas: measured state [ω_e, ω_w], rad/s.
        :param u_prev: input commanded at the previous step [T_e, T_fc, T_m], N·m.
        :param T_e_actual: the engine torque the ECM reports now (``EngineTorqueActual``), N·m: what
            the engine delivers over the coming sample (less than asked during its turbo build-up).
            When finite, the next step's one-step prediction of the disturbance observer uses it as
            the engine torque that was applied, so d_e explains model errors only and does not wind
            up during the build-up (to be released as a torque spike when the boost arrives); the
            prediction over the horizon still takes the engine as following its reference (eq. (6)).
            NaN: the command is taken as applied.
        :param T_w: measured road load at the wheels (eq. (3)), N·m, held over the horizon.
        :param r_e: ω_e set points at k+1..k+p (length p), rad/s.
        :param r_c: ω_c set points at k+1..k+p (length p), rad/s.
        :param theta_cm_hat: thermal observer estimate, °C (selects W_u and the EM bound).
        :param em_available: False when the EM is off (an inverter fault, :mod:`tcu.control.plausibility`):
            the weight switch stays off, so T_m ≤ T_m,min = 0 as in ICE mode.
        :param engine_cap: the most the engine can deliver over the sample the move acts on, as a function
            of the torque requested (:meth:`tcu.control.engine_torque.EngineTorqueModel.available`), N·m.
            When the solution asks for more, the QP is solved again with T_e fixed at the cap (a reduced QP
            on a solver instance of its own), so the clutch and EM moves are planned with the engine torque
            there will be;
            the first solution's T_e is kept as the request (``MpcResult.T_e_request``). Without it the
            engine is taken to deliver what is asked, up to (7).
        :param T_m_max: this step's upper bound of the EM moves, N·m: constraint (9) inside the EM's and the
            battery's limits (:mod:`tcu.control.em_limits`), below T_m,max; it replaces T_m,max in the moves'
            bounds of this solve (the QP's structure and its P are the same).
        """
        t0 = time.perf_counter()
        we, ww, T_w = float(x_meas[0]), float(x_meas[1]), float(T_w)
        up0, up1, up2 = float(u_prev[0]), float(u_prev[1]), float(u_prev[2])
        if not (math.isfinite(up0) and math.isfinite(up1) and math.isfinite(up2)):
            up0 = up1 = up2 = 0.0
        held = abs(ww) <= self._omega_w_hold
        T_e_act = float(T_e_actual)
        measured = math.isfinite(T_e_act)
        # --- actuator lags and disturbance observer from the one-step prediction error
        d_e, d_w = self._d
        lag_c, lag_m = self._lag
        if self._have_prev:
            vp = self._v_prev
            vp[7], vp[8], vp[9] = (self._T_e_applied if self._T_e_applied is not None else up0), up1, up2
            z0, z1, lag_c, lag_m = np.dot(self._G1, vp).tolist()
            e_e, e_w = we - z0, (0.0 if held else ww - z1)
            if math.isfinite(e_e) and math.isfinite(e_w):
                L, dm = self._L, self._d_max
                d_e = min(max(d_e + L[0] * e_e, -dm[0]), dm[0])
                d_w = min(max(d_w + L[1] * e_w, -dm[1]), dm[1])
        if held:  # hill-holder: the brake reacts what the drive does not carry
            T_w = min(T_w, self._r1rd * lag_c + self._r2rd * lag_m)
            # and the held wheel does not roll back: a speed below 0 is the sensor's offset. From it, (11)'s
            # ω_c,1 ≥ 0 (which the first move barely reaches through τ_c) was met by the slack alone, its
            # multiplier ~1e4: 250-400 ADMM iterations a step at the launch's start (the iteration cap in 10
            # envelope cars)
            ww = max(ww, 0.0)
        v = self._v
        v[0], v[1], v[2], v[3], v[4], v[5], v[6] = we, ww, lag_c, lag_m, T_w, d_e, d_w
        v[7], v[8], v[9] = up0, up1, up2
        p2 = 10 + 2 * self.p
        v[10:p2:2], v[11:p2:2] = r_e, r_c
        # --- weight switch (P changes only here)
        on = self.em.update(theta_cm_hat, em_available)
        if on != self._P_is_on:
            self._qp_free.set_P(on)
            self._qp_cap.set_P(on)
            self._P_is_on = on
            # the previous iterate (EM bound active at 0 with a large multiplier) is a poor start for
            # the switched problem: 250-400 iterations; a fresh start from u_prev takes ~50
            self._reset_warm_start(np.array((up0, up1, up2)))
        # --- q, l, u (the vectors the solver was set up with, rewritten in place)
        nu = self._nu
        finite = math.isfinite(_add(v))
        q, l, u = self._q, self._l, self._u
        hi = self._u_hi_on if on else self._u_hi_off
        if finite:
            np.dot(self._Kq[on], v, out=q)
            np.dot(self._Kl, v, out=l)
            np.dot(self._Ku[on], v, out=u)
            F = np.dot(self._MF, v)
            if on and T_m_max < u[2]:  # (9) within this step's EM and battery limits (never below T_m,min)
                u[2:nu:3] = max(T_m_max, self._u_lo[2])
        else:
            F = self._nan_F
        we_min, we_max, wc_min = self._lim
        if finite:  # commit the observer state only for a finite step
            self._d, self._lag, self._have_prev = (d_e, d_w), (lag_c, lag_m), True
            self._v_prev[:] = v[:10]
            self._T_e_applied = T_e_act if measured else None
        status, iters, solve_us, x = MpcStatus.Failed, 0, 0.0, None
        T_req, capped = math.nan, False
        if finite:
            status, iters, solve_us, x = self._qp_free.solve(q, l, u)
            if engine_cap is not None and status <= MpcStatus.SolvedInaccurate:
                T_req = min(max(float(x[0]), self._u_lo[0]), float(u[0]))
                cap = float(engine_cap(T_req))
                if math.isfinite(cap) and T_req > cap + _CAP_TOL_NM:
                    u[0:nu:3] = max(cap, self._u_lo[0])  # rewritten from the tiled bounds every step
                    s2, it2, us2, x = self._qp_capped(float(u[0]), q, l, u)
                    status, iters, solve_us, capped = s2, iters + it2, solve_us + us2, True
        if x is not None and (status is MpcStatus.Solved or status is MpcStatus.SolvedInaccurate):
            u_raw = x[:3]
            U = np.minimum(np.maximum(x[:nu], self._lo_tiled), u[:nu])
            slack = max(float(x[nu]), 0.0) if status is MpcStatus.Solved else -1.0
        else:  # fallback: hold the previous input, clipped; fresh warm start next time
            if on and T_m_max < hi[2]:
                hi = np.array((hi[0], hi[1], max(T_m_max, self._u_lo[2])))
            U = np.tile(np.minimum(np.maximum((up0, up1, up2), self._u_lo), hi), self.m)
            u_raw = U[:3]
            slack = -1.0
            self._reset_warm_start(U[:3])
        Y = F + np.dot(self._Gamma, U)
        Y = Y.reshape(self.p, 2)
        if slack < 0.0:  # inaccurate or fallback: report the largest violation of the prediction
            slack = max(0.0, float(np.max(we_min - Y[:, 0])), float(np.max(Y[:, 0] - we_max)),
                        float(np.max(wc_min - Y[:, 1])))
            if not math.isfinite(slack):
                slack = 0.0
        if solve_us == 0.0:
            solve_us = (time.perf_counter() - t0) * 1e6
        u0 = U[:3]
        return MpcResult(u0, status, iters, solve_us, slack, Y, u_raw, on, (d_e, d_w),
                         T_req if capped else float(u0[0]), capped)

    def _qp_capped(self, T_e: float, q: np.ndarray, l: np.ndarray, u: np.ndarray
                   ) -> tuple[MpcStatus, int, float, np.ndarray]:
        """The QP with every T_e move fixed at ``T_e`` (N·m), solved over the other variables: the
        full-length x of the free QP's solve."""
        te, keep, _ = self._cap_idx
        status, iters, us, xk = self._qp_cap.solve(*self._capped_vectors(T_e, q, l, u))
        x = self._cap_x.copy()
        x[keep], x[te] = xk, T_e
        return status, iters, us, x

    def _capped_vectors(self, T_e: float, q: np.ndarray, l: np.ndarray, u: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(q, l, u)`` of the reduced QP with every T_e move fixed at ``T_e``: its columns moved over
        (buffers of this instance, rewritten at each call)."""
        qk, lk, uk, shift, pq = self._cap_q, self._cap_l, self._cap_u, self._cap_shift, self._cap_pq
        keep, rows = self._cap_keep, self._cap_rows
        np.multiply(self._cap_At1, T_e, out=shift)
        np.multiply(self._cap_Pk1, T_e, out=pq)
        np.add(q[keep], pq, out=qk)
        np.subtract(l[rows], shift, out=lk)
        np.subtract(u[rows], shift, out=uk)
        return qk, lk, uk


_add = np.add.reduce  # the sum of an array without ndarray.sum's Python wrapper (a NaN or inf test)


def _as_slice(idx: np.ndarray) -> slice | np.ndarray:
    """``idx`` (increasing indices) as the slice it is when contiguous (a view, no copy), else itself."""
    if idx.size and np.array_equal(idx, np.arange(idx[0], idx[0] + idx.size)):
        return slice(int(idx[0]), int(idx[0]) + idx.size)
    return idx


def _upper_csc(P: np.ndarray) -> tuple[sp.csc_matrix, np.ndarray]:
    """The dense upper triangle of the symmetric ``P`` as a CSC matrix (every entry stored, zeros too, so
    another P of the same size can replace its values), and its values in that order."""
    n = P.shape[0]
    iu = np.triu_indices(n)
    order = np.lexsort((iu[0], iu[1]))  # column-major upper triangle
    rows, cols = iu[0][order], iu[1][order]
    x = np.ascontiguousarray(P[rows, cols])
    indptr = np.concatenate(([0], np.cumsum(np.bincount(cols, minlength=n))))
    return sp.csc_matrix((x.copy(), rows, indptr), shape=(n, n)), x


class _OsqpQp:
    """One condensed QP (``min ½ xᵀPx + qᵀx, l ≤ Ax ≤ u``) on an OSQP instance: P switches between two
    values with the same pattern (the W_u switch), q, l and u change every solve.

    osqp's wrapper ``update()``/``solve()`` add ~15 µs of Python per step (argument clamping, derivative
    cache, a SimpleNamespace of info), so its extension object (private ``_solver``) is called directly
    when it has the expected methods, else the public API. Verified on osqp 1.1.3: pyproject.toml pins
    osqp to 1.1.x for this reason.
    """

    def __init__(self, P_off: np.ndarray, P_on: np.ndarray, A: np.ndarray, q: np.ndarray, l: np.ndarray,
                 u: np.ndarray, mp) -> None:
        P, self._Px_off = _upper_csc(P_off)
        self._Px_on = _upper_csc(P_on)[1]
        self.prob = osqp.OSQP()
        self.prob.setup(P, q.copy(), sp.csc_matrix(A), l.copy(), u.copy(), eps_abs=mp.eps_abs, eps_rel=mp.eps_rel,
                        max_iter=mp.max_iter, check_termination=mp.check_termination, scaling=mp.scaling,
                        rho=mp.rho, adaptive_rho_interval=mp.adaptive_rho_interval, polishing=bool(mp.polish),
                        warm_starting=True, verbose=False)
        slv = getattr(self.prob, "_solver", None)
        #: the osqp extension object, called directly (the fast path), or None for the public API
        self.fast = slv if all(hasattr(slv, a) for a in ("update_data_vec", "solve", "info", "solution")) else None

    def set_P(self, on: bool) -> None:
        """P with (``on``) or without the W_u term."""
        self.prob.update(Px=self._Px_on if on else self._Px_off)

    def warm_start(self, x: np.ndarray, y: np.ndarray) -> None:
        self.prob.warm_start(x=x, y=y)

    def solve(self, q: np.ndarray, l: np.ndarray, u: np.ndarray) -> tuple[MpcStatus, int, float, np.ndarray]:
        """One solve with these vectors: ``(status, iterations, solve time µs, x)`` (x a copy).

        OSQP's wheels are built with its interrupt listener: during ``solve()`` its own C handler replaces the
        process's SIGINT handler, and a SIGINT arriving then only ends the solve (status ``OSQP_SIGINT``), never
        reaching Python's. Measured: a ``hil-launch`` sent SIGINT mid-run finished and exited 0 in about 1 run in
        5, the solves being about a fifth of its tick. So the signal is raised again here, with Python's handler
        back in place (whatever it does: raise, or set a flag and let the step finish), and the QP solved again.
        """
        slv = self.fast
        if slv is not None:
            slv.update_data_vec(q, l, u)
        else:
            self.prob.update(q=q, l=l, u=u)
        while True:
            if slv is not None:
                slv.solve()
                info, x = slv.info, slv.solution.x
            else:
                res = self.prob.solve(raise_error=False)
                info, x = res.info, res.x
            if info.status_val != _OSQP_SIGINT:
                break
            signal.raise_signal(signal.SIGINT)  # Python's handler runs now; if it returns, solve again
        status = _STATUS.get(info.status_val, MpcStatus.Failed)
        x = np.array(x, dtype=float)
        if status <= MpcStatus.SolvedInaccurate and not math.isfinite(_add(x)):
            status = MpcStatus.Failed
        return status, int(info.iter), info.solve_time * 1e6, x


class _DaqpQp:
    """The same QP on a DAQP workspace (``[mpc] solver = "daqp"``): a dense dual active-set solver
    (``pip install -e '.[daqp]'``), exact up to its feasibility tolerance (1e-6). The first rows of A,
    the identity (the move bounds and ε ≥ 0), are its simple bounds; the working set of each solve is
    the next one's start; :meth:`warm_start` empties it."""

    def __init__(self, P_off: np.ndarray, P_on: np.ndarray, A: np.ndarray, q: np.ndarray, l: np.ndarray,
                 u: np.ndarray, mp) -> None:
        import daqp  # the optional extra: LaunchMpc turns an ImportError into a ConfigError

        n = P_off.shape[0]
        if not np.array_equal(A[:n], np.eye(n)):  # the layout of qp_structure: a change there must show here
            raise ValueError("the QP's first rows are not the identity (its simple bounds)")
        self._H = (np.ascontiguousarray(P_off), np.ascontiguousarray(P_on))
        self._cold = np.zeros(A.shape[0], dtype=np.intc)
        self.model = daqp.Model()
        flag = self.model.setup(self._H[0], q.copy(), np.ascontiguousarray(A[n:]), u.copy(), l.copy(), self._cold)[0]
        if flag < 0:
            raise ValueError(f"DAQP set-up failed (exit flag {flag})")
        self.model.settings = {"iter_limit": int(mp.max_iter)}

    def set_P(self, on: bool) -> None:
        self.model.update(H=self._H[on])

    def warm_start(self, x: np.ndarray, y: np.ndarray) -> None:
        """A cold start next time (an empty working set): DAQP needs no iterate, only its active set."""
        self.model.update(sense=self._cold)

    def solve(self, q: np.ndarray, l: np.ndarray, u: np.ndarray) -> tuple[MpcStatus, int, float, np.ndarray]:
        self.model.update(f=q, bupper=u, blower=l)
        x, _fval, flag, info = self.model.solve()
        status = (MpcStatus.Solved if flag >= 1 else MpcStatus.MaxIterReached if flag == _DAQP_ITERLIMIT
                  else MpcStatus.Failed)
        x = np.array(x, dtype=float)
        if status is MpcStatus.Solved and not math.isfinite(_add(x)):
            status = MpcStatus.Failed
        return status, int(info["iterations"]), info["solve_time"] * 1e6, x


#: DAQP's exit flag for its iteration limit (daqp's EXIT_ITERLIMIT)
_DAQP_ITERLIMIT = -4
#: ``[mpc] solver`` -> the class that solves the condensed QP
_BACKENDS: dict[str, type[_OsqpQp] | type[_DaqpQp]] = {"osqp": _OsqpQp, "daqp": _DaqpQp}
assert tuple(_BACKENDS) == SOLVERS, "tcu.params.SOLVERS: the values [mpc] solver may take, one backend each"
