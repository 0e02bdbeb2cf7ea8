"""Campaigns: thousands of launches on a local process pool or a Dask cluster, results in Parquet.

``hil-sweep`` (:mod:`hil_bench.sweep.cli`) reads a spec (:mod:`.spec`: scenarios, modes, a grid, a
Monte Carlo part, a seed), plans its runs, runs each as one self-contained lockstep
:class:`~hil_bench.launch.LaunchRun` wherever a worker is (:mod:`.run`, :mod:`.executors`), keeps
each finished row on disk (:mod:`.store`) and summarises the rows (:mod:`.report`). Dask,
pyarrow and matplotlib are the optional extra ``[sweep]``: nothing here imports them at import time.
"""
