"""Shared helpers of the benchmark scripts: a recorded launch, percentiles, machine facts, output.

Benchmarks are run as scripts (``python benchmarks/bench_mpc.py``), not collected by pytest.
"""
from __future__ import annotations

import contextlib
import json
import os
import platform
import sys
from dataclasses import dataclass
from importlib import metadata
from typing import Iterable, Iterator, Sequence

import numpy as np

from tcu.control import TcuController
from tcu.interface import LaunchPhase, TcuCommand, TcuMeasurement

__all__ = ["RecordedLaunch", "record_launch", "summary", "machine", "version", "emit", "format_table"]


@dataclass(frozen=True)
class RecordedLaunch:
    """What the TCU saw and answered, step by step, in one closed-loop launch on the virtual bus.

    Attributes:
        scenario, mode: the launch.
        theta_0_C: initial clutch temperature of the scenario (the observer's start value), °C.
        steps: (measurement, command) of every TCU step, in order.
    """

    scenario: str
    mode: str
    theta_0_C: float
    steps: tuple[tuple[TcuMeasurement, TcuCommand], ...]

    @property
    def slipping(self) -> list[int]:
        """Indices of the steps whose command was in the Slipping phase (the MPC ran)."""
        return [i for i, (_, c) in enumerate(self.steps) if c.phase is LaunchPhase.Slipping]


@contextlib.contextmanager
def _recording_steps(out: list) -> Iterator[None]:
    """While active, every ``TcuController.step`` appends ``(meas, cmd)`` to ``out``.

    The wrapper sits on the class for the duration of the block only and is removed in any case.
    It records, it changes no input or output.
    """
    original = TcuController.step

    def step(self: TcuController, meas: TcuMeasurement) -> TcuCommand:
        cmd = original(self, meas)
        out.append((meas, cmd))
        return cmd

    TcuController.step = step
    try:
        yield
    finally:
        TcuController.step = original


def record_launch(scenario: str = "paper-2", mode: str = "hev") -> RecordedLaunch:
    """Run ``hil-launch``'s closed loop (:class:`hil_bench.launch.LaunchRun`, four emulators and
    the TCU in lockstep on python-can's virtual bus, no Rerun sink) and keep every TCU step."""
    from hil_bench.launch import LaunchRun
    from ecu_emulators.params import load_vehicle
    from ecu_emulators.scenario import get_scenario
    from tcu.params import load_tcu_params

    sc = get_scenario(scenario)
    steps: list = []
    with _recording_steps(steps):
        LaunchRun(sc, mode, load_vehicle(), load_tcu_params()).run()
    return RecordedLaunch(scenario, mode, float(sc.theta_0_C), tuple(steps))


def summary(samples: Iterable[float], digits: int = 2) -> dict[str, float]:
    """median, p99, max, mean and n of the samples (``{"n": 0}`` for none)."""
    a = np.asarray(list(samples), float)
    if a.size == 0:
        return {"n": 0}
    r = lambda x: round(float(x), digits)
    return {"median": r(np.median(a)), "p99": r(np.percentile(a, 99)), "max": r(a.max()), "mean": r(a.mean()),
            "n": int(a.size)}


def version(dist: str) -> str | None:
    """Installed version of a distribution, or None."""
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def machine() -> dict:
    """Facts about the machine and interpreter the figures were taken on."""
    cpu = platform.processor() or ""
    with contextlib.suppress(OSError):
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    return {"python": platform.python_version(), "implementation": platform.python_implementation(),
            "platform": platform.platform(), "cpu": cpu, "cpus": os.cpu_count(),
            "numpy": version("numpy"), "scipy": version("scipy"), "osqp": version("osqp")}


def format_table(head: Sequence[str], rows: Sequence[Sequence[object]], decimals: Sequence[int] = ()) -> str:
    """Plain fixed-width table; floats with ``decimals[column]`` decimals (default 1), None as '-'."""
    def cell(v: object, i: int) -> str:
        if v is None:
            return "-"
        return f"{v:.{decimals[i] if i < len(decimals) else 1}f}" if isinstance(v, float) else str(v)
    cells = [[cell(v, i) for i, v in enumerate(r)] for r in rows]
    widths = [max(len(h), *(len(r[i]) for r in cells)) if cells else len(h) for i, h in enumerate(head)]
    line = lambda r: "  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths)))
    return "\n".join([line(head), line(["-" * w for w in widths]), *(line(r) for r in cells)])


def emit(result: dict, table: str | None = None) -> None:
    """The one JSON object on stdout; the table (if any) on stderr, so ``> out.json`` keeps it readable."""
    json.dump(result, sys.stdout, indent=2)
    sys.stdout.write("\n")
    sys.stdout.flush()
    if table:
        print(table, file=sys.stderr)
