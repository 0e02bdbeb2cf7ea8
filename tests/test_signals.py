"""A signal's exception can be swallowed where it is raised (dbc/cli.py stop_on_signals): the stop is kept."""
from __future__ import annotations

import gc
import os
import signal

import pytest

from dbc import cli


class _KilledInDel:
    """An object whose finaliser receives the signal: Python reports the handler's exception as "Exception
    ignored in ..." and goes on, as it does for weakref and C-library callbacks."""

    def __del__(self):
        os.kill(os.getpid(), signal.SIGTERM)


@pytest.fixture
def handlers():
    old = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    yield
    signal.signal(signal.SIGINT, old[0])
    signal.signal(signal.SIGTERM, old[1])


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")  # the swallowed Stopped, on purpose
def test_a_signal_whose_exception_was_swallowed_still_stops_at_the_next_check(handlers):
    cli.stop_on_signals()
    cli.raise_if_stopped()  # nothing arrived: no stop
    obj = _KilledInDel()
    del obj
    gc.collect()  # the handler's Stopped was raised inside __del__ and swallowed
    with pytest.raises(cli.Stopped) as exc:
        cli.raise_if_stopped()
    assert exc.value.signum == signal.SIGTERM and cli.exit_status(exc.value) == 143
    cli.stop_on_signals()  # installed again: the old stop is forgotten
    cli.raise_if_stopped()
