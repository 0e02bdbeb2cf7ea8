"""The TCU's UDS server (ISO 14229-1): the generic server of :mod:`dbc.diag.uds` (every service, session, NRC,
the fault memory's reads) with the TCU's data identifiers, its snapshot record and its condition: ECUReset and
ClearDiagnosticInformation are refused (conditionsNotCorrect) while a launch is slipping.

Snapshot record 0x01 (at a DTC's first failure since a clear): 5 DIDs, D110 ω_e, D111 ω_c, D101 θ̂_cm,
D112 launch phase, D113 SOC. Extended data record 0x01: 3 bytes, the occurrence counter, the aging counter
and the failed operation cycles counter (:mod:`dbc.diag.uds`).
"""
from __future__ import annotations

import math
import struct
from typing import Callable

from dbc.diag.uds import IDENTIFICATION, NRC, P2_MS, P2_STAR_MS, S3_S, decode_ascii, encode_ascii
from dbc.diag.uds import UdsServer as _UdsServer

from .dtc import FaultMemory

__all__ = ["UdsServer", "DIDS", "SNAPSHOT_DIDS", "encode_did", "decode_did", "NRC", "P2_MS", "P2_STAR_MS", "S3_S"]

#: data identifiers: (name, byte length, encoding); the values come from the TCU (``values``), in the units
#: named here; every multi-byte value is big endian
DIDS = {
    **IDENTIFICATION,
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
    if did in IDENTIFICATION:
        return encode_ascii(v)
    if did == 0xF190:
        return encode_ascii(v, 17, b"0")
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
    if did in IDENTIFICATION or did == 0xF190:
        return decode_ascii(data)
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


class UdsServer(_UdsServer):
    """The TCU's server over ``memory``.

    :param values: the current value of a DID of :data:`DIDS` (as :func:`encode_did` takes it).
    :param slipping: a launch is slipping now (ECUReset, ClearDiagnosticInformation are refused then).
    :param on_reset: called with the reset type after a positive ECUReset response was made.
    """

    def __init__(self, memory: FaultMemory, values: Callable[[int], object], slipping: Callable[[], bool],
                 on_reset: Callable[[int], None] | None = None) -> None:
        super().__init__(memory, DIDS, encode_did, values, slipping, SNAPSHOT_DIDS, on_reset)
