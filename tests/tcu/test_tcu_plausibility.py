"""The plausibility checks (tcu/control/plausibility.py): their bands from first principles, their
reactions in the controller, and closed loops against the independent simple plant
(tests/tcu/tcu_simple_plant.py), with faults injected where a real car has them."""
from __future__ import annotations

import dataclasses
import math

import pytest
from tcu_simple_plant import R1RD, R2RD, SimplePlant

from tcu.control import TcuController
from tcu.control.launch import LaunchInputs, next_phase
from tcu.control.plausibility import CHECKS, EM_OFF, OPEN_CLUTCH, SAFE_STATE, Debounce, EngineBand, LagBand, Plausibility, Window
from tcu.control.inversions import EngineMapInverse
from tcu.interface import LaunchPhase as P
from tcu.interface import TcuMeasurement
from tcu.params import load_tcu_params

PRM = load_tcu_params()
PL = PRM.plausibility
TS = PRM.mpc.Ts
T_REQ = 0.2


# ------------------------------------------------------------------------------- the bands
def test_lag_band_spans_a_faster_lag_on_the_last_request_and_a_slower_one_on_the_one_before():
    tau, spread = 0.1, 0.3
    band = LagBand(tau, spread, TS)
    band.reset(9.5)
    lo, hi = band.step(0.0, 9.5)  # the request steps from 9.5 to 0 mm; the one before was 9.5
    assert lo == pytest.approx(9.5 * math.exp(-TS / (tau * 0.7)))  # the fast lag moved
    assert hi == pytest.approx(9.5)  # the slow one still acts on the old request
    lo, hi = band.step(0.0, 0.0)
    assert lo == pytest.approx(9.5 * math.exp(-2 * TS / (tau * 0.7)))
    assert hi == pytest.approx(9.5 * math.exp(-TS / (tau * 1.3)))


def test_an_actuator_with_the_nominal_lag_stays_in_its_band_and_a_twice_slower_one_leaves_it():
    tau = PRM.model.tau_c
    band = LagBand(tau, PRM.envelope.tau_c_rel, TS)
    requests = [9.5] * 5 + [3.0] * 40 + [6.0] * 30 + [0.0] * 40 + [9.5] * 40
    for tau_true, inside in ((tau, True), (2 * tau, False)):
        x = 9.5
        band.reset(x)
        prev = requests[0]
        out = []
        for r in requests:
            x += (1.0 - math.exp(-TS / tau_true)) * (r - x)  # the actuator answers this step's request
            lo, hi = band.step(r, prev)
            out.append(not lo - PL.x_to_tol <= x <= hi + PL.x_to_tol)
            prev = r
        assert (not any(out)) is inside


def test_the_clutch_band_follows_the_thermal_estimate_it_is_read_at():
    """The lowest clutch torque fades with the estimate (the fade table): one checker whose estimate moves
    through the table gives at each estimate the band of a fresh checker there, and the band narrows as the
    clutch heats."""
    chk, x = Plausibility(PRM, "hev"), 3.0
    lows = []
    for theta in (150.0, 260.0, 320.0, math.nan, 260.0):
        chk.theta_hat = theta
        fresh = Plausibility(PRM, "hev")
        fresh.theta_hat = theta
        assert chk._clutch_band(x, x) == fresh._clutch_band(x, x)
        lows.append(chk._clutch_band(x, x)[0])
    assert lows[0] > lows[1] > lows[2] > lows[3] > 0.0  # no estimate: the hottest row's factor
    assert lows[4] == lows[1]


def test_engine_band_builds_the_torque_above_the_na_level_between_the_two_turbo_lags():
    """The band spans every engine of the envelope: the low bound is the weakest (lowest T_NA, slowest
    turbo, full-load curve 10 % low), the high bound the strongest (highest T_NA, quickest, 10 % high)."""
    eng, env = EngineMapInverse(PRM.engine_map), PRM.envelope
    band = EngineBand(eng, (env.T_NA_min, env.T_NA_max), (env.tau_tb_min, env.tau_tb_max), env.T_fl_rel, TS)
    w = 183.0  # on the full-load plateau: T_fl = 334 N m (parameters.md 1.6)
    assert eng.full_load(w) == pytest.approx(334.0)
    fl_lo, fl_hi = 334.0 * (1 - env.T_fl_rel), 334.0 * (1 + env.T_fl_rel)
    band.step(0.0, 0.0, w)  # from a closed throttle
    for n in range(1, 31):
        lo, hi = band.step(100.0, 100.0, w)  # full pedal
        z_slow = 1.0 - math.exp(-n * TS / env.tau_tb_max)
        assert lo == pytest.approx(env.T_NA_min + z_slow * (fl_lo - env.T_NA_min))
        assert hi <= fl_hi + 1e-9
    # the high bound starts fully built up (the widest band after a reset), falls for the one closed-throttle
    # step and builds up again with the fast lag
    a_f = 1.0 - math.exp(-TS / env.tau_tb_min)
    z_fast = 1.0 - a_f * (1.0 - a_f) ** 30
    assert hi == pytest.approx(env.T_NA_max + z_fast * (fl_hi - env.T_NA_max), abs=1e-6)


def test_window_and_debounce():
    win = Window(3)
    assert not win.push(1.0, 0.0, 0.5) and not win.push(1.0, 0.0, 0.5)  # not full yet
    assert win.push(1.0, 0.0, 0.5)  # 3 > 1.5
    assert not win.push(-2.0, 0.0, 2.0)  # 1 + 1 - 2 = 0 in [0, 3]
    d = Debounce(3)
    assert [d.update(x) for x in (True, True, False, True, True, True)] == [False] * 5 + [True]


def test_every_check_has_a_reaction_and_only_the_em_ones_leave_the_launch_running():
    assert {c.reaction for c in CHECKS.values()} == {SAFE_STATE, OPEN_CLUTCH, EM_OFF}
    assert {n for n, c in CHECKS.items() if c.reaction == EM_OFF} == {"inverter_fault", "motor_torque", "bms_fault",
                                                                       "dc_current", "state_of_charge", "pack_voltage"}
    assert {n for n, c in CHECKS.items() if c.reaction == OPEN_CLUTCH} == {"engine_underspeed", "engine_acceleration",
                                                                             "engine_speed_frozen"}


def test_an_implausible_measurement_is_safe_state_from_every_phase_power_up_included():
    for ph in P:
        assert next_phase(ph, LaunchInputs(True, True, True, plausible=False)) is P.SafeState
        assert next_phase(ph, LaunchInputs(False, False, False, starting=True, plausible=False)) is P.SafeState


# ------------------------------------------------------------------------------- closed loops
def launch(mode="hev", theta_0=210.0, gain=1.0, hook=None, t_end=3.6, brake=False):
    """The real controller against the simple plant; ``hook(plant, meas, t) -> meas`` injects a fault
    (it may also act on the plant: a stuck actuator). Returns [(t, meas, cmd, plant_omega_e, slip)]."""
    c = TcuController(PRM, mode, theta_0)
    plant = SimplePlant(s=1 if mode == "hev" else 0, clutch_gain=gain, report_brake_in_T_w=brake)
    rows = []
    for k in range(round(t_end / TS)):
        t = k * TS
        meas = dataclasses.replace(plant.measure(t, t >= T_REQ - 1e-9), v_kmh=3.6 * 0.31 * plant.omega_w)
        if hook is not None:
            meas = hook(plant, meas, t)
        cmd = c.step(meas)
        rows.append((t, meas, cmd, plant.omega_e, plant.omega_e - R1RD * plant.omega_w))
        plant.advance(cmd, TS)
    return rows


def first(rows, pred):
    return next((t for t, m, c, *_ in rows if pred(m, c)), None)


@pytest.mark.parametrize("mode", ["ice", "hev"])
@pytest.mark.parametrize("gain", [0.85, 1.15])
@pytest.mark.parametrize("brake", [False, True])
def test_no_check_trips_on_a_healthy_launch_against_an_independent_plant(mode, gain, brake):
    rows = launch(mode, gain=gain, brake=brake)
    assert not [(t, c.plausibility_faults) for t, m, c, *_ in rows if c.plausibility_faults]
    assert first(rows, lambda m, c: c.phase is P.Locked) is not None


def _at(t0, fn):
    return lambda plant, meas, t: fn(plant, meas) if t >= t0 - 1e-9 else meas


def test_stuck_wheel_speed_is_out_of_gear_within_its_bound_and_never_locks():
    t0, stuck = 1.0, {}
    rows = launch(hook=_at(t0, lambda p, m: dataclasses.replace(
        m, omega_w=stuck.setdefault("w", m.omega_w), v_kmh=3.6 * 0.31 * stuck["w"])))
    t_det = first(rows, lambda m, c: "gear_speeds" in c.plausibility_faults)
    # independent bound: omega_c runs away from the stuck r1 rd omega_w at the clutch's acceleration;
    # past gear_tol + gear_rel omega_c, then gear_debounce
    w_c = {round(t, 2): m.omega_c for t, m, *_ in rows}
    acc = (w_c[round(t0 + 0.05, 2)] - w_c[t0]) / 0.05
    bound = (PL.gear_tol + PL.gear_rel * w_c[t0] + 1.0) / acc + PL.gear_debounce + TS
    assert t_det is not None and t_det - t0 <= bound
    assert first(rows, lambda m, c: c.phase is P.Locked) is None
    assert all(c.phase is P.SafeState for t, m, c, *_ in rows if t >= t_det)
    assert min(we for *_, we, _ in rows) > 40.0  # no stall


def test_a_stuck_clutch_actuator_is_found_before_it_can_lock_up_with_slip():
    t0, held = 1.0, {}

    def stuck(plant, meas):
        plant.x_to = held.setdefault("x", plant.x_to)  # the actuator does not move any more
        return dataclasses.replace(meas, x_to_actual_mm=plant.x_to)

    rows = launch(hook=_at(t0, stuck))
    t_det = first(rows, lambda m, c: "clutch_position" in c.plausibility_faults)
    assert t_det is not None
    for t, m, c, we, slip in rows:
        if c.phase is P.Locked:
            assert abs(slip) <= PRM.launch.eps_lock  # Locked only without slip


def test_an_inverter_fault_bit_switches_the_em_off_at_once_and_the_launch_goes_on_to_lock_up():
    t0 = 1.0
    rows = launch(hook=_at(t0, lambda p, m: dataclasses.replace(m, inverter_fault=True)))
    before = [c for t, m, c, *_ in rows if t0 - 0.2 <= t < t0]
    after = [c for t, m, c, *_ in rows if t >= t0]
    assert max(c.T_m_ref for c in before) > 50.0  # it was assisting
    assert all(c.T_m_ref == 0.0 and not c.motor_enable and c.em_inhibited for c in after)
    assert all(c.phase is not P.SafeState for c in after)
    assert any(c.phase is P.Locked for c in after)


def test_a_bms_fault_bit_switches_the_em_off_at_once_and_the_launch_goes_on_to_lock_up():
    t0 = 1.0
    rows = launch(hook=_at(t0, lambda p, m: dataclasses.replace(m, bms_fault=True)))
    before = [c for t, m, c, *_ in rows if t0 - 0.2 <= t < t0]
    after = [c for t, m, c, *_ in rows if t >= t0]
    assert max(c.T_m_ref for c in before) > 50.0 and not any(c.em_inhibited for c in before)
    assert all(c.T_m_ref == 0.0 and not c.motor_enable and c.em_inhibited for c in after)
    assert after[0].plausibility_faults == ("bms_fault",)
    assert all(c.phase is not P.SafeState for c in after) and any(c.phase is P.Locked for c in after)


class Pack:
    """A 48 V pack and an EM's DC side for the battery checks, with their own numbers against the TCU's nominal
    ones ([battery]): 10 % less capacity (9 Ah: aged), 20 % more resistance (30 mOhm), an EM whose losses are
    0.06 W/(N m)^2 T^2 + 40 W; the cells' OCV table is the datasheet's (the TCU's copy). The BMS's status every
    100 ms (its values held between), the inverter's current every step."""

    def __init__(self, soc: float = 70.0) -> None:
        self.soc, self.I, self.k = soc, 0.0, 0
        self.status = self._status()

    def _status(self) -> dict:
        V = PRM.battery.ocv(self.soc) - self.I * 0.030
        return dict(soc_pct=round(self.soc / 0.2) * 0.2, V_pack=round(V, 1), I_pack=round(self.I / 2.0) * 2.0,
                    theta_bat=25.0, I_dis_max=300.0)

    def __call__(self, plant, m: TcuMeasurement, t: float) -> TcuMeasurement:
        w_m = R2RD * plant.omega_w
        V = self.status["V_pack"]
        self.I = (plant.T_m * w_m + 0.06 * plant.T_m ** 2 + (40.0 if plant.T_m > 0.0 else 0.0)) / V
        self.soc -= 100.0 * self.I * TS / (3600.0 * 9.0)
        if self.k % 10 == 0:
            self.status = self._status()
        self.k += 1
        return dataclasses.replace(m, I_dc=round(self.I * 4.0) / 4.0, **self.status)


def test_the_battery_checks_pass_a_pack_and_em_other_than_the_nominal_ones():
    rows = launch(hook=Pack())
    assert max(m.I_dc for t, m, *_ in rows) > 100.0  # the EM drew from the pack
    assert not [(t, c.plausibility_faults) for t, m, c, *_ in rows if c.plausibility_faults]
    assert any(c.phase is P.Locked for t, m, c, *_ in rows)


@pytest.mark.parametrize("check,lie", [
    ("dc_current", lambda m: dataclasses.replace(m, I_dc=0.0)),  # a current sensor that reads nothing
    ("dc_current", lambda m: dataclasses.replace(m, I_dc=m.I_dc + 60.0)),
    ("state_of_charge", lambda m: dataclasses.replace(m, soc_pct=m.soc_pct + 5.0)),
    ("pack_voltage", lambda m: dataclasses.replace(m, V_pack=m.V_pack - 5.0)),
    ("pack_voltage", lambda m: dataclasses.replace(m, V_pack=m.V_pack + 3.0)),
], ids=["dc-current-0", "dc-current+60A", "soc+5%", "voltage-5V", "voltage+3V"])
def test_a_lying_battery_value_switches_the_em_off_within_its_debounce(check, lie):
    t0, pack = 1.0, Pack()
    rows = launch(hook=lambda p, m, t: lie(pack(p, m, t)) if t >= t0 - 1e-9 else pack(p, m, t))
    t_det = first(rows, lambda m, c: c.em_inhibited)
    debounce = {"dc_current": PL.I_dc_debounce, "state_of_charge": PL.soc_debounce, "pack_voltage": PL.V_pack_debounce}
    assert t_det is not None and t_det - t0 <= debounce[check] + TS + 1e-9
    faults = next(c.plausibility_faults for t, m, c, *_ in rows if t == t_det)
    assert check in faults
    assert first(rows, lambda m, c: c.phase is P.SafeState) is None and any(c.phase is P.Locked for t, m, c, *_ in rows)


def test_a_stale_bms_status_is_no_lie_but_a_fault():
    """A lost BMS_Status (its values the last frame's, its fault bit the DBC's SafeValue): the EM off for the
    launch by bms_fault, none of the checks that read its stale values."""
    t0, pack = 1.0, Pack()
    stale = {}

    def lost(p, m, t):
        m = pack(p, m, t)
        if t < t0 - 1e-9:
            return m
        s = stale.setdefault("s", {k: getattr(m, k) for k in ("soc_pct", "V_pack", "I_pack")})
        return dataclasses.replace(m, **s, I_dis_max=0.0, bms_fault=True, degraded_inputs=("BMS_Status",))

    rows = launch(hook=lost)
    faults = {f for t, m, c, *_ in rows for f in c.plausibility_faults}
    assert faults == {"bms_fault"} and first(rows, lambda m, c: c.em_inhibited) == pytest.approx(t0)


def test_an_actuator_fault_bit_is_safe_state_at_once():
    t0 = 1.0
    rows = launch(hook=_at(t0, lambda p, m: dataclasses.replace(m, actuator_fault=True)))
    assert first(rows, lambda m, c: c.phase is P.SafeState) == pytest.approx(t0)


def test_an_em_that_gives_nothing_is_switched_off_within_its_lag_band_and_debounce():
    t0 = 0.6  # scenario 2: the EM assists from the start

    def dead(plant, meas):
        plant.T_m = 0.0
        return dataclasses.replace(meas, T_m_actual=0.0)

    rows = launch(hook=_at(t0, dead))
    t_det = first(rows, lambda m, c: c.em_inhibited)
    assert t_det is not None and t_det - t0 <= PL.T_m_debounce + 2 * TS
    assert first(rows, lambda m, c: c.phase is P.SafeState) is None


def test_an_engine_torque_report_above_the_pedal_request_is_safe_state():
    # the ECM reports 60 N m more than it gives: out of the map's band, and the engine does not
    # accelerate as that torque would make it (whichever check is first)
    # (the band spans every engine of the envelope: one that gives up to 160 N m at once and builds its boost
    # in 0.2 s, full load +10 %; the report leaves it once the engine's true torque plus 60 N m is above what
    # the quickest engine of the envelope could give for the pedal requests: 0.4 s here, 0.1 s with the
    # nominal engine's band before the envelope)
    t0 = 1.0
    rows = launch(hook=_at(t0, lambda p, m: dataclasses.replace(m, T_e_actual=m.T_e_actual + 60.0)))
    t_det = first(rows, lambda m, c: {"engine_torque", "engine_acceleration"} & set(c.plausibility_faults))
    assert t_det is not None and t_det - t0 <= 0.45
    assert first(rows, lambda m, c: c.phase is P.SafeState) == t_det
    assert first(rows, lambda m, c: "engine_torque" in c.plausibility_faults) is not None  # and the map's band


def test_an_engine_that_gives_nothing_is_found_by_its_torque_within_the_debounce():
    t0 = 1.0

    def dead(plant, meas):
        plant.z_tb = 0.0
        return dataclasses.replace(meas, T_e_actual=0.0)

    rows = launch(hook=_at(t0, dead), t_end=1.3)
    t_det = first(rows, lambda m, c: c.plausibility_faults)
    assert t_det is not None and t_det - t0 <= PL.T_e_debounce + 2 * TS


def test_a_wrong_vehicle_speed_is_safe_state():
    rows = launch(hook=_at(1.0, lambda p, m: dataclasses.replace(m, v_kmh=m.v_kmh + 5.0)))
    t_det = first(rows, lambda m, c: "vehicle_speed" in c.plausibility_faults)
    assert t_det is not None and t_det - 1.0 <= PL.v_debounce + TS


def test_engine_over_speed_takes_the_pedal_back():
    rows = launch(hook=_at(1.0, lambda p, m: dataclasses.replace(m, omega_e=PRM.limits.omega_e_max + 5.0)))
    cmds = [c for t, m, c, *_ in rows if t >= 1.0 + PL.speed_limit_debounce]
    assert all(c.phase is P.SafeState and c.accel_pedal_pct == 0.0 for c in cmds)


def test_no_kill_opens_the_clutch_in_safe_state_even_where_the_rule_would_hold_it():
    # uphill, slipping slowly: the SafeState rule holds the clutch; a falling engine makes it open
    t0 = 0.8

    def dragging(plant, meas):
        plant.omega_e = max(40.0, plant.omega_e - 6.0)  # something drags the engine down, 600 rad/s^2
        return dataclasses.replace(meas, omega_e=plant.omega_e)

    rows = launch(hook=_at(t0, dragging), t_end=1.2)
    det = next((t, c) for t, m, c, *_ in rows if "engine_underspeed" in c.plausibility_faults)
    t_det, cmd = det
    assert cmd.phase is P.SafeState and cmd.x_to_ref_mm == PRM.clutch_model.x_stroke and not cmd.clutch_held
    # predictive: before the engine is below 80 rad/s (it loses 6 rad/s a step from ~95-130)
    w_e = {round(t, 2): m.omega_e for t, m, *_ in rows}
    assert w_e[round(t_det, 2)] > PRM.limits.omega_e_min


def test_a_clutch_that_clamps_deeper_at_once_is_opened_in_the_step_its_position_arrives():
    # the clutch slams 2.5 mm deeper at 0.9 s (and stays, with the request, 2.5 mm deeper): eq. (1) with the
    # actual position predicts the engine below no-kill before omega_e has moved, so the clutch is opened in
    # that step, and the engine keeps its torque while the clutch drags it (pedal 0 would take it away)
    t0, off = 0.9, 2.5

    def clamping(plant, meas):
        plant.x_to = max(0.0, plant.x_to - off) if not clamping.done else plant.x_to
        clamping.done = True
        return dataclasses.replace(meas, x_to_actual_mm=plant.x_to)

    clamping.done = False
    rows = launch("ice", hook=_at(t0, clamping), t_end=1.3)
    (_, m, c, *_), (_, m_before, c_before, *_) = [r for r in rows if r[0] >= t0 - 1e-9][0], rows[round(t0 / TS) - 1]
    assert "engine_underspeed" in c.plausibility_faults and c.phase is P.SafeState  # the step the position arrives
    assert m.omega_e >= m_before.omega_e > PRM.limits.omega_e_min  # omega_e still rises: the prediction saw it
    assert c.x_to_ref_mm == PRM.clutch_model.x_stroke and c.accel_pedal_pct == c_before.accel_pedal_pct > 0.0
    # once the engine is no longer dragged towards no-kill, SafeState idles it (pedal 0)
    assert [c for t, m, c, *_ in rows][-1].accel_pedal_pct == 0.0


def test_eq1s_prediction_drags_the_engine_no_lower_than_the_clutch_speed():
    # a clamped clutch drags the engine to the clutch's speed at most: locked at 110 rad/s with the two speeds a
    # jitter apart (0.3 rad/s > eps_lock), its full capacity predicts nothing; the same clutch at 20 rad/s does
    from tcu.control.plausibility import Plausibility
    base = SimplePlant(s=0).measure(1.0, True)
    locked = dataclasses.replace(base, x_to_actual_mm=0.5, T_e_actual=150.0, omega_e=110.3, omega_c=110.0,
                                 omega_w=110.0 / R1RD)
    assert locked.omega_e - locked.omega_c > PRM.launch.eps_lock
    assert "engine_underspeed" not in Plausibility(PRM, "ice").update(locked, None, P.Locked).suspects
    # slipping at 20 rad/s, the clutch clamped in full against an engine giving 30 N m: even the envelope's
    # weakest clutch (0.51 x the nominal capacity, faded as at 350 degC: no estimate given) drags it below no-kill
    slipping = dataclasses.replace(locked, omega_e=110.0, omega_c=20.0, omega_w=20.0 / R1RD, T_e_actual=30.0)
    assert "engine_underspeed" in Plausibility(PRM, "ice").update(slipping, None, P.Slipping).suspects


def test_lock_up_needs_the_wheel_path_too():
    # omega_c says synchronised, the wheel speed (r1 rd omega_w) does not: no lock-up, and out of gear
    t0 = 1.0

    def near(plant, meas):
        return dataclasses.replace(meas, omega_c=meas.omega_e - 0.5 * PRM.launch.eps_lock)

    rows = launch(hook=_at(t0, near), t_end=1.3)
    assert all(c.phase is not P.Locked for t, m, c, *_ in rows)
    assert first(rows, lambda m, c: c.phase is P.SafeState) is not None


def test_an_engine_speed_offset_shows_once_locked_with_the_clutch_clamped():
    # an offset of omega_e alone cannot be seen while the clutch slips (no second engine sensor, the
    # derivative is right): the lock-up is off by the offset, and once locked the slip shows it
    off = -3.0
    rows = launch(hook=_at(0.0, lambda p, m: dataclasses.replace(m, omega_e=m.omega_e + off)))
    t_lock = first(rows, lambda m, c: c.phase is P.Locked)
    assert t_lock is not None
    t_det = first(rows, lambda m, c: c.plausibility_faults)
    # seen only after the lock-up: a slip where the locked driveline has none (the locked model of the
    # accelerations, or the Locked slip once the clutch is clamped)
    assert t_det is not None and t_lock < t_det <= t_lock + 0.2
    slip_at_lock = next(s for t, m, c, we, s in rows if t == t_lock)
    assert abs(slip_at_lock) <= PRM.launch.eps_lock + abs(off)


@pytest.mark.parametrize("ahead_s", [0.5, 0.1, 0.02])
def test_a_stuck_engine_speed_is_refused_for_lock_up_and_a_fault_within_its_debounce(ahead_s):
    # both lock-up paths share omega_e: stuck, omega_c would rise to its frozen value. Refused once it
    # has not moved for frozen_window, a fault after frozen_debounce; stuck in the final approach (20 ms before
    # the lock-up), its engine law sees a stuck engine as one that does not decelerate and the real engine
    # flares: no lock-up either. Should a lock-up come before the check (within frozen_window of the fault:
    # the final approach's timing is the faulty run's own), it is with no more slip than the engine moved
    # since, and a check sees it once locked. The engine flaring under a stuck speed may show in eq. (1)'s band
    # first (engine_acceleration): either check, within frozen_debounce
    t_lock0 = first(launch(), lambda m, c: c.phase is P.Locked)
    t0, held = round(t_lock0 - ahead_s, 2), {}
    rows = launch(hook=_at(t0, lambda p, m: dataclasses.replace(m, omega_e=held.setdefault("w", m.omega_e))))
    t_lock = first(rows, lambda m, c: c.phase is P.Locked)
    t_safe = first(rows, lambda m, c: c.phase is P.SafeState)
    if t_lock is None:
        t_det = first(rows, lambda m, c: bool({"engine_speed_frozen", "engine_acceleration"}
                                              & set(c.plausibility_faults)))
        assert t_det is not None and t_safe - t0 <= PL.frozen_debounce + TS
        if ahead_s > PL.frozen_window + TS:
            assert t_det == t_safe and all(c.phase is P.SafeState for t, m, c, *_ in rows if t >= t_det)
    else:
        assert t_lock - t0 <= PL.frozen_window + TS  # the lock-up came before the stuck speed could show
        engine = {round(t, 2): we for t, m, c, we, _ in rows}
        slip = next(s for t, m, c, we, s in rows if t == t_lock)
        assert abs(slip) <= PRM.launch.eps_lock + abs(engine[round(t_lock, 2)] - engine[t0])
        assert first(rows, lambda m, c: c.plausibility_faults and m.t > t_lock) <= t_lock + 0.2
    assert min(we for *_, we, _ in rows) > PRM.limits.omega_e_min  # never a stall


def _frozen_run(refs: list[float]) -> list[tuple[str, ...]]:
    """The plausibility checks' suspects over a slipping clutch past its kiss point whose engine speed stays
    at 187.17 rad/s while the clutch speed rises, each step's command asking for ``refs[k]``."""
    from tcu.control.plausibility import Plausibility
    from tcu.interface import TcuMeasurement
    ctl = TcuController(PRM, "hev", 100.0)
    base = ctl.step(TcuMeasurement(0.0, 187.17, 100.0, 100.0 / R1RD, 0.0))
    chk, out, prev = Plausibility(PRM, "hev"), [], None
    for k, ref in enumerate(refs):
        m = TcuMeasurement(k * TS, 187.17, 100.0 + k, (100.0 + k) / R1RD, 0.0, T_e_actual=80.0, x_to_actual_mm=2.8)
        cmd = dataclasses.replace(base, phase=P.Slipping, omega_e_ref=ref, accel_pedal_pct=30.0, x_to_ref_mm=2.8,
                                  T_fc_ref=75.0)
        out.append(chk.update(m, prev, P.Slipping).suspects)
        prev = cmd
    return out


def test_an_engine_speed_held_where_it_was_asked_is_not_frozen_one_held_off_its_request_is():
    """An engine held on its plateau (the set point's crest, a final approach that balances the clutch's
    rise against the planned slip) is what was asked: not suspect. The same constant speed while the
    engine speed asked moves (here 0.1 rad/s a step) is suspect from frozen_window on."""
    n, w = 20, round(PL.frozen_window / TS) + 2  # from the step the window holds commands only
    held = _frozen_run([187.17] * n)
    assert not any("engine_speed_frozen" in s for s in held[w:])
    moving = _frozen_run([190.0 - 0.1 * k for k in range(n)])
    k_suspect = next(k for k, s in enumerate(moving) if "engine_speed_frozen" in s)
    assert k_suspect <= w and all("engine_speed_frozen" in s for s in moving[w:])
