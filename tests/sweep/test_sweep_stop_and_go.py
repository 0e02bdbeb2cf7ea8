"""A hil-sweep campaign over the stop-and-go cycle's standing time and length (issue 22 item 6): a row per run with
the cycle's figures, the HEV's advantage (ICE - HEV of the same point) in the summary, resumable.

Small on purpose: two standing times x two launches, 1 s cruise, ICE and HEV (4 cycles of 13-17 s simulated);
docs/campaigns/stop-and-go.toml is the real campaign (docs/stop-and-go.md)."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import pyarrow.parquet as pq
import pytest
from test_sweep_campaign import _rows, _wait_rows  # this directory's campaign helpers

from hil_bench.sweep.cli import main
from hil_bench.sweep.report import CYCLE_ADVANTAGE
from hil_bench.sweep.run import status_of

pytestmark = pytest.mark.slow  # a campaign (eight cycles and a resumed one): pyproject.toml's markers

SPEC = """\
seed = 22
scenarios = ["stop-and-go"]
modes = ["ice", "hev"]
[grid]
gap_s = [2.0, 5.0]
n_launches = [2.0]
cruise_s = [1.0]
gap_jitter_s = [0.0]
"""


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    d = tmp_path_factory.mktemp("stop-and-go")
    (d / "spec.toml").write_text(SPEC)
    out = d / "cycles.parquet"
    assert main([str(d / "spec.toml"), "--out", str(out), "--workers", "2", "--no-plots", "--quiet"]) == 0
    return out


def test_a_row_per_mode_and_point_each_a_whole_cycle(campaign):
    rows = _rows(campaign)
    points = {}
    for r in rows:
        points.setdefault((r["param.gap_s"], r["param.n_launches"]), []).append(r["mode"])
    assert {k: sorted(v) for k, v in points.items()} == {(2.0, 2.0): ["hev", "ice"], (5.0, 2.0): ["hev", "ice"]}
    for r in rows:
        assert r["status"] == "ok" and r["error"] is None, r["error"]
        assert r["launches_finished"] == r["launches_locked_up"] == 2 == len(r["launches"])
        assert [x["launch"] for x in r["launches"]] == [1, 2] and r["param.cruise_s"] == 1.0


def test_the_row_holds_the_cycle_s_figures_from_its_launches(campaign):
    for r in _rows(campaign):
        peaks = [x["theta_cm_peak_C"] for x in r["launches"]]
        rises = [x["theta_cm_rise_C"] for x in r["launches"]]
        assert r["theta_cm_last_peak_C"] == peaks[-1] and r["theta_cm_peak_C"] == max(peaks)
        assert r["theta_cm_rise_mean_C"] == pytest.approx(sum(rises) / 2, abs=0.006)
        assert r["soc_final_pct"] == r["launches"][-1]["soc_end_pct"]
        assert r["launches_warned"] == 0 and r["overheat_warning_launch"] is None  # 120 degC at the start
        # what the inverter drew less what it put back is the pack's net energy
        assert r["assist_energy_Wh"] - r["regen_energy_Wh"] == pytest.approx(r["battery_energy_Wh"], abs=0.002)
        if r["mode"] == "ice":
            assert r["regen_energy_Wh"] == 0.0 and r["soc_final_pct"] == r["soc_initial_pct"]
        else:  # two stops braked by the EM; no assist below the 200 degC switch: the battery only gains
            assert r["regen_energy_Wh"] > 1.0 and r["soc_final_pct"] > r["soc_initial_pct"]
            assert r["assist_energy_Wh"] < 0.1 and r["em_winding_peak_C"] > r["param.theta_w_0_C"]


def test_the_standing_time_reaches_the_driver_and_cools_the_clutch(campaign):
    ice = {r["param.gap_s"]: r for r in _rows(campaign) if r["mode"] == "ice"}
    # one gap between the two launches: the cycle is 3 s longer, the second launch starts cooler
    assert ice[5.0]["duration_s"] - ice[2.0]["duration_s"] == pytest.approx(3.0, abs=0.05)
    assert ice[5.0]["launches"][1]["t_request_s"] - ice[2.0]["launches"][1]["t_request_s"] == pytest.approx(3.0,
                                                                                                            abs=0.05)
    assert ice[2.0]["theta_cm_last_peak_C"] > ice[5.0]["theta_cm_last_peak_C"] + 1.0
    assert ice[2.0]["launches"][0] == ice[5.0]["launches"][0]  # the first launch knows nothing of the gap


def test_the_hev_advantage_is_ice_minus_hev_of_the_same_point(campaign):
    rows = _rows(campaign)
    groups = json.loads(campaign.with_suffix(".summary.json").read_text())["groups"]
    md = campaign.with_suffix(".md").read_text()
    assert len(groups) == 2
    for g in groups:
        mine = {r["mode"]: r for r in rows if r["param.gap_s"] == g["grid"]["gap_s"]}
        for col in CYCLE_ADVANTAGE:
            want = mine["ice"][col] - mine["hev"][col]
            assert g["hev_advantage_K"][col]["n"] == 1
            assert g["hev_advantage_K"][col]["mean"] == pytest.approx(want, abs=1e-4)
            assert g["modes"]["hev"]["cycle"][col]["mean"] == mine["hev"][col]
        soc = g["modes"]["hev"]["cycle"]["soc_final_pct"]["mean"]
        line = next(x for x in md.splitlines() if x.startswith(f"| stop-and-go mpc (gap_s = {g['grid']['gap_s']:g},")
                    and "| 1 / 1 |" in x)
        ice, hev = mine["ice"], mine["hev"]
        assert (f"| {ice['theta_cm_last_peak_C']:.1f} / {hev['theta_cm_last_peak_C']:.1f} | "
                f"{round(ice['theta_cm_last_peak_C'] - hev['theta_cm_last_peak_C'], 1) + 0.0:.1f} |") in line
        assert f"| {ice['soc_final_pct']:.1f} / {soc:.1f} |" in line and "| never / never |" in line


def test_a_cycle_is_locked_up_only_if_every_launch_is():
    summary = {"lockup_time_s": 2.7, "constraint_violations": 0, "launches_locked_up": 1}
    assert status_of(summary, 2) == "no_lockup"
    assert status_of({**summary, "launches_locked_up": 2}, 2) == "ok"
    assert status_of({"lockup_time_s": 2.7, "constraint_violations": 0}) == "ok"  # one launch, not a cycle


def test_a_killed_cycle_campaign_resumes_to_the_rows_of_the_whole_one(campaign, tmp_path):
    (tmp_path / "spec.toml").write_text(SPEC)
    part = tmp_path / "part.parquet"
    journal = part.with_name(part.name + ".journal")
    proc = subprocess.Popen([sys.executable, "-m", "hil_bench.sweep", str(tmp_path / "spec.toml"), "--workers", "1",
                             "--no-plots", "--quiet", "--out", str(part)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                            env={**os.environ, "RERUN_TELEMETRY_ENABLED": "false"})
    _wait_rows(journal, 1, proc)
    os.killpg(proc.pid, signal.SIGKILL)  # the campaign's process group: it, its fork server, its worker
    proc.wait()
    kept = [json.loads(line) for line in journal.read_text().splitlines()[1:]]
    assert 1 <= len(kept) < 4, "killed too late to test a resume"
    assert main([str(tmp_path / "spec.toml"), "--out", str(part), "--resume", "--workers", "2", "--no-plots",
                 "--quiet"]) == 0
    assert _rows(part) == _rows(campaign)
    walls = {r["run_key"]: r["wall_time_s"] for r in pq.read_table(part).to_pylist()}
    assert all(walls[r["run_key"]] == r["wall_time_s"] for r in kept)  # kept, not run again
