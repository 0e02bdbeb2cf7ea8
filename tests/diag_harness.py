"""A node served as its own loop serves it, for the UDS tests: a thread hands every frame of its bus to the node
and runs its ISO-TP link while a transfer is under way; the test steps the node between two frames (the lock)."""
from __future__ import annotations

import threading

import can


class Served:
    """``node`` on ``bus`` with its diagnostic ``link`` (:class:`dbc.diag.link.DiagLink`), served by a thread."""

    def __init__(self, bus: can.BusABC, node, link) -> None:
        self.bus = bus
        self.node = node
        self.link = link
        self._stop = threading.Event()
        self.lock = threading.Lock()
        self.errors: list[BaseException] = []
        self._th = threading.Thread(target=self._run, daemon=True)
        self._th.start()

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                msg = self.bus.recv(0.001)
                with self.lock:
                    if msg is not None:
                        self.node.on_frame(msg)
                    if self.link.busy:
                        self.link.process()
        except BaseException as exc:  # the test fails on it
            self.errors.append(exc)

    def close(self) -> None:
        self._stop.set()
        self._th.join(5)
        self.bus.shutdown()
        assert not self.errors, self.errors
