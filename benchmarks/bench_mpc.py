"""bench_mpc: the TCU's 10 ms step against peer MPC implementations on the same problem.

1. Records one closed-loop ``paper-2`` HEV launch (``hil-launch``'s lockstep, virtual bus) and keeps
   every measurement the TCU saw.
2. **ours**: replays it into a fresh :class:`TcuController` per cycle (the steps before the launch
   untimed, then every Slipping-phase step timed), cycling until ``--warmup`` + ``--steps`` MPC steps
   have run; the replay is open loop but exact (the controller is deterministic: the JSON reports
   the largest difference from the recorded commands). Timed: the whole ``TcuController.step``
   (observer, set points, MPC vector update and OSQP solve, inversions, NaN guard), OSQP iterations,
   OSQP's own ``info.solve_time``.
3. **QP alone**: the same OSQP problem (same setup data, settings, vector updates and warm-start
   resets as ours, from :func:`qp_snapshot`) solved by a second OSQP instance, timing only
   the ``solve()`` call; its iteration count must equal ours at every step.
4. **peers**, on the QP of each timed step (:func:`qp_snapshot`: same model, horizon p, one
   move m = 1, constraints, cost, state, disturbances, previous input and set points):

   * ``daqp``, ``quadprog``: dense active-set solvers on our condensed QP (P, q, A, l, u), cold start,
     timing only the solver call.
   * ``cvxpy-osqp``, ``cvxpy-clarabel``: the MPC as a cvxpy user writes it from the model (state
     trajectory as variables, dynamics as equality constraints, DPP parameters for the state,
     disturbances, previous input, set points and the W_u switch), timing ``problem.solve()``.
   * ``do-mpc``: its MPC (CasADi, IPOPT/MUMPS) on a discrete ``LinearModel`` of the same lagged
     model, n_horizon = p, timing ``make_step()``. do-mpc has no move blocking and its soft
     constraints have one linearly penalised slack per constraint, so both are written explicitly:
     the shared slack ε is a fourth input, four hold states carry the previous stage's input, and
     ``tvp`` flag b_k (0 at k = 0, 1 after) enforces b_k·(u_k − h_k) = 0 as two ``set_nl_cons``
     inequalities: one move, held over the horizon, and one ε for all stages. Stage k's cost and
     output constraints are written on y_{k+1} = C(A z_k + B u_k + E w), so the stage sum covers
     y_1..y_p exactly as ours (do-mpc's lterm would otherwise see y_0..y_{p−1}).

   For each: median, p99 and max of the timed call (µs), the ratio to ours, and the largest
   |u0_peer − u0_ours| over the steps (the applied first move [T_e, T_fc, T_m], N·m, after the
   clip to (7)-(9)), checked against ``U0_TOL_NM``.
5. **split** (``tcu_step_split_us``): the same replay once more with the TCU's parts wrapped in timers
   (class attributes, restored afterwards) that account *exclusive* time, so the parts add up to the
   step: ``observer`` (the thermal observer, eq. (5)), ``plausibility`` (the checks of
   :mod:`tcu.control.plausibility`), ``adaptation`` (the clutch characteristic, the engine's offset
   and build-up fits), ``em_limits`` (the bound (9') and its flag), ``final_approach``, ``law`` (the
   MPC law's own part: set points, the engine-torque model), ``mpc`` (``LaunchMpc.solve`` without the
   solver: the disturbance observer, q/l/u, the cap's reduced vectors, the clip, the prediction),
   ``solver`` (the QP backend's ``solve``, both solves of a capped step, with its wrapper) and
   ``controller`` (the rest of ``TcuController.step``: state machine, inversions, NaN guard, the
   command). Mean µs per timed Slipping step; ``overhead_us`` is the instrumented mean step minus
   the uninstrumented one (about 0.5 µs a wrapped call). What each capability costs, and what is left
   when one is taken away.

Run: ``python benchmarks/bench_mpc.py [--steps N] [--warmup N] [--peers LIST] [--table]``; prints one
JSON object on stdout (the table, with ``--table``, on stderr).
"""
from __future__ import annotations

import argparse
import dataclasses
import gc
import os
import random
import sys
import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from _common import RecordedLaunch, emit, format_table, machine, record_launch, summary, version
from tcu.control import TcuController
from tcu.control.mpc import SOLVERS, LaunchMpc
from tcu.interface import LaunchPhase, MpcStatus
from dbc.config import ConfigError
from tcu.params import TcuParams, load_tcu_params

#: Agreement of the first move with ours, N·m. Our OSQP stops at eps_abs = eps_rel = 1e-4 on the
#: residuals, i.e. at a dual residual up to ~1e-4 × ||q|| (||q|| ~ 1e3-1e4 here); against the exact
#: active-set solutions (daqp, quadprog) the applied first move of our solver differs by at most
#: ~0.012 N·m on this launch (~0.03 with OSQP's Ruiz scaling on). 0.5 N·m (0.125 % of the 400 N·m
#: clutch range, 25-50 CAN LSBs of the torque signals) leaves a margin of more than 10x and still
#: catches a wrong model, bound or weight (those move u0 by tens of N·m).
U0_TOL_NM = 0.5
PEERS = ("do-mpc", "cvxpy-osqp", "cvxpy-clarabel", "daqp", "quadprog")
_INF = 1e30  # OSQP_INFTY: an open side in l, u


@dataclass(frozen=True, slots=True)
class QpSnapshot:
    """The condensed QP of one :meth:`LaunchMpc.solve` and the data it was built from (copies).

    The QP is ``min ½ xᵀPx + qᵀx`` subject to ``l ≤ A x ≤ u`` with the decision vector
    ``x = [T_e(0) T_fc(0) T_m(0) ... T_m(m−1) ε]``.

    Attributes:
        P: (n, n) dense, symmetric (OSQP holds its upper triangle).
        q: (n,) linear cost.
        A: (n_rows, n) dense constraint matrix (constant).
        l, u: (n_rows,) bounds, ±``OSQP_INFTY`` (1e30) where a side is open.
        z0: augmented initial state [ω_e, ω_w, T_fc,a, T_m,a] of the prediction.
        w: disturbances [T_w (after the hill-holder limit), d_e, d_w], held over the horizon, N·m.
        u_prev: input the Δu term is measured against [T_e, T_fc, T_m], N·m.
        r_e, r_c: (p,) set points at k+1..k+p, rad/s.
        em_assist: the W_u switch was on (W_u = diag(0, 0, w_m), T_m ≤ T_m,max).
        u_lo, u_hi: bounds (7)-(9) of one move in this step, N·m; ``u_hi[0]`` (and the T_e rows of ``u``)
            is the engine cap where it bound (``LaunchMpc.solve``'s engine_cap: the TCU solved the QP
            without it, then with T_e fixed at it; the QP here, with T_e ≤ cap, has the same solution).
        capped: the engine cap bound in this step.
    """

    P: np.ndarray
    q: np.ndarray
    A: np.ndarray
    l: np.ndarray
    u: np.ndarray
    z0: np.ndarray
    w: np.ndarray
    u_prev: np.ndarray
    r_e: np.ndarray
    r_c: np.ndarray
    em_assist: bool
    u_lo: np.ndarray
    u_hi: np.ndarray
    capped: bool = False


_STRUCTURE: dict[int, tuple] = {}  # id(LaunchMpc) -> (mpc, qp_structure()), computed once per instance


def qp_snapshot(mpc: LaunchMpc) -> QpSnapshot:
    """The QP of ``mpc``'s last solve (after its vector update), or its set-up placeholders before the
    first. White box: it reads the vectors LaunchMpc hands OSQP (a benchmark mirror, not product API)."""
    hit = _STRUCTURE.get(id(mpc))
    if hit is None or hit[0] is not mpc:
        hit = _STRUCTURE[id(mpc)] = (mpc, mpc.qp_structure())
    P_off, P_on, A = hit[1]
    on, v, p = mpc._P_is_on, mpc._v, mpc.p
    u_hi = (mpc._u_hi_on if on else mpc._u_hi_off).copy()
    capped = bool(mpc._u[0] < u_hi[0])
    u_hi[0] = mpc._u[0]
    return QpSnapshot(
        P=(P_on if on else P_off).copy(), q=mpc._q.copy(), A=A.copy(), l=mpc._l.copy(), u=mpc._u.copy(),
        z0=v[0:4].copy(), w=v[4:7].copy(), u_prev=v[7:10].copy(), r_e=v[10:10 + 2 * p:2].copy(),
        r_c=v[11:10 + 2 * p:2].copy(), em_assist=bool(on), u_lo=mpc._u_lo.copy(), u_hi=u_hi, capped=capped)


# --------------------------------------------------------------------------- ours
@dataclass
class OursRun:
    step_us: list[float] = field(default_factory=list)
    capped: list[bool] = field(default_factory=list)  # the engine cap bound (a second solve), timed steps
    step_cpu_us: list[float] = field(default_factory=list)  # thread CPU time: blind to preemption
    osqp_solve_us: list[float] = field(default_factory=list)
    iterations: list[int] = field(default_factory=list)
    status: list[int] = field(default_factory=list)
    snaps: list[QpSnapshot] = field(default_factory=list)  # warm-up steps included
    u0: list[np.ndarray] = field(default_factory=list)  # applied first move, warm-up included
    first_of_cycle: list[bool] = field(default_factory=list)
    cycles: int = 0
    replay_max_diff: float = 0.0


def run_ours(rec: RecordedLaunch, params: TcuParams, total: int, warmup: int, probe: "_SplitProbe | None" = None
             ) -> OursRun:
    """Replay the launch, cycling, until ``total`` Slipping steps ran; time the last ``total − warmup``.

    :param probe: told of each Slipping step around its ``ctl.step`` (:meth:`_SplitProbe.start` whether it is timed,
        :meth:`_SplitProbe.stop` whether it counted: a step that left Slipping does not); :func:`run_split`'s."""
    slip = rec.slipping
    if not slip:
        raise SystemExit("bench_mpc: the recorded launch has no Slipping step")
    first, last = slip[0], slip[-1]
    out = OursRun()
    clock, cpu = time.perf_counter_ns, time.thread_time_ns
    gc.collect()
    k = 0
    while k < total:
        ctl = TcuController(params, rec.mode, rec.theta_0_C)
        out.cycles += 1
        for meas, cmd in rec.steps[:first]:
            c = ctl.step(meas)
            if out.cycles == 1:
                out.replay_max_diff = max(out.replay_max_diff, _cmd_diff(c, cmd))
        for i in range(first, last + 1):
            meas, cmd = rec.steps[i]
            if probe is not None:
                probe.start(k >= warmup)
            c0 = cpu()
            t0 = clock()
            c = ctl.step(meas)
            t1 = clock()
            c1 = cpu()
            if probe is not None:
                probe.stop(c.phase is LaunchPhase.Slipping)
            if out.cycles == 1:
                out.replay_max_diff = max(out.replay_max_diff, _cmd_diff(c, cmd))
            if c.phase is not LaunchPhase.Slipping:
                break
            if k >= warmup:
                out.step_us.append((t1 - t0) / 1e3)
                out.capped.append(bool(ctl.law.last.engine_capped))
                out.step_cpu_us.append((c1 - c0) / 1e3)
                out.osqp_solve_us.append(c.mpc_solve_time_us)
                out.iterations.append(c.mpc_iterations)
            out.status.append(int(c.mpc_status))
            out.snaps.append(qp_snapshot(ctl.law.mpc))
            out.u0.append(ctl.law.last.u.copy())
            out.first_of_cycle.append(i == first)
            k += 1
            if k >= total:
                break
    return out


#: the parts of the TCU step the split times: (name, class, method); exclusive time, so they add up to the step
def _split_parts() -> tuple[tuple[str, type, str], ...]:
    from tcu.control.em_limits import EmLimits
    from tcu.control.final_approach import FinalApproach
    from tcu.control.laws import MpcLaw
    from tcu.control.mpc import _BACKENDS
    from tcu.control.plausibility import Plausibility
    return (("controller", TcuController, "step"), ("observer", TcuController, "_advance_observer"),
            ("plausibility", Plausibility, "update"), ("adaptation", TcuController, "_learn"),
            ("em_limits", EmLimits, "bound"), ("em_limits", EmLimits, "limited"),
            ("final_approach", FinalApproach, "update"), ("law", MpcLaw, "step"), ("mpc", LaunchMpc, "solve"),
            *(("solver", cls, "solve") for cls in _BACKENDS.values()))


class _SplitProbe:
    """The exclusive time of each part of :func:`_split_parts` in the steps :func:`run_ours` times: its parts' methods
    wrapped (class attributes, :meth:`restore` puts them back), their time kept only for a timed step that counted."""

    def __init__(self) -> None:
        self.parts = _split_parts()
        self.acc: dict[str, int] = dict.fromkeys((key for key, _, _ in self.parts), 0)
        self._step: dict[str, int] = {}  # this step's, until it counts
        self._stack = [0]
        self._on = False
        self._saved = []
        for key, cls, name in self.parts:
            f = cls.__dict__[name]
            self._saved.append((cls, name, f))
            setattr(cls, name, self._timed(f, key))

    def _timed(self, f, key: str):
        def timed(*a, **k):
            if not self._on:
                return f(*a, **k)
            self._stack.append(0)
            t0 = time.perf_counter_ns()
            try:
                return f(*a, **k)
            finally:
                dt = time.perf_counter_ns() - t0
                self._step[key] = self._step.get(key, 0) + dt - self._stack.pop()
                self._stack[-1] += dt
        return timed

    def start(self, timed: bool) -> None:
        self._on, self._step = timed, {}

    def stop(self, counted: bool) -> None:
        if self._on and counted:
            for key, t in self._step.items():
                self.acc[key] += t
        self._on = False

    def restore(self) -> None:
        for cls, name, f in self._saved:
            setattr(cls, name, f)


def run_split(rec: RecordedLaunch, params: TcuParams, total: int, warmup: int, plain_mean_us: float) -> dict:
    """:func:`run_ours` once more with the parts of :func:`_split_parts` timed (exclusive time), over its timed
    Slipping steps: mean µs per step by part, their sum, and the timers' overhead (``plain_mean_us``: the mean step of
    the uninstrumented replay)."""
    probe = _SplitProbe()
    try:
        step_us = run_ours(rec, params, total, warmup, probe).step_us
    finally:
        probe.restore()
    n = len(step_us)
    parts = {key: round(t / n / 1e3, 2) for key, t in probe.acc.items()}
    mean = sum(step_us) / n
    return {"parts_mean_us": parts, "sum_us": round(sum(parts.values()), 2), "instrumented_step_mean_us": round(mean, 2),
            "overhead_us": round(mean - plain_mean_us, 2), "steps": n,
            "note": "exclusive time of each part, mean per timed Slipping step; the parts add up to the instrumented "
                    "step (sum_us); overhead_us: instrumented minus uninstrumented mean step"}


def _cmd_diff(a, b) -> float:
    return max(abs(a.T_e_ref - b.T_e_ref), abs(a.T_fc_ref - b.T_fc_ref), abs(a.T_m_ref - b.T_m_ref),
               abs(a.x_to_ref_mm - b.x_to_ref_mm), abs(a.accel_pedal_pct - b.accel_pedal_pct))


def run_qp_alone(ours: OursRun, params: TcuParams, mode: str, warmup: int) -> dict:
    """Our QP on second OSQP instances that mirror ours: a fresh :class:`LaunchMpc` per replay cycle
    (its set-up, its two instances: the free QP and the reduced one with T_e fixed at the engine cap),
    per step the same vectors (and P at the W_u switch) and the same warm-start resets (slipping start,
    switch, fallback). Times the ``solve()`` calls alone: one, or two where the engine cap bound."""
    T_e_max = params.limits.T_e_max
    probe = LaunchMpc(params, mode)._qp_free
    fast = probe.fast is not None  # does the TCU call the osqp extension directly (its fast path)?
    wall, info_us, iters, match, n_capped = [], [], [], True, 0
    mirror = None
    p_on = False
    clock = time.perf_counter_ns

    def solve(qp, q, l, u) -> tuple[float, float, int]:
        if fast:  # the call the TCU makes (LaunchMpc's fast path), timed alone
            res = qp.fast
            res.update_data_vec(q, l, u)
            t0 = clock()
            res.solve()
            t1 = clock()
        else:
            qp.prob.update(q=q, l=l, u=u)
            t0 = clock()
            res = qp.prob.solve(raise_error=False)
            t1 = clock()
        return (t1 - t0) / 1e3, res.info.solve_time * 1e6, int(res.info.iter)

    gc.collect()
    for j, s in enumerate(ours.snaps):
        if ours.first_of_cycle[j]:  # a new TcuController: fresh setup, reset() warm start
            mirror = LaunchMpc(params, mode)
            p_on = False
        if s.em_assist != p_on:
            mirror._qp_free.set_P(s.em_assist)
            mirror._qp_cap.set_P(s.em_assist)
            p_on = s.em_assist
            mirror._reset_warm_start(s.u_prev)
        u_free = s.u.copy()
        u_free[0:mirror._nu:3] = T_e_max  # the first solve is the QP without the engine cap
        w, inf, it = solve(mirror._qp_free, s.q, s.l, u_free)
        if s.capped:
            w2, inf2, it2 = solve(mirror._qp_cap, *mirror._capped_vectors(float(s.u[0]), s.q, s.l, s.u))
            w, inf, it = w + w2, inf + inf2, it + it2
        st = ours.status[j]
        if st not in (MpcStatus.Solved, MpcStatus.SolvedInaccurate):  # ours fell back: fresh warm start
            mirror._reset_warm_start(np.minimum(np.maximum(s.u_prev, s.u_lo), s.u_hi))
        if j < warmup:
            continue
        k = j - warmup
        wall.append(w)
        info_us.append(inf)
        iters.append(it)
        n_capped += s.capped
        match = match and it == ours.iterations[k]
    return {"osqp_solve_wall_us": summary(wall), "osqp_info_solve_time_us": summary(info_us),
            "iterations": summary(iters, 0), "iterations_equal_ours_every_step": bool(match),
            "steps_with_engine_cap": n_capped,
            "call": "the osqp extension's solve(), as LaunchMpc calls it" if fast else "osqp.OSQP.solve()",
            "note": "fresh LaunchMpc instances mirroring ours step for step (same setup, settings, vectors, "
                    "warm-start resets); wall = the solve() calls alone (two where the engine cap bound)"}


# --------------------------------------------------------------------------- the other QP solvers of the TCU
def run_backend(solver: str, rec: RecordedLaunch, params: TcuParams, ours: OursRun, total: int, warmup: int) -> dict:
    """The same replay as ours with ``[mpc] solver = solver``: its TCU step, and its applied first move against
    ours at every step (the QPs are its own: each controller feeds back its own moves, so they drift apart
    only by the two solvers' differences). Timed launch by launch alternately with ours again (``paired``),
    so a change of the machine's load hits both: ``ratio_vs_ours_paired`` is the one to read."""
    prm = dataclasses.replace(params, mpc=dataclasses.replace(params.mpc, solver=solver))
    try:
        LaunchMpc(prm, rec.mode)
    except ConfigError as exc:
        return {"skipped": str(exc)}
    run = run_ours(rec, prm, total, warmup)
    n = min(len(run.u0), len(ours.u0))
    diffs = [float(np.max(np.abs(run.u0[j] - ours.u0[j]))) for j in range(warmup, n)]
    st = summary(run.step_us)
    statuses = {MpcStatus(v).name: run.status[warmup:].count(v) for v in sorted(set(run.status))}
    per_launch = len(rec.slipping)
    paired: dict[str, list[float]] = {"ours": [], solver: []}
    while len(paired[solver]) < total - warmup:
        for name, p in (("ours", params), (solver, prm)):
            paired[name] += run_ours(rec, p, per_launch, 0).step_us
    med = {k: summary(v)["median"] for k, v in paired.items()}
    return {"solver": solver, "tcu_step_us": {k: st[k] for k in ("median", "p99", "max", "mean", "n")},
            "tcu_step_thread_cpu_us": summary(run.step_cpu_us),
            "solver_reported_us": summary(run.osqp_solve_us), "iterations": summary(run.iterations, 0),
            "status": statuses, "replay_max_abs_diff_vs_recording": run.replay_max_diff,
            "paired_median_us": med, "ratio_vs_ours_paired": _ratio(med[solver], med["ours"]),
            "u0_max_abs_diff_vs_ours_Nm": round(max(diffs), 5) if diffs else None,
            "u0_agree": bool(diffs) and max(diffs) <= U0_TOL_NM and set(statuses) <= {"Solved"},
            "note": f"TcuController.step with [mpc] solver = {solver!r}, the same replay; u0: the applied first move "
                    "[T_e, T_fc, T_m] of each timed step against ours; paired: whole launches of each in turn"}


# --------------------------------------------------------------------------- peers
class Peer:
    """One peer: ``solve(snapshot) -> first move [T_e, T_fc, T_m]`` (clipped to the step's bounds)."""

    name = ""
    formulation = ""

    def __init__(self, mpc: LaunchMpc, params: TcuParams) -> None:
        self.mpc, self.params = mpc, params

    def versions(self) -> dict:
        return {}

    def solve(self, s: QpSnapshot) -> np.ndarray:
        raise NotImplementedError

    #: the last solve's solver status and iteration count, where the solver reports them
    status: str | None = None
    iterations: int | None = None

    def solver_time_us(self) -> float | None:
        """The solver's own time of the last solve, where it reports one."""
        return None


class Daqp(Peer):
    name = "daqp"
    formulation = "our condensed QP (P, q, A, l, u), dense; the input and slack rows as simple bounds; cold start"

    def __init__(self, mpc, params):
        super().__init__(mpc, params)
        import daqp
        self._daqp = daqp
        self._t = None

    def versions(self):
        return {"daqp": version("daqp")}

    def solve(self, s):
        n = s.P.shape[0]
        # rows 0..n-1 of A are the identity (3 input bounds, ε ≥ 0): daqp's simple bounds
        x, _f, flag, info = self._daqp.solve(s.P, s.q, s.A[n:], s.u, s.l)
        if flag < 1:
            raise RuntimeError(f"daqp exitflag {flag}")
        self._t = info["solve_time"] * 1e6
        self.status, self.iterations = f"exitflag {flag}", int(info["iterations"])
        return x[:3]

    def solver_time_us(self):
        return self._t


class Quadprog(Peer):
    name = "quadprog"
    formulation = "our condensed QP, dense; finite sides of l <= Ax <= u as C^T x >= b (Goldfarb-Idnani); cold start"

    def __init__(self, mpc, params):
        super().__init__(mpc, params)
        from quadprog import solve_qp
        self._solve_qp = solve_qp
        self._key = None

    def versions(self):
        return {"quadprog": version("quadprog")}

    def prepare(self, s: QpSnapshot) -> tuple:
        lo, hi = s.l > -_INF / 2, s.u < _INF / 2
        key = (lo.tobytes(), hi.tobytes())
        if key != self._key:  # the finite pattern is constant; C is built once
            self._key, self._lo, self._hi = key, lo, hi
            self._C = np.ascontiguousarray(np.vstack([s.A[lo], -s.A[hi]]).T)
        return s.P, -s.q, self._C, np.concatenate([s.l[self._lo], -s.u[self._hi]])

    def solve(self, s, prepared=None):
        G, a, C, b = prepared if prepared is not None else self.prepare(s)
        x, _f, _xu, iters, _lag, _act = self._solve_qp(G, a, C, b, 0)
        self.status, self.iterations = "solved", int(iters[0])
        return x[:3]


class CvxpyMpc(Peer):
    formulation = ("the MPC written in cvxpy from the model: z_0..z_p and u, ε as variables, z_{j+1} = A z_j + "
                   "B u + E w as constraints, DPP parameters (z0, w, u_prev, set points, W_u switch, T_m bound, T_e bound); "
                   "warm_start=True")

    def __init__(self, mpc, params, solver: str):
        super().__init__(mpc, params)
        import cvxpy as cp
        self.cp, self.solver = cp, solver
        self.name = f"cvxpy-{solver.lower()}"
        mp, lim = params.mpc, params.limits
        p = mpc.p
        if mpc.m != 1:
            raise ValueError("the peers are written for m = 1")
        Z = cp.Variable((4, p + 1))
        u = cp.Variable(3)
        eps = cp.Variable(nonneg=True)
        self.z0, self.w, self.up = cp.Parameter(4), cp.Parameter(3), cp.Parameter(3)
        self.R = cp.Parameter((2, p))
        self.wu = cp.Parameter(nonneg=True)  # p·w_m² when the W_u switch is on, else 0
        self.tm_hi = cp.Parameter()
        self.te_hi = cp.Parameter()  # (7), or the engine cap where it bound
        Y = mpc.C @ Z[:, 1:]
        drive = cp.reshape(mpc.Bd @ u + mpc.Ed @ self.w, (4, 1), order="F") @ np.ones((1, p))
        wy = np.array([[mp.W_y_e], [mp.W_y_c]])
        wdu = np.array([mp.W_du_e, mp.W_du_fc, mp.W_du_m])
        cost = (cp.sum_squares(cp.multiply(wy, Y - self.R)) + self.wu * cp.square(u[2] - lim.T_m_max)
                + cp.sum_squares(cp.multiply(wdu, u - self.up)) + mp.slack_quad * cp.square(eps) + mp.slack_lin * eps)
        cons = [Z[:, 0] == self.z0, Z[:, 1:] == mpc.Ad @ Z[:, :-1] + drive,
                u >= np.array([lim.T_e_min, lim.T_fc_min, lim.T_m_min]),
                u[0] <= self.te_hi, u[1] <= lim.T_fc_max, u[2] <= self.tm_hi,
                Y[0] + eps >= lim.omega_e_min, Y[0] - eps <= lim.omega_e_max, Y[1] + eps >= lim.omega_c_min]
        self.prob = cp.Problem(cp.Minimize(cost), cons)
        if not self.prob.is_dpp():
            raise RuntimeError("cvxpy problem is not DPP")
        self.u = u
        self._wu_on = mpc.p * mp.w_m**2
        self.opts = {"warm_start": True}
        if solver == "OSQP":  # cvxpy's defaults (eps 1e-5, polishing on), as a user gets them
            self.opts.update(max_iter=20000)

    def versions(self):
        return {"cvxpy": version("cvxpy"), self.solver.lower(): version(self.solver.lower())}

    def solve(self, s):
        self.z0.value, self.w.value, self.up.value = s.z0, s.w, s.u_prev
        self.R.value = np.vstack([s.r_e, s.r_c])
        self.wu.value = self._wu_on if s.em_assist else 0.0
        self.tm_hi.value = float(s.u_hi[2])
        self.te_hi.value = float(s.u_hi[0])
        self.prob.solve(solver=self.solver, **self.opts)
        if self.prob.status not in ("optimal", "optimal_inaccurate"):
            raise RuntimeError(f"cvxpy status {self.prob.status}")
        self.status, self.iterations = self.prob.status, self.prob.solver_stats.num_iters
        return np.asarray(self.u.value, float)

    def solver_time_us(self):
        t = self.prob.solver_stats.solve_time
        return None if t is None else t * 1e6


class DoMpc(Peer):
    name = "do-mpc"
    formulation = ("do_mpc.controller.MPC on a discrete LinearModel of the same lagged model (IPOPT/MUMPS, "
                   "do-mpc's defaults, tol 1e-8), n_horizon = p; m = 1 as a held move: slack ε as a 4th input, "
                   "4 hold states h_{k+1} = u_k and b_k (u_k - h_k) = 0 (b_0 = 0, else 1) as two set_nl_cons "
                   "inequalities; stage k's cost and soft output rows on y_{k+1} = C(A z_k + B u_k + E w); "
                   "W_u and the T_m bound switched by tvp; set_rterm = W_du^2 against u_prev")

    def __init__(self, mpc, params):
        super().__init__(mpc, params)
        import casadi as ca
        import do_mpc
        self._ca = ca
        mp, lim = params.mpc, params.limits
        p = mpc.p
        if mpc.m != 1:
            raise ValueError("the peers are written for m = 1")
        model = do_mpc.model.LinearModel("discrete")
        z = model.set_variable("_x", "z", (4, 1))
        h = model.set_variable("_x", "h", (4, 1))  # the previous stage's [T_e, T_fc, T_m, ε]
        uu = model.set_variable("_u", "u", (3, 1))
        eps = model.set_variable("_u", "eps")
        w = model.set_variable("_tvp", "w", (3, 1))
        r = model.set_variable("_tvp", "r", (2, 1))  # set point at k+1 for stage k
        blk = model.set_variable("_tvp", "blk")
        wu = model.set_variable("_tvp", "wu")
        tm_hi = model.set_variable("_tvp", "tm_hi")
        te_hi = model.set_variable("_tvp", "te_hi")  # (7), or the engine cap where it bound
        Ad, Bd, Ed, C = (ca.DM(a) for a in (mpc.Ad, mpc.Bd, mpc.Ed, mpc.C))
        model.set_rhs("z", Ad @ z + Bd @ uu + Ed @ w)
        model.set_rhs("h", ca.vertcat(uu, eps))
        model.setup()
        # the MPC's expressions must use the set-up model's symbols
        z, h, uu, eps = model.x["z"], model.x["h"], model.u["u"], model.u["eps"]
        w, r, blk, wu, tm_hi, te_hi = (model.tvp[k] for k in ("w", "r", "blk", "wu", "tm_hi", "te_hi"))
        z_next = Ad @ z + Bd @ uu + Ed @ w
        ctl = do_mpc.controller.MPC(model)
        ctl.settings.n_horizon = p
        ctl.settings.t_step = mpc.Ts
        ctl.settings.store_full_solution = False
        ctl.settings.supress_ipopt_output()
        # IPOPT now and then tries a trial point where MUMPS' step overflows (NaN in the constraints) and
        # backtracks; CasADi would print a warning for each: the return status is what counts (counted)
        ctl.settings.nlpsol_opts["show_eval_warnings"] = False
        y = C @ z_next
        Q = ca.DM([mp.W_y_e**2, mp.W_y_c**2])
        lterm = (ca.sum1(Q * (y - r) ** 2) + wu * (uu[2] - lim.T_m_max) ** 2
                 + (mp.slack_quad * eps**2 + mp.slack_lin * eps) / p)
        ctl.set_objective(lterm=lterm, mterm=ca.DM(0))
        ctl.set_rterm(u=np.array([mp.W_du_e**2, mp.W_du_fc**2, mp.W_du_m**2]), eps=0.0)
        ctl.bounds["lower", "_u", "u"] = np.array([lim.T_e_min, lim.T_fc_min, lim.T_m_min])
        ctl.bounds["upper", "_u", "u"] = np.array([lim.T_e_max, lim.T_fc_max, lim.T_m_max])
        ctl.bounds["lower", "_u", "eps"] = 0.0
        ctl.set_nl_cons("tm_hi", uu[2] - tm_hi, ub=0.0)
        ctl.set_nl_cons("te_hi", uu[0] - te_hi, ub=0.0)
        ctl.set_nl_cons("we_lo", lim.omega_e_min - y[0] - eps, ub=0.0)
        ctl.set_nl_cons("we_hi", y[0] - eps - lim.omega_e_max, ub=0.0)
        ctl.set_nl_cons("wc_lo", lim.omega_c_min - y[1] - eps, ub=0.0)
        held = ca.vertcat(uu, eps) - h
        ctl.set_nl_cons("hold_pos", blk * held, ub=np.zeros((4, 1)))
        ctl.set_nl_cons("hold_neg", -blk * held, ub=np.zeros((4, 1)))
        self._tvp = ctl.get_tvp_template()
        self._cur: QpSnapshot | None = None
        self._wu_on = mp.w_m**2
        ctl.set_tvp_fun(self._tvp_fun)
        ctl.setup()
        self.ctl = ctl
        self._guessed = False

    def versions(self):
        return {"do-mpc": version("do-mpc"), "casadi": version("casadi")}

    def _tvp_fun(self, _t: float):
        s, tvp = self._cur, self._tvp
        if s is None:  # do-mpc's check at set_tvp_fun(): the template as it is
            return tvp
        p = self.mpc.p
        wu = self._wu_on if s.em_assist else 0.0
        for k in range(p + 1):
            j = min(k, p - 1)
            tvp["_tvp", k, "w"] = s.w
            tvp["_tvp", k, "r"] = np.array([s.r_e[j], s.r_c[j]])
            tvp["_tvp", k, "blk"] = 0.0 if k == 0 else 1.0
            tvp["_tvp", k, "wu"] = wu
            tvp["_tvp", k, "tm_hi"] = float(s.u_hi[2])
            tvp["_tvp", k, "te_hi"] = float(s.u_hi[0])
        return tvp

    def solve(self, s):
        self._cur = s
        x0 = np.concatenate([s.z0, s.u_prev, [0.0]])
        self.ctl.u0 = np.concatenate([s.u_prev, [0.0]])
        if not self._guessed:
            self.ctl.x0 = x0
            self.ctl.set_initial_guess()
            self._guessed = True
        u = self.ctl.make_step(x0).ravel()
        stats = self.ctl.solver_stats
        self.status, self.iterations = stats.get("return_status"), stats.get("iter_count")
        if not stats.get("success", True):
            raise RuntimeError(f"IPOPT: {self.status}")
        return u[:3]

    def solver_time_us(self):
        t = self.ctl.solver_stats.get("t_wall_total")
        return None if t is None else t * 1e6


def make_peer(name: str, mpc: LaunchMpc, params: TcuParams) -> Peer:
    if name == "daqp":
        return Daqp(mpc, params)
    if name == "quadprog":
        return Quadprog(mpc, params)
    if name == "cvxpy-osqp":
        return CvxpyMpc(mpc, params, "OSQP")
    if name == "cvxpy-clarabel":
        return CvxpyMpc(mpc, params, "CLARABEL")
    if name == "do-mpc":
        return DoMpc(mpc, params)
    raise ValueError(name)


def run_peer(name: str, ours: OursRun, params: TcuParams, mode: str, warmup: int, ref: dict
             ) -> tuple[dict, dict[int, np.ndarray]]:
    """Solve every recorded QP with one peer: (times, ratios and first-move agreement; the applied first
    move of each timed step it solved, by step index)."""
    mpc = LaunchMpc(params, mode)  # model, horizon and prediction matrices (same as the controller's)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            peer = make_peer(name, mpc, params)
    except ImportError as exc:
        return {"skipped": f"not installed ({exc.name or exc}); pip install -e '.[bench]'"}, {}
    wall, solver_t, diffs, failures, moves = [], [], [], 0, {}
    statuses: dict[str, int] = {}
    iters: list[int] = []
    clock = time.perf_counter_ns
    gc.collect()
    for j, s in enumerate(ours.snaps):
        prepared = peer.prepare(s) if isinstance(peer, Quadprog) else None
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                if prepared is not None:
                    t0 = clock()
                    u = peer.solve(s, prepared)
                    t1 = clock()
                else:
                    t0 = clock()
                    u = peer.solve(s)
                    t1 = clock()
        except Exception as exc:  # a peer's failure is a result, not a crash of the benchmark
            failures += 1
            last_error = f"{type(exc).__name__}: {exc}"
            continue
        if j < warmup:
            continue
        wall.append((t1 - t0) / 1e3)
        if (st := peer.solver_time_us()) is not None:
            solver_t.append(st)
        if peer.status is not None:
            statuses[peer.status] = statuses.get(peer.status, 0) + 1
        if peer.iterations is not None:
            iters.append(peer.iterations)
        u_applied = np.minimum(np.maximum(np.asarray(u, float), s.u_lo), s.u_hi)
        diffs.append(float(np.max(np.abs(u_applied - ours.u0[j]))))
        moves[j] = u_applied
    out: dict = {"formulation": peer.formulation, "versions": peer.versions()}
    w = summary(wall)
    out["median_us"], out["p99_us"], out["max_us"] = w.get("median"), w.get("p99"), w.get("max")
    if solver_t:
        out["solver_reported_us"] = summary(solver_t)
    if statuses:
        out["solver_status_counts"] = statuses
    if iters:
        out["solver_iterations"] = summary(iters, 0)
    comp = ref["step_median_us"] if name in ("do-mpc", "cvxpy-osqp", "cvxpy-clarabel") else ref["qp_median_us"]
    out["compared_with"] = ("our whole TCU step" if comp is ref["step_median_us"] else
                            "our QP alone (OSQP solve() wall)")
    out["ratio_peer_over_ours"] = _ratio(w.get("median"), comp)
    out["ratio_vs_tcu_step"] = _ratio(w.get("median"), ref["step_median_us"])
    out["ratio_vs_qp_alone"] = _ratio(w.get("median"), ref["qp_median_us"])
    out["u0_max_abs_diff_Nm"] = round(max(diffs), 5) if diffs else None
    out["u0_agree"] = bool(diffs) and max(diffs) <= U0_TOL_NM and failures == 0
    out["steps"] = len(wall)
    out["failures"] = failures
    if failures:
        out["last_error"] = last_error
    return out, moves


def _loadavg() -> float | None:
    """1-minute load average (other processes on the machine inflate p99 and max)."""
    try:
        return round(os.getloadavg()[0], 2)
    except OSError:
        return None


def _ratio(a, b):
    return None if a is None or not b else round(a / b, 2)


# --------------------------------------------------------------------------- main
def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="bench_mpc", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=2000, help="timed MPC steps (default 2000)")
    p.add_argument("--warmup", type=int, default=200, help="untimed MPC steps before them (default 200)")
    p.add_argument("--peers", default="all", metavar="LIST",
                   help=f"comma-separated subset of {','.join(PEERS)}, 'all' (default: all installed) or 'none'")
    p.add_argument("--solvers", default="all", metavar="LIST",
                   help=f"the TCU's other QP solvers ([mpc] solver) to run the same replay with, of {','.join(SOLVERS)} "
                        "('all' = every one but the file's, default; 'none')")
    p.add_argument("--seed", type=int, default=0, help="seeds Python's and NumPy's global RNGs (the benchmark "
                   "itself draws nothing: the launch and the replay are deterministic); default 0")
    p.add_argument("--scenario", default="paper-2", help="launch scenario (default paper-2)")
    p.add_argument("--table", action="store_true", help="also print a readable table (on stderr)")
    return p


def _names(parser: argparse.ArgumentParser, option: str, text: str, allowed: tuple[str, ...]) -> list[str] | None:
    """The comma-separated names of an option ("none": [], "all": None), each one of ``allowed``."""
    if text == "all":
        return None
    if text == "none":
        return []
    names = [x.strip() for x in text.split(",") if x.strip()]
    bad = [x for x in names if x not in allowed]
    if bad:
        parser.error(f"{option}: unknown {bad[0]!r} (expected some of {', '.join(allowed)})")
    return names


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if args.steps < 1 or args.warmup < 0:
        parser.error("--steps must be >= 1 and --warmup >= 0")
    peers = _names(parser, "--peers", args.peers, PEERS)
    peers = list(PEERS) if peers is None else peers
    solvers = _names(parser, "--solvers", args.solvers, SOLVERS)  # None: every one but the configured
    load_before = _loadavg()
    random.seed(args.seed)
    np.random.seed(args.seed)
    mode = "hev"
    log = lambda msg: print(f"bench_mpc: {msg}", file=sys.stderr, flush=True)

    params = load_tcu_params()
    log(f"recording the {args.scenario} {mode} launch ...")
    rec = record_launch(args.scenario, mode)
    log(f"ours: {args.warmup} + {args.steps} MPC steps ...")
    ours = run_ours(rec, params, args.warmup + args.steps, args.warmup)
    qp = run_qp_alone(ours, params, mode, args.warmup)
    st = summary(ours.step_us)
    log("split of the TCU step ...")
    split = run_split(rec, params, args.warmup + args.steps, args.warmup, st["mean"])
    ref = {"step_median_us": st["median"], "qp_median_us": qp["osqp_solve_wall_us"]["median"]}
    mpc = LaunchMpc(params, mode)
    s0 = ours.snaps[0]
    status_counts = {MpcStatus(v).name: ours.status[args.warmup:].count(v) for v in sorted(set(ours.status))}
    result: dict = {
        "benchmark": "bench_mpc",
        "machine": machine(),
        "config": {"scenario": rec.scenario, "mode": mode, "steps": args.steps, "warmup": args.warmup,
                   "seed": args.seed, "p": mpc.p, "m": mpc.m, "Ts_s": mpc.Ts, "qp_variables": s0.P.shape[0],
                   "qp_constraint_rows": s0.A.shape[0], "osqp_eps_abs": params.mpc.eps_abs,
                   "osqp_eps_rel": params.mpc.eps_rel, "gc": "enabled, collected before each timed phase",
                   "timer": "time.perf_counter_ns"},
        "recording": {"tcu_steps": len(rec.steps), "slipping_steps": len(rec.slipping),
                      "em_assist_steps": sum(c.em_assist_active for _, c in rec.steps),
                      "cycles_replayed": ours.cycles, "replay_max_abs_diff_vs_recording": ours.replay_max_diff},
        "tcu_step_us": {k: st[k] for k in ("median", "p99", "max", "mean", "n")},
        "tcu_step_thread_cpu_us": summary(ours.step_cpu_us),
        "tcu_step_us_by_engine_cap": {
            "capped": summary(t for t, c in zip(ours.step_us, ours.capped) if c),
            "free": summary(t for t, c in zip(ours.step_us, ours.capped) if not c),
            "note": "capped: the QP's engine torque exceeded what the engine delivers, solved again with T_e "
                    "fixed at that cap (LaunchMpc.solve engine_cap)"},
        "tcu_step_split_us": split,
        "tcu_iterations": summary(ours.iterations, 0),
        "tcu_osqp_info_solve_time_us": summary(ours.osqp_solve_us),
        "tcu_mpc_status": status_counts,
        "qp_alone": qp,
        "u0_tolerance_Nm": U0_TOL_NM,
        "u0_tolerance_note": ("applied first move [T_e, T_fc, T_m] after the clip to (7)-(9); OSQP eps 1e-4 "
                              "(abs and rel) gives <= ~0.012 N m from the exact QP optimum here; see U0_TOL_NM"),
        "peers": {},
    }
    result["config"]["solver"] = params.mpc.solver
    result["solvers"] = {}
    for solver in (s for s in SOLVERS if s != params.mpc.solver) if solvers is None else solvers:
        log(f"[mpc] solver = {solver} ...")
        result["solvers"][solver] = run_backend(solver, rec, params, ours, args.warmup + args.steps, args.warmup)
    moves: dict[str, dict[int, np.ndarray]] = {}
    for name in peers:
        log(f"peer {name} ...")
        result["peers"][name], moves[name] = run_peer(name, ours, params, mode, args.warmup, ref)
    # the peers against an exact solution of our condensed QP: a check of the condensation itself
    exact = next((n for n in ("quadprog", "daqp") if moves.get(n)), None)
    if exact:
        for name, mv in moves.items():
            common = [j for j in mv if j in moves[exact]]
            if name != exact and common:
                result["peers"][name][f"u0_max_abs_diff_vs_{exact}_Nm"] = round(
                    max(float(np.max(np.abs(mv[j] - moves[exact][j]))) for j in common), 6)
    result["machine"]["loadavg_1min_before_after"] = [load_before, _loadavg()]
    result["targets"] = _targets(result)
    emit(result, _table(result) if args.table else None)
    return 0


def _targets(r: dict) -> dict:
    st, peers = r["tcu_step_us"], r["peers"]
    t = {"tcu_step_median_le_150us": {"value_us": st["median"], "met": st["median"] <= 150.0},
         "tcu_step_p99_le_500us": {"value_us": st["p99"], "met": st["p99"] <= 500.0}}
    d = peers.get("do-mpc", {})
    if "ratio_vs_tcu_step" in d:
        t["ge_20x_faster_than_do_mpc"] = {"ratio": d["ratio_vs_tcu_step"], "met": (d["ratio_vs_tcu_step"] or 0) >= 20}
    ran = [n for n, v in peers.items() if v.get("ratio_peer_over_ours") is not None]
    slower = [n for n in ran if peers[n]["ratio_peer_over_ours"] < 1.0]
    t["faster_than_every_peer"] = {"met": (not slower) if ran else None, "peers_measured": ran, "slower_than": slower,
                                   "basis": "model-based peers (do-mpc, cvxpy) against our whole TCU step; "
                                            "condensed-QP peers (daqp, quadprog) against our QP alone"}
    t["all_peers_agree_on_u0"] = all(v.get("u0_agree", True) for v in peers.values())
    return t


def _agrees(v: dict) -> str:
    """'yes', or why not: the first moves differ, or the peer failed on some steps (see :func:`_failures`)."""
    if v["u0_agree"]:
        return "yes"
    return ("NO" if v["u0_max_abs_diff_Nm"] is None or v["u0_max_abs_diff_Nm"] > U0_TOL_NM else "no*") + \
        (f", {v['failures']} failed" if v["failures"] else "")


def _failures(peers: dict) -> list[str]:
    """One line per peer that failed on some steps: how often, its last error, how close it was elsewhere."""
    return [f"* {name}: failed on {v['failures']} step(s), last: {v['last_error']}; on the {v['steps']} others "
            f"its first move is within {v['u0_max_abs_diff_Nm']} N m of ours"
            for name, v in peers.items() if v.get("failures")]


def _table(r: dict) -> str:
    st, qp = r["tcu_step_us"], r["qp_alone"]
    cpu = r["tcu_step_thread_cpu_us"]
    rows = [["ours: TcuController.step", st["median"], st["p99"], st["max"], 1.0, None, "-"],
            ["ours: step, thread CPU time", cpu["median"], cpu["p99"], cpu["max"], None, None, "-"],
            ["ours: OSQP solve() alone", qp["osqp_solve_wall_us"]["median"], qp["osqp_solve_wall_us"]["p99"],
             qp["osqp_solve_wall_us"]["max"], None, None, "-"],
            ["ours: OSQP info.solve_time", r["tcu_osqp_info_solve_time_us"]["median"],
             r["tcu_osqp_info_solve_time_us"]["p99"], r["tcu_osqp_info_solve_time_us"]["max"], None, None, "-"]]
    for name, v in r.get("solvers", {}).items():
        if "skipped" in v:
            rows.append([f"ours, solver {name}", None, None, None, None, None, "skipped: " + v["skipped"]])
            continue
        t = v["tcu_step_us"]
        rows.append([f"ours, solver {name}: step", t["median"], t["p99"], t["max"], v["ratio_vs_ours_paired"],
                     v["u0_max_abs_diff_vs_ours_Nm"], "yes" if v["u0_agree"] else "NO"])
        c = v["tcu_step_thread_cpu_us"]
        rows.append([f"ours, solver {name}: CPU time", c["median"], c["p99"], c["max"], None, None, "-"])
        q = v["solver_reported_us"]
        rows.append([f"ours, solver {name}: its solve time", q["median"], q["p99"], q["max"], None, None, "-"])
    for name, v in r["peers"].items():
        if "skipped" in v:
            rows.append([name, None, None, None, None, None, "skipped: " + v["skipped"]])
            continue
        rows.append([name, v["median_us"], v["p99_us"], v["max_us"], v["ratio_peer_over_ours"],
                     v["u0_max_abs_diff_Nm"], _agrees(v)])
    it = r["tcu_iterations"]
    head = ["solver", "median us", "p99 us", "max us", "peer/ours", "max|du0| Nm", "agrees"]
    cap = r["tcu_step_us_by_engine_cap"]
    notes = [f"OSQP iterations: median {it['median']:.0f}, p99 {it['p99']:.0f}, max {it['max']:.0f}; "
             f"{r['config']['steps']} steps after {r['config']['warmup']} warm-up; u0 tolerance {r['u0_tolerance_Nm']} N m",
             "peer/ours: do-mpc and cvxpy against our whole TCU step, daqp and quadprog against our OSQP solve() alone; "
             f"'ours, solver X': the TCU with [mpc] solver = X (ours: {r['config'].get('solver')}); peer/ours from whole "
             "launches of each timed in turn (paired_median_us); its first move against ours",
             f"TCU step median with the engine cap (a second solve) {cap['capped'].get('median')} us on "
             f"{cap['capped']['n']} steps, without {cap['free'].get('median')} us on {cap['free']['n']}",
             "TCU step by part (mean us, exclusive): " + ", ".join(
                 f"{k} {v:.1f}" for k, v in r["tcu_step_split_us"]["parts_mean_us"].items())
             + f" (sum {r['tcu_step_split_us']['sum_us']:.1f}, timers' overhead {r['tcu_step_split_us']['overhead_us']:.1f})",
             *_failures(r["peers"]),
             f"load average (1 min) before/after: {r['machine']['loadavg_1min_before_after']}"]
    return format_table(head, rows, decimals=(1, 1, 1, 1, 2, 3)) + "\n" + "\n".join(notes)


if __name__ == "__main__":
    sys.exit(main())
