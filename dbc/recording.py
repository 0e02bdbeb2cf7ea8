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

import os
import socket
import sys
import urllib.parse
from concurrent.futures import ThreadPoolExecutor
from typing import Mapping

import numpy as np
import rerun as rr

__all__ = ["APP_ID", "TIMELINE", "bus_path", "run_prefix", "ColumnRecorder", "RecordingError", "open_recording",
           "close_recording", "add_recording_arguments", "record_rx_counts", "viewer_address"]

APP_ID = "mhev_launch_hil"
TIMELINE = "sim_time"


def run_prefix(scenario: str, mode: str, controller: str = "mpc") -> str:
    """Recording prefix of one run: ``/<scenario>/<mode>`` for the MPC (the blueprint's panels,
    :mod:`dbc.blueprint`), ``/<scenario>/<mode>-<controller>`` for another law. Separate processes
    (``python -m ecu_emulators``, ``tcu``) record under ``/<scenario>/<mode>`` whatever the law: one
    run, one controller."""
    return f"/{scenario}/{mode}" if controller == "mpc" else f"/{scenario}/{mode}-{controller}"


def bus_path(message: str, signal: str) -> str:
    """Entity path of a decoded signal: ``/bus/<Message>/<Signal>``."""
    return f"/bus/{message}/{signal}"


#: one entity's buffered samples: (path, sim times s, values)
Column = tuple[str, "list[float] | np.ndarray", "list[float] | np.ndarray"]


class ColumnRecorder:
    """Buffer scalars per entity path (under ``prefix``) and send them as columns.

    :param rec: the run's own recording stream (never the global one), or ``None`` to
        keep the data in memory only (tests, benchmarks with logging off).

    Three ways in, the same columns out: :meth:`scalar` (one path), :meth:`row` (a constant tuple of paths
    sampled at one time: their buffers are looked up once per flush) and :meth:`signals` (a decoded frame:
    one time stamp and one row of values per frame, split into the ``/bus/<Message>/<Signal>`` columns
    at :meth:`flush`).
    """

    def __init__(self, rec: rr.RecordingStream | None, prefix: str = "", background: bool = False) -> None:
        self.rec = rec
        self.prefix = prefix.rstrip("/")
        self._t: dict[str, list[float]] = {}
        self._v: dict[str, list[float]] = {}
        #: paths tuple -> (its sample times, one tuple of values per sample) (:meth:`row`), until the next flush
        self._rows: dict[tuple[str, ...], tuple[list[float], list[tuple]]] = {}
        #: message -> (its signal names in frame order, frame times, one tuple of values per frame)
        self._frames: dict[str, tuple[tuple[str, ...], list[float], list[tuple]]] = {}
        self.sent = 0
        # real time: hand the buffers to one worker thread (order kept) instead of sending in the task
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="rerun-flush") if background else None

    def scalar(self, path: str, t: float, value: float) -> None:
        """Record ``value`` at sim time ``t`` (s) under ``prefix + path``."""
        ts = self._t.get(path)
        if ts is None:
            ts = self._t[path] = []
            self._v[path] = []
        ts.append(t)
        self._v[path].append(value)

    def row(self, t: float, paths: tuple[str, ...], values) -> None:
        """Record ``values[i]`` under ``paths[i]`` at sim time ``t`` (s), for every i: :meth:`scalar` for each,
        with ``paths`` a tuple built once. Buffered as one tuple a sample (split into the paths' columns at
        :meth:`flush`, as :meth:`signals`' frames); a path that also gets :meth:`scalar` samples is sent as two
        columns, the same samples.

        :raises ValueError: not one value per path.
        """
        values = tuple(values)
        if len(values) != len(paths):
            raise ValueError(f"row: expected {len(paths)} values for the paths {paths[:3]}..., got {len(values)}")
        entry = self._rows.get(paths)
        if entry is None:
            entry = self._rows[paths] = ([], [])
        entry[0].append(t)
        entry[1].append(values)

    def signals(self, t: float, message: str, values: Mapping[str, float]) -> None:
        """Record every signal of one decoded frame under ``/bus/<Message>/<Signal>``."""
        entry = self._frames.get(message)
        if entry is None:
            entry = self._frames[message] = (tuple(values), [], [])
        names, ts, rows = entry
        if len(values) == len(names):
            try:
                rows.append(tuple([values[n] for n in names]))
                ts.append(t)
                return
            except KeyError:
                pass
        for sig, v in values.items():  # not the message's usual signals: each on its own
            self.scalar(bus_path(message, sig), t, v)

    def _columns(self) -> list[Column]:
        """Everything buffered as (path, times, values), and the buffers emptied."""
        batch: list[Column] = [(p, ts, self._v[p]) for p, ts in self._t.items() if ts]
        for paths, (ts, rows) in self._rows.items():
            if ts:
                cols = np.array(rows, dtype=np.float64).reshape(len(ts), len(paths))
                times = np.asarray(ts, dtype=np.float64)
                batch += [(p, times, cols[:, i]) for i, p in enumerate(paths)]
        for message, (names, ts, rows) in self._frames.items():
            if ts:
                cols = np.array(rows, dtype=np.float64).reshape(len(ts), len(names))
                times = np.asarray(ts, dtype=np.float64)
                batch += [(bus_path(message, n), times, cols[:, i]) for i, n in enumerate(names)]
        self._t = {p: [] for p in self._t}
        self._v = {p: [] for p in self._v}
        self._rows = {}
        self._frames = {}
        return batch

    def flush(self) -> None:
        """Send what is buffered, one ``send_columns`` per entity (about 60-120 µs a call, so
        flush every hundred samples or so), and clear the buffer."""
        batch = self._columns()
        if self.rec is None or not batch:
            return
        if self._pool is not None:
            self._pool.submit(self._send, batch)
        else:
            self._send(batch)

    def close(self) -> None:
        """Flush and wait until everything buffered has been handed to the recording stream."""
        self.flush()
        if self._pool is not None:
            self._pool.shutdown(wait=True)

    def _send(self, batch: list[Column]) -> None:
        rec = self.rec
        assert rec is not None  # flush() sends nothing without a stream
        for path, ts, vs in batch:
            rec.send_columns(
                self.prefix + path,
                indexes=[rr.TimeColumn(TIMELINE, duration=np.asarray(ts, dtype=np.float64))],
                columns=rr.Scalars.columns(scalars=np.asarray(vs, dtype=np.float64)),
            )
            self.sent += len(ts)
        # start Rerun's own batcher-to-sink flush now (not waited for: its writer is not ours), rather
        # than when its batcher's thresholds next fire
        rec.flush(timeout_sec=0.0)


#: recording id shared by default by every process of one bench run, so their streams and
#: their ``.rrd`` files merge into one recording in the viewer
DEFAULT_RECORDING_ID = "mhev-launch-hil-bench"
DEFAULT_VIEWER_URL = "rerun+http://127.0.0.1:9876/proxy"


def add_recording_arguments(parser, save_default: str | None = None) -> None:
    """``--save``, ``--connect``/``--spawn`` and ``--recording-id``, the same in every program."""
    g = parser.add_argument_group("recording (Rerun)")
    save = g.add_mutually_exclusive_group() if save_default else g
    save.add_argument("--save", default=save_default, metavar="FILE.rrd",
                      help="write a Rerun recording" + (f" (default {save_default})" if save_default else ""))
    if save_default:
        save.add_argument("--no-save", dest="save", action="store_const", const=None,
                          help=f"write no recording file (not even {save_default})")
    view = g.add_mutually_exclusive_group()
    view.add_argument("--connect", metavar="URL", nargs="?", const=DEFAULT_VIEWER_URL,
                      help=f"stream live to a running Rerun viewer (default URL {DEFAULT_VIEWER_URL})")
    view.add_argument("--spawn", action="store_true", help="start a Rerun viewer and stream to it")
    g.add_argument("--recording-id", default=None, metavar="ID",
                   help="Rerun recording id; processes that share it stream into, and their .rrd files open as, "
                        f"one recording (default {DEFAULT_RECORDING_ID!r} for separate processes)")


class RecordingError(ValueError):
    """A recording option that cannot work (a viewer URL that is not one); exit status 2."""


def viewer_address(url: str) -> tuple[str, int]:
    """``(host, port)`` of a Rerun viewer's gRPC URL such as ``rerun+http://127.0.0.1:9876/proxy``.

    :raises RecordingError: naming the URL and the form that was expected.
    """
    u = urllib.parse.urlsplit(url)
    try:
        port = u.port
    except ValueError:
        port = None
    if u.scheme not in ("rerun+http", "rerun+https", "rerun") or not u.hostname or port is None:
        raise RecordingError(f"--connect {url!r}: expected a Rerun viewer URL like {DEFAULT_VIEWER_URL}")
    return u.hostname, port


def _reachable(host: str, port: int, timeout_s: float = 1.0) -> bool:
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return True
    except OSError:
        return False


def open_recording(args, recording_id: str, blueprint=None, prog: str = APP_ID) -> rr.RecordingStream | None:
    """The run's own recording stream with the sinks the options ask for, or ``None`` for none.

    A live viewer that is not there (``--connect`` to a closed port, ``--spawn`` without a display or
    a viewer that does not start) is said on stderr and left out; the job goes on with the other
    sinks (``--save``), so it never hangs on a viewer at its end.

    :raises RecordingError: for a ``--connect`` URL that is not a viewer URL.
    """
    url = getattr(args, "connect", None)
    if not (args.save or url or getattr(args, "spawn", False)):
        return None
    address = viewer_address(url) if url else None  # a bad URL is refused before any file is made
    sinks: list = []
    if args.save:
        sinks.append(rr.FileSink(args.save))
    rec = rr.RecordingStream(APP_ID, recording_id=recording_id)
    if address is not None:
        if _reachable(*address):
            sinks.append(rr.GrpcSink(url))
        else:
            print(f"{prog}: no Rerun viewer at {url} (start one with `rerun`, or `rerun --serve-grpc` without a "
                  f"display); going on without the live stream" + (f", recording to {args.save}" if args.save else ""),
                  file=sys.stderr)
    elif getattr(args, "spawn", False):
        if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            print(f"{prog}: --spawn: no display (DISPLAY/WAYLAND_DISPLAY unset), so no viewer can start here; going "
                  f"on without it" + (f"; open {args.save} with `rerun {args.save}` elsewhere" if args.save else ""),
                  file=sys.stderr)
        else:
            # the stream's own spawn: rerun-sdk ignores the global rr.spawn() before a global recording exists
            rec.spawn(connect=False)
            if _reachable("127.0.0.1", 9876, timeout_s=2.0):
                sinks.append(rr.GrpcSink(DEFAULT_VIEWER_URL))
            else:
                print(f"{prog}: --spawn: the Rerun viewer did not start (is `rerun` on PATH?); going on without it",
                      file=sys.stderr)
    if not sinks:
        return None
    rec.set_sinks(*sinks, default_blueprint=blueprint)
    # the first thing logged pays Rerun's lazy start-up (~0.2 s): pay it here, not in a 10 ms task
    rec.log("/info", rr.TextDocument(f"{APP_ID}: {' '.join(sys.argv)}"), static=True)
    return rec


def close_recording(rec: rr.RecordingStream | None, timeout_s: float = 10.0) -> None:
    """Flush the stream to its sinks (bounded: a viewer that went away must not hang the program) and
    close them, which writes the ``.rrd`` file's footer."""
    if rec is None:
        return
    rec.flush(timeout_sec=timeout_s)
    rec.disconnect()


#: the ``/rx/<node>/<kind>`` paths of each node and its counters' kinds (:func:`record_rx_counts`)
_RX_PATHS: dict[tuple[str, tuple[str, ...]], tuple[str, ...]] = {}


def record_rx_counts(rec: ColumnRecorder, t: float, node: str, counts, events=None) -> None:
    """The frames one node has received so far, by outcome, under ``/rx/<node>/<kind>``, and its security
    events by message and kind (``events``: :meth:`dbc.node.BusNode.security_events`) under
    ``/rx/<node>/events/<message>/<kind>``."""
    values = counts.as_dict()
    kinds = tuple(values)
    paths = _RX_PATHS.get((node, kinds))
    if paths is None:
        paths = _RX_PATHS[node, kinds] = tuple(f"/rx/{node}/{kind}" for kind in kinds)
    rec.row(t, paths, tuple(float(n) for n in values.values()))
    for (message, kind), n in (events or {}).items():
        rec.scalar(f"/rx/{node}/events/{message}/{kind}", t, float(n))
