"""Launch state machine as a pure transition function (openpilot ``state.py`` style).

Phases (:class:`tcu.interface.LaunchPhase`):

* ``Standby``: clutch open, engine idling, EM off; → ``Slipping`` on a launch request.
* ``Slipping``: the MPC of eq. (6) of [P19] runs; → ``Locked`` when |ω_e − ω_c| < ε_lock
  (parameters.md §1.2, [P19] "the difference ... lower than the threshold at which the clutch is
  considered locked-up"); → ``Standby`` if the driver drops the request (aborted launch).
* ``Locked``: actuator driven to its rest position (0 mm, fully engaged), MPC off, EM torque
  ramped out; → ``Standby`` when the launch request drops, or when the car slows to a stop (issue 22:
  the driver off the accelerator and the engine speed down to ``[launch].omega_open``): the clutch opens
  before the engine reaches its no-kill speed, and the request still held is disarmed (the car rolls to
  its stop in Standby; the next launch needs a new press).
* ``SafeState``: entered from any phase when the measurement is invalid; → ``Standby`` once the
  inputs have been valid again for the settle interval (``[safe_state].t_settle``, 0.5 s: an
  intermittent fault must not toggle SafeState and Standby). A request still held through the
  fault never resumes or restarts a launch: after a SafeState the launch request is *disarmed*
  until the driver releases it, so from Standby only a new press starts a new launch (from its
  start). A fresh TCU (power-up) is armed.

One exception to "invalid → SafeState", power-up: while the TCU is still in its power-up Standby,
an input that has never been received yet is *awaited*, not lost (AUTOSAR E2E "NoData"; the nodes
of a bench do not all send in the same microsecond). For at most ``[safe_state].t_startup`` the
TCU then stays in Standby, whose outputs are safe (clutch open, EM off, engine idling) and which
refuses a launch (that needs a valid measurement). An input lost or bad after having been received,
or still missing after the window, is a fault: SafeState.

A measurement can be valid on the bus and still implausible (:mod:`tcu.control.plausibility`: a stuck
sensor, an actuator that does not follow, a fault bit): that too leads to SafeState from any phase, at
power-up included, and recovers like a bus fault. Lock-up needs the plausibility checks' consent:
small slip on two independent paths, nothing suspect.

Priority: invalid or implausible measurement first, then the phase's own transitions.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from tcu.interface import LaunchPhase

__all__ = ["LaunchInputs", "next_phase", "EmSwitch"]


@dataclass(frozen=True, slots=True)
class LaunchInputs:
    """Triggers of the launch state machine.

    Attributes:
        valid: the measurement is complete, finite and passed its bus checks.
        launch_request: the driver asks for a launch.
        slip_locked: lock-up may be declared: |ω_e − ω_c| < ε_lock and |ω_e − r₁r_d ω_w| < ε_lock with
            nothing suspect (:attr:`tcu.control.plausibility.Verdict.lock_ok`).
        settled: the measurement has been valid for the settle interval (SafeState recovery).
        starting: power-up: no complete valid measurement yet, the only invalid inputs are ones
            never received, and the start-up window is still open.
        armed: the launch request has been released since the last SafeState (or there was none).
        plausible: no plausibility fault whose reaction is SafeState.
        stopping: Locked, the car slows towards a stop: the driver is off the accelerator and the engine
            speed has come down to the opening threshold (the clutch must open before no-kill).
    """

    valid: bool
    launch_request: bool
    slip_locked: bool
    settled: bool = True
    starting: bool = False
    armed: bool = True
    plausible: bool = True
    stopping: bool = False


def next_phase(phase: LaunchPhase, inputs: LaunchInputs) -> LaunchPhase:
    """Return the phase after one step; pure (no state, no time, no I/O)."""
    if not inputs.plausible:
        return LaunchPhase.SafeState
    if not inputs.valid:
        if phase is LaunchPhase.Standby and inputs.starting:
            return LaunchPhase.Standby  # power-up: inputs awaited, Standby is already safe
        return LaunchPhase.SafeState
    if phase is LaunchPhase.SafeState:
        return LaunchPhase.Standby if inputs.settled else LaunchPhase.SafeState
    if phase is LaunchPhase.Standby:
        return LaunchPhase.Slipping if inputs.launch_request and inputs.armed else LaunchPhase.Standby
    if phase is LaunchPhase.Slipping:
        if not inputs.launch_request:
            return LaunchPhase.Standby
        return LaunchPhase.Locked if inputs.slip_locked else LaunchPhase.Slipping
    if phase is LaunchPhase.Locked:
        return LaunchPhase.Locked if inputs.launch_request and not inputs.stopping else LaunchPhase.Standby
    return LaunchPhase.SafeState  # unknown phase value: fail safe


class EmSwitch:
    """The EM-assist switch of [P19] on the thermal estimate, with hysteresis: on at θ̂_cm ≥ θ_on
    (HEV only), off again below θ_on − θ_hyst. Both control laws use it. A launch that starts warned of
    fade (issue 22, ``[fade]``) has it on from its first step whatever the estimate (:meth:`reset`).

    :param theta_on: threshold, °C ([P19]: 200 °C).
    :param theta_hyst: switch-off hysteresis, K.
    :param hev: False in ICE mode (s = 0): never on.
    """

    def __init__(self, theta_on: float, theta_hyst: float, hev: bool):
        self.theta_on, self.theta_hyst, self.hev = theta_on, theta_hyst, hev
        self.on = False
        self._on_at = theta_on  # this launch's switch-on temperature, °C

    def reset(self, warned: bool = False) -> None:
        """A new slipping phase starts with the switch off (it turns on at its first update if hot);
        ``warned``: a launch that starts warned of fade, its switch on from its first update whatever the
        estimate and never off again in it (the EM available)."""
        self.on = False
        self._on_at = -math.inf if warned else self.theta_on

    def __call__(self, theta_cm_hat: float) -> bool:
        """The switch state for this estimate, without changing it."""
        if not self.hev:
            return False
        if not math.isfinite(theta_cm_hat):
            return self.on
        return theta_cm_hat >= (self._on_at - self.theta_hyst if self.on else self._on_at)

    def update(self, theta_cm_hat: float, available: bool = True) -> bool:
        """Advance the switch with this step's estimate and return its state; ``available`` False while
        the EM is off (a fault, :mod:`tcu.control.plausibility`): the switch stays off."""
        self.on = available and self(theta_cm_hat)
        return self.on
