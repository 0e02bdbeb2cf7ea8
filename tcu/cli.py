"""The ``tcu`` console script: :func:`tcu.__main__.main` imported behind :func:`dbc.cli.guarded`
(the TCU's modules read the DBC as they are imported: a missing or corrupt one is exit status 2).
A SocketCAN device that is not there is said first, before python-can and the TCU are imported
(:func:`dbc.busprobe.said_missing_socketcan`: a fraction of a second instead of their seconds)."""
from __future__ import annotations

import sys

from dbc.busprobe import said_missing_socketcan
from dbc.cli import EXIT_USAGE, guarded


def _load():
    from tcu.__main__ import main

    return main


def main(argv: list[str] | None = None) -> int:
    if said_missing_socketcan("tcu", sys.argv[1:] if argv is None else argv):
        return EXIT_USAGE
    return guarded("tcu", _load, argv)
