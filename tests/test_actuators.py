"""The pure actuator ECU models: lags, limits, engine map, turbo build-up, idle governor."""
from __future__ import annotations

import dataclasses
import math

import pytest

from ecu_emulators.clutch_actuator.model import ClutchActuator
from ecu_emulators.ecm.model import EngineEcu, EngineInputs
from ecu_emulators.inverter.model import Inverter
from ecu_emulators.params import load_vehicle

V = load_vehicle()
DT = 0.01


def time_to_63_percent(step, y0, y1, dt=1e-3, t_max=2.0):
    """Time at which a step response from y0 toward y1 crosses 63.2 % of the way."""
    target = y0 + (1 - math.exp(-1)) * (y1 - y0)
    t = 0.0
    while t < t_max:
        y = step(dt)
        t += dt
        if (y - target) * (y1 - y0) >= 0:
            return t
    raise AssertionError("never reached 63 %")


def test_clutch_actuator_step_reaches_63_percent_at_its_time_constant():
    act = ClutchActuator(V.clutch_actuator)
    assert act.x_to_mm == 9.5
    t63 = time_to_63_percent(lambda dt: act.step(dt, 0.0), 9.5, 0.0)
    assert t63 == pytest.approx(V.clutch_actuator.tau_c, rel=0.05)


def test_clutch_actuator_request_clipped_to_the_stroke():
    act = ClutchActuator(V.clutch_actuator)
    for _ in range(500):
        act.step(DT, -3.0)
    assert act.x_to_mm == pytest.approx(0.0, abs=1e-9) and act.x_to_mm >= 0.0
    for _ in range(500):
        act.step(DT, 20.0)
    assert act.x_to_mm == pytest.approx(9.5, abs=1e-9) and act.x_to_mm <= 9.5


def test_inverter_step_reaches_63_percent_at_its_time_constant_and_respects_limits():
    d = V.plant.driveline
    inv = Inverter(V.inverter, d.r_2, d.r_d)
    pack = (0.0, 46.8, 300.0)  # at standstill, the BMS's 46.8 V and 300 A: far beyond 140 N m
    t63 = time_to_63_percent(lambda dt: inv.step(dt, 140.0, True, *pack), 0.0, 140.0)
    assert t63 == pytest.approx(V.inverter.tau_m, rel=0.05)
    for _ in range(200):
        inv.step(DT, 500.0, True, *pack)
    assert inv.T_m == pytest.approx(140.0) and inv.T_m <= 140.0
    for _ in range(200):
        inv.step(DT, 100.0, False, *pack)  # disabled: torque goes to 0
    assert inv.T_m == pytest.approx(0.0, abs=1e-6)
    for _ in range(200):
        inv.step(DT, 100.0, True)  # no pack voltage known (no BMS status): nothing
    assert inv.T_m == pytest.approx(0.0, abs=1e-6)
    assert inv.motor_speed(10.0) == pytest.approx(10.0 * d.r_2 * d.r_d)


@pytest.mark.parametrize("omega, pedal, expected", [
    # parameters.md section 1.6 map table (steady state, turbo built up)
    (80, 0.0, -18), (183, 1.0, 334), (262, 0.4, 113), (500, 0.0, -82), (130, 0.6, 154), (419, 0.8, 184),
])
def test_engine_map_steady_state(omega, pedal, expected):
    ecm = EngineEcu(dataclasses.replace(V.engine, K_p_idle=0.0, K_i_idle=0.0))
    ecm.i_idle = 0.0  # governor off
    for _ in range(1000):  # 10 s: boost fully built
        out = ecm.step(DT, EngineInputs(pedal_pct=100 * pedal, omega_e=omega))
    assert out.T_e == pytest.approx(expected, abs=1.0)


def test_engine_range_is_minus_82_to_334():
    ecm = EngineEcu(V.engine)
    torques = []
    for omega in range(80, 501, 10):
        torques.append(ecm.T_0(omega))
        torques.append(ecm.T_fl(omega))
    assert min(torques) == pytest.approx(-82, abs=0.5) and max(torques) == pytest.approx(334)


def test_turbo_lag_delays_torque_above_the_naturally_aspirated_level():
    ecm = EngineEcu(V.engine)
    out = ecm.step(DT, EngineInputs(pedal_pct=100.0, omega_e=200.0))
    assert out.T_e == pytest.approx(V.engine.T_NA, abs=5.0)  # immediate part only
    t = DT
    while out.T_e < V.engine.T_NA + (1 - math.exp(-1)) * (334 - V.engine.T_NA):
        out = ecm.step(DT, EngineInputs(pedal_pct=100.0, omega_e=200.0))
        t += DT
    assert t == pytest.approx(V.engine.tau_tb, abs=0.03)


def test_idle_governor_holds_idle_when_the_pedal_is_released():
    ecm = EngineEcu(V.engine)
    J, omega = V.plant.driveline.J_ef, 60.0
    for _ in range(500):  # 5 s, engine alone with a 10 N*m accessory load
        out = ecm.step(DT, EngineInputs(pedal_pct=0.0, omega_e=omega))
        omega += DT * (out.T_e - 10.0) / J
    assert omega == pytest.approx(V.engine.omega_idle, abs=1.0)
    assert out.pedal_pct > 0.0


def test_engine_starts_at_steady_idle():
    ecm = EngineEcu(V.engine)
    out = ecm.step(DT, EngineInputs(pedal_pct=0.0, omega_e=V.engine.omega_idle))
    assert out.T_e == pytest.approx(0.0, abs=0.5)
