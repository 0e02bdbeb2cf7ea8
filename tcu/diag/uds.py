"""The TCU's UDS server (ISO 14229-1), pure: a request's bytes in, the response's bytes out (no bus, no clock
of its own: the caller gives the time). The transport is ISO-TP (:mod:`tcu.diag.link`).

Services (SID: sub-functions), every one also with the suppressPosRspMsgIndicationBit (0x80 on the sub-function)
where it has one:

=========  ================================  ==================================================================
SID        service                           what this TCU does
=========  ================================  ==================================================================
0x10       DiagnosticSessionControl          0x01 default, 0x03 extended; answers P2 = 50 ms, P2* = 5000 ms
                                             (a non-default session falls back to default after S3 = 5 s
                                             without a request, on the TCU clock)
0x3E       TesterPresent                     0x00: keeps the session
0x11       ECUReset                          0x01 hard, 0x03 soft: back to the default session and a new
                                             operation cycle of the fault memory (the control law is not
                                             restarted: a bench TCU is a process); conditionsNotCorrect while
                                             a launch is slipping
0x22       ReadDataByIdentifier              up to 8 DIDs (:data:`DIDS`); requestOutOfRange if none is known
0x19       ReadDTCInformation                0x01 number by status mask, 0x02 by status mask, 0x04 snapshot
                                             record (0x01, or 0xFF all), 0x06 extended data record (0x01, 0xFF)
0x14       ClearDiagnosticInformation        group 0xFFFFFF (all) or one DTC; conditionsNotCorrect while a
                                             launch is slipping
0x85       ControlDTCSetting                 0x01 on, 0x02 off (status bits frozen); extended session only
=========  ================================  ==================================================================

Negative responses ``7F SID NRC``: 0x11 serviceNotSupported, 0x12 subFunctionNotSupported, 0x13
incorrectMessageLengthOrInvalidFormat, 0x22 conditionsNotCorrect, 0x31 requestOutOfRange, 0x7E
subFunctionNotSupportedInActiveSession, 0x7F serviceNotSupportedInActiveSession. SecurityAccess (0x27) is not
offered (serviceNotSupported): no service here writes anything but the fault memory. To a functional request
(``DIAG_Functional``) the NRCs 0x11, 0x12, 0x31 and 0x7E, 0x7F are not sent (ISO 14229-1 7.5).

Snapshot record 0x01 (at a DTC's first failure since a clear): 5 DIDs, D110 ω_e, D111 ω_c, D101 θ̂_cm,
D112 launch phase, D113 SOC. Extended data record 0x01: 3 bytes, the occurrence counter, the aging counter
(cycles in a row completed without a failure since the last one) and the failed operation cycles counter.
"""
from __future__ import annotations

import math
import struct
from typing import Callable

from .dtc import STATUS_AVAILABILITY, FaultMemory

__all__ = ["UdsServer", "DIDS", "SNAPSHOT_DIDS", "encode_did", "decode_did", "NRC", "P2_MS", "P2_STAR_MS", "S3_S"]

DEFAULT_SESSION, EXTENDED_SESSION = 0x01, 0x03
P2_MS, P2_STAR_MS = 50, 5000
#: a non-default session without a request for this long falls back to the default session, s
S3_S = 5.0
MAX_DIDS = 8
NRC = {"serviceNotSupported": 0x11, "subFunctionNotSupported": 0x12, "incorrectMessageLength": 0x13,
       "conditionsNotCorrect": 0x22, "requestOutOfRange": 0x31, "subFunctionNotSupportedInActiveSession": 0x7E,
       "serviceNotSupportedInActiveSession": 0x7F}
_SUPPRESSED_FUNCTIONAL = {0x11, 0x12, 0x31, 0x7E, 0x7F}

#: data identifiers: (name, byte length, encoding); the values come from the TCU (``values``), in the units
#: named here; every multi-byte value is big endian
DIDS = {
    0xF187: ("part number", 16, "ASCII, space padded"),
    0xF189: ("software version", 16, "ASCII, space padded"),
    0xF18C: ("serial number", 16, "ASCII, space padded"),
    0xF190: ("VIN (the bench's id)", 17, "ASCII"),
    0xD101: ("clutch temperature estimate theta_cm_hat", 2, "uint16, 0.01 degC, offset -40 (as TCU_Status)"),
    0xD102: ("learnt adaptation", 8, "T_NA uint16 0.1 N m, tau_tb uint16 ms, clutch_scale uint16 1e-4, "
                                     "kiss_shift int16 1e-3 mm"),
    0xD103: ("launch count", 2, "uint16, launches learnt from (locked up)"),
    0xD104: ("bus security event counters", 12, "6 x uint16: Format, Auth, Replay, E2E, Range, Masquerade"),
    0xD110: ("engine speed omega_e", 2, "uint16, 0.01 rad/s"),
    0xD111: ("clutch speed omega_c", 2, "uint16, 0.01 rad/s"),
    0xD112: ("launch phase", 1, "uint8, TCU_EngineRequest.LaunchPhase"),
    0xD113: ("state of charge", 1, "uint8, 0.5 %, 0xFF without a BMS"),
}
#: the DIDs of snapshot record 0x01, with the snapshot's key each comes from
SNAPSHOT_DIDS = ((0xD110, "omega_e"), (0xD111, "omega_c"), (0xD101, "theta_cm_hat"), (0xD112, "phase"), (0xD113, "soc"))


def _u(v: float | None, scale: float, offset: float, bits: int, signed: bool = False) -> int:
    """``(v - offset) / scale`` rounded and clipped to the integer's range (0xFF..FF, all ones, for None/NaN)."""
    hi = (1 << (bits - 1)) - 1 if signed else (1 << bits) - 1
    lo = -(1 << (bits - 1)) if signed else 0
    if v is None or not math.isfinite(v):
        return hi
    return int(min(max(round((v - offset) / scale), lo), hi))


def encode_did(did: int, v) -> bytes:
    """The bytes of ``did`` for the value ``v`` (:data:`DIDS` says its form)."""
    if did in (0xF187, 0xF189, 0xF18C):
        return str(v).encode("ascii", "replace")[:16].ljust(16)
    if did == 0xF190:
        return str(v).encode("ascii", "replace")[:17].ljust(17, b"0")
    if did == 0xD101:
        return struct.pack(">H", _u(v, 0.01, -40.0, 16))
    if did == 0xD102:
        T_NA, tau_tb, scale, shift = v
        return struct.pack(">HHHh", _u(T_NA, 0.1, 0, 16), _u(tau_tb, 0.001, 0, 16), _u(scale, 1e-4, 0, 16),
                           _u(shift, 1e-3, 0, 16, signed=True))
    if did == 0xD103:
        return struct.pack(">H", _u(v, 1, 0, 16))
    if did == 0xD104:
        return struct.pack(">6H", *(_u(x, 1, 0, 16) for x in v))
    if did in (0xD110, 0xD111):
        return struct.pack(">H", _u(v, 0.01, 0, 16))
    if did == 0xD112:
        return bytes((_u(v, 1, 0, 8),))
    if did == 0xD113:
        return bytes((_u(v, 0.5, 0, 8),))
    raise KeyError(did)


def decode_did(did: int, data: bytes):
    """The value :func:`encode_did` encoded (a tester's side of :data:`DIDS`; None for an all-ones "not
    available"); ``data`` of the DID's length."""
    if did in (0xF187, 0xF189, 0xF18C, 0xF190):
        return data.decode("ascii").rstrip()
    na = lambda raw, bits, scale, offset=0.0: None if raw == (1 << bits) - 1 else raw * scale + offset  # noqa: E731
    if did == 0xD101:
        return na(struct.unpack(">H", data)[0], 16, 0.01, -40.0)
    if did == 0xD102:
        T_NA, tau_tb, scale, shift = struct.unpack(">HHHh", data)
        return (na(T_NA, 16, 0.1), na(tau_tb, 16, 0.001), na(scale, 16, 1e-4), None if shift == 0x7FFF else shift * 1e-3)
    if did == 0xD103:
        return struct.unpack(">H", data)[0]
    if did == 0xD104:
        return dict(zip(("Format", "Auth", "Replay", "E2E", "Range", "Masquerade"), struct.unpack(">6H", data)))
    if did in (0xD110, 0xD111):
        return na(struct.unpack(">H", data)[0], 16, 0.01)
    if did == 0xD112:
        return data[0]
    if did == 0xD113:
        return na(data[0], 8, 0.5)
    raise KeyError(did)


class UdsServer:
    """The services of the module docstring over ``memory``.

    :param values: the current value of a DID of :data:`DIDS` (as :func:`encode_did` takes it).
    :param slipping: a launch is slipping now (ECUReset, ClearDiagnosticInformation are refused then).
    :param on_reset: called with the reset type after a positive ECUReset response was made.
    """

    def __init__(self, memory: FaultMemory, values: Callable[[int], object], slipping: Callable[[], bool],
                 on_reset: Callable[[int], None] | None = None) -> None:
        self.memory = memory
        self.values = values
        self.slipping = slipping
        self.on_reset = on_reset
        self.session = DEFAULT_SESSION
        self._last_request = 0.0
        #: requests handled, and negative responses sent, by NRC
        self.requests = 0
        self.nrcs: dict[int, int] = {}

    def tick(self, now: float) -> None:
        """S3: a non-default session without a request for :data:`S3_S` falls back to the default session."""
        if self.session != DEFAULT_SESSION and now - self._last_request > S3_S:
            self.session = DEFAULT_SESSION
            self.memory.setting_on = True  # ControlDTCSetting lasts as long as the session

    def handle(self, req: bytes, now: float, functional: bool = False) -> bytes | None:
        """The response to ``req`` (None: none is sent, a suppressed positive response or a suppressed NRC)."""
        self.tick(now)
        self._last_request = now
        self.requests += 1
        if not req:
            return None
        sid = req[0]
        handler = self._SERVICES.get(sid)
        try:
            out = self._nrc(sid, "serviceNotSupported") if handler is None else handler(self, req)
        except _Nrc as e:
            out = bytes((0x7F, sid, e.code))
        if out is not None and out[0] == 0x7F:
            self.nrcs[out[2]] = self.nrcs.get(out[2], 0) + 1
            if functional and out[2] in _SUPPRESSED_FUNCTIONAL:
                return None
        return out

    @staticmethod
    def _nrc(sid: int, name: str) -> bytes:
        return bytes((0x7F, sid, NRC[name]))

    @staticmethod
    def _sub(req: bytes, length: int | None = 2) -> tuple[int, bool]:
        """(sub-function, suppress positive response) of ``req``; a length other than ``length`` is an NRC."""
        if len(req) < 2 or (length is not None and len(req) != length):
            raise _Nrc(NRC["incorrectMessageLength"])
        return req[1] & 0x7F, bool(req[1] & 0x80)

    # ------------------------------------------------------------------ services
    def _session_control(self, req: bytes) -> bytes | None:
        sub, quiet = self._sub(req)
        if sub not in (DEFAULT_SESSION, EXTENDED_SESSION):
            raise _Nrc(NRC["subFunctionNotSupported"])
        if sub == DEFAULT_SESSION:
            self.memory.setting_on = True
        self.session = sub
        return None if quiet else bytes((0x50, sub)) + struct.pack(">HH", P2_MS, P2_STAR_MS // 10)

    def _tester_present(self, req: bytes) -> bytes | None:
        sub, quiet = self._sub(req)
        if sub != 0x00:
            raise _Nrc(NRC["subFunctionNotSupported"])
        return None if quiet else b"\x7e\x00"

    def _ecu_reset(self, req: bytes) -> bytes | None:
        sub, quiet = self._sub(req)
        if sub not in (0x01, 0x03):
            raise _Nrc(NRC["subFunctionNotSupported"])
        if self.slipping():
            raise _Nrc(NRC["conditionsNotCorrect"])
        self.session = DEFAULT_SESSION
        self.memory.setting_on = True
        self.memory.start_cycle()
        if self.on_reset is not None:
            self.on_reset(sub)
        return None if quiet else bytes((0x51, sub))

    def _read_data(self, req: bytes) -> bytes:
        n = len(req) - 1
        if n < 2 or n % 2 or n // 2 > MAX_DIDS:
            raise _Nrc(NRC["incorrectMessageLength"])
        out = bytearray(b"\x62")
        for i in range(1, len(req), 2):
            did = (req[i] << 8) | req[i + 1]
            if did in DIDS:
                out += req[i:i + 2] + encode_did(did, self.values(did))
        if len(out) == 1:
            raise _Nrc(NRC["requestOutOfRange"])
        return bytes(out)

    def _read_dtc(self, req: bytes) -> bytes | None:
        sub, quiet = self._sub(req, None)
        mem = self.memory
        if sub in (0x01, 0x02):
            if len(req) != 3:
                raise _Nrc(NRC["incorrectMessageLength"])
            mask = req[2] & STATUS_AVAILABILITY
            found = mem.matching(mask)
            if sub == 0x01:  # format 0x01: ISO 14229-1 DTC format
                out = bytes((0x59, 0x01, STATUS_AVAILABILITY, 0x01)) + struct.pack(">H", len(found))
            else:
                out = bytes((0x59, 0x02, STATUS_AVAILABILITY)) + b"".join(
                    code.to_bytes(3, "big") + bytes((status,)) for code, status in found)
        elif sub in (0x04, 0x06):
            if len(req) != 6:
                raise _Nrc(NRC["incorrectMessageLength"])
            code, record = int.from_bytes(req[2:5], "big"), req[5]
            rec = mem.records.get(code)
            if rec is None or record not in (0x01, 0xFF):
                raise _Nrc(NRC["requestOutOfRange"])
            out = bytes((0x59, sub)) + req[2:5] + bytes((rec.status,))
            if sub == 0x04 and rec.snapshot is not None:
                out += bytes((0x01, len(SNAPSHOT_DIDS))) + b"".join(
                    did.to_bytes(2, "big") + encode_did(did, rec.snapshot[key]) for did, key in SNAPSHOT_DIDS)
            elif sub == 0x06:
                out += bytes((0x01, min(rec.occurrences, 255), min(rec.aging, 255), min(rec.failed_cycles, 255)))
        else:
            raise _Nrc(NRC["subFunctionNotSupported"])
        return None if quiet else out

    def _clear(self, req: bytes) -> bytes:
        if len(req) != 4:
            raise _Nrc(NRC["incorrectMessageLength"])
        group = int.from_bytes(req[1:4], "big")
        if group != 0xFFFFFF and group not in self.memory.records:
            raise _Nrc(NRC["requestOutOfRange"])
        if self.slipping():
            raise _Nrc(NRC["conditionsNotCorrect"])
        self.memory.clear(None if group == 0xFFFFFF else [group])
        return b"\x54"

    def _dtc_setting(self, req: bytes) -> bytes | None:
        sub, quiet = self._sub(req, None)
        if sub not in (0x01, 0x02):
            raise _Nrc(NRC["subFunctionNotSupported"])
        if self.session != EXTENDED_SESSION:
            raise _Nrc(NRC["serviceNotSupportedInActiveSession"])
        self.memory.setting_on = sub == 0x01
        return None if quiet else bytes((0xC5, sub))

    _SERVICES = {0x10: _session_control, 0x3E: _tester_present, 0x11: _ecu_reset, 0x22: _read_data,
                 0x19: _read_dtc, 0x14: _clear, 0x85: _dtc_setting}


class _Nrc(Exception):
    def __init__(self, code: int) -> None:
        self.code = code
