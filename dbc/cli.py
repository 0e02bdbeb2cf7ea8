"""Conventions every command line of the project shares: help text, version, argument types, signals.

Exit status, the same in ``tcu``, ``python -m ecu_emulators``, ``hil-launch`` and ``hil-sweep``:

* 0: the job ran to its end;
* 1: it failed while running (a node stayed silent in lockstep, a run raised);
* 2: a usage error (an option, a parameter file, a bus that cannot be opened), said in one line
  naming what was wrong, before anything runs;
* 130 / 143: stopped by SIGINT (Ctrl-C) / SIGTERM, after a clean stop: everything recorded so far
  is complete (the ``.rrd`` footer, the trace's end block, the JSON of what finished).
"""
from __future__ import annotations

import argparse
import math
import re
import signal
import sys
from importlib.metadata import PackageNotFoundError, version
from typing import Callable

from .config import ConfigError

__all__ = ["Stopped", "plain", "add_version", "seconds", "positive_seconds", "stop_on_signals", "default_signals",
           "bounded", "EXIT_OK", "EXIT_FAILED", "EXIT_USAGE", "exit_status", "guarded"]

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


class Stopped(KeyboardInterrupt):
    """SIGINT or SIGTERM arrived: unwind like Ctrl-C, remembering which signal it was."""

    def __init__(self, signum: int = signal.SIGINT) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def exit_status(exc: KeyboardInterrupt) -> int:
    """128 + the signal number (130 for SIGINT, 143 for SIGTERM)."""
    return 128 + getattr(exc, "signum", signal.SIGINT)


#: the signal :func:`stop_on_signals`' handler took last, or None: its exception can be swallowed where it is
#: raised (inside a ``__del__``, a weakref or a C library's callback Python reports as "Exception ignored"), so a
#: loop between its units of work asks :func:`raise_if_stopped` too
_stop_signal: int | None = None


def stop_on_signals() -> None:
    """Make SIGTERM stop the program the way Ctrl-C does (raise :class:`Stopped` in the main thread)."""
    global _stop_signal
    _stop_signal = None

    def handler(signum, frame):
        global _stop_signal
        _stop_signal = signum
        raise Stopped(signum)
    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def default_signals() -> None:
    """Undo :func:`stop_on_signals`: Ctrl-C raises KeyboardInterrupt again (a second one while a program closes
    still stops it), SIGTERM ends the process, and the signal taken is forgotten. A program's ``main()`` called
    in a process that goes on (a test, a notebook) left its stop behind: every later run in that process raised
    :class:`Stopped` at its first :func:`raise_if_stopped`."""
    global _stop_signal
    _stop_signal = None
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def raise_if_stopped() -> None:
    """Raise :class:`Stopped` if a signal arrived since :func:`stop_on_signals` (its exception lost or not)."""
    if _stop_signal is not None:
        raise Stopped(_stop_signal)


_ROLE = re.compile(r":[a-z]+:`~?([^`]+)`")


def plain(doc: str) -> str:
    """A docstring as ``--help`` text: reStructuredText roles and literals as plain text."""
    return _ROLE.sub(r"\1", doc).replace("``", "")


def add_version(parser: argparse.ArgumentParser) -> None:
    try:
        v = version("mhev-launch-hil")
    except PackageNotFoundError:  # pragma: no cover - running from a tree that was never installed
        v = "unknown"
    parser.add_argument("--version", action="version", version=f"%(prog)s {v} (mhev-launch-hil)")


def _number(text: str, ok, expected: str) -> float:
    try:
        x = float(text)
    except ValueError:
        x = math.nan
    if not (math.isfinite(x) and ok(x)):
        raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")
    return x


def seconds(text: str) -> float:
    """argparse type: a finite number of seconds >= 0."""
    return _number(text, lambda x: x >= 0.0, "a finite number of seconds >= 0")


def positive_seconds(text: str) -> float:
    """argparse type: a finite number of seconds > 0."""
    return _number(text, lambda x: x > 0.0, "a finite number of seconds > 0")


def bounded(low: float, high: float, unit: str):
    """argparse type: a finite number in [low, high] (in ``unit``)."""
    return lambda text: _number(text, lambda x: low <= x <= high, f"a finite number in [{low:g}, {high:g}] {unit}")


def guarded(prog: str, load: Callable[[], Callable[[list[str] | None], int]], argv: list[str] | None = None) -> int:
    """Run the program's main function that ``load()`` imports and returns. A :class:`ConfigError`
    while importing it (a missing or corrupt DBC: the TCU's enums and message sets are read from it as
    its modules are imported) is the usage error it is: ``prog: error: ...`` in one line, status 2."""
    try:
        main = load()
    except ConfigError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    return main(argv)
