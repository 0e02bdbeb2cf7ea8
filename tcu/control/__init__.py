"""The TCU's controller, pure (no bus): thermal observer (eq. (5) of [P19]), launch MPC
(eq. (6), constraints (7)-(11), horizons (12)), set points, static inversions and the launch state
machine, composed by :class:`TcuController` into ``step(TcuMeasurement) -> TcuCommand``.
"""
from tcu.control.controller import TcuController
from tcu.control.inversions import ClutchModelInverse, EngineMapInverse
from tcu.control.launch import LaunchInputs, next_phase
from tcu.control.mpc import LaunchMpc, MpcResult, check_horizons
from tcu.control.setpoints import setpoints
from tcu.control.thermal_observer import ThermalObserver

__all__ = [
    "TcuController", "LaunchMpc", "MpcResult", "check_horizons", "ThermalObserver", "setpoints",
    "EngineMapInverse", "ClutchModelInverse", "LaunchInputs", "next_phase",
]
