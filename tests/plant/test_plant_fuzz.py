"""Random actuator sequences: the plant stays physical: finite, E_sl grows, eq (3)'s road load and eq (4)'s
clutch torque as parameters.md writes them (computed here by hand, not by the plant's code)."""
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ecu_emulators.plant import PlantInputs, VehiclePlant, load_plant_params
from ecu_emulators.scenario import get_scenario

P = load_plant_params()
M, G, R_W, F_ROLL = 1600.0, 9.81, 0.31, 0.012  # parameters.md section 2 / vehicle.toml
R1RD = 3.8 * 3.9
R2RD = P.driveline.r_2 * 3.9  # r_2 is [C] (parameters.md §2 had 1.7): the file's value


def grade_roll(slope_deg: float) -> float:
    """Eq (3) without drag and brake, m g R_w (sin phi + f cos phi), N m."""
    phi = math.radians(slope_deg)
    return M * G * R_W * (math.sin(phi) + F_ROLL * math.cos(phi))


def eq4_capacity(x_to: float, theta_cm: float, theta_fs: float, omega_sl: float) -> float:
    """Eq (4) with the sub-models of parameters.md 1.4, written out: n mu(v_s, p, theta_cm) R_m F_fc."""
    x_pp = (9.5 - min(max(x_to, 0.0), 9.5)) / 4.5
    delta = max(0.0, x_pp - 1.0 + 2e-4 * (theta_fs - 20.0))
    if delta <= 0.0:
        return 0.0
    F = min((1.0 - 5e-4 * (theta_fs - 20.0)) * 6100.0 * math.expm1(3.0 * delta / 0.8) / math.expm1(3.0), 6100.0)
    p = F / (math.pi * (0.12**2 - 0.08**2)) * 1e-6
    f_th = 1.0 - 5e-4 * max(0.0, theta_cm - 100.0) - 0.35 / (1.0 + math.exp(-(theta_cm - 300.0) / 20.0))
    mu = 0.36 * (1.0 - 0.15 * math.exp(-0.1 * abs(omega_sl) / 1.0)) * (1.0 - 0.3 * (p - 0.15)) * f_th
    return 2.0 * mu * 0.1 * F
SCENARIOS = {name: get_scenario(name) for name in ("paper-1", "paper-2", "flat")}

inputs = st.builds(
    PlantInputs,
    T_e=st.floats(-82.0, 334.0),
    x_to_mm=st.one_of(st.floats(0.0, 9.5), st.sampled_from([0.0, 4.9, 5.0, 5.1, 9.5])),
    T_m=st.floats(0.0, 140.0),
)


@settings(max_examples=60, deadline=None)
@given(name=st.sampled_from(sorted(SCENARIOS)), seq=st.lists(st.tuples(inputs, st.integers(1, 40)), min_size=1, max_size=12))
def test_plant_stays_physical(name, seq):
    sc = SCENARIOS[name]
    plant = VehiclePlant(P, sc)
    E = 0.0
    for u, n in seq:
        for _ in range(n):
            o = plant.step(0.01, u)
            assert all(math.isfinite(x) for x in (o.omega_e, o.omega_w, o.T_fc, o.theta_cm, o.theta_b, o.theta_fs, o.T_w))
            assert o.E_sl >= E - 1e-6
            E = o.E_sl
            assert o.omega_c == pytest.approx(R1RD * o.omega_w, rel=1e-12, abs=1e-12)
            if o.omega_w > 0.0:  # moving: eq (3) is grade, rolling and drag, no brake
                assert o.T_brake == 0.0 and o.T_w >= grade_roll(sc.slope_deg) - 1e-9
            else:  # at rest: the hill holder of parameters.md 1.3 reacts what the drive does not carry
                T_drive = R1RD * o.T_fc + R2RD * u.T_m
                if o.brake_pedal_pct > 0.0 or T_drive <= grade_roll(sc.slope_deg):
                    assert o.T_w == pytest.approx(T_drive, abs=1e-6)  # held: no net torque at the wheels
                else:
                    assert o.T_brake == 0.0  # released: the car starts to move
            if o.locked:
                assert o.omega_sl == 0.0 and o.P_sl == 0.0 and o.omega_e == o.omega_c
            # eq (4): the capacity at the state and the bearing position the plant integrated with
            assert o.T_fc_capacity == pytest.approx(eq4_capacity(u.x_to_mm, o.theta_cm, o.theta_fs, o.omega_sl),
                                                    rel=1e-9, abs=1e-9)
