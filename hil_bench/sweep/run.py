"""One run of a campaign, in whatever process it lands: build its model, launch, make its row.

:func:`run_one` is what a worker executes (a process of the local pool or a Dask worker on another
machine): it takes a :class:`~hil_bench.sweep.spec.RunTask` (all its inputs inside, no file read),
runs one in-process lockstep :class:`~hil_bench.launch.LaunchRun` on a bus channel of its own and
returns its row. It never raises: a run whose model cannot be built or whose launch raises is a row
with status ``error`` and the message.
"""
from __future__ import annotations

import dataclasses
import tempfile
import time
import traceback
import types
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

from dbc.codec import Codec
from dbc.config import ConfigError
from dbc.recording import ColumnRecorder, open_recording, run_prefix
from dbc.summary import Frame
from ecu_emulators.faults import parse_faults
from ecu_emulators.params import vehicle_from_doc
from ecu_emulators.scenario import Scenario, scenarios_from_doc

from dbc.blueprint import launch_blueprint, log_series_styles
from ..launch import LaunchRun
from .spec import FRICTION_SCALE, FULL_LOAD_SCALE, KISS_SHIFT, OFFSET_PREFIX, RunTask

__all__ = ["RunResult", "run_one", "build_launch", "observer_error", "status_of", "STATUSES", "TRACE_SUFFIX"]

#: a run's status: launched and locked up within every constraint; a constraint violated; no lock-up
#: within the run; the run raised (its message in ``error``); its worker died under it
STATUSES = ("ok", "constraint_violated", "no_lockup", "error", "worker_lost")
TRACE_SUFFIX = ".blf"


@dataclass
class RunResult:
    """A finished run: its row, and the recording and CAN trace of a failed run when asked for."""

    row: dict[str, Any]
    files: dict[str, bytes] = field(default_factory=dict)


def _overlay(doc: dict, section: str, key: str, value: Any) -> None:
    """Set ``[section].key``'s value (a number, or a table's list) in the read file ``doc``, copying what it changes."""
    doc[section] = dict(doc[section])
    doc[section][key] = {**doc[section][key], "value": value}


def build_launch(task: RunTask, **kw: Any) -> LaunchRun:
    """The run's :class:`LaunchRun`: the nominal files with the run's values set, checked by the
    same loaders as ``hil-launch``'s, on an in-process channel of its own, SecOC on with the
    campaign's keys (unless ``--no-secoc``).

    :raises ConfigError: when a value makes a model invalid (outside its range, inconsistent).
    """
    inputs = task.inputs
    where = f"{inputs.vehicle_path} with this run's values"
    vdoc = dict(inputs.vehicle_doc)
    nominal = lambda section, key: inputs.vehicle_doc[section][key]["value"]  # noqa: E731
    offsets = []
    for name, value in task.values.items():
        if name == FRICTION_SCALE:
            _overlay(vdoc, "clutch", "mu_0", nominal("clutch", "mu_0") * value)
        elif name == FULL_LOAD_SCALE:
            _overlay(vdoc, "engine", "T_fl", [t * value for t in nominal("engine", "T_fl")])
        elif name == KISS_SHIFT:  # the kiss point at x_stroke - i_lev g_0: moved by value, mm of bearing travel
            _overlay(vdoc, "clutch", "g_0", nominal("clutch", "g_0") - value / nominal("clutch", "i_lev"))
        elif name.startswith(OFFSET_PREFIX):
            offsets.append(f"offset:{name[len(OFFSET_PREFIX):]}@0,offset={value!r}")
        elif "." in name:
            section, key = name.split(".", 1)
            _overlay(vdoc, section, key, value)
    vehicle = vehicle_from_doc(vdoc, where)
    table = dict(inputs.scenario_doc[task.scenario])
    units = {f.name: f.metadata.get("unit") for f in dataclasses.fields(Scenario)}
    for name, value in task.scenario_values.items():  # a key the file leaves to its default gets an entry
        table[name] = {**table.get(name, {"unit": units[name], "source": "hil-sweep: the campaign's value"}),
                       "value": value}
    where = f"{inputs.scenario_path} with this run's values"
    scenario = scenarios_from_doc({task.scenario: table}, where)[task.scenario]
    codec = Codec()
    faults = tuple(parse_faults((*scenario.faults, *task.faults, *offsets), codec, "faults:"))
    bus = {"interface": task.interface, "channel": f"hil-sweep-{uuid.uuid4().hex}", "preserve_timestamps": True}
    return LaunchRun(scenario, task.mode, vehicle, inputs.tcu_params, bus=bus, faults=faults,
                     controller=task.controller, keys=inputs.keys(), **kw)


def observer_error(frames: Iterable[Frame]) -> dict[str, float | None]:
    """The TCU's thermal observer against the plant's truth, from the frames as they crossed the bus:
    ``TCU_Status.ClutchTempEstimate`` minus ``HIL_ClutchThermal.ClutchMaterialTemp`` of the same tick.

    ``observer_error_max_K``: the largest |estimate - truth|; ``observer_error_at_peak_K``: estimate -
    truth when the truth peaks; ``observer_error_end_K``: at the last tick with both (K).
    """
    truth: dict[float, float] = {}
    est: dict[float, float] = {}
    for t, name, v in frames:
        if name == "HIL_ClutchThermal":
            truth[t] = v["ClutchMaterialTemp"]
        elif name == "TCU_Status":
            est[t] = v["ClutchTempEstimate"]
    both = sorted(set(truth) & set(est))
    if not both:
        return {"observer_error_max_K": None, "observer_error_at_peak_K": None, "observer_error_end_K": None}
    err = [est[t] - truth[t] for t in both]
    peak = max(both, key=lambda t: truth[t])
    return {"observer_error_max_K": round(max(abs(e) for e in err), 3),
            "observer_error_at_peak_K": round(est[peak] - truth[peak], 3),
            "observer_error_end_K": round(err[-1], 3)}


def status_of(summary: dict, n_launches: int = 0) -> str:
    """ok, or why the launch failed: no lock-up first, then a constraint violated. A stop-and-go cycle of
    ``n_launches`` (>= 1, :func:`dbc.summary.cycle_summary`) did not lock up unless all its launches did."""
    if summary.get("lockup_time_s") is None:
        return "no_lockup"
    if n_launches >= 1 and summary.get("launches_locked_up", 0) < n_launches:
        return "no_lockup"
    if summary.get("constraint_violations"):
        return "constraint_violated"
    return "ok"


def _record(task: RunTask) -> tuple[dict[str, bytes], dict]:
    """Run ``task`` again with a Rerun recording and a CAN trace of its last launch (lockstep: the same
    launches) and return both files' bytes, so a run on another machine hands them back to the campaign."""
    learnt = None
    for _ in range(task.launches - 1):
        first = build_launch(task, tcu_learnt=learnt)
        first.run()
        learnt = first.learnt
    with tempfile.TemporaryDirectory(prefix="hil-sweep-") as tmp:
        rrd, trace = Path(tmp) / "run.rrd", Path(tmp) / f"run{TRACE_SUFFIX}"
        rec = open_recording(types.SimpleNamespace(save=str(rrd)), f"hil-sweep-{task.key}",
                             launch_blueprint([(task.scenario, task.mode)]))
        assert rec is not None  # a save path always opens one
        prefix = run_prefix(task.scenario, task.mode)
        log_series_styles(rec, prefix, task.mode)
        try:
            summary = build_launch(task, recorder=ColumnRecorder(rec, prefix), trace_path=trace,
                                   tcu_learnt=learnt).run()
        finally:
            rec.flush()
            rec.disconnect()
        return {".rrd": rrd.read_bytes(), TRACE_SUFFIX: trace.read_bytes()}, summary


def run_one(task: RunTask) -> RunResult:
    """Run one launch and make its row (key, seeds, parameters, every figure of the launch summary,
    the observer's error, status, error message, wall time). Never raises."""
    t0 = time.perf_counter()
    row = task.row()
    files: dict[str, bytes] = {}
    try:
        learnt, statuses = None, []
        for i in range(task.launches):  # the same car again, the TCU's learnt state carried
            launch = build_launch(task, tcu_learnt=learnt)
            summary = launch.run()
            learnt = launch.learnt
            statuses.append(status_of(summary, int(task.scenario_values.get("n_launches", 0))))
            if i == 0 and task.launches > 1:  # before adaptation: the first launch's figures
                row.update({f"first.{k}": v for k, v in {**summary, **observer_error(launch.frames)}.items()
                            if k not in ("scenario", "mode")})
        row.update({k: v for k, v in summary.items() if k not in ("scenario", "mode")})
        row.update(observer_error(launch.frames))
        assert learnt is not None  # a task has at least one launch
        row.update({f"adapt.{k}": v for k, v in dataclasses.asdict(learnt).items()})
        row["status"], row["error"] = next((st for st in statuses if st != "ok"), "ok"), None
    except ConfigError as exc:  # a value that makes a model invalid: the message names it
        row["status"], row["error"] = "error", f"ConfigError: {exc}"
    except Exception as exc:  # the run's failure is its row, never the campaign's
        frame = traceback.extract_tb(exc.__traceback__)[-1]
        at = f"{Path(frame.filename).name}:{frame.lineno}"
        row["status"], row["error"] = "error", f"{type(exc).__name__}: {exc} ({at})"
    row["wall_time_s"] = round(time.perf_counter() - t0, 4)
    if task.record and row["status"] in ("constraint_violated", "no_lockup"):
        try:
            files, again = _record(task)
            if {k: again[k] for k in summary if k not in ("scenario", "mode")} != \
                    {k: row[k] for k in summary if k not in ("scenario", "mode")}:
                files[".txt"] = b"the recorded run's summary differs from the campaign's row\n"
        except Exception as exc:
            files = {".txt": f"recording failed: {type(exc).__name__}: {exc}\n".encode()}
    return RunResult(row, files)
