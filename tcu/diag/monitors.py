"""What the TCU's monitors report to its fault memory each control step (issue 25), from what the TCU already
decides: the plausibility checks' faults (:attr:`tcu.interface.TcuCommand.plausibility_faults`), the inputs lost,
E2E-bad or missing (:class:`tcu.interface.TcuMeasurement`, :meth:`tcu.bus_io.TcuNode.input_status`), the
timeouts of the other messages it receives, the bus-security events it counted
(:attr:`dbc.node.BusNode.events`, by the class of ``TCU_Status.SecEventKind``) and a non-finite measurement.
Pure: no bus, the receive state is passed in.
"""
from __future__ import annotations

import math
from typing import Mapping

from dbc.codec import Receiver
from tcu.control.plausibility import CHECKS
from tcu.interface import LaunchPhase, TcuCommand, TcuMeasurement

from .dtc import FaultMemory, snapshot_of

__all__ = ["Monitors"]

_PLAUSIBILITY = tuple(f"plausibility:{n}" for n in CHECKS)


class Monitors:
    """Feeds ``memory`` from one TCU's steps.

    :param rx_messages: what the TCU receives (a timeout monitor each); ``required``: its required inputs
        (E2E-bad and missing monitors too); ``event_class``: the class (``TCU_Status.SecEventKind`` name) of
        each security event kind (:data:`tcu.bus_io.SEC_EVENT_KIND` by name).
    """

    def __init__(self, memory: FaultMemory, rx_messages: tuple[str, ...], required: tuple[str, ...],
                 event_class: Mapping[str, str]) -> None:
        self.memory = memory
        self.rx_messages = rx_messages
        self.required = required
        self.optional = tuple(m for m in rx_messages if m not in required)
        self.event_class = dict(event_class)
        self._classes = tuple(dict.fromkeys(self.event_class.values()))
        self._events_seen = 0
        self._by_class = dict.fromkeys(self._classes, 0)
        self._timeouts: dict[str, float] | None = None
        #: the monitors that ran, by what decides them (a valid measurement, which messages have been received):
        #: the same tuple for the same state, built once (a fault memory with a test never run asks every step)
        self._ran: dict[tuple[bool, ...], tuple[str, ...]] = {}

    def step(self, meas: TcuMeasurement, cmd: TcuCommand, rx: Receiver, now: float,
             events: Mapping[tuple[int, str], int], event_count: int, soc: float | None,
             phase_before: LaunchPhase) -> None:
        """Report this step: ``now`` the TCU clock (s), ``events``/``event_count`` the node's security events;
        for a snapshot ``soc`` the BMS's state of charge (%; None without one) and ``phase_before`` the launch
        phase the fault was seen in (the phase before this step's reaction to it)."""
        failing: list[str] = []
        if cmd.plausibility_faults:
            failing.extend(f"plausibility:{f}" for f in cmd.plausibility_faults)
        if not meas.valid:
            failing.extend(f"timeout:{m}" for m in meas.lost_inputs)
            failing.extend(f"e2e_bad:{m}" for m in meas.bad_inputs)
            if meas.awaiting_inputs and cmd.phase is LaunchPhase.SafeState:  # still missing after the start-up window
                failing.extend(f"missing:{m}" for m in meas.awaiting_inputs)
        last_ok = rx.last_ok_t
        timeouts = self._timeouts
        if timeouts is None:
            timeouts = self._timeouts = {m: rx.specs_by_name[m].timeout_s + 1e-9 for m in self.optional}
        for m, limit in timeouts.items():  # Receiver.timed_out of each, inline: every step
            t = last_ok.get(m)
            if t is not None and now - t > limit:
                failing.append(f"timeout:{m}")
        if cmd.safe_state_cause == "measurement_nonfinite":
            failing.append("nonfinite")
        if event_count != self._events_seen:  # new security events: which classes
            self._events_seen = event_count
            counts = dict.fromkeys(self._classes, 0)
            for (_fid, kind), n in events.items():
                cls = self.event_class.get(kind)
                if cls is not None:
                    counts[cls] += n
            failing.extend(f"security:{c}" for c in self._classes if counts[c] > self._by_class[c])
            self._by_class = counts
        if not failing and self.memory.quiet:
            return  # the healthy step: nothing failing, nothing failed before, every test completed

        def ran() -> tuple[str, ...]:
            key = (meas.valid, *map(last_ok.__contains__, self.rx_messages))
            out = self._ran.get(key)
            if out is None:
                out = self._ran[key] = self._ran_monitors(key)
            return out

        def snapshot() -> dict:
            return snapshot_of(meas.t, meas.omega_e, meas.omega_c, cmd.theta_cm_hat, int(phase_before),
                               soc if soc is not None and math.isfinite(soc) else None)

        self.memory.report(failing, ran, snapshot)

    def _ran_monitors(self, key: tuple[bool, ...]) -> tuple[str, ...]:
        """The monitors that ran in a step of ``key`` = (the measurement valid, each of :attr:`rx_messages` received
        at least once): the security classes and the non-finite check always, the plausibility checks on a valid
        measurement, the timeout of each message received once (and its E2E-bad and missing monitors if required)."""
        out = [f"security:{c}" for c in self._classes] + ["nonfinite"]
        if key[0]:
            out.extend(_PLAUSIBILITY)
        for m, received in zip(self.rx_messages, key[1:]):
            if received:
                out.append(f"timeout:{m}")
                if m in self.required:
                    out += [f"e2e_bad:{m}", f"missing:{m}"]
        return tuple(out)
