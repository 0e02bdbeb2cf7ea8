"""Launch set points of parameters.md §3."""
from __future__ import annotations

import numpy as np
import pytest

from tcu.control.setpoints import setpoints
from tcu.params import load_tcu_params

SP = load_tcu_params().setpoints


def test_end_points_and_no_lurch():
    we, wc = setpoints(np.array([0.0, SP.t_lock]), SP)
    assert we[0] == pytest.approx(SP.omega_idle) and wc[0] == 0.0
    assert we[1] == pytest.approx(SP.omega_lock) and wc[1] == pytest.approx(SP.omega_lock)
    h = 1e-5  # slip and slip rate vanish at t_lock: equal accelerations at lock-up
    we2, wc2 = setpoints(np.array([SP.t_lock - h, SP.t_lock - 2 * h]), SP)
    slip = we2 - wc2
    assert slip[0] < 1e-6 and abs(slip[0] - slip[1]) / h < 1e-2  # rad/s^2, vs ~100 mid-launch
    we3, wc3 = setpoints(np.array([SP.t_lock + 0.1, 100.0, -1.0]), SP)
    np.testing.assert_allclose(we3[:2], SP.omega_lock)
    np.testing.assert_allclose(wc3[:2], SP.omega_lock)
    assert we3[2] == pytest.approx(SP.omega_idle) and wc3[2] == 0.0


def test_sample_values_of_parameters_md():
    t = np.array([0.4, 0.8, 1.2, 1.6, 2.0, 2.4])
    we, wc = setpoints(t, SP)
    np.testing.assert_allclose(we, [105, 143, 176, 193, 192, 182], atol=1.0)
    np.testing.assert_allclose(wc, [11, 41, 80, 121, 156, 177], atol=1.0)


def test_shape_monotone_clutch_and_no_kill():
    t = np.linspace(-0.5, 4.0, 901)
    we, wc = setpoints(t, SP)
    assert we.shape == wc.shape == t.shape
    assert np.all(np.diff(wc) >= 0)
    assert np.all(we >= 80.0) and np.all(we >= wc - 1e-9)
    assert np.shape(setpoints(1.0, SP)[0]) == ()


def _table(n: int = 25, eps: float = 0.06):
    from tcu.control.setpoints import SetpointTable
    return SetpointTable(SP, 0.01, n, eps)


def test_final_approach_starts_where_the_set_points_close_faster_than_the_exponential():
    """Slip ≈ K (t_lock − t)² closes faster than e^(−t/T_sync) once t_lock − t < 2 T_sync."""
    tab = _table()
    assert tab.t_final == pytest.approx(SP.t_lock - 2 * SP.T_sync, abs=0.011)
    we, wc = setpoints(tab.t_final, SP)
    assert tab.slip_final == pytest.approx(float(we - wc), abs=1e-9)
    for k in range(int(round(tab.t_final / 0.01))):  # on the set points all along: no final approach yet
        we, wc = setpoints(k * 0.01, SP)
        r_e, r_c = tab.window(k * 0.01, float(we), float(wc))
        assert not tab.final and r_e[0] == pytest.approx(float(we))
    tab.window(tab.t_final, 180.0, 178.0)
    assert tab.final


def test_final_approach_replans_from_the_measured_speeds():
    """The clutch reference keeps the set points' increments from the measured clutch speed; the slip
    decays as e^(−t/T_sync) from the measured slip towards −eps_lock."""
    eps = 0.06
    tab = _table(eps=eps)
    ts = tab.t_final + 0.02
    we, wc = 179.0, 176.5  # lagging the set points (a slip larger than planned)
    r_e, r_c = tab.window(ts, we, wc)
    _, wc_ref = setpoints(ts + np.arange(26) * 0.01, SP)
    np.testing.assert_allclose(r_c, wc + wc_ref - wc_ref[0], atol=1e-9)
    j = np.arange(26)
    np.testing.assert_allclose(r_e - r_c, (we - wc + eps) * np.exp(-j * 0.01 / SP.T_sync) - eps, atol=1e-9)
    assert r_e[0] == pytest.approx(we)  # no error at the present step: the lag is not closed in one go


def test_final_approach_starts_early_when_the_slip_is_already_small():
    tab = _table()
    ts = tab.t_final - 0.2
    we, wc = setpoints(ts, SP)
    tab.window(ts, float(wc) + 2 * tab.slip_final, float(wc))
    assert not tab.final
    tab.window(ts + 0.01, float(wc) + 0.5 * tab.slip_final, float(wc))
    assert tab.final  # latched until reset
    tab.reset()
    assert not tab.final
