"""A node's UDS server on the bus: ISO-TP (ISO 15765-2) by ``can-isotp``, without a thread of its own.

``can-isotp``'s :class:`isotp.TransportLayerLogic` is the protocol's state machine alone; its ``process()`` runs
from the node's own loop: on every diagnostic frame the node receives (:meth:`DiagLink.on_frame`), and, while
a transfer or a timer is under way (:attr:`DiagLink.busy`), once a step and once a loop turn (the TCU:
:func:`tcu.__main__.serve`; an emulator: each poll). No thread can delay a node's task; with no tester on the
bus nothing here runs at all.

Addressing (the DBC's diagnostic messages, :meth:`dbc.codec.Codec.diagnostics`: a node's physical request,
its response and the functional ``DIAG_Functional``; normal 11-bit addressing): physical requests on the
node's request id, the responses on its response id, functional requests on 0x7DF (single frames only: the
functional stack listens, never sends; its requests are answered on the response id). Classic CAN frames of 8
bytes, padded with 0xCC, also on a CAN FD bus with SecOC. The node's flow control to a tester's multi-frame
request: BS 0 (one block), STmin 0; it takes at most :data:`MAX_REQUEST` bytes (a longer first frame is
answered with an overflow flow control). Its own multi-frame responses follow the tester's flow control; a
tester asking it to wait (FC WAIT) ends the transfer (WFTmax 0). N_Bs and N_Cr 1000 ms.

The diagnostic frames carry neither E2E nor SecOC, as on real cars: a tester is plugged in from outside the
car's key distribution (it holds no SecOC key and counts no alive counter), ISO-TP brings its own sequence
numbers and lengths, and UDS answers only what the ECU's state allows (a session, conditions). The other
nodes do not receive a node's requests: they are frames of the matrix for another node, dropped unread.
"""
from __future__ import annotations

import logging
import time
from collections import deque
from typing import Callable

import can
import isotp

from ..codec import Codec
from ..node import frame_fault
from .uds import UdsServer

__all__ = ["DiagLink", "PADDING", "MAX_REQUEST", "isotp_params", "LOGGER"]

PADDING = 0xCC
#: the longest request a node takes, bytes (ReadDataByIdentifier of 8 DIDs is 17)
MAX_REQUEST = 64


#: can-isotp's logger for the nodes' stacks: it warns of every protocol error it meets, which a tester sending
#: garbage would make a line on stderr a frame (and the cost of writing it); they are counted instead
#: (:attr:`DiagLink.errors`, ``tcu``'s diagnostics line at its end)
LOGGER = "dbc.diag.isotp"
_log = logging.getLogger(LOGGER)
_log.setLevel(logging.ERROR)
_log.propagate = False
_log.addHandler(logging.NullHandler())


def isotp_params(**kw) -> dict:
    """The nodes' ISO-TP parameters (module docstring), ``kw`` on top."""
    # wait_func: what can-isotp's own thread sleeps with between frames; without that thread it is never called,
    # but the parameters' check calls it once (time.sleep(0.001): 1 ms each time a stack is built and checked)
    return {"stmin": 0, "blocksize": 0, "tx_padding": PADDING, "tx_data_min_length": 8, "tx_data_length": 8,
            "wftmax": 0, "max_frame_size": MAX_REQUEST, "rx_flowcontrol_timeout": 1000,
            "rx_consecutive_frame_timeout": 1000, "can_fd": False, "wait_func": _no_wait, "logger_name": LOGGER, **kw}


def _no_wait(seconds: float) -> None:
    """The stack's sleep: none (it runs in the node's loop, which never sleeps for it)."""


class DiagLink:
    """ISO-TP between the bus and ``server``.

    :param send: puts a classic CAN frame (``can.Message``) on the bus.
    :param clock: the node's clock, s (the server's session timer).
    :param physical_rx, response_tx, functional_rx: the node's ids (:meth:`DiagLink.for_node` reads them from
        the DBC).
    """

    def __init__(self, server: UdsServer, send: Callable[[can.Message], None], clock: Callable[[], float],
                 physical_rx: int, response_tx: int, functional_rx: int) -> None:
        self.server = server
        self._send = send
        self._clock = clock
        self.ids = {physical_rx: False, functional_rx: True}
        self._rx: dict[bool, deque] = {False: deque(), True: deque()}
        self.errors: dict[str, int] = {}
        self.frames_in = self.frames_out = 0
        self._phys = isotp.TransportLayerLogic(
            lambda timeout: self._pop(False), self._tx, isotp.Address(isotp.AddressingMode.Normal_11bits,
                                                                       txid=response_tx, rxid=physical_rx),
            error_handler=self._error, params=isotp_params())
        self._func = isotp.TransportLayerLogic(
            lambda timeout: self._pop(True), self._tx, isotp.Address(isotp.AddressingMode.Normal_11bits,
                                                                      txid=response_tx, rxid=functional_rx),
            error_handler=self._error, params=isotp_params(listen_mode=True, max_frame_size=7))
        #: CPU time of the longest single :meth:`process`, s (what a diag frame can cost the node's loop)
        self.cpu_max_s = 0.0
        #: a transfer, a timer or a request is under way: :meth:`process` must run again (an attribute, read
        #: every step and every poll: with no tester it stays False and nothing of ISO-TP runs)
        self.busy = False

    @classmethod
    def for_node(cls, codec: Codec, node: str, server: UdsServer, send: Callable[[can.Message], None],
                 clock: Callable[[], float]) -> "DiagLink":
        """The link of DBC node ``node``, on its diagnostic ids (:meth:`dbc.codec.Codec.diagnostics`).

        :raises KeyError: the DBC gives ``node`` no request, response or functional message.
        """
        roles = codec.diagnostics(node)
        missing = [r for r in ("Request", "Response", "Functional") if r not in roles]
        if missing:
            raise KeyError(f"{codec.path}: no diagnostic {', '.join(missing)} message for {node}")
        return cls(server, send, clock, roles["Request"].frame_id, roles["Response"].frame_id,
                   roles["Functional"].frame_id)

    def _under_way(self) -> bool:
        """A transfer, a timer or a request is under way in a stack (asked after each :meth:`process`)."""
        p = self._phys
        return (p.transmitting() or p.is_rx_active() or p.available() or self._func.available()
                or bool(self._rx[False]) or bool(self._rx[True]))

    def take(self, msg: can.Message) -> bool:
        """Take ``msg`` if it is this link's: a valid 11-bit frame on one of its request ids (:meth:`on_frame`),
        before the node's matrix checks (ISO-TP, no E2E, no SecOC); ``False`` for every other frame."""
        if msg.arbitration_id not in self.ids or msg.is_extended_id or frame_fault(msg) is not None:
            return False
        self.on_frame(msg)
        return True

    def on_frame(self, msg: can.Message) -> None:
        """A frame on one of the diagnostic request ids (a tester's request, or its flow control)."""
        functional = self.ids.get(msg.arbitration_id)
        if functional is None:
            return
        self.frames_in += 1
        self._rx[functional].append(isotp.CanMessage(arbitration_id=msg.arbitration_id, dlc=len(msg.data),
                                                     data=bytes(msg.data), extended_id=msg.is_extended_id,
                                                     is_fd=msg.is_fd, bitrate_switch=msg.bitrate_switch))
        self.process(functional)

    def process(self, functional: bool | None = None) -> None:
        """Advance the ISO-TP stacks and answer every complete request: the physical one always (it sends every
        response), the functional one when a frame came for it (``functional`` True) or waits in its queue."""
        t0 = time.thread_time()
        stacks = ((True, self._func), (False, self._phys)) if functional or self._rx[True] else ((False, self._phys),)
        for func, stack in stacks:
            try:
                stack.process()
            except Exception as exc:  # never the node's loop: the transfer is dropped, the error counted
                self._error(exc)
                stack.reset()
            while stack.available():
                req = stack.recv()
                if req is None:
                    break
                resp = self.server.handle(bytes(req), self._clock(), func)
                if resp is not None:
                    try:
                        self._phys.send(resp)
                        self._phys.process()
                    except Exception as exc:  # e.g. a response while the last one is still sent
                        self._error(exc)
        self.busy = self._under_way()
        dt = time.thread_time() - t0
        if dt > self.cpu_max_s:
            self.cpu_max_s = dt

    def _pop(self, functional: bool) -> isotp.CanMessage | None:
        q = self._rx[functional]
        return q.popleft() if q else None

    def _tx(self, m: isotp.CanMessage) -> None:
        self.frames_out += 1
        self._send(can.Message(arbitration_id=m.arbitration_id, data=bytes(m.data), is_extended_id=False,
                               is_fd=False))

    def _error(self, exc: Exception) -> None:
        kind = type(exc).__name__
        self.errors[kind] = self.errors.get(kind, 0) + 1
