"""Lockstep when one receiver gets a frame later than the time master does.

Across processes each node has its own socket: the kernel hands a multicast datagram to each in turn, and a VM's
vCPU can be descheduled in between (40-140 ms, benchmarks/bench_realtime.py). The master then has the TCU's
requests, ends the tick and sends the next ``HIL_Sync`` while one actuator's socket has not yet got its request;
that actuator steps on the old one, a tick late, and the run is no longer the in-process one (once under two CPU
hogs: the TCU's clutch-position check at 0.26 s). Here the clutch actuator's bus holds each ``TCU_ClutchRequest``
back for a few reads, in process, so the race happens at every tick.
"""
from __future__ import annotations

import hil_bench.launch as launch_mod
from dbc.codec import Codec
from ecu_emulators.params import load_vehicle
from ecu_emulators.scenario import get_scenario
from hil_bench.launch import LaunchRun
from tcu.params import load_tcu_params

VEHICLE, TCU = load_vehicle(), load_tcu_params()


class LateDelivery:
    """A bus whose frames of one id reach its reader ``reads`` calls of :meth:`recv` after they arrived (the rest
    as they come, in order); everything else is the wrapped bus's."""

    def __init__(self, bus, frame_id: int, reads: int) -> None:
        self._bus, self._id, self._reads = bus, frame_id, reads
        self._held: list[list] = []  # [reads left, frame]
        self.held = 0

    def recv(self, timeout=None):
        for h in self._held:
            h[0] -= 1
        if self._held and self._held[0][0] <= 0:
            return self._held.pop(0)[1]
        msg = self._bus.recv(0.0)
        if msg is not None and msg.arbitration_id == self._id:
            self._held.append([self._reads, msg])
            self.held += 1
            return None
        return msg

    def __getattr__(self, name):
        return getattr(self._bus, name)


def test_the_master_ends_a_tick_only_once_its_local_receivers_have_its_answers(monkeypatch):
    """The clutch actuator gets every TCU_ClutchRequest three reads late: the tick waits for it (the master's own
    copy is not the receivers'), and the run is the one without the delay, to the last digit."""
    reference = LaunchRun(get_scenario("paper-2"), "hev", VEHICLE, TCU).run()
    build, late = launch_mod.build_nodes, []
    request_id = Codec().by_name["TCU_ClutchRequest"].frame_id

    def build_nodes(*a, **kw):
        nodes = build(*a, **kw)
        clutch = nodes["clutch"]
        clutch.bus = LateDelivery(clutch.bus, request_id, 3)
        late.append(clutch.bus)
        return nodes

    monkeypatch.setattr(launch_mod, "build_nodes", build_nodes)
    delayed = LaunchRun(get_scenario("paper-2"), "hev", VEHICLE, TCU).run()
    assert late and late[0].held > 300  # every tick's request was held back
    assert delayed == reference
