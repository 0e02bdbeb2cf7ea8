"""Parameter uncertainty in the vehicle file: ``sigma`` beside ``value``, checked like every value."""
from __future__ import annotations

import pytest

from dbc.config import ConfigError
from ecu_emulators.params import DEFAULT_VEHICLE, load_sigmas, load_vehicle


def test_shipped_file_gives_a_sigma_for_every_thermal_alpha():
    sig = load_sigmas()["thermal"]
    th = load_vehicle().plant.thermal
    assert set(sig) == {f"alpha_{i}" for i in range(1, 10)}
    rel = {k: v / getattr(th, k) for k, v in sig.items()}
    # [P19] Fig. 2: alpha_4 has the highest uncertainty of the nine
    assert max(rel, key=rel.get) == "alpha_4"


@pytest.mark.parametrize("sigma, needle", [
    ("-0.001", "alpha_4.sigma: expected a finite standard deviation >= 0 in 1/s, got -0.001"),
    ('"big"', "alpha_4.sigma: expected a finite standard deviation >= 0"),
    ("nan", "alpha_4.sigma: expected a finite standard deviation >= 0"),
])
def test_a_bad_sigma_is_refused_with_file_and_key(tmp_path, sigma, needle):
    text = DEFAULT_VEHICLE.read_text().replace("sigma = 0.035,", f"sigma = {sigma},")
    assert text != DEFAULT_VEHICLE.read_text()
    f = tmp_path / "v.toml"
    f.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_vehicle(f)
    assert needle in str(e.value) and str(f) in str(e.value)


def test_an_unknown_key_beside_value_is_refused(tmp_path):
    f = tmp_path / "v.toml"
    f.write_text(DEFAULT_VEHICLE.read_text().replace("sigma = 0.035,", "stdev = 0.035,"))
    with pytest.raises(ConfigError, match=r"alpha_4: unknown key 'stdev' \(expected value, unit, source and optionally"):
        load_vehicle(f)
