"""The TCU's controller, pure (no bus): thermal observer (eq. (5) of [P19]), the Slipping-phase laws
(the MPC of eq. (6) with constraints (7)-(11), or a conventional PI), set points, static inversions
and the launch state machine, composed by :class:`TcuController` into
``step(TcuMeasurement) -> TcuCommand``; :func:`make_controller` builds one by name.
"""
from tcu.control.controller import CONTROLLERS, TcuController, make_controller
from tcu.control.inversions import ClutchModelInverse, EngineMapInverse
from tcu.control.launch import EmSwitch, LaunchInputs, next_phase
from tcu.control.laws import MpcLaw, PiLaw, SlipOutput, make_law
from tcu.control.mpc import LaunchMpc, MpcResult
from tcu.control.setpoints import SetpointTable, setpoints
from tcu.control.thermal_observer import ThermalObserver

__all__ = [
    "TcuController", "make_controller", "CONTROLLERS", "MpcLaw", "PiLaw", "SlipOutput", "make_law", "LaunchMpc",
    "MpcResult", "ThermalObserver", "setpoints", "SetpointTable", "EngineMapInverse", "ClutchModelInverse",
    "LaunchInputs", "next_phase", "EmSwitch",
]
