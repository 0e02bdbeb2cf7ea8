"""hil-sweep campaigns: pool and LocalCluster give the same rows, the summary follows from the rows,
a run that raises is a row, a killed or interrupted campaign keeps its rows and resumes to the same."""
from __future__ import annotations

import json
import os
import signal
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pyarrow.parquet as pq
import pytest

from hil_bench.sweep.cli import main
from hil_bench.sweep.executors import PoolBackend, execute
from hil_bench.sweep.run import run_one
from hil_bench.sweep.spec import load_spec, plan

pytestmark = pytest.mark.slow  # whole programs, campaigns or benchmarks: pyproject.toml's markers

# 2 grid points x 2 samples x 2 modes; R_i = 0.13 m >= R_o = 0.12 m: an invalid clutch, each such run raises.
# 3 s: the launch locks up (2.4 s after the request at 0.2 s), so every figure of the summary is there
SPEC = """\
seed = 7
scenarios = ["paper-2"]
modes = ["ice", "hev"]
duration_s = 3.0
[grid]
"clutch.R_i" = [0.08, 0.13]
[monte_carlo]
samples = 2
[monte_carlo.vary]
"thermal.alpha_*" = { dist = "normal", sigma = "file" }
"""
# short runs for the interruption tests: 1 s, no lock-up yet, 16 runs on one worker
SHORT = ["--scenario", "paper-2", "--samples", "8", "--seed", "3", "--duration", "1.0", "--workers", "1", "--no-plots"]


def _rows(path: Path) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in pq.read_table(path).to_pylist()]


@pytest.fixture(scope="module")
def campaigns(tmp_path_factory):
    """The same spec on the local pool and on a LocalCluster of 2 workers."""
    d = tmp_path_factory.mktemp("sweep")
    (d / "spec.toml").write_text(SPEC)
    out = {}
    for name, extra in (("pool", []), ("cluster", ["--scheduler", "local"])):
        out[name] = d / f"{name}.parquet"
        assert main([str(d / "spec.toml"), "--out", str(out[name]), "--workers", "2", "--quiet", *extra]) == 0
    return out


def test_pool_and_local_cluster_give_identical_rows(campaigns):
    pool, cluster = (pq.read_table(campaigns[k]) for k in ("pool", "cluster"))
    assert pool.num_rows == 8 and pool.schema.equals(cluster.schema)
    assert pool.drop(["wall_time_s"]).equals(cluster.drop(["wall_time_s"]))
    assert len(set(pool.column("run_key").to_pylist())) == 8


def test_a_run_that_raises_is_a_row_with_its_message_and_the_campaign_goes_on(campaigns):
    rows = _rows(campaigns["pool"])
    bad = [r for r in rows if r["param.clutch.R_i"] == 0.13]
    good = [r for r in rows if r["param.clutch.R_i"] == 0.08]
    assert len(bad) == len(good) == 4
    for r in bad:
        assert r["status"] == "error" and "R_i = 0.13 m must be smaller than R_o = 0.12 m" in r["error"]
        assert r["theta_cm_rise_C"] is None
    assert all(r["status"] == "ok" and r["error"] is None and r["lockup_time_s"] > 2 for r in good)


def test_rows_hold_key_parameters_seeds_summary_and_observer_error(campaigns):
    from dbc.summary import summarize

    rows = _rows(campaigns["pool"])
    keys = set(rows[0])
    summary_keys = set(summarize([], "x", "ice", ())) - {"scenario", "mode"}
    assert summary_keys <= keys  # every figure of the launch summary, whatever it holds
    assert {"run_key", "seed", "sample_seed", "run_seed", "param.thermal.alpha_4", "param.slope_deg",
            "observer_error_max_K", "status", "error"} <= keys
    ice, hev = ([r for r in rows if r["status"] == "ok" and r["mode"] == m] for m in ("ice", "hev"))
    assert [r["param.thermal.alpha_7"] for r in ice] == [r["param.thermal.alpha_7"] for r in hev]  # paired
    assert ice[0]["param.thermal.alpha_7"] != ice[1]["param.thermal.alpha_7"]
    # the TCU keeps its nominal observer while the truth is perturbed: the estimate is off
    assert all(r["observer_error_max_K"] > 0.1 for r in ice + hev)


def _independent_stats(xs):
    p5, _, p95 = (statistics.quantiles(xs, n=20, method="inclusive")[i] for i in (0, 9, 18))
    return {"mean": statistics.fmean(xs), "std": statistics.stdev(xs), "p5": p5, "p50": statistics.median(xs),
            "p95": p95, "min": min(xs), "max": max(xs), "n": len(xs)}


def test_the_summary_follows_from_the_rows(campaigns):
    rows = _rows(campaigns["pool"])
    summary = json.loads(campaigns["pool"].with_suffix(".summary.json").read_text())["groups"]
    md = campaigns["pool"].with_suffix(".md").read_text()
    by = {e["grid"]["clutch.R_i"]: e for e in summary}
    assert set(by) == {0.08, 0.13}
    assert by[0.13]["modes"]["hev"]["statuses"] == {"error": 2} and by[0.13]["rise_reduction_pct"] == {"n": 0}
    good = [r for r in rows if r["param.clutch.R_i"] == 0.08]
    for mode in ("ice", "hev"):
        rise = [r["theta_cm_rise_C"] for r in good if r["mode"] == mode]
        lock = [r["lockup_time_s"] for r in good if r["mode"] == mode]
        got = by[0.08]["modes"][mode]
        for name, xs in (("theta_cm_rise_C", rise), ("lockup_time_s", lock)):
            want = _independent_stats(xs)
            assert got[name] == pytest.approx(want, abs=1e-4)
        assert f"| {mode} | 2 | ok 2 | {statistics.fmean(rise):.2f} | {statistics.stdev(rise):.2f} |" in md
    sample = {}
    for r in good:
        sample.setdefault(r["sample"], {})[r["mode"]] = r["theta_cm_rise_C"]
    red = [100 * (s["ice"] - s["hev"]) / s["ice"] for s in sample.values()]
    assert by[0.08]["rise_reduction_pct"] == pytest.approx(_independent_stats(red), abs=1e-4)
    assert f"| 2 | {statistics.fmean(red):.2f} | {statistics.stdev(red):.2f} |" in md
    assert campaigns["pool"].with_suffix(".png").stat().st_size > 10_000


def _sweep(out: Path, *args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "hil_bench.sweep", *SHORT, "--out", str(out), "--quiet", *args],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            env={**os.environ, "RERUN_TELEMETRY_ENABLED": "false"})


def _wait_rows(journal: Path, n: int, proc: subprocess.Popen, timeout: float = 600.0) -> None:
    """Until the journal holds ``n`` rows; ``timeout`` only guards against a hang (the first rows took more than
    60 s with two CPU hogs beside the suite)."""
    t0 = time.monotonic()
    while not (journal.exists() and len(journal.read_text().splitlines()) > n):  # the header and n rows
        assert proc.poll() is None, proc.stderr.read()
        assert time.monotonic() - t0 < timeout
        time.sleep(0.01)


def test_resume_after_a_killed_campaign_gives_the_rows_of_an_uninterrupted_one(tmp_path):
    whole, part = tmp_path / "whole.parquet", tmp_path / "part.parquet"
    proc = _sweep(part)
    _wait_rows(part.with_name(part.name + ".journal"), 3, proc)
    os.killpg(proc.pid, signal.SIGKILL)  # the campaign's own process group: it, its fork server, its worker
    proc.wait()
    journal = part.with_name(part.name + ".journal").read_text().splitlines()
    kept = len(journal) - 1
    assert 3 <= kept < 16, "killed too late to test a resume"
    assert main([*SHORT, "--out", str(part), "--resume", "--quiet"]) == 0
    assert main([*SHORT, "--out", str(whole), "--quiet"]) == 0
    assert _rows(part) == _rows(whole) and len(_rows(whole)) == 16
    # the rows finished before the kill were kept, not run again
    walls = set(pq.read_table(part)["wall_time_s"].to_pylist())
    assert {json.loads(line)["wall_time_s"] for line in journal[1:]} <= walls
    assert not part.with_name(part.name + ".journal").exists()


def test_sigint_stops_cleanly_keeping_every_finished_row(tmp_path):
    out = tmp_path / "int.parquet"
    proc = _sweep(out)
    journal = out.with_name(out.name + ".journal")
    _wait_rows(journal, 2, proc)
    os.kill(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    rows = _rows(out)
    assert 2 <= len(rows) < 16 and all(r["status"] == "no_lockup" for r in rows)
    assert not journal.exists()


def _dies_on_one_run(task):
    """A worker function that kills its own process on one run (as an out-of-memory kill would)."""
    if task.sample == 1 and task.mode == "hev":
        os._exit(3)
    return run_one(task)


def test_a_worker_that_dies_is_a_row_and_the_campaign_goes_on(tmp_path):
    tasks = _valid_tasks(tmp_path, duration="0.5")
    results = list(execute(tasks, PoolBackend(2), threading.Event(), fn=_dies_on_one_run))
    status = {(r.row["sample"], r.row["mode"]): r.row["status"] for r in results}
    assert len(results) == len(tasks) == 6
    assert status.pop((1, "hev")) == "worker_lost" and set(status.values()) == {"no_lockup"}


def _write(p: Path, text: str) -> Path:
    p.write_text(text)
    return p


def _valid_tasks(tmp_path: Path, duration: str = "3.0") -> list:
    """SPEC's runs with the valid clutch only, 3 samples: 6 runs of ``duration`` s."""
    text = SPEC.replace("[0.08, 0.13]", "[0.08]").replace("samples = 2", "samples = 3")
    return plan(*load_spec(_write(tmp_path / "s.toml", text.replace("duration_s = 3.0", f"duration_s = {duration}"))))


def test_record_failures_writes_the_recording_and_trace_of_failed_runs(tmp_path):
    rec = tmp_path / "failed"
    assert main(["--scenario", "paper-2", "--modes", "hev", "--samples", "1", "--duration", "0.5", "--workers", "1",
                 "--no-plots", "--quiet", "--out", str(tmp_path / "r.parquet"), "--record-failures", str(rec)]) == 0
    (row,) = _rows(tmp_path / "r.parquet")
    assert row["status"] == "no_lockup"
    stem = rec / f"paper-2-hev-{row['run_key']}"
    assert Path(f"{stem}.rrd").stat().st_size > 10_000
    frames = list(can.BLFReader(f"{stem}.blf"))
    assert len(frames) > 50 * 10 and not Path(f"{stem}.txt").exists()  # 50 ticks of 10+ frames; summary matched


def _always_dies(task):
    os._exit(4)


def test_workers_that_cannot_run_stop_the_campaign_with_an_error(tmp_path):
    from hil_bench.sweep.executors import LOST_IN_A_ROW, WorkersDying

    got = []
    with pytest.raises(WorkersDying, match=f"{LOST_IN_A_ROW} runs in a row killed their worker process"):
        for r in execute(_valid_tasks(tmp_path), PoolBackend(2), threading.Event(), fn=_always_dies):
            got.append(r.row["status"])
    assert got == ["worker_lost"] * (LOST_IN_A_ROW - 1)


def test_a_dask_worker_that_dies_is_a_row_and_the_campaign_goes_on(tmp_path):
    import dask

    from hil_bench.sweep.executors import DaskBackend

    tasks = _valid_tasks(tmp_path, duration="0.5")
    # no retry on another worker, so the run that kills its worker is lost at its first death; the others
    # must not be: one run in flight per worker, the only one Dask holds the death against
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        results = list(execute(tasks, DaskBackend("local", 2, in_flight=1), threading.Event(), fn=_dies_on_one_run))
    status = {(r.row["sample"], r.row["mode"]): r.row for r in results}
    assert len(results) == len(tasks) == 6
    lost = status.pop((1, "hev"))
    assert lost["status"] == "worker_lost" and "KilledWorker" in lost["error"]
    assert {r["status"] for r in status.values()} == {"no_lockup"}


def test_secoc_is_on_by_default_and_changes_no_figure(tmp_path, capsys):
    common = ["--scenario", "paper-2", "--modes", "hev", "--samples", "1", "--duration", "0.5", "--workers", "1",
              "--no-plots"]
    assert main([*common, "--out", str(tmp_path / "on.parquet")]) == 0
    assert "hil-sweep: SecOC on with the DEMO keys" in capsys.readouterr().err
    assert main([*common, "--no-secoc", "--out", str(tmp_path / "off.parquet")]) == 0
    assert "SecOC off (--no-secoc)" in capsys.readouterr().err
    (on,), (off,) = _rows(tmp_path / "on.parquet"), _rows(tmp_path / "off.parquet")
    assert on.pop("secoc") is True and off.pop("secoc") is False
    assert on == off  # authenticated frames carry the same signals


def test_a_bad_key_file_is_refused(tmp_path, capsys):
    keys = _write(tmp_path / "keys.toml", "[keys]\nTCU = \"00112233\"\n")
    assert main(["--samples", "1", "--secoc-keys", str(keys), "--out", str(tmp_path / "k.parquet")]) == 2
    err = capsys.readouterr().err
    assert f"{keys}: [keys] TCU: expected an AES-128 key as 32 hex digits" in err and "Traceback" not in err
    assert not (tmp_path / "k.parquet").exists()
