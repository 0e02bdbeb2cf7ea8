"""Smoke test of benchmarks/no_kill_limit.py on one fault time: it runs, and every stall it finds is one
the reference reaction (the clutch opened in the first step the fault shows) has too."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # whole programs, campaigns or benchmarks: pyproject.toml's markers

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "no_kill_limit.py"


def test_one_time_one_offset():
    proc = subprocess.run([sys.executable, str(SCRIPT), "--offsets=-3.5", "--times", "0.9", "--workers", "1",
                           "--table"], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "reference too" in proc.stderr  # the table on stderr, the JSON alone on stdout
    doc = json.loads(proc.stdout)
    assert [(g["offset_mm"], g["launches"]) for g in doc["groups"]] == [(-3.5, 12), (-3.5, 12)]
    assert len(doc["rows"]) == 24 and {r["controller"] for r in doc["rows"]} == {"mpc", "pi"}
    assert sum(g["stalls"] for g in doc["groups"]) > 0  # 3.5 mm at once at 0.9 s stalls PI launches (docs/tcu.md)
    for g in doc["groups"]:
        assert g["stalls_the_reference_has_too"] == g["stalls"]
        assert g["stalls_reaction_after_shown_ms_max"] in (None, 0.0)


def test_bad_option_is_a_usage_error():
    proc = subprocess.run([sys.executable, str(SCRIPT), "--offsets", "x"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "--offsets/--times: expected comma-separated numbers" in proc.stderr
    assert "Traceback" not in proc.stderr
