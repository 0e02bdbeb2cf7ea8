"""Both control laws in closed loop through the real bus (hil_bench.launch.LaunchRun: the four emulators
and the TCU in lockstep, every figure from the frames that crossed the bus), both modes, both paper
scenarios: the launch locks up, the engine never goes below the no-kill limit (10), no constraint of
(7)-(11) is violated. Plus the shapes of issue 13 for the MPC."""
from __future__ import annotations

import math

import numpy as np
import pytest

from ecu_emulators.params import load_vehicle
from ecu_emulators.scenario import get_scenario
from hil_bench.launch import LaunchRun
from tcu.interface import LaunchPhase
from tcu.params import load_tcu_params

PRM = load_tcu_params()
VEHICLE = load_vehicle()
_RUNS: dict = {}


def launch(controller: str, scenario: str, mode: str) -> LaunchRun:
    key = (controller, scenario, mode)
    if key not in _RUNS:
        run = LaunchRun(get_scenario(scenario), mode, VEHICLE, PRM, controller=controller)
        run.run()
        _RUNS[key] = run
    return _RUNS[key]


def series(run: LaunchRun, message: str, signal: str) -> tuple[np.ndarray, np.ndarray]:
    """(t, value) of one signal as the bus logger saw it."""
    pts = [(t, v[signal]) for t, name, v in run.frames if name == message]
    t, x = zip(*pts)
    return np.array(t), np.array(x)


CASES = [(c, s, m) for c in ("mpc", "pi") for s in ("paper-1", "paper-2") for m in ("ice", "hev")]


@pytest.mark.parametrize("controller,scenario,mode", CASES)
def test_locks_up_without_stall_or_violation(controller, scenario, mode):
    run = launch(controller, scenario, mode)
    s = run.summary
    assert s["lockup_time_s"] is not None and s["lockup_time_s"] < 3.6  # the plant's slip reached zero
    assert run.tcu.last_command.phase is LaunchPhase.Locked
    assert s["omega_e_min_rad_s"] >= PRM.limits.omega_e_min  # (10), on the truth crank speed
    assert s["constraint_violations"] == 0  # (7)-(11), on the requests and the plant's speeds
    assert (s["em_torque_max_Nm"] > 0.9 * PRM.limits.T_m_max) == (mode == "hev")
    assert s["theta_cm_rise_C"] > 10.0  # a real, hot launch


@pytest.mark.parametrize("controller", ["mpc", "pi"])
@pytest.mark.parametrize("scenario", ["paper-1", "paper-2"])
def test_hev_heats_the_clutch_less_than_ice(controller, scenario):
    ice, hev = (launch(controller, scenario, m).summary for m in ("ice", "hev"))
    assert hev["theta_cm_rise_C"] < 0.8 * ice["theta_cm_rise_C"]


def _assist(run: LaunchRun) -> np.ndarray:
    """T_m^ref of the Slipping steps with the EM-assist switch on."""
    c = [x for x in run.commands if x is not None]
    return np.array([x.T_m_ref for x in c if x.phase is LaunchPhase.Slipping and x.em_assist_active])


@pytest.mark.parametrize("scenario", ["paper-1", "paper-2"])
def test_mpc_drives_the_em_to_its_maximum_once_assist_is_on(scenario):
    """[P19]: above 200 degC the W_u target drives T_m^ref to T_m,max; issue 13: above 0.9 T_m,max
    for at least half of the assist time."""
    tm = _assist(launch("mpc", scenario, "hev"))
    assert tm.size > 100
    assert np.mean(tm > 0.9 * PRM.limits.T_m_max) >= 0.5


def test_mpc_scenario1_em_waits_for_the_launch_to_heat_the_estimate_to_200_degC():
    hev = launch("mpc", "paper-1", "hev")
    t_on = hev.summary["em_on_time_s"]
    assert 0.3 < t_on < 1.0  # the launch itself heats the estimate to 200 degC ([P19]: ~0.7 s)
    c = [x for x in hev.commands if x is not None and x.phase is LaunchPhase.Slipping]
    first = next(i for i, x in enumerate(c) if x.em_assist_active)
    assert c[first].theta_cm_hat >= PRM.launch.theta_on > c[first - 1].theta_cm_hat
    assert all(x.T_m_ref == 0.0 for x in c[:first])


@pytest.mark.parametrize("scenario", ["paper-1", "paper-2"])
@pytest.mark.parametrize("mode", ["ice", "hev"])
def test_mpc_engine_torque_is_smooth_and_lock_up_comfortable(scenario, mode):
    """No engine-torque spike at the end of the turbo build-up (the disturbance observer is fed the
    ECM's actual torque) and a lock-up within the comfort bound of issue 13."""
    run = launch("mpc", scenario, mode)
    _, te = series(run, "TCU_EngineRequest", "EngineTorqueRef")
    _, phase = series(run, "TCU_EngineRequest", "LaunchPhase")
    slipping = phase == int(LaunchPhase.Slipping)
    steps = np.abs(np.diff(te))[slipping[1:] & slipping[:-1]]
    assert steps.max() <= 25.0  # N·m per 10 ms: docs/tcu.md, "Engine torque"
    s = run.summary
    assert s["lockup_jerk_m_s3"] <= 10.0
    assert abs(s["lockup_time_s"] - PRM.setpoints.t_lock) < 0.2  # near the set points' t_lock


@pytest.mark.parametrize("scenario", ["paper-1", "paper-2"])
@pytest.mark.parametrize("mode", ["ice", "hev"])
def test_observer_tracks_the_truth(scenario, mode):
    run = launch("mpc", scenario, mode)
    t_true, truth = series(run, "HIL_ClutchThermal", "ClutchMaterialTemp")
    t_est, est = series(run, "TCU_Status", "ClutchTempEstimate")
    err = np.interp(t_true, t_est, est) - truth
    assert math.sqrt(float(np.mean(err**2))) <= 3.0
