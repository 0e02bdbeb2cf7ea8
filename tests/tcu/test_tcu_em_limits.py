"""The EM torque bound of each step (tcu/control/em_limits.py, issue 21 item 4): constraint (9) inside the EM's
available torque, the BMS's discharge current at the pack voltage and the SOC reserve, in both control laws,
against hand-computed values and in closed loops against the independent simple plant."""
from __future__ import annotations

import dataclasses
import math

import pytest

from tcu.control import TcuController
from tcu.control.em_limits import EmLimits
from tcu.interface import LaunchPhase as P
from tcu.interface import MpcStatus, TcuMeasurement
from tcu.params import load_tcu_params

PRM = load_tcu_params()
B = PRM.battery
T_MAX = PRM.limits.T_m_max
HEV = EmLimits(PRM, "hev")


def meas(**kw) -> TcuMeasurement:
    return TcuMeasurement(t=0.0, omega_e=150.0, omega_c=12.0 * 14.82, omega_w=12.0, T_w=902.0, **kw)


def test_no_limit_reported_bounds_nothing_and_ice_mode_has_no_em_torque():
    assert HEV.bound(meas()) == T_MAX
    assert EmLimits(PRM, "ice").bound(meas(T_m_available=140.0, I_dis_max=300.0, V_pack=45.0)) == 0.0


def test_the_available_torque_bounds_it():
    assert HEV.bound(meas(T_m_available=70.0)) == 70.0
    assert HEV.bound(meas(T_m_available=200.0)) == T_MAX
    assert HEV.bound(meas(T_m_available=math.nan)) == 0.0  # not known: nothing


def test_the_battery_bound_is_the_discharge_current_at_the_pack_voltage_over_the_em_speed():
    # 150 A at 45 V through eta_em, at omega_m = r_2 r_d omega_w = 5.187 x 12 rad/s
    w_m = 1.33 * 3.9 * 12.0
    assert HEV.bound(meas(I_dis_max=150.0, V_pack=45.0)) == pytest.approx(150.0 * 45.0 * B.eta_em / w_m)
    assert 150.0 * 45.0 * B.eta_em / w_m < 100.0
    assert HEV.bound(meas(I_dis_max=300.0, V_pack=45.0)) == T_MAX  # 184 N m: above T_m,max
    # at a standstill it divides by omega_m_min, not by 0: far above T_m,max
    assert HEV.bound(dataclasses.replace(meas(I_dis_max=300.0, V_pack=45.0), omega_w=0.0)) == T_MAX
    # rolling back: the speed's magnitude
    assert HEV.bound(dataclasses.replace(meas(I_dis_max=150.0, V_pack=45.0), omega_w=-12.0)) == pytest.approx(
        150.0 * 45.0 * B.eta_em / w_m)
    # the rotor's own speed (INV_Status.MotorSpeed) where the measurement has it, not r_2 r_d omega_w
    assert HEV.bound(meas(I_dis_max=100.0, V_pack=45.0, omega_m=30.0)) == pytest.approx(100.0 * 45.0 * B.eta_em / 30.0)
    # no discharge allowed (or no voltage known): no torque at any speed, a standstill's copper loss draws current too
    for w in (0.0, 12.0):
        assert HEV.bound(dataclasses.replace(meas(I_dis_max=0.0, V_pack=45.0), omega_w=w)) == 0.0
        assert HEV.bound(dataclasses.replace(meas(I_dis_max=300.0), omega_w=w)) == 0.0  # V_pack NaN


@pytest.mark.parametrize("soc,share", [(70.0, 1.0), (35.0, 1.0), (30.0, 0.5), (27.5, 0.25), (25.0, 0.0),
                                       (10.0, 0.0), (math.nan, 1.0)])
def test_the_soc_reserve_shrinks_the_assist_linearly_below_it(soc, share):
    assert (B.soc_reserve, B.soc_assist_min) == (35.0, 25.0)  # the policy of tcu.toml [battery], its sources there
    assert HEV.bound(meas(soc_pct=soc)) == pytest.approx(share * T_MAX)
    assert HEV.bound(meas(soc_pct=soc, T_m_available=70.0)) == pytest.approx(share * 70.0)


# ------------------------------------------------------------------------------- in the control laws
def launch(law: str, bound_at, t_end: float = 3.6):
    """The real controller (scenario 2: the EM assists from the start) against the simple plant, the inverter's
    available torque ``bound_at(t)`` reported each step. Returns [(t, cmd)]."""
    from tcu_simple_plant import SimplePlant

    c = TcuController(PRM, "hev", 210.0, law=law)
    plant = SimplePlant(s=1)
    rows = []
    for k in range(round(t_end / PRM.mpc.Ts)):
        t = k * PRM.mpc.Ts
        m = dataclasses.replace(plant.measure(t, t >= 0.2 - 1e-9), v_kmh=3.6 * 0.31 * plant.omega_w,
                                T_m_available=bound_at(t))
        cmd = c.step(m)
        rows.append((t, cmd))
        plant.advance(cmd, PRM.mpc.Ts)
    return rows


@pytest.mark.parametrize("law", ["mpc", "pi"])
def test_both_laws_keep_the_em_inside_the_step_bound_and_report_the_assist_limited(law):
    rows = launch(law, lambda t: 70.0)
    slipping = [c for t, c in rows if c.phase is P.Slipping and c.em_assist_active]
    assert len(slipping) > 100
    assert all(c.T_m_ref <= 70.0 + 1e-9 and c.T_m_bound == 70.0 for t, c in rows)
    assert max(c.T_m_ref for c in slipping) == pytest.approx(70.0, abs=0.5)  # the target pulls it onto the bound
    assert sum(c.em_limited for c in slipping) > 0.8 * len(slipping)
    assert any(c.phase is P.Locked for t, c in rows) and not any(c.plausibility_faults for t, c in rows)
    full = launch(law, lambda t: 140.0)
    assert not any(c.em_limited for t, c in full) and max(c.T_m_ref for t, c in full) > 130.0


def test_a_bound_that_moves_every_100_ms_costs_the_mpc_no_iteration_limit():
    """INV_Thermal comes every 100 ms: a bound stepping between 140 and 60 N m at each frame. Each step is a new
    upper bound of the same QP (no new structure): OSQP never reaches its iteration cap, and the EM follows."""
    rows = launch("mpc", lambda t: 140.0 if int(t / 0.1) % 2 else 60.0)
    slipping = [c for t, c in rows if c.phase is P.Slipping and c.mpc_status is not MpcStatus.Inactive]
    assert slipping and not [c.mpc_status for c in slipping if c.mpc_status >= MpcStatus.MaxIterReached]
    assert max(c.mpc_iterations for c in slipping) < PRM.mpc.max_iter
    assert all(c.T_m_ref <= c.T_m_bound + 1e-9 for t, c in rows)
    print(f"\nbound stepping 140/60 N m every 100 ms: {max(c.mpc_iterations for c in slipping)} ADMM iterations "
          f"at most, {sum(c.mpc_iterations for c in slipping) / len(slipping):.1f} a step")


def test_the_final_approach_and_the_ramp_out_stay_inside_a_bound_that_falls():
    rows = launch("mpc", lambda t: 140.0 if t < 2.0 else 30.0)
    late = [c for t, c in rows if t >= 2.0]
    assert all(c.T_m_ref <= 30.0 + 1e-9 for c in late)
    assert any(c.phase is P.Locked and c.T_m_ref > 0.0 for c in late)  # ramped out from the bound
    assert max(c.T_m_ref for t, c in rows if t < 2.0) > 130.0


def test_the_em_bound_is_applied_in_the_locked_phase_too():
    rows = launch("pi", lambda t: 140.0)
    t_lock = next(t for t, c in rows if c.phase is P.Locked)
    assert [c.T_m_ref for t, c in rows if t >= t_lock][:3] == pytest.approx([138.0, 136.0, 134.0], abs=2.5)  # ramp-out
    capped = launch("pi", lambda t: 140.0 if t < t_lock else 10.0)
    assert all(c.T_m_ref <= 10.0 + 1e-9 for t, c in capped if t >= t_lock)


def test_an_em_its_bound_allows_nothing_is_not_enabled():
    """A bound of 0 (no torque available, no discharge, the SOC reserve spent): the assist is on and cut, the
    inverter not enabled (enabled with no torque its own and its iron losses would drain the pack)."""
    rows = launch("mpc", lambda t: 0.0)
    slipping = [c for t, c in rows if c.phase is P.Slipping]
    assert all(c.em_assist_active and c.em_limited for c in slipping[:100])
    assert not any(c.motor_enable or c.T_m_ref > 0.0 for t, c in rows)
