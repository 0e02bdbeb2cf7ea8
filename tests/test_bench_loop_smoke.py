"""Smoke tests of benchmarks/bench_loop.py and benchmarks/bench_realtime.py: they run, their JSON has
the keys, the figures are consistent with each other. No timed assertions."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from dbc.codec import REJECT_KINDS
from ecu_emulators.registry import NODE_NAMES

from netns import netns_available

pytestmark = pytest.mark.slow  # whole programs, campaigns or benchmarks: pyproject.toml's markers

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
NODES = (*NODE_NAMES, "tcu")
GROUPS = (*NODES, "monitor_recording", "scheduler")
LAYERS = ("dbc.encode", "dbc.check", "dbc.secoc", "bus.send", "bus.recv", "tcu.control", "models", "record.buffer",
          "record.flush", "node.rx", "node.tx", "node.app", "other")


def _run(script: str, *args: str, timeout: float) -> tuple[dict, str]:
    proc = subprocess.run([sys.executable, str(BENCH / script), *args, "--table"], capture_output=True, text=True,
                          timeout=timeout)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout), proc.stderr


@pytest.fixture(scope="module")
def loop() -> tuple[dict, str]:
    return _run("bench_loop.py", "--runs", "1", "--duration", "0.5", "--no-warmup", timeout=600)


def test_loop_json_keys(loop):
    r, err = loop
    assert "real-time factor" in err and "us per tick, by node" in err  # the table on stderr
    assert "-i virtual" in err and "-i inproc" in err
    for key in ("benchmark", "machine", "config", "by_interface", "launch"):
        assert key in r, key
    assert r["benchmark"] == "bench_loop"
    assert r["config"]["duration_s"] == 0.5 and r["config"]["runs"] == 1
    assert r["config"]["interfaces"] == ["virtual", "inproc"] == list(r["by_interface"])
    assert "loadavg_before_after" in r["machine"]
    for iface, res in r["by_interface"].items():
        for key in ("logging_on", "logging_off", "logging_cost_us_per_tick", "split_by_node", "split_by_layer",
                    "secoc_off", "secoc_cost_pct"):
            assert key in res, (iface, key)
        for mode, f in (*((m, res[m]) for m in ("logging_on", "logging_off")),
                        *((m, res["secoc_off"][m]) for m in ("logging_on", "logging_off"))):
            assert set(res["secoc_cost_pct"][mode]) == {"from_median_rtf", "from_median_tick", "median_of_pairs"}
            assert f["ticks"] == 50 == r["config"]["ticks_expected"]
            for key in ("rtf", "rtf_loop", "us_per_tick_loop", "run_wall_s", "loop_wall_s", "rtf_from_median_tick"):
                assert f[key] > 0.0, (iface, mode, key)
            assert f["tick_us"]["n"] == 49  # tick-to-tick intervals of the one run
            assert 0 <= f["ticks_over_20ms"] <= f["tick_us"]["n"]
            assert (f["ticks_over_20ms"] > 0) == (f["tick_us"]["max"] > 20000.0)
        on = res["logging_on"]
        assert on["rrd_bytes"] > 0 and on["scalars_sent"] > 0  # the recording really went through Rerun to a file
        assert "rtf_with_rrd_flush" in on and "rrd_bytes" not in res["logging_off"]
    # instrumentation, logging and the interface change nothing in the launch
    assert r["launch"]["summary_identical_in_every_run"] is True


@pytest.mark.parametrize("iface", ["virtual", "inproc"])
def test_loop_split_adds_up(loop, iface):
    r, _ = loop
    res = r["by_interface"][iface]
    for mode in ("logging_on", "logging_off"):
        node, layer = res["split_by_node"][mode], res["split_by_layer"][mode]
        assert tuple(node["us_per_tick"]) == GROUPS and tuple(layer["us_per_tick"]) == LAYERS
        for split in (node, layer):
            parts = split["us_per_tick"]
            total = split["total_us_per_tick"]["mean"]
            assert total > 0.0
            # exclusive times: the parts add up to the instrumented loop time (rounding only), also over
            # the ticks without a stall
            assert sum(e["mean"] for e in parts.values()) == pytest.approx(total, abs=0.1 * len(parts))
            calm = split["total_us_per_tick"]["mean_calm"]
            assert sum(e["mean_calm"] for e in parts.values()) == pytest.approx(calm, abs=0.1 * len(parts))
            assert sum(e["share_pct"] for e in parts.values()) == pytest.approx(100.0, abs=0.1 * len(parts))
            assert 0 <= split["stalled_ticks"] <= res[mode]["ticks"] and "instrumentation_overhead_us_per_tick" in split
            for e in parts.values():
                for key in ("mean", "mean_calm", "median", "p99", "max", "share_pct", "calls_per_tick"):
                    assert key in e
        for g in GROUPS:
            e = node["us_per_tick"][g]
            assert sum(p["mean"] for p in e["parts"].values()) == pytest.approx(e["mean"], abs=0.1 * len(e["parts"]))
        assert node["us_per_tick"]["tcu"]["parts"]["control"]["calls_per_tick"] == pytest.approx(1.0, abs=0.05)
        assert layer["us_per_tick"]["bus.send"]["calls_per_tick"] >= 13  # every frame of the matrix, every tick


@pytest.fixture(scope="module")
def realtime() -> tuple[dict, str]:
    reason = netns_available()
    if reason:
        pytest.skip(f"bench_realtime needs a private network namespace (unshare -n): {reason}")
    return _run("bench_realtime.py", "--duration", "2", timeout=300)


def test_realtime_json_keys(realtime):
    r, err = realtime
    assert "jit p99" in err
    for key in ("benchmark", "machine", "config", "exit_codes", "process", "nodes", "rx", "frames", "baseline",
                "launch", "targets"):
        assert key in r, key
    assert r["benchmark"] == "bench_realtime" and r["config"]["duration_s"] == 2.0
    # the TCU runs until stopped: SIGTERM, then a clean stop with status 143 (dbc/cli.py); the emulators' 2 s
    # are too short for the launch to lock up: status 1, said in launch_failure, the figures kept
    assert r["exit_codes"] == {"emu": 1, "baseline": 0, "tcu": 143}, r.get("stderr_tail")
    assert r["launch_failure"].startswith("the launch failed: "), r["launch_failure"]  # no lock-up, or a stall
    assert set(r["nodes"]) == {*NODES, "baseline"}
    for name, v in r["nodes"].items():
        assert v["ticks"] > 0, name
        assert isinstance(v["overruns"], int), name
        assert set(v["period_jitter_us"]) == {"p50", "p99", "max"}, name
    assert set(r["nodes"]["tcu"]["latency_us"]) == {"p50", "p99", "max"}
    assert r["nodes"]["plant"]["ticks"] == r["nodes"]["baseline"]["ticks"] == 200
    assert set(r["rx"]) == set(NODES)
    for c in r["rx"].values():
        assert set(c) == {"ok", "lost", "repeat", *REJECT_KINDS, "invalid"} and c["ok"] > 0
    assert r["frames"]["plant_ticks"] == 200 and r["frames"]["tcu_control_steps"] > 0
    for key in ("stall_events", "late_starts", "stalls_over_2ms", "stalls_over_2ms_n"):
        assert key in r["baseline"]
    assert set(r["baseline"]["stall_events"]) == {"n", "total_ms", "max_ms", "by_size_ms"}
    assert "tcu_ticks_without_step" in r["frames"] and "cpu_steal_s_during_run" in r
    assert set(r["targets"]) == {"jitter_p99_le_1ms", "no_overruns", "no_lost_frames"}
    assert r["launch"]["scenario"] == "paper-2"


def test_cycle_json_keys_and_figures():
    """bench_cycle.py on a one-launch stop-and-go cycle, ICE, without the Rerun stream: the keys, the launch
    finished, the simulated time the ticks run and the real-time factors consistent with it (no timed assertion)."""
    r, err = _run("bench_cycle.py", "--modes", "ice", "--launches", "1", "--no-logging", "--bus-only", timeout=600)
    assert "rtf" in err and "stop-and-go in process" in err and "the bus alone" in err
    assert r["benchmark"] == "bench_cycle" and r["config"]["launches"] == 1 and r["config"]["secoc"] is True
    assert Path(r["imports_from"]) == BENCH.parent  # this tree's packages
    f = r["by_mode"]["ice"]
    assert f["launches_done"] == 1 and len(f["launches"]) == 1 and f["launches"][0]["failure"] is None
    assert f["summary_identical_in_every_run"] is True
    # one launch, its drive, its stop and the 2 s hold at the end: far shorter than the scenario's 1200 s bound
    assert 10.0 < f["simulated_s"] < 60.0
    assert f["wall_s"] >= f["loop_s"] > 0.0 and f["cpu_s"] > 0.0
    assert f["rtf"] == pytest.approx(f["simulated_s"] / f["wall_s"], rel=0.02)
    assert f["rtf_loop"] >= f["rtf"]
    # the bus alone: as many ticks, the models and the controller frozen (the car never launched)
    bus = f["bus_only"]
    assert bus["ticks"] == round(f["simulated_s"] / 0.01) and bus["launches_done"] == 0
    assert bus["rtf_loop"] >= bus["rtf"] > 0.0 and bus["tick_median_us"] > 0.0
    assert f["bus_share_pct"] == pytest.approx(100 * bus["tick_median_us"] / f["tick_median_us"], abs=0.2)
