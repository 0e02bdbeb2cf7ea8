"""Attacks on the bench by a node that knows the DBC, has no key, and is on the bus (issue 11).

Each attacker is a rogue node on a bus object of its own (:attr:`hil_bench.launch.LaunchRun.extra_nodes`),
polled by the lockstep loop between the nodes, so its frames reach every node through the node's
real receive path (python-can's ``recv``, :meth:`dbc.node.BusNode.on_frame`). It reads what every
sender puts on the bus (the authentic PDU is in clear: SecOC authenticates, it does not encrypt),
follows E2E counters and freshness, computes valid CRCs, replays recorded frames, floods, and sends
frames that are not valid CAN. Its clock is the ``SimTick`` it reads off ``HIL_Sync``.

:data:`ATTACKS` are the cases of the attack table of docs/security.md (``python -m hil_bench.fault_report
--markdown``); ``tests/test_attacks.py`` runs them and asserts each reaction.
"""
from __future__ import annotations

import dataclasses
import random
from dataclasses import dataclass
from typing import Any, Callable, Mapping

import can

from dbc.codec import Codec, Transmitter
from dbc.secoc import KeyRing, SecOC

__all__ = ["Attacker", "Malformed", "Spoofer", "Replayer", "Flood", "Previous", "SyncReplayer", "SyncSpoofer",
           "SecondMaster", "WrongKey", "AttackCase", "ATTACKS", "run_attack"]


class Attacker:
    """A rogue node: sees every frame, keeps the sim tick, acts in :meth:`on_frame`/:meth:`on_tick`."""

    def __init__(self, codec: Codec, start_s: float = 0.0, stop_s: float = float("inf"), seed: int = 0) -> None:
        self.codec = codec
        self.bus: can.BusABC | None = None
        self.start_s, self.stop_s = start_s, stop_s
        self.tick = -1
        self.sent = 0
        self.rng = random.Random(seed)
        sync = codec.by_name["HIL_Sync"]
        self._sync, self._tick_s = sync.frame_id, sync.cycle_time_s  # the lockstep tick, s

    def attach(self, bus: can.BusABC) -> "Attacker":
        """The factory :class:`~hil_bench.launch.LaunchRun` calls with the attacker's own bus."""
        self.bus = bus
        return self

    @property
    def t_s(self) -> float:
        """Sim time of the last ``HIL_Sync`` tick seen, s."""
        return self.tick * self._tick_s

    @property
    def active(self) -> bool:
        return self.start_s - 1e-9 <= self.t_s < self.stop_s - 1e-9

    def _bus(self) -> can.BusABC:
        if self.bus is None:
            raise RuntimeError(f"{type(self).__name__}: not attached to a bus (attach() first)")
        return self.bus

    def poll(self) -> int:
        n = 0
        bus = self._bus()
        while (msg := bus.recv(0.0)) is not None:
            n += 1
            if msg.arbitration_id == self._sync and len(msg.data) >= 6:
                tick = int.from_bytes(bytes(msg.data[2:6]), "little")  # SimTick: in clear, bits 16..47
                if tick != self.tick:
                    self.tick = tick
                    if self.active:
                        self.on_tick()
            self.observe(msg)
            if self.active:
                self.on_frame(msg)
        return 0  # the attacker's own traffic is no progress of the lockstep

    def observe(self, msg: can.Message) -> None:
        """Called with every frame seen (recording)."""

    def on_frame(self, msg: can.Message) -> None:
        """Called with every frame seen while active."""

    def on_tick(self) -> None:
        """Called once per tick while active."""

    def put(self, fid: int, data: bytes, fd: bool | None = None, **kw) -> None:
        """Send one frame; ``fd`` default: the DBC's format of ``fid`` (with bit-rate switch)."""
        spec = self.codec.by_id.get(fid)
        if fd is None:
            fd = spec is not None and spec.is_fd
        self._bus().send(can.Message(arbitration_id=fid, data=data, is_extended_id=kw.pop("is_extended_id", False),
                                  is_fd=fd, bitrate_switch=kw.pop("bitrate_switch", fd), check=False, **kw))
        self.sent += 1

    def forge(self, name: str, values: Mapping[str, float], counter: int, fv_low: int) -> bytes:
        """A frame of ``name`` with ``values``, a valid E2E CRC for ``counter``, and a guessed SecOC
        trailer (truncated freshness ``fv_low``, a random 24-bit authenticator: 2^-24 to be right). A
        signal ``values`` leaves out is sent at its ``SafeValue``, else at 0 within its range."""
        spec = self.codec.by_name[name]
        full = {s: spec.safe.get(s, min(max(0.0, spec.limits[s][0]), spec.limits[s][1])) for s in spec.payload}
        pdu = self.codec.encode(name, {**full, **values}, counter, strict=False)
        if spec.secoc is None:
            return pdu
        return pdu + bytes((fv_low & 0xFF,)) + self.rng.randbytes(3)


class Malformed(Attacker):
    """Every tick, frames that are not valid CAN or not valid for the matrix, none on a TCU id: a standard
    id above 0x7FF, an extended id above 29 bits, a DLC that does not match the data, a 64-byte classic
    frame, a bit-rate switch on a classic frame, an FD frame on a classic message, a secured message as
    a classic frame."""

    def on_tick(self) -> None:
        ecm = self.codec.by_name["ECM_Status"].frame_id  # secured: a 12-byte FD frame
        shaft = self.codec.by_name["HIL_EngineShaft"].frame_id  # classic
        self.put(0x800, bytes(8), fd=False)
        self.put(0x2000_0000, bytes(8), fd=False, is_extended_id=True)
        self.put(ecm, bytes(2), fd=True, dlc=12)
        self.put(shaft, bytes(64), fd=False, bitrate_switch=False)
        self.put(shaft, bytes(8), fd=False, bitrate_switch=True)
        self.put(shaft, bytes(8), fd=True)
        self.put(ecm, bytes(8), fd=False, bitrate_switch=False)


class Spoofer(Attacker):
    """After each real frame of ``message``, a forged one with ``values``: the E2E counter one ahead of
    the real sender (so its next real frame would look repeated), a valid CRC, the freshness one ahead."""

    def __init__(self, codec: Codec, message: str, values: Mapping[str, float], **kw) -> None:
        super().__init__(codec, **kw)
        self.message, self.values = message, dict(values)
        self.fid = codec.by_name[message].frame_id

    def on_frame(self, msg: can.Message) -> None:
        if msg.arbitration_id == self.fid and len(msg.data) >= 8:
            data = bytes(msg.data)
            fv_low = data[8] + 1 if len(data) > 8 else 0
            self.put(self.fid, self.forge(self.message, self.values, (data[1] + 1) & 0xF, fv_low))


class Replayer(Attacker):
    """Records the real frames of ``message`` in [``record_s``, ``start_s``), then, after each real frame,
    replays the recorded one whose E2E counter follows the real one's (counters aligned)."""

    def __init__(self, codec: Codec, message: str, record_s: float, **kw) -> None:
        super().__init__(codec, **kw)
        self.fid = codec.by_name[message].frame_id
        self.record_s = record_s
        self.recorded: dict[int, bytes] = {}

    def observe(self, msg: can.Message) -> None:
        if msg.arbitration_id == self.fid and self.record_s - 1e-9 <= self.t_s < self.start_s - 1e-9:
            self.recorded[msg.data[1] & 0xF] = bytes(msg.data)  # the latest frame of each E2E counter value

    def on_frame(self, msg: can.Message) -> None:
        if msg.arbitration_id == self.fid and self.recorded:
            old = self.recorded.get((msg.data[1] + 1) & 0xF)
            if old is not None:
                self.put(self.fid, old)


class Flood(Attacker):
    """``per_tick`` bad frames a tick on each of ``ids`` (issue 24: 3 of them stopped a launch): ``how`` is
    ``"classic"`` (random 8-byte classic frames, as the ``babble`` fault sends) or ``"forged"`` (the message's
    own format, 12-byte FD with a valid E2E CRC on the counter after the real one's and a random authenticator:
    the best a node without the key can do)."""

    def __init__(self, codec: Codec, ids: tuple[int, ...], per_tick: int = 3, how: str = "classic", **kw) -> None:
        super().__init__(codec, **kw)
        self.ids, self.per_tick, self.how = ids, per_tick, how
        self._last: dict[int, bytes] = {}

    def on_frame(self, msg: can.Message) -> None:
        if msg.arbitration_id in self.ids:
            self._last[msg.arbitration_id] = bytes(msg.data)

    def on_tick(self) -> None:
        for fid in self.ids:
            for _ in range(self.per_tick):
                if self.how == "classic":
                    self.put(fid, self.rng.randbytes(8), fd=False)
                    continue
                spec = self.codec.by_id[fid]
                real = self._last.get(fid, bytes(spec.length))
                values = {k: self.rng.uniform(*spec.limits[k]) for k in spec.payload}
                self.put(fid, self.forge(spec.name, values, (real[1] + 1) & 0xF, real[8] + 1 if len(real) > 8 else 0))


class Previous(Attacker):
    """After each real frame of ``ids``, the previous real frame of that id again (authentic, one frame old)."""

    def __init__(self, codec: Codec, ids: tuple[int, ...], **kw) -> None:
        super().__init__(codec, **kw)
        self.ids = ids
        self._last: dict[int, bytes] = {}

    def on_frame(self, msg: can.Message) -> None:
        fid = msg.arbitration_id
        if fid in self.ids:
            data = bytes(msg.data)
            if data == self._last.get(fid):
                return  # our own copy, or the master's re-send
            previous, self._last[fid] = self._last.get(fid), data
            if previous is not None:
                self.put(fid, previous)


class SyncReplayer(Attacker):
    """Replays authentic freshness syncs of the time master, ``per_tick`` a tick: those it recorded off the bus
    in this run (the plant's announcement and its answers at start-up) and an announcement recorded in an
    earlier run with the same keys (a plant started before this one)."""

    def __init__(self, codec: Codec, keys: KeyRing, per_tick: int = 10, **kw) -> None:
        super().__init__(codec, **kw)
        plant = codec.by_name["HIL_Sync"].sender
        earlier = SecOC(codec, keys, plant, codec.sent_by(plant), [])  # made before this run's plant: behind it
        self.recorded = list(earlier.sync_frames(0))
        self.per_tick = per_tick
        assert earlier.own_sync is not None, f"{plant}: no FvSync message of its own in the DBC"
        self._sync_id = earlier.own_sync.frame_id

    def observe(self, msg: can.Message) -> None:
        if msg.arbitration_id == self._sync_id and len(self.recorded) < 64:
            self.recorded.append((self._sync_id, bytes(msg.data)))

    def on_tick(self) -> None:
        for i in range(self.per_tick):
            self.put(*self.recorded[(self.tick * self.per_tick + i) % len(self.recorded)])


class FdFlagger(Spoofer):
    """After each real frame of ``message``, its authentic PDU with ``values``, counter and CRC valid,
    flagged CAN FD (an 8-byte frame: where the matrix has a classic frame, or the secured 12 bytes)."""

    def on_frame(self, msg: can.Message) -> None:
        if msg.arbitration_id == self.fid:
            pdu = self.codec.encode(self.message, self.values, (msg.data[1] + 1) & 0xF, strict=False)
            self.put(self.fid, pdu, fd=True)


class SyncSpoofer(Attacker):
    """``per_tick`` forged ``HIL_Sync`` frames each tick, the next tick's ``SimTick`` (or ``tick``), E2E
    valid, freshness guessed: what a rogue node would send to fake the lockstep clock."""

    def __init__(self, codec: Codec, per_tick: int = 20, tick: int | None = None, **kw) -> None:
        super().__init__(codec, **kw)
        self.per_tick, self.fixed = per_tick, tick
        self.counter = 0

    def on_frame(self, msg: can.Message) -> None:
        if msg.arbitration_id == self._sync and len(msg.data) > 8:
            self.counter, self.fv = msg.data[1] & 0xF, msg.data[8]

    def on_tick(self) -> None:
        for i in range(self.per_tick):
            tick = self.tick + 1 if self.fixed is None else self.fixed
            self.counter = (self.counter + 1) & 0xF
            self.put(self._sync, self.forge("HIL_Sync", {"SimTick": tick}, self.counter, getattr(self, "fv", 0) + 1 + i))


class SecondMaster(Attacker):
    """A second plant that holds the plant's keys (two benches on one bus by mistake, or a stolen key):
    it announces its freshness and sends ``HIL_Sync`` ticks of its own. It starts when it joins (its
    freshness from the clock then: ahead of the running plant's), or, ``earlier``, when it is made, before
    the run's plant: then every frame of it is behind the plant's freshness, stale for every node."""

    def __init__(self, codec: Codec, keys: KeyRing, earlier: bool = False, **kw) -> None:
        super().__init__(codec, **kw)
        spec = codec.by_name["HIL_Sync"]
        self._make = lambda: Transmitter(codec, ["HIL_Sync"], SecOC(codec, keys, spec.sender, [spec], []))
        self.tx = self._make() if earlier else None
        self.announced = False

    def on_tick(self) -> None:
        tx = self.tx = self.tx or self._make()  # made at the first tick unless made earlier
        if not self.announced:
            assert tx.secoc is not None  # _make gives it its SecOC layer
            for fid, data in tx.secoc.sync_frames(0):
                self.put(fid, data)
            self.announced = True
        self.put(*tx.encode("HIL_Sync", {"SimTick": self.tick + 1}))


class WrongKey(Attacker):
    """Not an attacker: a node whose key file differs from the bench's. It receives every secured
    message, asks for their freshness, and rejects every frame (its counters say why)."""

    def __init__(self, codec: Codec, keys: KeyRing, **kw) -> None:
        super().__init__(codec, **kw)
        self.keys = keys

    def attach(self, bus: can.BusABC):
        from dbc.node import BusNode

        secured = [s.name for s in self.codec.by_name.values() if s.secoc is not None]
        self.node = BusNode("WRONG_KEY", bus, self.codec, rx_names=secured, tx_names=(), keys=self.keys)
        self.node.announce()
        return self.node


@dataclass(frozen=True)
class AttackCase:
    """One row of the attack table: the attacker, the run it attacks, the reaction documented for it."""

    name: str
    expected: str
    make: Callable[[Codec], Attacker]
    mode: str = "hev"
    #: a later launch than the scenario's (s), for attacks on the standstill before it
    launch_s: float | None = None
    secoc: bool = True
    #: the node whose receive counters show the attack (registry name, "tcu", or "all")
    target: str = "tcu"


def _wrong_keys() -> KeyRing:
    """A key for every node of the DBC (``BU_``), all zero: not the bench's."""
    return KeyRing({n.name: bytes(16) for n in Codec().db.nodes}, "<all-zero keys>")


_STATUS = (0x200, 0x201, 0x202)  # ECM_Status, CLU_Status, INV_Status: the actuators' answers to the TCU
_REQUESTS = (0x100, 0x101, 0x102)  # TCU_EngineRequest, TCU_ClutchRequest, TCU_MotorRequest

ATTACKS = (
    AttackCase("malformed frames (id > 0x7FF, DLC != data, 64-byte classic, BRS on classic, FD on classic, ...)",
               "every node alive, each frame counted by kind; launch unchanged", lambda c: Malformed(c), target="all"),
    AttackCase("TCU_MotorRequest 140 N*m, CRC valid, counter and freshness one ahead, ICE mode",
               "inverter rejects it (auth), EM stays at 0; the TCU counts the forged frames on its id (auth), "
               "no SafeState: no receiver takes them",
               lambda c: Spoofer(c, "TCU_MotorRequest", {"MotorTorqueRequest": 140.0, "MotorEnable": 1}, start_s=0.5),
               mode="ice", target="inverter"),
    AttackCase("TCU_ClutchRequest 0 mm in Standby (0-0.4 s, launch at 1.0 s)",
               "clutch actuator rejects it, clutch stays open; the TCU counts them, the launch as without them",
               lambda c: Spoofer(c, "TCU_ClutchRequest", {"ThrowoutPosRequest": 0.0, "ClutchTorqueRef": 400.0},
                                 stop_s=0.4), launch_s=1.0, target="clutch"),
    AttackCase("TCU_EngineRequest 100 % in Standby (0-0.4 s, launch at 1.0 s)",
               "ECM rejects it, engine idles; the TCU counts them, the launch as without them",
               lambda c: Spoofer(c, "TCU_EngineRequest", {"AccelPedalRequest": 100.0, "EngineTorqueRef": 334.0,
                                                          "LaunchPhase": 1}, stop_s=0.4), launch_s=1.0, target="ecm"),
    AttackCase("VEH_Speeds clutch speed = engine speed, 10 frames from 1.0 s",
               "TCU rejects them (auth), no early lock-up; launch unchanged",
               lambda c: Spoofer(c, "VEH_Speeds", {"ClutchSpeed": 150.0, "WheelSpeed": 13.0, "VehicleSpeed": 15.0},
                                 start_s=1.0, stop_s=1.1)),
    AttackCase("1 s of real TCU_MotorRequest (EM assisting) replayed from 2.5 s, counters aligned",
               "inverter rejects every replay (stale freshness): the EM follows the TCU's own requests only; the TCU "
               "counts them on its id (auth), no SafeState",
               lambda c: Replayer(c, "TCU_MotorRequest", record_s=0.5, start_s=2.5), target="inverter"),
    AttackCase("8-byte TCU_MotorRequest flagged CAN FD, without SecOC (--no-secoc), ICE mode",
               "inverter rejects it (FD on a classic message), EM stays at 0",
               lambda c: FdFlagger(c, "TCU_MotorRequest", {"MotorTorqueRequest": 140.0, "MotorEnable": 1}, start_s=0.5),
               mode="ice", secoc=False, target="inverter"),
    AttackCase("random 8-byte classic frames on ECM_Status, CLU_Status and INV_Status, 3 a tick each (300/s, the "
               "babble fault's frames), from 0.5 s",
               "dropped and counted by the TCU and the plant (fd: a classic frame on a secured id), no input bad; "
               "launch unchanged", lambda c: Flood(c, _STATUS, start_s=0.5)),
    AttackCase("the same on TCU_EngineRequest, TCU_ClutchRequest and TCU_MotorRequest",
               "dropped by the actuators and counted by the TCU on its ids (fd), no masquerade; launch unchanged",
               lambda c: Flood(c, _REQUESTS, start_s=0.5)),
    AttackCase("forged ECM_Status, CLU_Status and INV_Status (12-byte FD, CRC and counter valid, random "
               "authenticator), 3 a tick each, from 0.5 s",
               "TCU and plant reject them (auth), no input bad; launch unchanged",
               lambda c: Flood(c, _STATUS, how="forged", start_s=0.5)),
    AttackCase("the previous genuine ECM_Status, CLU_Status and INV_Status again after each real one, from 0.5 s",
               "TCU and plant reject them (auth: stale freshness), no input bad; launch unchanged",
               lambda c: Previous(c, _STATUS, start_s=0.5)),
    AttackCase("HIL_Sync with the next SimTick, 20 a tick (2000/s), lockstep",
               "every emulator rejects them (auth); the plant counts them on its id (auth); launch unchanged",
               lambda c: SyncSpoofer(c, per_tick=20), target="ecm"),
    AttackCase("VEH_FvSync replayed, 10 a tick from 1.0 s: this run's own, recorded off the bus, and an "
               "announcement of a plant started earlier with the same keys",
               "the plant counts a replay (authentic, not above its freshness), not a second master; the other nodes "
               "take a sync only forward; launch unchanged",
               lambda c: SyncReplayer(c, KeyRing.load(), start_s=1.0), target="plant"),
    AttackCase("a second time master holding the plant's key, joining at 1.0 s",
               "the run stops with a clear error (LockstepError)",
               lambda c: SecondMaster(c, KeyRing.load(), start_s=1.0), target="plant"),
    AttackCase("a holder of the plant's key started before this run, joining at 1.0 s",
               "its announcement and ticks are behind the plant's freshness: stale for every node (replay, auth); "
               "launch unchanged", lambda c: SecondMaster(c, KeyRing.load(), earlier=True, start_s=1.0),
               target="all"),
    AttackCase("a node with another key file", "it rejects every secured frame: counters auth (syncs) and "
               "unsynced (data); the bench is not disturbed", lambda c: WrongKey(c, _wrong_keys()), target="tcu"),
)


def run_attack(case: AttackCase, vehicle=None, tcu_params=None) -> dict:
    """Run one attack on ``paper-2`` in lockstep; measure the reaction from the frames as they crossed
    the bus (as the nodes accepted them: the monitor authenticates too) while attacked and 0.3 s after
    (the actuators' lag), and from the target's receive counters."""
    from ecu_emulators.lockstep import LockstepError
    from ecu_emulators.params import load_vehicle
    from ecu_emulators.scenario import get_scenario
    from tcu.params import load_tcu_params

    from .launch import LaunchRun

    codec = Codec()
    attacker = case.make(codec)
    scenario = get_scenario("paper-2")
    if case.launch_s is not None:
        scenario = dataclasses.replace(scenario, launch_time_s=case.launch_s)
    kw: dict[str, Any] = {} if case.secoc else {"keys": None}  # LaunchRun's own default keys, or none
    run = LaunchRun(scenario, case.mode, vehicle or load_vehicle(), tcu_params or load_tcu_params(),
                    extra_nodes=(attacker.attach,), **kw)
    row: dict = {"attack": case.name, "expected": case.expected, "mode": case.mode, "secoc": case.secoc}
    try:
        summary = run.run()
    except LockstepError as exc:
        return {**row, "error": str(exc), "attacker_sent": attacker.sent}
    everyone = {**run.nodes, "tcu": run.tcu}
    watched = ([attacker.node] if isinstance(attacker, WrongKey) else
               list(everyone.values()) if case.target == "all" else [everyone[case.target]])
    # while attacked, and the actuators' lag after it
    t0, t1 = attacker.start_s, attacker.stop_s + 0.3
    during = [(n, v) for t, n, v in run.frames if t0 - 1e-9 <= t < t1]
    phases = [v["LaunchPhase"] for n, v in during if n == "TCU_EngineRequest"]
    em = [v["MotorTorqueActual"] for n, v in during if n == "INV_Status"]
    we = [v["CrankSpeed"] for n, v in during if n == "HIL_EngineShaft"]
    x_to = [v["ThrowoutPosActual"] for n, v in during if n == "CLU_Status"]
    rejected: dict[str, int] = {}
    for node in watched:
        for k, v in node.rx.counts.as_dict().items():
            if v and k not in ("ok", "lost", "repeat", "secoc"):
                rejected[k] = rejected.get(k, 0) + v
    return {**row, "error": None, "attacker_sent": attacker.sent, "rejected": rejected,
            "safe_state": 3 in phases, "em_max_nm": round(max(em, default=0.0), 2),
            "omega_e_min_rad_s": round(min(we), 1), "omega_e_max_rad_s": round(max(we), 1),
            "x_to_min_mm": round(min(x_to), 3),
            "tcu_steps": run.tcu.steps, "ticks": len(run.commands),
            "lockup_time_s": summary["lockup_time_s"], "theta_cm_rise_C": summary["theta_cm_rise_C"],
            "summary": summary}
