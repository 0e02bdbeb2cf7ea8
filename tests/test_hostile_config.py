"""Hostile configuration (issue 12, item 6): every case of the issue's table refused by every program that
reads the file, with the file, the key and what was expected, status 2, no traceback; and every file the
loaders accept, fuzzed, either refused the same way or run without raising, its TCU's commands finite and
inside constraints (7)-(9) of [P19], its plant's state finite (issue 23, item 4)."""
from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import subprocess
import sys
import tomllib
import uuid
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dbc import DBC_PATH
from dbc.config import MAX_FILE_BYTES, ConfigError, MissingFile, read_text
from dbc.secoc import DEMO_KEY_FILE
from ecu_emulators.clutch_actuator.model import ClutchActuator
from ecu_emulators.ecm.model import EngineEcu, EngineInputs
from ecu_emulators.inverter.model import Inverter
from ecu_emulators.bms.model import Battery
from ecu_emulators.params import DEFAULT_VEHICLE, load_vehicle
from ecu_emulators.plant.model import PlantInputs, VehiclePlant
from ecu_emulators.scenario import DEFAULT_SCENARIOS, get_scenario, load_scenarios
from tcu.control import TcuController
from tcu.interface import TcuMeasurement
from tcu.params import DEFAULT_TCU_PARAMS, load_tcu_params

TCU_TEXT, VEHICLE_TEXT, SCENARIOS_TEXT, DEMO_KEYS_TEXT = (p.read_text() for p in (DEFAULT_TCU_PARAMS, DEFAULT_VEHICLE,
                                                                                   DEFAULT_SCENARIOS, DEMO_KEY_FILE))


def set_value(text: str, section: str, key: str, value: str) -> str:
    """``text`` with ``[section].key``'s value replaced by the TOML literal ``value``."""
    head = text.index(f"[{section}]")
    m = re.compile(rf"^{re.escape(key)}\s*=\s*\{{ value = (\[[^\]]*\]|[^,]+),", re.M).search(text, head)
    assert m, (section, key)
    return text[:m.start(1)] + value + text[m.end(1):]


def zeros(text: str, section: str, key: str) -> str:
    head = text.index(f"[{section}]")
    m = re.compile(rf"^{re.escape(key)}\s*=\s*\{{ value = (\[[^\]]*\])", re.M).search(text, head)
    n = len(json.loads(m.group(1)))
    return text[:m.start(1)] + "[" + ", ".join(["0.0"] * n) + "]" + text[m.end(1):]


def swap_first_two(text: str, section: str, key: str) -> str:
    head = text.index(f"[{section}]")
    m = re.compile(rf"^{re.escape(key)}\s*=\s*\{{ value = (\[[^\]]*\])", re.M).search(text, head)
    v = json.loads(m.group(1))
    v[0], v[1] = v[1], v[0]
    return text[:m.start(1)] + json.dumps(v) + text[m.end(1):]


def drop_first(text: str, section: str, key: str) -> str:
    head = text.index(f"[{section}]")
    m = re.compile(rf"^{re.escape(key)}\s*=\s*\{{ value = (\[[^\]]*\])", re.M).search(text, head)
    return text[:m.start(1)] + json.dumps(json.loads(m.group(1))[1:]) + text[m.end(1):]


BIG = "1" + "0" * 400  # the integer 10^400
#: the issue's table, TCU file: (case, the file's text, the key the message names)
TCU_CASES = [
    ("Ts = 0.02", set_value(TCU_TEXT, "mpc", "Ts", "0.02"), r"\[mpc\]\.Ts"),
    ("eps_lock = 100", set_value(TCU_TEXT, "launch", "eps_lock", "100.0"), r"\[launch\]\.eps_lock"),
    ("eps_lock below the speed resolution", set_value(TCU_TEXT, "launch", "eps_lock", "0.01"), r"\[launch\]\.eps_lock"),
    ("p = 500", set_value(TCU_TEXT, "mpc", "p", "500"), r"\[mpc\]\.p"),
    ("p = 500, m = 100", set_value(set_value(TCU_TEXT, "mpc", "p", "500"), "mpc", "m", "100"), r"\[mpc\]\.p"),
    ("tau_c = 0", set_value(TCU_TEXT, "model", "tau_c", "0.0"), r"\[model\]\.tau_c"),
    ("tau_m = 0", set_value(TCU_TEXT, "model", "tau_m", "0.0"), r"\[model\]\.tau_m"),
    ("an integer 10^400", set_value(TCU_TEXT, "model", "J_e", BIG), r"\[model\]\.J_e"),
    ("an unsorted engine map", swap_first_two(TCU_TEXT, "engine_map", "omega_fl"), r"\[engine_map\]\.omega_fl"),
    ("a map of another length", drop_first(TCU_TEXT, "engine_map", "T_fl"), r"\[engine_map\]\.T_fl"),
    ("an all-zero torque map", zeros(TCU_TEXT, "engine_map", "T_fl"), r"\[engine_map\]\.T_fl"),
    ("a limit the DBC cannot carry", set_value(TCU_TEXT, "limits", "T_m_max", "150.0"), r"\[limits\]\.T_m_max"),
    ("nan", set_value(TCU_TEXT, "observer", "alpha_1", "nan"), r"\[observer\]\.alpha_1"),
    # a warned launch's set points (t_lock x t_lock_factor) shorter than the MPC's horizon p Ts = 0.25 s
    ("a warned lock-up before the horizon", set_value(TCU_TEXT, "fade", "t_lock_factor", "0.06"),
     r"\[fade\]\.t_lock_factor"),
    ("t_lock_factor = 0", set_value(TCU_TEXT, "fade", "t_lock_factor", "0.0"), r"\[fade\]\.t_lock_factor"),
    ("t_lock_factor = 1.5", set_value(TCU_TEXT, "fade", "t_lock_factor", "1.5"), r"\[fade\]\.t_lock_factor"),
    ("a warned HEV lock-up before the horizon", set_value(TCU_TEXT, "fade", "t_lock_factor_hev", "0.06"),
     r"\[fade\]\.t_lock_factor_hev"),
    ("t_lock_factor_hev = 1.5", set_value(TCU_TEXT, "fade", "t_lock_factor_hev", "1.5"), r"\[fade\]\.t_lock_factor_hev"),
    ("shift = 0.5", set_value(TCU_TEXT, "fade", "shift", "0.5"), r"\[fade\]\.shift"),
    ("shift = 2", set_value(TCU_TEXT, "fade", "shift", "2"), r"\[fade\]\.shift"),
]
VEHICLE_CASES = [
    ("an unsorted engine map", swap_first_two(VEHICLE_TEXT, "engine", "omega_map"), r"\[engine\]\.omega_map"),
    ("a map of another length", drop_first(VEHICLE_TEXT, "engine", "T_fl"), r"\[engine\]\.T_fl"),
    ("an all-zero torque map", zeros(VEHICLE_TEXT, "engine", "T_fl"), r"\[engine\]\.T_fl"),
    ("an integer 10^400", set_value(VEHICLE_TEXT, "road", "m", BIG), r"\[road\]\.m"),
    ("tau_c = 0", set_value(VEHICLE_TEXT, "clutch_actuator", "tau_c", "0.0"), r"\[clutch_actuator\]\.tau_c"),
    ("tau_m = 0", set_value(VEHICLE_TEXT, "inverter", "tau_m", "0.0"), r"\[inverter\]\.tau_m"),
    ("a derating that ends before it starts", set_value(VEHICLE_TEXT, "inverter", "theta_derate_start", "190.0"),
     r"\[inverter\]\.theta_derate_start"),
    ("an OCV falling with SOC", swap_first_two(VEHICLE_TEXT, "bms", "ocv_table"), r"\[bms\]\.ocv_table"),
    ("an OCV table of another length", drop_first(VEHICLE_TEXT, "bms", "ocv_table"), r"\[bms\]\.ocv_table"),
    ("unsorted SOC points", swap_first_two(VEHICLE_TEXT, "bms", "soc_table"), r"\[bms\]\.soc_table"),
    ("half a cell", set_value(VEHICLE_TEXT, "bms", "n_s", "12.5"), r"\[bms\]\.n_s"),
    ("R_25 = 0", set_value(VEHICLE_TEXT, "bms", "R_25", "0.0"), r"\[bms\]\.R_25"),
    ("a nan capacity", set_value(VEHICLE_TEXT, "bms", "Q_Ah", "nan"), r"\[bms\]\.Q_Ah"),
    ("a cell window beyond the OCV table", set_value(VEHICLE_TEXT, "bms", "v_cell_max", "4.5"),
     r"\[bms\]\.v_cell_max"),
    ("an SOC window upside down", set_value(VEHICLE_TEXT, "bms", "soc_min", "90.0"), r"\[bms\]\.soc_min"),
    ("a negative current limit", set_value(VEHICLE_TEXT, "bms", "I_dis_max", "-300.0"), r"\[bms\]\.I_dis_max"),
]


def _run(main, argv, capsys) -> tuple[int, str]:
    try:
        status = main(argv)
    except SystemExit as exc:  # argparse's usage errors
        status = exc.code
    return status, capsys.readouterr().err


def tcu_main(argv):
    from tcu.cli import main
    return main(argv + ["-i", "virtual", "-c", f"hostile-{uuid.uuid4().hex}", "--max-steps", "0"])


def emulators_main(argv):
    from ecu_emulators.__main__ import main
    return main(argv + ["-i", "virtual", "-c", f"hostile-{uuid.uuid4().hex}", "--realtime", "--duration", "0.05"])


def hil_launch_main(tmp):
    from hil_bench.cli import main
    return lambda argv: main(argv + ["--scenario", "flat", "--modes", "hev", "--duration", "0.05",
                                     "--save", str(tmp / "x.rrd")])


def _refused(status, err, path, key):
    assert status == 2, err
    assert "Traceback" not in err and err.count("\n") <= 3, err
    assert str(path) in err and re.search(key, err), err
    assert "expected" in err or "outside" in err or "missing" in err, err


@pytest.mark.parametrize("case,text,key", TCU_CASES, ids=[c[0] for c in TCU_CASES])
def test_a_hostile_tcu_file_is_refused_by_tcu_and_hil_launch(tmp_path, capsys, case, text, key):
    path = tmp_path / "tcu.toml"
    path.write_text(text)
    for main, argv in ((tcu_main, ["--params", str(path)]), (hil_launch_main(tmp_path), ["--tcu-params", str(path)])):
        status, err = _run(main, argv, capsys)
        _refused(status, err, path, key)
        print(err.strip())
    assert not (tmp_path / "x.rrd").exists()  # refused before anything ran


@pytest.mark.parametrize("case,text,key", VEHICLE_CASES, ids=[c[0] for c in VEHICLE_CASES])
def test_a_hostile_vehicle_file_is_refused_by_the_emulators_and_hil_launch(tmp_path, capsys, case, text, key):
    path = tmp_path / "vehicle.toml"
    path.write_text(text)
    for main in (emulators_main, hil_launch_main(tmp_path)):
        status, err = _run(main, ["--params", str(path)], capsys)
        _refused(status, err, path, key)
        print(err.strip())


def test_a_hostile_scenario_file_is_refused_by_the_emulators_and_hil_launch(tmp_path, capsys):
    path = tmp_path / "scenarios.toml"
    path.write_text(SCENARIOS_TEXT.replace("theta_0_C = { value = 40.0", "theta_0_C = { value = " + BIG, 1))
    for main in (emulators_main, hil_launch_main(tmp_path)):
        status, err = _run(main, ["--scenarios", str(path)], capsys)
        _refused(status, err, path, r"\[flat\]\.theta_0_C")


def test_theta_0_nan_is_refused(capsys):
    status, err = _run(tcu_main, ["--theta-0", "nan"], capsys)
    assert status == 2 and "--theta-0" in err and "Traceback" not in err


def test_a_horizon_that_cannot_fit_the_period_is_refused_at_start_up(tmp_path, capsys):
    # p = 250, m = 100 passes the file's checks (eq. (12), p Ts <= t_lock; with the warned launch's t_lock_factor 1,
    # the 1.95 s of the shipped 0.75 being shorter than the 2.5 s horizon) but its QP takes ~25 ms a step
    path = tmp_path / "tcu.toml"
    path.write_text(set_value(set_value(set_value(TCU_TEXT, "mpc", "p", "250"), "mpc", "m", "100"),
                              "fade", "t_lock_factor", "1.0"))
    load_tcu_params(path)  # accepted by the loader
    status, err = _run(tcu_main, ["--params", str(path)], capsys)
    _refused(status, err, path, r"\[mpc\]\.p, \[mpc\]\.m: expected a control step that fits the 10 ms period")
    assert "step_budget" in err
    status, err = _run(tcu_main, [], capsys)  # the shipped horizons fit (p = 25, m = 1: ~0.1 ms)
    assert status == 0, err


PROGRAMS = {
    "tcu": ("from tcu.cli import main", ["-i", "virtual", "-c", "x", "--max-steps", "0"]),
    "python -m ecu_emulators": ("from ecu_emulators.__main__ import main",
                                ["-i", "virtual", "-c", "x", "--realtime", "--duration", "0.05"]),
    "hil-launch": ("from hil_bench.cli import main", ["--scenario", "flat", "--modes", "hev", "--duration", "0.05",
                                                      "--save", "x.rrd"]),
    "hil-sweep": ("from hil_bench.sweep import main", ["--samples", "1", "--duration", "0.05", "--no-plots",
                                                       "--out", "x.parquet"]),
}


def _without_message(text: str, frame_id: int) -> str:
    """The DBC text without message ``frame_id``: its BO_ and SG_ lines and every line naming it."""
    out, skip = [], False
    for line in text.splitlines(keepends=True):
        if line.startswith(f"BO_ {frame_id} "):
            skip = True
            continue
        if skip and line.startswith(" SG_"):
            continue
        skip = False
        if f" {frame_id} " not in line:
            out.append(line)
    return "".join(out)


DBC_TEXT = DBC_PATH.read_text()
BAD_DBC = {
    "missing": None,
    "corrupt": "\x00\x9f garbage {{{\n" + DBC_TEXT[:200],
    "truncated": DBC_TEXT[:len(DBC_TEXT) // 2],
    "without its attributes": DBC_TEXT[:DBC_TEXT.index("CM_ ")],  # parses: no cycle times, no E2E, no VAL_
    "without CLU_Status": _without_message(DBC_TEXT, 513),
    "a duplicated E2EDataID": DBC_TEXT.replace('BA_ "E2EDataID" BO_ 769 49;', 'BA_ "E2EDataID" BO_ 769 48;'),
}


#: every kind of broken DBC in tcu (which reads it as its modules are imported), two in the others
DBC_CASES = [("tcu", d) for d in BAD_DBC] + [(p, d) for p in ("python -m ecu_emulators", "hil-launch", "hil-sweep")
                                             for d in ("missing", "without its attributes")]


@pytest.mark.parametrize("prog,dbc", DBC_CASES)
@pytest.mark.slow
def test_a_missing_or_corrupt_dbc_is_refused_by_every_program(tmp_path, prog, dbc):
    """The installed DBC replaced (each program reads it at import or at start): status 2, the file named."""
    path = tmp_path / "launch_hil.dbc"
    if BAD_DBC[dbc] is not None:
        path.write_text(BAD_DBC[dbc], encoding="latin-1")
    imp, argv = PROGRAMS[prog]
    code = f"import dbc, sys; dbc.DBC_PATH = {str(path)!r}\n{imp}\nsys.exit(main({argv!r}))"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and str(path) in r.stderr, r.stderr
    assert r.stderr.count("\n") == 1 and "error:" in r.stderr, r.stderr
    print(r.stderr.strip())


# ------------------------------------------------------------------------------- fuzzing what the loaders accept
def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    return "{ " + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + " }"


def toml_text(doc: dict) -> str:
    return "\n".join(f"[{name}]\n" + "".join(f"{k} = {toml_value(v)}\n" for k, v in table.items())
                     for name, table in doc.items()) if all(isinstance(t, dict) for t in doc.values()) else ""


HOSTILE = st.one_of(
    st.sampled_from([0, -1, 1, 0.0, -0.0, 1e-300, -1e-300, 1e300, -1e300, 10**400, -(10**400), math.inf, -math.inf,
                     math.nan, "12", "", True, [], [0.0], {}]),
    st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**6, 10**6))


def _bounds() -> dict[str, tuple[float | None, float | None]]:
    """Every parameter's declared range, by key name (``param(unit, min, max)`` of the loaders)."""
    from ecu_emulators.registry import NODES
    from ecu_emulators.scenario import Scenario
    from tcu.params import _SECTIONS
    classes = list(_SECTIONS.values()) + [c for n in NODES for c in n.sections.values()] + [Scenario]
    return {f.name: (f.metadata.get("min"), f.metadata.get("max")) for c in classes
            for f in dataclasses.fields(c) if f.metadata.get("unit") is not None}


BOUNDS = _bounds()


@st.composite
def mutated(draw, text: str) -> str:
    """A TOML document like ``text`` with 1-3 hostile changes: a value (hostile, or at an end of its
    declared range: accepted, but where the models are stiffest), a unit, an array reordered, cut or
    zeroed, a key or section removed, an unknown key added."""
    doc = tomllib.loads(text)
    for _ in range(draw(st.integers(1, 3))):
        section = draw(st.sampled_from(sorted(doc)))
        table = doc[section]
        if not table:
            continue
        key = draw(st.sampled_from(sorted(table)))
        entry = table[key]
        kind = draw(st.sampled_from(["value", "value", "edge", "edge", "edge", "unit", "array", "drop-key",
                                     "drop-section", "unknown-key", "scale"]))
        lo, hi = BOUNDS.get(key, (None, None))
        if kind == "edge" and isinstance(entry, dict) and isinstance(entry.get("value"), (int, float)) \
                and (lo is not None or hi is not None):
            entry["value"] = draw(st.sampled_from([b for b in (lo, hi) if b is not None]))
        elif kind == "drop-section":
            del doc[section]
        elif kind == "drop-key":
            del table[key]
        elif kind == "unknown-key":
            table[key + "_x"] = entry
        elif not isinstance(entry, dict) or "value" not in entry:
            table[key] = draw(HOSTILE)
        elif kind == "unit":
            entry["unit"] = draw(st.sampled_from(["", "m", "rad/s", "N*m", "s", 1]))
        elif kind == "scale" and isinstance(entry["value"], (int, float)) and not isinstance(entry["value"], bool):
            entry["value"] = entry["value"] * draw(st.sampled_from([0, -1, 0.5, 2, 10, 1000, 1e-6]))
        elif kind == "array" and isinstance(entry["value"], list):
            v = list(entry["value"])
            op = draw(st.sampled_from(["reverse", "cut", "zero", "append", "one", "hostile"]))
            if op == "reverse":
                v.reverse()
            elif op == "cut":
                v = v[:draw(st.integers(0, len(v)))]
            elif op == "zero":
                v = [0.0] * len(v)
            elif op == "append":
                v.append(v[-1])
            elif op == "one":
                v = v[:1]
            else:
                v[draw(st.integers(0, len(v) - 1))] = draw(HOSTILE)
            entry["value"] = v
        else:
            entry["value"] = draw(HOSTILE)
    return toml_text(doc)


def _measurement(k: int, launch: bool) -> TcuMeasurement:
    return TcuMeasurement(t=k * 0.01, omega_e=85.0 + k, omega_c=0.6 * k, omega_w=0.6 * k / 14.82, T_w=902.0,
                          slope_deg=10.0, launch_request=launch, T_e_actual=40.0, x_to_actual_mm=9.5 - 0.05 * k,
                          T_m_actual=0.0, v_kmh=3.6 * 0.31 * 0.6 * k / 14.82)


FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                        HealthCheck.too_slow])


def assert_finite(obj, where: str) -> None:
    """Every number of the dataclass ``obj`` (a command, the plant's state, an actuator's output) is finite."""
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if isinstance(v, float):
            assert math.isfinite(v), f"{where}: {f.name} = {v}"


def assert_within_7_to_9(cmd, lim, where: str) -> None:
    """A TCU command: finite, and its torque references inside constraints (7)-(9) of [P19] with the
    limits of its own parameter file (what the summary counts as violations, tolerance as there)."""
    assert_finite(cmd, where)
    for name, low, high in (("T_e_ref", lim.T_e_min, lim.T_e_max), ("T_fc_ref", lim.T_fc_min, lim.T_fc_max),
                            ("T_m_ref", lim.T_m_min, lim.T_m_max)):
        v = getattr(cmd, name)
        assert low - 1e-9 <= v <= high + 1e-9, f"{where}: {name} = {v} outside [{low}, {high}]"


def loaded_or_refused(load, path: Path, text: str):
    """``load(path)`` of ``text`` written there; None when refused, and then the message names the file."""
    path.write_text(text)
    try:
        return load(path)
    except ConfigError as exc:
        assert str(path) in str(exc)
        return None


@FUZZ
@given(text=mutated(TCU_TEXT), law=st.sampled_from(["mpc", "pi"]), mode=st.sampled_from(["hev", "ice"]))
def test_a_fuzzed_tcu_file_is_refused_naming_it_or_runs(tmp_path, text, law, mode):
    if (prm := loaded_or_refused(load_tcu_params, tmp_path / "tcu.toml", text)) is None:
        return
    c = TcuController(prm, mode, 210.0, law=law)
    for k in range(40):  # a launch start: Standby, then Slipping (or whatever the checks make of it)
        assert_within_7_to_9(c.step(_measurement(k, k > 2)), prm.limits, f"step {k}")
    assert_within_7_to_9(c.safe_command(), prm.limits, "safe command")


@FUZZ
@given(text=mutated(VEHICLE_TEXT))
def test_a_fuzzed_vehicle_file_is_refused_naming_it_or_runs(tmp_path, text):
    if (v := loaded_or_refused(load_vehicle, tmp_path / "vehicle.toml", text)) is None:
        return
    plant = VehiclePlant(v.plant, get_scenario("paper-2"))
    ecm, clu = EngineEcu(v.engine), ClutchActuator(v.clutch_actuator)
    inv = Inverter(v.inverter, v.plant.driveline.r_2, v.plant.driveline.r_d)
    bat = Battery(v.bms, 70.0, 25.0)
    for k in range(60):  # the actuators close the clutch and push from the pack, the plant integrates
        e = ecm.step(0.01, EngineInputs(pedal_pct=30.0, omega_e=plant.outputs.omega_e))
        x = clu.step(0.01, 3.0)
        tm = inv.step(0.01, 100.0, True, inv.motor_speed(plant.outputs.omega_w), bat.out.V, bat.out.I_dis_lim)
        bat.step(0.01, inv.I_dc)
        assert_finite(e, f"ECM step {k}")
        assert math.isfinite(x) and math.isfinite(tm) and math.isfinite(inv.I_dc), (k, x, tm, inv.I_dc)
        plant.step(0.01, PlantInputs(T_e=e.T_e, x_to_mm=x, T_m=tm))
        assert_finite(plant.outputs, f"plant step {k}")


@FUZZ
@given(text=mutated(SCENARIOS_TEXT))
def test_a_fuzzed_scenario_file_is_refused_naming_it_or_runs(tmp_path, text):
    if (scenarios := loaded_or_refused(load_scenarios, tmp_path / "scenarios.toml", text)) is None:
        return
    v = load_vehicle()
    for sc in scenarios.values():
        plant = VehiclePlant(v.plant, sc)
        for k in range(round(min(sc.duration_s, 0.3) / 0.01)):
            plant.step(0.01, PlantInputs(T_e=50.0, x_to_mm=4.0, T_m=0.0))
            assert_finite(plant.outputs, f"[{sc.name}] plant step {k}")


# ------------------------------------------------------------------------------- files that are not text files
#: every file option of every program: (program, option; None for hil-sweep's SPEC argument, the file it holds)
FILE_OPTIONS = [("tcu", "--params", TCU_TEXT), ("tcu", "--state", None),
                ("python -m ecu_emulators", "--params", VEHICLE_TEXT), ("python -m ecu_emulators", "--scenarios", SCENARIOS_TEXT),
                ("hil-launch", "--params", VEHICLE_TEXT), ("hil-launch", "--tcu-params", TCU_TEXT),
                ("hil-launch", "--scenarios", SCENARIOS_TEXT), ("hil-sweep", None, "[runs]\nsamples = 1\n"),
                ("hil-sweep", "--params", VEHICLE_TEXT)] + \
               [(p, "--secoc-keys", None) for p in PROGRAMS]


def _program(prog: str, argv: list[str], tmp_path: Path, timeout: float = 60.0) -> subprocess.CompletedProcess:
    """``prog`` with ``argv`` before its usual arguments (:data:`PROGRAMS`), in a fresh interpreter: a program
    that blocked on a FIFO fails the test by the timeout instead of hanging it."""
    imp, base = PROGRAMS[prog]
    code = f"import sys\n{imp}\nsys.exit(main({argv + base!r}))"
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout, cwd=tmp_path)


def _one_line_refusal(r: subprocess.CompletedProcess, path, what: str) -> None:
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and r.stderr.count("\n") == 1 and "error:" in r.stderr, r.stderr
    assert f"{path}: {what}" in r.stderr, r.stderr


@pytest.mark.parametrize("prog,option,text", FILE_OPTIONS, ids=[f"{p} {o or 'SPEC'}" for p, o, _ in FILE_OPTIONS])
@pytest.mark.slow
def test_a_file_that_is_not_utf8_is_refused_in_one_line_naming_it(tmp_path, prog, option, text):
    """A byte that is not UTF-8 (a Latin-1 'é' in a comment) in a file that is otherwise the shipped one: a
    UnicodeDecodeError traceback, status 1, before; now one line with the file and the byte, status 2."""
    path = tmp_path / "latin1.toml"
    body = (text or (DEMO_KEYS_TEXT if option == "--secoc-keys" else '{"version": 1}')).encode()
    path.write_bytes(b"# r\xe9glages\n" + body)
    r = _program(prog, [str(path)] if option is None else [option, str(path)], tmp_path)
    _one_line_refusal(r, path, "byte 3 (0xe9) is not UTF-8, expected a UTF-8 text file")


@pytest.mark.parametrize("prog", PROGRAMS)
def test_dev_zero_as_the_key_file_is_refused_at_once(tmp_path, prog):
    """``--secoc-keys /dev/zero`` read until memory ran out (MemoryError); a device is refused from its stat."""
    r = _program(prog, ["--secoc-keys", "/dev/zero"], tmp_path)
    _one_line_refusal(r, "/dev/zero", "a character device, expected a regular file")


@pytest.mark.parametrize("prog,option", [(p, o) for p, o, _ in FILE_OPTIONS if o is not None] + [("hil-sweep", None)])
@pytest.mark.slow
def test_a_fifo_is_refused_at_once_not_waited_on(tmp_path, prog, option):
    """A FIFO with no writer blocked the program in open() for ever, silently."""
    fifo = tmp_path / "pipe.toml"
    os.mkfifo(fifo)
    r = _program(prog, [str(fifo)] if option is None else [option, str(fifo)], tmp_path)
    _one_line_refusal(r, fifo, "a FIFO, expected a regular file")


@pytest.mark.slow
def test_a_fifo_or_a_device_as_the_dbc_is_refused(tmp_path):
    fifo = tmp_path / "launch_hil.dbc"
    os.mkfifo(fifo)
    for path, what in ((fifo, "a FIFO"), ("/dev/zero", "a character device")):
        code = f"import dbc, sys; dbc.DBC_PATH = {str(path)!r}\nfrom tcu.cli import main\nsys.exit(main({PROGRAMS['tcu'][1]!r}))"
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=tmp_path)
        _one_line_refusal(r, path, f"{what}, expected a regular file")


def test_a_file_beyond_the_size_limit_is_refused_unread(tmp_path, capsys):
    """A 2 MiB parameter file (a comment, then the shipped file): refused by its size, not parsed."""
    path = tmp_path / "tcu.toml"
    path.write_text("#" * (2 << 20) + "\n" + TCU_TEXT)
    status, err = _run(hil_launch_main(tmp_path), ["--tcu-params", str(path)], capsys)
    assert status == 2 and f"{path}: larger than {MAX_FILE_BYTES} bytes" in err, err


def test_read_text_refuses_what_is_not_a_regular_file_and_reads_what_is(tmp_path):
    (tmp_path / "ok.toml").write_text("a = 'ü'\n")
    assert read_text(tmp_path / "ok.toml") == "a = 'ü'\n"
    assert read_text(tmp_path / "ok.toml", limit=9) == "a = 'ü'\n"  # 9 bytes: at the limit
    with pytest.raises(ConfigError, match="larger than 8 bytes"):
        read_text(tmp_path / "ok.toml", limit=8)
    with pytest.raises(ConfigError, match="a directory, expected a regular file"):
        read_text(tmp_path)
    with pytest.raises(MissingFile, match="file not found"):
        read_text(tmp_path / "nope.toml")
