"""The plant's parameter file and loader."""
import dataclasses

import pytest

from dbc.config import ConfigError
from ecu_emulators.plant import PlantParams, load_plant_params
from ecu_emulators.plant.params import DEFAULT_VEHICLE, PLANT_SECTIONS


def test_default_file_loads_with_parameters_md_values():
    p = load_plant_params()
    assert isinstance(p, PlantParams)
    assert p.driveline.J_ef == 0.20 and p.road.m == 1600.0 and p.clutch.F_max == 6100.0
    assert p.J_w == pytest.approx(157.36, abs=0.01)
    # J_v of parameters.md §1.1 with §2's inertias, s = 1, and the file's EM-side ratio (r_2 is [C]: §2 had 1.7)
    r2rd = p.driveline.r_2 * 3.9
    J_v = 157.36 + 0.05 + 0.020 * 3.9**2 + (0.005 + 0.010) * (3.8 * 3.9) ** 2 + (0.002 + 0.030) * r2rd**2
    assert p.J_v == pytest.approx(J_v, abs=0.01)
    assert p.clutch.R_m == pytest.approx(0.100) and p.clutch.A_f == pytest.approx(0.0251, abs=1e-4)


def test_every_entry_has_a_tagged_source():
    import tomllib

    doc = tomllib.loads(DEFAULT_VEHICLE.read_text())
    for section, cls in PLANT_SECTIONS.items():
        assert set(doc[section]) == {f.name for f in dataclasses.fields(cls)}
        for key, entry in doc[section].items():
            assert entry["source"].lstrip().startswith("["), f"[{section}].{key} has no source tag"


def test_extra_sections_are_ignored(tmp_path):
    text = DEFAULT_VEHICLE.read_text() + '\n[some_other_node]\ntau = { value = 0.1, unit = "s", source = "[A]" }\n'
    f = tmp_path / "vehicle.toml"
    f.write_text(text)
    assert load_plant_params(f) == load_plant_params()


def test_missing_section_and_bad_unit_are_config_errors(tmp_path):
    text = DEFAULT_VEHICLE.read_text()
    f = tmp_path / "v.toml"
    f.write_text(text.replace("[thermal]", "[thermo]"))
    with pytest.raises(ConfigError, match=r"\[thermal\]"):
        load_plant_params(f)
    f.write_text(text.replace('unit = "kg*m^2", source = "[V:B]', 'unit = "kg*m2", source = "[V:B]', 1))
    with pytest.raises(ConfigError, match="J_ef"):
        load_plant_params(f)
    f.write_text(text.replace("m = { value = 1600.0", "m = { value = -1600.0"))
    with pytest.raises(ConfigError, match="physical range"):
        load_plant_params(f)
    f.write_text(text.replace("R_i = { value = 0.080", "R_i = { value = 0.130"))
    with pytest.raises(ConfigError, match="R_i"):
        load_plant_params(f)
