"""Plausibility on the whole bench (issue 12): no healthy launch trips a check, in any scenario, mode or
control law; a random stuck, offset or noisy speed or actuator actual, at a random time of a random
launch, never makes the TCU lock up with slip and never stalls the engine."""
from __future__ import annotations

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from ecu_emulators.params import load_vehicle
from ecu_emulators.scenario import load_scenarios
from hil_bench.fault_report import FaultCase, run_case
from hil_bench.launch import LaunchRun
from tcu.interface import LaunchPhase
from tcu.params import load_tcu_params
from test_faults import LOCKED_SLIP_BOUND_TICKS, OMEGA_STALL, locked_with_slip_ticks

VEHICLE, TCU = load_vehicle(), load_tcu_params()
SCENARIOS = load_scenarios()
EPS_LOCK = TCU.launch.eps_lock
FROZEN_S = TCU.plausibility.frozen_window


@pytest.mark.parametrize("controller", ["mpc", "pi"])
@pytest.mark.parametrize("mode", ["ice", "hev"])
@pytest.mark.parametrize("scenario", list(SCENARIOS))
def test_no_check_trips_on_a_healthy_launch(scenario, mode, controller):
    run = LaunchRun(SCENARIOS[scenario], mode, VEHICLE, TCU, controller=controller)
    summary = run.run()
    tripped = [(k * 0.01, c.plausibility_faults) for k, c in enumerate(run.commands) if c.plausibility_faults]
    assert tripped == [] and not any(c.em_inhibited for c in run.commands)
    assert summary["lockup_time_s"] is not None


#: the signals a fault may hit: a speed the TCU reads, or an actuator's actual, with the size of an offset
#: and a noise (signal units) that matter: up to a quarter of a launch's range
SIGNALS = {
    "VEH_Speeds.WheelSpeed": (8.0, 1.0), "VEH_Speeds.ClutchSpeed": (60.0, 10.0),
    "VEH_Speeds.VehicleSpeed": (30.0, 5.0), "CLU_Status.ThrowoutPosActual": (3.0, 0.5),
    "INV_Status.MotorTorqueActual": (60.0, 10.0), "ECM_Status.EngineTorqueActual": (80.0, 20.0),
}
#: ECM_Status.EngineSpeed is drawn only stuck: ω_e has no second sensor while the clutch slips, so an
#: offset or a noise of it shifts the lock-up by itself (both slip paths share it) and is seen only once
#: locked (tests/tcu/test_tcu_plausibility.py shows both)


@st.composite
def faults(draw) -> str:
    start = draw(st.floats(0.3, 3.0).map(lambda x: round(x, 2)))
    duration = draw(st.one_of(st.just(""), st.floats(0.05, 1.0).map(lambda x: f"+{x:.2f}")))
    if draw(st.integers(0, 9)) == 0:
        return f"stuck:ECM_Status.EngineSpeed@{start}{duration}"
    sig = draw(st.sampled_from(sorted(SIGNALS)))
    kind = draw(st.sampled_from(["stuck", "offset", "noise"]))
    o, n = SIGNALS[sig]
    opt = {"stuck": "",
           "offset": f",offset={draw(st.floats(-o, o)):.3f}",
           "noise": f",sigma={draw(st.floats(0.05, n)):.3f},seed={draw(st.integers(0, 99))}"}[kind]
    return f"{kind}:{sig}@{start}{duration}{opt}"


@settings(max_examples=30, deadline=None)
@given(spec=faults(), scenario=st.sampled_from(sorted(SCENARIOS)), mode=st.sampled_from(["ice", "hev"]),
       controller=st.sampled_from(["mpc", "pi"]))
@example(spec="stuck:VEH_Speeds.WheelSpeed@1.0", scenario="paper-2", mode="hev", controller="mpc")
@example(spec="stuck:CLU_Status.ThrowoutPosActual@2.3", scenario="paper-2", mode="hev", controller="mpc")
@example(spec="stuck:ECM_Status.EngineSpeed@2.3", scenario="paper-1", mode="ice", controller="mpc")
@example(spec="offset:VEH_Speeds.ClutchSpeed@2.4,offset=-4.0", scenario="flat", mode="hev", controller="pi")
@example(spec="stuck:ECM_Status.EngineSpeed@2.5", scenario="paper-1", mode="ice", controller="pi")  # CI found it
def test_a_random_sensor_or_actuator_fault_never_locks_up_with_slip_nor_stalls(spec, scenario, mode, controller):
    r = run_case(FaultCase(spec, "", "x"), VEHICLE, TCU, scenario, mode, controller)
    summary = {k: v for k, v in r.items() if k not in ("phases", "slip", "omega_e", "x_to")}
    if r["tcu_lockup_slip_rad_s"] is not None:
        bound = EPS_LOCK
        t_lock = next(t for t, p in r["phases"] if p == LaunchPhase.Locked)
        t0 = float(spec.split("@")[1].split("+")[0].split(",")[0])
        if spec.startswith("stuck:ECM_Status.EngineSpeed") and t_lock - t0 <= FROZEN_S + 0.01 + 1e-9:
            # stuck in the last frozen_window before the lock-up (tcu/control/plausibility.py): locked
            # with the slip the true engine moved since (the Locked slip check sees it after)
            w = r["omega_e"]
            at = lambda t: w[min(w, key=lambda k: abs(k - t))]  # noqa: E731
            bound += abs(at(t_lock) - at(t0))
        assert abs(r["tcu_lockup_slip_rad_s"]) <= bound, summary  # lock-up declared without slip
    assert locked_with_slip_ticks(r) <= LOCKED_SLIP_BOUND_TICKS, summary  # a clutch that slips is not Locked
    assert r["omega_e_min_rad_s"] > OMEGA_STALL, summary  # never a stall


@pytest.mark.xfail(strict=True, reason="open (issue 12): an actuator that clamps 2 mm deeper at once, with the PI law's "
                   "engine 11 rad/s above no-kill, drags the engine to 31.8 rad/s before the clutch, opened one tick "
                   "later, can follow its 0.1 s lag; found by the property test above when its source changed")
def test_a_clutch_clamping_2_mm_deeper_at_once_near_no_kill_does_not_stall_the_engine():
    r = run_case(FaultCase("offset:CLU_Status.ThrowoutPosActual@1.0,offset=-2.000", "", "x"), VEHICLE, TCU,
                 "paper-1", "ice", "pi")
    assert "engine_underspeed" in r["detected_by"] and r["reaction_after_ms"] <= 20.0  # the reaction is there
    assert r["omega_e_min_rad_s"] > OMEGA_STALL  # but the engine falls below the stall speed first
