"""Driveline eqs (1)-(3) of [P19]: road load, hill holder, lock-up and break-away."""
import dataclasses
import math

import pytest

from ecu_emulators.plant import PlantInputs, VehiclePlant, load_plant_params
from ecu_emulators.plant import clutch as cl
from ecu_emulators.plant.driveline import driveline_constants, merge_speeds, slipping_rates
from ecu_emulators.scenario import get_scenario

P = load_plant_params()
M, G, R_W, F_ROLL = 1600.0, 9.81, 0.31, 0.012
RHO, A, C_X = 1.2, 2.2, 0.32
R1RD = 3.8 * 3.9
R2RD = P.driveline.r_2 * 3.9  # r_2 is [C] (parameters.md §2 had 1.7): the file's value


def eq3(slope_deg: float, v: float) -> float:
    phi = math.radians(slope_deg)
    return M * G * R_W * (math.sin(phi) + F_ROLL * math.cos(phi)) + 0.5 * RHO * A * C_X * v * v * R_W


def launched(scenario="paper-1", **changes) -> VehiclePlant:
    """A plant just after the driver released the brake (t = launch time), clutch open, idling."""
    plant = VehiclePlant(P, dataclasses.replace(get_scenario(scenario), **changes))
    while plant.t < plant.scenario.launch_time_s - 1e-9:
        plant.step(0.01, PlantInputs(T_e=0.0))
    return plant


# ----------------------------------------------------------------------------- road load, eq (3)
#: EM at T_m,max plus a slipping clutch (about 60 N m at the clutch): together above the 902 N m of the
#: 10 deg grade at the wheels (the EM alone, 140 N m x r_2 r_d, is not)
LIFT = PlantInputs(T_e=150.0, x_to_mm=3.3, T_m=140.0)


def test_road_load_at_rest_brake_released_on_10deg():
    plant = launched(slope_deg=10.0)
    assert R2RD * LIFT.T_m < eq3(10.0, 0.0)  # the EM alone would not lift the car
    o = plant.step(0.01, LIFT)
    assert R1RD * o.T_fc + R2RD * LIFT.T_m > eq3(10.0, 0.0)  # with the clutch, the car starts
    assert o.T_brake == 0.0 and o.omega_w > 0.0
    assert o.T_w == pytest.approx(eq3(10.0, o.v_kmh / 3.6), rel=1e-9)
    assert eq3(10.0, 0.0) == pytest.approx(902.4, abs=0.1)
    # pure function at rest, released: d omega_w/dt = (drive - grade - rolling) / J_v
    c = driveline_constants(P, 10.0)
    dwe, dww, T_brake = slipping_rates(100.0, 0.0, 0.0, 70.0, 0.0, False, c)
    assert T_brake == 0.0 and dww == pytest.approx((R1RD * 70.0 - eq3(10.0, 0.0)) / P.J_v)


def test_road_load_at_speed_on_10deg():
    plant = launched(slope_deg=10.0)
    for _ in range(300):
        plant.step(0.01, PlantInputs(T_e=300.0, x_to_mm=0.0, T_m=140.0))
    o = plant.outputs
    assert o.locked and o.v_kmh > 30.0
    v = o.v_kmh / 3.6
    assert o.T_brake == 0.0
    assert o.T_w == pytest.approx(eq3(10.0, v), rel=1e-9)
    assert o.T_w - eq3(10.0, 0.0) > 8.0  # the drag term is really there
    c = driveline_constants(P, 10.0)
    w = 100.0 / 3.6 / R_W
    assert c.k_aero * w * w == pytest.approx(0.5 * RHO * A * C_X * (100 / 3.6) ** 2 * R_W)


# ----------------------------------------------------------------------------- hill holder
def test_hill_holder_holds_on_10deg_then_releases():
    plant = launched(slope_deg=10.0)
    for _ in range(200):  # clutch open, no EM torque: the car must not roll back
        o = plant.step(0.01, PlantInputs())
        assert o.brake_pedal_pct == 0.0 and o.omega_w == 0.0 and o.omega_c == 0.0
        assert o.T_brake == pytest.approx(-eq3(10.0, 0.0), rel=1e-9)  # reacts the grade (pushes uphill)
        assert o.T_w == pytest.approx(0.0, abs=1e-9)
    for _ in range(100):  # drive below the grade: still held, the brake takes the difference
        o = plant.step(0.01, PlantInputs(T_m=100.0))
        assert o.omega_w == 0.0 and o.T_brake == pytest.approx(R2RD * 100.0 - eq3(10.0, 0.0), rel=1e-9)
    for _ in range(100):  # drive above the grade: released, the car climbs
        o = plant.step(0.01, LIFT)
        assert o.T_brake == 0.0 and R1RD * o.T_fc + R2RD * LIFT.T_m > eq3(10.0, 0.0)
    assert o.omega_w > 0.1
    for _ in range(500):  # drive removed: the car stops and stays stopped, never rolls back
        o = plant.step(0.01, PlantInputs())
        assert o.omega_w >= 0.0
    assert o.omega_w == 0.0 and o.T_brake < 0.0


# ----------------------------------------------------------------------------- lock-up, break-away
def run_until_locked(plant, u, max_steps=500):
    prev = plant.outputs
    for _ in range(max_steps):
        o = plant.step(0.01, u)
        if o.locked:
            return prev, o
        prev = o
    raise AssertionError("no lock-up")


def test_lock_up_when_slip_reaches_zero_with_capacity_and_no_slip_power_when_locked():
    plant = launched("flat")  # theta_0 = theta_h = 40 degC
    before, at = run_until_locked(plant, PlantInputs(T_e=20.0, x_to_mm=3.8))
    assert before.omega_sl > 0.0 and not before.locked
    assert at.omega_e == at.omega_c and at.omega_sl == 0.0 and at.P_sl == 0.0
    assert abs(at.T_fc) <= at.T_fc_capacity
    assert at.T_fc_capacity == pytest.approx(cl.torque_capacity(0.0, 3.8, at.theta_cm, at.theta_fs, P.clutch))
    # close the clutch and hold a steady speed in the locked phase
    c = driveline_constants(P, 0.0)
    w = at.omega_w
    T_e_steady = (c.T_grade_roll + c.k_aero * w * w + c.B_lock * w) / R1RD
    E0, th = at.E_sl, at.theta_cm
    for _ in range(300):
        o = plant.step(0.01, PlantInputs(T_e=T_e_steady, x_to_mm=0.0))
        assert o.locked and o.omega_sl == 0.0 and o.P_sl == 0.0 and o.E_sl == E0
        assert o.theta_cm <= th + 1e-12  # no heat from slip: it only conducts away
        th = o.theta_cm
    assert o.omega_w == pytest.approx(w, rel=1e-3)
    assert o.T_fc == pytest.approx(T_e_steady - P.driveline.b_e * o.omega_e, rel=1e-6)


def test_break_away_when_capacity_drops_below_needed_torque():
    plant = launched("paper-1")
    run_until_locked(plant, PlantInputs(T_e=140.0, x_to_mm=2.5))
    for _ in range(50):
        o = plant.step(0.01, PlantInputs(T_e=140.0, x_to_mm=0.0))
    assert o.locked and o.T_fc > 100.0
    x_weak = 4.6  # near the kiss point: static capacity well below the ~135 N m needed
    assert cl.torque_capacity(0.0, x_weak, o.theta_cm, o.theta_fs, P.clutch) < 0.5 * o.T_fc
    o = plant.step(0.01, PlantInputs(T_e=140.0, x_to_mm=x_weak))
    assert not o.locked and o.omega_sl > 0.0  # the engine flares
    assert o.T_fc == pytest.approx(o.T_fc_capacity) and o.P_sl > 0.0
    E0 = o.E_sl
    for _ in range(20):
        o = plant.step(0.01, PlantInputs(T_e=140.0, x_to_mm=x_weak))
    assert not o.locked and o.omega_sl > 10.0 and o.E_sl > E0


def test_merge_speeds_conserves_momentum():
    c = driveline_constants(P, 10.0)
    we, ww = 150.0, 9.9
    wm = merge_speeds(we, ww, c)
    L_before = c.J_ef * we + c.J_v / R1RD**2 * (R1RD * ww)
    L_after = (c.J_ef + c.J_v / R1RD**2) * (R1RD * wm)
    assert L_after == pytest.approx(L_before, rel=1e-12)
    assert R1RD * ww < R1RD * wm < we


def test_engine_never_turns_backwards():
    plant = launched("flat")
    for _ in range(300):  # clutch open, engine dragged by its motoring torque
        o = plant.step(0.01, PlantInputs(T_e=-30.0))
        assert o.omega_e >= 0.0
    assert o.omega_e == 0.0
    # stalled against the held car: clutch closed before the launch with the brake pedal pressed
    plant = VehiclePlant(P, dataclasses.replace(get_scenario("paper-1"), launch_time_s=5.0))
    for _ in range(300):
        o = plant.step(0.01, PlantInputs(T_e=-16.3, x_to_mm=0.0))
        assert o.omega_e >= 0.0 and o.omega_w == 0.0
    assert o.omega_e == 0.0 and o.brake_pedal_pct == 100.0


def test_overrun_break_away_gives_negative_slip_and_torque():
    plant = launched("flat")
    run_until_locked(plant, PlantInputs(T_e=140.0, x_to_mm=2.5))
    for _ in range(100):
        o = plant.step(0.01, PlantInputs(T_e=140.0, x_to_mm=0.0))
    assert o.locked and o.omega_w > 5.0
    for _ in range(30):  # engine motoring, clutch opened towards the kiss point: the car drags the engine
        o = plant.step(0.01, PlantInputs(T_e=-80.0, x_to_mm=4.7))
    assert not o.locked and o.omega_sl < -5.0
    assert o.T_fc == pytest.approx(-o.T_fc_capacity) and o.T_fc < 0.0
    assert o.P_sl == pytest.approx(o.T_fc * o.omega_sl) and o.P_sl > 0.0
