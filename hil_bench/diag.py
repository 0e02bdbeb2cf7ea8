"""A diagnostic tester on the bench's bus: ``udsoncan``'s client over ``can-isotp`` (issue 25).

:func:`open_tester` opens a UDS client to the TCU, or to an emulated ECU (``node="EM_INV"``: each answers the
identification DIDs F187, F189, F18C, which the TCU's codecs decode too) (physical ids of the DBC, its ISO-TP
parameters: classic frames
padded with 0xCC, BS 0, STmin 0) with the DID codecs of :data:`tcu.diag.uds.DIDS`, so that
``client.read_data_by_identifier(0xD101)`` gives °C and a DTC's snapshot its physical values. ``udsoncan`` is the
``diag`` extra (``pip install mhev-launch-hil[diag]``); the TCU itself needs only ``can-isotp``.
"""
from __future__ import annotations

import contextlib
import time
from typing import Iterator

import can
import isotp

from dbc.codec import Codec
from dbc.diag.dtc import format_dtc
from dbc.diag.link import isotp_params
from tcu.diag.uds import DIDS, decode_did

__all__ = ["open_tester", "client_config", "read_dtcs", "LockstepTester", "dtcs_of", "read_dtcs_after_run", "dtc_cell",
           "FAILED_MASK", "UDSONCAN_MISSING", "udsoncan_available"]

UDSONCAN_MISSING = "udsoncan is not installed: pip install 'mhev-launch-hil[diag]' (the UDS tester)"


def _udsoncan():
    try:
        import udsoncan
        from udsoncan.client import Client
        from udsoncan.connections import PythonIsoTpConnection
    except ImportError:  # the diag extra
        raise ImportError(UDSONCAN_MISSING) from None
    return udsoncan, Client, PythonIsoTpConnection


def udsoncan_available() -> bool:
    """udsoncan (the ``diag`` extra) can be imported."""
    try:
        _udsoncan()
    except ImportError:
        return False
    return True


def client_config(timeout_s: float = 2.0) -> dict:
    """udsoncan's client configuration for the TCU: every DID of :data:`tcu.diag.uds.DIDS` with its codec, the
    extended data record's 3 bytes, the request timeout ``timeout_s``."""
    udsoncan, _, _ = _udsoncan()

    class _Codec(udsoncan.DidCodec):  # type: ignore[name-defined]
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
    stack = isotp.CanStack(bus, address=addr, params=isotp_params(max_frame_size=4095, wait_func=time.sleep,
                                                                        logger_name="isotp"))
    conn = PythonIsoTpConnection(stack)
    with Client(conn, config=client_config(timeout_s)) as client:
        yield client


def read_dtcs(client, mask: int = 0xFF) -> list[dict]:
    """Every DTC whose status has a bit of ``mask``, as ``{code: "0x...", status: int}`` (ReadDTCInformation 0x02)."""
    resp = client.get_dtc_by_status_mask(mask)
    return [{"code": f"0x{d.id:06X}", "status": d.status.get_byte_as_int()} for d in resp.service_data.dtcs]


class LockstepTester:
    """A tester polled like a node of a lockstep run (an ``extra`` node of :func:`ecu_emulators.runner.run_lockstep`):
    it sends the UDS requests of ``script`` (``(t, request bytes)``, ``t`` in simulated seconds: it counts the
    plant's ``VEH_Speeds`` frames, one a tick) over ``can-isotp``'s non-threaded stack, and keeps every response,
    ``(t, request, response)``: deterministic, as the run is. Requests are best built with udsoncan
    (``udsoncan.services.X.make_request(...).get_payload()``) and responses read with
    ``udsoncan.Response.from_payload``. :meth:`exchange` sends one request after the run, pumping the TCU.
    """

    def __init__(self, bus: can.BusABC, codec: Codec | None = None, script=(), node: str = "TCU",
                 tick_s: float | None = None) -> None:
        import collections

        codec = codec or Codec()
        roles = codec.diagnostics(node)
        self.bus = bus
        self.script = sorted(script, key=lambda r: r[0])
        self.responses: list[tuple[float, bytes, bytes]] = []
        self._trigger = codec.by_name["VEH_Speeds"].frame_id
        self._resp_id = roles["Response"].frame_id
        self._tick_s = tick_s or codec.tick_s
        self.ticks = 0
        self._rx: collections.deque = collections.deque()
        self._pending: bytes | None = None
        addr = isotp.Address(isotp.AddressingMode.Normal_11bits, txid=roles["Request"].frame_id, rxid=self._resp_id)
        self.stack = isotp.TransportLayerLogic(lambda timeout: self._rx.popleft() if self._rx else None,
                                               lambda m: bus.send(can.Message(arbitration_id=m.arbitration_id,
                                                                              data=bytes(m.data), is_extended_id=False)),
                                               addr, params=isotp_params(max_frame_size=4095))

    @property
    def t(self) -> float:
        return self.ticks * self._tick_s

    def poll(self) -> int:
        n = 0
        while True:
            msg = self.bus.recv(0.0)
            if msg is None:
                break
            n += 1
            if msg.arbitration_id == self._trigger:
                self.ticks += 1
            elif msg.arbitration_id == self._resp_id:
                self._rx.append(isotp.CanMessage(arbitration_id=msg.arbitration_id, dlc=len(msg.data),
                                                 data=bytes(msg.data)))
        self.stack.process()
        resp = self.stack.recv()
        if resp is not None and self._pending is not None:
            self.responses.append((self.t, self._pending, bytes(resp)))
            self._pending = None
        if self._pending is None and self.script and self.script[0][0] <= self.t + 1e-9:
            self._pending = self.script.pop(0)[1]
            self.stack.send(self._pending)
            self.stack.process()
        return n

    def exchange(self, request: bytes, pump, rounds: int = 2000) -> bytes | None:
        """Send ``request`` now and return its response (None: none within ``rounds`` of ``pump()``, which
        must let the TCU handle its frames, e.g. ``tcu.poll``)."""
        self.script.insert(0, (0.0, request))
        start = len(self.responses)
        for _ in range(rounds):
            self.poll()
            pump()
            if len(self.responses) > start:
                return self.responses[-1][2]
        return None


#: the status bits of a DTC that failed since the last clear, now or before (hil-launch reads these):
#: testFailed, ...ThisOperationCycle, pending, confirmed, ...SinceLastClear, warningIndicatorRequested
FAILED_MASK = 0xAF


def dtcs_of(payload: bytes) -> list[dict]:
    """The DTCs of a ReadDTCInformation 0x02 response, as ``{code: "0x...", status: int}`` (udsoncan's parse)."""
    udsoncan, _, _ = _udsoncan()
    from udsoncan import services

    resp = udsoncan.Response.from_payload(payload)
    if not resp.positive:
        raise ValueError(f"ReadDTCInformation refused: NRC 0x{resp.code:02X} ({resp.code_name})")
    rdtci = services.ReadDTCInformation
    rdtci.interpret_response(resp, subfunction=rdtci.Subfunction.reportDTCByStatusMask)
    return [{"code": f"0x{d.id:06X}", "status": d.status.get_byte_as_int()} for d in resp.service_data.dtcs]


def dtc_cell(run: dict) -> str:
    """The DTCs a tester read at the end of ``run``: the TCU's (``dtcs``), then each emulated ECU's that has one
    (``ecu_dtcs``) as ``NODE:CODE``, SAE J2012 form; "" for none."""
    tcu = [format_dtc(int(d["code"], 16)) for d in run.get("dtcs") or ()]
    ecus = [f"{node}:{format_dtc(int(d['code'], 16))}" for node, found in (run.get("ecu_dtcs") or {}).items()
            for d in found]
    return " ".join(tcu + ecus)


def read_dtcs_after_run(new_bus, tcu, codec: Codec | None = None, mask: int = FAILED_MASK,
                        node: str = "TCU") -> list[dict]:
    """At the end of a lockstep run: a tester on a bus of its own (``new_bus(**kw)``) asks DBC node ``node`` (the
    TCU, or an emulated ECU: ``tcu`` is then that emulator's bus node) for its DTCs whose status has a bit of
    ``mask`` (ReadDTCInformation 0x02) and waits for the answer, the node pumped by its own ``poll``.

    :raises ImportError: udsoncan is not installed (:data:`UDSONCAN_MISSING`).
    :raises RuntimeError: the node did not answer.
    """
    _udsoncan()
    codec = codec or Codec()
    resp_id = codec.diagnostics(node)["Response"].frame_id
    bus = new_bus(can_filters=[{"can_id": resp_id, "can_mask": 0x7FF, "extended": False}])
    payload = LockstepTester(bus, codec, node=node).exchange(bytes((0x19, 0x02, mask)), tcu.poll)
    if payload is None:
        raise RuntimeError(f"the {node} did not answer ReadDTCInformation")
    return dtcs_of(payload)
