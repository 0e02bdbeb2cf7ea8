"""The vehicle file: every emulator's parameters in one TOML file with units and sources.

Sections: ``[driveline]``, ``[road]``, ``[clutch]``, ``[thermal]`` (the plant,
:mod:`ecu_emulators.plant.params`), ``[engine]``, ``[clutch_actuator]``, ``[inverter]``.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from dbc.config import ConfigError, load_section, read_toml

from .clutch_actuator.model import ClutchActuatorParams
from .ecm.model import EngineParams
from .inverter.model import InverterParams
from .plant.params import DEFAULT_VEHICLE, PLANT_SECTIONS, PlantParams, load_plant_params

ECU_SECTIONS = {"engine": EngineParams, "clutch_actuator": ClutchActuatorParams, "inverter": InverterParams}


@dataclass(frozen=True)
class VehicleParams:
    plant: PlantParams
    engine: EngineParams
    clutch_actuator: ClutchActuatorParams
    inverter: InverterParams


def load_vehicle(path: str | Path = DEFAULT_VEHICLE) -> VehicleParams:
    """Read and check the whole vehicle file.

    :raises ConfigError: naming the file, the section and key, and what was expected.
    """
    doc = read_toml(path)
    unknown = sorted(set(doc) - set(PLANT_SECTIONS) - set(ECU_SECTIONS))
    if unknown:
        raise ConfigError(f"{path}: unknown section [{unknown[0]}] (expected "
                          f"{', '.join(f'[{s}]' for s in (*PLANT_SECTIONS, *ECU_SECTIONS))})")
    ecus = {}
    for section, cls in ECU_SECTIONS.items():
        if section not in doc:
            raise ConfigError(f"{path}: missing section [{section}]")
        ecus[section] = load_section(cls, doc[section], f"{path}: [{section}]")
    return VehicleParams(plant=load_plant_params(path), **ecus)
