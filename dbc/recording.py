"""Recording conventions every node shares, and a column-buffered Rerun writer.

* application id :data:`APP_ID`, timeline :data:`TIMELINE` (``sim_time``, a duration in s);
* entity paths: ``/bus/<Message>/<Signal>`` for every decoded frame, ``/tcu/...`` for the
  controller's internals, ``/plant/...`` for the plant's truth, all under an optional
  run prefix (``/<scenario>/<mode>``) so that comparison runs overlay in one plot.

:class:`ColumnRecorder` buffers scalars per entity and sends them with
``RecordingStream.send_columns`` (about 0.2 µs a scalar, against 30 µs for ``log``);
call :meth:`ColumnRecorder.flush` now and then so a stopped run loses little.
"""
from __future__ import annotations

from typing import Mapping

import numpy as np
import rerun as rr

__all__ = ["APP_ID", "TIMELINE", "bus_path", "ColumnRecorder"]

APP_ID = "mhev_launch_hil"
TIMELINE = "sim_time"


def bus_path(message: str, signal: str) -> str:
    """Entity path of a decoded signal: ``/bus/<Message>/<Signal>``."""
    return f"/bus/{message}/{signal}"


class ColumnRecorder:
    """Buffer scalars per entity path (under ``prefix``) and send them as columns.

    :param rec: the run's own recording stream (never the global one), or ``None`` to
        keep the data in memory only (tests, benchmarks with logging off).
    """

    def __init__(self, rec: rr.RecordingStream | None, prefix: str = "") -> None:
        self.rec = rec
        self.prefix = prefix.rstrip("/")
        self._t: dict[str, list[float]] = {}
        self._v: dict[str, list[float]] = {}
        self.sent = 0

    def scalar(self, path: str, t: float, value: float) -> None:
        """Record ``value`` at sim time ``t`` (s) under ``prefix + path``."""
        ts = self._t.get(path)
        if ts is None:
            ts = self._t[path] = []
            self._v[path] = []
        ts.append(t)
        self._v[path].append(value)

    def signals(self, t: float, message: str, values: Mapping[str, float]) -> None:
        """Record every signal of one decoded frame under ``/bus/<Message>/<Signal>``."""
        for sig, v in values.items():
            self.scalar(f"/bus/{message}/{sig}", t, v)

    def flush(self) -> None:
        """Send what is buffered, one ``send_columns`` per entity, and clear the buffer."""
        if self.rec is not None:
            for path, ts in self._t.items():
                if ts:
                    self.rec.send_columns(
                        self.prefix + path,
                        indexes=[rr.TimeColumn(TIMELINE, duration=np.asarray(ts, dtype=np.float64))],
                        columns=rr.Scalars.columns(scalars=np.asarray(self._v[path], dtype=np.float64)),
                    )
                    self.sent += len(ts)
        for path in self._t:
            self._t[path] = []
            self._v[path] = []
