"""AUTOSAR SecOC profile 1 on the matrix: authenticated frames, freshness, and its synchronisation.

E2E (:mod:`dbc.codec`) stops random faults; its CRC is public and its counter can be followed by
anyone on the bus. The messages that move an actuator or decide the TCU's state carry a DBC
attribute ``SecOCDataID`` and are *secured* like AUTOSAR SecOC profile 1 ("24Bit-CMAC-8Bit-FV"):

* the **authentic PDU** is the message's first ``SecOCPayloadLength`` (8) bytes, E2E CRC and alive
  counter inside, exactly the classic frame the matrix had before SecOC;
* the **freshness value** (FV) is a 64-bit counter per message (``SecOCFreshnessLength``), kept by
  the sender (+1 per transmission) and by every receiver (the last one it accepted; a frame is
  accepted only with a greater one); its 8 least significant bits (``SecOCFreshnessTxLength``) go
  in the frame, signal ``FreshnessValue``;
* the **authenticator** is AES-128 CMAC over ``SecOCDataID`` (16 bits, big-endian), the authentic
  PDU and the full FV (64 bits, big-endian), truncated to its 24 most significant bits
  (``SecOCAuthTxLength``), signal ``Authenticator``;
* the secured frame, PDU + FV + authenticator, is a 12-byte CAN FD frame with bit-rate switch.

This is the byte layout of ``cantools.autosar.secoc.apply_authenticator`` (``tests/test_secoc.py``
checks every secured message against it), but the hot path does not call cantools: its
``bitstruct`` packing and its lookup of ARXML-only properties (a DBC message has no
``autosar.secoc``) cost more than the CMAC itself. The CMAC is ``cryptography``'s, one key's
``CMAC`` object set up once and copied per frame (0.3 µs); a frame that reaches several nodes of
one process is authenticated once (:class:`Cmac`'s memos, as the codec's decode memo).

Freshness across restarts (no persisted state, no replay window)
------------------------------------------------------------------
*A sender* starts each message's FV at the wall clock in microseconds since the Unix epoch and
counts +1 per frame. A node sends far fewer than one frame per microsecond, so a restarted sender's
FVs are above every FV it sent before; receivers that kept their state accept it and keep
rejecting its old frames. The rule, as measured (``tests/test_secoc.py``): a restarted sender is
taken at once while its clock is behind by less than the old instance's uptime plus its downtime
(less the frames the old one sent), else only once it has sent as many frames as the microseconds
it is short (60 s: 6 million frames) - rejected meanwhile as stale, never a replay. *The way back*:
at start-up a sender also asks its receivers what they hold of its messages (:meth:`SecOC.ask_receivers`,
a ``SEC_FvChallenge`` about its own message); each receiver answers with a *report* on its own
``*_FvSync`` id (the FV it holds, the nonce, the message's key) and the sender moves above it. A
report is taken only with the sender's own outstanding nonce, so a replayed one moves nothing, and
a report never makes a second sender. (A production ECU takes a trip counter from non-volatile
memory instead.)

*A receiver* that starts (or restarts) knows no FV: it cannot rebuild 64 bits from the 8 in a frame,
and taking the first frame it sees would accept a replay. It asks each sender it receives from:
``SEC_FvChallenge`` with a random 64-bit nonce, its own clock (``ChallengeTime``, µs, increasing)
and its name (``Challenger``), authenticated (64-bit truncated CMAC) with the key of one of that
sender's messages, so only a holder of that key, a receiver, can ask. The sender answers with one
``<sender>_FvSync`` frame per secured message it sends: the full FV of its last frame of that
message, the nonce, and a 64-bit truncated CMAC with that message's key; it answers a challenge
only within :data:`SecOC.CHALLENGE_WINDOW_S` of its own clock, not older than the newest one it
has seen of that challenger, each nonce once, and on an answer budget of the challenger's own
(:class:`Pacer`): a recorded challenge replayed (issue 24: 874 of them at 400/s starved a starting
node) costs one CMAC and nothing else, and no challenger's flood spends another's budget. (The
window needs the nodes' clocks to agree within it, as they do on one host; a car would take the
time base of AUTOSAR's time synchronisation.) The receiver takes the FV (its last accepted :=
FV − 1, so it takes the sender's current frame once, e.g. the lockstep master's re-send, and
nothing older) only from a sync that carries *its own* nonce: an old sync, replayed, carries an
old nonce. A receiver that already holds an FV takes any authentic sync of the message's sender as
``max(held, FV − 1)``: a replayed sync can never move it back. A sender announces its FVs unasked
(nonce 0) at start-up, for the receivers that kept their state across its restart. A receiver
that loses track (a sender's announcement lost, more than 255 frames missed) sees its frames fail
authentication with none authentic within the message's timeout, and asks again (paced).

*Its own frames* from someone else: an authentic sync of one of its messages with an FV above its
own is another holder of its keys (:attr:`SecOC.rival`: for the lockstep master, a second time
master), one not above is a replay of its own or an earlier run's (counted, nothing else); a data
frame on its id is another holder's only when authentic with an FV above its own
(:meth:`SecOC.fresh_own`), what its receivers would take.

A listen-only node (the bus monitor) may not transmit a challenge: it takes the first authentic
sync of each message it sees (``trust_first_sync``). A replayed old sync can then make it accept
replayed frames until the real sender's next frame: it only logs, it decides nothing.

Keys come from a TOML key file (:class:`KeyRing`): per message name, or per key id (the DBC's
``SecOCKeyId``: the sender's node name), 32 hex digits each. The bench ships a demo key file,
:data:`DEMO_KEY_FILE`, used by default and by the tests, published and so not secret: every
program says so at start-up.
"""
from __future__ import annotations

import functools
import secrets
import struct
import time
from dataclasses import dataclass
from importlib.resources import files
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Iterable, Mapping

from cryptography.hazmat.primitives import cmac
from cryptography.hazmat.primitives.ciphers import algorithms

from .config import ConfigError, read_toml

if TYPE_CHECKING:  # pragma: no cover
    from .codec import Codec, MessageSpec

__all__ = ["SECOC_SIGNALS", "SecOCSpec", "secoc_spec", "management_role", "KeyRing", "DEMO_KEY_FILE",
           "Cmac", "Pacer", "SecOC", "freshness_candidate", "add_secoc_arguments", "banner", "keys_from_args"]

#: the trailer signals of a secured message (not payload: the SecOC layer fills and strips them)
SECOC_SIGNALS = ("FreshnessValue", "Authenticator")
#: the bench's published demo keys (not secret)
DEMO_KEY_FILE = files(__package__) / "secoc_demo_keys.toml"
#: key length of AES-128, bytes
KEY_BYTES = 16


@dataclass(frozen=True)
class SecOCSpec:
    """The SecOC parameters of one secured message, from its DBC attributes."""

    data_id: int
    key_id: str
    #: bytes of the authentic PDU (the frame without the SecOC trailer)
    payload_length: int
    fv_bits: int
    fv_tx_bits: int
    auth_tx_bits: int

    @property
    def trailer_length(self) -> int:
        """Bytes of the truncated FV and authenticator after the authentic PDU."""
        return (self.fv_tx_bits + self.auth_tx_bits + 7) // 8


def _attribute(message, defaults: Mapping[str, Any], name: str) -> Any:
    """A message attribute's value, its definition's default when unset; enums by choice name."""
    attr = message.dbc.attributes.get(name) if message.dbc else None
    definition = defaults.get(name)
    value = attr.value if attr is not None else (definition.default_value if definition is not None else None)
    if definition is not None and definition.type_name == "ENUM" and isinstance(value, int):
        value = definition.choices[value]
    return value


def management_role(message, defaults: Mapping[str, Any]) -> str | None:
    """``"Challenge"`` or ``"FvSync"`` for a SecOC management message (``SecOCManagement``), else ``None``."""
    role = _attribute(message, defaults, "SecOCManagement")
    return None if role in (None, "None") else str(role)


def secoc_spec(message, defaults: Mapping[str, Any]) -> SecOCSpec | None:
    """The SecOC parameters of a secured data message (``SecOCDataID`` > 0), else ``None``."""
    data_id = _attribute(message, defaults, "SecOCDataID")
    if not data_id or management_role(message, defaults) is not None:
        return None
    spec = SecOCSpec(int(data_id), str(_attribute(message, defaults, "SecOCKeyId") or message.senders[0]),
                     int(_attribute(message, defaults, "SecOCPayloadLength")),
                     int(_attribute(message, defaults, "SecOCFreshnessLength")),
                     int(_attribute(message, defaults, "SecOCFreshnessTxLength")),
                     int(_attribute(message, defaults, "SecOCAuthTxLength")))
    if spec.payload_length + spec.trailer_length > message.length or spec.fv_tx_bits % 8 or spec.auth_tx_bits % 8:
        raise ValueError(f"{message.name}: SecOC trailer does not fit its {message.length} bytes")
    return spec


def freshness_candidate(last: int, truncated: int, tx_bits: int) -> int:
    """The smallest FV above ``last`` whose ``tx_bits`` least significant bits are ``truncated``
    (AUTOSAR SecOC's construction of the FV from the truncated one)."""
    mask = (1 << tx_bits) - 1
    fv = (last & ~mask) | truncated
    return fv if fv > last else fv + (1 << tx_bits)


class Cmac:
    """AES-128 CMAC (``cryptography``) with one key, set up once.

    :meth:`tag` remembers the last tags it computed: in one process the sender and every receiver
    of a frame ask for the tag of the same data with the same key object, and get it once.
    :attr:`issued` remembers the last secured frames made with this key and their full freshness
    values, so that a receiver in the same process holding the same key object knows a frame
    authentic without rebuilding the CMAC's input (a pure function: the same answer, sooner).
    """

    MEMO = 64

    def __init__(self, key: bytes) -> None:
        self._base = cmac.CMAC(algorithms.AES(key))
        self._memo: dict[bytes, bytes] = {}
        #: secured frame -> its full FV, for the last frames :meth:`SecOC.protect` made with this key
        self.issued: dict[bytes, int] = {}

    def tag(self, data: bytes) -> bytes:
        """The full 16-byte CMAC of ``data``."""
        memo = self._memo
        t = memo.get(data)
        if t is None:
            c = self._base.copy()
            c.update(data)
            t = c.finalize()
            if len(memo) >= self.MEMO:
                memo.clear()
            memo[data] = t
        return t


class KeyRing:
    """The SecOC keys of a key file: by message name or by key id (``SecOCKeyId``).

    :param keys: name -> 16-byte key.
    :param source: the file they came from (for messages).
    :param demo: the file says it holds the bench's published demo keys (``demo = true``).
    """

    def __init__(self, keys: Mapping[str, bytes], source: str = "<memory>", demo: bool = False) -> None:
        self.keys = dict(keys)
        self.source = source
        self.demo = demo
        self._macs: dict[bytes, Cmac] = {}

    @classmethod
    def load(cls, path: str | Path | None = None) -> "KeyRing":
        """Read a key file (default: :data:`DEMO_KEY_FILE`)::

            demo = false            # true only for published, non-secret keys
            [keys]
            TCU = "00112233445566778899aabbccddeeff"   # key id: every message with SecOCKeyId "TCU"
            TCU_MotorRequest = "..."                   # one message (overrides its key id's key)

        :raises ConfigError: naming the file, the entry and what was expected.
        """
        path = Path(str(DEMO_KEY_FILE) if path is None else path)
        doc = read_toml(path)
        unknown = sorted(set(doc) - {"demo", "keys"})
        if unknown:
            raise ConfigError(f"{path}: unknown entry {unknown[0]!r} (expected 'demo' and a [keys] table)")
        demo = doc.get("demo", False)
        if not isinstance(demo, bool):
            raise ConfigError(f"{path}: demo: expected true or false, got {demo!r}")
        table = doc.get("keys")
        if not isinstance(table, dict) or not table:
            raise ConfigError(f"{path}: missing [keys] table (entries NAME = \"32 hex digits\", NAME a message "
                              f"or a key id such as a sender's node name)")
        keys = {}
        for name, value in table.items():
            try:
                key = bytes.fromhex(value) if isinstance(value, str) else None
            except ValueError:
                key = None
            if key is None or len(key) != KEY_BYTES:
                raise ConfigError(f"{path}: [keys] {name}: expected an AES-128 key as {2 * KEY_BYTES} hex digits, "
                                  f"got {value!r}")
            keys[name] = key
        return cls(keys, str(path), demo)

    def key(self, message: str, key_id: str) -> bytes | None:
        """The key of ``message``: its own entry, else its key id's."""
        return self.keys.get(message) or self.keys.get(key_id)

    def mac(self, message: str, key_id: str) -> Cmac:
        """The CMAC of ``message``'s key, one object per distinct key (so its memo is shared).

        :raises KeyError: no key for it.
        """
        key = self.key(message, key_id)
        if key is None:
            raise KeyError(message)
        m = self._macs.get(key)
        if m is None:
            m = self._macs[key] = Cmac(key)
        return m

    def require(self, codec: "Codec", names: Iterable[str]) -> None:
        """Check that every secured message among ``names`` has a key, and that every entry names
        a message or a key id of the DBC.

        :raises ConfigError: naming the file and the message without a key.
        """
        key_ids = {s.secoc.key_id for s in codec.by_name.values() if s.secoc is not None}
        for name in self.keys:
            if name not in codec.by_name and name not in key_ids:
                raise ConfigError(f"{self.source}: [keys] {name}: neither a message nor a key id of the DBC "
                                  f"(key ids: {', '.join(sorted(key_ids))})")
        for name in names:
            s = codec.by_name[name].secoc
            if s is not None and self.key(name, s.key_id) is None:
                raise ConfigError(f"{self.source}: no key for {name} (expected [keys] {name} or [keys] {s.key_id}: "
                                  f"{2 * KEY_BYTES} hex digits)")

    def banner(self) -> str:
        """What a program says at start-up about its keys."""
        if self.demo:
            return (f"SecOC on with the DEMO keys of {self.source}: published, not secret (--secoc-keys FILE for "
                    f"your own, --no-secoc for a bus without SecOC)")
        return f"SecOC on, keys from {self.source}"


class Pacer:
    """A token bucket on the monotonic clock: at most ``burst`` events at once, ``rate`` per second."""

    def __init__(self, rate: float, burst: int, clock: Callable[[], float] = time.monotonic) -> None:
        self.rate, self.burst, self.clock = rate, burst, clock
        self.tokens = float(burst)
        self.t = clock()

    def take(self) -> bool:
        now = self.clock()
        self.tokens = min(self.burst, self.tokens + (now - self.t) * self.rate)
        self.t = now
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        return False


class SecOC:
    """One node's SecOC layer: the FVs of what it sends and receives, and the sync protocol.

    :param tx, rx: the messages the node sends and receives (secured ones are handled).
    :param trust_first_sync: listen-only: take the first authentic sync of a message without a nonce.
    :param clock_us: the FV start of the messages it sends (wall clock, µs).
    :param now_us: the clock challenges are stamped with and judged on (wall clock, µs).
    :param monotonic: the clock of the pacers (s).
    """

    #: answers to challenges per second, and at once, for each challenger
    ANSWER_RATE, ANSWER_BURST = 10.0, 8
    #: own challenges per second, and at once
    CHALLENGE_RATE, CHALLENGE_BURST = 5.0, 2
    #: a challenge is answered only within this much of the sender's clock (``ChallengeTime``), s: a bus
    #: carries it in well under a millisecond, a node polls it within its 10 ms task
    CHALLENGE_WINDOW_S = 2.0
    #: challenge nonces answered, remembered (each answered once)
    ANSWERED = 64

    def __init__(self, codec: "Codec", keys: KeyRing, node: str, tx: Iterable["MessageSpec"],
                 rx: Iterable["MessageSpec"], trust_first_sync: bool = False,
                 clock_us: Callable[[], int] = lambda: time.time_ns() // 1000,
                 nonce: Callable[[], int] = lambda: secrets.randbits(64),
                 now_us: Callable[[], int] = lambda: time.time_ns() // 1000,
                 monotonic: Callable[[], float] = time.monotonic) -> None:
        self.node = node
        self.trust_first_sync = trust_first_sync
        self._nonce = nonce
        #: the clock a challenge is stamped with and judged on (``ChallengeTime``), µs since the Unix epoch
        self.now_us = now_us
        start = clock_us()
        self.tx_specs = {s.name: s for s in tx if s.secoc is not None}
        self.rx_specs = {s.name: s for s in rx if s.secoc is not None}
        #: the SecOC parameters of each of those messages
        self._sec: dict[str, SecOCSpec] = {n: s.secoc for n, s in {**self.tx_specs, **self.rx_specs}.items()
                                           if s.secoc is not None}
        #: FV of the last frame sent of each secured message (start − 1: none yet)
        self.tx_fv: dict[str, int] = {n: start - 1 for n in self.tx_specs}
        #: FV of the last frame accepted of each secured message received; ``None``: not synced
        self.rx_fv: dict[str, int | None] = dict.fromkeys(self.rx_specs)
        self._mac = {n: keys.mac(n, sec.key_id) for n, sec in self._sec.items()}
        for s in {**self.tx_specs, **self.rx_specs}.values():
            sec = self._sec[s.name]
            if (sec.fv_tx_bits, sec.fv_bits, sec.trailer_length + sec.payload_length) != (8, 64, s.length):
                raise ValueError(f"{s.name}: this layer handles profile 1's 8 of 64 freshness bits, trailer last")
        #: ``auth_data(pdu, fv)``: the CMAC's input, SecOCDataID (16 bits), the PDU, the FV (64 bits), big-endian
        self._auth_data = {n: functools.partial(struct.Struct(f">H{sec.payload_length}sQ").pack, sec.data_id)
                           for n, sec in self._sec.items()}
        self._auth_len = {n: self._sec[n].auth_tx_bits // 8 for n in self.tx_specs}
        self.challenge_spec = next(s for s in codec.by_name.values() if s.management == "Challenge")
        syncs = [s for s in codec.by_name.values() if s.management == "FvSync"]
        self.own_sync = next((s for s in syncs if s.sender == node), None)
        self._mgmt = {s.frame_id: s for s in (self.challenge_spec, *syncs)}
        self._mgmt_data_id = {fid: int(s.message.dbc.attributes["SecOCDataID"].value).to_bytes(2, "big")
                              for fid, s in self._mgmt.items()}
        self._auth = {fid: (s.message.get_signal_by_name("Authenticator").start // 8,
                            s.message.get_signal_by_name("Authenticator").length // 8) for fid, s in self._mgmt.items()}
        mine = {**self.tx_specs, **self.rx_specs}
        self._by_id = {s.frame_id: s.name for s in mine.values()}
        self._id_of = {s.name: s.frame_id for s in mine.values()}
        #: a message of each sender it receives from, whose key signs the challenge to that sender
        self._ask = list({s.sender: s.name for s in reversed(list(self.rx_specs.values()))}.values())
        #: (nonce, message) of the challenges answered (each once)
        self._answered: dict[tuple[int, str], None] = {}
        self.nonces: list[int] = []  # own outstanding challenges, newest last
        #: ``Challenger`` raw value of each node name (the DBC's ``VAL_`` table; 255 "Other" for any other)
        choices = {str(v): k for k, v in self.challenge_spec.message.get_signal_by_name("Challenger").choices.items()}
        self._node_value = choices
        self._me = choices.get(node, choices.get("Other", 255))
        #: the answer budget of each challenger (:class:`Pacer` by ``Challenger`` value), made on its first question
        self.answers: dict[int, Pacer] = {}
        #: the ``ChallengeTime`` of the newest challenge seen of each challenger (to this node), µs
        self._asked_at: dict[int, int] = {}
        self._last_asked = 0  # the ChallengeTime of this node's own last challenge, µs
        self._monotonic = monotonic  # the pacers' clock
        self.challenges = Pacer(self.CHALLENGE_RATE, self.CHALLENGE_BURST, monotonic)
        #: (frame, message, freshness value) of the last authentic and fresh frame of this node's own that it
        #: did not send (a data frame, or an FvSync of one of its messages with a freshness value above its
        #: own): another holder of its keys on the bus, e.g. a second plant
        self.rival: tuple[str, str, int] | None = None

    # -- data frames -------------------------------------------------------------------------
    def protect(self, name: str, pdu: bytes) -> bytes:
        """The secured frame of the authentic PDU ``pdu`` of ``name``: the next FV, PDU + FV + MAC."""
        fv = self.tx_fv[name] + 1
        self.tx_fv[name] = fv
        mac = self._mac[name]
        frame = pdu + bytes((fv & 0xFF,)) + mac.tag(self._auth_data[name](pdu, fv))[:self._auth_len[name]]
        issued = mac.issued
        if len(issued) >= mac.MEMO:
            issued.clear()
        issued[frame] = fv
        return frame

    def verify(self, name: str, frame: bytes, pdu_length: int) -> str | None:
        """Authenticate a received secured frame; ``None`` when it is authentic and fresh (its FV is
        then the last accepted), else why not: ``"unsynced"`` (no FV known yet) or ``"auth"`` (wrong
        MAC: forged, replayed, or another key)."""
        last = self.rx_fv[name]
        if last is None:
            return "unsynced"
        mac = self._mac[name]
        fv = mac.issued.get(frame)  # made in this process with this very key, at this FV
        if fv is not None and last < fv <= last + 0x100:  # and the FV the 8 bits give from ``last``
            self.rx_fv[name] = fv
            return None
        fv = (last & ~0xFF) | frame[pdu_length]  # freshness_candidate, inline: this runs for every frame
        if fv <= last:
            fv += 0x100
        if not mac.tag(self._auth_data[name](frame[:pdu_length], fv)).startswith(frame[pdu_length + 1:]):
            return "auth"
        self.rx_fv[name] = fv
        return None

    def fresh_own(self, name: str, frame: bytes) -> bool:
        """Is ``frame``, on the id of ``name`` (a secured message this node sends) but not sent by it, one its
        receivers would take: authentic, with a freshness value above the node's own last one (within the
        256 its 8 bits reach)? Then it is another holder of the key's (:attr:`rival`). Otherwise it is forged,
        or a replay of the node's own frames, which no receiver that has them takes."""
        spec = self._sec[name]
        n = spec.payload_length
        if len(frame) != n + spec.trailer_length:
            return False
        fv = freshness_candidate(self.tx_fv[name], frame[n], 8)
        if not self._mac[name].tag(self._auth_data[name](frame[:n], fv)).startswith(frame[n + 1:]):
            return False
        self.rival = (name, name, fv)
        return True

    @property
    def synced(self) -> bool:
        """Every secured message it receives has a known FV."""
        return all(v is not None for v in self.rx_fv.values())

    # -- management --------------------------------------------------------------------------
    def _signed(self, spec: "MessageSpec", name: str, fields: Mapping[str, int]) -> bytes:
        """A management frame (``SyncedId`` ``name``'s id, ``fields``) with its 64-bit CMAC in ``name``'s key
        over ``SecOCDataID`` and the bytes before the authenticator."""
        raw = bytearray(spec.message.encode({"SyncedId": self._id_of[name], **fields, "Authenticator": 0},
                                            scaling=False))
        at, n = self._auth[spec.frame_id]
        raw[at:at + n] = self._mac[name].tag(self._mgmt_data_id[spec.frame_id] + bytes(raw[:at]))[:n]
        return bytes(raw)

    def _verified(self, frame_id: int, data: bytes) -> tuple[str | None, dict[str, int]]:
        """``(message the frame is about, its fields)`` of an authentic management frame; ``(None, {})`` when
        it is about no message this node has a key for; raises ``ValueError`` when it is not authentic."""
        spec = self._mgmt[frame_id]
        try:
            sig = {k: int(v) for k, v in spec.message.decode(bytes(data), decode_choices=False, scaling=False).items()}
        except Exception:  # cantools raises several types on malformed data
            raise ValueError("undecodable") from None
        name = self._by_id.get(sig["SyncedId"])
        if name is None:
            return None, {}
        at, n = self._auth[frame_id]
        if self._mac[name].tag(self._mgmt_data_id[frame_id] + bytes(data[:at]))[:n] != bytes(data[at:at + n]):
            raise ValueError("not authentic")
        return name, sig

    def challenge(self, paced: bool = True) -> list[tuple[int, bytes]]:
        """One ``SEC_FvChallenge`` per sender of the secured messages received, with a new nonce and the key
        of one of that sender's messages (``[]`` when the pacer says not now)."""
        if not self.rx_specs or (paced and not self.challenges.take()):
            return []
        return self._questions(self._ask)

    def _questions(self, names: Iterable[str]) -> list[tuple[int, bytes]]:
        """One ``SEC_FvChallenge`` about each of ``names``, signed with its key: one new nonce (kept among the
        outstanding :attr:`nonces`), this node's clock and name."""
        nonce = self._nonce() or 1
        self.nonces = [*self.nonces[-3:], nonce]
        spec = self.challenge_spec
        fields = {"Nonce": nonce, "ChallengeTime": self._stamp(), "Challenger": self._me}
        return [(spec.frame_id, self._signed(spec, name, fields)) for name in names]

    def _stamp(self) -> int:
        """The ``ChallengeTime`` of a new challenge: the clock, µs, strictly increasing (unless the clock went
        back by more than the window: then from the clock again)."""
        at = self.now_us()
        if self._last_asked < at + int(self.CHALLENGE_WINDOW_S * 1e6):
            at = max(at, self._last_asked + 1)
        self._last_asked = at
        return at

    def sync_frames(self, nonce: int = 0) -> list[tuple[int, bytes]]:
        """One ``<node>_FvSync`` per secured message sent: the FV of its last frame, ``nonce``, the MAC."""
        if self.own_sync is None:
            return []
        spec = self.own_sync
        return [(spec.frame_id, self._signed(spec, name, {"Nonce": nonce, "FreshnessValue": self.tx_fv[name]}))
                for name in self.tx_specs]

    def ask_receivers(self) -> list[tuple[int, bytes]]:
        """A restarted sender's question to the receivers of its secured messages, what freshness they hold
        of them: a ``SEC_FvChallenge`` about each of its own secured messages (signed with that message's key,
        which its receivers hold), with one new nonce (``[]`` when it sends none). Each receiver that holds a
        freshness value of the message answers with its own ``*_FvSync`` about it (:meth:`on_challenge`), and
        the sender moves its freshness above it (:meth:`on_sync`): the way back for a sender whose clock went
        back by more than its previous uptime and downtime."""
        return self._questions(self.tx_specs) if self.tx_specs else []

    def _report(self, name: str, nonce: int) -> list[tuple[int, bytes]]:
        """This node's ``*_FvSync`` about ``name``, a message it receives: the freshness value it holds, for its
        sender's question ``nonce`` (:meth:`ask_receivers`); none when it holds none."""
        fv = self.rx_fv.get(name)
        if self.own_sync is None or fv is None:
            return []
        return [(self.own_sync.frame_id, self._signed(self.own_sync, name, {"Nonce": nonce, "FreshnessValue": fv}))]

    def on_challenge(self, data: bytes) -> tuple[str, list[tuple[int, bytes]]]:
        """``(outcome, frames to send)`` for a received challenge: to this node as the sender of the message it
        names (its ``*_FvSync`` frames), or, from the sender of a message this node receives, a question what
        it holds of it (its report, :meth:`ask_receivers`). Outcome ``"ok"`` (answered), ``"paced"`` (not now:
        its challenger's budget is spent), ``"ignored"`` (for another node, or our own heard back),
        ``"replay"`` (authentic, but answered already (each nonce and message once), more than
        :data:`CHALLENGE_WINDOW_S` from this node's clock, or older than the newest one it has seen of its
        challenger: a recorded challenge played again) or ``"auth"`` (forged: only a holder of the key of the
        message it names can ask). A replayed challenge costs one CMAC and nothing else: no answer, no
        budget. A node that lacks an FV itself also asks (the node that appears may be the sender it waits
        for)."""
        try:
            name, sig = self._verified(self.challenge_spec.frame_id, data)
        except ValueError:
            return "auth", []
        if name is None or sig["Nonce"] in self.nonces:
            return "ignored", []
        nonce, at, who = sig["Nonce"], sig["ChallengeTime"], sig["Challenger"]
        now, window = self.now_us(), int(self.CHALLENGE_WINDOW_S * 1e6)
        if abs(at - now) > window:
            return "replay", []
        asker = self._node_value.get(self.rx_specs[name].sender) if name in self.rx_specs else None
        if name not in self.tx_specs and who != asker:  # to another sender (of a message
            return "ignored", self.challenge() if not self.synced and not self.trust_first_sync else []  # we receive)
        last = self._asked_at.get(who)
        if (nonce, name) in self._answered or (last is not None and at < last <= now + window):  # (beyond: clock went back)
            return "replay", []
        self._asked_at[who] = at  # the newest seen, answered or not: anything older is a replay
        out = self.challenge() if not self.synced and not self.trust_first_sync else []
        budget = self.answers.get(who)
        if budget is None:
            budget = self.answers[who] = Pacer(self.ANSWER_RATE, self.ANSWER_BURST, self._monotonic)
        if not budget.take():
            return "paced", out
        self._answered[(nonce, name)] = None
        if len(self._answered) > self.ANSWERED:
            del self._answered[next(iter(self._answered))]
        if name not in self.tx_specs:  # the sender of one of our inputs asks what we hold of its messages
            return "ok", self._report(name, nonce) + out
        return "ok", self.sync_frames(nonce) + out

    def on_sync(self, frame_id: int, data: bytes) -> str:
        """Take a received ``*_FvSync`` frame: ``"ok"`` (an FV taken or confirmed), ``"ignored"`` (not
        for a message this node receives, or an old nonce before it knew an FV), ``"auth"``
        (forged or another key); about one of this node's own messages, ``"rival"`` (authentic, with a
        freshness value above its own: another holder of its keys, :attr:`rival`) or ``"replay"``
        (authentic, not above: a sync or announcement of its own, or of an earlier run, played again)."""
        try:
            name, sig = self._verified(frame_id, data)
        except ValueError:
            return "auth"
        if name is None:
            return "ignored"
        nonce, fv = sig["Nonce"], sig["FreshnessValue"]
        if name in self.tx_specs:
            if self.own_sync is None or frame_id != self.own_sync.frame_id:  # a receiver's report (ask_receivers)
                if nonce and nonce in self.nonces:
                    self.tx_fv[name] = max(self.tx_fv[name], fv)  # the next frame is above what it holds
                    return "ok"
                return "replay"  # not an answer to a question of ours
            if fv <= self.tx_fv[name]:
                return "replay"
            self.rival = (self._mgmt[frame_id].name, name, fv)
            return "rival"
        if self._mgmt[frame_id].sender != self.rx_specs[name].sender:
            return "ignored"  # a receiver's report to the sender of the message, not the sender's sync
        last = self.rx_fv.get(name, 0)
        if last is not None:
            self.rx_fv[name] = max(last, fv - 1)
        elif nonce in self.nonces or self.trust_first_sync:
            self.rx_fv[name] = fv - 1
        else:
            return "ignored"
        return "ok"


def add_secoc_arguments(parser) -> None:
    """``--secoc-keys FILE`` and ``--no-secoc``, the same in every program."""
    g = parser.add_argument_group("SecOC (authenticated frames, AUTOSAR profile 1)")
    x = g.add_mutually_exclusive_group()
    x.add_argument("--secoc-keys", metavar="FILE", default=None,
                   help=f"key file (TOML: [keys] NAME = \"32 hex digits\", NAME a message or a key id, the sender's "
                        f"node name); default: the bench's published demo keys, {DEMO_KEY_FILE.name}")
    x.add_argument("--no-secoc", action="store_true",
                   help="a bus without SecOC (a real car's matrix): secured messages as their authentic PDU "
                        "alone, classic 8-byte frames, nothing authenticated")


def banner(keys: KeyRing | None) -> str:
    """What a program says at start-up about authentication: its keys (:meth:`KeyRing.banner`), or that
    nothing is authenticated (``keys`` ``None``: ``--no-secoc``)."""
    return keys.banner() if keys is not None else "SecOC off (--no-secoc): nothing is authenticated"


def keys_from_args(args) -> KeyRing | None:
    """The key ring the options ask for, ``None`` with ``--no-secoc``.

    :raises ConfigError: the key file is missing or malformed.
    """
    return None if getattr(args, "no_secoc", False) else KeyRing.load(getattr(args, "secoc_keys", None))
