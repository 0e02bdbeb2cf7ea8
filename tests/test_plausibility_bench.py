"""Plausibility on the whole bench (issue 12): no healthy launch trips a check, in any scenario, mode or control
law, nor at a low state of charge or with a hot EM winding (issue 21); a random stuck, offset or noisy speed,
actuator actual or battery value, at a random time of a random launch, never makes the TCU lock up with slip
and never stalls the engine where opening the clutch in the first step the fault shows would have saved it."""
from __future__ import annotations

import dataclasses

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from dbc.codec import Codec
from ecu_emulators.faults import parse_fault
from ecu_emulators.params import load_vehicle
from ecu_emulators.scenario import load_scenarios
from hil_bench.fault_report import FaultCase, first_shown_s, run_case
from hil_bench.launch import LaunchRun
from tcu.interface import LaunchPhase
from tcu.params import load_tcu_params
from test_faults import LOCKED_SLIP_BOUND_TICKS, OMEGA_STALL, locked_with_slip_ticks

VEHICLE, TCU = load_vehicle(), load_tcu_params()
#: the single launches (a stop-and-go cycle of ``n_launches`` is its own test, tests/test_stop_and_go.py)
SCENARIOS = {n: s for n, s in load_scenarios().items() if not s.cycle}
EPS_LOCK = TCU.launch.eps_lock
FROZEN_S = TCU.plausibility.frozen_window
#: the clutch actuator's top speed, mm/s: its lag on a full-stroke step starts at x_max / tau_c
X_TO_TOP_SPEED = VEHICLE.clutch_actuator.x_max / VEHICLE.clutch_actuator.tau_c


#: in real time the ECM samples the engine a task before the plant sends the clutch speed (a CAN trace of
#: paper-1, ICE, PI over udp_multicast: EngineSpeed a tick older, ~0.09 rad/s of slip once locked, beyond
#: eps_lock): delaying ECM_Status by a tick in lockstep makes the same skew. The Locked checks allow a
#: sample of it (without: 6 of the 12 skewed launches went to SafeState after the lock-up)
SKEWED = "delay:ECM_Status@0,delay=0.01"


@pytest.mark.parametrize("skew", [None, SKEWED], ids=["in-step", "engine-speed-a-sample-older"])
@pytest.mark.parametrize("controller", ["mpc", "pi"])
@pytest.mark.parametrize("mode", ["ice", "hev"])
@pytest.mark.parametrize("scenario", list(SCENARIOS))
def test_no_check_trips_on_a_healthy_launch(scenario, mode, controller, skew):
    injected = () if skew is None else (parse_fault(skew, Codec()),)
    run = LaunchRun(SCENARIOS[scenario], mode, VEHICLE, TCU, controller=controller, faults=injected)
    summary = run.run()
    tripped = [(k * 0.01, c.plausibility_faults) for k, c in enumerate(run.commands) if c.plausibility_faults]
    assert tripped == [] and not any(c.em_inhibited for c in run.commands)
    if skew is not None:
        assert not any(c.invalid_inputs for c in run.commands[1:])  # only the first step misses the late frame
    assert summary["lockup_time_s"] is not None


@pytest.mark.parametrize("controller", ["mpc", "pi"])
@pytest.mark.parametrize("battery", [dict(soc_0_pct=40.0), dict(soc_0_pct=30.0), dict(soc_0_pct=25.0),
                                     dict(theta_w_0_C=150.0), dict(theta_w_0_C=165.0)], ids=str)
@pytest.mark.slow
def test_no_battery_check_trips_at_a_low_soc_or_a_hot_winding(battery, controller):
    """The trade-off's launches (issue 21): the assist cut by the SOC reserve or the winding's derating, the pack
    at a lower voltage; no check trips, the EM is never switched off."""

    run = LaunchRun(dataclasses.replace(SCENARIOS["paper-2"], **battery), "hev", VEHICLE, TCU, controller=controller)
    summary = run.run()
    assert [(k * 0.01, c.plausibility_faults) for k, c in enumerate(run.commands) if c.plausibility_faults] == []
    assert not any(c.em_inhibited for c in run.commands) and summary["failure"] is None


#: the signals a fault may hit: a speed the TCU reads, or an actuator's actual, with the size of an offset
#: and a noise (signal units) that matter: up to a quarter of a launch's range
SIGNALS = {
    "VEH_Speeds.WheelSpeed": (8.0, 1.0), "VEH_Speeds.ClutchSpeed": (60.0, 10.0),
    "VEH_Speeds.VehicleSpeed": (30.0, 5.0), "CLU_Status.ThrowoutPosActual": (3.0, 0.5),
    "INV_Status.MotorTorqueActual": (60.0, 10.0), "ECM_Status.EngineTorqueActual": (80.0, 20.0),
    "INV_Status.DcCurrent": (150.0, 40.0), "BMS_Status.StateOfCharge": (20.0, 5.0), "BMS_Status.PackVoltage": (8.0, 3.0),
}
#: CLU_Status.ThrowoutPosActual is also the plant's clutch position: an offset of it moves the clutch, at
#: once or, as the actuator can, ramped in at its top speed (X_TO_TOP_SPEED)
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
    if kind == "offset" and sig == "CLU_Status.ThrowoutPosActual":
        opt += draw(st.sampled_from(["", f",slew={X_TO_TOP_SPEED:g}"]))
    return f"{kind}:{sig}@{start}{duration}{opt}"


def stall_beyond_any_clutch_reaction(spec: str, scenario: str, mode: str, controller: str) -> bool:
    """The engine stalls also with the clutch request fully open from the first step the fault shows:
    the clutch only opens as fast as its actuator, and no TCU that reads the bus knows sooner."""
    ref = run_case(FaultCase(spec, "", "x"), VEHICLE, TCU, scenario, mode, controller,
                   open_clutch_at=first_shown_s(spec))
    return ref["omega_e_min_rad_s"] <= OMEGA_STALL


@settings(max_examples=30, deadline=None)
@given(spec=faults(), scenario=st.sampled_from(sorted(SCENARIOS)), mode=st.sampled_from(["ice", "hev"]),
       controller=st.sampled_from(["mpc", "pi"]))
@example(spec="stuck:VEH_Speeds.WheelSpeed@1.0", scenario="paper-2", mode="hev", controller="mpc")
@example(spec="stuck:CLU_Status.ThrowoutPosActual@2.3", scenario="paper-2", mode="hev", controller="mpc")
@example(spec="stuck:ECM_Status.EngineSpeed@2.3", scenario="paper-1", mode="ice", controller="mpc")
@example(spec="offset:VEH_Speeds.ClutchSpeed@2.4,offset=-4.0", scenario="flat", mode="hev", controller="pi")
@example(spec="stuck:ECM_Status.EngineSpeed@2.5", scenario="paper-1", mode="ice", controller="pi")  # CI found it
@example(spec="offset:CLU_Status.ThrowoutPosActual@1.0,offset=-2.000", scenario="paper-1", mode="ice", controller="pi")
@example(spec="offset:CLU_Status.ThrowoutPosActual@0.9,offset=-3.0,slew=95", scenario="paper-1", mode="ice",
         controller="pi")  # a stall no clutch reaction saves (the test below)
@pytest.mark.slow
def test_a_random_sensor_or_actuator_fault_never_locks_up_with_slip_nor_stalls(spec, scenario, mode, controller):
    r = run_case(FaultCase(spec, "", "x"), VEHICLE, TCU, scenario, mode, controller)
    summary = {k: v for k, v in r.items() if k not in ("phases", "slip", "omega_e", "x_to")}
    if r["tcu_lockup_slip_rad_s"] is not None:
        t_lock = next(t for t, p in r["phases"] if p == LaunchPhase.Locked)
        # the lock-up decision takes the engine speed a sample older as well (real-time skew,
        # tcu/control/plausibility.py): ε_lock plus what a step of either speed's motion makes of the slip
        w, s = r["omega_e"], r["slip"]
        at = lambda d, t: d[min(d, key=lambda k: abs(k - t))]  # noqa: E731
        omega_c = lambda t: at(w, t) - at(s, t)  # noqa: E731
        bound = EPS_LOCK + max(abs(at(w, t_lock) - at(w, t_lock - 0.01)), abs(omega_c(t_lock) - omega_c(t_lock - 0.01)))
        t0 = float(spec.split("@")[1].split("+")[0].split(",")[0])
        if spec.startswith("stuck:ECM_Status.EngineSpeed") and t_lock - t0 <= FROZEN_S + 0.01 + 1e-9:
            # stuck in the last frozen_window before the lock-up (tcu/control/plausibility.py): locked
            # with the slip the true engine moved since (the Locked slip check sees it after)
            bound += abs(at(w, t_lock) - at(w, t0))
        assert abs(r["tcu_lockup_slip_rad_s"]) <= bound, summary  # lock-up declared without slip
    assert locked_with_slip_ticks(r) <= LOCKED_SLIP_BOUND_TICKS, summary  # a clutch that slips is not Locked
    # never a stall that opening the clutch as soon as the fault shows would have saved
    assert r["omega_e_min_rad_s"] > OMEGA_STALL or stall_beyond_any_clutch_reaction(spec, scenario, mode, controller), \
        summary


def test_a_clutch_clamping_2_mm_deeper_at_once_near_no_kill_is_opened_in_the_step_it_shows():
    # the PI law runs the engine 11 rad/s above no-kill at 1.0 s; the clutch clamps 2 mm deeper at once. Eq. (1)
    # with the actual position sees the deceleration before omega_e shows it: the clutch is opened in the step
    # the position arrives, and the engine keeps its torque while it is dragged (it fell to 31.6 rad/s when
    # the TCU waited for omega_e and went to pedal 0)
    r = run_case(FaultCase("offset:CLU_Status.ThrowoutPosActual@1.0,offset=-2.000", "", "x"), VEHICLE, TCU,
                 "paper-1", "ice", "pi")
    assert r["detected_by"] == ["engine_underspeed"] and r["reaction_after_ms"] == 0.0
    assert r["omega_e_min_rad_s"] > OMEGA_STALL


def test_a_clutch_closing_3_mm_beyond_its_request_at_the_actuators_top_speed_is_opened_as_the_reference_does():
    # paper-1 under the PI law at 0.9 s: the TCU opens the clutch in the first step the ramp shows (10 ms), as
    # the reference does, and the clutch opens through its lag. Before issue 20 the engine fell below the stall
    # speed there (37 rad/s: beyond any clutch reaction); the PI law's floor (its clutch drags the engine towards
    # 85 rad/s no faster than exp(-4 t)) keeps it 10 rad/s further from no-kill, and the engine now stays above
    # the stall speed, as the reference's does, and a step sooner adds margin
    spec = f"offset:CLU_Status.ThrowoutPosActual@0.9,offset=-3.0,slew={X_TO_TOP_SPEED:g}"
    case, t_show = FaultCase(spec, "", "x"), first_shown_s(spec)
    r = run_case(case, VEHICLE, TCU, "paper-1", "ice", "pi")
    ref = run_case(case, VEHICLE, TCU, "paper-1", "ice", "pi", open_clutch_at=t_show)
    sooner = run_case(case, VEHICLE, TCU, "paper-1", "ice", "pi", open_clutch_at=t_show - TCU.mpc.Ts)
    assert t_show == pytest.approx(0.91) and r["reaction_after_ms"] == 10.0
    assert ref["omega_e_min_rad_s"] == pytest.approx(r["omega_e_min_rad_s"]) and r["omega_e_min_rad_s"] > OMEGA_STALL
    assert sooner["omega_e_min_rad_s"] > r["omega_e_min_rad_s"]
