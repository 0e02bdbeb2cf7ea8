"""hil-sweep's spec: bad specs refused (file, key, expectation; status 2; no traceback), seeds and keys."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dbc.config import read_toml
from ecu_emulators.params import DEFAULT_VEHICLE, load_sigmas
from hil_bench.sweep.cli import main
from hil_bench.sweep.spec import DEFAULT_FILES, load_spec, options_spec, plan

BAD = [
    ("[grid]\nslop_deg = [5.0]\n", "[grid].slop_deg: unknown variable 'slop_deg' (expected a scenario variable"),
    ("[grid]\n\"road.mass\" = [1500.0]\n", "[grid].road.mass: unknown variable 'road.mass'"),
    ("[monte_carlo]\nsamples = 3\n[monte_carlo.vary]\n\"road.m\" = { dist = \"normal\" }\n",
     "[monte_carlo.vary].\"road.m\".sigma: missing (a normal distribution needs sigma, a number >= 0 in kg"),
    ("[monte_carlo]\nsamples = 3\n[monte_carlo.vary]\n\"road.m\" = { dist = \"uniform\", low = 1400.0 }\n",
     "[monte_carlo.vary].\"road.m\".high: missing (a uniform distribution needs low and high, in kg)"),
    ("[monte_carlo]\nsamples = 3\n[monte_carlo.vary]\nfriction_scale = { dist = \"normal\", sigma = -0.1 }\n",
     "[monte_carlo.vary].friction_scale.sigma: expected a standard deviation >= 0 (in -), got -0.1"),
    ("[monte_carlo]\nsamples = 3\n[monte_carlo.vary]\n\"road.m\" = { dist = \"normal\", sigma = \"file\" }\n",
     "\"file\", but the vehicle file gives road.m no sigma"),
    ("[monte_carlo]\nsamples = 3\n[monte_carlo.vary]\n\"road.m\" = { dist = \"gamma\", k = 2 }\n",
     ".dist: unknown distribution 'gamma' (expected one of normal, uniform, truncnormal)"),
    ("[monte_carlo]\nsamples = 3\n[monte_carlo.vary]\n\"road.m\" = { dist = \"truncnormal\", sigma = 50 }\n",
     ".n_sigma: missing (a truncated normal needs n_sigma"),
    ("[envelope]\nsamples = 0\n", "[envelope].samples: expected an integer >= 1, got 0"),
    ("[envelope]\nsamples = 3\ndesign = \"grid\"\n", "[envelope].design: expected one of monte_carlo, lhs, got 'grid'"),
    ("[envelope]\nsamples = 3\n[monte_carlo]\nsamples = 3\n[monte_carlo.vary]\n\"road.m\" = { dist = \"normal\", "
     "sigma = 5 }\n", "[envelope]: a campaign draws its cars from the envelope or from [monte_carlo], not both"),
    ("launches = 0\n", "launches: expected an integer 1..100"),
    ("[monte_carlo]\nsamples = 3\n[monte_carlo.vary]\n\"thermal.beta_*\" = { dist = \"normal\", sigma = 1 }\n",
     "pattern 'thermal.beta_*' matches no variable"),
    ("modes = [\"ice\", \"phev\"]\n", "modes: unknown mode 'phev' (expected one of ice, hev)"),
    ("samples = 3\n", "unknown key 'samples' (expected seed, scenarios"),
    ("controllers = [\"mpc\", \"lqr\"]\n", "controllers: unknown controller 'lqr' (expected one of mpc, pi)"),
]


@pytest.mark.parametrize("text, expected", BAD)
def test_a_bad_spec_is_refused_with_file_key_and_expectation(tmp_path, capsys, text, expected):
    spec = tmp_path / "bad.toml"
    spec.write_text(text)
    out = tmp_path / "out.parquet"
    assert main([str(spec), "--out", str(out), "--no-plots"]) == 2
    err = capsys.readouterr().err
    assert f"hil-sweep: error: {spec}: " in err and expected in err, err
    assert "Traceback" not in err and not out.exists()


@pytest.mark.parametrize("text, expected", [BAD[0], BAD[4]])
@pytest.mark.slow
def test_the_console_script_refuses_a_bad_spec_in_one_line(tmp_path, text, expected):
    """Through the installed entry point (dbc.cli.guarded around the CLI), in a process of its own."""
    spec = tmp_path / "bad.toml"
    spec.write_text(text)
    out = tmp_path / "out.parquet"
    env = {**os.environ, "RERUN_TELEMETRY_ENABLED": "false"}
    r = subprocess.run([sys.executable, "-m", "hil_bench.sweep", str(spec), "--out", str(out), "--no-plots"],
                       capture_output=True, text=True, timeout=120, env=env, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert r.stderr.startswith(f"hil-sweep: error: {spec}: ") and expected in r.stderr, r.stderr
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr and not out.exists(), r.stderr


def test_a_bad_option_is_refused_naming_it(tmp_path, capsys):
    assert main(["--scenario", "paper-9", "--out", str(tmp_path / "o.parquet")]) == 2
    err = capsys.readouterr().err
    assert "--scenario: unknown scenario 'paper-9' (expected one of paper-1, paper-2" in err and "Traceback" not in err


@pytest.mark.parametrize("module, dist", [("pyarrow", "pyarrow"), ("matplotlib", "matplotlib")])
def test_a_missing_extra_says_what_to_install(tmp_path, capsys, monkeypatch, module, dist):
    monkeypatch.setitem(sys.modules, module, None)  # import fails as if not installed
    assert main(["--samples", "1", "--out", str(tmp_path / "o.parquet")]) == 2
    err = capsys.readouterr().err
    assert f"missing {dist}" in err and "pip install -e '.[sweep]'" in err and "Traceback" not in err


def test_scheduler_without_distributed_says_what_to_install(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)
    assert main(["--samples", "1", "--scheduler", "local", "--no-plots", "--out", str(tmp_path / "o.parquet")]) == 2
    err = capsys.readouterr().err
    assert "dask[distributed] (for --scheduler)" in err and "Traceback" not in err


def _spec(tmp_path, text: str):
    p = tmp_path / "s.toml"
    p.write_text(text)
    return load_spec(p)


MC = "seed = {seed}\nscenarios = [\"paper-1\", \"paper-2\"]\n[monte_carlo]\nsamples = 3\n[monte_carlo.vary]\n{vary}"
ALPHAS = "\"thermal.alpha_*\" = { dist = \"normal\", sigma = \"file\" }\n"


def test_plan_is_reproducible_paired_and_stable_under_added_variables(tmp_path):
    a = plan(*_spec(tmp_path, MC.format(seed=5, vary=ALPHAS)))
    again = plan(*_spec(tmp_path, MC.format(seed=5, vary=ALPHAS)))
    other = plan(*_spec(tmp_path, MC.format(seed=6, vary=ALPHAS)))
    mass = "\"road.m\" = { dist = \"uniform\", low = 1500, high = 1700 }\n"
    more = plan(*_spec(tmp_path, MC.format(seed=5, vary=ALPHAS + mass)))
    assert [t.key for t in a] == [t.key for t in again] and [t.values for t in a] == [t.values for t in again]
    assert len({t.key for t in a}) == len(a) == 2 * 3 * 2  # scenarios x samples x modes, every key its own
    assert all(x.values != y.values for x, y in zip(a, other))
    # the modes and scenarios of one sample share its draws (paired comparisons)
    by_sample = {}
    for t in a:
        by_sample.setdefault(t.sample, []).append(t.values)
    assert all(all(v == vs[0] for v in vs) for vs in by_sample.values())
    # adding a variable does not change the draws of the others
    assert all({k: y.values[k] for k in x.values} == x.values for x, y in zip(a, more))
    assert all(1500 <= t.values["road.m"] <= 1700 for t in more)


def test_draws_follow_the_vehicle_files_mean_and_sigma(tmp_path):
    text = MC.format(seed=1, vary=ALPHAS).replace("samples = 3", "samples = 400").replace('"paper-1", ', "")
    tasks = [t for t in plan(*_spec(tmp_path, text)) if t.mode == "ice"]
    doc, sigmas = read_toml(DEFAULT_VEHICLE), load_sigmas(DEFAULT_VEHICLE)["thermal"]
    for key in ("alpha_4", "alpha_7"):
        mean, sigma = doc["thermal"][key]["value"], sigmas[key]
        x = np.array([t.values[f"thermal.{key}"] for t in tasks])
        assert abs(x.mean() - mean) < 4 * sigma / np.sqrt(x.size) and abs(x.std(ddof=1) / sigma - 1) < 0.15


def test_an_envelope_campaign_draws_every_range_of_the_tcus_envelope_as_a_latin_hypercube(tmp_path):
    """[envelope]: every variable of hil_bench.sweep.envelope, uniform ones one draw in each of n equal strata
    of their range (a Latin hypercube), the alphas within +-alpha_n_sigma of the file's sigma, every car its
    own draws and shared by its modes and laws; the sensor biases become offset faults for the whole run, the
    full-load and kiss-point variables move the vehicle file's curve and gap."""
    from hil_bench.sweep.run import build_launch
    from hil_bench.sweep.spec import envelope_vary
    from tcu.params import load_tcu_params

    n = 8
    spec, inputs = _spec(tmp_path, f"scenarios = [\"paper-2\"]\ncontrollers = [\"mpc\", \"pi\"]\n[envelope]\nsamples = {n}\n")
    tasks = plan(spec, inputs)
    assert spec.envelope and spec.design == "lhs" and len(tasks) == n * 2 * 2
    env, vary = load_tcu_params().envelope, envelope_vary(inputs)
    assert set(tasks[0].values) == set(vary)
    cars = {t.sample: t.values for t in tasks}
    assert all(t.values == cars[t.sample] for t in tasks)  # a car's modes and laws share its draws
    for name, d in vary.items():
        x = np.array([cars[i][name] for i in range(n)])
        if d.kind == "uniform":
            strata = np.floor((x - d.a) / (d.b - d.a) * n).astype(int)
            assert sorted(strata) == list(range(n)), name  # one draw in each stratum
        else:
            nominal = inputs.variables[name].nominal(inputs, inputs.scenario("paper-2"))
            assert np.all(np.abs(x - nominal) <= env.alpha_n_sigma * d.b + 1e-12), name
    assert all(env.m_min <= cars[i]["road.m"] <= env.m_max for i in range(n))
    launch = build_launch(tasks[0])
    offsets = {f.target: f.params["offset"] for f in launch.faults if f.kind == "offset"}
    assert offsets == {k[len("offset."):]: v for k, v in tasks[0].values.items() if k.startswith("offset.")}
    assert all(f.start_s == 0.0 for f in launch.faults)
    nominal = read_toml(DEFAULT_VEHICLE)
    cp, eng = launch.vehicle.plant.clutch, launch.vehicle.engine
    assert eng.T_fl[4] == pytest.approx(nominal["engine"]["T_fl"]["value"][4] * tasks[0].values["full_load_scale"])
    kiss = cp.x_stroke - cp.i_lev * cp.g_0  # the plant's kiss point moved by kiss_shift_mm
    assert kiss == pytest.approx(5.0 + tasks[0].values["kiss_shift_mm"])
    assert launch.vehicle.plant.road.m == tasks[0].values["road.m"]


@pytest.mark.slow
def test_a_run_of_several_launches_carries_what_the_tcu_learnt_and_reports_both(tmp_path):
    from hil_bench.sweep.run import run_one

    spec, inputs = _spec(tmp_path, "scenarios = [\"paper-2\"]\nmodes = [\"ice\"]\nlaunches = 2\n")
    (task,) = plan(spec, inputs)
    row = run_one(task).row
    assert row["status"] == "ok" and row["first.lockup_time_s"] is not None and row["adapt.launches"] == 2
    assert row["adapt.T_NA"] != inputs.tcu_params.engine_map.T_NA or row["adapt.clutch_scale"] != 1.0
    single = run_one(plan(*_spec(tmp_path, "scenarios = [\"paper-2\"]\nmodes = [\"ice\"]\n"))[0]).row
    assert "first.lockup_time_s" not in single and single["adapt.launches"] == 1
    assert single["theta_cm_rise_C"] == row["first.theta_cm_rise_C"]  # the first of two is the launch alone


def test_the_documented_specs_plan_what_they_say():
    docs = Path(__file__).resolve().parents[2] / "docs" / "campaigns"
    example = plan(*load_spec(docs / "example.toml"))
    assert len(example) == 2 * 3 * 50 * 2
    assert {"road.m", "friction_scale", "clutch_actuator.tau_c", "thermal.alpha_9"} <= set(example[0].values)
    envelope = plan(*load_spec(docs / "envelope.toml"))
    assert len(envelope) == 500 * 2 * 2 and envelope[0].launches == 2 and envelope[0].scenario_values["duration_s"] == 8
    alphas = plan(*load_spec(docs / "paper-alphas.toml"))
    same = plan(*options_spec("all", "ice,hev", 500, 2019, None, DEFAULT_FILES))
    assert len(alphas) == 2000 and [t.key for t in alphas] == [t.key for t in same]


def test_controllers_multiply_the_runs_and_share_the_draws(tmp_path):
    one = plan(*_spec(tmp_path, MC.format(seed=5, vary=ALPHAS)))
    both = plan(*_spec(tmp_path, "controllers = [\"mpc\", \"pi\"]\n" + MC.format(seed=5, vary=ALPHAS)))
    assert len(both) == 2 * len(one) and {t.controller for t in both} == {"mpc", "pi"}
    assert {t.key for t in one} < {t.key for t in both}  # adding a controller keeps the others' keys
    by = {}
    for t in both:
        by.setdefault((t.scenario, t.sample), set()).add(tuple(sorted(t.values.items())))
    assert all(len(v) == 1 for v in by.values())


@pytest.mark.slow
def test_version_and_help_follow_the_programs_conventions():
    env = {**os.environ, "RERUN_TELEMETRY_ENABLED": "false"}
    v = subprocess.run([sys.executable, "-m", "hil_bench.sweep", "--version"], capture_output=True, text=True, env=env)
    assert v.returncode == 0 and "mhev-launch-hil" in v.stdout
    h = subprocess.run([sys.executable, "-m", "hil_bench.sweep", "--help"], capture_output=True, text=True, env=env)
    assert h.returncode == 0 and "``" not in h.stdout and ":mod:" not in h.stdout and "exit status" in h.stdout
