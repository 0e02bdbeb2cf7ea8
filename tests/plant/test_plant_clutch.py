"""Clutch torque transmissibility, eq (4) of [P19], against parameters.md §1.4."""

import pytest

from ecu_emulators.plant import clutch as cl
from ecu_emulators.plant import load_plant_params

CP = load_plant_params().clutch
R_M = 0.100


def x_to_at_gap(gap_mm: float) -> float:
    """Bearing travel at which x_pp - g0 = gap_mm (nominal kinematics, no thermal growth)."""
    return CP.x_stroke - CP.i_lev * (CP.g_0 + gap_mm)


def kiss_point_mm(theta_fs: float) -> float:
    """parameters.md 1.4 by hand: x_to = x_stroke - i_lev (g_0 - k_th (theta_fs - 20)), 9.5 - 4.5 x 1.0 at 20 degC."""
    return 9.5 - 4.5 * (1.0 - 2e-4 * (theta_fs - 20.0))


def test_kiss_point_near_5mm_at_20C():
    assert kiss_point_mm(20.0) == pytest.approx(5.0, abs=1e-12)
    assert cl.clamp_force(5.0 + 1e-9, 20.0, CP) == 0.0 and cl.clamp_force(5.0 - 1e-3, 20.0, CP) > 0.0
    for omega_sl in (0.0, 10.0, 100.0):
        assert cl.torque_capacity(omega_sl, 5.01, 20.0, 20.0, CP) == 0.0
        assert cl.torque_capacity(omega_sl, 6.0, 20.0, 20.0, CP) == 0.0
        assert cl.torque_capacity(omega_sl, 9.5, 20.0, 20.0, CP) == 0.0
        assert cl.torque_capacity(omega_sl, 4.99, 20.0, 20.0, CP) > 0.0
        assert cl.torque_capacity(omega_sl, 4.5, 20.0, 20.0, CP) > 1.0


def test_capacity_monotone_in_engagement():
    xs = [9.5 - 0.05 * k for k in range(191)]  # 9.5 mm (released) down to 0 mm (rest, engaged)
    for theta in (20.0, 190.0, 250.0):
        caps = [cl.torque_capacity(10.0, x, theta, theta, CP) for x in xs]
        assert all(b >= a for a, b in zip(caps, caps[1:]))
        # strictly increasing between the kiss point and full cushion compression (x_to ~ 1.4 mm)
        active = [c for x, c in zip(xs, caps) if 1.5 < x < kiss_point_mm(theta) - 0.05]
        assert len(active) > 30 and all(b > a for a, b in zip(active, active[1:]))


def test_fully_engaged_capacity_about_400_Nm():
    # n mu R_m F_max with mu ~ 0.332 (v_s ~ 1 m/s) is the ~405 N m of parameters.md / [P19] eq (8)
    cap = cl.torque_capacity(1.0 / R_M, 0.0, 20.0, 20.0, CP)
    assert cap == pytest.approx(405.0, rel=0.01)
    assert cl.clamp_force(0.0, 20.0, CP) == pytest.approx(CP.F_max)
    # the whole sliding-speed range stays within about 10 % of 400 N m
    for v_s in (0.0, 0.5, 2.0, 10.0):
        assert 360.0 < cl.torque_capacity(v_s / R_M, 0.0, 20.0, 20.0, CP) < 430.0


def test_cushion_spring_curve_table():
    table = {0.0: 0, 0.1: 145, 0.2: 357, 0.3: 665, 0.4: 1113, 0.5: 1765, 0.6: 2713, 0.7: 4093, 0.8: 6100}
    for delta, F in table.items():
        assert cl.cushion_spring_force_20(delta, CP) == pytest.approx(F, abs=1.0)


@pytest.mark.parametrize(
    "theta_fs, forces",
    [
        (20.0, [0, 145, 357, 1113, 2713, 5002]),
        (190.0, [40, 191, 411, 1196, 2860, 5239]),
        (250.0, [53, 206, 429, 1223, 2906, 5314]),
    ],
)
def test_clamp_force_table_with_thermal_shift(theta_fs, forces):
    for gap, F in zip((0.0, 0.1, 0.2, 0.4, 0.6, 0.75), forces):
        assert cl.clamp_force(x_to_at_gap(gap), theta_fs, CP) == pytest.approx(F, abs=1.0)


def test_hot_cushion_spring_contacts_earlier():
    x_kiss20 = x_to_at_gap(0.0)
    assert cl.clamp_force(x_kiss20, 20.0, CP) == 0.0
    assert cl.clamp_force(x_kiss20, 190.0, CP) == pytest.approx(40.0, abs=1.0)
    # kiss point moves ~0.034 mm at the plate, ~0.15 mm at the bearing, towards larger x_to
    assert kiss_point_mm(190.0) - 5.0 == pytest.approx(0.153, abs=0.002)
    x_kiss190 = kiss_point_mm(190.0)
    assert cl.clamp_force(x_kiss190 + 1e-6, 190.0, CP) == 0.0 < cl.clamp_force(x_kiss190 - 1e-3, 190.0, CP)
    assert cl.torque_capacity(10.0, 5.1, 190.0, 190.0, CP) > 0.0
    assert cl.torque_capacity(10.0, 5.1, 20.0, 20.0, CP) == 0.0


MU_TABLE = {
    20.0: [0.311, 0.332, 0.345, 0.358, 0.365, 0.365],
    100.0: [0.311, 0.332, 0.345, 0.358, 0.365, 0.365],
    190.0: [0.296, 0.317, 0.329, 0.341, 0.348, 0.348],
    210.0: [0.292, 0.313, 0.325, 0.337, 0.344, 0.344],
    250.0: [0.279, 0.298, 0.310, 0.322, 0.328, 0.328],
    300.0: [0.225, 0.241, 0.250, 0.260, 0.265, 0.265],
    350.0: [0.171, 0.183, 0.190, 0.197, 0.201, 0.202],
}


@pytest.mark.parametrize("theta", sorted(MU_TABLE))
def test_mu_table(theta):
    for v_s, mu in zip((0.0, 0.5, 1.0, 2.0, 5.0, 10.0), MU_TABLE[theta]):
        assert cl.friction_coefficient(v_s, 0.10, theta, CP) == pytest.approx(mu, abs=0.002)


def test_mu_pressure_effect_and_symmetry():
    mus = [cl.friction_coefficient(10.0, p, 200.0, CP) for p in (0.05, 0.15, 0.25)]
    assert mus == pytest.approx([0.351, 0.341, 0.331], abs=0.002)
    assert cl.friction_coefficient(-3.0, 0.1, 150.0, CP) == cl.friction_coefficient(3.0, 0.1, 150.0, CP)


def test_capacity_is_eq4_by_hand_from_the_parameters_md_tables():
    """Eq (4) at one point, computed by hand from parameters.md section 1.4's tables and formulas:
    at theta_fs = 190 degC and x_pp - g_0 = 0.6 mm (x_to = 9.5 - 4.5 x 1.6 = 2.3 mm) the table gives
    F_fc = 2860 N; p = 2860 N / pi (0.12^2 - 0.08^2) m^2 = 0.1138 MPa; at v_s = 10 m/s, theta_cm = 190:
    mu = 0.36 (1 - 0.15 e^-10)(1 - 0.3 (0.1138 - 0.15))(1 - 5e-4 x 90 - 0.35/(1 + e^5.5)) = 0.3470,
    T_fc = n mu R_m F = 2 x 0.3470 x 0.1 x 2860 = 198.5 N m."""
    assert cl.clamp_force(2.3, 190.0, CP) == pytest.approx(2860.0, abs=1.0)
    assert cl.torque_capacity(10.0 / R_M, 2.3, 190.0, 190.0, CP) == pytest.approx(198.5, abs=0.2)
    # static (v_s = 0): mu drops by the factor (1 - a_v) = 0.85
    assert cl.torque_capacity(0.0, 2.3, 190.0, 190.0, CP) == pytest.approx(198.5 * 0.85, abs=0.2)
