"""The TCU's UDS server on the bus: ISO-TP (ISO 15765-2) by ``can-isotp``, without a thread of its own.

``can-isotp``'s :class:`isotp.TransportLayerLogic` is the protocol's state machine alone; its ``process()`` runs
here from the TCU's own loop: on every diagnostic frame the TCU receives (:meth:`DiagLink.on_frame`), and, while
a transfer or a timer is under way (:attr:`DiagLink.busy`), once a control step and once a loop turn of
:func:`tcu.__main__.serve`. No thread can delay the 10 ms control step; with no tester on the bus nothing
here runs at all.

Addressing (the DBC's ``TCU_DiagRequest``, ``TCU_DiagResponse``, ``DIAG_Functional``; normal 11-bit
addressing): physical requests on 0x7E1, the responses on 0x7E9, functional requests on 0x7DF (single frames
only: the functional stack listens, never sends; its requests are answered on 0x7E9). Classic CAN frames of 8
bytes, padded with 0xCC, also on a CAN FD bus with SecOC. The TCU's flow control to a tester's multi-frame
request: BS 0 (one block), STmin 0; it takes at most :data:`MAX_REQUEST` bytes (a longer first frame is
answered with an overflow flow control). Its own multi-frame responses follow the tester's flow control; a
tester asking it to wait (FC WAIT) ends the transfer (WFTmax 0). N_Bs and N_Cr 1000 ms.

The diagnostic frames carry neither E2E nor SecOC, as on real cars: a tester is plugged in from outside the
car's key distribution (it holds no SecOC key and counts no alive counter), ISO-TP brings its own sequence
numbers and lengths, and UDS answers only what the ECU's state allows (a session, conditions). The other
nodes do not receive them: they are frames of the matrix for another node, dropped unread.
"""
from __future__ import annotations

import logging
import time
from collections import deque
from typing import Callable

import can
import isotp

from .uds import UdsServer

__all__ = ["DiagLink", "PHYSICAL_RX", "FUNCTIONAL_RX", "RESPONSE_TX", "PADDING", "MAX_REQUEST", "isotp_params"]

PADDING = 0xCC
#: the longest request the TCU takes, bytes (ReadDataByIdentifier of 8 DIDs is 17)
MAX_REQUEST = 64
#: the ids, when the DBC does not say otherwise (:func:`tcu.bus_io` reads them from it)
PHYSICAL_RX, RESPONSE_TX, FUNCTIONAL_RX = 0x7E1, 0x7E9, 0x7DF


#: can-isotp's logger for the TCU's stacks: it warns of every protocol error it meets, which a tester sending
#: garbage would make a line on stderr a frame (and the cost of writing it); they are counted instead
#: (:attr:`DiagLink.errors`, ``tcu``'s diagnostics line at its end)
LOGGER = "tcu.diag.isotp"
_log = logging.getLogger(LOGGER)
_log.setLevel(logging.ERROR)
_log.propagate = False
_log.addHandler(logging.NullHandler())


def isotp_params(**kw) -> dict:
    """The TCU's ISO-TP parameters (module docstring), ``kw`` on top."""
    # wait_func: what can-isotp's own thread sleeps with between frames; without that thread it is never called,
    # but the parameters' check calls it once (time.sleep(0.001): 1 ms each time a stack is built and checked)
    return {"stmin": 0, "blocksize": 0, "tx_padding": PADDING, "tx_data_min_length": 8, "tx_data_length": 8,
            "wftmax": 0, "max_frame_size": MAX_REQUEST, "rx_flowcontrol_timeout": 1000,
            "rx_consecutive_frame_timeout": 1000, "can_fd": False, "wait_func": _no_wait, "logger_name": LOGGER, **kw}


def _no_wait(seconds: float) -> None:
    """The stack's sleep: none (it runs in the TCU's loop, which never sleeps for it)."""


class DiagLink:
    """ISO-TP between the bus and ``server``.

    :param send: puts a classic CAN frame (``can.Message``) on the bus.
    :param clock: the TCU clock, s (the server's session timer).
    """

    def __init__(self, server: UdsServer, send: Callable[[can.Message], None], clock: Callable[[], float],
                 physical_rx: int = PHYSICAL_RX, response_tx: int = RESPONSE_TX,
                 functional_rx: int = FUNCTIONAL_RX) -> None:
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
        #: CPU time of the longest single :meth:`process`, s (what a diag frame can cost the TCU's loop)
        self.cpu_max_s = 0.0
        #: a transfer, a timer or a request is under way: :meth:`process` must run again (an attribute, read
        #: every step and every poll: with no tester it stays False and nothing of ISO-TP runs)
        self.busy = False

    def _under_way(self) -> bool:
        """A transfer, a timer or a request is under way in a stack (asked after each :meth:`process`)."""
        p = self._phys
        return (p.transmitting() or p.is_rx_active() or p.available() or self._func.available()
                or bool(self._rx[False]) or bool(self._rx[True]))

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
            except Exception as exc:  # never the TCU's loop: the transfer is dropped, the error counted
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
