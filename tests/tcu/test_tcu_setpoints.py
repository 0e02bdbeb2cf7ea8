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
