"""Shared fixtures: a unique python-can virtual channel per test, and no bus left open."""
from __future__ import annotations

import itertools
import os

import can
import pytest
from hypothesis import HealthCheck, settings

os.environ.setdefault("RERUN_TELEMETRY_ENABLED", "false")

# Hypothesis: derandomized by default (the README's command and .ci/run), so the suite's verdict is the
# same every run: a red run is a bug that reproduces, never an unlucky draw. HYPOTHESIS_PROFILE=explore
# draws new examples each run: a failure found that way is kept in the test as an explicit @example
# (tests/test_envelope.py has two).
settings.register_profile("ci", derandomize=True, database=None, print_blob=True,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("explore", print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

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
