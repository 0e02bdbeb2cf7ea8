"""Shared fixtures: a unique python-can virtual channel per test, and no bus left open."""
from __future__ import annotations

import itertools
import os

import can
import pytest
from hypothesis import HealthCheck, settings

os.environ.setdefault("RERUN_TELEMETRY_ENABLED", "false")

# Hypothesis: random seeds locally (each run explores new examples); in CI (HYPOTHESIS_PROFILE=ci,
# set by .ci/run) derandomized, so a red CI is a bug that reproduces, never an unlucky draw. A
# failure found either way is kept in the test as an explicit @example.
settings.register_profile("ci", derandomize=True, database=None, print_blob=True,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("dev", print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "dev"))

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
