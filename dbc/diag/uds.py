"""A node's UDS server (ISO 14229-1), pure: a request's bytes in, the response's bytes out (no bus, no clock
of its own: the caller gives the time). The transport is ISO-TP (:mod:`dbc.diag.link`). The TCU's
(:mod:`tcu.diag.uds`) and each emulator's (:mod:`ecu_emulators.diag`) are this one with their own DIDs,
fault memory and conditions.

Services (SID: sub-functions), every one also with the suppressPosRspMsgIndicationBit (0x80 on the sub-function)
where it has one:

=========  ================================  ==================================================================
SID        service                           what the server does
=========  ================================  ==================================================================
0x10       DiagnosticSessionControl          0x01 default, 0x03 extended; answers P2 = 50 ms, P2* = 5000 ms
                                             (a non-default session falls back to default after S3 = 5 s
                                             without a request, on the TCU clock)
0x3E       TesterPresent                     0x00: keeps the session
0x11       ECUReset                          0x01 hard, 0x03 soft: back to the default session and a new
                                             operation cycle of the fault memory (the node's task is not
                                             restarted: a bench ECU is a process); conditionsNotCorrect while
                                             the node is busy (the TCU: a launch is slipping)
0x22       ReadDataByIdentifier              up to 8 of the node's DIDs; requestOutOfRange if none is known
0x19       ReadDTCInformation                0x01 number by status mask, 0x02 by status mask, 0x04 snapshot
                                             record (0x01, or 0xFF all), 0x06 extended data record (0x01, 0xFF)
0x14       ClearDiagnosticInformation        group 0xFFFFFF (all) or one DTC; conditionsNotCorrect while the
                                             node is busy
0x85       ControlDTCSetting                 0x01 on, 0x02 off (status bits frozen); extended session only
=========  ================================  ==================================================================

Negative responses ``7F SID NRC``: 0x11 serviceNotSupported, 0x12 subFunctionNotSupported, 0x13
incorrectMessageLengthOrInvalidFormat, 0x22 conditionsNotCorrect, 0x31 requestOutOfRange, 0x7E
subFunctionNotSupportedInActiveSession, 0x7F serviceNotSupportedInActiveSession. SecurityAccess (0x27) is not
offered (serviceNotSupported): no service here writes anything but the fault memory. To a functional request
(``DIAG_Functional``) the NRCs 0x11, 0x12, 0x31 and 0x7E, 0x7F are not sent (ISO 14229-1 7.5).

Snapshot record 0x01 (at a DTC's first failure since a clear): the node's snapshot DIDs (none: the record is
not stored, 0x04 answers the DTC and its status alone). Extended data record 0x01: 3 bytes, the occurrence
counter, the aging counter (cycles in a row completed without a failure since the last one) and the failed
operation cycles counter.

Every node answers the identification DIDs :data:`IDENTIFICATION` (ASCII, 16 bytes, space padded:
:func:`encode_ascii`).
"""
from __future__ import annotations

import functools
import struct
from importlib.metadata import PackageNotFoundError, version
from typing import Any, Callable, Mapping

from .dtc import STATUS_AVAILABILITY, FaultMemory

__all__ = ["UdsServer", "IDENTIFICATION", "encode_ascii", "decode_ascii", "NRC", "P2_MS", "P2_STAR_MS", "S3_S",
           "DEFAULT_SESSION", "EXTENDED_SESSION", "software_version"]

DEFAULT_SESSION, EXTENDED_SESSION = 0x01, 0x03
P2_MS, P2_STAR_MS = 50, 5000
#: a non-default session without a request for this long falls back to the default session, s
S3_S = 5.0
MAX_DIDS = 8
NRC = {"serviceNotSupported": 0x11, "subFunctionNotSupported": 0x12, "incorrectMessageLength": 0x13,
       "conditionsNotCorrect": 0x22, "requestOutOfRange": 0x31, "subFunctionNotSupportedInActiveSession": 0x7E,
       "serviceNotSupportedInActiveSession": 0x7F}
_SUPPRESSED_FUNCTIONAL = {0x11, 0x12, 0x31, 0x7E, 0x7F}

#: the identification DIDs every node answers: (name, byte length, encoding)
IDENTIFICATION = {
    0xF187: ("part number", 16, "ASCII, space padded"),
    0xF189: ("software version", 16, "ASCII, space padded"),
    0xF18C: ("serial number", 16, "ASCII, space padded"),
}


def encode_ascii(v: object, length: int = 16, pad: bytes = b" ") -> bytes:
    """``str(v)`` as ASCII, cut or padded with ``pad`` to ``length`` bytes (a DID of :data:`IDENTIFICATION`)."""
    return str(v).encode("ascii", "replace")[:length].ljust(length, pad)


@functools.cache
def software_version() -> str:
    """Every node's software version (DID F189): the package's, ``mhev-launch-hil X.Y.Z``."""
    try:
        return "mhev-launch-hil " + version("mhev-launch-hil")
    except PackageNotFoundError:
        return "mhev-launch-hil"


def decode_ascii(data: bytes) -> str:
    """The text :func:`encode_ascii` encoded, its padding stripped."""
    return data.decode("ascii", "replace").rstrip()


class UdsServer:
    """The services of the module docstring over ``memory``.

    :param dids: the node's data identifiers: (name, byte length, encoding) by DID.
    :param encode: ``encode(did, value)``: the bytes of a DID's value.
    :param values: the current value of a DID of ``dids`` (as ``encode`` takes it).
    :param busy: the node cannot reset or clear now (ECUReset, ClearDiagnosticInformation are refused:
        conditionsNotCorrect; the TCU: a launch is slipping).
    :param snapshot_dids: the DIDs of snapshot record 0x01, with the snapshot's key each comes from.
    :param on_reset: called with the reset type after a positive ECUReset response was made.
    """

    def __init__(self, memory: FaultMemory, dids: Mapping[int, tuple[str, int, str]],
                 encode: Callable[[int, Any], bytes], values: Callable[[int], object],
                 busy: Callable[[], bool] = lambda: False, snapshot_dids: tuple[tuple[int, str], ...] = (),
                 on_reset: Callable[[int], None] | None = None) -> None:
        self.memory = memory
        self.dids = dids
        self.encode = encode
        self.values = values
        self.busy = busy
        self.snapshot_dids = snapshot_dids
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
        if self.busy():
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
            if did in self.dids:
                out += req[i:i + 2] + self.encode(did, self.values(did))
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
            if sub == 0x04 and rec.snapshot is not None and self.snapshot_dids:
                out += bytes((0x01, len(self.snapshot_dids))) + b"".join(
                    did.to_bytes(2, "big") + self.encode(did, rec.snapshot[key]) for did, key in self.snapshot_dids)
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
        if self.busy():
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
