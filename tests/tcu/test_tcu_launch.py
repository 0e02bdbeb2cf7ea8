"""Launch state machine: every phase × trigger (pure transition function)."""
from __future__ import annotations

import itertools

import pytest

from tcu.control.launch import LaunchInputs, next_phase
from tcu.interface import LaunchPhase as P

ALL = list(itertools.product(P, [False, True], [False, True], [False, True]))


# the specification, one line per transition
SPEC = {
    # (phase, valid, launch_request, slip_locked) -> next
    (P.Standby, True, False, False): P.Standby,
    (P.Standby, True, False, True): P.Standby,
    (P.Standby, True, True, False): P.Slipping,   # launch request
    (P.Standby, True, True, True): P.Slipping,    # slip is checked from Slipping on
    (P.Slipping, True, True, False): P.Slipping,
    (P.Slipping, True, True, True): P.Locked,     # slip below eps_lock
    (P.Slipping, True, False, False): P.Standby,  # aborted launch
    (P.Slipping, True, False, True): P.Standby,
    (P.Locked, True, True, False): P.Locked,      # stays locked even if the slip reading grows
    (P.Locked, True, True, True): P.Locked,
    (P.Locked, True, False, False): P.Standby,    # request dropped
    (P.Locked, True, False, True): P.Standby,
    (P.SafeState, True, False, False): P.Standby,  # valid again and no request
    (P.SafeState, True, False, True): P.Standby,
    (P.SafeState, True, True, False): P.Standby,   # recovered; the held request is disarmed (below)
    (P.SafeState, True, True, True): P.Standby,
}


@pytest.mark.parametrize("locked", [False, True])
def test_a_request_held_through_a_safe_state_does_not_launch(locked):
    held = LaunchInputs(valid=True, launch_request=True, slip_locked=locked, armed=False)
    assert next_phase(P.Standby, held) is P.Standby
    assert next_phase(P.Standby, LaunchInputs(True, True, locked, armed=True)) is P.Slipping
    # not yet settled: stays in SafeState whatever the request
    assert next_phase(P.SafeState, LaunchInputs(True, True, locked, settled=False)) is P.SafeState
    assert next_phase(P.SafeState, LaunchInputs(True, False, locked, settled=False)) is P.SafeState


@pytest.mark.parametrize("phase,valid,launch,locked", ALL)
def test_every_phase_and_trigger(phase, valid, launch, locked):
    nxt = next_phase(phase, LaunchInputs(valid=valid, launch_request=launch, slip_locked=locked))
    if not valid:
        assert nxt is P.SafeState  # from any phase
    else:
        assert nxt is SPEC[(phase, valid, launch, locked)]


def test_a_whole_launch_sequence():
    # (valid, launch request, slip locked, armed)
    seq = [(True, False, False, True), (True, True, False, True), (True, True, False, True), (True, True, True, True),
           (True, True, False, True), (True, False, False, True), (False, False, False, True),
           (True, True, False, False), (True, True, False, False), (True, False, False, True),
           (True, True, False, True)]
    expect = [P.Standby, P.Slipping, P.Slipping, P.Locked, P.Locked, P.Standby, P.SafeState,
              P.Standby, P.Standby, P.Standby, P.Slipping]
    phase, got = P.Standby, []
    for v, r, l, a in seq:
        phase = next_phase(phase, LaunchInputs(v, r, l, armed=a))
        got.append(phase)
    assert got == expect


def test_pure_and_frozen():
    inp = LaunchInputs(True, True, False)
    assert next_phase(P.Standby, inp) is next_phase(P.Standby, inp)
    with pytest.raises(AttributeError):
        inp.valid = False  # type: ignore[misc]
