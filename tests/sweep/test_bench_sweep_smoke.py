"""Smoke test of benchmarks/bench_sweep.py: it runs, its JSON has the keys, every configuration gave the
same rows. No timed assertions."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # whole programs, campaigns or benchmarks: pyproject.toml's markers

BENCH = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_sweep.py"


def test_bench_sweep_runs_and_reports():
    proc = subprocess.run([sys.executable, str(BENCH), "--runs", "4", "--workers", "2", "--duration", "0.3", "--table"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    r = json.loads(proc.stdout)
    assert "runs/s" in proc.stderr and "dask LocalCluster, 2 worker(s)" in proc.stderr  # the table
    assert r["config"]["runs"] == 4 and r["config"]["workers"] == 2
    for key in ("bare", "bare_parallel", "pool_1", "pool_2", "dask"):
        assert r[key]["runs"] == 4 and r[key]["runs_per_s"] > 0, key
    for key in ("pool_1", "pool_2", "dask"):
        assert {"startup_s", "overhead_pct_per_run", "overhead_pct_incl_startup", "s_per_run_steady"} <= set(r[key])
    assert r["rows_identical"] == {"pool_1": True, "pool_2": True, "dask": True}
    assert r["speedup"] == round(r["pool_2"]["runs_per_s"] / r["pool_1"]["runs_per_s"], 3)
    assert set(r["targets"]) == {"speedup_ge_1_8", "overhead_lt_10_pct"}
    assert len(r["machine_speedup_each_round"]) == r["config"]["rounds"] and r["machine_speedup"] > 0
