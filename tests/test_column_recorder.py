"""dbc.recording.ColumnRecorder: scalar, row and signals buffer the same columns, sent at flush."""
from __future__ import annotations

import numpy as np

from dbc.recording import ColumnRecorder, bus_path, record_rx_counts
from dbc.codec import RxCounters


class Captured(ColumnRecorder):
    """A recorder whose flush hands its columns to a dict instead of a Rerun stream."""

    def __init__(self) -> None:
        super().__init__(object(), "/run")
        self.got: dict[str, list[tuple[float, float]]] = {}

    def _send(self, batch) -> None:
        for path, ts, vs in batch:
            self.got.setdefault(self.prefix + path, []).extend(
                zip(np.asarray(ts, float).tolist(), np.asarray(vs, float).tolist()))
            self.sent += len(ts)


def test_row_is_a_scalar_per_path():
    a, b = Captured(), Captured()
    paths = ("/x/a", "/x/b")
    for k in range(5):
        a.row(k * 0.01, paths, (k, 2.0 * k))
        for p, v in zip(paths, (k, 2.0 * k)):
            b.scalar(p, k * 0.01, v)
        if k == 2:
            a.flush()
            b.flush()
    a.flush()
    b.flush()
    assert a.got == b.got and a.sent == b.sent == 10
    assert a.got["/run/x/b"] == [(k * 0.01, 2.0 * k) for k in range(5)]


def test_signals_split_into_one_column_per_signal_also_when_a_frame_is_not_the_usual():
    r = Captured()
    r.signals(0.0, "M", {"a": 1, "b": 2.5})
    r.signals(0.01, "M", {"b": 3.5, "a": 4})  # another order: by name
    r.signals(0.02, "M", {"a": 5, "c": 6.0})  # another signal: each on its own
    r.signals(0.03, "N", {"z": -1.0})
    r.flush()
    assert sorted(r.got[f"/run{bus_path('M', 'a')}"]) == [(0.0, 1.0), (0.01, 4.0), (0.02, 5.0)]
    assert r.got[f"/run{bus_path('M', 'b')}"] == [(0.0, 2.5), (0.01, 3.5)]
    assert r.got[f"/run{bus_path('M', 'c')}"] == [(0.02, 6.0)]
    assert r.got[f"/run{bus_path('N', 'z')}"] == [(0.03, -1.0)]
    r.signals(0.04, "M", {"a": 7, "b": 8.0})
    r.flush()  # the buffers start empty after a flush
    assert r.got[f"/run{bus_path('M', 'a')}"][-1] == (0.04, 7.0) and len(r.got[f"/run{bus_path('M', 'a')}"]) == 4


def test_nothing_is_sent_without_a_stream_and_rx_counts_are_rows():
    quiet = ColumnRecorder(None)
    quiet.signals(0.0, "M", {"a": 1.0})
    quiet.flush()
    assert quiet.sent == 0
    r = Captured()
    c = RxCounters(ok=3, crc=1)
    record_rx_counts(r, 0.1, "ECM", c)
    r.flush()
    assert r.got["/run/rx/ECM/ok"] == [(0.1, 3.0)] and r.got["/run/rx/ECM/crc"] == [(0.1, 1.0)]
    assert len([p for p in r.got if p.startswith("/run/rx/ECM/")]) == len(c.as_dict())


def test_a_row_path_that_also_gets_scalars_keeps_every_sample_and_a_short_row_is_refused():
    import pytest

    r = Captured()
    paths = ("/x/a", "/x/b")
    r.row(0.0, paths, (1, 2.0))
    r.scalar("/x/a", 0.005, 9.0)
    r.row(0.01, paths, [3.0, 4])  # any sequence: kept as it was when recorded
    r.flush()
    assert sorted(r.got["/run/x/a"]) == [(0.0, 1.0), (0.005, 9.0), (0.01, 3.0)]
    assert r.got["/run/x/b"] == [(0.0, 2.0), (0.01, 4.0)] and r.sent == 5
    with pytest.raises(ValueError, match="expected 2 values"):
        r.row(0.02, paths, (1.0,))
    r.flush()
    assert r.sent == 5  # the refused row recorded nothing
