"""The launch MPC alone: constraints (7)-(11), prediction model with actuator lags, weight switch,
eq. (12), disturbance observer, run-time fallbacks."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from dbc.config import ConfigError
from tcu.control.mpc import LaunchMpc
from tcu.control.setpoints import setpoints
from tcu.interface import MpcStatus
from tcu.params import check_horizons, load_tcu_params

PRM = load_tcu_params()
LIM, MDL, MP, LA = PRM.limits, PRM.model, PRM.mpc, PRM.launch
R1RD = MDL.r_1 * MDL.r_d
MPCS = {mode: LaunchMpc(PRM, mode) for mode in ("hev", "ice")}
LO = np.array([LIM.T_e_min, LIM.T_fc_min, LIM.T_m_min])
BOUND = max(abs(LIM.T_e_min), LIM.T_e_max, LIM.T_fc_max, LIM.T_m_max)
TOL_U = 10 * (MP.eps_abs + MP.eps_rel * BOUND)  # OSQP's primal tolerance on the input rows, with margin
TOL_Y = 0.05  # rad/s: predicted outputs vs slack (solver tolerance on 1e2-rad/s rows)


def _hi(em_on: bool) -> np.ndarray:
    return np.array([LIM.T_e_max, LIM.T_fc_max, LIM.T_m_max if em_on else LIM.T_m_min])


def _refs(ts: float, p: int = MP.p):
    return setpoints(ts + np.arange(1, p + 1) * MP.Ts, PRM.setpoints)


def _violation(Y: np.ndarray) -> float:
    return max(0.0, float(np.max(LIM.omega_e_min - Y[:, 0])), float(np.max(Y[:, 0] - LIM.omega_e_max)),
               float(np.max(LIM.omega_c_min - Y[:, 1])))


# ---------------------------------------------------------------- (7)-(11) on random problems
@settings(max_examples=300, deadline=None)
@given(mode=st.sampled_from(["hev", "ice"]), we=st.floats(40.0, 600.0), wc_frac=st.floats(-0.1, 1.0),
       T_w=st.floats(-300.0, 1500.0), ts=st.floats(0.0, 3.5), theta=st.floats(100.0, 300.0),
       up=st.tuples(st.floats(-82.0, 334.0), st.floats(0.0, 400.0), st.floats(0.0, 140.0)),
       ref_shift=st.floats(-30.0, 30.0))
def test_constraints_hold_or_slack_says_by_how_much(mode, we, wc_frac, T_w, ts, theta, up, ref_shift):
    mpc = MPCS[mode]
    mpc.reset()
    r_e, r_c = _refs(ts)
    wc = wc_frac * we
    res = mpc.solve([we, wc / R1RD], up, T_w, r_e + ref_shift, np.maximum(r_c + ref_shift, 0.0), theta)
    em_expected = mode == "hev" and theta >= LA.theta_on
    assert res.em_assist is em_expected
    hi = _hi(em_expected)
    # (7)-(9): the applied move is inside the box exactly, the raw solver output to its tolerance
    assert np.all(res.u >= LO) and np.all(res.u <= hi)
    assert res.status in (MpcStatus.Solved, MpcStatus.SolvedInaccurate, MpcStatus.MaxIterReached)
    if res.status is MpcStatus.Solved:
        assert np.all(res.u_raw >= LO - TOL_U) and np.all(res.u_raw <= hi + TOL_U)
    # y_pred is the model's prediction for the applied move (first solve after reset: lags 0, d = 0)
    ww = wc / R1RD
    held = abs(ww) <= MP.omega_w_hold  # the hill holder: the wheel takes no road load and does not roll back
    T_w_eff, ww_eff = (min(T_w, 0.0), max(ww, 0.0)) if held else (T_w, ww)
    expected = mpc.predict([we, ww_eff, 0.0, 0.0], np.tile(res.u, (mpc.m, 1)), [T_w_eff, 0.0, 0.0])
    np.testing.assert_allclose(res.y_pred, expected, rtol=0, atol=1e-9)
    assert res.y_pred.shape == (MP.p, 2)
    # (10)-(11) soft: any violation of the prediction is covered by the slack, and the slack is tight
    viol = _violation(res.y_pred)
    if res.status is MpcStatus.Solved:  # the solver's slack is the largest predicted violation
        assert abs(res.slack - viol) <= TOL_Y
    else:  # inaccurate or fallback: the slack reports the violation of the returned prediction
        assert res.slack == pytest.approx(viol, abs=1e-9)


@settings(max_examples=200, deadline=None)
# issue 13 item 6: a fresh-clone CI run found this case hitting the iteration limit (SolvedInaccurate)
@example(mode="hev", ts=0.30078125, de=1.0, dc=-5.0, T_w=945.0, T_fc=40.0, dTe=0.0, T_m=0.0, theta=150.0)
@given(mode=st.sampled_from(["hev", "ice"]), ts=st.floats(0.3, 2.5), de=st.floats(-10.0, 10.0),
       dc=st.floats(-5.0, 5.0), T_w=st.floats(300.0, 1000.0), T_fc=st.floats(40.0, 200.0),
       dTe=st.floats(-20.0, 60.0), T_m=st.floats(0.0, 140.0), theta=st.floats(150.0, 250.0))
def test_typical_cases_are_solved_within_the_iteration_limit(mode, ts, de, dc, T_w, T_fc, dTe, T_m, theta):
    """A moving vehicle near its set points, torques near a launch's: cold-started, solved."""
    mpc = MPCS[mode]
    mpc.reset()
    r_e, r_c = _refs(ts)
    res = mpc.solve([r_e[0] + de, (r_c[0] + dc) / R1RD], [T_fc + dTe, T_fc, T_m], T_w, r_e, r_c, theta)
    assert res.status is MpcStatus.Solved
    assert res.iterations < MP.max_iter
    assert res.slack < 1e-2


@pytest.mark.parametrize("mode", ["hev", "ice"])
def test_a_held_wheel_shown_rolling_back_costs_no_iterations(mode):
    """The first steps of an envelope car's launch (sample 0 of docs/campaigns/envelope.toml: its wheel speed
    sensor 0.005 rad/s low, the hill holder holding the car on 5°): the held wheel does not roll back, so the
    prediction starts it at rest, as with a sensor without offset. From −0.005 rad/s, constraint (11) at the
    first predicted step was met by the slack alone: 265, 120 and 400 (the cap) ADMM iterations."""
    steps = [(84.03, 3.5), (84.09, 17.8), (84.91, 20.2), (85.87, 20.3)]  # (ω_e rad/s, EngineTorqueActual N·m)
    runs = {}
    for ww in (-0.005, 0.0):
        mpc = LaunchMpc(PRM, mode)
        u_prev, out = np.array([3.5, 0.0, 0.0]), []
        for k, (we, T_e_act) in enumerate(steps):
            r_e, r_c = _refs(k * MP.Ts)
            res = mpc.solve([we, ww], u_prev, 18.2, r_e, r_c, 31.4, T_e_act)
            assert res.status is MpcStatus.Solved and res.iterations <= 50, (ww, k, res.status, res.iterations)
            out.append(res.u.copy())
            u_prev = res.u
        runs[ww] = out
    np.testing.assert_array_equal(runs[-0.005], runs[0.0])


# ---------------------------------------------------------------- prediction model with lags
def _lagged_model_rhs(s: int):
    """Continuous-time eqs (1)-(2) with first-order actuator lags, written independently."""
    J_ef, J_v = MDL.J_e + MDL.J_f, MDL.J_v(s)
    r2rd = MDL.r_2 * MDL.r_d

    def f(z, u, w):
        we, ww, Tfc, Tm = z
        Te, Tfc_cmd, Tm_cmd = u
        Tw, de, dw = w
        return np.array([
            (Te - MDL.b_e * we - Tfc + de) / J_ef,
            (R1RD * Tfc + s * r2rd * Tm - MDL.b_g * R1RD**2 * ww - Tw + dw) / J_v,
            (Tfc_cmd - Tfc) / MDL.tau_c,
            (Tm_cmd - Tm) / MDL.tau_m,
        ])
    return f


def _simulate(s, z0, U, w, p, n_sub=200):
    """RK4 at Ts/n_sub with each move held over its sample (ZOH), blocked after the last move."""
    f = _lagged_model_rhs(s)
    h = MP.Ts / n_sub
    z = np.array(z0, float)
    out = []
    for j in range(p):
        u = U[min(j, len(U) - 1)]
        for _ in range(n_sub):
            k1 = f(z, u, w)
            k2 = f(z + h / 2 * k1, u, w)
            k3 = f(z + h / 2 * k2, u, w)
            k4 = f(z + h * k3, u, w)
            z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out.append([z[0], R1RD * z[1]])
    return np.array(out)


@pytest.mark.parametrize("mode", ["hev", "ice"])
@pytest.mark.parametrize("m", [1, 3])
def test_delay_augmented_prediction_equals_step_by_step_simulation(mode, m):
    mpc = LaunchMpc(PRM, mode, p=25, m=m)
    rng = np.random.default_rng(7)
    for _ in range(5):
        z0 = [rng.uniform(80, 300), rng.uniform(0, 15), rng.uniform(0, 300), rng.uniform(0, 140)]
        U = np.column_stack([rng.uniform(-82, 334, m), rng.uniform(0, 400, m), rng.uniform(0, 140, m)])
        w = [rng.uniform(0, 1500), rng.uniform(-50, 50), rng.uniform(-500, 500)]
        Y = mpc.predict(z0, U, w)
        Y_sim = _simulate(1 if mode == "hev" else 0, z0, U, w, mpc.p)
        np.testing.assert_allclose(Y, Y_sim, rtol=1e-7, atol=1e-7)


def test_ice_mode_has_no_em_column_and_the_lags_delay_the_clutch_torque():
    ice, hev = MPCS["ice"], MPCS["hev"]
    assert np.all(ice.Gamma[:, 2::3] == 0.0) and np.any(hev.Gamma[1::2, 2] > 0.0)
    z0, w = [150.0, 5.0, 0.0, 0.0], [0.0, 0.0, 0.0]
    dY = hev.predict(z0, [[0.0, 100.0, 0.0]], w) - hev.predict(z0, [[0.0, 0.0, 0.0]], w)
    # engine deceleration from a T_fc step builds up with the lag: much smaller at k+1 than a direct input
    direct = 100.0 * MP.Ts / MDL.J_ef
    assert 0.0 < -dY[0, 0] < 0.1 * direct
    assert np.all(np.diff(-dY[:, 0]) > 0)


# ---------------------------------------------------------------- weight switch at theta_on
def _constant_reference_run(mode: str, theta: float, steps: int = 60):
    """Closed loop of the MPC on the independent lagged model, constant set points."""
    mpc = LaunchMpc(PRM, mode)
    s = 1 if mode == "hev" else 0
    f = _lagged_model_rhs(s)
    we, wc, T_w = 150.0, 60.0, 902.0
    T_fc = (T_w + MDL.b_g * R1RD**2 * wc / R1RD) / R1RD
    u = np.array([T_fc + MDL.b_e * we, T_fc, 0.0])
    z = np.array([we, wc / R1RD, T_fc, 0.0])
    mpc.reset(T_fc, 0.0)
    r_e, r_c = np.full(MP.p, we), np.full(MP.p, wc)
    log = []
    h = MP.Ts / 20
    for _ in range(steps):
        res = mpc.solve(z[:2], u, T_w, r_e, r_c, theta)
        u = res.u
        for _ in range(20):
            k1 = f(z, u, (T_w, 0, 0)); k2 = f(z + h / 2 * k1, u, (T_w, 0, 0))
            k3 = f(z + h / 2 * k2, u, (T_w, 0, 0)); k4 = f(z + h * k3, u, (T_w, 0, 0))
            z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        log.append((res.u.copy(), res.em_assist, z[0], R1RD * z[1]))
    return log


def test_em_rises_toward_its_maximum_above_theta_on_in_hev_mode():
    """Constant set points: the target term W_u (T_m − T_m,max) pulls the EM up while the clutch
    hands its torque over. The jump is fast (a few steps) and the rest creeps up, because at constant
    speeds only the target gradient pays for the moves, until T_m reaches its bound T_m,max (in a
    launch, where the wheel torque has to grow anyway, within ~0.1 s: closed-loop test)."""
    log = _constant_reference_run("hev", 210.0, steps=150)
    T_m = np.array([u[2] for u, *_ in log])
    T_fc = np.array([u[1] for u, *_ in log])
    assert all(on for _, on, *_ in log)
    assert T_m[4] > 0.2 * LIM.T_m_max  # strong rise within 5 steps
    at = np.flatnonzero(T_m >= LIM.T_m_max - 1e-9)
    k = int(at[0]) if at.size else len(T_m)
    assert np.all(np.diff(T_m[10:k + 1]) > 0)  # and then on toward T_m,max
    assert np.all(T_m[k:] > (1 - 1e-4) * LIM.T_m_max)  # where it stays (within the solver's tolerance)
    assert T_m[-1] > 0.6 * LIM.T_m_max
    assert T_fc[-1] < 0.6 * T_fc[0]  # the clutch hands its torque over to the EM
    assert abs(log[-1][2] - 150.0) < 2.0 and abs(log[-1][3] - 60.0) < 1.0  # speeds kept on set point


@pytest.mark.parametrize("mode,theta", [("hev", 190.0), ("hev", 199.9), ("ice", 210.0), ("ice", 260.0)])
def test_em_stays_off_below_theta_on_and_in_ice_mode(mode, theta):
    log = _constant_reference_run(mode, theta, steps=30)
    assert all(u[2] == 0.0 for u, *_ in log)
    assert not any(on for _, on, *_ in log)


def test_weight_switch_hysteresis_and_P_swap():
    mpc = LaunchMpc(PRM, "hev")
    assert mpc.em(LA.theta_on) and not mpc.em(LA.theta_on - 0.1)
    r_e, r_c = _refs(1.0)
    args = ([150.0, 4.0], [100.0, 80.0, 50.0], 902.0, r_e, r_c)
    on = mpc.solve(*args, LA.theta_on + 5)
    assert on.em_assist
    held = mpc.solve(*args, LA.theta_on - LA.theta_hyst / 2)  # inside the hysteresis band: stays on
    assert held.em_assist
    off = mpc.solve(*args, LA.theta_on - LA.theta_hyst - 0.1)
    assert not off.em_assist and off.u[2] == 0.0
    # after switching on and off again the QP is exactly the cold "off" one (P swapped back)
    mpc.reset()
    ref = LaunchMpc(PRM, "hev")
    a, b = mpc.solve(*args, 150.0), ref.solve(*args, 150.0)
    np.testing.assert_allclose(a.u, b.u, rtol=1e-3, atol=0.05)
    mpc.reset()
    ref2 = LaunchMpc(PRM, "hev")
    a, b = mpc.solve(*args, 250.0), ref2.solve(*args, 250.0)
    np.testing.assert_allclose(a.u, b.u, rtol=1e-3, atol=0.05)


# ---------------------------------------------------------------- eq (12)
def test_eq12_rejects_short_horizons():
    with pytest.raises(ConfigError, match=r"\(12\)"):
        LaunchMpc(PRM, "hev", p=10, m=1)
    with pytest.raises(ValueError, match=r"\(12\)"):
        check_horizons(11, 1, MDL.tau_c, MDL.tau_m, MP.Ts)  # p - m = 10 is not > 10
    check_horizons(12, 1, MDL.tau_c, MDL.tau_m, MP.Ts)
    LaunchMpc(PRM, "hev", p=25, m=1)
    with pytest.raises(ConfigError, match="mode"):
        LaunchMpc(PRM, "phev")


# ---------------------------------------------------------------- offset-free tracking
@pytest.mark.parametrize("gain,offset_expected", [(MP.dist_gain, False), (0.0, True)])
def test_disturbance_observer_removes_the_offset_of_an_unmodelled_torque(gain, offset_expected):
    prm = dataclasses.replace(PRM, mpc=dataclasses.replace(PRM.mpc, dist_gain=gain))
    mpc = LaunchMpc(prm, "ice")
    f = _lagged_model_rhs(0)
    we, wc, T_w, d_true = 150.0, 60.0, 902.0, (-40.0, -300.0)  # turbo-lag-like loss, heavier road
    T_fc = (T_w + MDL.b_g * R1RD * wc) / R1RD
    u = np.array([T_fc + MDL.b_e * we, T_fc, 0.0])
    z = np.array([we, wc / R1RD, T_fc, 0.0])
    mpc.reset(T_fc, 0.0)
    r_e, r_c = np.full(MP.p, we), np.full(MP.p, wc)
    h = MP.Ts / 20
    w = (T_w, *d_true)
    for _ in range(300):
        u = mpc.solve(z[:2], u, T_w, r_e, r_c, 150.0).u
        for _ in range(20):
            k1 = f(z, u, w); k2 = f(z + h / 2 * k1, u, w); k3 = f(z + h / 2 * k2, u, w); k4 = f(z + h * k3, u, w)
            z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    err = max(abs(z[0] - we), abs(R1RD * z[1] - wc))
    if offset_expected:
        assert err > 2.0
    else:
        assert err < 0.2
        np.testing.assert_allclose(mpc.disturbance, d_true, rtol=0.05)


# ---------------------------------------------------------------- never raise at run time
def test_non_finite_inputs_fall_back_to_the_held_input_then_recover():
    mpc = LaunchMpc(PRM, "hev")
    r_e, r_c = _refs(1.0)
    up = [500.0, 80.0, 60.0]  # T_e outside (7): the fallback clips it
    for bad in ([np.nan, 4.0], [150.0, np.inf]):
        res = mpc.solve(bad, up, 902.0, r_e, r_c, 210.0)
        assert res.status is MpcStatus.Failed
        np.testing.assert_array_equal(res.u, [LIM.T_e_max, 80.0, 60.0])
    res = mpc.solve([150.0, 4.0], up, np.nan, r_e, r_c, 210.0)
    assert res.status is MpcStatus.Failed
    res = mpc.solve([150.0, 4.0], [100.0, 80.0, 60.0], 902.0, r_e, r_c, np.nan)
    assert res.status is MpcStatus.Solved and np.all(np.isfinite(res.u))


def test_max_iter_falls_back_to_the_clipped_previous_input():
    prm = dataclasses.replace(PRM, mpc=dataclasses.replace(PRM.mpc, max_iter=10, check_termination=5))
    mpc = LaunchMpc(prm, "hev")
    r_e, r_c = _refs(0.05)
    res = mpc.solve([100.0, 0.1], [320.0, 380.0, 130.0], 1400.0, r_e, r_c, 190.0)
    assert res.status is MpcStatus.MaxIterReached
    np.testing.assert_array_equal(res.u, [320.0, 380.0, 0.0])  # EM bound 0 below theta_on
    assert res.slack >= 0.0 and np.all(np.isfinite(res.y_pred))


# ---------------------------------------------------------------- OSQP's public API (the fallback path)
@pytest.mark.parametrize("mode", ["hev", "ice"])
def test_osqp_public_api_solves_the_same_qps_as_the_fast_path(mode):
    """The fast path calls osqp's private extension object (the reason osqp is pinned); the public API
    (``update``/``solve``) is the path taken when that object changes. A closed-loop launch (eqs (1)-(2)
    with the actuator lags, the EM switching on, an engine cap for a while: the second, reduced QP): every
    step's QP solved both ways, from the same warm starts, to the same solution within 1e-6."""
    fast, public = LaunchMpc(PRM, mode), LaunchMpc(PRM, mode)
    assert fast._qp_free.fast is not None and fast._qp_cap.fast is not None  # the fast path is in use here
    public._qp_free.fast = public._qp_cap.fast = None
    f = _lagged_model_rhs(1 if mode == "hev" else 0)
    T_w, t0 = 902.0, 0.5
    r_e, r_c = _refs(t0)
    we, wc = r_e[0], r_c[0]  # a moving vehicle on its set points, the clutch carrying the road load
    T_fc = (T_w + MDL.b_g * R1RD * wc) / R1RD
    z = np.array([we, wc / R1RD, T_fc, 0.0])
    u = np.array([T_fc + MDL.b_e * we, T_fc, 0.0])
    for mpc in (fast, public):
        mpc.reset(T_fc, 0.0)
    h = MP.Ts / 20
    capped = solved = 0
    for k in range(150):
        r_e, r_c = _refs(t0 + MP.Ts * k)
        cap = (lambda T: PRM.engine_map.T_NA) if 20 <= k < 60 else None
        theta = 190.0 + 0.2 * k  # the W_u switch turns on at theta_on in HEV mode
        args = (z[:2].copy(), u.copy(), T_w, r_e, r_c, theta)
        a, b = fast.solve(*args, engine_cap=cap), public.solve(*args, engine_cap=cap)
        assert a.status is b.status and a.iterations == b.iterations, (k, a.status, b.status)
        assert a.engine_capped == b.engine_capped and a.em_assist == b.em_assist, k
        solved += a.status is MpcStatus.Solved
        for name in ("u", "u_raw", "y_pred", "slack", "T_e_request", "disturbance"):
            np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=0, atol=1e-6, err_msg=f"{name}, step {k}")
        capped += a.engine_capped
        u = a.u
        for _ in range(20):
            k1 = f(z, u, (T_w, 0.0, 0.0)); k2 = f(z + h / 2 * k1, u, (T_w, 0.0, 0.0))
            k3 = f(z + h / 2 * k2, u, (T_w, 0.0, 0.0)); k4 = f(z + h * k3, u, (T_w, 0.0, 0.0))
            z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    assert capped > 0 and solved >= 140, (capped, solved)  # solutions compared (the reduced QP's too)
    assert fast._qp_free.fast is not None and public._qp_free.fast is None


# ---------------------------------------------------------------- [mpc] solver = "daqp" (the optional extra)
DAQP_PRM = dataclasses.replace(PRM, mpc=dataclasses.replace(PRM.mpc, solver="daqp"))
#: the first moves of the two solvers agree within benchmarks/bench_mpc.py's U0_TOL_NM (OSQP stops at
#: eps 1e-4, ~0.1 N m from the optimum at worst on the launches; DAQP is exact to 1e-6)
U0_TOL_NM = 0.5


@settings(max_examples=100, deadline=None)
@given(mode=st.sampled_from(["hev", "ice"]), ts=st.floats(0.3, 2.5), de=st.floats(-10.0, 10.0),
       dc=st.floats(-5.0, 5.0), T_w=st.floats(300.0, 1000.0), T_fc=st.floats(40.0, 200.0),
       dTe=st.floats(-20.0, 60.0), T_m=st.floats(0.0, 140.0), theta=st.floats(150.0, 250.0),
       cap=st.one_of(st.none(), st.floats(PRM.engine_map.T_NA, LIM.T_e_max)))
def test_daqp_solves_the_qp_osqp_solves(mode, ts, de, dc, T_w, T_fc, dTe, T_m, theta, cap):
    """The same cold-started QPs as the typical cases above, free and with an engine cap (a second,
    reduced QP; never below the torque the engine delivers without boost, [engine_map] T_NA): both
    solvers solve them, to the same first move."""
    pytest.importorskip("daqp")
    r_e, r_c = _refs(ts)
    args = ([r_e[0] + de, (r_c[0] + dc) / R1RD], [T_fc + dTe, T_fc, T_m], T_w, r_e, r_c, theta)
    engine_cap = None if cap is None else (lambda T: cap)
    res = {}
    for name, prm in (("osqp", PRM), ("daqp", DAQP_PRM)):
        mpc = MPCS[mode] if name == "osqp" else _daqp_mpc(mode)
        mpc.reset()
        res[name] = mpc.solve(*args, engine_cap=engine_cap)
        assert res[name].status is MpcStatus.Solved, name
    o, d = res["osqp"], res["daqp"]
    if o.engine_capped == d.engine_capped:  # both capped or neither (the free moves lie apart from the cap)
        np.testing.assert_allclose(d.u, o.u, rtol=0, atol=U0_TOL_NM)
        assert abs(d.T_e_request - o.T_e_request) <= U0_TOL_NM
    else:  # the free move is within the two solvers' difference of the cap's tolerance: both at the cap's edge
        assert abs(o.T_e_request - (cap + 0.5)) <= U0_TOL_NM and abs(d.T_e_request - (cap + 0.5)) <= U0_TOL_NM
    assert np.all(d.u >= LO) and np.all(d.u <= _hi(d.em_assist))
    assert d.slack == pytest.approx(_violation(d.y_pred), abs=1e-6)  # exact: the slack is the violation


_DAQP_MPCS: dict[str, LaunchMpc] = {}


def _daqp_mpc(mode: str) -> LaunchMpc:
    if mode not in _DAQP_MPCS:
        _DAQP_MPCS[mode] = LaunchMpc(DAQP_PRM, mode)
    return _DAQP_MPCS[mode]


def test_daqp_without_its_package_is_a_config_error(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "daqp", None)  # import daqp raises ImportError
    with pytest.raises(ConfigError, match=r"\[mpc\]\.solver = 'daqp' needs the daqp package \(pip install -e "
                                          r"'\.\[daqp\]'\)"):
        LaunchMpc(DAQP_PRM, "hev")


def test_daqp_iteration_limit_falls_back_like_osqp():
    pytest.importorskip("daqp")
    prm = dataclasses.replace(DAQP_PRM, mpc=dataclasses.replace(DAQP_PRM.mpc, max_iter=10))
    mpc = LaunchMpc(prm, "hev")
    mpc._qp_free.model.settings = {"iter_limit": 1}  # the file's cap is >= 10: one working-set change here
    r_e, r_c = _refs(0.05)
    res = mpc.solve([100.0, 0.1], [320.0, 380.0, 130.0], 1400.0, r_e, r_c, 190.0)
    assert res.status is MpcStatus.MaxIterReached
    np.testing.assert_array_equal(res.u, [320.0, 380.0, 0.0])  # EM bound 0 below theta_on


# ---------------------------------------------------------------- SIGINT during a solve
@pytest.mark.parametrize("path", ["fast", "public"])
def test_a_sigint_during_an_osqp_solve_reaches_pythons_handler_and_the_qp_is_still_solved(path):
    """OSQP's wheels swap in their own SIGINT handler for the length of ``solve()``: a Ctrl-C then only ended the
    solve, and ``hil-launch`` finished its runs and exited 0. Here one long solve (check_termination 0: every
    one of its 300 000 iterations runs, 40 ms here) is interrupted 20 ms in: Python's handler runs once, and the QP
    is solved again, all its iterations, not returned as a failure."""
    import os
    import signal
    import threading
    import types

    from tcu.control.mpc import _OsqpQp

    P = np.array([[4.0, 1.0], [1.0, 2.0]])
    A, q, lo, hi = np.eye(2), np.array([1.0, 1.0]), np.zeros(2), np.full(2, 0.7)
    mp = types.SimpleNamespace(eps_abs=1e-12, eps_rel=1e-12, max_iter=300_000, check_termination=0, scaling=10,
                               rho=0.1, adaptive_rho_interval=25, polish=False)
    qp = _OsqpQp(P, P, A, q, lo, hi, mp)
    if path == "public":
        qp.fast = None
    heard: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: heard.append(signum))
    try:
        timer = threading.Timer(0.02, os.kill, (os.getpid(), signal.SIGINT))
        timer.start()
        status, iterations, _, x = qp.solve(q, lo, hi)
        timer.join()
    finally:
        signal.signal(signal.SIGINT, previous)
    assert heard == [signal.SIGINT]
    assert status is MpcStatus.Solved and iterations == mp.max_iter
    np.testing.assert_allclose(x, [0.0, 0.0], atol=1e-9)  # the constrained minimum of this QP
