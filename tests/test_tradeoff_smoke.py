"""Smoke test of benchmarks/tradeoff.py: it runs a reduced grid, its rows are hil-launch's summaries of the same
launches (paper-2 with the scenario keys), and the table shows the figures of the JSON."""
from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import pytest

from ecu_emulators.params import load_vehicle
from ecu_emulators.scenario import get_scenario
from hil_bench.launch import LaunchRun
from tcu.params import load_tcu_params

pytestmark = pytest.mark.slow  # whole programs, campaigns or benchmarks: pyproject.toml's markers

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "tradeoff.py"


def test_two_points_and_the_ice_reference():
    proc = subprocess.run([sys.executable, str(SCRIPT), "--soc", "70,25", "--theta-w", "60", "--table"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    doc = json.loads(proc.stdout)
    assert [(r["soc_0_pct"], r["theta_w_0_C"]) for r in doc["runs"]] == [(70.0, 60.0), (25.0, 60.0)]
    low = LaunchRun(dataclasses.replace(get_scenario("paper-2"), soc_0_pct=25.0), "hev", load_vehicle(),
                    load_tcu_params()).run()
    assert {k: low[k] for k in doc["runs"][1] if k in low} == {k: v for k, v in doc["runs"][1].items() if k in low}
    assert doc["runs"][1]["em_assist_limited_s"] > 1.0 and doc["runs"][0]["em_assist_limited_s"] == 0.0
    assert doc["ice"]["theta_cm_rise_C"] > doc["runs"][0]["theta_cm_rise_C"]
    assert f"| 25 % | 60 °C | {low['theta_cm_rise_C']:.1f} K |" in proc.stderr
