"""Shared fixtures: a unique python-can virtual channel per test, and no bus left open."""
from __future__ import annotations

import itertools
import os

import can
import pytest

os.environ.setdefault("RERUN_TELEMETRY_ENABLED", "false")

_ids = itertools.count()


@pytest.fixture
def channel(request) -> str:
    """A virtual channel no other test shares."""
    return f"test-{request.node.name}-{next(_ids)}"


@pytest.fixture
def open_virtual(channel):
    """Open virtual buses on the test's channel; all are shut down after the test."""
    buses: list[can.BusABC] = []

    def _open(**kw) -> can.BusABC:
        bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True, **kw)
        buses.append(bus)
        return bus

    yield _open
    for b in buses:
        b.shutdown()
