"""Launch state machine as a pure transition function (openpilot ``state.py`` style).

Phases (:class:`tcu.interface.LaunchPhase`):

* ``Standby``: clutch open, engine idling, EM off; → ``Slipping`` on a launch request.
* ``Slipping``: the MPC of eq. (6) of [P19] runs; → ``Locked`` when |ω_e − ω_c| < ε_lock
  (parameters.md §1.2, [P19] "the difference ... lower than the threshold at which the clutch is
  considered locked-up"); → ``Standby`` if the driver drops the request (aborted launch).
* ``Locked``: actuator driven to its rest position (0 mm, fully engaged), MPC off, EM torque
  ramped out; → ``Standby`` when the launch request drops.
* ``SafeState``: entered from any phase when the measurement is invalid; → ``Standby`` once the
  measurement is valid again *and* no launch is requested (a request still held after a fault
  does not restart a launch; the driver has to release and press again).

Priority: invalid measurement first, then the phase's own transitions.
"""
from __future__ import annotations

from dataclasses import dataclass

from tcu.interface import LaunchPhase

__all__ = ["LaunchInputs", "next_phase"]


@dataclass(frozen=True, slots=True)
class LaunchInputs:
    """Triggers of the launch state machine.

    Attributes:
        valid: the measurement is complete, finite and passed its bus checks.
        launch_request: the driver asks for a launch.
        slip_locked: |ω_e − ω_c| < ε_lock (the controller compares with the configured ε_lock).
    """

    valid: bool
    launch_request: bool
    slip_locked: bool


def next_phase(phase: LaunchPhase, inputs: LaunchInputs) -> LaunchPhase:
    """Return the phase after one step; pure (no state, no time, no I/O)."""
    if not inputs.valid:
        return LaunchPhase.SafeState
    if phase is LaunchPhase.SafeState:
        return LaunchPhase.SafeState if inputs.launch_request else LaunchPhase.Standby
    if phase is LaunchPhase.Standby:
        return LaunchPhase.Slipping if inputs.launch_request else LaunchPhase.Standby
    if phase is LaunchPhase.Slipping:
        if not inputs.launch_request:
            return LaunchPhase.Standby
        return LaunchPhase.Locked if inputs.slip_locked else LaunchPhase.Slipping
    if phase is LaunchPhase.Locked:
        return LaunchPhase.Locked if inputs.launch_request else LaunchPhase.Standby
    return LaunchPhase.SafeState  # unknown phase value: fail safe
