"""The stepped plant: initial state, driver script, outputs, integration and energy balance."""
import pathlib
import re

import pytest

from ecu_emulators.plant import PlantInputs, PlantOutputs, VehiclePlant, load_plant_params
from ecu_emulators.plant import clutch as cl
from ecu_emulators.plant.driveline import driveline_constants
from ecu_emulators.scenario import get_scenario

P = load_plant_params()
SC = get_scenario("paper-2")


def test_initial_state_and_driver_script():
    plant = VehiclePlant(P, SC)
    o = plant.outputs
    assert isinstance(o, PlantOutputs) and plant.t == 0.0 and o.t == 0.0
    assert o.omega_e == SC.omega_e_0 and o.omega_w == 0.0 and o.v_kmh == 0.0
    assert (o.theta_b, o.theta_cm, o.theta_fs) == (SC.theta_0_C,) * 3
    assert o.T_fc == 0.0 and o.T_fc_capacity == 0.0 and not o.locked and o.E_sl == 0.0
    assert (o.launch_request, o.driver_pedal_pct, o.brake_pedal_pct) == (False, 0.0, 100.0)
    assert PlantInputs() == PlantInputs(T_e=0.0, x_to_mm=9.5, T_m=0.0)
    assert plant.outputs is o  # reading the outputs does not step
    n = round(SC.launch_time_s / 0.01)
    for k in range(n + 1):
        o = plant.step(0.01, PlantInputs())
        assert o.t == pytest.approx(0.01 * (k + 1))
        before = o.t < SC.launch_time_s - 1e-9
        assert o.launch_request is (not before)
        assert (o.driver_pedal_pct, o.brake_pedal_pct) == ((0.0, 100.0) if before else (SC.driver_pedal_pct, 0.0))
    assert plant.t == pytest.approx(o.t)


def test_bad_dt_is_rejected():
    plant = VehiclePlant(P, SC)
    for dt in (0.0, -0.01, float("nan"), float("inf")):
        with pytest.raises(ValueError):
            plant.step(dt, PlantInputs())


def launch(plant, dt, t_end, T_e=120.0, ramp_s=3.0):
    outs = []
    while plant.t < t_end - 1e-9:
        t = plant.t
        if t < SC.launch_time_s - 1e-9:
            u = PlantInputs()
        else:
            u = PlantInputs(T_e=T_e, x_to_mm=max(0.0, 5.3 * (1.0 - (t - SC.launch_time_s) / ramp_s)))
        outs.append((u, plant.step(dt, u)))
    return outs


def test_outputs_match_eq4_while_slipping():
    plant = VehiclePlant(P, SC)
    for u, o in launch(plant, 0.01, 1.5):
        if not o.locked:
            cap = cl.torque_capacity(o.omega_sl, u.x_to_mm, o.theta_cm, o.theta_fs, P.clutch)
            assert o.T_fc_capacity == pytest.approx(cap, rel=1e-12, abs=1e-12)
            assert o.T_fc == pytest.approx(cap if o.omega_sl > 0 else -cap, rel=1e-12, abs=1e-12)
            assert o.P_sl == pytest.approx(o.T_fc * o.omega_sl)
    assert o.T_fc > 50.0


def test_result_independent_of_the_call_step():
    a = launch(VehiclePlant(P, SC), 0.01, 3.0)[-1][1]
    b = launch(VehiclePlant(P, SC), 0.001, 3.0)[-1][1]
    for name in ("omega_e", "omega_w", "theta_cm", "theta_b", "theta_fs", "E_sl"):
        assert getattr(a, name) == pytest.approx(getattr(b, name), rel=0.01), name
    assert a.locked and b.locked


def test_mechanical_energy_balance_equals_slip_energy():
    """int T_e omega_e + r2 rd T_m omega_w = dKE + damping + int T_w omega_w + E_sl (eqs 1-3), within 1 %."""
    c = driveline_constants(P, SC.slope_deg)
    plant = VehiclePlant(P, SC)
    dt = 0.001
    prev = plant.outputs
    W_in = W_damp = W_road = 0.0
    KE0 = 0.5 * c.J_ef * prev.omega_e**2
    while plant.t < 3.5:
        t = plant.t
        u = PlantInputs(T_m=60.0) if t < SC.launch_time_s else PlantInputs(
            T_e=110.0, x_to_mm=max(0.0, 5.3 - 2.0 * (t - SC.launch_time_s)), T_m=60.0
        )
        o = plant.step(dt, u)
        def rates(x, uu):
            return (uu.T_e * x.omega_e + c.r2rd * uu.T_m * x.omega_w,
                    c.b_e * x.omega_e**2 + c.B_slip * x.omega_w**2,
                    x.T_w * x.omega_w)
        r0, r1 = rates(prev, u), rates(o, u)
        W_in += 0.5 * dt * (r0[0] + r1[0])
        W_damp += 0.5 * dt * (r0[1] + r1[1])
        W_road += 0.5 * dt * (r0[2] + r1[2])
        prev = o
    assert o.locked and o.E_sl > 10e3
    KE1 = 0.5 * c.J_ef * o.omega_e**2 + 0.5 * c.J_v * o.omega_w**2
    assert W_in - (KE1 - KE0) - W_damp - W_road == pytest.approx(o.E_sl, rel=0.01)


def test_no_bus_imports_in_the_plant_physics():
    src = pathlib.Path(__file__).resolve().parents[2] / "ecu_emulators" / "plant"
    for name in ("__init__", "params", "clutch", "thermal", "driveline", "model"):  # not the bus adapter
        f = src / f"{name}.py"
        text = f.read_text()
        assert not re.search(r"^\s*(import|from)\s+(can|cantools)\b", text, re.M), f.name
