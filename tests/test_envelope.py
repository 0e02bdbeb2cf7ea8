"""Issue 20: the TCU launches any car of its declared envelope (tcu.toml [envelope], docs/envelope.md), and
learns the car it drives.

Every car here is the emulators' truth moved inside the envelope (hil_bench.sweep.envelope: the same table
the envelope campaign draws from); the TCU keeps its nominal parameter file.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import example, given, settings, strategies as st

from ecu_emulators.params import load_vehicle, vehicle_from_doc
from ecu_emulators.plant.clutch import torque_capacity
from ecu_emulators.scenario import get_scenario
from hil_bench.launch import LaunchRun
from hil_bench.sweep.run import build_launch, observer_error
from hil_bench.sweep.spec import DEFAULT_FILES, Inputs, RunTask, envelope_vary
from dbc.config import read_toml
from dbc.secoc import KeyRing
from tcu.control.adaptation import Learnt
from tcu.control.inversions import ClutchModelInverse
from tcu.params import load_tcu_params
from tcu.state import load_state, save_state

TCU = load_tcu_params()
INPUTS = Inputs.read(DEFAULT_FILES["vehicle"], DEFAULT_FILES["scenarios"], DEFAULT_FILES["tcu"], KeyRing.load())
VARY = envelope_vary(INPUTS)


def _task(values: dict[str, float], mode: str, controller: str = "mpc", scenario: str = "paper-2",
          duration_s: float = 4.5) -> RunTask:
    sc = INPUTS.scenario(scenario)
    sv = {f.name: float(values.get(f.name, getattr(sc, f.name))) for f in dataclasses.fields(sc)
          if f.metadata.get("unit")}
    sv["duration_s"] = duration_s
    return RunTask("test", scenario, mode, controller, 0, 0, 0, 0, values, sv, (), INPUTS)


def _vehicle(**changes: float):
    """The bench's vehicle file with ``SECTION__KEY=value`` changes."""
    doc = read_toml(DEFAULT_FILES["vehicle"])
    for k, v in changes.items():
        section, key = k.split("__")
        doc[section] = dict(doc[section])
        doc[section][key] = {**doc[section][key], "value": v}
    return vehicle_from_doc(doc, "test vehicle")


def test_the_parameter_sheets_engine_launches_in_all_four_and_saves_in_scenario_2():
    """parameters.md 1.6's own engine (T_NA 135 N m, tau_tb 0.4 s: quicker and stronger than the calibrated one):
    before issue 20 three of the four launches went to SafeState (engine_torque) and never locked up."""
    veh = _vehicle(engine__T_NA=135.0, engine__tau_tb=0.4)
    runs = {(s, m): LaunchRun(get_scenario(s), m, veh, TCU).run() for s in ("paper-1", "paper-2") for m in ("ice", "hev")}
    for run in runs.values():
        assert run["failure"] is None and run["lockup_time_s"] is not None
        assert run["omega_e_min_rad_s"] >= 80.0 and run["constraint_violations"] == 0
    ice, hev = runs[("paper-2", "ice")], runs[("paper-2", "hev")]
    assert 100 * (ice["theta_cm_rise_C"] - hev["theta_cm_rise_C"]) / ice["theta_cm_rise_C"] >= 30.0


def _rewritten(path, **values: str) -> str:
    """The text of the TOML file ``path`` with each ``KEY``'s value replaced (the first of that name)."""
    text = Path(path).read_text()
    for key, value in values.items():
        text, n = re.subn(r"^(%s = \{ value = )(\[[^\]]*\]|[^,]+)(,)" % re.escape(key),
                          lambda m: m.group(1) + value + m.group(3), text, count=1, flags=re.M)
        assert n == 1, key
    return text


def test_a_car_written_outside_the_project_launches(tmp_path):
    """Issue 20's second case: its own engine map with the parameter sheet's turbo and T_NA, a clutch of
    constant friction (no dependence on sliding speed, pressure or temperature) with its own clamp curve,
    1600 kg, paper-2's 10 deg. Before issue 20 the TCU went to SafeState 30 ms into the launch
    (implausible: engine_acceleration). Through hil-launch --params, as a user would."""
    text = _rewritten(DEFAULT_FILES["vehicle"], T_fl="[160.0, 215.0, 280.0, 310.0, 320.0, 325.0, 330.0, 320.0, 290.0, "
                      "250.0, 200.0, 165.0]", T_NA="135.0", tau_tb="0.4", a_v="0.0", k_p="0.0", c_1="0.0",
                      Delta_fade="0.0", F_max="5800.0", kappa="2.2", delta_max="0.9")
    (tmp_path / "car.toml").write_text(text)
    r = subprocess.run([sys.executable, "-m", "hil_bench.hil_launch", "--save", "", "--scenario", "paper-2",
                        "--params", str(tmp_path / "car.toml"), "--json", str(tmp_path / "s.json")],
                       capture_output=True, text=True, timeout=300, env={**os.environ, "RERUN_TELEMETRY_ENABLED": "false"})
    assert r.returncode == 0, r.stderr
    for run in json.loads((tmp_path / "s.json").read_text())["runs"]:
        assert run["failure"] is None and run["omega_e_min_rad_s"] >= 80.0 and run["constraint_violations"] == 0
        assert run["lockup_jerk_m_s3"] <= 10.0 and run["lurch_m_s2"] <= 0.1


#: a flat hot launch of a heavy car under the PI law whose boost-limited engine could not follow the final approach:
#: the slip closed at 200 rad/s^2 into the lock-up (lurch 3.7 m/s^2, jerk 15.6 m/s^3) before the clutch gave way
_PI_FLAT_HOT = {'offset.CLU_Status.ThrowoutPosActual': 0.186, 'thermal.alpha_4': 0.382, 'slope_deg': 0.935,
                'thermal.alpha_9': 0.382, 'theta_0_C': 0.748, 'engine.tau_tb': 0.835, 'thermal.alpha_8': 0.291,
                'clutch.F_max': 0.590, 'thermal.alpha_2': 0.711, 'thermal.alpha_3': 0.264,
                'offset.ECM_Status.EngineTorqueActual': 0.245, 'thermal.alpha_5': 0.336, 'engine.T_NA': 0.5,
                'inverter.tau_m': 0.895, 'thermal.alpha_1': 0.748, 'clutch_actuator.tau_c': 0.672,
                'offset.ECM_Status.EngineSpeed': 0.421, 'thermal.alpha_6': 0.333, 'thermal.alpha_7': 0.310,
                'driveline.J_ef': 0.678, 'kiss_shift_mm': 0.999, 'offset.INV_Status.MotorTorqueActual': 0.174,
                'road.m': 0.781, 'full_load_scale': 0.906, 'friction_scale': 0.678, 'offset.VEH_Speeds.ClutchSpeed': 0.074,
                'offset.VEH_Speeds.WheelSpeed': 0.05, 'offset.VEH_RoadLoad.RoadLoadTorque': 0.003}


#: a heavy car (1838 kg) on 13.7 deg with the clutch at 225 degC, ICE, under the PI law: it locks up 4.41 s
#: after the launch request, comfortably, inside the constraints (the MPC: 2.67 s); found by a random draw
#: when the PI law had the MPC's 4.5 s run
_PI_HEAVY_STEEP_HOT = {
    'offset.VEH_Speeds.WheelSpeed': 0.0307, 'offset.ECM_Status.EngineTorqueActual': 0.001, 'thermal.alpha_7': 0.2,
    'thermal.alpha_6': 0.308, 'offset.ECM_Status.EngineSpeed': 0.0076, 'road.m': 0.7686,
    'offset.CLU_Status.ThrowoutPosActual': 0.763, 'thermal.alpha_4': 0.3333, 'inverter.tau_m': 0.1715,
    'engine.tau_tb': 0.9257, 'thermal.alpha_1': 0.532, 'theta_0_C': 0.9317, 'full_load_scale': 0.9393,
    'thermal.alpha_5': 0.384, 'thermal.alpha_8': 0.1775, 'thermal.alpha_9': 0.0307, 'kiss_shift_mm': 0.2256,
    'offset.VEH_Speeds.ClutchSpeed': 0.4283, 'thermal.alpha_2': 0.565, 'thermal.alpha_3': 0.28,
    'offset.VEH_RoadLoad.RoadLoadTorque': 0.004, 'clutch_actuator.tau_c': 0.9516, 'clutch.F_max': 0.3548,
    'offset.INV_Status.MotorTorqueActual': 0.588, 'friction_scale': 0.4306, 'engine.T_NA': 0.5902,
    'slope_deg': 0.913, 'driveline.J_ef': 0.5796}
#: each law's run, s (the launch request at 0.2 s): the envelope campaign's lock-up after the request is at
#: most 3.00 s under the MPC and 6.56 s under the conventional PI law, slower in the heavy, steep, hot
#: corner (docs/campaigns/envelope.md)
RUN_S = {"mpc": 4.5, "pi": 7.0}


@settings(max_examples=10, deadline=None)
@example(u=_PI_FLAT_HOT, mode="ice", controller="pi")
@example(u=_PI_HEAVY_STEEP_HOT, mode="ice", controller="pi")
@given(u=st.fixed_dictionaries({n: st.floats(0.001, 0.999) for n in VARY}), mode=st.sampled_from(["ice", "hev"]),
       controller=st.sampled_from(["mpc", "pi"]))
@pytest.mark.slow
def test_a_healthy_car_anywhere_in_the_envelope_trips_no_check_and_locks_up_comfortably(u, mode, controller):
    """Any car of the envelope (every range at once: engine, clutch, actuators, mass, slope, the clutch's
    temperature, the thermal alphas, the sensors' biases): no plausibility check trips, the launch locks up
    without stalling, inside (7)-(11), with the comfort of item 4 (jerk <= 10 m/s^3, lurch <= 0.1 m/s^2)."""
    values = {n: d.ppf(u[n], INPUTS.variables[n].nominal(INPUTS, INPUTS.scenario("paper-2"))) for n, d in VARY.items()}
    launch = build_launch(_task(values, mode, controller, duration_s=RUN_S[controller]))
    s = launch.run()
    assert not [c.plausibility_faults for c in launch.commands if c is not None and c.plausibility_faults]
    assert s["failure"] is None and s["lockup_time_s"] is not None, s["failure"]
    assert s["omega_e_min_rad_s"] >= 80.0 and s["constraint_violations"] == 0
    assert s["lockup_jerk_m_s3"] <= 10.0 and s["lurch_m_s2"] <= 0.1


def _launches(vehicle, n: int, tmp_path, mode: str = "ice"):
    """``n`` paper-2 launches of one car, the TCU's learnt state carried through its --state file:
    [(learnt, summary, observer error, the true clutch torques while it slipped)]."""
    path, out = tmp_path / "tcu-state.json", []
    for _ in range(n):
        saved = load_state(path)
        run = LaunchRun(get_scenario("paper-2"), mode, vehicle, TCU, tcu_learnt=saved.learnt if saved else None)
        summary = run.run()
        save_state(path, run.tcu.controller.observer.state, 0.0, run.learnt)
        used = sorted(v["ClutchTorqueTrue"] for _, name, v in run.frames
                      if name == "HIL_ClutchTorque" and v["SlipSpeed"] > 2.0 and v["ClutchTorqueTrue"] > 1.0)
        out.append((load_state(path).learnt, summary, observer_error(run.frames), used))
    return out


def _clutch_error(learnt: Learnt, vehicle, theta_C: float, used: list[float]) -> float:
    """The largest relative error of the learnt clutch model against the plant's clutch (eq. (4) at the
    launch's temperature, 20 rad/s of slip) over the torques the launch transmitted while slipping (its
    10th to 90th percentile)."""
    lo, hi = used[len(used) // 10], used[9 * len(used) // 10]
    model = ClutchModelInverse(TCU.clutch_model)
    model.adapt(learnt.clutch_scale, learnt.kiss_shift_mm)
    cp = vehicle.plant.clutch
    errs = []
    for i in range(400):
        x = 1.5 + i * 0.01
        true = torque_capacity(20.0, x, theta_C, theta_C, cp)
        if lo <= true <= hi:
            errs.append(abs(model.torque(x) / true - 1.0))
    assert len(errs) > 20
    return max(errs)


def test_a_clutch_with_20_percent_less_friction_is_learnt_within_two_launches(tmp_path):
    veh = _vehicle(clutch__mu_0=0.8 * load_vehicle().plant.clutch.mu_0)
    runs = _launches(veh, 2, tmp_path)
    assert all(summary["failure"] is None for _, summary, _, _ in runs)
    learnt, used = runs[1][0], runs[1][3]
    assert learnt.launches == 2
    assert _clutch_error(learnt, veh, 220.0, used) <= 0.10  # the learnt model within 10 % of the plant's torque
    assert _clutch_error(Learnt.nominal(TCU), veh, 220.0, used) > 0.10  # the nominal model was not
    assert runs[1][2]["observer_error_max_K"] <= 3.0  # the observer fed with the learnt clutch's torque


def test_an_engine_with_150_Nm_without_boost_is_learnt_within_two_launches(tmp_path):
    veh = _vehicle(engine__T_NA=150.0)
    runs = _launches(veh, 2, tmp_path)
    learnt = runs[1][0]
    assert all(summary["failure"] is None for _, summary, _, _ in runs)
    assert learnt.T_NA == pytest.approx(150.0, rel=0.10) and TCU.engine_map.T_NA == 70.0
    assert learnt.tau_tb == pytest.approx(veh.engine.tau_tb, rel=0.10)
    assert runs[1][2]["observer_error_max_K"] <= 3.0


def test_what_was_learnt_is_bounded_by_the_envelope_when_read():
    env = TCU.envelope
    wild = Learnt(1e4, -1.0, 50.0, 9.0, 3).bounded(TCU)
    assert (wild.T_NA, wild.tau_tb) == (env.T_NA_max, env.tau_tb_min)
    assert wild.kiss_shift_mm == pytest.approx(env.kiss_mm + env.kiss_hot_mm) and wild.launches == 3
    assert math.isfinite(wild.clutch_scale) and wild.clutch_scale < 2.0
