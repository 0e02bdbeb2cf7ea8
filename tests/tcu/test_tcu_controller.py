"""TcuController: phases, NaN guard, observer feed, and closed loops against a simple linear
two-inertia plant (tests/tcu/tcu_simple_plant.py, not the emulators) for the paper's uphill launch."""
from __future__ import annotations

import math

import numpy as np
import pytest
from tcu_simple_plant import run_launch

from tcu.control import TcuController
from tcu.control.thermal_observer import ThermalObserver
from tcu.interface import LaunchPhase, MpcStatus, TcuMeasurement
from tcu.params import load_tcu_params

PRM = load_tcu_params()
LIM = PRM.limits
T_REQ = 0.2  # launch request time of run_launch
_RUNS: dict = {}


def _run(mode: str, theta_0: float, gain: float = 1.0, brake: bool = False):
    key = (mode, theta_0, gain, brake)
    if key not in _RUNS:
        c = TcuController(PRM, mode, theta_0)
        log = run_launch(c, 1 if mode == "hev" else 0, clutch_gain=gain, t_request=T_REQ,
                         report_brake_in_T_w=brake)
        _RUNS[key] = (c, log)
    return _RUNS[key]


CASES = [(m, g, b) for m in ("ice", "hev") for g in (0.85, 1.15) for b in (False, True)]


@pytest.mark.parametrize("mode,gain,brake", CASES)
def test_paper2_launch_locks_in_time_without_stall_and_within_limits(mode, gain, brake):
    c, L = _run(mode, 210.0, gain, brake)
    t, ph = L["t"], L["phase"]
    locked = np.flatnonzero(ph == LaunchPhase.Locked)
    assert locked.size, "never locked"
    assert t[locked[0]] - T_REQ < 3.0  # lock-up within 3 s of the request
    assert np.all(ph[locked[0]:] == LaunchPhase.Locked) and L["locked"][-1] == 1.0  # and the plant holds it
    assert np.all(L["omega_e"] >= 80.0)  # no-kill (10)
    assert np.all(L["omega_c"] >= 0.0)  # no roll-back (11)
    assert np.all((L["pedal"] >= 0) & (L["pedal"] <= 100))
    assert np.all((L["x_to_ref"] >= 0) & (L["x_to_ref"] <= 9.5))
    assert np.all((L["T_e_ref"] >= LIM.T_e_min) & (L["T_e_ref"] <= LIM.T_e_max))
    assert np.all((L["T_fc_ref"] >= LIM.T_fc_min) & (L["T_fc_ref"] <= LIM.T_fc_max))
    assert np.all((L["T_m_ref"] >= LIM.T_m_min) & (L["T_m_ref"] <= LIM.T_m_max))
    slipping = ph == LaunchPhase.Slipping
    assert np.all(L["status"][slipping] == MpcStatus.Solved)
    assert np.all(L["status"][~slipping] == MpcStatus.Inactive)
    assert np.all(L["slack"][slipping] < 1e-2)
    assert c.nonfinite_count == 0
    if mode == "ice":
        assert np.all(L["T_m_ref"] == 0.0) and np.all(L["motor_enable"] == 0.0)
    # Locked: actuator to rest, EM ramped out no faster than needed, no slower than the rate
    assert np.all(L["x_to_ref"][locked] == 0.0)
    dTm = np.diff(L["T_m_ref"][locked[0] - 1:])
    assert np.all(dTm <= 1e-12) and np.all(dTm >= -PRM.launch.em_rampout_rate * 0.01 - 1e-9)
    assert L["T_m_ref"][-1] == 0.0


@pytest.mark.parametrize("gain", [0.85, 1.15])
def test_hev_heats_the_clutch_less_than_ice(gain):
    rise = {m: _run(m, 210.0, gain)[1]["theta_hat"].max() - 210.0 for m in ("ice", "hev")}
    assert rise["ice"] > 20.0  # a real, hot launch
    assert rise["hev"] < 0.8 * rise["ice"]
    L = _run("hev", 210.0, gain)[1]
    # scenario 2: the EM is on from the first instants and soon at T_m,max
    on = L["t"] >= T_REQ
    assert L["motor_enable"][on][0] == 1.0
    assert np.max(L["T_m_ref"][(L["t"] >= T_REQ) & (L["t"] <= T_REQ + 0.2)]) > 0.95 * LIM.T_m_max


def test_scenario1_em_waits_for_the_estimate_to_reach_theta_on():
    _, L = _run("hev", 190.0)
    _, Li = _run("ice", 190.0)
    above = np.flatnonzero(L["theta_hat"] >= PRM.launch.theta_on)
    assert above.size
    k = above[0]
    assert np.all(L["T_m_ref"][:k] == 0.0)  # EM off below 200 degC ([P19] Fig. 6)
    assert L["t"][k] - T_REQ > 0.2  # the launch itself brought the estimate to 200 degC
    assert L["T_m_ref"][k] > 0.0 and L["T_m_ref"][k + 10] > 0.5 * LIM.T_m_max
    assert Li["theta_hat"].max() - L["theta_hat"].max() > 3.0  # a lower peak ([P19]: about 7 K)
    slipping = L["phase"] == LaunchPhase.Slipping  # the weight switch mid-launch is solved too
    assert np.all(L["status"][slipping] == MpcStatus.Solved) and L["iters"].max() < PRM.mpc.max_iter / 2


def _lagged_mean(T_a: float, ref: float, dt: float, tau: float, n: int = 2000) -> tuple[float, float]:
    """The clutch actuator's unit-gain first-order lag ([P19], tau_c) over one step with the reference
    held, integrated by fine explicit steps: (mean torque over the step, torque at its end)."""
    h, acc = dt / n, 0.0
    for _ in range(n):
        k1 = (ref - T_a) / tau
        k2 = (ref - (T_a + h * k1)) / tau
        nxt = T_a + 0.5 * h * (k1 + k2)
        acc += 0.5 * h * (T_a + nxt)
        T_a = nxt
    return acc / dt, T_a


def test_observer_is_fed_with_the_commanded_clutch_torque_through_the_actuator_lag():
    """[P19]: the observer is fed with the reference clutch torque; it reaches eq. (5) through the
    clutch actuator's first-order lag (tau_c), integrated here apart from the observer."""
    c, L = _run("hev", 210.0)
    obs = ThermalObserver(PRM.observer, 210.0)  # without its own lag: the test applies it
    est, T_a = [obs.theta_cm], 0.0
    for k in range(1, len(L["t"])):
        clamped = L["phase"][k - 1] == LaunchPhase.Locked or (
            L["phase"][k - 1] == LaunchPhase.Slipping and L["T_fc_ref"][k - 1] > 0)
        dt = L["t"][k] - L["t"][k - 1]
        mean, T_a = _lagged_mean(T_a, max(L["T_fc_ref"][k - 1], 0.0), dt, PRM.model.tau_c)
        est.append(obs.update(dt, mean, L["omega_e"][k - 1], L["omega_c"][k - 1], bool(clamped)))
    np.testing.assert_allclose(L["theta_hat"], est, atol=2e-6)


# ---------------------------------------------------------------- phases and guards
# synthetic measurements no plant could produce (speeds held while the clutch closes, actuals at their
# power-up values): these tests of the control law run without the plausibility checks
# (tests/tcu/test_tcu_plausibility.py tests those)
def _meas(t, **kw):
    base = dict(omega_e=85.0, omega_c=0.0, omega_w=0.0, T_w=902.0, launch_request=False)
    base.update(kw)
    return TcuMeasurement(t=t, **base)


def test_standby_and_safe_state_outputs_and_recovery():
    c = TcuController(PRM, "hev", 210.0, plausibility=False)
    cmd = c.step(_meas(0.0))
    assert cmd.phase is LaunchPhase.Standby
    assert (cmd.x_to_ref_mm, cmd.accel_pedal_pct, cmd.T_m_ref, cmd.motor_enable) == (9.5, 0.0, 0.0, False)
    assert cmd.mpc_status is MpcStatus.Inactive and cmd.theta_cm_hat == 210.0
    cmd = c.step(_meas(0.01, launch_request=True))
    assert cmd.phase is LaunchPhase.Slipping and cmd.T_m_ref > 0.0
    cmd = c.step(_meas(0.02, launch_request=True, valid=False))
    assert cmd.phase is LaunchPhase.SafeState
    assert (cmd.x_to_ref_mm, cmd.accel_pedal_pct, cmd.T_m_ref, cmd.T_fc_ref, cmd.motor_enable) == (9.5, 0.0, 0.0, 0.0, False)
    cmd = c.step(_meas(0.03, launch_request=True, omega_e=float("nan")))  # non-finite = invalid
    assert cmd.phase is LaunchPhase.SafeState
    assert c.step(_meas(0.04, launch_request=True)).phase is LaunchPhase.SafeState  # request still held
    for k in range(5, 53):  # valid, released: SafeState until t_settle (0.5 s) after the last invalid sample
        assert c.step(_meas(k * 0.01)).phase is LaunchPhase.SafeState
    assert c.step(_meas(0.53)).phase is LaunchPhase.Standby
    assert all(math.isfinite(x) for x in (cmd.theta_cm_hat, cmd.omega_e_ref, cmd.omega_c_ref))


def test_set_points_start_at_the_launch_request():
    c = TcuController(PRM, "ice", 150.0, plausibility=False)
    c.step(_meas(5.00))
    cmd = c.step(_meas(5.01, launch_request=True))
    assert cmd.omega_e_ref == pytest.approx(PRM.setpoints.omega_idle) and cmd.omega_c_ref == 0.0
    assert len(cmd.omega_e_pred) == len(cmd.omega_c_pred) == PRM.mpc.p
    for k in range(2, 42):
        cmd = c.step(_meas(5.0 + k * 0.01, launch_request=True))
    assert cmd.omega_c_ref == pytest.approx(180 * (3 * (0.4 / 2.6) ** 2 - 2 * (0.4 / 2.6) ** 3))
    off_grid = c.step(_meas(5.0 + 42 * 0.01 + 0.003, launch_request=True))  # jittered clock
    tau = (0.413) / 2.6
    assert off_grid.omega_c_ref == pytest.approx(180 * (3 * tau**2 - 2 * tau**3))


def test_locked_phase_hands_back_and_ramps_the_em_out():
    """At lock-up the engine goes on with the acceleration the car had (the final approach's measured clutch
    acceleration) over the locked driveline, without a torque step; that acceleration fades with T_accel, the
    EM is ramped out at em_rampout_rate and the clutch goes to rest (fully engaged)."""
    c, L = _run("hev", 210.0)
    k = int(np.flatnonzero(L["phase"] == LaunchPhase.Locked)[0])
    a_c = (L["omega_c"][k - 1] - L["omega_c"][k - 4]) / 0.03  # the clutch acceleration the final approach saw
    assert a_c > 5.0 and L["x_to_ref"][k] == 0.0
    assert L["T_m_ref"][k] == pytest.approx(L["T_m_ref"][k - 1] - PRM.launch.em_rampout_rate * 0.01)
    assert L["omega_e_ref"][k] == pytest.approx(L["omega_e"][k])  # the speed it holds starts where it is
    # no torque step: the first Locked request within 10 % of the last final-approach one
    assert abs(L["T_e_ref"][k] - L["T_e_ref"][k - 1]) < 0.1 * L["T_e_ref"][k - 1]
    # the acceleration fades: T_accel later the car's acceleration is about a third (1/e) of what it was
    n = int(round(PRM.launch.T_accel / 0.01))
    a_later = (L["omega_c"][k + n + 2] - L["omega_c"][k + n - 1]) / 0.03
    assert 0.15 * a_c < a_later < 0.6 * a_c
    assert c.step(_meas(10.0, omega_e=170.0, omega_c=170.0)).phase is LaunchPhase.Standby  # released: hand back


def test_nan_guard_replaces_non_finite_outputs_and_counts_them(monkeypatch):
    c = TcuController(PRM, "hev", 210.0, plausibility=False)
    c.step(_meas(0.0))
    monkeypatch.setattr(c.engine, "pedal", lambda T, w: float("nan"))
    monkeypatch.setattr(c.clutch, "position", lambda T: float("inf"))
    cmd = c.step(_meas(0.01, launch_request=True))
    assert cmd.accel_pedal_pct == 0.0
    assert cmd.x_to_ref_mm == 9.5 and cmd.T_fc_ref == 0.0  # clutch command replaced: opened
    assert c.nonfinite_count == 2
    fields = [cmd.accel_pedal_pct, cmd.T_e_ref, cmd.x_to_ref_mm, cmd.T_fc_ref, cmd.T_m_ref, cmd.theta_cm_hat,
              cmd.mpc_solve_time_us, cmd.omega_e_ref, cmd.omega_c_ref, cmd.mpc_slack,
              *cmd.omega_e_pred, *cmd.omega_c_pred]
    assert all(math.isfinite(x) for x in fields)


def test_nan_guard_replaces_the_fields_that_act_together(monkeypatch):
    """A non-finite engine torque idles the engine (pedal too), a non-finite EM torque disables the EM,
    a non-finite prediction is dropped; the clutch command, finite, is kept."""
    c = TcuController(PRM, "hev", 210.0)
    c.step(_meas(0.0))
    real = c.law.step

    def bad(*a):
        o = real(*a)
        return type(o)(**{**{f: getattr(o, f) for f in o.__slots__}, "T_e": float("nan"), "T_m": float("inf")})

    monkeypatch.setattr(c.law, "step", bad)
    cmd = c.step(_meas(0.01, launch_request=True))
    assert (cmd.T_e_ref, cmd.accel_pedal_pct) == (0.0, 0.0)
    assert (cmd.T_m_ref, cmd.motor_enable) == (0.0, False)
    assert cmd.phase is LaunchPhase.Slipping and cmd.T_fc_ref > 0.0 and cmd.x_to_ref_mm < 9.5
    assert c.nonfinite_count == 2


@pytest.mark.parametrize("name", ["mpc", "pi"])
def test_make_controller_builds_the_named_law_and_refuses_others(name):
    from tcu.control import make_controller

    c = make_controller(name, PRM, "ice", 150.0)
    assert c.law.name == name and c.mode == "ice" and c.limits == PRM.limits
    with pytest.raises(ValueError, match="controller"):
        make_controller("lqr", PRM, "ice")
