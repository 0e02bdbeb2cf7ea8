"""Encode and check frames of the communication matrix, with AUTOSAR E2E profile 2.

Everything here is driven by the DBC: ids, lengths, scaling, ranges, cycle times and
the E2E data id (message attribute ``E2EDataID``). Protected messages carry the
signals ``CRC`` (byte 0, CRC8H2F over bytes 1..7 then the data id, as
``cantools.autosar.end_to_end`` profile 2 computes it) and ``AliveCounter``
(low nibble of byte 1). A message without ``E2EDataID`` (``HIL_Sync``) is unprotected.

The CRC is cantools' profile 2 CRC (:func:`profile2_crc`), computed a byte at a time from a
256-entry table that cantools' own ``compute_profile2_crc`` fills once, instead of its bit loop
(crccheck) on every frame: 0.3 µs instead of 5 µs a frame, which was 17 % of the in-process loop
(``benchmarks/bench_loop.py``). ``tests/test_e2e.py`` checks it against cantools for random frames.
Encoding and decoding use cantools' compiled layout of each message directly (:class:`_Layout`: its
``bitstruct`` formats and conversions, without ``Message.encode``'s per-call Python), and a frame that
reaches several receivers of one codec is checked for its CRC and decoded once (and the payload the codec
encoded itself, the sender's in one process, is known to have its CRC right: :attr:`Codec.encoded`).

* :class:`Transmitter` fills in the counter and the CRC last (opendbc's packer order), then, for a
  secured message with SecOC on, the node's :class:`dbc.secoc.SecOC` layer appends its freshness
  value and authenticator (E2E underneath SecOC, as AUTOSAR stacks them).
  A value it cannot send as it is becomes, by the DBC (:class:`EncodeRule`): the signal's
  ``SafeValue`` (a signal attribute: every command the TCU sends has one, e.g. 9.5 mm, a
  released clutch, for ``ThrowoutPosRequest``) when it is NaN, infinite or out of range;
  without a ``SafeValue``, a NaN or an infinity becomes a raw pattern outside the range, which
  every receiver rejects (the frame counts as invalid instead of carrying a made-up number),
  and a finite value out of range is clipped (a sensor at its end of scale). Never the
  range's low end for a NaN: 0 mm would be a fully engaged clutch.
* :class:`Receiver` checks a received frame as a whole (length and frame format, re-send, SecOC,
  CRC, counter, range) and either returns all of its signals or nothing: a message is never
  half-updated. Rejected frames are counted by kind in :class:`RxCounters`.

A secured message (DBC attribute ``SecOCDataID``) is, on the wire, a CAN FD frame of its DBC length
(the authentic PDU and the SecOC trailer) with SecOC on, and its authentic PDU alone, a classic
frame of ``SecOCPayloadLength`` bytes, with SecOC off: :attr:`MessageSpec.message` is the authentic
PDU's cantools message either way, so encoding and decoding never see the trailer.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping

import cantools
from cantools.autosar.end_to_end import compute_profile2_crc
from cantools.database.conversion import (IdentityConversion, LinearConversion, LinearIntegerConversion,
                                          NamedSignalConversion)

from . import DBC_PATH
from .config import ConfigError, MissingFile, read_text
from .secoc import SECOC_SIGNALS, SecOC, SecOCSpec, management_role, secoc_spec

__all__ = [
    "load_database", "DbcError", "MessageSpec", "EncodeRule", "Codec", "Transmitter", "Receiver", "RxCounters",
    "E2E_SIGNALS", "MAX_COUNTER_DELTA", "SAFE_VALUE", "profile2_crc", "REJECT_KINDS",
]

E2E_SIGNALS = ("CRC", "AliveCounter")
#: the largest DBC the programs read, bytes: a whole car's matrix runs to a few MB, more than a parameter file
MAX_DBC_BYTES = 16 << 20
#: A counter step of 2..MAX_COUNTER_DELTA means frames were lost but this one is
#: accepted (AUTOSAR profile 2 "MaxDeltaCounter"); a larger jump is rejected.
MAX_COUNTER_DELTA = 3
#: the DBC signal attribute (``BA_DEF_ SG_``, FLOAT, physical units) of the value a transmitter
#: sends in place of a NaN, infinite or out-of-range one
SAFE_VALUE = "SafeValue"

#: CRC8H2F (polynomial 0x2F) of each byte value with initial value 0 and no final xor. From cantools:
#: the profile 2 CRC of payload ``00 FF`` with data id d is ``T[T[0xFF ^ 0xFF] ^ d] ^ 0xFF = T[d] ^ 0xFF``.
def _crc8h2f(d: int) -> int:
    crc = compute_profile2_crc(b"\x00\xff", d)
    assert crc is not None  # cantools gives None only for a payload shorter than 2 bytes
    return crc ^ 0xFF


_CRC8H2F_TABLE = bytes(_crc8h2f(d) for d in range(256))


def profile2_crc(payload: bytes | bytearray, data_id: int, _table: bytes = _CRC8H2F_TABLE) -> int:
    """AUTOSAR E2E profile 2 CRC of a frame, as ``cantools.autosar.end_to_end.compute_profile2_crc``.

    CRC-8/AUTOSAR (CRC8H2F: polynomial 0x2F, initial value and final xor 0xFF) over
    ``payload[1:]`` followed by the one-byte ``data_id``; byte 0 is where the CRC goes.
    """
    crc = 0xFF
    for b in payload[1:]:
        crc = _table[crc ^ b]
    return _table[crc ^ data_id] ^ 0xFF


class DbcError(ConfigError):
    """The DBC file is missing, unreadable, not a valid DBC or breaks a rule of the matrix; the
    message names the file (command lines turn it into exit status 2, like any ConfigError)."""


@functools.cache
def load_database(path: str | None = None) -> cantools.database.can.Database:
    """Load (once) the project's DBC, strictly: overlapping or oversized signals raise.

    :raises DbcError: naming the file, when it is missing, unreadable or not a valid DBC.
    """
    path = str(path or DBC_PATH)
    try:  # read as cantools' load_file would (cp1252, a DBC's usual encoding), but only a regular file, bounded
        text = read_text(path, encoding="cp1252", limit=MAX_DBC_BYTES)
    except MissingFile:
        raise DbcError(f"{path}: DBC file not found") from None
    except ConfigError as exc:
        raise DbcError(str(exc)) from None
    try:
        db = cantools.database.load_string(text, database_format="dbc", strict=True)
    except Exception as exc:  # cantools raises ParseError, UnsupportedDatabaseFormatError, Error, ValueError...
        reason = " ".join(str(exc).split())[:300] or type(exc).__name__
        raise DbcError(f"{path}: not a valid DBC file ({reason})") from None
    assert isinstance(db, cantools.database.can.Database)  # the "dbc" format is a CAN database, never a diagnostic one
    return db


@dataclass(frozen=True, slots=True)
class EncodeRule:
    """How a transmitter sends one signal's value (module docstring): in ``[low, high]`` as it is;
    within half a resolution step outside, at the nearest end (rounding); else ``safe`` (the
    ``SafeValue``) when there is one, else ``invalid`` for a NaN or an infinity (a raw pattern
    outside the range, or None when the bits have none) and the nearest end for a finite value."""

    low: float
    high: float
    low_tol: float
    high_tol: float
    safe: float | None
    invalid: float | None

    def apply(self, v: float) -> float:
        """The value to encode for ``v``."""
        if self.low <= v <= self.high:
            return v
        if self.low_tol <= v <= self.high_tol:
            return self.low if v < self.low else self.high
        if self.safe is not None:
            return self.safe
        if math.isfinite(v):
            return self.low if v < self.low else self.high
        return self.invalid if self.invalid is not None else self.low


def _out_of_range_raw(sig, low: float, high: float) -> float | None:
    """The physical value of the raw pattern of ``sig`` farthest beyond its range ``[low, high]`` (all ones,
    or the most negative for a signed signal), or None when every raw pattern is within the range."""
    n = sig.length
    for raw in ((2 ** (n - 1) - 1, -(2 ** (n - 1))) if sig.is_signed else (2 ** n - 1, 0)):
        v = raw * sig.scale + sig.offset
        if not low - 0.5 * sig.scale <= v <= high + 0.5 * sig.scale:
            return v
    return None


#: the compiled code of :class:`_Layout`'s encode and decode functions, by their text: compiling costs ~0.2 ms a
#: message, 8x the rest of a ``Codec()``, and every run builds one of the same DBC
_COMPILED: dict[str, Any] = {}
_COMPILED_MAX = 4096


class _Layout:
    """One message's bit layout, compiled once: the encode and decode of its cantools ``Message`` without
    cantools' per-frame Python (argument checks, a conversion object's method per signal, two dicts):
    cantools' own compiled ``bitstruct`` formats and the numbers of each signal's conversion, so every
    frame is the same bytes and every value the same number (``tests/test_codec_layout.py`` checks both
    against cantools on random frames of every message). :meth:`of` gives None for a message it does not
    cover (multiplexed, or a cantools without the compiled formats), which then goes through cantools.
    """

    __slots__ = ("length", "big", "little", "enc", "dec", "frame", "encode_frame", "decode")

    def __init__(self, message) -> None:
        codecs = message._codecs  # cantools' compiled codec (private): its formats are what Message.encode packs
        formats = codecs["formats"]
        self.length = message.length
        orders = {sig.byte_order for sig in codecs["signals"]}
        self.big = formats.big_endian if "big_endian" in orders else None
        self.little = formats.little_endian if "little_endian" in orders else None
        #: (name, kind, scale, offset, is_float, numeric_scaled_to_raw): kind 0 identity, 1 linear, 2 other
        self.enc: list[tuple[str, int, float, float, bool, Callable[[float], float]]] = []
        #: (name, identity, scale, offset): raw_to_scaled(raw, decode_choices=False), inlined
        self.dec: list[tuple[str, bool, float, float]] = []
        for sig in codecs["signals"]:
            conv = sig.conversion
            kind = 0 if type(conv) is IdentityConversion else 1 if type(conv) is LinearConversion else 2
            self.enc.append((sig.name, kind, conv.scale, conv.offset, conv.is_float, conv.numeric_scaled_to_raw))
            base = conv._conversion if type(conv) is NamedSignalConversion else conv  # choices not decoded
            if type(base) is IdentityConversion:
                self.dec.append((sig.name, True, 1, 0))
            elif type(base) in (LinearConversion, LinearIntegerConversion):
                self.dec.append((sig.name, False, base.scale, base.offset))
            else:
                raise TypeError(f"{type(base).__name__}: not a conversion of cantools 45")
        #: :attr:`enc` with each signal's role (0 payload, 1 CRC, 2 alive counter) and EncodeRule: :meth:`bind`
        self.frame: list[tuple] = []
        #: ``decode(data)``: ``Message.decode_simple(data, decode_choices=False, scaling=True)`` of a frame of the
        #: message's length (raises as cantools on one it cannot unpack: ValueError for another length)
        self.decode = self._compile_decode()
        self.bind({}, False)

    def bind(self, rules: Mapping[str, "EncodeRule"], e2e: bool) -> None:
        """The transmit rules of each payload signal and, with ``e2e``, the E2E signals, for :attr:`encode_frame`:
        ``encode_frame(values, counter)`` is ``Message.encode(scaling=True, strict=False)`` of ``values``, each
        through its :class:`EncodeRule`, with CRC 0 and the alive counter ``counter`` (0..15) where E2E:
        :meth:`Codec.encode` with ``strict=False`` in one pass over the signals. None for a value cantools takes
        as something other than a number (a choice name): the caller asks cantools then; a missing one: KeyError."""
        role = {"CRC": 1, "AliveCounter": 2} if e2e else {}
        self.frame = [(role.get(e[0], 0), rules.get(e[0]), *e) for e in self.enc]
        self.encode_frame = self._compile_encode()

    # The encode and decode of a frame are compiled for each message (as dataclasses and namedtuple compile their
    # methods): unrolled over its signals, each signal's constants bound by name, no loop over (role, rule, name,
    # kind, ...) tuples a signal a frame; every value the same number and every frame the same bytes as cantools'
    # (``tests/test_codec_layout.py``, on random frames of every message).
    def _compile(self, name: str, args: str, body: list[str], env: dict[str, Any]) -> Any:
        env = {"isinstance": isinstance, "round": round, "int": int, "float": float, "ValueError": ValueError,
               "big": self.big, "little": self.little, "length": self.length, **env}
        code = "\n".join([f"def {name}({args}):", *("    " + line for line in body)])
        compiled = _COMPILED.get(code)  # the same text: compiled once (a Codec() a run), its constants this layout's
        if compiled is None:
            if len(_COMPILED) >= _COMPILED_MAX:
                _COMPILED.clear()
            compiled = _COMPILED[code] = compile(code, f"<dbc.codec._Layout.{name}>", "exec")
        exec(compiled, env)  # noqa: S102 - our own text, no input
        return env[name]

    def _pack(self) -> list[str]:
        """The lines that pack the dict ``raw`` into the frame's bytes (:meth:`_encode_frame`'s end)."""
        out = ["packed = 0"]
        if self.big is not None:
            out.append('packed = int.from_bytes(big.pack(raw), "big")')
        if self.little is not None:
            out.append('packed |= int.from_bytes(little.pack(raw), "little")')
        return [*out, 'return packed.to_bytes(length, "big")']

    def _compile_encode(self) -> Any:
        body, env = [], {}
        for i, (role, rule, name, kind, scale, offset, is_float, to_raw) in enumerate(self.frame):
            env.update({f"rule{i}": rule, f"s{i}": scale, f"o{i}": offset, f"f{i}": to_raw})
            if role:
                body.append("v = 0" if role == 1 else "v = counter")
            else:
                body.append(f"v = values[{name!r}]")
                if rule is not None:
                    env.update({f"lo{i}": rule.low, f"hi{i}": rule.high})
                    body.append(f"if not lo{i} <= v <= hi{i}: v = rule{i}.apply(v)")
            body.append("if not isinstance(v, (int, float)): return None")
            expr = ("v" if kind == 0 else f"(v - o{i}) / s{i}" if kind == 1 else f"f{i}(v)")
            body.append(f"x{i} = {expr if is_float or kind == 2 else f'round({expr})'}")
        body.append("raw = {" + ", ".join(f"{e[2]!r}: x{i}" for i, e in enumerate(self.frame)) + "}")
        return self._compile("encode_frame", "values, counter", body + self._pack(), env)

    def _compile_decode(self) -> Any:
        body = ['if len(data) != length: raise ValueError(f"{len(data)} bytes where {length} were expected")']
        if self.big is None and self.little is None:  # a message without signals (as cantools decodes it)
            body.append("raw = {}")
        else:
            body.append("raw = little.unpack(data[::-1])" if self.big is None else "raw = big.unpack(data)"
                        if self.little is None else "raw = {**big.unpack(data), **little.unpack(data[::-1])}")
        env = {}
        items = []
        for i, (name, ident, scale, offset) in enumerate(self.dec):
            env.update({f"s{i}": scale, f"o{i}": offset})
            items.append(f"{name!r}: raw[{name!r}]" if ident else f"{name!r}: raw[{name!r}] * s{i} + o{i}")
        body.append("return {" + ", ".join(items) + "}")
        return self._compile("decode", "data", body, env)

    @classmethod
    def of(cls, message) -> "_Layout | None":
        try:
            if message._codecs["multiplexers"] or message.is_container:
                return None
            return cls(message)
        except (AttributeError, KeyError, TypeError):  # another cantools: its own encode and decode then
            return None


@dataclass(frozen=True)
class MessageSpec:
    """What a node needs to know of one message, precomputed from the DBC."""

    name: str
    frame_id: int
    length: int
    sender: str
    receivers: frozenset[str]
    cycle_time_s: float
    #: a receiver counts the message lost after this long without a valid frame, s
    #: (``RxTimeoutCycles`` cycles, default 3, of ``GenMsgCycleTime``)
    timeout_s: float
    data_id: int | None
    payload: tuple[str, ...]
    limits: Mapping[str, tuple[float, float]]
    resolution: Mapping[str, float]
    message: Any = field(repr=False, compare=False)
    #: (signal, low, high) with half a resolution step of tolerance: the receive range check
    accept: tuple[tuple[str, float, float], ...] = field(default=(), repr=False, compare=False)
    #: the ``SafeValue`` of each signal that has one
    safe: Mapping[str, float] = field(default_factory=dict, compare=False)
    #: profile 2's DataIDList: the data id the CRC covers for each alive counter value 0..15
    #: (``E2EDataIDList``; the shipped matrix repeats ``E2EDataID`` 16 times)
    data_ids: tuple[int, ...] = field(default=(), repr=False, compare=False)
    #: how a transmitter sends each payload signal (:class:`EncodeRule`)
    rules: Mapping[str, EncodeRule] = field(default_factory=dict, repr=False, compare=False)
    #: CAN FD in the DBC (``VFrameFormat``), with bit-rate switch (``CANFD_BRS``)
    is_fd: bool = False
    brs: bool = False
    #: SecOC parameters of a secured message, else ``None``
    secoc: SecOCSpec | None = None
    #: ``"Challenge"``/``"FvSync"`` for the SecOC management messages (not the application's), else ``None``
    management: str | None = None
    #: the compiled layout of :attr:`message` (:class:`_Layout`), None where cantools encodes and decodes
    layout: Any = field(default=None, repr=False, compare=False)
    #: ``"Request"``/``"Functional"``/``"Response"`` for the diagnostic messages (UDS on ISO-TP: DBC attributes
    #: ``DiagRequest``, ``DiagAddressing``, ``DiagResponse``; event-triggered, no E2E, no SecOC, not the
    #: application's), else ``None``
    diag: str | None = None

    def wire(self, secoc: bool) -> tuple[int, bool]:
        """``(length, is_fd)`` of this message's frames on a bus with SecOC on or off."""
        if self.secoc is not None and not secoc:
            return self.secoc.payload_length, False
        return self.length, self.is_fd


def _data_id_list(path, message, data_id: int) -> tuple[int, ...]:
    """AUTOSAR E2E profile 2's DataIDList of ``message``: its ``E2EDataIDList`` attribute (16 data ids,
    comma-separated, one per alive counter value) or, without one, ``E2EDataID`` for every counter.

    :raises DbcError: for a list that is not 16 integers 0..255.
    """
    attr = message.dbc.attributes.get("E2EDataIDList") if message.dbc else None
    text = str(attr.value).strip() if attr is not None else ""
    if not text:
        return (data_id,) * 16
    try:
        ids = tuple(int(x, 0) for x in text.split(","))
    except ValueError:
        ids = ()
    if len(ids) != 16 or not all(0 <= i <= 255 for i in ids):
        raise DbcError(f"{path}: {message.name}: E2EDataIDList {text!r}: expected 16 data ids 0..255, one per alive "
                       f"counter value, comma-separated")
    return ids


def _diag_role(message) -> str | None:
    """``"Request"`` (physical), ``"Functional"`` (a request to every ECU, ``DiagAddressing`` Functional) or
    ``"Response"`` for a message with the DBC attribute ``DiagRequest``/``DiagResponse`` set, else None."""
    attrs = message.dbc.attributes if message.dbc else {}
    for role in ("Request", "Response"):
        a = attrs.get(f"Diag{role}")
        if a is not None and str(a.value) in ("1", "Yes"):
            addressing = attrs.get("DiagAddressing")
            return "Functional" if role == "Request" and addressing is not None and str(addressing.value) in (
                "1", "Functional") else role
    return None

class Codec:
    """The communication matrix as :class:`MessageSpec` by name and by id."""

    def __init__(self, path: str | None = None) -> None:
        """:raises DbcError: the file is missing, unreadable, not a DBC, or breaks a rule of the matrix
        (:meth:`_check_matrix`)."""
        self.path = str(path or DBC_PATH)
        self.db = load_database(path)
        self.by_name: dict[str, MessageSpec] = {}
        self.by_id: dict[int, MessageSpec] = {}
        #: frame id -> (payload, decoded signals, within range) of the last frame a Receiver decoded (its E2E
        #: CRC had passed: a receiver that gets the same payload skips the CRC and the decode)
        self.decoded: dict[int, tuple[bytes, dict[str, float], bool]] = {}
        #: frame id -> the last E2E-protected payload :meth:`encode` made (its CRC over the data id of the alive
        #: counter where a receiver reads it, byte 1's low nibble): a receiver of this codec that gets the very
        #: same payload knows its CRC right without working it out again (in one process: the sender's frame)
        self.encoded: dict[int, bytes] = {}
        self._tick_ms: int | None = None
        defaults = self.db.dbc.attribute_definitions if self.db.dbc else {}
        default_def = defaults.get("RxTimeoutCycles")  # BA_DEF_ may come without a BA_DEF_DEF_ default
        default_cycles = 3 if default_def is None or default_def.default_value is None else int(default_def.default_value)
        for m in self.db.messages:
            attr = m.dbc.attributes.get("E2EDataID") if m.dbc else None
            cycles_attr = m.dbc.attributes.get("RxTimeoutCycles") if m.dbc else None
            cycles = int(cycles_attr.value) if cycles_attr is not None else default_cycles
            receivers = frozenset(r for s in m.signals for r in s.receivers)
            try:
                sec = secoc_spec(m, defaults)
            except ValueError as exc:
                raise DbcError(f"{self.path}: {exc}") from None
            brs = m.dbc.attributes.get("CANFD_BRS") if m.dbc else None
            full = m
            if sec is not None:  # the authentic PDU: the message without its SecOC trailer
                m = cantools.database.can.Message(
                    frame_id=m.frame_id, name=m.name, length=sec.payload_length,
                    signals=[s for s in m.signals if s.name not in SECOC_SIGNALS], senders=m.senders,
                    cycle_time=m.cycle_time, dbc_specifics=m.dbc, strict=True)
            limits: dict[str, tuple[float, float]] = {}
            for s in m.signals:
                if s.minimum is None or s.maximum is None:
                    raise DbcError(f"{self.path}: {m.name}.{s.name}: expected a range [min|max] (cantools reads "
                                   f"[0|0] as none); every signal is range-checked")
                limits[s.name] = (float(s.minimum), float(s.maximum))
            safe = {}
            for s in m.signals:
                a = s.dbc.attributes.get(SAFE_VALUE) if s.dbc else None
                if a is not None:
                    v = float(a.value)
                    lo, hi = limits[s.name]
                    if not (math.isfinite(v) and lo <= v <= hi):
                        raise DbcError(f"{self.path}: {m.name}.{s.name}: {SAFE_VALUE} {v:g} is outside the "
                                       f"signal's range [{lo:g}, {hi:g}]")
                    safe[s.name] = v
            spec = MessageSpec(
                name=m.name,
                frame_id=m.frame_id,
                length=full.length,
                sender=m.senders[0] if m.senders else "",  # a tester's request: sent from outside the matrix
                receivers=receivers,
                cycle_time_s=(m.cycle_time or 0) / 1000.0,
                timeout_s=cycles * (m.cycle_time or 0) / 1000.0,
                data_id=None if attr is None else int(attr.value),
                data_ids=() if attr is None else _data_id_list(self.path, m, int(attr.value)),
                payload=tuple(s.name for s in m.signals if s.name not in E2E_SIGNALS),
                limits=limits,
                resolution={s.name: float(s.scale) for s in m.signals},
                message=m,
                accept=tuple((s.name, limits[s.name][0] - 0.5 * float(s.scale), limits[s.name][1] + 0.5 * float(s.scale))
                             for s in m.signals),
                safe=safe,
                rules={s.name: EncodeRule(*limits[s.name], limits[s.name][0] - 0.5 * float(s.scale),
                                          limits[s.name][1] + 0.5 * float(s.scale), safe.get(s.name),
                                          _out_of_range_raw(s, *limits[s.name]))
                       for s in m.signals if s.name not in E2E_SIGNALS},
                is_fd=full.is_fd,
                brs=full.is_fd and (brs is None or str(brs.value) not in ("0", "False")),
                secoc=sec,
                management=management_role(full, defaults),
                layout=_Layout.of(m),
                diag=_diag_role(full),
            )
            if spec.layout is not None:
                spec.layout.bind(spec.rules, spec.data_id is not None)
            self.by_name[m.name] = spec
            self.by_id[m.frame_id] = spec
        self._check_matrix()

    def _check_matrix(self) -> None:
        """The rules every node relies on (DESIGN.md section 3), so a DBC that parses but breaks them is
        refused at load, naming the file, and not met as an exception mid-run: every message has a
        cycle time (but SecOC's management messages, sent when a node joins, and the diagnostic ones, which
        carry neither a cycle time, E2E nor SecOC), every node (``BU_``) sends with one cycle time (its task
        period); a message carries ``CRC`` and ``AliveCounter`` exactly when it has an ``E2EDataID``, unique
        over the matrix."""
        ids: dict[int, str] = {}
        for spec in self.by_name.values():
            where = f"{self.path}: {spec.name}"
            if spec.diag is not None:
                if spec.cycle_time_s > 0 or spec.data_id is not None or spec.secoc is not None or spec.management:
                    raise DbcError(f"{where}: a diagnostic message (Diag{spec.diag}): expected no GenMsgCycleTime, "
                                   f"no E2EDataID, no SecOCDataID (ISO-TP frames, event-triggered)")
                continue
            if spec.cycle_time_s <= 0 and spec.management is None:
                raise DbcError(f"{where}: expected a GenMsgCycleTime > 0 (every message is periodic)")
            names = {s.name for s in spec.message.signals}
            protected = set(E2E_SIGNALS) <= names
            if protected != (spec.data_id is not None) or (not protected and names & set(E2E_SIGNALS)):
                raise DbcError(f"{where}: expected both {' and '.join(E2E_SIGNALS)} signals and an E2EDataID, "
                               f"or none of them")
            if spec.data_id is not None:
                if spec.data_id in ids:
                    raise DbcError(f"{where}: E2EDataID {spec.data_id} already used by {ids[spec.data_id]}")
                ids[spec.data_id] = spec.name
        for node in {s.sender for s in self.by_name.values() if s.diag is None} | {n.name for n in self.db.nodes}:
            try:
                self.period_s(node)
            except ValueError as exc:
                raise DbcError(f"{self.path}: {exc} (every node of BU_ has a task period)") from None

    @property
    def tick_s(self) -> float:
        """The bench's clock, s: the greatest common divisor of every periodic message's cycle time
        (``GenMsgCycleTime``, whole ms), so that each message is due at a whole number of ticks
        (:meth:`every`). 10 ms on the shipped matrix, whose BMS_Status comes every 100 ms."""
        if self._tick_ms is None:
            self._tick_ms = math.gcd(*(round(s.cycle_time_s * 1000) for s in self.by_name.values()
                                       if s.cycle_time_s > 0))
        return self._tick_ms / 1000.0

    def every(self, name: str) -> int:
        """How many ticks (:attr:`tick_s`) apart ``name`` is sent: its cycle time over the tick."""
        return max(1, round(self.by_name[name].cycle_time_s / self.tick_s))

    def sent_by(self, node: str) -> list[MessageSpec]:
        """The messages ``node`` transmits, in id order (the application's: not SecOC management, not diagnostics)."""
        return sorted((s for s in self.by_name.values() if s.sender == node and s.management is None and s.diag is None),
                      key=lambda s: s.frame_id)

    def period_s(self, node: str) -> float:
        """The task period of ``node``: the greatest common divisor of the cycle times
        (``GenMsgCycleTime``) of the periodic messages it sends, s (a node whose messages come at
        several rates runs at the fastest's multiple that meets them all).

        :raises ValueError: when ``node`` sends no periodic message.
        """
        cycles = {round(s.cycle_time_s * 1000) for s in self.sent_by(node) if s.cycle_time_s > 0}
        if not cycles:
            raise ValueError(f"{node}: expected a GenMsgCycleTime > 0 on a message it sends, got none")
        return math.gcd(*cycles) / 1000.0

    def diagnostics(self, node: str) -> dict[str, MessageSpec]:
        """``node``'s diagnostic messages by role: ``"Request"`` (physical) and ``"Functional"`` it receives,
        ``"Response"`` it sends; empty for a node that answers no tester."""
        out: dict[str, MessageSpec] = {}
        for s in sorted(self.by_name.values(), key=lambda s: s.frame_id):
            if s.diag == "Response" and s.sender == node or s.diag in ("Request", "Functional") and node in s.receivers:
                out.setdefault(s.diag, s)
        return out

    def received_by(self, node: str) -> list[MessageSpec]:
        """The messages that list ``node`` as a receiver, in id order (the application's: not SecOC management,
        not diagnostics)."""
        return sorted((s for s in self.by_name.values()
                       if node in s.receivers and s.management is None and s.diag is None),
                      key=lambda s: s.frame_id)

    def encode(self, name: str, values: Mapping[str, float], counter: int = 0, strict: bool = True) -> bytes:
        """Encode ``values`` (the payload signals) with E2E counter and CRC.

        :param strict: refuse a value outside its DBC range (cantools ``EncodeError``);
            with ``strict=False`` each value goes through its signal's :class:`EncodeRule` first
            (a NaN, infinite or out-of-range command becomes its ``SafeValue``).
        :raises KeyError: unknown message.
        :raises cantools.database.EncodeError: a missing signal or, when strict, a value out of range.
        """
        spec = self.by_name[name]
        if not strict and spec.layout is not None:  # the nodes' path: rules, E2E and layout in one pass
            raw = spec.layout.encode_frame(values, counter & 0xF)
            if raw is not None:
                return raw if spec.data_id is None else self._protect(spec, raw, counter)
        if strict:
            data = dict(values)
        else:
            rules = spec.rules
            data = {}
            for sig, v in values.items():
                rule = rules.get(sig)
                data[sig] = v if rule is None or rule.low <= v <= rule.high else rule.apply(v)
        if spec.data_id is not None:
            data["CRC"] = 0
            data["AliveCounter"] = counter & 0xF
        raw = spec.message.encode(data, scaling=True, strict=strict)
        return raw if spec.data_id is None else self._protect(spec, raw, counter)

    def _protect(self, spec: MessageSpec, raw: bytes, counter: int) -> bytes:
        """``raw`` (CRC 0) with its E2E CRC over the data id of ``counter``, kept in :attr:`encoded` when the
        counter sits where receivers read it (byte 1's low nibble): their CRC is then this one."""
        raw = bytes((profile2_crc(raw, spec.data_ids[counter & 0xF]),)) + raw[1:]
        if raw[1] & 0xF == counter & 0xF:
            self.encoded[spec.frame_id] = raw
        return raw


class Transmitter:
    """Encodes the messages one node sends, keeping one alive counter per message.

    :param secoc: the node's SecOC layer, or ``None`` for a bus without SecOC (secured messages
        then go out as their authentic PDU alone).
    """

    def __init__(self, codec: Codec, names: Iterable[str], secoc: SecOC | None = None) -> None:
        self.codec = codec
        self.specs = {n: codec.by_name[n] for n in names}
        self.counters = dict.fromkeys(self.specs, 0)
        self.secoc = secoc
        #: messages this transmitter secures (SecOC on and the message has a SecOCDataID)
        self.secured = frozenset(n for n, sp in self.specs.items() if secoc is not None and sp.secoc is not None)

    def encode_pdu(self, name: str, values: Mapping[str, float]) -> tuple[int, bytes]:
        """``(frame_id, authentic PDU)`` of the next transmission of ``name``: each value through its
        signal's :class:`EncodeRule` (a NaN, infinite or out-of-range command becomes its DBC
        ``SafeValue``), the counter advanced by one (wraps at 16)."""
        spec = self.specs[name]
        counter = self.counters[name]
        self.counters[name] = (counter + 1) & 0xF
        return spec.frame_id, self.codec.encode(name, values, counter, strict=False)

    def secure(self, name: str, pdu: bytes) -> bytes:
        """The frame that carries the authentic PDU ``pdu`` of ``name`` (SecOC's trailer appended when secured)."""
        secoc = self.secoc
        return secoc.protect(name, pdu) if secoc is not None and name in self.secured else pdu

    def encode(self, name: str, values: Mapping[str, float]) -> tuple[int, bytes]:
        """Return ``(frame_id, data)`` for the next transmission of ``name`` (:meth:`encode_pdu`, then
        :meth:`secure`): a node never fails to transmit."""
        fid, pdu = self.encode_pdu(name, values)
        secoc = self.secoc
        return fid, (secoc.protect(name, pdu) if secoc is not None and name in self.secured else pdu)  # secure(), inline


#: why a received frame was dropped, the fields of :class:`RxCounters` that :attr:`RxCounters.invalid` sums
REJECT_KINDS = ("bad_id", "dlc", "fd", "undecodable", "unknown_id", "masquerade", "unsynced", "auth", "replay",
                "crc", "counter", "range", "tick")


@dataclass
class RxCounters:
    """Frames a node received, by outcome.

    ``ok``: valid and taken; ``lost``: frames missing in a counter gap; ``repeat``: the same bytes as the
    last valid frame of its message again (the lockstep master's re-send), dropped, not an error;
    ``secoc``: frames of SecOC's freshness protocol (challenges, authentic syncs) handled.
    Dropped for a reason (:data:`REJECT_KINDS`, summed by :attr:`invalid`): ``bad_id`` (an id out of
    its 11 or 29 bits), ``dlc`` (DLC and data disagree, a classic frame over 8 bytes, or not the
    message's length), ``fd`` (CAN FD where the matrix has a classic frame or the reverse, bit-rate
    switch or error state on a classic frame), ``undecodable`` (what the interface received could not
    be made a frame, e.g. a malformed ``udp_multicast`` datagram, or cantools could not decode it),
    ``unknown_id`` (no message of the matrix), ``masquerade`` (a frame on an id only this node sends,
    not sent by it, that its receivers would take: authentic and fresh, or without SecOC of the right
    format with a valid CRC and the alive counter after its own), ``unsynced`` (secured, but no freshness
    value known yet), ``auth`` (SecOC: forged, replayed, or another key), ``replay`` (SecOC: authentic but
    stale, a replayed freshness sync, challenge or announcement), ``crc`` and ``counter`` (E2E), ``range`` (a value outside its
    DBC range), ``tick`` (a lockstep ``HIL_Sync`` that does not advance the tick by one).
    """

    ok: int = 0
    lost: int = 0
    repeat: int = 0
    secoc: int = 0
    bad_id: int = 0
    dlc: int = 0
    fd: int = 0
    undecodable: int = 0
    unknown_id: int = 0
    masquerade: int = 0
    unsynced: int = 0
    auth: int = 0
    replay: int = 0
    crc: int = 0
    counter: int = 0
    range: int = 0
    tick: int = 0

    @property
    def invalid(self) -> int:
        """Frames dropped for any reason."""
        return sum(getattr(self, k) for k in REJECT_KINDS)

    def as_dict(self) -> dict[str, int]:
        return {k: getattr(self, k) for k in ("ok", "lost", "repeat", "secoc", *REJECT_KINDS)}

    def line(self) -> str:
        """``ok N, lost N, dropped: kind N, ...`` with the kinds that occurred (for the programs' summaries)."""
        dropped = ", ".join(f"{k.replace('_', ' ')} {getattr(self, k)}" for k in REJECT_KINDS if getattr(self, k))
        return (f"rx ok {self.ok}, lost {self.lost}, repeats {self.repeat}, dropped: " + (dropped or "none"))


class Receiver:
    """Checks the frames one node receives: length and format, re-send, SecOC, E2E CRC, alive
    counter, signal range.

    :meth:`check` returns the decoded signals of a valid frame, or ``None`` for a frame
    to drop; either way the outcome is counted in :attr:`counts` (and per message in
    :attr:`per_message`). It never raises, whatever the id, DLC or payload.

    :param secoc: the node's SecOC layer, or ``None`` on a bus without SecOC.
    """

    def __init__(self, codec: Codec, names: Iterable[str], max_delta: int = MAX_COUNTER_DELTA,
                 secoc: SecOC | None = None) -> None:
        self.codec = codec
        self.specs = {codec.by_name[n].frame_id: codec.by_name[n] for n in names}
        self.specs_by_name = {s.name: s for s in self.specs.values()}
        self.max_delta = max_delta
        self.secoc = secoc
        #: frame id -> (length, is_fd) on the wire, with this receiver's SecOC setting
        self.wire = {fid: s.wire(secoc is not None) for fid, s in self.specs.items()}
        self.last_counter: dict[str, int] = {}
        self.last_ok_t: dict[str, float] = {}
        #: the bytes of the last valid frame of each message (a re-send is the same bytes)
        self.last_frame: dict[str, bytes] = {}
        #: frames of each message that failed E2E (CRC, counter, range) since its last valid one: the sender's
        #: own frames gone bad. A frame of the wrong format or length, or that fails SecOC, is dropped and
        #: counted but not here: anyone on the bus can send one, and it says nothing of the sender (without
        #: SecOC a forged CRC cannot be told from the sender's, so E2E failures count whoever sent them)
        self.consecutive_bad: dict[str, int] = {s.name: 0 for s in self.specs.values()}
        self.counts = RxCounters()
        self.per_message = {s.name: RxCounters() for s in self.specs.values()}
        #: why the last frame :meth:`check` dropped was dropped (a :class:`RxCounters` field, or ``"repeat"``)
        self.rejected = ""
        #: the last decoded payload of each id, shared by the receivers of one codec: in one process a
        #: frame reaches several nodes, and decoding is a pure function of (id, payload)
        self._decoded = codec.decoded
        #: the last payload the codec encoded of each id (:attr:`Codec.encoded`): its CRC is known right
        self._encoded = codec.encoded
        #: frame id -> what :meth:`check` needs of it, looked up once a frame: (name, length, is_fd, the authentic
        #: PDU's length when this receiver verifies SecOC on it else 0, the E2E data id list or None, the
        #: range checks, the message's counters). Whether the id is received at all is :attr:`specs`'s
        self._plan = {fid: (sp.name, *self.wire[fid],
                            sp.secoc.payload_length if sp.secoc is not None and secoc is not None else 0,
                            sp.data_ids if sp.data_id is not None else None, sp.accept, self.per_message[sp.name])
                      for fid, sp in self.specs.items()}

    def timed_out(self, name: str, now: float) -> bool:
        """No valid ``name`` yet, or none for longer than its timeout (``now`` on the node's clock, s)."""
        last = self.last_ok_t.get(name)
        return last is None or now - last > self.specs_by_name[name].timeout_s + 1e-9

    def _reject(self, spec: MessageSpec, kind: str, bad: bool = True) -> None:
        """Count a dropped frame; ``bad``: it counts toward the message's failures in a row."""
        self.rejected = kind
        if bad:
            self.consecutive_bad[spec.name] += 1
        setattr(self.counts, kind, getattr(self.counts, kind) + 1)
        c = self.per_message[spec.name]
        setattr(c, kind, getattr(c, kind) + 1)

    def check(self, frame_id: int, data: bytes | bytearray, t: float = 0.0,
              is_fd: bool = False) -> tuple[str, dict[str, float]] | None:
        """Check one frame; return ``(message name, signals)`` or ``None`` to drop it."""
        spec = self.specs.get(frame_id)
        if spec is None:
            self.rejected = "unknown_id"
            self.counts.unknown_id += 1
            return None
        name, length, fd, secured, data_ids, accept, pm = self._plan[frame_id]
        if is_fd != fd:
            self._reject(spec, "fd", bad=False)
            return None
        if len(data) != length:
            self._reject(spec, "dlc", bad=False)
            return None
        raw = bytes(data)
        last_frame = self.last_frame
        if raw == last_frame.get(name):  # a re-send: this node has it already
            self.rejected = "repeat"
            self.counts.repeat += 1
            pm.repeat += 1
            return None
        if secured and (sec := self.secoc) is not None:  # (``secured`` is only ever set with a SecOC layer)
            why = sec.verify(name, raw, secured)
            if why is not None:
                self._reject(spec, why, bad=False)  # not the sender's frame (or no freshness yet): no failure of it
                return None
            pdu = raw[:secured]
        else:
            pdu = raw
        lost = 0
        memo = self._decoded.get(frame_id)
        known = memo is not None and memo[0] == pdu  # another receiver in this process checked this very PDU
        if data_ids is not None:
            counter = pdu[1] & 0xF
            # a PDU another receiver passed, or the one this codec encoded last (the sender's, in one process): right
            if not known and pdu != self._encoded.get(frame_id) and pdu[0] != profile2_crc(pdu, data_ids[counter]):
                self._reject(spec, "crc")
                return None
            last_counter = self.last_counter
            last = last_counter.get(name)
            last_counter[name] = counter
            if last is not None:
                delta = (counter - last) & 0xF
                if delta == 0 or delta > self.max_delta:
                    self._reject(spec, "counter")
                    return None
                lost = delta - 1
        if memo is not None and known:  # decoding is a pure function of (id, PDU): decoded once for every receiver of the codec
            decoded, in_range = memo[1], memo[2]
        else:
            try:
                layout = spec.layout
                decoded = (spec.message.decode_simple(pdu, decode_choices=False, scaling=True) if layout is None
                           else layout.decode(pdu))
            except Exception:  # cantools raises several types on malformed data
                self._reject(spec, "undecodable")
                return None
            in_range = True
            for sig, lo, hi in accept:
                if not lo <= decoded[sig] <= hi:  # also False for NaN; an infinity is out of any range
                    in_range = False
                    break
            self._decoded[frame_id] = (pdu, decoded, in_range)
        if not in_range:
            self._reject(spec, "range")
            return None
        self.counts.ok += 1
        pm.ok += 1
        if lost:
            self.counts.lost += lost
            pm.lost += lost
        self.last_ok_t[name] = t
        last_frame[name] = raw
        self.consecutive_bad[name] = 0
        return name, dict(decoded)  # each receiver its own dict


# -- the DBC as the one list: what other packages build their names from ----------------------------
def signal_choices(message: str, signal: str, path: str | None = None) -> dict[str, int]:
    """The ``VAL_`` table of ``message.signal`` as ``{name: raw value}``, in raw-value order.

    :raises DbcError: unknown message or signal, or a signal without a ``VAL_`` table (a DBC the
        programs cannot run on: it names the file).
    """
    where = str(path or DBC_PATH)
    try:
        sig = load_database(path).get_message_by_name(message).get_signal_by_name(signal)
    except KeyError:
        raise DbcError(f"{where}: expected a signal {message}.{signal}") from None
    if not sig.choices:
        raise DbcError(f"{where}: expected a VAL_ table for {message}.{signal}")
    return {str(name): int(raw) for raw, name in sorted(sig.choices.items())}

