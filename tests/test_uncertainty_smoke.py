"""Smoke test of benchmarks/uncertainty.py: it runs, samples the plant's thermal alphas within their
sigma, and its nominal row is hil-launch's default launch. No assertion on the spread itself."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from dbc.summary import compare
from ecu_emulators.params import load_sigmas, load_vehicle
from ecu_emulators.scenario import get_scenario
from hil_bench.launch import LaunchRun
from tcu.params import load_tcu_params

pytestmark = pytest.mark.slow  # whole programs, campaigns or benchmarks: pyproject.toml's markers

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "uncertainty.py"


def test_two_samples():
    proc = subprocess.run([sys.executable, str(SCRIPT), "--samples", "2", "--table"], capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "% less rise" in proc.stderr  # the table on stderr, the JSON alone on stdout
    doc = json.loads(proc.stdout)
    assert doc["samples"] == 2 and len(doc["per_sample"]) == 2
    sig = load_sigmas()["thermal"]
    nominal = load_vehicle().plant.thermal
    assert doc["sigmas"] == sig
    for sample in doc["per_sample"]:
        for name, v in sample["alphas"].items():
            x = getattr(nominal, name)
            assert v != x and abs(v - x) < 6 * sig[name]  # drawn, within any plausible normal sample
    vehicle, tcu = load_vehicle(), load_tcu_params()
    runs = [LaunchRun(get_scenario("paper-2"), m, vehicle, tcu).run() for m in ("ice", "hev")]
    assert doc["nominal"]["paper-2"]["rise_reduction_pct"] == compare(runs)[0]["rise_reduction_pct"]
    for s in ("paper-1", "paper-2"):
        st = doc["scenarios"][s]["rise_reduction_pct"]
        assert st["n"] == 2 and st["min"] <= st["mean"] <= st["max"]
