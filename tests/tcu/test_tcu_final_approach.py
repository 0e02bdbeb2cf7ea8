"""The final approach (tcu/control/final_approach.py): when it starts, its plan, and the engine law that
follows it on a two-inertia engine shaft whose clutch torque the law is not told."""
from __future__ import annotations

import math

import numpy as np
import pytest

from tcu.control.final_approach import FinalApproach
from tcu.control.setpoints import setpoints
from tcu.interface import TcuMeasurement
from tcu.params import load_tcu_params

PRM = load_tcu_params()
SP, TS, EPS = PRM.setpoints, PRM.mpc.Ts, PRM.launch.eps_lock


def _m(t: float, we: float, wc: float, te: float = 80.0) -> TcuMeasurement:
    return TcuMeasurement(t=t, omega_e=we, omega_c=wc, omega_w=wc / 14.82, T_w=900.0, T_e_actual=te)


def test_on_the_set_points_it_starts_before_t_final_with_a_time_constant_inside_its_range():
    """Slip ≈ K (t_lock − t)² closes faster than e^(−t/T_sync) once t_lock − t < 2 T_sync: t_final; a launch on
    its set points reaches a slip that at its rate is gone within T_sync_max a little before that."""
    fa = FinalApproach(PRM)
    assert fa.t_final == pytest.approx(SP.t_lock - 2 * SP.T_sync, abs=0.011)
    we, wc = setpoints(fa.t_final, SP)
    assert fa.slip_final == pytest.approx(float(we - wc), abs=1e-9)
    started = None
    for k in range(int(round(SP.t_lock / TS)) + 1):
        we, wc = (float(x) for x in setpoints(k * TS, SP))
        if fa.update(k * TS, _m(k * TS, we, wc)):
            started = k * TS
            break
    assert started is not None and started <= fa.t_final + 1e-9
    s = float(np.subtract(*setpoints(started, SP)))
    rate = (s - float(np.subtract(*setpoints(started - 3 * TS, SP)))) / (3 * TS)
    assert s / -rate <= SP.T_sync_max + TS  # it started because the slip was about to close
    assert SP.T_sync <= fa.T <= SP.T_sync_max


def test_it_starts_early_when_the_slip_is_already_small_and_is_latched_until_reset():
    fa = FinalApproach(PRM)
    ts = fa.t_final - 0.5
    _, wc = setpoints(ts, SP)
    assert not fa.update(ts, _m(ts, float(wc) + 2 * fa.slip_final, float(wc)))
    assert fa.update(ts + TS, _m(ts + TS, float(wc) + 0.5 * fa.slip_final, float(wc)))
    assert fa.update(ts + 2 * TS, _m(ts + 2 * TS, float(wc) + 50.0, float(wc)))  # latched
    fa.reset()
    assert not fa.active and fa.T == SP.T_sync


def test_a_launch_behind_its_schedule_starts_it_where_the_slip_closes_fast():
    """A heavy car: the slip still 30 rad/s 0.6 s before t_lock, but closing at 150 rad/s²: at that rate
    gone within T_sync_max, so the approach takes over there with T = slip / rate."""
    fa = FinalApproach(PRM)
    ts0 = SP.t_lock - 0.6
    slip = [30.0 - 150.0 * TS * k for k in range(19)]
    on = [fa.update(ts0 + k * TS, _m(ts0 + k * TS, 150.0 + s, 150.0)) for k, s in enumerate(slip)]
    k_on = on.index(True)
    assert slip[k_on] < 150.0 * SP.T_sync_max and not any(on[:k_on])
    assert fa.T == pytest.approx(min(max((slip[k_on] + EPS) / 150.0, SP.T_sync), SP.T_sync_max), rel=1e-6)


def test_the_plan_closes_the_slip_towards_minus_eps_and_from_below_towards_plus_eps():
    """From the slip at the start, exponentially with T towards -eps (+eps for a negative slip: the clutch
    ahead of the engine), crossing zero at eps/T: no lurch."""
    for s0, target in ((1.0, -EPS), (-1.0, EPS)):
        fa = FinalApproach(PRM)
        ts0 = fa.t_final
        if s0 > 0:  # a steady slip above the set points' is due at t_final; a negative one at once
            assert not fa.update(ts0 - TS, _m(ts0 - TS, 180.0 + s0, 180.0))
        assert fa.update(ts0, _m(ts0, 180.0 + s0, 180.0)) and fa.T == SP.T_sync_max
        for k in range(30):
            slip, rate = fa.plan(ts0 + k * TS)
            assert slip == pytest.approx(target + (s0 - target) * math.exp(-k * TS / fa.T))
            assert rate == pytest.approx(-(slip - target) / fa.T)
    fa.T, fa._target, fa._s0 = 0.05, -EPS, EPS  # at zero slip the plan closes at eps/T
    assert fa.plan(fa._t0)[1] == pytest.approx(-EPS / 0.05)


@pytest.mark.parametrize("late", [False, True])
@pytest.mark.parametrize("J_true, T_fc_true", [(0.2, 90.0), (0.24, 60.0), (0.16, 130.0)])
def test_the_engine_law_follows_the_plan_whatever_the_clutch_torque_and_the_engine_inertia(J_true, T_fc_true, late):
    """An engine shaft J_true dω_e/dt = T_e − b_e ω_e − T_fc with a clutch torque the law is never told and an
    inertia 20 % off its model, the car accelerating at 20 rad/s² at the clutch, the ECM's torque report either
    the one that acts over the next step (the lockstep bench) or the one that acted over the last (``late``: an
    ECM that reports after the fact, a real-time skew): the slip closes along the plan and crosses eps_lock at
    a slip rate near 2 eps/T (late: the loop stays stable, the crossing is slower than the plan's)."""
    fa = FinalApproach(PRM)
    b_e, a_c = PRM.model.b_e, 20.0
    we, wc, te, t = 185.0, 183.0, T_fc_true + b_e * 185.0 + J_true * 30.0, 2.0
    for k in range(3):  # the history the law measures from (the engine accelerating at 30 rad/s²)
        fa.update(t, _m(t, we, wc, te))
        we, wc, t = we + 30.0 * TS, wc + a_c * TS, t + TS
    fa.active, fa.T, fa._t0, fa._target, fa._s0 = True, 0.08, t, -EPS, (we - wc) + EPS
    slips = []
    acted = te
    for k in range(200):  # the ECM gives the request from the next step on
        shown = acted if late else te
        fa.update(t, _m(t, we, wc, shown))
        request = fa.engine_torque(t, _m(t, we, wc, shown))
        we += TS * (te - b_e * we - T_fc_true) / J_true
        wc += TS * a_c
        t, acted, te = t + TS, te, request
        slips.append(we - wc)
        if abs(we - wc) < EPS:
            break
    assert abs(slips[-1]) < EPS, "never reached eps_lock"
    rates = np.diff(slips) / TS
    if late:  # the balance errs by the last steps' change of T_e: a slower, stable approach, crossing at < 15 rad/s²
        assert -15.0 < rates[-1] < 0.0
    else:  # crosses at the plan's rate, not tens of rad/s²
        assert rates[-1] == pytest.approx(-2 * EPS / fa.T, abs=1.5)
    assert np.all(np.array(slips[5:]) > -EPS)  # no overshoot past the lock-up threshold
    assert math.isfinite(request)
