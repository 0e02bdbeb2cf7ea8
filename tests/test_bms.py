"""The 48 V pack and its BMS (ecu_emulators/bms/model.py) against values computed by hand from the shipped
``[bms]`` (12 NMC cells, 10 Ah, R_25 = 25 mOhm, B_R = 3500 K, limits 300/200 A, SOC window 20-85 %)."""
from __future__ import annotations

import dataclasses

import pytest

from ecu_emulators.bms.model import Battery
from ecu_emulators.params import load_vehicle

P = load_vehicle().bms


def test_the_shipped_pack_is_the_one_computed_by_hand():
    assert (P.n_s, P.Q_Ah, P.R_25, P.B_R, P.I_dis_max, P.I_chg_max, P.soc_min, P.soc_max) == \
        (12, 10.0, 0.025, 3500.0, 300.0, 200.0, 20.0, 85.0)


def test_ocv_is_the_cell_table_times_the_cells_linear_between_its_points():
    b = Battery(P, 70.0, 25.0)
    assert b.ocv() == pytest.approx(12 * 3.90)  # a point of the table: 46.80 V
    assert b.ocv(25.0) == pytest.approx(43.02)  # 12 x (3.55 + 0.5 x (3.62 - 3.55))
    assert b.ocv(0.0) == pytest.approx(36.0) and b.ocv(100.0) == pytest.approx(50.4)  # the 36.0-50.4 V
    assert b.voltage(100.0) == pytest.approx(46.8 - 100 * 0.025)  # OCV - I R_i: 44.30 V


def test_internal_resistance_rises_at_low_temperature_arrhenius():
    b = Battery(P, 70.0, 25.0)
    assert b.R_i() == pytest.approx(0.025)
    # 0.025 exp(3500 (1/263.15 - 1/298.15)) = 0.11913 ohm; at 0 degC 0.07321; at 40 degC 0.01425
    assert b.R_i(-10.0) == pytest.approx(0.11913, rel=1e-4)
    assert b.R_i(0.0) == pytest.approx(0.07321, rel=1e-4)
    assert b.R_i(40.0) == pytest.approx(0.01425, rel=1e-3)


@pytest.mark.parametrize("soc,theta,dis,chg", [
    (70.0, 25.0, 300.0, 144.0),     # discharge: the 300 A limit; charge: (50.4 - 46.8) / 0.025 = 144 A
    (22.0, 25.0, 120.0, 200.0),     # 2 % into the 5 % band above 20 %: 0.4 x 300
    (19.0, 25.0, 0.0, 200.0),       # below the window: no discharge
    (84.0, 25.0, 300.0, 40.0),      # 1 % below 85 %: 0.2 x 200
    # cold: 2/3 of each at -10 degC (0 at -30, full at 0), and the cell window through R_i(-10 degC) = 0.11913:
    # discharge (43.02 - 36) / 0.11913 = 58.93 A, charge (50.4 - 43.02) / 0.11913 = 61.95 A
    (25.0, -10.0, 58.93, 61.95),
    (70.0, 50.0, 200.0, 133.33),    # hot: 2/3 of each at 50 degC (full at 45, 0 at 60); R_i is 10 mOhm there
])
def test_current_limits_from_soc_temperature_and_the_cell_window(soc, theta, dis, chg):
    b = Battery(P, soc, theta)
    got = b.limits()
    assert got == pytest.approx((dis, chg), abs=0.01)


def test_coulomb_counting_terminal_voltage_heat_and_energy_at_100_A():
    b = Battery(P, 70.0, 25.0)
    v0 = b.voltage(100.0)
    for _ in range(3600):  # 36 s at 100 A, 10 ms steps
        b.step(0.01, 100.0)
    assert b.out.soc_pct == pytest.approx(60.0, abs=1e-9)  # 100 A x 36 s / (3600 x 10 Ah) = 10 %
    assert v0 == pytest.approx(44.3)
    # Joule heat 100^2 x R_i (falls from 25 mOhm as it warms), cooled at 2 W/K: about 3 K (adiabatic: 250 W x
    # 36 s / 3000 J/K = 3.0 K); the end voltage at 60 %: 12 x 3.82 - 100 x R_i(28 degC)
    assert 2.7 < b.out.theta - 25.0 < 3.0
    assert b.out.V == pytest.approx(45.84 - 100 * b.R_i(), abs=1e-6)
    # energy: the mean OCV 12 x (3.90 + 3.82) / 2 = 46.32 V, less 100 A x ~24 mOhm: 43.9 V x 100 A x 36 s
    assert b.E_net == pytest.approx(43.9 * 100 * 36, rel=0.005) and b.E_out == b.E_net
    assert b.Q_net == pytest.approx(3600.0)


def test_a_load_beyond_the_limits_is_a_latched_fault_with_no_current_allowed():
    b = Battery(P, 70.0, 25.0)
    b.step(0.01, 600.0)  # 46.8 - 600 x 0.025 = 31.8 V: 2.65 V a cell, below 3.0 - 0.1
    assert b.out.fault and b.out.V == pytest.approx(31.8, abs=0.05) and b.limits() == (0.0, 0.0)  # after the step
    b.step(0.01, 0.0)
    assert b.out.fault  # latched
    hot = Battery(dataclasses.replace(P), 70.0, 61.0)
    hot.step(0.01, 0.0)
    assert hot.out.fault  # above theta_max
