"""The stop-and-go cycle (issue 22): twenty uphill launches in a row, the clutch, EM and battery carried from one
to the next; its pieces (the driver, the brakes, regeneration, the TCU's stop) and hil-launch's per-launch results."""
from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
from typing import Any

import pytest

import hil_bench.launch as launch_mod
from dbc.cli import raise_if_stopped
from dbc.summary import cycle_summary
from ecu_emulators.inverter.model import Inverter, regen_torque
from ecu_emulators.params import load_vehicle
from ecu_emulators.plant.driveline import driveline_constants, slipping_rates
from ecu_emulators.plant.driver import BRAKE, CRUISE, DRIVE, STAND, CycleDriver
from ecu_emulators.plant.model import VehiclePlant
from ecu_emulators.scenario import DEFAULT_SCENARIOS, load_scenarios
from hil_bench.hil_launch import main as hil_launch_main
from hil_bench.launch import LaunchRun
from tcu.control.controller import TcuController
from tcu.control.em_limits import EmLimits
from tcu.control.launch import LaunchInputs, next_phase
from tcu.interface import LaunchPhase, TcuMeasurement
from tcu.params import load_tcu_params

VEHICLE: Any = load_vehicle()  # the registry's dataclass, one field per node: made at run time
TCU = load_tcu_params()
SCENARIO = load_scenarios()["stop-and-go"]
R2RD = VEHICLE.plant.driveline.r_2 * VEHICLE.plant.driveline.r_d


# ----------------------------------------------------------------------------------------------- the default cycle
@dataclasses.dataclass
class Cycle:
    run: LaunchRun
    summary: dict
    #: per tick: (t, plant outputs, the BMS's true SOC in %)
    ticks: list


def run_cycle(mode: str, scenario=SCENARIO) -> Cycle:
    """One cycle in lockstep, with the plant's and the BMS's truth sampled every tick."""
    ticks: list = []
    built: list = []
    build, record = launch_mod.build_nodes, launch_mod.record_plant

    def build_nodes(*a, **kw):
        built.append(build(*a, **kw))
        return built[-1]

    def record_plant(rec, plant):
        record(rec, plant)
        ticks.append((plant.model.t, plant.model.outputs, 100.0 * built[-1]["bms"].model.soc))

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(launch_mod, "build_nodes", build_nodes)
        mp.setattr(launch_mod, "record_plant", record_plant)
        run = LaunchRun(scenario, mode, VEHICLE, TCU)
        summary = run.run()
    return Cycle(run, summary, ticks)


@pytest.fixture(scope="module", params=["ice", "hev"])
def cycle(request) -> Cycle:
    return run_cycle(request.param)


@pytest.mark.slow
def test_no_fade_warning_in_the_default_cycle_s_first_launch(cycle):
    first = cycle.summary["launches"][0]
    assert first["fade_warning"] is False and first["launch_inhibited_s"] == 0.0
    assert not any(r["fade_warning_at_start"] for r in cycle.summary["launches"])  # no launch is shifted
    print(f"{cycle.run.mode}: overheat_warning_launch = {cycle.summary['overheat_warning_launch']}")


@pytest.mark.slow
def test_every_launch_of_the_default_cycle_locks_up(cycle):
    s, driver = cycle.summary, cycle.run.nodes["plant"].model.driver
    n = int(SCENARIO.n_launches)
    assert n == 20 and len(driver.launch_times) == n and len(driver.stop_times) == n and driver.done
    assert len(s["launches"]) == n and s["failure"] is None, s["failure"]
    assert all(r["lockup_time_s"] is not None and r["failure"] is None for r in s["launches"]), s["launches"]
    assert s["safe_state_time_s"] is None and s["constraint_violations"] == 0
    assert s["omega_e_min_rad_s"] >= TCU.limits.omega_e_min  # the clutch opened before every stop's no-kill
    # each launch's figures come from its own frames: the slip energy of the launches adds up to the cycle's
    assert sum(r["slip_energy_kJ"] for r in s["launches"]) == pytest.approx(s["slip_energy_kJ"], abs=0.01)
    assert s["duration_s"] == pytest.approx(driver.stop_times[-1] + VEHICLE.plant.driver.hold_end_s, abs=0.02)
    print(f"{cycle.run.mode}: " + ", ".join(f"{r['theta_cm_peak_C']:.1f}" for r in s["launches"]))


@pytest.mark.slow
def test_the_clutch_is_open_at_every_standstill(cycle):
    """From the first launch on, whenever the car stands stopped (the driver on the brake, no request) the clutch has
    no clamp force (the TCU opened it before the stop) and the TCU is in Standby; every stop has such ticks."""
    t0 = cycle.run.nodes["plant"].model.driver.launch_times[0]
    # each tick's truth (after the plant's integration) and the command the TCU sent in that tick
    standing = [(t, o, c) for (t, o, _), c in zip(cycle.ticks, cycle.run.commands)
                if t > t0 + 0.5 and o.omega_w == 0.0 and not o.launch_request]  # stopped (not a launch's start)
    assert standing
    for t, o, c in standing:
        assert o.T_fc_capacity == 0.0 and o.T_fc == 0.0, (t, o)
        assert c.phase is LaunchPhase.Standby and c.x_to_ref_mm == TCU.clutch_model.x_stroke, (t, c)
    for t_stop in cycle.run.nodes["plant"].model.driver.stop_times:
        assert any(abs(t - t_stop) < 0.02 for t, _, _ in standing), t_stop


@pytest.mark.slow
def test_regeneration_puts_charge_back_while_braking(cycle):
    """HEV: over each stop's braking the pack's true SOC rises (the EM regenerates inside the charge limit) and the
    summary counts the energy put back; ICE: the EM never turns, the SOC does not move."""
    brake_spans, start = [], None
    for t, o, soc in cycle.ticks:
        braking = o.launch_request and o.brake_pedal_pct > 0.0
        if braking and start is None:
            start = soc
        elif not braking and start is not None:
            brake_spans.append((start, soc))
            start = None
    assert len(brake_spans) == int(SCENARIO.n_launches)
    socs = [soc for _, _, soc in cycle.ticks]
    if cycle.run.mode == "hev":
        assert all(end > begin for begin, end in brake_spans), brake_spans
        assert cycle.summary["regen_energy_Wh"] > 0.0
        print("SOC gained per stop, %:", [round(end - begin, 3) for begin, end in brake_spans])
    else:
        assert all(end == begin for begin, end in brake_spans) and cycle.summary["regen_energy_Wh"] == 0.0
        assert max(socs) == min(socs)
    bms = VEHICLE.bms
    assert bms.soc_min <= min(socs) and max(socs) <= bms.soc_max  # inside the BMS's window


@pytest.mark.slow
def test_the_estimate_cools_over_each_gap_as_the_plant_does(cycle):
    """Over each standstill (the clutch open, eq. (5) with beta = 0) the TCU's estimate cools by what the
    plant's truth cools (the error is printed): the observer carried through the whole cycle."""
    driver = cycle.run.nodes["plant"].model.driver
    tick = lambda t: round(t / 0.01)  # noqa: E731  (the tick whose integration ends at t)
    theta = [o.theta_cm for _, o, _ in cycle.ticks]
    hat = [c.theta_cm_hat for c in cycle.run.commands]
    errors = []
    for t_stop, t_next in zip(driver.stop_times, driver.launch_times[1:]):
        a, b = tick(t_stop), tick(t_next) - 1  # the gap's ticks, the next launch's request not yet seen
        d_true, d_hat = theta[b] - theta[a], hat[b] - hat[a]
        assert d_true < -1.0  # it cools
        errors.append(d_hat - d_true)
    print(f"{cycle.run.mode}: estimate's cooling minus the plant's over the {len(errors)} gaps, K: "
          + ", ".join(f"{e:+.2f}" for e in errors))
    # the estimate's slip power differs a little from the truth's, launch after launch (measured: at most 0.54 K
    # less cooling over a 15 s gap by the 20th launch); an observer that did not cool in Standby misses 10-20 K
    assert max(map(abs, errors)) < 1.0


# ----------------------------------------------------------------------------------------------- the pieces
def test_the_cycle_driver_repeats_its_loop_with_seeded_gaps():
    p = VEHICLE.plant.driver
    make = lambda seed: CycleDriver(p, 3, 0.2, 30.0, 12.0, 1.0, 8.0, 15.0, 2.0, seed)  # noqa: E731
    assert make(22).gaps == make(22).gaps != make(23).gaps
    assert all(13.0 <= g <= 17.0 for g in make(22).gaps)
    d, t, v, seen = make(22), 0.0, 0.0, []
    while not d.done and t < 200.0:  # a toy car: the driver's pedal or brake sets its acceleration
        req, pedal, brake = d.update(t, v, v <= 0.0)
        seen.append(d.phase)
        if brake >= 100.0:
            assert not req and pedal == 0.0 and v == 0.0
        v = max(0.0, v + 0.01 * (2.0 * (pedal - 25.0) / 10.0 - 4.0 * brake))
        t += 0.01
    assert d.done and len(d.launch_times) == len(d.stop_times) == 3
    assert [b - a for a, b in zip(d.stop_times, d.launch_times[1:])] == pytest.approx(d.gaps, abs=0.011)
    order = [ph for i, ph in enumerate(seen) if i == 0 or ph != seen[i - 1]]
    assert order == [STAND] + [DRIVE, CRUISE, BRAKE, STAND] * 3


def test_the_service_brakes_decelerate_by_eq_3_and_blend_the_regeneration_in():
    c = driveline_constants(VEHICLE.plant, 0.0)
    T_fb = 400.0
    _, dww, T_brake = slipping_rates(85.0, 5.0, 0.0, 0.0, 0.0, True, c, T_fb)
    assert T_brake == T_fb
    assert dww == pytest.approx(-(T_fb + c.T_grade_roll + c.k_aero * 25.0 + c.B_slip * 5.0) / c.J_v)
    plant = VehiclePlant(VEHICLE.plant, SCENARIO)
    gain = VEHICLE.plant.brakes.T_fb_max / 100.0
    assert plant.brake_torque(8.0, 0.0) == pytest.approx(8.0 * gain)
    assert plant.brake_torque(8.0, -20.0) == pytest.approx(8.0 * gain - R2RD * 20.0)  # the EM brakes part of it
    assert plant.brake_torque(8.0, -140.0) == 0.0 and plant.brake_torque(0.0, -50.0) == 0.0


def test_the_inverter_regenerates_inside_the_bms_charge_limit():
    p = VEHICLE.inverter
    w, V, I_chg = 55.0, 46.0, 20.0
    u = regen_torque(p, w, I_chg * V)
    Pc = I_chg * V + p.k_fe * w + p.P_0  # the smaller root of k_cu u^2 - w u + Pc = 0, by hand
    assert u == pytest.approx((w - math.sqrt(w * w - 4.0 * p.k_cu * Pc)) / (2.0 * p.k_cu))
    inv = Inverter(p, VEHICLE.plant.driveline.r_2, VEHICLE.plant.driveline.r_d)
    for _ in range(100):
        T = inv.step(0.01, -140.0, True, w, V, 300.0, I_chg)
    assert T == pytest.approx(-u, rel=1e-6) and inv.I_dc == pytest.approx(-I_chg, rel=1e-6)
    for _ in range(100):  # a charge limit that does not bind: the request, through the lag
        T = inv.step(0.01, -30.0, True, w, V, 300.0, 200.0)
    assert T == pytest.approx(-30.0, abs=1e-6) and inv.I_dc < 0.0
    assert regen_torque(p, 0.5, 0.0) == math.inf  # at a crawl the losses take the whole power


def test_the_tcu_regenerates_only_while_braking_in_hev_inside_the_charge_limit():
    rg, b = TCU.regen, TCU.battery
    lim = EmLimits(TCU, "hev")
    m = TcuMeasurement(t=0.0, omega_e=150.0, omega_c=150.0, omega_w=10.0, T_w=900.0, v_kmh=11.2,
                       brake_pedal_pct=8.0, omega_m=10.0 * R2RD, V_pack=46.0, I_chg_max=200.0)
    assert lim.regen(m) == pytest.approx(-rg.brake_gain * 8.0 / (TCU.model.r_2 * TCU.model.r_d))
    tight = dataclasses.replace(m, I_chg_max=10.0)
    assert lim.regen(tight) == pytest.approx(-10.0 * 46.0 / (b.eta_em * 10.0 * R2RD))
    half = dataclasses.replace(m, v_kmh=0.5 * (rg.v_regen_off + rg.v_regen_full))
    assert lim.regen(half) == pytest.approx(0.5 * lim.regen(m))
    for off in (dict(brake_pedal_pct=0.0), dict(v_kmh=rg.v_regen_off), dict(I_chg_max=0.0), dict(bms_fault=True)):
        assert lim.regen(dataclasses.replace(m, **off)) == 0.0, off
    assert EmLimits(TCU, "ice").regen(m) == 0.0


def test_a_locked_clutch_opens_on_the_stop_and_the_held_request_does_not_relaunch():
    inp = LaunchInputs(valid=True, launch_request=True, slip_locked=True, stopping=True)
    assert next_phase(LaunchPhase.Locked, inp) is LaunchPhase.Standby
    assert next_phase(LaunchPhase.Locked, dataclasses.replace(inp, stopping=False)) is LaunchPhase.Locked
    ctl = TcuController(TCU, "ice", 120.0, plausibility=False)
    ctl.phase = LaunchPhase.Locked
    w_open = TCU.launch.omega_open
    m = TcuMeasurement(t=0.0, omega_e=w_open + 5.0, omega_c=w_open + 5.0, omega_w=(w_open + 5.0) / 14.82,
                       T_w=900.0, launch_request=True, driver_pedal_pct=0.0, brake_pedal_pct=8.0)
    assert ctl.step(m).phase is LaunchPhase.Locked  # above the opening speed: still locked
    m = dataclasses.replace(m, t=0.01, omega_e=w_open - 1.0, omega_c=w_open - 1.0)
    cmd = ctl.step(m)
    assert cmd.phase is LaunchPhase.Standby and cmd.x_to_ref_mm == ctl.clutch.x_open_mm
    for k in range(2, 10):  # the request still held while the car rolls to its stop: no new launch
        assert ctl.step(dataclasses.replace(m, t=0.01 * k)).phase is LaunchPhase.Standby
    ctl.step(dataclasses.replace(m, t=0.1, launch_request=False, omega_w=0.0, omega_c=0.0))
    assert ctl.step(dataclasses.replace(m, t=0.11, omega_w=0.0, omega_c=0.0)).phase is LaunchPhase.Slipping


def test_fade_protection_warns_and_refuses_a_launch_above_its_thresholds():
    fd = TCU.fade
    m = TcuMeasurement(t=0.0, omega_e=85.0, omega_c=0.0, omega_w=0.0, T_w=0.0, launch_request=True)
    for theta_0, warn, inhibited, phase in ((fd.theta_warn - 5.0, False, False, LaunchPhase.Slipping),
                                            (fd.theta_warn + 5.0, True, False, LaunchPhase.Slipping),
                                            (fd.theta_crit + 5.0, True, True, LaunchPhase.Standby)):
        cmd = TcuController(TCU, "ice", theta_0, plausibility=False).step(m)
        assert (cmd.fade_warning, cmd.launch_inhibited, cmd.phase) == (warn, inhibited, phase), theta_0
    # inhibited, the request held: no launch until the estimate has cooled below theta_resume (clutch open)
    ctl = TcuController(TCU, "ice", fd.theta_crit + 1.0, plausibility=False)
    k = 0
    while (cmd := ctl.step(dataclasses.replace(m, t=0.01 * k))).phase is LaunchPhase.Standby:
        assert cmd.launch_inhibited and cmd.x_to_ref_mm == ctl.clutch.x_open_mm
        k += 1
        assert k < 100_000
    assert cmd.theta_cm_hat < fd.theta_resume <= ctl.observer.theta_cm + 0.1 and not cmd.launch_inhibited
    print(f"inhibited {0.01 * k:.1f} s from {fd.theta_crit + 1.0:g} to {fd.theta_resume:g} degC")


@pytest.mark.slow
def test_a_cycle_started_hot_warns_from_its_first_launch(tmp_path, capsys):
    path = _short_cycle(tmp_path, 2, theta_0_C=240.0)  # issue 22: a cycle started hot
    out = tmp_path / "hot.json"
    status = hil_launch_main(["--scenarios", path, "--scenario", "stop-and-go", "--modes", "ice", "--no-save",
                              "--json", str(out)])
    captured = capsys.readouterr()
    run, = json.loads(out.read_text())["runs"]
    assert run["overheat_warning_launch"] == 1 and run["launches"][0]["fade_warning"], captured.out
    assert "fade warning from launch 1" in captured.out
    # warned at its request: the first launch is shifted ([fade] t_lock_factor), locks up sooner than the 2.6 s
    # plan of an unwarned one
    first = run["launches"][0]
    assert first["fade_warning_at_start"] and "fade warning from its start" in captured.out
    assert first["lockup_time_s"] < TCU.setpoints.t_lock
    # the estimate passed theta_crit in the second launch's slip: that launch went on (none is aborted on a hill)
    assert all(r["lockup_time_s"] is not None and r["launch_inhibited_s"] == 0.0 for r in run["launches"])
    print(captured.out[-600:], status)


def test_a_cycle_is_cut_at_each_request_and_its_unfinished_launch_left_out():
    f = lambda t, r: (t, "DRV_Request", {"LaunchRequest": r})  # noqa: E731
    speeds = (1.5, "VEH_Speeds", {"VehicleSpeed": 1.0, "ClutchSpeed": 10.0, "WheelSpeed": 0.7})
    frames = [f(0.0, 0), f(1.0, 1), speeds, f(2.0, 0), f(3.0, 1), f(4.0, 1)]
    cs = cycle_summary(frames, "x", "ice", (), 2)
    assert [(r["launch"], r["t_request_s"]) for r in cs["launches"]] == [(1, 1.0)]
    assert cs["failure"].startswith("launch 1: no lock-up")
    assert cs["duration_s"] == 1.5


def test_the_summary_as_a_fold_gives_the_one_pass_row_and_stops_keeping_series_after_lock_up(tmp_path, monkeypatch):
    """RunSummary and CycleSummary fed a short cycle's frames in uneven batches (as the real-time emulators feed
    their summary so far every second) give the row of one pass over them; the comfort figures' series stop
    SERIES_TAIL_S after the first lock-up (a summary so far costs the new frames, not the whole run again)."""
    import random

    import dbc.summary as summary_mod

    got: list = []
    capture = launch_mod.cycle_summary

    def cycle_summary_spy(frames, *a):
        got.append((list(frames), a))
        return capture(frames, *a)

    monkeypatch.setattr(launch_mod, "cycle_summary", cycle_summary_spy)
    LaunchRun(load_scenarios(_short_cycle(tmp_path, 2))["stop-and-go"], "hev", VEHICLE, TCU).run()
    (frames, args), = got
    one_pass = cycle_summary(frames, *args)
    assert [r["lockup_time_s"] is not None for r in one_pass["launches"]] == [True, True], one_pass["launches"]
    lengths: list[int] = []
    comfort = summary_mod.comfort
    monkeypatch.setattr(summary_mod, "comfort", lambda t, *a: lengths.append(len(t)) or comfort(t, *a))
    rng = random.Random(3)
    fold, whole, i = summary_mod.CycleSummary(*args), summary_mod.RunSummary(*args[:3]), 0
    while i < len(frames):
        j = i + rng.randint(1, 2500)
        row, whole_row = fold.update(frames[i:j]), whole.update(frames[i:j])
        i = j
    assert row == one_pass and whole_row == summary_mod.summarize(frames, *args[:3])
    assert whole_row["lockup_time_s"] is not None and one_pass["duration_s"] > 15.0
    t_request = one_pass["launches"][0]["t_request_s"]
    bound = round((t_request + whole_row["lockup_time_s"] + summary_mod.SERIES_TAIL_S) / 0.01) + 2
    assert max(lengths) <= bound < one_pass["duration_s"] / 0.01 / 2, (max(lengths), bound)

# ----------------------------------------------------------------------------------------------- hil-launch
def _set(text: str, section: str, key: str, value: str) -> str:
    """``text`` (a TOML file of ``{ value = ... }`` entries) with ``[section]``'s ``key`` set to ``value``."""
    head, tail = text.split(f"\n[{section}]", 1)
    start = tail.index(f"\n{key} = {{ value = ") + len(f"\n{key} = {{ value = ")
    return head + f"\n[{section}]" + tail[:start] + value + tail[tail.index(",", start):]


def _short_cycle(tmp_path, n: int = 3, theta_0_C: float = 120.0) -> str:
    """The scenario file with a short stop-and-go cycle: ``n`` launches, 3 s gaps, 3 s cruise."""
    text = DEFAULT_SCENARIOS.read_text()
    for key, value in (("n_launches", n), ("gap_s", 3.0), ("gap_jitter_s", 0.5), ("cruise_s", 3.0),
                       ("theta_0_C", theta_0_C)):
        text = _set(text, "stop-and-go", key, f"{float(value)}")
    path = tmp_path / "short.toml"
    path.write_text(text)
    return str(path)


def test_sigterm_mid_cycle_keeps_the_finished_launches_in_the_table_and_json(tmp_path, capsys, monkeypatch):
    """A SIGTERM while the third launch of three runs (sent from the plant's tick once the second stop is 1 s
    past: simulated time, not the wall clock): status 143, the two finished launches in the table and the JSON."""
    record, sent = launch_mod.record_plant, []

    def record_plant(rec, plant):
        record(rec, plant)
        stops = plant.model.driver.stop_times
        if len(stops) == 2 and plant.model.t > stops[1] + 1.0 and not sent:
            sent.append(plant.model.t)
            os.kill(os.getpid(), signal.SIGTERM)

    monkeypatch.setattr(launch_mod, "record_plant", record_plant)
    out = tmp_path / "out.json"
    status = hil_launch_main(["--scenarios", _short_cycle(tmp_path), "--scenario", "stop-and-go", "--modes", "hev",
                              "--no-save", "--json", str(out)])
    captured = capsys.readouterr()
    assert status == 143 and sent, captured.err
    run, = json.loads(out.read_text())["runs"]
    assert run["interrupted"] is True and [r["launch"] for r in run["launches"]] == [1, 2]
    assert all(r["lockup_time_s"] is not None for r in run["launches"])
    assert "stop-and-go mpc hev: per launch" in captured.out and "(interrupted)" in captured.out
    rows = [line.split() for line in captured.out.splitlines() if line.strip()[:1] in ("1", "2", "3")]
    assert [r[0] for r in rows if len(r) == 11] == ["1", "2"]
    assert "finished launch(es) of the cycle under way" in captured.err
    raise_if_stopped()  # the stop is not left behind: the next run in this process (the next test) runs


@pytest.mark.slow
def test_hil_launch_prints_and_writes_each_launch(tmp_path, capsys):
    out = tmp_path / "out.json"
    status = hil_launch_main(["--scenarios", _short_cycle(tmp_path, 2), "--scenario", "stop-and-go",
                              "--modes", "ice,hev", "--no-save", "--json", str(out)])
    captured = capsys.readouterr()
    assert status == 0, captured.err
    runs = json.loads(out.read_text())["runs"]
    for run in runs:
        assert [r["launch"] for r in run["launches"]] == [1, 2]
        for r in run["launches"]:
            assert {"theta_cm_peak_C", "theta_cm_rise_C", "lockup_time_s", "slip_energy_kJ", "soc_end_pct",
                    "em_winding_peak_C"} <= set(r)
            assert r["theta_cm_peak_C"] - r["theta_cm_rise_C"] > 100.0  # the rise from the launch's own start
        assert run["duration_s"] > 0.0 and "regen_energy_Wh" in run
        assert f"stop-and-go mpc {run['mode']}: 2 launches in {run['duration_s']:.1f} s simulated" in captured.out
    assert runs[1]["regen_energy_Wh"] > 0.0 == runs[0]["regen_energy_Wh"]


def test_a_cycle_s_recording_holds_the_whole_cycle_under_its_prefix(tmp_path, capsys):
    """``--save`` of a cycle: the recording opens with Rerun's own reader and holds every launch of the cycle (not
    only the first) under the run's prefix ``/<scenario>/<mode>`` (docs/DESIGN.md "Recording"), on sim_time."""
    from rerun.chunk import RrdReader
    from test_hil_launch import blueprint_views, read_scalars

    rrd, out = tmp_path / "cycle.rrd", tmp_path / "out.json"
    status = hil_launch_main(["--scenarios", _short_cycle(tmp_path, 2), "--scenario", "stop-and-go", "--modes", "hev",
                              "--save", str(rrd), "--json", str(out)])
    assert status == 0, capsys.readouterr().err
    run, = json.loads(out.read_text())["runs"]
    pre = "/stop-and-go/hev"
    request = read_scalars(str(rrd), f"{pre}/bus/DRV_Request/LaunchRequest")
    rises = [t for (_, a), (t, b) in zip(request, request[1:]) if a < 0.5 <= b]
    assert rises == pytest.approx([r["t_request_s"] for r in run["launches"]], abs=0.011)  # both launches
    theta = read_scalars(str(rrd), f"{pre}/plant/theta_cm")
    assert theta[-1][0] == pytest.approx(run["duration_s"], abs=0.05)  # to the end of the cycle
    for r, t0, t1 in zip(run["launches"], rises, [*rises[1:], math.inf]):
        assert max(v for t, v in theta if t0 <= t < t1) == pytest.approx(r["theta_cm_peak_C"], abs=0.05)
    soc = read_scalars(str(rrd), f"{pre}/bus/BMS_Status/StateOfCharge")
    assert soc[-1][1] == run["soc_final_pct"] > soc[0][1]  # regenerated at both stops
    assert read_scalars(str(rrd), f"{pre}/bus/INV_Status/MotorTorqueActual")[0][0] < 0.1
    assert not [c for c in RrdReader(str(rrd)).stream() if not c.is_static and not c.entity_path.startswith(pre)
                and "sim_time" in c.timeline_names]  # nothing on the timeline outside the run's prefix
    assert any(pre in e for q in blueprint_views(str(rrd)).values() for e in q)


@pytest.mark.parametrize("key,value,expect", [
    ("n_launches", "2.5", r"\[stop-and-go\]\.n_launches: expected a whole number"),
    ("gap_jitter_s", "20.0", r"\[stop-and-go\]\.gap_jitter_s: expected at most gap_s"),
    ("brake_pedal_pct", "0.0", r"\[stop-and-go\]\.brake_pedal_pct: 0 % is outside"),
])
def test_a_hostile_cycle_key_is_refused_naming_it(tmp_path, capsys, key, value, expect):
    import re
    path = tmp_path / "bad.toml"
    path.write_text(_set(DEFAULT_SCENARIOS.read_text(), "stop-and-go", key, value))
    status = hil_launch_main(["--scenarios", str(path), "--scenario", "stop-and-go", "--no-save"])
    err = capsys.readouterr().err
    assert status == 2 and re.search(expect, err) and "Traceback" not in err, err


@pytest.mark.parametrize("section,key,value", [("brakes", "T_fb_max", "-1.0"), ("driver", "pedal_max", "150.0")])
def test_a_hostile_brake_or_driver_value_is_refused_naming_it(tmp_path, capsys, section, key, value):
    from ecu_emulators.params import DEFAULT_VEHICLE
    path = tmp_path / "bad.toml"
    path.write_text(_set(DEFAULT_VEHICLE.read_text(), section, key, value))
    status = hil_launch_main(["--params", str(path), "--scenario", "stop-and-go", "--no-save"])
    err = capsys.readouterr().err
    assert status == 2 and f"[{section}].{key}" in err and "Traceback" not in err, err
