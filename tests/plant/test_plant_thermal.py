"""Clutch thermal model, eq (5) of [P19], and the energy bookkeeping of the plant."""
import dataclasses

import pytest

from ecu_emulators.plant import PlantInputs, VehiclePlant, load_plant_params
from ecu_emulators.plant.thermal import thermal_derivatives
from ecu_emulators.scenario import get_scenario

P = load_plant_params()
TP = P.thermal


# the test's own integrator of eq (5) and heat account, independent of the plant's inline Heun steps
def thermal_step(
    theta: tuple[float, float, float],
    P_sl: float,
    beta: float,
    theta_h: float,
    dt: float,
    tp,
    P_sl_end: float | None = None,
) -> tuple[float, float, float]:
    """One Heun (explicit trapezoidal) step of eq (5) of [P19] over dt seconds.

    :param theta: (theta_b, theta_cm, theta_fs) at the start, degC.
    :param P_sl: slip power at the start of the step, W.
    :param P_sl_end: slip power at the end of the step, W (defaults to P_sl, i.e. held constant).
    :returns: (theta_b, theta_cm, theta_fs) at the end, degC.
    """
    tb, tc, tf = theta
    P2 = P_sl if P_sl_end is None else P_sl_end
    k1 = thermal_derivatives(tb, tc, tf, P_sl, beta, theta_h, tp)
    k2 = thermal_derivatives(tb + dt * k1[0], tc + dt * k1[1], tf + dt * k1[2], P2, beta, theta_h, tp)
    h = 0.5 * dt
    return tb + h * (k1[0] + k2[0]), tc + h * (k1[1] + k2[1]), tf + h * (k1[2] + k2[2])


def stored_heat(
    theta: tuple[float, float, float], theta_ref: tuple[float, float, float], tp
) -> float:
    """Heat stored in the whole clutch relative to theta_ref, 2 (C_b dtheta_b + C_cm dtheta_cm + C_fs dtheta_fs), J.

    The factor 2 counts both halves (the capacities are per half-clutch).
    """
    return 2.0 * (
        tp.C_b * (theta[0] - theta_ref[0]) + tp.C_cm * (theta[1] - theta_ref[1]) + tp.C_fs * (theta[2] - theta_ref[2])
    )


def test_alpha_ordering_as_in_the_paper():
    rates = {i: getattr(TP, f"alpha_{i}") for i in (1, 2, 4, 5, 6, 8, 9)}
    assert max(rates, key=rates.get) == 4  # "parameter 4 features the highest value"
    assert sorted(rates, key=rates.get, reverse=True)[:2] == [4, 1]  # "1 and 4 have the greatest values"
    assert [k for k in sorted(rates, key=rates.get, reverse=True)] == [4, 1, 8, 9, 6, 5, 2]


def test_alphas_are_a_nearly_conservative_network():
    g_cb, g_cf, share = TP.energy_residuals
    assert abs(g_cb) < 0.05 * 35.0 / 10  # W/K, vs G_cb = 35 W/K
    assert abs(g_cf) < 1e-9 and abs(share) < 1e-9


def test_open_clutch_relaxes_to_ambient():
    theta, th = (210.0, 230.0, 190.0), 40.0
    prev = theta
    for k in range(40000):  # 4000 s at 0.1 s
        theta = thermal_step(theta, 0.0, 0.0, th, 0.1, TP)
        if k % 1000 == 999:
            assert all(abs(a - th) <= abs(b - th) + 1e-9 for a, b in zip(theta, prev))
            prev = theta
    assert theta == pytest.approx((th, th, th), abs=0.1)


def test_open_clutch_in_the_plant_cools_without_slip():
    sc = dataclasses.replace(get_scenario("paper-2"), launch_time_s=100.0)
    plant = VehiclePlant(P, sc)
    theta = (sc.theta_0_C,) * 3
    for _ in range(500):
        o = plant.step(0.01, PlantInputs())
        assert o.P_sl == 0.0 and o.T_fc == 0.0
        for _ in range(10):
            theta = thermal_step(theta, 0.0, 0.0, sc.theta_h_C, 0.001, TP)
    assert o.E_sl == 0.0
    assert all(40.0 < t < 210.0 for t in (o.theta_b, o.theta_cm, o.theta_fs))
    assert (o.theta_b, o.theta_cm, o.theta_fs) == pytest.approx(theta, abs=1e-9)


def test_convection_as_the_paper_describes():
    """Open: convection only, the body's doubled (2 - beta); clamped: conduction only, except the body."""
    th, T = 40.0, 200.0
    d_open = thermal_derivatives(T, T, T, 0.0, 0.0, th, TP)
    assert d_open == pytest.approx((-2 * TP.alpha_2 * (T - th), -TP.alpha_5 * (T - th), -TP.alpha_9 * (T - th)))
    d_clamped = thermal_derivatives(T, T, T, 0.0, 1.0, th, TP)
    assert d_clamped == pytest.approx((-TP.alpha_2 * (T - th), 0.0, 0.0))


def test_slip_power_split_in_halves():
    # beta = 1, all nodes at ambient: the rates are exactly alpha_3 P/2 and alpha_7 P/2
    d_b, d_cm, d_fs = thermal_derivatives(100.0, 100.0, 100.0, 10000.0, 1.0, 100.0, TP)
    assert d_b == pytest.approx(TP.alpha_3 * 5000.0) and d_cm == pytest.approx(TP.alpha_7 * 5000.0)
    assert d_fs == 0.0


def test_energy_heat_stored_equals_slip_energy():
    """Convection off: 2 sum C_i dtheta_i (both halves) equals E_sl = int T_fc omega_sl dt within 1 %."""
    tp = dataclasses.replace(TP, alpha_2=0.0, alpha_5=0.0, alpha_9=0.0)
    params = dataclasses.replace(P, thermal=tp)
    sc = get_scenario("paper-1")
    plant = VehiclePlant(params, sc)
    theta0 = (sc.theta_0_C,) * 3
    while plant.t < sc.launch_time_s - 1e-9:
        plant.step(0.01, PlantInputs(T_e=10.0, x_to_mm=9.5))
    u = PlantInputs(T_e=130.0, x_to_mm=3.4)
    for _ in range(200):
        o = plant.step(0.01, u)
        if o.locked:
            break
    assert o.E_sl > 10e3  # a real launch's worth of heat
    stored = stored_heat((o.theta_b, o.theta_cm, o.theta_fs), theta0, tp)
    assert stored == pytest.approx(o.E_sl, rel=0.01)
    # the thermal input and E_sl use the same trapezoidal samples of P: the discrete balance is tight
    assert stored == pytest.approx(o.E_sl, rel=1e-3)
    assert o.theta_cm - sc.theta_0_C > 10.0


def test_clamped_network_conserves_energy_pointwise():
    """beta = 1, no convection: d/dt sum C_i theta_i = P/2 per half for any temperatures."""
    tp = dataclasses.replace(TP, alpha_2=0.0, alpha_5=0.0, alpha_9=0.0)
    for theta, P_sl in (((150.0, 260.0, 190.0), 0.0), ((200.0, 230.0, 240.0), 40e3), ((90.0, 95.0, 60.0), 5e3)):
        d = thermal_derivatives(*theta, P_sl, 1.0, 40.0, tp)
        dE = tp.C_b * d[0] + tp.C_cm * d[1] + tp.C_fs * d[2]
        # tolerance: the alpha_1 C_b - alpha_4 C_cm mismatch of the stored set (0.04 W/K)
        assert dE == pytest.approx(0.5 * P_sl, abs=0.05 * abs(theta[1] - theta[0]) + 1e-9)
        # heat flows from hot to cold: the hottest node cools when there is no slip power
        if P_sl == 0.0:
            assert d[theta.index(max(theta))] < 0.0
