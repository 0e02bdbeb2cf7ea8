"""Engine-map and clutch-model inversions of the TCU ([P19] Fig. 3; parameters.md §1.4, §1.6)."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tcu.control.inversions import ClutchModelInverse, EngineMapInverse
from tcu.params import load_tcu_params

PRM = load_tcu_params()
ENG = EngineMapInverse(PRM.engine_map)
CL = ClutchModelInverse(PRM.clutch_model)


@settings(max_examples=300, deadline=None)
@given(pedal=st.floats(0.0, 100.0), omega=st.floats(60.0, 550.0))
def test_engine_map_round_trip(pedal, omega):
    T = ENG.torque(pedal, omega)
    assert ENG.pedal(T, omega) == pytest.approx(pedal, abs=1e-9)


def test_engine_map_matches_its_table_and_the_paper_limits():
    em = PRM.engine_map
    for w, t_fl in zip(em.omega_fl, em.T_fl):
        assert ENG.torque(100.0, w) == pytest.approx(t_fl)
        assert ENG.torque(0.0, w) == pytest.approx(-(em.T0_c0 + em.T0_c2 * w * w))
    assert ENG.torque(0.0, 500.0) == pytest.approx(PRM.limits.T_e_min, abs=0.5)  # [P19] -82 N m
    assert max(em.T_fl) == pytest.approx(PRM.limits.T_e_max)  # [P19] 334 N m
    # between breakpoints the full-load curve is linear
    assert ENG.torque(100.0, 92.5) == pytest.approx(175.0)


def test_engine_inverse_clips_to_0_100_percent():
    assert ENG.pedal(1000.0, 200.0) == 100.0
    assert ENG.pedal(-1000.0, 200.0) == 0.0
    assert ENG.pedal(float("nan"), 200.0) == 0.0
    grid = np.linspace(-100, 400, 101)
    pedals = [ENG.pedal(t, 150.0) for t in grid]
    assert all(0.0 <= p <= 100.0 for p in pedals) and np.all(np.diff(pedals) >= 0)


def test_clutch_inverse_kiss_point_range_and_monotonicity():
    assert CL.x_kiss_mm == pytest.approx(5.0) and CL.x_open_mm == pytest.approx(9.5)
    assert CL.position(0.0) == pytest.approx(5.0)
    assert CL.position(-10.0) == pytest.approx(5.0)
    assert CL.position(float("nan")) == pytest.approx(5.0)
    grid = np.linspace(0.01, CL.T_capacity, 500)
    x = np.array([CL.position(t) for t in grid])
    assert np.all(np.diff(x) < 0)  # strictly decreasing up to full compression
    assert np.all((x >= 0.0) & (x <= 9.5))
    beyond = [CL.position(t) for t in np.linspace(CL.T_capacity, 2 * CL.T_capacity, 20)]
    assert np.all(np.diff(beyond) == 0.0)  # the clamp load saturates at F_max
    assert CL.position(1e6) == pytest.approx(CL.x_full_clamp_mm) == pytest.approx(1.4)
    assert CL.T_capacity >= PRM.limits.T_fc_max  # eq (8) is reachable by the nominal clutch


@settings(max_examples=200, deadline=None)
@given(T=st.floats(0.01, 400.0))
def test_clutch_round_trip_torque_position_torque(T):
    assert CL.torque(CL.position(T)) == pytest.approx(T, rel=1e-9)


def test_clutch_forward_model_values_of_parameters_md():
    # F_cs20 table of parameters.md §1.4 at delta = 0.4 mm: 1113 N
    x = 9.5 - 4.5 * (1.0 + 0.4)
    assert CL.torque(x) == pytest.approx(2 * 0.33 * 0.1 * 1113, rel=2e-3)
    assert CL.torque(CL.x_kiss_mm) == 0.0 and CL.torque(9.5) == 0.0
    assert CL.torque(0.0) == pytest.approx(CL.T_capacity)
