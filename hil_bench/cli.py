"""The ``hil-launch`` console script: :func:`hil_bench.hil_launch.main` imported behind
:func:`dbc.cli.guarded` (the TCU's modules read the DBC as they are imported: a missing or corrupt one
is exit status 2)."""
from __future__ import annotations

from dbc.cli import guarded


def _load():
    from hil_bench.hil_launch import main

    return main


def main(argv: list[str] | None = None) -> int:
    return guarded("hil-launch", _load, argv)
