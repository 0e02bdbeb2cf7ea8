"""The TCU's thermal observer (eq. (5) of [P19]) against an independent fine-step integration."""
from __future__ import annotations

import math

import numpy as np
import pytest

from tcu.control.thermal_observer import ThermalObserver
from tcu.params import load_tcu_params

A = load_tcu_params().observer


def _rhs(th, beta, P):
    """Eq. (5) as written in parameters.md §1.5, independently of the observer's matrices."""
    tb, tcm, tfs = th
    return np.array([
        A.alpha_1 * beta * (tcm - tb) - A.alpha_2 * (2 - beta) * (tb - A.theta_h) + A.alpha_3 * P / 2,
        -A.alpha_4 * beta * (tcm - tb) - A.alpha_5 * (1 - beta) * (tcm - A.theta_h)
        - A.alpha_6 * beta * (tcm - tfs) + A.alpha_7 * P / 2,
        A.alpha_8 * (tcm - tfs) - A.alpha_9 * (1 - beta) * (tfs - A.theta_h),
    ])


def _rk4(th, beta, P, dt, h=1e-4):
    n = max(1, int(round(dt / h)))
    h = dt / n
    for _ in range(n):
        k1 = _rhs(th, beta, P)
        k2 = _rhs(th + h / 2 * k1, beta, P)
        k3 = _rhs(th + h / 2 * k2, beta, P)
        k4 = _rhs(th + h * k3, beta, P)
        th = th + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return th


def _launch_history(dts):
    """(dt, T_fc_ref, omega_e, omega_c, clamped) per step: open, slipping launch, locked, open."""
    t, out = 0.0, []
    for dt in dts:
        if t < 0.3:
            row = (0.0, 85.0, 0.0, False)
        elif t < 2.7:
            tau = (t - 0.3) / 2.4
            w_c = 180 * (3 * tau**2 - 2 * tau**3)
            w_e = w_c + 85 * (1 - 3 * tau**2 + 2 * tau**3) + 800 * tau**2 * (1 - tau) ** 2
            row = (60.0 + 80.0 * math.sin(math.pi * tau), w_e, w_c, True)
        elif t < 3.5:
            row = (400.0, 180.0, 180.0, True)  # locked: clamped, no slip
        else:
            row = (0.0, 90.0, 0.0, False)
        out.append((dt, *row))
        t += dt
    return out


@pytest.mark.parametrize("theta_0", [40.0, 190.0, 210.0])
def test_matches_fine_step_rk4_of_eq5_within_0_01_degC(theta_0):
    obs = ThermalObserver(A, theta_0)
    ref = np.full(3, theta_0)
    hist = _launch_history([0.01] * 420)
    worst = 0.0
    for dt, T_fc, we, wc, clamped in hist:
        est = obs.update(dt, T_fc, we, wc, clamped)
        ref = _rk4(ref, 1 if clamped else 0, T_fc * abs(we - wc) if clamped else 0.0, dt)
        worst = max(worst, float(np.max(np.abs(np.array(obs.state) - ref))))
        assert est == obs.theta_cm
    assert worst < 0.01
    assert obs.theta_cm - theta_0 > 10.0  # the launch did heat the clutch (the test is not vacuous)


def test_exact_for_jittering_steps():
    rng = np.random.default_rng(3)
    dts = list(rng.uniform(0.005, 0.015, 300))
    obs = ThermalObserver(A, (200.0, 205.0, 195.0))
    ref = np.array([200.0, 205.0, 195.0])
    for dt, T_fc, we, wc, clamped in _launch_history(dts):
        obs.update(dt, T_fc, we, wc, clamped)
        ref = _rk4(ref, 1 if clamped else 0, T_fc * abs(we - wc) if clamped else 0.0, dt)
    np.testing.assert_allclose(obs.state, ref, atol=0.01)


def test_open_clutch_ignores_torque_and_bad_inputs_never_make_nan():
    obs = ThermalObserver(A, 200.0)
    ref = _rk4(np.full(3, 200.0), 0, 0.0, 0.01)
    obs.update(0.01, 300.0, 200.0, 0.0, clamped=False)  # commanded open: no slip power
    np.testing.assert_allclose(obs.state, ref, atol=1e-9)
    before = obs.state
    assert obs.update(0.0, 100.0, 200.0, 0.0, True) == before[1]  # no time, no change
    assert obs.update(float("nan"), 100.0, 200.0, 0.0, True) == before[1]
    obs.update(0.01, float("nan"), 200.0, 0.0, True)
    obs.update(0.01, 100.0, float("inf"), 0.0, True)
    assert all(math.isfinite(x) for x in obs.state)
    obs.update(0.01, -50.0, 200.0, 0.0, True)  # negative torque is no power
    assert obs.theta_cm < before[1]


def test_state_is_read_only():
    obs = ThermalObserver(A, 190.0)
    st = obs.state
    assert st == (190.0, 190.0, 190.0)
    with pytest.raises(AttributeError):
        obs.state = (0.0, 0.0, 0.0)  # type: ignore[misc]
    with pytest.raises(AttributeError):
        obs.theta_cm = 0.0  # type: ignore[misc]
    with pytest.raises(ValueError):
        ThermalObserver(A, float("nan"))
