"""The TCU's parameter file and loader; and the TCU's independence from the emulators and the bus."""
from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

import tcu
from dbc.config import ConfigError
from tcu.params import DEFAULT_TCU_PARAMS, load_tcu_params

TEXT = DEFAULT_TCU_PARAMS.read_text()


def _variant(tmp_path: Path, old: str, new: str) -> Path:
    assert old in TEXT, old
    p = tmp_path / "tcu.toml"
    p.write_text(TEXT.replace(old, new, 1))
    return p


def test_default_file_loads_with_the_papers_values():
    prm = load_tcu_params()
    assert (prm.mpc.p, prm.mpc.m, prm.mpc.Ts) == (25, 1, 0.01)
    assert isinstance(prm.mpc.p, int) and isinstance(prm.mpc.max_iter, int)
    assert (prm.limits.T_e_min, prm.limits.T_e_max, prm.limits.T_fc_max, prm.limits.T_m_max) == (-82, 334, 400, 140)
    assert (prm.mpc.W_du_e, prm.mpc.W_du_fc, prm.mpc.W_du_m) == (0.15, 0.10, 0.20)
    assert prm.launch.theta_on == 200.0 and 0.0 < prm.launch.eps_lock <= 5.0
    assert (prm.model.tau_c, prm.model.tau_m) == (0.10, 0.05)
    assert prm.model.J_ef == pytest.approx(0.20)
    # J_v of parameters.md §1.1 with §2's inertias and the file's EM-side ratio (r_2 is [C]: §2 had 1.7)
    J_v0 = 157.36 + 0.05 + 0.020 * 3.9**2 + (0.005 + 0.010) * (3.8 * 3.9) ** 2 + 0.002 * (prm.model.r_2 * 3.9) ** 2
    assert prm.model.J_v(0) == pytest.approx(J_v0, abs=0.01) and J_v0 == pytest.approx(161.1, abs=0.05)
    assert prm.model.J_v(1) == pytest.approx(J_v0 + 0.030 * (prm.model.r_2 * 3.9) ** 2, abs=0.01)


def test_every_entry_has_a_tagged_source():
    sources = re.findall(r'source = "([^"]*)"', TEXT)
    entries = re.findall(r"^\w+\s*=\s*\{ value", TEXT, flags=re.M)
    assert len(sources) == len(entries) > 60
    assert all(re.match(r"\[(P19|A|C|V:B|A/R|C/A)\]", s) for s in sources)


@pytest.mark.parametrize("old,new,match", [
    ('J_e  = { value = 0.08,   unit = "kg*m^2"', 'J_e  = { value = 0.08,   unit = "kg"', r"\[model\]\.J_e: unit"),
    ('p  = { value = 25,', 'p  = { value = 25.5,', r"\[mpc\]\.p: expected an integer"),
    ('p  = { value = 25,', 'p  = { value = 10,', r"\[mpc\]\.p: .*eq\. \(12\)"),
    ('T_e_max  = { value = 334.0', 'T_e_max  = { value = -90.0', r"\[limits\]\.T_e_min: expected T_e_min < T_e_max"),
    ('dist_gain = { value = 0.3', 'dist_gain = { value = 1.3', r"\[mpc\]\.dist_gain: .*outside"),
    ('T0_c0 = { value = 16.3,', 'T0_c0 = { value = "16.3",', r"\[engine_map\]\.T0_c0: expected a number"),
    ('omega_fl = { value = [80.0, 105.0,', 'omega_fl = { value = [105.0, 80.0,', r"omega_fl: expected strictly increasing"),
    ('T_fl = { value = [150.0, ', 'T_fl = { value = [', r"T_fl: expected as many entries"),
    ('[launch]', '[lunch]', r"unknown section \[lunch\]"),
    ('theta_on = { value = 200.0', 'theta_onn = { value = 200.0', r"\[launch\]: unknown key 'theta_onn'"),
    ('solver = "osqp"', 'solver = "cplex"', r"\[mpc\]\.solver: expected one of osqp, daqp, got 'cplex'"),
    ('solver = "osqp"', 'solver = 1', r"\[mpc\]\.solver: expected a string"),
])
def test_config_errors_name_file_key_and_expectation(tmp_path, old, new, match):
    path = _variant(tmp_path, old, new)
    with pytest.raises(ConfigError, match=match) as exc:
        load_tcu_params(path)
    assert str(path) in str(exc.value)


def test_missing_file_and_missing_section(tmp_path):
    with pytest.raises(ConfigError, match="file not found"):
        load_tcu_params(tmp_path / "nope.toml")
    p = tmp_path / "tcu.toml"
    p.write_text(TEXT[:TEXT.index("[launch]")])
    with pytest.raises(ConfigError, match=r"missing section \[launch\]"):
        load_tcu_params(p)


def _imports(path: Path) -> set[str]:
    mods = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            mods |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            mods.add(node.module.split(".")[0])
    return mods


def test_the_controller_is_pure_and_never_imports_the_emulators():
    root = Path(tcu.__file__).parent
    files = sorted((root / "control").glob("*.py")) + [root / "params.py"]
    assert len(files) >= 7
    for f in files:
        bad = _imports(f) & {"can", "cantools", "ecu_emulators"}
        assert not bad, f"{f.name} imports {bad}"
        assert "ecu_emulators" not in f.read_text(), f"{f.name} refers to the emulators (or their data)"
    for f in root.rglob("*.py"):  # the whole TCU package stands alone
        assert "ecu_emulators" not in _imports(f), f
    assert "ecu_emulators" not in TEXT
