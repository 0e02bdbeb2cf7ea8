"""``hil-launch`` end to end: summary JSON, the Rerun recording read back, determinism, the CAN trace."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import can
import pyarrow as pa
import pytest
from rerun.chunk import RrdReader

from dbc.codec import Codec
from ecu_emulators.registry import NODE_NAMES
from hil_bench.launch import LaunchRun
from ecu_emulators.params import load_vehicle
from ecu_emulators.scenario import get_scenario
from tcu.params import load_tcu_params

REPO = Path(__file__).resolve().parents[1]
RUN_KEYS = {"scenario", "mode", "theta_cm_initial_C", "theta_cm_peak_C", "theta_cm_rise_C", "em_on_time_s",
            "lockup_time_s", "slip_energy_kJ", "omega_e_min_rad_s", "constraint_violations", "em_torque_max_Nm",
            "engagement_time_s", "lockup_jerk_m_s3", "lurch_m_s2", "jerk_max_slip_m_s3", "controller",
            "safe_state_time_s", "safe_state_cause", "final_phase", "failure", "mpc_not_solved", "soc_initial_pct",
            "soc_final_pct", "battery_energy_Wh", "pack_voltage_min_V", "pack_current_max_A", "em_winding_peak_C",
            "em_assist_limited_s"}


def read_scalars(rrd, entity):
    """(sim_time s, value) pairs of one scalar entity of a .rrd file, via Rerun's own reader."""
    out = []
    for chunk in RrdReader(rrd).stream():
        if chunk.entity_path != entity or chunk.is_static or "sim_time" not in chunk.timeline_names:
            continue
        rb = chunk.to_record_batch()
        times_ns = rb.column("sim_time").cast(pa.int64()).to_pylist()
        values = rb.column("Scalars:scalars").to_pylist()
        out += [(t * 1e-9, v[0]) for t, v in zip(times_ns, values)]
    return sorted(out)


def blueprint_views(rrd) -> dict[str, list[str]]:
    """The blueprint of a .rrd file, via Rerun's own reader: each view's name and the entities it shows."""
    reader = RrdReader(rrd)
    (store,) = reader.blueprints()
    names, queries = {}, {}
    for chunk in reader.stream(store=store):
        rb = chunk.to_record_batch()
        if "ViewBlueprint:display_name" in rb.schema.names:
            names[chunk.entity_path] = rb.column("ViewBlueprint:display_name").to_pylist()[-1][0]
        if "ViewContents:query" in rb.schema.names:
            queries[chunk.entity_path.rsplit("/", 1)[0]] = rb.column("ViewContents:query").to_pylist()[-1]
    return {name: queries.get(view, []) for view, name in names.items()}


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("hil")
    env = {**os.environ, "RERUN_TELEMETRY_ENABLED": "false"}
    r = subprocess.run([sys.executable, "-m", "hil_bench.hil_launch", "--scenario", "paper-2", "--json",
                        str(d / "out.json"), "--save", str(d / "out.rrd"), "--log", str(d / "trace.asc")],
                       capture_output=True, text=True, timeout=300, env=env, cwd=d)
    assert r.returncode == 0, r.stderr
    return d, r, json.loads((d / "out.json").read_text())


def test_summary_json_has_every_key_and_reproduces_the_paper(cli_run):
    _, r, doc = cli_run
    assert [(x["scenario"], x["mode"]) for x in doc["runs"]] == [("paper-2", "ice"), ("paper-2", "hev")]
    for run in doc["runs"]:
        assert set(run) == RUN_KEYS
        assert run["lockup_time_s"] is not None
        assert run["omega_e_min_rad_s"] >= 80.0
        assert run["constraint_violations"] == 0
        assert run["failure"] is None and run["safe_state_time_s"] is None and run["final_phase"] == "Locked"
    ice, hev = doc["runs"]
    assert ice["em_on_time_s"] is None and hev["em_on_time_s"] is not None
    (cmp,) = doc["comparisons"]
    assert set(cmp) == {"scenario", "rise_reduction_pct", "peak_reduction_C", "no_comparison", "controller"}
    assert cmp["no_comparison"] is None
    assert cmp["rise_reduction_pct"] >= 40.0
    # progress lines and the table
    assert "[1/2] paper-2 ice" in r.stderr and "[2/2] paper-2 hev" in r.stderr
    assert "rise_reduction" not in r.stdout and "paper-2   mpc hev" in r.stdout


def test_reduction_matches_the_plant_truth_recorded_apart_from_the_bus(cli_run):
    """The summary's figures come from the truth frames on the bus; the recording's /plant/theta_cm is
    logged from the plant model directly: the two paths must tell the same rise and reduction."""
    d, _, doc = cli_run
    rise = {}
    for mode in ("ice", "hev"):
        truth = [v for _, v in read_scalars(str(d / "out.rrd"), f"/paper-2/{mode}/plant/theta_cm")]
        rise[mode] = max(truth) - truth[0]
    (cmp,) = doc["comparisons"]
    assert cmp["rise_reduction_pct"] == pytest.approx(100 * (rise["ice"] - rise["hev"]) / rise["ice"], abs=0.15)
    assert cmp["peak_reduction_C"] == pytest.approx(rise["ice"] - rise["hev"], abs=0.05)


def test_recording_holds_bus_plant_and_tcu_entities_matching_the_json(cli_run):
    d, _, doc = cli_run
    rrd = str(d / "out.rrd")
    for run in doc["runs"]:
        pre = f"/paper-2/{run['mode']}"
        speed = read_scalars(rrd, f"{pre}/bus/ECM_Status/EngineSpeed")
        assert len(speed) >= 390 and min(v for _, v in speed) == pytest.approx(run["omega_e_min_rad_s"], abs=0.02)
        truth_bus = read_scalars(rrd, f"{pre}/bus/HIL_ClutchThermal/ClutchMaterialTemp")
        truth = read_scalars(rrd, f"{pre}/plant/theta_cm")
        est = read_scalars(rrd, f"{pre}/tcu/theta_cm_hat")
        assert len(truth) >= 390 and len(est) >= 390
        assert max(v for _, v in truth_bus) == pytest.approx(run["theta_cm_peak_C"], abs=0.01)
        assert max(v for _, v in truth) == pytest.approx(run["theta_cm_peak_C"], abs=0.01)
        assert max(v for _, v in est) > run["theta_cm_initial_C"]
        assert truth[-1][0] == pytest.approx(4.0, abs=0.02)
    assert RrdReader(rrd).blueprints(), "no blueprint in the recording"
    # the receive counters of every node, by kind: all frames valid in a fault-free run
    for node in (*NODE_NAMES, "tcu"):
        ok = read_scalars(rrd, f"/paper-2/hev/rx/{node}/ok")
        crc = read_scalars(rrd, f"/paper-2/hev/rx/{node}/crc")
        assert ok and ok[-1][1] > 300 and crc and crc[-1][1] == 0


def test_the_battery_and_em_fields_come_off_the_bus_and_the_table_and_its_tab_show_them(cli_run):
    """Issue 21 item 5: the JSON's battery & EM figures are the frames' (BMS_Status, INV_Status, INV_Thermal,
    TCU_Status) as the recording has them; the table prints them for the HEV run, the blueprint's battery & EM
    tab plots entities the recording holds."""
    d, r, doc = cli_run
    rrd = str(d / "out.rrd")
    ice, hev = doc["runs"]
    pre = "/paper-2/hev"
    soc = read_scalars(rrd, f"{pre}/bus/BMS_Status/StateOfCharge")
    volts = read_scalars(rrd, f"{pre}/bus/BMS_Status/PackVoltage")
    amps = read_scalars(rrd, f"{pre}/bus/INV_Status/DcCurrent")
    assert (hev["soc_initial_pct"], hev["soc_final_pct"]) == (pytest.approx(soc[0][1]), pytest.approx(soc[-1][1]))
    assert hev["soc_initial_pct"] == 70.0 and 67.0 < hev["soc_final_pct"] < 70.0  # drawn by the assist
    assert hev["pack_voltage_min_V"] == pytest.approx(min(v for _, v in volts), abs=0.01) and hev["pack_voltage_min_V"] >= 36.0
    currents = read_scalars(rrd, f"{pre}/bus/BMS_Status/PackCurrent")
    assert hev["pack_current_max_A"] == pytest.approx(max(v for _, v in currents)) and hev["pack_current_max_A"] > 100
    winding = read_scalars(rrd, f"{pre}/bus/INV_Thermal/WindingTemp")
    assert hev["em_winding_peak_C"] == pytest.approx(max(v for _, v in winding), abs=0.01) and hev["em_winding_peak_C"] <= 180
    # the energy: the DC current at the pack voltage reported at an earlier tick, over each 10 ms; a pack of 10 Ah at
    # ~45 V drops its SOC by about the energy over 10 Ah x 45 V (the resolution of StateOfCharge: 0.2 %)
    earlier = lambda series, t: [v for ts, v in series if ts < t - 1e-9][-1]  # noqa: E731
    e = sum(earlier(volts, t) * i * 0.01 for t, i in amps if t > volts[0][0] + 1e-9) / 3600.0
    assert hev["battery_energy_Wh"] == pytest.approx(e, rel=1e-3) and hev["battery_energy_Wh"] > 3.0
    drop = hev["soc_initial_pct"] - hev["soc_final_pct"]
    assert drop == pytest.approx(100 * hev["battery_energy_Wh"] / (10.0 * 45.0), abs=0.3)
    assert hev["em_assist_limited_s"] == 0.0  # 70 % and a 60 degC winding: nothing cut
    assert (ice["battery_energy_Wh"], ice["soc_final_pct"]) == (0.0, ice["soc_initial_pct"])  # the EM idle
    # the table's battery & EM block: the HEV run only
    lines = r.stdout.splitlines()
    i = next(k for k, line in enumerate(lines) if line.startswith("battery & EM"))
    assert [line.split()[:3] for line in lines[i + 2:]] == [["paper-2", "mpc", "hev"]]
    assert lines[i + 2].split()[3:] == [f"{hev['soc_initial_pct']:.1f}", f"{hev['soc_final_pct']:.1f}",
                                        f"{hev['battery_energy_Wh']:.2f}", f"{hev['pack_voltage_min_V']:.1f}",
                                        f"{hev['pack_current_max_A']:.0f}", f"{hev['em_winding_peak_C']:.1f}", "0.00"]
    # the blueprint's battery & EM tab: entities the recording holds
    from dbc.blueprint import launch_blueprint

    (tab,) = [t for t in launch_blueprint([("paper-2", "ice"), ("paper-2", "hev")]).root_container.contents
              if t.name == "battery & EM"]
    paths = [p for view in tab.contents for p in view.contents]
    assert len(tab.contents) == 6 and all(p.startswith(pre) for p in paths)
    for p in paths:
        assert read_scalars(rrd, p), p
    assert max(v for _, v in read_scalars(rrd, f"{pre}/tcu/T_m_bound")) == 140.0


def test_can_trace_reads_back_and_every_frame_decodes(cli_run):
    d, _, _ = cli_run
    codec = Codec()
    for mode in ("ice", "hev"):
        names = set()
        n = 0
        for msg in can.LogReader(str(d / f"trace-paper-2-{mode}.asc")):
            spec = codec.by_id[msg.arbitration_id]
            codec.db.decode_message(msg.arbitration_id, decode_choices=False, data=bytes(msg.data))
            names.add(spec.name)
            n += 1
        assert names == {s.name for s in codec.by_name.values() if s.diag is None}  # no tester on this bus
        assert n >= 14 * 400


def test_two_runs_of_one_scenario_give_identical_summaries():
    vehicle, tcu = load_vehicle(), load_tcu_params()
    a = LaunchRun(get_scenario("paper-1"), "hev", vehicle, tcu).run()
    b = LaunchRun(get_scenario("paper-1"), "hev", vehicle, tcu).run()
    assert a == b


def test_paper1_em_switch_on_and_lower_peak():
    vehicle, tcu = load_vehicle(), load_tcu_params()
    ice = LaunchRun(get_scenario("paper-1"), "ice", vehicle, tcu).run()
    hev = LaunchRun(get_scenario("paper-1"), "hev", vehicle, tcu).run()
    assert ice["em_on_time_s"] is None
    assert 0.3 <= hev["em_on_time_s"] <= 1.5
    assert ice["theta_cm_peak_C"] - hev["theta_cm_peak_C"] >= 4.0
    for run in (ice, hev):
        assert run["omega_e_min_rad_s"] >= 80.0 and run["lockup_time_s"] is not None


@pytest.mark.slow
def test_figures_writes_the_papers_six_figures(tmp_path):
    """``--figures DIR``: Figs. 4-9 of [P19] as six non-empty PNG files, listed on stderr."""
    env = {**os.environ, "RERUN_TELEMETRY_ENABLED": "false"}
    r = subprocess.run([sys.executable, "-m", "hil_bench.hil_launch", "--figures", str(tmp_path / "figs")],
                       capture_output=True, text=True, timeout=300, env=env, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    pngs = sorted((tmp_path / "figs").glob("*.png"))
    assert [p.name.split("-")[0] for p in pngs] == [f"fig{n}" for n in range(4, 10)]
    for p in pngs:
        data = p.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
        assert str(p) in r.stderr


def test_figures_without_matplotlib_is_a_usage_error_before_any_run(tmp_path):
    code = ("import sys; sys.modules['matplotlib'] = None; from hil_bench.hil_launch import main; "
            f"sys.exit(main(['--figures', {str(tmp_path / 'figs')!r}, '--save', {str(tmp_path / 'x.rrd')!r}]))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert r.returncode == 2 and "--figures needs matplotlib" in r.stderr and "[1/" not in r.stderr
    assert not (tmp_path / "x.rrd").exists() and not (tmp_path / "figs").exists()


def _hil(tmp_path, *args):
    env = {**os.environ, "RERUN_TELEMETRY_ENABLED": "false"}
    return subprocess.run([sys.executable, "-m", "hil_bench.hil_launch", "--save", "", *args], capture_output=True,
                          text=True, timeout=300, env=env, cwd=tmp_path)


def test_a_launch_that_does_not_lock_up_within_its_scenario_fails_and_says_why(tmp_path):
    """Without --fault, a launch that never locks up within its scenario's duration is a failed run
    (status 1): the progress line and the table say why, and the scenario's comparison gives no
    percentage. (Here the scenario file gives paper-2 one second.)"""
    head, paper_2 = (REPO / "ecu_emulators/data/scenarios.toml").read_text().split("[paper-2]")
    assert 'duration_s = { value = 4.0,' in paper_2
    paper_2 = paper_2.replace('duration_s = { value = 4.0,', 'duration_s = { value = 1.0,', 1)
    (tmp_path / "short.toml").write_text(head + "[paper-2]" + paper_2)
    r = _hil(tmp_path, "--scenarios", str(tmp_path / "short.toml"), "--scenario", "paper-2",
             "--json", str(tmp_path / "s.json"))
    assert r.returncode == 1, r.stderr
    assert "no lock-up within 0.79 s of the launch request (Slipping at the end)" in r.stderr
    assert "paper-2 mpc ice: no lock-up within" in r.stdout and "paper-2 mpc hev: no lock-up within" in r.stdout
    assert "paper-2: no comparison: the ICE and the HEV runs did not lock up" in r.stdout
    assert "HEV heats" not in r.stdout and "Traceback" not in r.stderr
    doc = json.loads((tmp_path / "s.json").read_text())
    assert [c["rise_reduction_pct"] for c in doc["comparisons"]] == [None]
    assert all(run["failure"].startswith("no lock-up") and run["final_phase"] == "Slipping" for run in doc["runs"])


@pytest.mark.slow
def test_a_run_too_short_to_lock_up_fails_and_says_why(tmp_path):
    """--duration 1.0 is too short for paper-2 to lock up: the run failed (status 1), with the reason,
    and no percentage."""
    r = _hil(tmp_path, "--scenario", "paper-2", "--duration", "1.0")
    assert r.returncode == 1, r.stderr
    assert "paper-2 mpc hev: no lock-up within 0.79 s of the launch request (Slipping at the end)" in r.stdout
    assert "paper-2: no comparison: the ICE and the HEV runs did not lock up   [P19]" in r.stdout  # no % of ours


@pytest.mark.slow
def test_no_save_writes_no_recording_and_scenarios_go_comma_separated(tmp_path):
    """Issue 23: every hil-launch overwrote launch.rrd, and --scenario took one name or all (hil-sweep a list)."""
    env = {**os.environ, "RERUN_TELEMETRY_ENABLED": "false"}
    r = subprocess.run([sys.executable, "-m", "hil_bench.hil_launch", "--no-save", "--scenario", "flat, paper-1,flat",
                        "--modes", "hev", "--duration", "0.3", "--json", "s.json"], capture_output=True, text=True,
                       timeout=300, env=env, cwd=tmp_path)
    assert r.returncode == 1, r.stderr  # 0.3 s: no lock-up, a failed run
    assert [run["scenario"] for run in json.loads((tmp_path / "s.json").read_text())["runs"]] == ["flat", "paper-1"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.json"] and "recording:" not in r.stderr
    for args, needle in ((["--no-save", "--save", "x.rrd"], "not allowed with argument"),
                         (["--scenario", " ,"], "--scenario: name at least one scenario"),
                         (["--scenario", "paper-1,moon"], "unknown scenario 'moon'")):
        r = subprocess.run([sys.executable, "-m", "hil_bench.hil_launch", *args], capture_output=True, text=True,
                           timeout=120, env=env, cwd=tmp_path)
        assert r.returncode == 2 and needle in r.stderr and "Traceback" not in r.stderr, (args, r.stderr)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.json"]


@pytest.mark.slow
def test_the_steps_whose_qp_was_not_solved_are_counted_from_the_bus(tmp_path):
    """mpc_not_solved counts the TCU_Status frames with MpcStatus MaxIterReached or Failed: none in a default
    launch; an engine speed reported above its 500 rad/s limit makes one QP infeasible before SafeState."""
    r = _hil(tmp_path, "--scenario", "paper-2", "--modes", "hev", "--json", str(tmp_path / "a.json"),
             "--fault", "stuck:ECM_Status.EngineSpeed@1.0,value=510")
    assert r.returncode == 0, r.stderr
    (faulty,) = json.loads((tmp_path / "a.json").read_text())["runs"]
    assert faulty["mpc_not_solved"] >= 1
    r = _hil(tmp_path, "--scenario", "paper-2", "--modes", "hev", "--json", str(tmp_path / "b.json"))
    (clean,) = json.loads((tmp_path / "b.json").read_text())["runs"]
    assert r.returncode == 0 and clean["mpc_not_solved"] == 0


def test_a_fault_that_takes_the_tcu_to_safe_state_is_reported_with_its_cause_and_status_0(tmp_path):
    """With --fault the same table and reason, and the exit status stays 0 (the fault was asked for);
    the cause comes off the bus (TCU_EngineRequest.SafeStateCause), as a logger sees it."""
    r = _hil(tmp_path, "--scenario", "paper-2", "--modes", "hev", "--fault", "stuck:VEH_Speeds.WheelSpeed@1.0",
             "--json", str(tmp_path / "f.json"))
    assert r.returncode == 0, r.stderr
    (run,) = json.loads((tmp_path / "f.json").read_text())["runs"]
    assert run["safe_state_cause"] == "gear_speeds" and run["final_phase"] == "SafeState"
    assert 0.8 <= run["safe_state_time_s"] <= 1.0 and run["lockup_time_s"] is None
    assert f"SafeState at {run['safe_state_time_s']:.2f} s: gear_speeds" in r.stderr
    assert f"paper-2 mpc hev: SafeState at {run['safe_state_time_s']:.2f} s: gear_speeds" in r.stdout


@pytest.mark.slow
def test_a_fault_on_a_battery_signal_switches_the_em_off_and_the_launch_goes_on(tmp_path):
    """--fault targets the BMS's and the inverter's new signals: a state of charge 10 % high at 1.0 s is seen
    against the integrated current, the EM goes off for the launch, which locks up as ICE would (exit 0)."""
    r = _hil(tmp_path, "--scenario", "paper-2", "--modes", "hev", "--fault",
             "offset:BMS_Status.StateOfCharge@1.0,offset=10", "--json", str(tmp_path / "f.json"))
    assert r.returncode == 0, r.stderr
    (run,) = json.loads((tmp_path / "f.json").read_text())["runs"]
    assert run["failure"] is None and run["final_phase"] == "Locked" and run["safe_state_time_s"] is None
    assert 18.71 + 3.0 < run["theta_cm_rise_C"] < 34.0  # less relief than the whole launch's, more than none
    assert run["soc_final_pct"] > run["soc_initial_pct"]  # the lie, as the bus carried it
    r = _hil(tmp_path, "--scenario", "paper-2", "--modes", "hev", "--fault", "stuck:BMS_Status.Soc@1.0")
    assert r.returncode == 2 and "payload signal of BMS_Status" in r.stderr and "StateOfCharge" in r.stderr


@pytest.mark.parametrize("args, needle", [
    (["--modes", "ice,turbo"], "--modes"),
    (["--scenario", "moon"], "unknown scenario 'moon'"),
    (["--log", "trace.xyz"], "unknown CAN trace format '.xyz'"),
    (["--tcu-params", "/nonexistent.toml"], "/nonexistent.toml: file not found"),
])
def test_usage_errors_exit_2(tmp_path, args, needle):
    r = subprocess.run([sys.executable, "-m", "hil_bench.hil_launch", *args], capture_output=True, text=True,
                       timeout=60, cwd=tmp_path)
    assert r.returncode == 2 and needle in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "launch.rrd").exists()


def test_recording_verifies_with_rerun_own_checker(cli_run):
    """``rerun rrd verify`` (the viewer's own schema check) accepts the recording and its blueprint."""
    import shutil
    from pathlib import Path
    d, _, _ = cli_run
    exe = shutil.which("rerun", path=str(Path(sys.executable).parent)) or shutil.which("rerun")
    assert exe, "the rerun CLI ships with rerun-sdk"
    r = subprocess.run([exe, "rrd", "verify", str(d / "out.rrd")], capture_output=True, text=True, timeout=120,
                       env={**os.environ, "RERUN_TELEMETRY_ENABLED": "false"})
    assert r.returncode == 0, r.stderr
    assert "verified without error" in (r.stdout + r.stderr)
