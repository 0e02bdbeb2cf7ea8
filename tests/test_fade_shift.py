"""Fade protection's shift (issue 22, item 3): a launch that STARTS warned of fade (the estimate at or above
``[fade].theta_warn`` at the launch request) has the EM assist from its first step (HEV) and plans its lock-up at
``t_lock x [fade].t_lock_factor`` in ICE (``t_lock_factor_hev``, 1 by default, in HEV); a launch that becomes warned
on its way, and the paper's launches, are unchanged.
Each launch in process on the bus (lockstep), against the same launch with ``[fade].shift`` 0."""
from __future__ import annotations

import dataclasses
from typing import Any

import pytest

from ecu_emulators.params import load_vehicle
from ecu_emulators.scenario import get_scenario
from hil_bench.launch import LaunchRun
from tcu.control.controller import TcuController
from tcu.control.em_limits import EmLimits
from tcu.control.launch import EmSwitch
from tcu.interface import LaunchPhase
from tcu.params import load_tcu_params

VEHICLE: Any = load_vehicle()
TCU = load_tcu_params()
#: the same TCU with the shift off: a warned launch launched as any other
UNSHIFTED = dataclasses.replace(TCU, fade=dataclasses.replace(TCU.fade, shift=0))
#: the TCU with the HEV's warned launch engaged sooner too (t_lock_factor_hev as the ICE's 0.75, its value until
#: the per-mode factor)
HEV_SHORT = dataclasses.replace(TCU, fade=dataclasses.replace(TCU.fade, t_lock_factor_hev=TCU.fade.t_lock_factor))
#: the paper's scenario 2 (10 deg uphill) with the clutch at 240 degC: warned from the request on
HOT = dataclasses.replace(get_scenario("paper-2"), theta_0_C=240.0)


@dataclasses.dataclass
class Launch:
    summary: dict
    #: every TCU step of the run: (measurement, command)
    steps: list
    warned: bool
    law: str

    def slipping(self) -> list:
        return [(m, c) for m, c in self.steps if c.phase is LaunchPhase.Slipping]


def launch(scenario, mode: str, tcu=TCU, law: str = "mpc") -> Launch:
    steps: list = []
    ctl: list = []
    step = TcuController.step

    def recorded(self, meas):
        cmd = step(self, meas)
        steps.append((meas, cmd))
        ctl[:] = [self]
        return cmd

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(TcuController, "step", recorded)
        summary = LaunchRun(scenario, mode, VEHICLE, tcu, controller=law).run()
    return Launch(summary, steps, ctl[0].launch_warned, law)


@pytest.fixture(scope="module", params=[("ice", "mpc"), ("hev", "mpc"), ("ice", "pi"), ("hev", "pi")],
                ids=lambda p: "-".join(p))
def hot(request) -> tuple[Launch, Launch]:
    """The hot launch with the shift and without it, under each law (in HEV with the shorter engagement of
    ``HEV_SHORT``: the default's HEV keeps t_lock, test below)."""
    mode, law = request.param
    return launch(HOT, mode, HEV_SHORT, law=law), launch(HOT, mode, UNSHIFTED, law)


def test_a_warned_launch_locks_up_sooner_and_puts_less_slip_energy_in(hot):
    shifted, unshifted = hot
    s, u = shifted.summary, unshifted.summary
    print(f"\n{s['mode']} {shifted.law} 240 degC: lock-up {s['lockup_time_s']} s / {u['lockup_time_s']} s unshifted, slip energy "
          f"{s['slip_energy_kJ']} / {u['slip_energy_kJ']} kJ, peak {s['theta_cm_peak_C']} / {u['theta_cm_peak_C']} degC, "
          f"jerk at lock-up {s['lockup_jerk_m_s3']} / {u['lockup_jerk_m_s3']}, in the slip {s['jerk_max_slip_m_s3']} / "
          f"{u['jerk_max_slip_m_s3']} m/s^3")
    assert shifted.warned and not unshifted.warned
    assert shifted.slipping()[0][1].fade_warning  # warned at the request
    assert s["failure"] is None and u["failure"] is None and s["constraint_violations"] == 0
    # the set points lock up 0.65 s sooner (2.6 s x 0.25); the boost-limited engine follows them with a lag
    assert s["lockup_time_s"] < u["lockup_time_s"] - 0.3
    assert s["slip_energy_kJ"] < u["slip_energy_kJ"] - 0.15
    assert s["omega_e_min_rad_s"] >= TCU.limits.omega_e_min  # no-kill kept
    # the shorter engagement's set points (t_lock x factor), not the default's, at the same time after the request
    ref = [c.omega_c_ref for _, c in shifted.slipping()]
    ref_u = [c.omega_c_ref for _, c in unshifted.slipping()]
    assert ref[100] > ref_u[100] * 1.3


@pytest.mark.parametrize("law", ["mpc", "pi"])
def test_a_warned_hev_launch_keeps_its_lock_up_time_by_default(law):
    """``t_lock_factor_hev`` 1: the warned HEV launch has the set points of any launch; with the default theta_on
    (200 degC, below the warning) its EM assists from the first step anyway, so it is the unshifted launch figure
    for figure; the same launch with the ICE's factor locks up sooner (the parameter acts)."""
    assert TCU.fade.t_lock_factor_hev == 1.0 and TCU.fade.t_lock_factor < 1.0
    shifted, unshifted = launch(HOT, "hev", law=law), launch(HOT, "hev", UNSHIFTED, law)
    short = launch(HOT, "hev", HEV_SHORT, law)
    print(f"\nhev {law} 240 degC: peak {shifted.summary['theta_cm_peak_C']} degC, lock-up {shifted.summary['lockup_time_s']} s;"
          f" with t_lock_factor_hev {TCU.fade.t_lock_factor}: {short.summary['theta_cm_peak_C']} degC, "
          f"{short.summary['lockup_time_s']} s, jerk at lock-up {short.summary['lockup_jerk_m_s3']} / "
          f"{shifted.summary['lockup_jerk_m_s3']} m/s^3")
    assert shifted.warned and short.warned and not unshifted.warned
    assert [c.omega_c_ref for _, c in shifted.slipping()] == [c.omega_c_ref for _, c in unshifted.slipping()]
    assert shifted.summary == unshifted.summary
    assert short.summary["lockup_time_s"] < shifted.summary["lockup_time_s"] - 0.3


def test_a_warned_hev_launch_assists_from_its_first_step_inside_the_em_and_battery_limits():
    """With theta_on raised above the launch's estimate, only the warning switches the EM on: from the first
    Slipping step, for the whole slip; unwarned, the same launch never assists."""
    la = dataclasses.replace(TCU.launch, theta_on=300.0)
    shifted = launch(HOT, "hev", dataclasses.replace(TCU, launch=la))
    unshifted = launch(HOT, "hev", dataclasses.replace(UNSHIFTED, launch=la))
    slip = shifted.slipping()
    assert shifted.warned and all(c.em_assist_active for _, c in slip)
    assert slip[0][1].motor_enable and slip[0][1].T_m_ref > 0.0
    assert not any(c.em_assist_active or c.T_m_ref > 0.0 for _, c in unshifted.slipping())
    assert shifted.summary["theta_cm_rise_C"] < unshifted.summary["theta_cm_rise_C"] - 5.0
    _inside_the_limits(shifted)


def test_a_warned_hev_launch_at_low_soc_stays_inside_the_reserve_s_bound():
    """At 30 % the SOC reserve allows half the assist (tcu.toml [battery]: full at 35 %, none at 25 %): the warned
    launch's EM, on from its start, stays under that bound at every step."""
    low = launch(dataclasses.replace(HOT, soc_0_pct=30.0), "hev")
    slip = low.slipping()
    assert low.warned and slip[0][1].em_assist_active
    assert low.summary["em_assist_limited_s"] > 1.0  # the bound cut the assist for most of the launch
    assert max(c.T_m_ref for _, c in slip) < 0.6 * TCU.limits.T_m_max
    _inside_the_limits(low)


def _inside_the_limits(run: Launch) -> None:
    """Every command's EM torque under the bound (9') of its measurement, recomputed here from the EM's and the
    BMS's figures (tcu.control.em_limits), and under the inverter's available torque."""
    limits = EmLimits(TCU, "hev")
    for meas, cmd in run.steps:
        assert cmd.T_m_ref <= limits.bound(meas) + 1e-9, meas.t
        if cmd.T_m_ref > 0.0:
            assert cmd.T_m_ref <= meas.T_m_available + 1e-9, meas.t


@pytest.mark.parametrize("mode", ["ice", "hev"])
def test_a_launch_that_becomes_warned_on_its_way_and_the_paper_launches_are_unchanged(mode):
    """paper-2 starts at 210 degC, below the warning, and passes 230 degC in its slip: the shift changes nothing
    of it (the summary is the unshifted launch's, figure for figure); paper-1 is never warned."""
    for name, crosses in (("paper-2", True), ("paper-1", False)):
        sc = get_scenario(name)
        shifted, unshifted = launch(sc, mode), launch(sc, mode, UNSHIFTED)
        warnings = [c.fade_warning for _, c in shifted.slipping()]
        assert not warnings[0] and any(warnings) is crosses, name
        assert not shifted.warned
        assert shifted.summary == unshifted.summary, name


def test_the_em_switch_of_a_warned_launch_is_on_from_its_first_update():
    sw = EmSwitch(200.0, 10.0, hev=True)
    sw.reset(warned=True)
    assert sw.update(20.0) and sw.update(-40.0)  # whatever the estimate, for the whole launch
    assert not sw.update(20.0, available=False)  # an EM switched off by a fault stays off
    sw.reset()
    assert not sw.update(199.0) and sw.update(200.0) and sw.update(190.5) and not sw.update(189.9)
    ice = EmSwitch(200.0, 10.0, hev=False)
    ice.reset(warned=True)
    assert not ice.update(250.0)  # no EM in ICE mode
