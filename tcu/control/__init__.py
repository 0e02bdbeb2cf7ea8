"""The TCU's controller, pure (no bus): thermal observer (eq. (5) of [P19]), the Slipping-phase laws
(the MPC of eq. (6) with constraints (7)-(11), or a conventional PI), set points, static inversions
and the launch state machine, composed by :class:`TcuController` into
``step(TcuMeasurement) -> TcuCommand``; :func:`make_controller` builds one by name.

The names below are imported from their modules when first used (PEP 562), so that importing one
module of the package (:mod:`tcu.params` checks its file with :func:`~tcu.control.setpoints.setpoints`)
does not import the whole controller, which imports :mod:`tcu.params`.
"""
from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from tcu.control.controller import CONTROLLERS, TcuController, make_controller
    from tcu.control.inversions import ClutchModelInverse, EngineMapInverse
    from tcu.control.launch import EmSwitch, LaunchInputs, next_phase
    from tcu.control.laws import MpcLaw, PiLaw, SlipOutput, make_law
    from tcu.control.mpc import LaunchMpc, MpcResult
    from tcu.control.setpoints import SetpointTable, setpoints
    from tcu.control.thermal_observer import ThermalObserver

#: each exported name -> the module that defines it
_WHERE = {
    "TcuController": "controller", "make_controller": "controller", "CONTROLLERS": "controller",
    "MpcLaw": "laws", "PiLaw": "laws", "SlipOutput": "laws", "make_law": "laws", "LaunchMpc": "mpc",
    "MpcResult": "mpc", "ThermalObserver": "thermal_observer", "setpoints": "setpoints", "SetpointTable": "setpoints",
    "EngineMapInverse": "inversions", "ClutchModelInverse": "inversions", "LaunchInputs": "launch",
    "next_phase": "launch", "EmSwitch": "launch",
}
__all__ = [
    "TcuController", "make_controller", "CONTROLLERS", "MpcLaw", "PiLaw", "SlipOutput", "make_law", "LaunchMpc",
    "MpcResult", "ThermalObserver", "setpoints", "SetpointTable", "EngineMapInverse", "ClutchModelInverse",
    "LaunchInputs", "next_phase", "EmSwitch",
]


def __getattr__(name: str) -> Any:
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(list(globals()) + __all__)
