"""The one registry of the emulated nodes: name, DBC node, parameter sections, model and adapter.

Everything that needs the list of emulators derives it from :data:`NODES`: the command line's
``--nodes``, :func:`ecu_emulators.runner.build_nodes`, the vehicle file's sections
(:func:`ecu_emulators.params.load_vehicle`), the targets of ``die`` faults
(:mod:`ecu_emulators.faults`) and the real-time task offsets. What each node sends and receives is
the DBC's (``BO_`` senders, ``SG_`` receivers), never listed here.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable, Mapping

import can

from dbc.codec import Codec
from dbc.config import ConfigError, load_section

from .bms.adapter import BmsNode
from .bms.model import Battery, BmsParams, bms_params
from .clutch_actuator.adapter import ClutchActuatorNode
from .clutch_actuator.model import ClutchActuator, ClutchActuatorParams
from .ecm.adapter import EcmNode
from .ecm.model import EngineEcu, EngineParams, engine_params
from .inverter.adapter import InverterNode
from .inverter.model import Inverter, InverterParams, inverter_params
from .emulator import EmulatorNode
from .plant.adapter import PlantNode
from .plant.model import VehiclePlant
from .plant.params import PLANT_SECTIONS, PlantParams, plant_params

if TYPE_CHECKING:
    from dbc.secoc import KeyRing

    from .params import VehicleParams
    from .scenario import Scenario

__all__ = ["NodeSpec", "NODES", "NODE_NAMES", "by_dbc_node", "spec", "task_offset"]


@dataclass(frozen=True)
class NodeSpec:
    """One emulated node.

    :param name: its command-line name (``--nodes``, ``die:NAME`` faults).
    :param dbc_node: its node name in the DBC (``BU_``), the sender of its messages.
    :param params_field: the field of :class:`~ecu_emulators.params.VehicleParams` that holds its parameters
        (the registry makes that class: one field per node).
    :param params_type: the type of those parameters.
    :param sections: the vehicle-file sections it reads, each checked against its dataclass.
    :param load: ``load(doc, path)`` builds its parameters from the read vehicle file (default: its one
        section checked against its dataclass).
    :param build: ``build(bus, codec, vehicle, scenario, keys)`` makes the bus node around a fresh model
        (``keys``: the SecOC key ring, ``None`` for a bus without SecOC).
    :param task_offset_s: real time: where in the 10 ms period its task runs (actuators first, 1 ms
        apart, their tasks take 0.2-0.6 ms; the BMS after the inverter, on this period's DC current; the plant
        last, so it integrates with this period's actuator status, in the lockstep tick's order).
    """

    name: str
    dbc_node: str
    params_field: str
    params_type: type
    sections: Mapping[str, type]
    build: Callable[[can.BusABC, Codec, "VehicleParams", "Scenario", "KeyRing | None"], EmulatorNode | PlantNode]
    task_offset_s: float
    description: str
    load: Callable[[dict, str], object] | None = None
    #: its bus adapter's class (what ``build`` makes)
    adapter: type | None = None

    def load_params(self, doc: dict, path: str) -> object:
        """This node's parameters from the read vehicle file ``doc``.

        :raises ConfigError: naming the file, the section and the key.
        """
        if self.load is not None:
            return self.load(doc, path)
        (section, cls), = self.sections.items()
        if section not in doc:
            raise ConfigError(f"{path}: missing section [{section}]")
        return load_section(cls, doc[section], f"{path}: [{section}]")


NODES: tuple[NodeSpec, ...] = (
    NodeSpec("plant", PlantNode.NODE, "plant", PlantParams, PLANT_SECTIONS,
             lambda bus, codec, v, sc, keys: PlantNode(bus, codec, VehiclePlant(v.plant, sc), keys), 0.003,
             "vehicle plant: driveline eqs 1-3, clutch torque eq 4, clutch thermal truth eq 5, road load, driver; "
             "time master in lockstep", load=plant_params, adapter=PlantNode),
    NodeSpec("ecm", EcmNode.NODE, "engine", EngineParams, {"engine": EngineParams},
             lambda bus, codec, v, sc, keys: EcmNode(bus, codec, EngineEcu(v.engine), keys), 0.0,
             "engine ECU: torque map, turbo build-up, idle governor", load=engine_params, adapter=EcmNode),
    NodeSpec("clutch", ClutchActuatorNode.NODE, "clutch_actuator", ClutchActuatorParams,
             {"clutch_actuator": ClutchActuatorParams},
             lambda bus, codec, v, sc, keys: ClutchActuatorNode(bus, codec, ClutchActuator(v.clutch_actuator), keys),
             0.001,
             "clutch actuator: throwout-bearing position, 0.1 s lag", adapter=ClutchActuatorNode),
    NodeSpec("inverter", InverterNode.NODE, "inverter", InverterParams, {"inverter": InverterParams},
             lambda bus, codec, v, sc, keys: InverterNode(
                 bus, codec, Inverter(v.inverter, v.plant.driveline.r_2, v.plant.driveline.r_d, sc.theta_w_0_C),
                 keys), 0.002,
             "EM inverter: torque, 0.05 s lag, 0..T_m,max; losses, winding/housing heat, derating 150-180 degC, "
             "DC current within the BMS's limit", load=inverter_params, adapter=InverterNode),
    NodeSpec("bms", BmsNode.NODE, "bms", BmsParams, {"bms": BmsParams},
             lambda bus, codec, v, sc, keys: BmsNode(bus, codec, Battery(v.bms, sc.soc_0_pct, sc.theta_bat_0_C),
                                                     keys), 0.0025,
             "BMS of the 48 V pack: SOC, OCV - I R_i, lumped heat, current limits; status every 100 ms",
             load=bms_params, adapter=BmsNode),
)
#: command-line node names, in lockstep polling order
NODE_NAMES: tuple[str, ...] = tuple(n.name for n in NODES)
#: local nodes that are not emulators (a fault's babbler) run after these in the real-time period
DEFAULT_OFFSET_S = 0.004


def by_dbc_node() -> dict[str, NodeSpec]:
    """The registry keyed by DBC node name (``"ECM"`` -> the ECM's spec)."""
    return {n.dbc_node: n for n in NODES}


def spec(name: str) -> NodeSpec:
    """The spec of command-line node ``name``.

    :raises KeyError: naming the known nodes.
    """
    for n in NODES:
        if n.name == name:
            return n
    raise KeyError(f"unknown node {name!r} (expected one of {', '.join(NODE_NAMES)})")


def task_offset(name: str) -> float:
    """Real-time task offset of a local node in the period, s (:data:`DEFAULT_OFFSET_S` for non-emulators)."""
    return next((n.task_offset_s for n in NODES if n.name == name), DEFAULT_OFFSET_S)
