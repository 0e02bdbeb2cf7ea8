"""SafeState of the pure controller: outputs, the clutch hold/open rule, the last valid measurement,
the observer, power-up, and recovery only after the settle interval (tcu/control/controller.py).

The measurements are synthetic (speeds held while the clutch closes): the controllers run without the
plausibility checks, which tests/tcu/test_tcu_plausibility.py covers."""
from __future__ import annotations

import dataclasses

import pytest

from tcu.control import TcuController
from tcu.control.launch import LaunchInputs, next_phase
from tcu.interface import LaunchPhase as P
from tcu.interface import TcuMeasurement
from tcu.params import load_tcu_params

PRM = load_tcu_params()
SS = PRM.safe_state
TS = PRM.mpc.Ts
X_OPEN = PRM.clutch_model.x_stroke
#: an uphill launch starting: the clutch slips (85 rad/s), the car barely moves (omega_c < omega_c_safe)
UPHILL = dict(omega_e=85.0, omega_c=0.0, omega_w=0.0, T_w=902.0, slope_deg=10.0)


def meas(k: int, valid: bool = True, launch: bool = True, **kw) -> TcuMeasurement:
    """Step k's measurement (t = k Ts); ``valid=False`` names VEH_Speeds as lost, as the bus side does."""
    base = {**UPHILL, **kw}
    lost = () if valid else ("VEH_Speeds",)
    return TcuMeasurement(t=k * TS, launch_request=launch, valid=valid, lost_inputs=lost, **base)


def slipping(mode: str = "hev", n: int = 20, **kw) -> tuple[TcuController, object, int]:
    """A controller n steps into Slipping with the measurement ``UPHILL`` (+ kw); returns it, its last
    command and the next step index."""
    c = TcuController(PRM, mode, 210.0, plausibility=False)
    c.step(meas(0, launch=False, **kw))
    cmd = None
    for k in range(1, n + 1):
        cmd = c.step(meas(k, **kw))
    assert cmd.phase is P.Slipping and cmd.x_to_ref_mm < X_OPEN - 1.0  # a clutch past its kiss point
    if not kw:
        assert cmd.T_fc_ref > 30.0 and cmd.x_to_ref_mm < 4.0
    return c, cmd, n + 1


def assert_safe_outputs(cmd) -> None:
    assert cmd.phase is P.SafeState
    assert cmd.T_m_ref == 0.0 and cmd.motor_enable is False  # EM off
    assert cmd.accel_pedal_pct == 0.0 and cmd.T_e_ref == 0.0  # engine to idle (the ECM's governor)


# ------------------------------------------------------------------------------- outputs
def test_parameters_with_units_in_the_file():
    assert (SS.max_bad, SS.slope_hold, SS.omega_c_safe, SS.t_settle, SS.t_startup) == (3, 3.0, 90.0, 0.5, 1.0)
    assert isinstance(SS.max_bad, int)


@pytest.mark.parametrize("mode", ["hev", "ice"])
def test_em_off_and_pedal_zero_from_slipping(mode):
    c, last, k = slipping(mode)
    if mode == "hev":
        assert last.T_m_ref > 0.0 and last.motor_enable  # the EM was assisting
    cmd = c.step(meas(k, valid=False))
    assert_safe_outputs(cmd)
    assert cmd.invalid_inputs == ("VEH_Speeds",)  # the command says why


def test_safe_state_from_locked_and_from_standby():
    c = TcuController(PRM, "hev", 210.0, plausibility=False)
    c.step(meas(0, launch=False))
    assert_safe_outputs(c.step(meas(1, valid=False, launch=False)))  # from Standby
    c, _, k = slipping()
    locked = c.step(meas(k, omega_e=150.0, omega_c=150.0 - PRM.launch.eps_lock / 2))
    assert locked.phase is P.Locked
    cmd = c.step(meas(k + 1, valid=False, omega_e=150.0, omega_c=150.0 - PRM.launch.eps_lock / 2))
    assert_safe_outputs(cmd)
    assert cmd.x_to_ref_mm == X_OPEN and not cmd.clutch_held  # locked: opened


# ------------------------------------------------------------------------------- the clutch rule
def test_slope_slipping_slow_holds_the_last_commanded_position():
    c, last, k = slipping()
    for j in range(10):  # held, step after step, while the inputs stay invalid
        cmd = c.step(meas(k + j, valid=False))
        assert_safe_outputs(cmd)
        assert cmd.clutch_held and cmd.x_to_ref_mm == last.x_to_ref_mm and cmd.T_fc_ref == last.T_fc_ref


@pytest.mark.parametrize("slope", [0.0, 2.9, -2.9])
def test_flat_road_opens(slope):
    c, last, k = slipping(slope_deg=slope)
    cmd = c.step(meas(k, valid=False, slope_deg=slope))
    assert cmd.x_to_ref_mm == X_OPEN and cmd.T_fc_ref == 0.0 and not cmd.clutch_held


@pytest.mark.parametrize("slope", [SS.slope_hold, -10.0])
def test_the_slope_threshold_is_inclusive_and_on_the_magnitude(slope):
    c, last, k = slipping(slope_deg=slope)
    cmd = c.step(meas(k, valid=False, slope_deg=slope))
    assert cmd.clutch_held and cmd.x_to_ref_mm == last.x_to_ref_mm


@pytest.mark.parametrize("omega_c,held", [(SS.omega_c_safe - 0.5, True), (SS.omega_c_safe, False), (120.0, False)])
def test_fast_opens_slow_holds(omega_c, held):
    kw = dict(omega_c=omega_c, omega_e=omega_c + 40.0, omega_w=omega_c / 14.82)
    c, last, k = slipping(**kw)
    cmd = c.step(meas(k, valid=False, **kw))
    assert cmd.clutch_held is held
    assert cmd.x_to_ref_mm == (last.x_to_ref_mm if held else X_OPEN)


def test_locked_opens_even_slow_on_a_slope():
    c, last, k = slipping()
    # the last valid measurement before the fault shows no slip (|w_e - w_c| < eps_lock), slowly
    w = 60.0
    c.step(meas(k, omega_e=w + PRM.launch.eps_lock / 2, omega_c=w))
    cmd = c.step(meas(k + 1, valid=False, omega_e=w + 1.0, omega_c=w))
    assert cmd.x_to_ref_mm == X_OPEN and not cmd.clutch_held


def test_the_decision_uses_the_last_valid_measurement_not_the_stale_one():
    c, last, k = slipping()
    # the invalid measurement carries values that would open the clutch (flat, fast, no slip):
    # they are stale/untrusted, the last valid one (uphill, slow, slipping) decides
    cmd = c.step(meas(k, valid=False, slope_deg=0.0, omega_c=200.0, omega_e=200.0))
    assert cmd.clutch_held and cmd.x_to_ref_mm == last.x_to_ref_mm
    # and the other way round: last valid was fast, the stale values look like a slow slip
    c, last, k = slipping(omega_c=150.0, omega_e=190.0)
    cmd = c.step(meas(k, valid=False))
    assert not cmd.clutch_held and cmd.x_to_ref_mm == X_OPEN


def test_once_opened_the_clutch_is_not_closed_again_in_safe_state():
    c, last, k = slipping()
    assert c.step(meas(k, valid=False)).clutch_held
    opened = c.step(meas(k + 1, omega_c=120.0, omega_e=160.0))  # valid again (settling): now fast
    assert opened.phase is P.SafeState and opened.x_to_ref_mm == X_OPEN
    again = c.step(meas(k + 2))  # slow again: "hold the last command" = stay open
    assert again.phase is P.SafeState and again.x_to_ref_mm == X_OPEN


def test_safe_command_applies_the_same_rule():
    c, last, _ = slipping()
    cmd = c.safe_command()
    assert_safe_outputs(cmd)
    assert cmd.clutch_held and cmd.x_to_ref_mm == last.x_to_ref_mm
    c, _, _ = slipping(slope_deg=0.0)
    assert c.safe_command().x_to_ref_mm == X_OPEN


def test_the_observer_keeps_running_and_a_held_clutch_keeps_heating():
    held, _, k = slipping()
    opened, _, _ = slipping(slope_deg=1.0)  # same launch, flat enough to open
    theta0_h, theta0_o = held.theta_cm_hat, opened.theta_cm_hat
    for j in range(50):
        a = held.step(meas(k + j, valid=False))
        b = opened.step(meas(k + j, valid=False, slope_deg=1.0))
    assert a.clutch_held and not b.clutch_held
    assert a.theta_cm_hat > theta0_h + 0.5  # held and slipping: still heating (last known slip power)
    assert b.theta_cm_hat < theta0_o  # opened: cooling, the observer ran too


# ------------------------------------------------------------------------------- recovery
def test_recovery_only_after_the_settle_interval():
    c, _, k = slipping()
    assert c.step(meas(k, valid=False)).phase is P.SafeState
    n = round(SS.t_settle / TS)  # 50 steps after the last invalid one
    for j in range(1, n):
        assert c.step(meas(k + j, launch=False)).phase is P.SafeState, j  # valid, released, not settled
    assert c.step(meas(k + n, launch=False)).phase is P.Standby


def test_an_invalid_sample_restarts_the_settle_interval():
    c, _, k = slipping()
    c.step(meas(k, valid=False))
    for j in range(1, 40):
        c.step(meas(k + j, launch=False))
    k2 = k + 40
    assert c.step(meas(k2, valid=False, launch=False)).phase is P.SafeState  # a glitch
    n = round(SS.t_settle / TS)
    for j in range(1, n):
        assert c.step(meas(k2 + j, launch=False)).phase is P.SafeState
    assert c.step(meas(k2 + n, launch=False)).phase is P.Standby


def test_a_held_request_never_resumes_the_launch_release_then_press_starts_a_new_one():
    c, _, k = slipping()
    c.step(meas(k, valid=False))
    n = round(SS.t_settle / TS)
    for j in range(1, n):  # valid again, not yet settled
        assert c.step(meas(k + j, launch=True)).phase is P.SafeState
    for j in range(n, 3 * n):  # settled: Standby, but the request held through the fault launches nothing
        assert c.step(meas(k + j, launch=True)).phase is P.Standby
    k += 3 * n
    assert c.step(meas(k, launch=False)).phase is P.Standby  # released: armed again
    cmd = c.step(meas(k + 1, launch=True))  # pressed again: a new launch from its start
    assert cmd.phase is P.Slipping and cmd.omega_e_ref == pytest.approx(PRM.setpoints.omega_idle)


def test_state_machine_settled_and_starting_flags():
    for ph in P:
        assert next_phase(ph, LaunchInputs(False, False, False)) is P.SafeState
        exp = P.Standby if ph is P.Standby else P.SafeState
        assert next_phase(ph, LaunchInputs(False, False, False, starting=True)) is exp
    assert next_phase(P.SafeState, LaunchInputs(True, False, False, settled=False)) is P.SafeState
    assert next_phase(P.SafeState, LaunchInputs(True, False, False, settled=True)) is P.Standby
    assert next_phase(P.SafeState, LaunchInputs(True, True, False, settled=True)) is P.Standby
    assert next_phase(P.Standby, LaunchInputs(True, True, False, armed=False)) is P.Standby


# ------------------------------------------------------------------------------- power-up
def _awaiting(k: int, names=("ECM_Status",), **kw) -> TcuMeasurement:
    return dataclasses.replace(meas(k, launch=False, **kw), valid=False, lost_inputs=(), awaiting_inputs=names)


def test_power_up_awaits_inputs_in_standby_then_launches_normally():
    c = TcuController(PRM, "hev", 210.0, plausibility=False)
    for k in range(3):  # the actuators are not on the bus yet
        cmd = c.step(_awaiting(k))
        assert cmd.phase is P.Standby and cmd.x_to_ref_mm == X_OPEN and cmd.T_m_ref == 0.0
    assert c.step(dataclasses.replace(_awaiting(3), launch_request=True)).phase is P.Standby  # no launch
    assert c.step(meas(4, launch=False)).phase is P.Standby  # all there: no settle needed, never a fault
    assert c.step(meas(5)).phase is P.Slipping


def test_power_up_window_is_bounded_and_only_for_never_received_inputs():
    c = TcuController(PRM, "hev", 210.0, plausibility=False)
    n = round(SS.t_startup / TS)
    for k in range(n + 1):
        assert c.step(_awaiting(k)).phase is P.Standby, k
    assert c.step(_awaiting(n + 1)).phase is P.SafeState  # still missing after the window: a fault
    c = TcuController(PRM, "hev", 210.0, plausibility=False)
    lost = dataclasses.replace(_awaiting(0), lost_inputs=("DRV_Request",))
    assert c.step(lost).phase is P.SafeState  # lost (received before) is a fault at once
    c = TcuController(PRM, "hev", 210.0, plausibility=False)
    c.step(meas(0, launch=False))
    assert c.step(_awaiting(1)).phase is P.SafeState  # after a complete measurement: no more window
