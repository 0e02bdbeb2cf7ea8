"""The vehicle file: every emulator's parameters in one TOML file with units and sources.

Its sections are those the nodes of :data:`ecu_emulators.registry.NODES` declare: ``[driveline]``,
``[road]``, ``[clutch]``, ``[thermal]`` (the plant, :mod:`ecu_emulators.plant.params`),
``[engine]``, ``[clutch_actuator]``, ``[inverter]``.
"""
from __future__ import annotations

from dataclasses import dataclass, make_dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dbc.config import ConfigError, load_sigmas as _section_sigmas, read_toml

from .plant.params import DEFAULT_VEHICLE
from .registry import NODES

__all__ = ["DEFAULT_VEHICLE", "VehicleParams", "load_vehicle", "vehicle_from_doc", "load_sigmas", "sigmas_from_doc"]


if TYPE_CHECKING:
    from .bms.model import BmsParams
    from .clutch_actuator.model import ClutchActuatorParams
    from .ecm.model import EngineParams
    from .inverter.model import InverterParams
    from .plant.params import PlantParams

    @dataclass(frozen=True)
    class VehicleParams:
        """What a type checker knows of the class made below from the registry, which it cannot follow
        (``tests/test_layering.py`` checks that these fields are the registry's, in its order)."""

        plant: PlantParams
        engine: EngineParams
        clutch_actuator: ClutchActuatorParams
        inverter: InverterParams
        bms: BmsParams
else:
    #: Every emulator's parameters, one field per node of the registry (``NodeSpec.params_field``, its type
    #: ``NodeSpec.params_type``): ``plant``, ``engine``, ``clutch_actuator``, ``inverter``, ...
    VehicleParams = make_dataclass(
        "VehicleParams", [(n.params_field, n.params_type) for n in NODES], frozen=True)
    VehicleParams.__module__ = __name__  # pickled by name (campaign workers)
    VehicleParams.__doc__ = ("Every emulator's parameters, one field per node of the registry "
                             "(``NodeSpec.params_field``).")


def load_vehicle(path: str | Path = DEFAULT_VEHICLE) -> VehicleParams:
    """Read and check the whole vehicle file.

    :raises ConfigError: naming the file, the section and key, and what was expected.
    """
    return vehicle_from_doc(read_toml(path), path)


def vehicle_from_doc(doc: dict, path: str | Path) -> VehicleParams:
    """The vehicle parameters of an already read vehicle file ``doc`` (see :func:`load_vehicle`;
    campaigns set a run's values in the read file and check them with the same loaders).

    :param path: the file's name (or what the values come from), the prefix of every error.
    """
    known = [s for n in NODES for s in n.sections]
    unknown = sorted(set(doc) - set(known))
    if unknown:
        raise ConfigError(f"{path}: unknown section [{unknown[0]}] (expected {', '.join(f'[{s}]' for s in known)})")
    # each node's loader gives its NodeSpec.params_type, which the registry's types cannot say
    params: dict[str, Any] = {node.params_field: node.load_params(doc, str(path)) for node in NODES}
    return VehicleParams(**params)


def load_sigmas(path: str | Path = DEFAULT_VEHICLE) -> dict[str, dict[str, float]]:
    """The standard deviations the vehicle file gives (``sigma`` beside ``value``), by section and key,
    e.g. ``{"thermal": {"alpha_1": 0.0066, ...}}``: the uncertainty of the plant's truth that
    campaigns sample. Sections without any are left out.

    :raises ConfigError: naming the file, the key and what was expected.
    """
    return sigmas_from_doc(read_toml(path), path)


def sigmas_from_doc(doc: dict, path: str | Path) -> dict[str, dict[str, float]]:
    """The sigmas of an already read vehicle file ``doc`` (see :func:`load_sigmas`).

    :param path: the file's name (or what the values come from), the prefix of every error.
    """
    vehicle_from_doc(doc, path)  # the file as a whole is valid first
    out = {}
    for node in NODES:
        for section, cls in node.sections.items():
            sig = _section_sigmas(cls, doc[section], f"{path}: [{section}]")
            if sig:
                out[section] = sig
    return out
