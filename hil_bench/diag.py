"""A diagnostic tester on the bench's bus: ``udsoncan``'s client over ``can-isotp`` (issue 25).

:func:`open_tester` opens a UDS client to the TCU (physical ids of the DBC, its ISO-TP parameters: classic frames
padded with 0xCC, BS 0, STmin 0) with the DID codecs of :data:`tcu.diag.uds.DIDS`, so that
``client.read_data_by_identifier(0xD101)`` gives °C and a DTC's snapshot its physical values. ``udsoncan`` is the
``diag`` extra (``pip install mhev-launch-hil[diag]``); the TCU itself needs only ``can-isotp``.
"""
from __future__ import annotations

import contextlib
from typing import Iterator

import can
import isotp

from dbc.codec import Codec
from tcu.diag.link import isotp_params
from tcu.diag.uds import DIDS, decode_did

__all__ = ["open_tester", "client_config", "read_dtcs", "UDSONCAN_MISSING"]

UDSONCAN_MISSING = "udsoncan is not installed: pip install 'mhev-launch-hil[diag]' (the UDS tester)"


def _udsoncan():
    try:
        import udsoncan
        from udsoncan.client import Client
        from udsoncan.connections import PythonIsoTpConnection
    except ImportError:  # the diag extra
        raise ImportError(UDSONCAN_MISSING) from None
    return udsoncan, Client, PythonIsoTpConnection


def client_config(timeout_s: float = 2.0) -> dict:
    """udsoncan's client configuration for the TCU: every DID of :data:`tcu.diag.uds.DIDS` with its codec, the
    extended data record's 3 bytes, the request timeout ``timeout_s``."""
    udsoncan, _, _ = _udsoncan()

    class _Codec(udsoncan.DidCodec):
        def __init__(self, did: int) -> None:
            self.did = did

        def encode(self, *value) -> bytes:  # the tester writes nothing
            raise NotImplementedError

        def decode(self, payload: bytes):
            return decode_did(self.did, bytes(payload))

        def __len__(self) -> int:
            return DIDS[self.did][1]

    cfg = dict(udsoncan.configs.default_client_config)
    cfg.update(data_identifiers={did: _Codec(did) for did in DIDS}, extended_data_size=3, request_timeout=timeout_s,
               p2_timeout=timeout_s, p2_star_timeout=timeout_s, use_server_timing=False)
    return cfg


@contextlib.contextmanager
def open_tester(bus: can.BusABC, codec: Codec | None = None, node: str = "TCU", timeout_s: float = 2.0,
           functional: bool = False) -> Iterator:
    """A connected ``udsoncan.client.Client`` to ``node`` on ``bus`` (the tester's own bus object), closed on exit.

    ``functional``: requests go to the DBC's functional id (``DIAG_Functional``), single frames only.
    """
    _, Client, PythonIsoTpConnection = _udsoncan()
    roles = (codec or Codec()).diagnostics(node)
    tx = roles["Functional" if functional else "Request"].frame_id
    addr = isotp.Address(isotp.AddressingMode.Normal_11bits, txid=tx, rxid=roles["Response"].frame_id)
    stack = isotp.CanStack(bus, address=addr, params=isotp_params(max_frame_size=4095))
    conn = PythonIsoTpConnection(stack)
    with Client(conn, config=client_config(timeout_s)) as client:
        yield client


def read_dtcs(client, mask: int = 0xFF) -> list[dict]:
    """Every DTC whose status has a bit of ``mask``, as ``{code: "0x...", status: int}`` (ReadDTCInformation 0x02)."""
    resp = client.get_dtc_by_status_mask(mask)
    return [{"code": f"0x{d.id:06X}", "status": d.status.get_byte_as_int()} for d in resp.service_data.dtcs]
