"""Campaigns: thousands of launches on a local process pool or a Dask cluster, results in Parquet.

``hil-sweep`` (:mod:`hil_bench.sweep.cli`) reads a spec (:mod:`.spec`: scenarios, modes, a grid, a
Monte Carlo part, a seed), plans its runs, runs each as one self-contained lockstep
:class:`~hil_bench.launch.LaunchRun` wherever a worker is (:mod:`.run`, :mod:`.executors`), keeps
each finished row on disk (:mod:`.store`) and summarises the rows (:mod:`.report`). Dask,
pyarrow and matplotlib are the optional extra ``[sweep]``: nothing here imports them at import time.

:func:`main` is the console script: the CLI imported behind :func:`dbc.cli.guarded` (the TCU's
modules read the DBC as they are imported: a missing or corrupt one is exit status 2).
"""
from __future__ import annotations

from dbc.cli import guarded


def _load():
    from hil_bench.sweep.cli import main

    return main


def main(argv: list[str] | None = None) -> int:
    return guarded("hil-sweep", _load, argv)
