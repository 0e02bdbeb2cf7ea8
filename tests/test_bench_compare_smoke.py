"""Smoke test of benchmarks/bench_compare.py: it exports a revision, runs both sides' benchmarks from
their own trees, and reports every figure for both with its ratio. No timed assertions."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "bench_compare.py"


def _git_ok() -> bool:
    if shutil.which("git") is None:
        return False
    return subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True).returncode == 0


pytestmark = [pytest.mark.skipif(not _git_ok(), reason="needs git and a git checkout"),
              pytest.mark.slow]  # a benchmark run: pyproject.toml's markers


@pytest.fixture(scope="module")
def result() -> tuple[dict, str]:
    proc = subprocess.run([sys.executable, str(SCRIPT), "--rev", "HEAD", "--rounds", "2", "--steps", "20",
                           "--warmup", "5", "--loop-runs", "1", "--duration", "0.3", "-i", "inproc", "--pairs", "2", "--table"],
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout), proc.stderr


def test_json_keys(result):
    r, err = result
    assert "tree/rev" in err and "TCU step median" in err  # the table on stderr, the JSON alone on stdout
    for key in ("benchmark", "machine", "config", "sides", "rounds", "figures", "errors", "targets", "paired"):
        assert key in r, key
    assert r["benchmark"] == "bench_compare" and r["errors"] == []
    assert len(r["rounds"]) == 2 and r["config"]["interfaces"] == ["inproc"]
    assert len(r["machine"]["loadavg_before_each_round_after"]) == 3
    t = r["targets"]
    assert set(t) == {"tcu_step_median_le_0_8x_rev", "inproc_rtf_logging_on_ge_1_5x_rev", "tree_qps_not_solved"}
    assert t["tcu_step_median_le_0_8x_rev"]["ratio"] == r["paired"]["tcu_step_median_us"]["ratio"]
    assert t["tree_qps_not_solved"] == {"each_round": [0, 0], "met": True}


def test_each_side_runs_its_own_tree(result):
    r, _ = result
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    rev, tree = r["sides"]["rev"], r["sides"]["tree"]
    assert rev["commit"] == head == tree["head"]
    assert Path(tree["path"]) == ROOT
    assert set(rev["imports_from"]) >= {"dbc", "tcu", "ecu_emulators"}
    for pkg, where in tree["imports_from"].items():
        assert Path(where) == ROOT / pkg
    rev_root = {Path(w).parent for w in rev["imports_from"].values()}
    assert len(rev_root) == 1 and rev_root != {ROOT}  # the export, not this tree


def test_every_figure_on_both_sides(result):
    r, _ = result
    f = r["figures"]
    names = ("tcu_step_median_us", "tcu_step_cpu_median_us", "osqp_solve_alone_median_us", "osqp_iterations_median",
             "loop_inproc_rtf_logging_on", "loop_inproc_rtf_logging_on_secoc_off", "loop_inproc_us_per_tick_logging_on")
    for name in names:
        e = f[name]
        assert e["rev"] is not None and e["tree"] is not None, name
        assert e["ratio"] == pytest.approx(e["tree"] / e["rev"], rel=1e-2), name
        assert len(e["ratio_each_round"]) == 2
        best = min if e["lower_is_better"] else max
        assert e["ratio_of_best_rounds"] == pytest.approx(best(e["tree_each_round"]) / best(e["rev_each_round"]),
                                                          rel=1e-2)
        assert e["speedup"] == pytest.approx(e["ratio"] if not e["lower_is_better"] else 1 / e["ratio"], rel=1e-2)
    assert f["tcu_step_median_us"]["lower_is_better"] and not f["loop_inproc_rtf_logging_on"]["lower_is_better"]
    # the same code on both sides: the deterministic figures are equal, whatever the times
    assert f["osqp_iterations_median"]["rev"] == f["osqp_iterations_median"]["tree"]
    for rnd in r["rounds"]:
        for side in ("rev", "tree"):
            assert rnd[side]["launch_summary_identical_in_every_run"] is True
            assert set(rnd[side]["mpc_status"]) <= {"Solved", "SolvedInaccurate"}


def test_a_bad_revision_is_one_line(tmp_path):
    proc = subprocess.run([sys.executable, str(SCRIPT), "--rev", "no-such-revision-xyz"], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1
    assert "no-such-revision-xyz" in proc.stderr and "Traceback" not in proc.stderr


def test_the_paired_probe_times_both_sides_in_turn(result):
    r, err = result
    assert "paired probe" in err
    p = r["paired"]
    assert set(p) == {"tcu_step_median_us", "tcu_step_cpu_median_us", "loop_inproc_rtf_logging_on",
                      "loop_inproc_rtf_cpu_logging_on"}
    for name, e in p.items():
        assert e["rev"] > 0.0 and e["tree"] > 0.0 and len(e["ratio_each_pair"]) == 2, name
        assert min(e["ratio_each_pair"]) <= e["ratio"] <= max(e["ratio_each_pair"])
        assert e["lower_is_better"] is not name.startswith("loop_")


def test_rounds_and_pairs_cannot_both_be_zero():
    proc = subprocess.run([sys.executable, str(SCRIPT), "--rev", "HEAD", "--rounds", "0", "--pairs", "0"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "--rounds and --pairs" in proc.stderr
