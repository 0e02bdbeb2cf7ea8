"""Fault injection in the emulators: what real buses and real ECUs do to a TCU.

A fault is given on the command line (``--fault SPEC``, repeatable) or in a scenario
(``faults = ["SPEC", ...]``). ``SPEC`` is ``KIND:TARGET[@START[+DURATION]][,KEY=VALUE...]``
with times in seconds of simulated time (``START`` default 0, ``DURATION`` default: to the
end). Kinds:

===============  ===================  ===========================================================
kind             target               effect while active
===============  ===================  ===========================================================
drop             MESSAGE              the message is not sent
freeze-counter   MESSAGE              the alive counter stays at its value at the fault's start
corrupt-crc      MESSAGE              the E2E CRC byte is wrong (XOR ``mask``, default 0xFF)
flip-bits        MESSAGE              ``bits`` (default 1) random payload bits flip, CRC kept
                                      (``seed`` for the random choice)
stuck            MESSAGE.SIGNAL       the signal is sent at ``value`` (default: its value at
                                      the fault's start)
noise            MESSAGE.SIGNAL       Gaussian noise of std ``sigma`` (signal units) is added
                                      (``seed``)
offset           MESSAGE.SIGNAL       ``offset`` (signal units, default 1) is added, at once or
                                      ramped in at ``slew`` signal units/s (an actuator whose
                                      actual is the plant's input moves no faster than it can)
delay            MESSAGE              every frame goes out ``delay`` s late (default 0.03)
babble           ID (e.g. 0x001)      a babbling node floods the bus with that id at ``rate``
                                      frames/s (default 2000) and random payloads
die              NODE                 the node (plant, ecm, clutch, inverter, bms) sends nothing
                                      (the plant keeps the lockstep clock ``HIL_Sync``)
===============  ===================  ===========================================================

Examples: ``drop:VEH_Speeds@1.0+0.2``, ``stuck:VEH_Speeds.WheelSpeed@0.8,value=0``,
``noise:ECM_Status.EngineSpeed@0.5+1,sigma=5,seed=1``, ``offset:VEH_Speeds.ClutchSpeed@1,offset=-8``,
``babble:0x001@1+2,rate=2000``,
``die:ecm@1.5+0.5`` (the ECM comes back after 0.5 s).
"""
from __future__ import annotations

import math
import random
from dataclasses import dataclass, field
from typing import Iterable, Mapping

import can

from dbc.codec import Codec, Transmitter
from dbc.config import ConfigError
from dbc.node import BusNode

from .registry import NODES

KINDS = ("drop", "freeze-counter", "corrupt-crc", "flip-bits", "stuck", "noise", "offset", "delay", "babble", "die")
#: command-line node name -> its DBC node, the targets of ``die``
NODE_OF = {n.name: n.dbc_node for n in NODES}
#: what each option's value must satisfy (beyond being a finite number)
_OPTION_RANGES = {
    "mask": (lambda x: 1 <= x <= 0xFF, "a byte mask 1..0xFF"),
    "bits": (lambda x: 1 <= x <= 56, "a number of payload bits 1..56"),
    "seed": (lambda x: x >= 0, "a seed >= 0"),
    "sigma": (lambda x: x > 0, "a standard deviation > 0 in the signal's unit"),
    "delay": (lambda x: 0 < x <= 10, "a delay in (0, 10] s"),
    "rate": (lambda x: 0 < x <= 20000, "a rate in (0, 20000] frames/s"),
    "slew": (lambda x: x > 0, "a slew rate > 0 in the signal's unit per second"),
}
_PARAMS = {"corrupt-crc": {"mask"}, "flip-bits": {"bits", "seed"}, "stuck": {"value"}, "noise": {"sigma", "seed"},
           "offset": {"offset", "slew"}, "delay": {"delay"}, "babble": {"rate"}}


@dataclass(frozen=True, eq=False)
class Fault:
    """One fault, parsed and checked against the DBC (compared and hashed by identity)."""

    kind: str
    target: str
    start_s: float = 0.0
    duration_s: float = math.inf
    params: Mapping[str, float] = field(default_factory=dict)
    spec: str = ""

    @property
    def message(self) -> str:
        return self.target.split(".")[0]

    @property
    def signal(self) -> str | None:
        return self.target.split(".")[1] if "." in self.target else None

    def offset_at(self, t: float) -> float:
        """An ``offset`` fault's offset at sim time ``t``: ``offset`` at once, or ramped in from the start at
        ``slew`` (signal units/s)."""
        off = self.params.get("offset", 1.0)
        slew = self.params.get("slew")
        return off if slew is None else math.copysign(min(abs(off), slew * max(0.0, t - self.start_s)), off)

    def active(self, t: float) -> bool:
        """Active over [start, start + duration) of sim time ``t``, s (with a half-tick margin)."""
        return self.start_s - 1e-9 <= t < self.start_s + self.duration_s - 1e-9


def parse_fault(spec: str, codec: Codec, where: str = "--fault") -> Fault:
    """Parse ``KIND:TARGET[@START[+DURATION]][,KEY=VALUE...]``.

    :raises ConfigError: naming the spec and what was expected.
    """
    def bad(why: str) -> ConfigError:
        return ConfigError(f"{where} {spec!r}: {why} (syntax KIND:TARGET[@START[+DURATION]][,KEY=VALUE...], "
                           f"kinds {', '.join(KINDS)}; see --help)")

    head, *opts = spec.strip().split(",")
    kind, sep, rest = head.partition(":")
    if kind not in KINDS:
        raise bad(f"unknown fault kind {kind!r}")
    if not sep or not rest:
        raise bad("missing target")
    target, _, when = rest.partition("@")
    start, duration = 0.0, math.inf
    try:
        if when:
            s, plus, d = when.partition("+")
            start = float(s)
            duration = float(d) if plus else math.inf
    except ValueError:
        raise bad(f"time {when!r} is not START or START+DURATION in seconds") from None
    if not (math.isfinite(start) and start >= 0 and duration > 0):
        raise bad("START must be >= 0 s and DURATION > 0 s")
    params: dict[str, float] = {}
    for opt in opts:
        key, eq, value = opt.partition("=")
        if not eq or key not in _PARAMS.get(kind, set()):
            raise bad(f"unknown option {opt!r} for {kind} (expected {', '.join(sorted(_PARAMS.get(kind, ()))) or 'none'})")
        try:
            params[key] = float(int(value, 0)) if key in ("mask", "bits", "seed") else float(value)
        except ValueError:
            raise bad(f"option {key} needs a number, got {value!r}") from None
        ok, expected = _OPTION_RANGES.get(key, (math.isfinite, "a finite number"))
        if not (math.isfinite(params[key]) and ok(params[key])):
            raise bad(f"option {key}={value}: expected {expected}")
    if kind == "die":
        if target not in NODE_OF:
            raise bad(f"unknown node {target!r} (expected one of {', '.join(NODE_OF)})")
    elif kind == "babble":
        try:
            fid = int(target, 0)
        except ValueError:
            raise bad(f"babble needs a CAN id like 0x001, got {target!r}") from None
        if not 0 <= fid <= 0x7FF:
            raise bad("babble id must be an 11-bit id (0x000..0x7FF)")
        if not 0 < params.get("rate", 2000.0) <= 20000:
            raise bad("babble rate must be in (0, 20000] frames/s")
    else:
        msg, _, sig = target.partition(".")
        spec_ = codec.by_name.get(msg)
        if spec_ is None:
            raise bad(f"unknown message {msg!r}")
        if spec_.sender not in NODE_OF.values():
            raise bad(f"{msg} is sent by {spec_.sender}, not by an emulator (faults are injected in the emulators)")
        if kind in ("stuck", "noise", "offset"):
            if sig not in spec_.payload:
                raise bad(f"{kind} needs MESSAGE.SIGNAL with a payload signal of {msg} ({', '.join(spec_.payload)})")
        elif sig:
            raise bad(f"{kind} takes a message, not a signal")
        if kind in ("freeze-counter", "corrupt-crc", "flip-bits") and spec_.data_id is None:
            raise bad(f"{msg} has no E2E protection")
    return Fault(kind, target, start, duration, params, spec)


def parse_faults(specs: Iterable[str], codec: Codec, where: str = "--fault") -> list[Fault]:
    return [parse_fault(s, codec, where) for s in specs]


def check_within_run(faults: Iterable[Fault], duration_s: float, run: str) -> None:
    """Refuse a fault that starts at or after the end of a run: it would never act.

    :raises ConfigError: naming the fault and the run's length.
    """
    for f in faults:
        if f.start_s >= duration_s:
            raise ConfigError(f"--fault {f.spec!r}: starts at {f.start_s:g} s, at or after the end of the {run} run "
                              f"({duration_s:g} s): it would never act")


class FaultInjector:
    """The faults acting on one emulated node's transmissions (:meth:`BusNode.send` calls it)."""

    def __init__(self, node_name: str, faults: Iterable[Fault], codec: Codec) -> None:
        self.node_name = node_name
        self.codec = codec
        self.faults = [f for f in faults if (f.kind == "die" and NODE_OF[f.target] == node_name)
                       or (f.kind not in ("die", "babble") and codec.by_name[f.message].sender == node_name)]
        self._by_message: dict[str, list[Fault]] = {}
        for f in self.faults:
            if f.kind != "die":
                self._by_message.setdefault(f.message, []).append(f)
        self._dies = [f for f in self.faults if f.kind == "die"]
        self._frozen: dict[Fault, int] = {}
        self._stuck: dict[Fault, float] = {}
        self._rng = {f: random.Random(int(f.params.get("seed", 0))) for f in self.faults}
        self._delayed: list[tuple[float, int, bytes]] = []
        self.injected = 0
        #: the values of each message as the faults made them at its last faulty transmission, with its time
        self._sent: dict[str, tuple[float, Mapping[str, float]]] = {}

    def sent_values(self, name: str, values: Mapping[str, float], t: float) -> Mapping[str, float]:
        """The signals of ``name`` as they went out at ``t``: ``values`` as the active faults changed them
        (a stuck fault bit: the node's own diagnosis failing, which sets its DTC), else ``values``."""
        last = self._sent.get(name)
        return last[1] if last is not None and last[0] == t else values

    def dead(self, t: float) -> bool:
        return any(f.active(t) for f in self._dies)

    def silenced(self, message: str, t: float) -> bool:
        """The message will not be taken in this tick: dropped, delayed, its sender dead, or corrupted so
        that its receivers' E2E check rejects it (a wrong CRC, flipped bits, a frozen counter after its
        first frame). Lockstep then waits for no answer to it (a rejected trigger steps nobody; its
        receiver steps on the next tick's fallback, :mod:`tcu.bus_io`)."""
        if self.dead(t):
            return True
        for f in self._by_message.get(message, ()):
            if f.active(t) and (f.kind in ("drop", "delay", "corrupt-crc", "flip-bits")
                                or (f.kind == "freeze-counter" and f in self._frozen)):
                return True
        return False

    def frames(self, tx: Transmitter, name: str, values: Mapping[str, float], t: float) -> list[tuple[int, bytes]]:
        """What goes on the bus for one transmission of ``name`` at sim time ``t``: 0, 1 or more frames."""
        out = self._release(t)
        if self.dead(t):
            self.injected += 1
            return out
        active = [f for f in self._by_message.get(name, ()) if f.active(t)]
        if not active:
            for f in self._by_message.get(name, ()):
                self._frozen.pop(f, None)
                self._stuck.pop(f, None)
            out.append(tx.encode(name, values))
            return out
        self.injected += 1
        values = dict(values)
        for f in active:
            sig = f.signal
            if sig is None:  # a fault of the whole frame (drop, delay, E2E): below
                continue
            if f.kind == "stuck":
                values[sig] = self._stuck.setdefault(f, f.params.get("value", values[sig]))
            elif f.kind == "noise":
                values[sig] = values[sig] + self._rng[f].gauss(0.0, f.params.get("sigma", 1.0))
            elif f.kind == "offset":
                values[sig] = values[sig] + f.offset_at(t)
        self._sent[name] = (t, values)
        if any(f.kind == "drop" for f in active):
            tx.encode(name, values)  # the counter (and freshness) still advance: a lost frame, not a paused sender
            return out
        # E2E faults act on the authentic PDU: SecOC then authenticates what the faulty sender produced
        fid, data = tx.encode_pdu(name, values)
        for f in active:
            if f.kind == "freeze-counter":
                counter = self._frozen.setdefault(f, (data[1] & 0xF))
                data = self.codec.encode(name, values, counter, strict=False)
            elif f.kind == "corrupt-crc":
                data = bytes([data[0] ^ (int(f.params.get("mask", 0xFF)) & 0xFF)]) + data[1:]
            elif f.kind == "flip-bits":
                b = bytearray(data)
                for _ in range(int(f.params.get("bits", 1))):
                    bit = self._rng[f].randrange(8, 8 * len(b))  # payload and counter, not the CRC byte
                    b[bit // 8] ^= 1 << (bit % 8)
                data = bytes(b)
        data = tx.secure(name, data)
        delay = max((f.params.get("delay", 0.03) for f in active if f.kind == "delay"), default=0.0)
        if delay > 0:
            self._delayed.append((t + delay, fid, data))
            return out
        out.append((fid, data))
        return out

    def _release(self, t: float) -> list[tuple[int, bytes]]:
        due = [(fid, d) for (td, fid, d) in self._delayed if td <= t + 1e-9]
        if due:
            self._delayed = [x for x in self._delayed if x[0] > t + 1e-9]
        return due


class Babbler(BusNode):
    """A babbling node: floods the bus with one high-priority id while its faults are active."""

    def __init__(self, bus: can.BusABC, codec: Codec, faults: Iterable[Fault], clock) -> None:
        super().__init__("BABBLER", bus, codec, rx_names=(), tx_names=())
        self.babble = [f for f in faults if f.kind == "babble"]
        self.clock = clock
        self.dt = codec.tick_s  # one burst a tick
        self.sent = 0
        self._carry = {f: 0.0 for f in self.babble}
        self._rng = random.Random(0)
        self._last_t: float | None = None

    def poll(self) -> int:  # lockstep: polled between the nodes; sends each tick's share once
        t = round(self.clock(), 9)
        if t != self._last_t:
            self._last_t = self.now = t
            self._burst(t)
        return 0

    def task(self, dt: float, now: float) -> None:  # real time: once per tick, whether polled or not
        now = round(now, 9)
        if now != self._last_t:
            self._last_t = self.now = now
            self._burst(now)

    def _burst(self, t: float) -> None:
        for f in self.babble:
            if not f.active(t):
                continue
            self._carry[f] += f.params.get("rate", 2000.0) * self.dt
            n, self._carry[f] = int(self._carry[f]), self._carry[f] % 1.0
            fid = int(f.target, 0)
            for _ in range(n):
                self.bus.send(can.Message(arbitration_id=fid, data=self._rng.randbytes(8), is_extended_id=False,
                                          timestamp=t))
                self.sent += 1
