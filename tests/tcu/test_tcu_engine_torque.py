"""The TCU's model of the torque the engine can deliver (tcu/control/engine_torque.py) against an
independent engine: the turbo torque build-up of parameters.md §1.6 written out here, stepped the
way the ECM answers the TCU (the request of step k acts over the sample after it)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from tcu.control.engine_torque import EngineTorqueModel
from tcu.control.mpc import LaunchMpc
from tcu.params import load_tcu_params

PRM = load_tcu_params()
EM = PRM.engine_map
TS = PRM.mpc.Ts


class Engine:
    """parameters.md §1.6: T_e = min(T_cmd, T_NA,eff + z (T_fl − T_NA,eff)), z lags its demand."""

    def __init__(self, T_NA: float, tau_tb: float):
        self.T_NA, self.tau, self.z = T_NA, tau_tb, 0.0

    def step(self, T_cmd: float, omega: float) -> float:
        t_fl = float(np.interp(omega, EM.omega_fl, EM.T_fl))
        na = min(self.T_NA, t_fl)
        z_dem = min(1.0, max(0.0, (T_cmd - na) / (t_fl - na)))
        self.z += (1.0 - math.exp(-TS / self.tau)) * (z_dem - self.z)
        return min(T_cmd, na + self.z * (t_fl - na))


def _drive(engine: Engine, requests, omega: float = 120.0):
    """Run the model against the engine: the torque each request got, and what the model said it would."""
    model = EngineTorqueModel(EM, TS)
    T_act, out = 0.0, []
    for req in requests:
        model.observe(T_act, omega)
        cap = model.available(req, omega)
        model.commit(req)
        T_act = engine.step(req, omega)  # over the sample after this step: what the next step reads
        out.append((req, cap, T_act))
    return np.array(out)


def test_with_the_nominal_engine_the_cap_is_the_torque_delivered():
    """A request above what the engine can give (a launch during the turbo build-up): the model's
    cap is exactly the torque the engine then delivers."""
    log = _drive(Engine(EM.T_NA, EM.tau_tb), np.linspace(150.0, 240.0, 80))
    limited = log[:, 2] < log[:, 0] - 1.0
    assert limited.sum() > 60
    np.testing.assert_allclose(log[limited, 1], log[limited, 2], atol=1e-9)


def test_a_mismatched_engine_is_read_off_the_reported_torque():
    """The real engine has more torque without boost and a faster turbo than the nominal model: after
    one boost-limited sample the cap follows it again (error of one step's growth only)."""
    eng = Engine(T_NA=EM.T_NA + 45.0, tau_tb=0.4 * EM.tau_tb)
    log = _drive(eng, np.full(80, 300.0))
    limited = np.flatnonzero(log[:, 2] < log[:, 0] - 1.0)
    assert limited.size > 40
    err = np.abs(log[limited[1:], 1] - log[limited[1:], 2])
    growth = np.abs(np.diff(log[:, 2]))[limited[1:] - 1]
    assert np.all(err <= growth + 1e-6)


def test_a_request_the_engine_meets_only_bounds_the_boost_from_below():
    """Below the naturally aspirated level the engine delivers what is asked and builds no boost: the
    cap is then the naturally aspirated torque plus the boost the requests demanded."""
    log = _drive(Engine(EM.T_NA, EM.tau_tb), np.full(30, 0.5 * EM.T_NA))
    assert np.all(log[:, 2] == pytest.approx(0.5 * EM.T_NA))
    assert np.all(log[:, 1] == pytest.approx(EM.T_NA))  # no boost demanded, none built


def test_the_mpc_plans_with_the_cap_and_asks_for_what_the_launch_needs():
    """A launch state whose solution wants more engine torque than the cap: the second solve keeps T_e at
    the cap and plans less clutch torque (the engine would otherwise sag onto the clutch), while the
    request to the ECM stays the uncapped move (the boost builds towards it)."""
    args = ((120.0, 1.0), (150.0, 120.0, 0.0), 902.0, np.full(PRM.mpc.p, 160.0), np.full(PRM.mpc.p, 40.0), 190.0)
    free = LaunchMpc(PRM, "ice").solve(*args)
    cap = free.u[0] - 40.0
    capped = LaunchMpc(PRM, "ice").solve(*args, engine_cap=lambda T: cap)
    assert not free.engine_capped and free.T_e_request == free.u[0]
    assert capped.engine_capped
    assert cap - 0.05 <= capped.u[0] <= cap + 1e-9  # at the cap, to the solver's tolerance
    assert capped.T_e_request == pytest.approx(free.u[0], abs=1e-6)
    assert capped.u[1] < free.u[1] - 5.0
    loose = LaunchMpc(PRM, "ice").solve(*args, engine_cap=lambda T: free.u[0] + 10.0)
    assert not loose.engine_capped and loose.u[0] == pytest.approx(free.u[0], abs=1e-6)
