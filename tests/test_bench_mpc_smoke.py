"""Smoke test of benchmarks/bench_mpc.py: it runs, its JSON has the keys, and every installed peer
solves the same MPC problem as ours (first move within the stated tolerance). No timed assertions."""
from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_mpc.py"
#: peer name -> the modules it needs (the bench extra); a peer is checked only where they import
PEER_MODULES = {"do-mpc": ("do_mpc", "casadi"), "cvxpy-osqp": ("cvxpy",), "cvxpy-clarabel": ("cvxpy", "clarabel"),
                "daqp": ("daqp",), "quadprog": ("quadprog",)}


def _installed(mods: tuple[str, ...]) -> bool:
    return all(importlib.util.find_spec(m) is not None for m in mods)


@pytest.fixture(scope="module")
def result() -> dict:
    proc = subprocess.run([sys.executable, str(SCRIPT), "--steps", "20", "--warmup", "5", "--table"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "median us" in proc.stderr  # the table goes to stderr, the JSON alone to stdout
    return json.loads(proc.stdout)


def test_json_keys(result):
    for key in ("benchmark", "machine", "config", "recording", "tcu_step_us", "tcu_iterations",
                "tcu_osqp_info_solve_time_us", "tcu_mpc_status", "qp_alone", "u0_tolerance_Nm", "peers", "targets"):
        assert key in result, key
    assert result["benchmark"] == "bench_mpc"
    assert result["config"]["steps"] == 20 and result["config"]["warmup"] == 5
    assert result["config"]["p"] == 25 and result["config"]["m"] == 1
    for key in ("median", "p99", "max"):
        assert result["tcu_step_us"][key] > 0.0
    assert result["tcu_step_us"]["n"] == 20
    assert result["tcu_iterations"]["max"] >= 1
    assert set(result["peers"]) == set(PEER_MODULES)


def test_the_split_names_every_part_and_adds_up_to_the_step(result):
    split = result["tcu_step_split_us"]
    parts = split["parts_mean_us"]
    assert set(parts) == {"controller", "observer", "plausibility", "adaptation", "em_limits", "final_approach", "law",
                          "mpc", "solver"}
    assert split["steps"] == 20
    # every part ran in the timed Slipping steps (a renamed method fails the script: its class attribute is looked up)
    assert all(v > 0.0 for v in parts.values()), parts
    # exclusive times: they add up to the instrumented step, less only the outermost timer's own call
    assert split["sum_us"] <= split["instrumented_step_mean_us"] + 0.01
    assert split["sum_us"] >= 0.8 * split["instrumented_step_mean_us"], split


def test_replay_and_qp_mirror_are_ours(result):
    assert result["recording"]["slipping_steps"] > 0
    assert result["recording"]["replay_max_abs_diff_vs_recording"] == 0.0
    assert result["qp_alone"]["iterations_equal_ours_every_step"] is True
    assert set(result["tcu_mpc_status"]) <= {"Solved", "SolvedInaccurate"}


@pytest.mark.parametrize("peer", sorted(PEER_MODULES))
def test_peer_agrees_with_ours(result, peer):
    entry = result["peers"][peer]
    if not _installed(PEER_MODULES[peer]):
        assert "skipped" in entry
        pytest.skip(f"{peer} not installed (pip install -e '.[bench]')")
    assert "skipped" not in entry, entry
    assert entry["failures"] == 0, entry.get("last_error")
    assert entry["steps"] == 20
    assert entry["u0_max_abs_diff_Nm"] <= result["u0_tolerance_Nm"], entry
    assert entry["u0_agree"] is True
    for key in ("median_us", "p99_us", "max_us", "ratio_peer_over_ours"):
        assert entry[key] > 0.0


def test_the_tcus_other_solver_runs_the_same_replay(result):
    """bench_mpc runs the replay again with each other [mpc] solver (daqp, the optional extra): its first
    move agrees with ours at every timed step."""
    assert result["config"]["solver"] == "osqp" and set(result["solvers"]) == {"daqp"}
    entry = result["solvers"]["daqp"]
    if not _installed(("daqp",)):
        assert "needs the daqp package" in entry["skipped"]
        pytest.skip("daqp not installed (pip install -e '.[daqp]')")
    assert entry["tcu_step_us"]["n"] == 20 and entry["tcu_step_us"]["median"] > 0.0
    assert entry["status"] == {"Solved": 20}  # the timed steps
    assert entry["u0_max_abs_diff_vs_ours_Nm"] <= result["u0_tolerance_Nm"] and entry["u0_agree"] is True
    assert set(entry["paired_median_us"]) == {"ours", "daqp"} and entry["ratio_vs_ours_paired"] > 0.0
