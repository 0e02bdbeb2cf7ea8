"""The ``tcu`` console script: :func:`tcu.__main__.main` imported behind :func:`dbc.cli.guarded`
(the TCU's modules read the DBC as they are imported: a missing or corrupt one is exit status 2)."""
from __future__ import annotations

from dbc.cli import guarded


def _load():
    from tcu.__main__ import main

    return main


def main(argv: list[str] | None = None) -> int:
    return guarded("tcu", _load, argv)
