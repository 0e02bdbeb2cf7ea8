"""``hil-sweep``: campaigns of launches on a local process pool or a Dask cluster, results in Parquet.

Without SPEC, the options give the common case: ``--samples N`` draws of the plant's thermal
alphas with the sigma of the vehicle parameter file (the TCU keeps its nominal observer), each run
in each mode of ``--modes`` for each scenario of ``--scenario``. With SPEC (a TOML file: scenarios,
modes, a grid of variables, a Monte Carlo part; see hil_bench/sweep/spec.py and docs/campaigns.md), the
options given override the spec's seed, scenarios, modes, controllers and sample count.

Each run is one in-process lockstep launch of the four emulators and the TCU (E2E on every frame,
SecOC on the secured ones unless --no-secoc) on a bus channel of its own, logging off; its row (key,
parameters, seeds, every figure of the launch summary, the observer's error, status, wall time) goes
to FILE.parquet, with a summary beside it (FILE.md, FILE.summary.json) and the distribution plots
(FILE.png).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

from dbc.cli import EXIT_FAILED, EXIT_OK, EXIT_USAGE, Stopped, add_version, exit_status, plain, positive_seconds
from dbc.config import ConfigError
from dbc.secoc import add_secoc_arguments, banner as secoc_banner, keys_from_args
from tcu.control import CONTROLLERS
from .executors import DaskBackend, DaskMissing, PoolBackend, WorkersDying, execute
from .report import campaign_summary, envelope_markdown, envelope_plot, envelope_summary, markdown, plot
from .run import RunResult
from .spec import DEFAULT_FILES, MODES, PAPER_SCENARIOS, RunTask, _names, campaign_id, load_spec, options_spec, plan

__all__ = ["main", "Progress", "run_campaign"]

INSTALL = "pip install -e '.[sweep]'"
INTERFACES = ("inproc", "virtual")


class Progress:
    """Runs done, failures, rate and the time left, on one line of stderr (redrawn on a terminal,
    a line every few seconds otherwise)."""

    def __init__(self, total: int, skipped: int, quiet: bool = False, stream=sys.stderr) -> None:
        self.total, self.skipped, self.quiet, self.stream = total, skipped, quiet, stream
        self.done = self.failed = 0
        self.t0 = self._shown = time.monotonic()
        self.tty = stream.isatty()

    def add(self, row: dict) -> None:
        self.done += 1
        self.failed += row["status"] != "ok"
        now = time.monotonic()
        if self.tty or now - self._shown >= 5.0 or self.done == self.total:
            self.show(now)

    def line(self, now: float | None = None) -> str:
        elapsed = (now or time.monotonic()) - self.t0
        rate = self.done / elapsed if elapsed > 0 else 0.0
        left = self.total - self.done
        eta = f"{int(left / rate // 60)}m{int(left / rate % 60):02d}s" if rate > 0 else "?"
        skipped = f" (+{self.skipped} already done)" if self.skipped else ""
        return (f"[{self.done}/{self.total}]{skipped} {self.failed} not ok, {rate:.2f} runs/s, "
                f"elapsed {elapsed:.0f} s, ETA {eta}")

    def show(self, now: float | None = None) -> None:
        if self.quiet:
            return
        self._shown = now or time.monotonic()
        end = "" if self.tty and self.done < self.total else "\n"
        print(("\r" if self.tty else "") + self.line(now), end=end, file=self.stream, flush=True)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hil-sweep", description=plain(__doc__),
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="examples:\n"
                                "  hil-sweep --scenario paper-2 --modes ice,hev --samples 500 --seed 1 "
                                "--out alphas.parquet\n"
                                "  hil-sweep campaign.toml --scheduler tcp://10.0.0.5:8786 --out campaign.parquet\n"
                                "  hil-sweep campaign.toml --resume --out campaign.parquet   # after a stop\n\n"
                                "exit status: 0 done (runs that failed are rows, not errors), 1 the workers or the "
                                "scheduler were lost, 2 usage error (nothing run or written), 130/143 stopped by "
                                "SIGINT/SIGTERM (every finished row kept)")
    p.add_argument("spec", nargs="?", metavar="SPEC.toml",
                   help="campaign spec (default: the campaign the options give)")
    p.add_argument("--scenario", metavar="NAME[,NAME]|all", help="scenarios of the scenario file, or 'all' for the "
                   "paper's two (default: the spec's, else paper-2)")
    p.add_argument("--modes", help="comma-separated: ice, hev (default: the spec's, else ice,hev)")
    p.add_argument("--controllers", help=f"the TCU's Slipping-phase laws, comma-separated: {', '.join(CONTROLLERS)} "
                   "(default: the spec's, else mpc)")
    p.add_argument("--samples", type=int, metavar="N", help="Monte Carlo samples (default: the spec's, else 20; "
                   "0: the nominal plant only)")
    p.add_argument("--seed", type=int, metavar="S", help="campaign seed (default: the spec's, else 0)")
    p.add_argument("--duration", type=positive_seconds, metavar="SECONDS",
                   help="simulated seconds per run (default: the "
                   "spec's, else the scenario's)")
    p.add_argument("--out", default="sweep.parquet", metavar="FILE.parquet", help="results, a row per run (default "
                   "sweep.parquet); the summary goes to FILE.md and FILE.summary.json, the plots to FILE.png")
    p.add_argument("--workers", type=int, metavar="N", default=os.cpu_count() or 1,
                   help=f"local worker processes, or the LocalCluster's workers with --scheduler local "
                   f"(default: the CPU count, {os.cpu_count()})")
    p.add_argument("--scheduler", metavar="ADDRESS|local", help="run on the Dask distributed cluster of this "
                   "scheduler (e.g. tcp://host:8786), or on a LocalCluster started here ('local')")
    p.add_argument("--resume", action="store_true", help="continue the campaign of FILE.parquet: keep its rows, "
                   "run only the runs it lacks (more --samples extend it)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing FILE.parquet")
    p.add_argument("--record-failures", metavar="DIR", help="write the Rerun recording (.rrd) and CAN trace (.blf) of "
                   "every run that violates a constraint or does not lock up into DIR (the run is repeated with "
                   "logging on: lockstep gives the same launch)")
    p.add_argument("--no-plots", action="store_true", help="no FILE.png (matplotlib not needed)")
    p.add_argument("-i", "--interface", default="inproc", choices=INTERFACES, help="python-can in-process interface "
                   "of each run's own channel (default inproc, twice as fast as virtual, frame for frame the same)")
    p.add_argument("--params", default=DEFAULT_FILES["vehicle"], metavar="FILE",
                   help="nominal vehicle parameter file (a spec's [files] takes precedence)")
    p.add_argument("--tcu-params", default=DEFAULT_FILES["tcu"], metavar="FILE", help="TCU parameter file")
    p.add_argument("--scenarios", default=DEFAULT_FILES["scenarios"], metavar="FILE", help="scenario file")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    add_secoc_arguments(p)
    add_version(p)
    return p


def _missing(args: argparse.Namespace) -> str | None:
    """What to install for the options given, or None."""
    need = [("pyarrow", "pyarrow", "to write Parquet")]
    if not args.no_plots:
        need.append(("matplotlib", "matplotlib", "for the plots; or pass --no-plots"))
    if args.scheduler:
        need.append(("distributed", "dask[distributed]", "for --scheduler"))
    missing = []
    for module, dist, why in need:
        try:
            __import__(module)
        except ImportError:
            missing.append(f"{dist} ({why})")
    if not missing:
        return None
    return f"missing {', '.join(missing)}: install the campaign extra with {INSTALL}"


def _spec(args: argparse.Namespace):
    files = {"vehicle": args.params, "tcu": args.tcu_params, "scenarios": args.scenarios}
    keys = keys_from_args(args)
    if args.spec is None:
        return options_spec(args.scenario or "paper-2", args.modes or ",".join(MODES),
                            20 if args.samples is None else args.samples, args.seed or 0, args.duration, files,
                            args.controllers or "mpc", keys)
    spec, inputs = load_spec(args.spec, files, keys)
    over = {}
    # the options over the spec's values, checked as the options-only campaign checks them (repeats dropped)
    if args.seed is not None:
        if args.seed < 0:
            raise ConfigError(f"--seed: expected an integer >= 0, got {args.seed!r}")
        over["seed"] = args.seed
    if args.scenario:
        over["scenarios"] = _names("--scenario", list(PAPER_SCENARIOS) if args.scenario == "all" else args.scenario,
                                   list(inputs.scenario_doc), "scenarios")
    if args.modes:
        over["modes"] = _names("--modes", args.modes, MODES, "modes")
    if args.controllers:
        over["controllers"] = _names("--controllers", args.controllers, CONTROLLERS, "controllers")
    if args.samples is not None:
        if args.samples and not spec.vary:
            raise ConfigError(f"--samples: {args.spec} has no [monte_carlo.vary] to draw from")
        over["samples"] = args.samples
    if args.duration is not None:
        over["duration_s"] = args.duration
    return dataclasses.replace(spec, **over), inputs


def _write_failure_files(directory: Path, task: RunTask, result: RunResult) -> None:
    for suffix, data in result.files.items():
        (directory / f"{task.scenario}-{task.mode}-{task.key}{suffix}").write_bytes(data)


def run_campaign(tasks: list[RunTask], backend, store, progress: Progress, stop: threading.Event,
                 abandon: threading.Event, record_dir: Path | None = None) -> None:
    """Run the tasks the store lacks on ``backend``, each finished row kept at once."""
    by_key = {t.key: t for t in tasks}
    todo = [t for t in tasks if t.key not in store]
    for result in execute(todo, backend, stop, abandon):
        store.add(result.row)
        if record_dir is not None and result.files:
            _write_failure_files(record_dir, by_key[result.row["run_key"]], result)
        progress.add(result.row)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    err = lambda msg: print(f"hil-sweep: error: {msg}", file=sys.stderr)
    missing = _missing(args)
    if missing:
        err(missing)
        return EXIT_USAGE
    from .store import ResultStore, check_target

    try:
        if args.workers < 1:
            raise ConfigError(f"--workers: expected a number of processes >= 1, got {args.workers}")
        if args.samples is not None and args.samples < 0:
            raise ConfigError(f"--samples: expected a number of samples >= 0, got {args.samples}")
        spec, inputs = _spec(args)
        out = Path(args.out)
        if not out.parent.is_dir():
            raise ConfigError(f"--out {out}: directory {out.parent} does not exist")
        record_dir = Path(args.record_failures) if args.record_failures else None
        if record_dir is not None:
            record_dir.mkdir(parents=True, exist_ok=True)
        tasks = plan(spec, inputs, args.interface, record=record_dir is not None)
        check_target(out, args.resume, args.overwrite)  # before a cluster is started for nothing
        backend = DaskBackend(args.scheduler, args.workers) if args.scheduler else PoolBackend(args.workers)
    except (ConfigError, DaskMissing, OSError) as exc:
        err(exc)
        return EXIT_USAGE
    where = (f"Dask scheduler {args.scheduler}" if args.scheduler and args.scheduler != "local" else
             f"{'a Dask LocalCluster of' if args.scheduler else 'a pool of'} {args.workers} worker process(es)")
    try:
        if args.scheduler and not args.quiet:
            print(f"hil-sweep: connecting to {where} ...", file=sys.stderr, flush=True)
        backend.start()
        store = ResultStore(out, campaign_id(spec, inputs), resume=args.resume, overwrite=args.overwrite)
    except (ConfigError, OSError, KeyboardInterrupt) as exc:
        backend.close()
        if isinstance(exc, KeyboardInterrupt):  # Ctrl-C while a cluster starts: nothing ran, nothing written
            return exit_status(exc)
        err(f"{where}: {exc}" if isinstance(exc, OSError) else exc)
        return EXIT_USAGE

    skipped = sum(t.key in store for t in tasks)
    progress = Progress(len(tasks) - skipped, skipped, args.quiet)
    if not args.quiet:
        keys = inputs.keys()
        print(f"hil-sweep: {secoc_banner(keys)}", file=sys.stderr)
        print(f"hil-sweep: {len(tasks)} runs ({skipped} already in {out}), on {where}", file=sys.stderr)
    stop, abandon = threading.Event(), threading.Event()
    signals = {}

    def on_signal(signum, _frame):
        if stop.is_set():
            abandon.set()
            return
        stop.set()
        signals["got"] = signum
        print(f"\nhil-sweep: {signal.Signals(signum).name}: no new run; waiting for the runs in flight "
              f"(again to give them up); every finished row is kept", file=sys.stderr, flush=True)

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    status = EXIT_OK
    try:
        run_campaign(tasks, backend, store, progress, stop, abandon, record_dir)
    except (OSError, WorkersDying) as exc:  # the connection to the scheduler lost for good; workers that cannot run
        err(f"{where}: {exc}; every finished row is kept (--resume continues)")
        status = EXIT_FAILED
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        order = [t.key for t in tasks]
        store.close(order)
    if "got" in signals:
        status = exit_status(Stopped(signals["got"]))
    rows = store.ordered(order)
    summary = campaign_summary(rows, list(spec.grid))
    text = markdown(summary, f"Campaign {out.name}: {len(rows)} runs")
    doc: dict[str, Any] = {"campaign": store.campaign, "runs": len(rows), "groups": summary}
    if spec.envelope and rows:  # the envelope campaign's own tables (issue 20)
        envelope = doc["envelope"] = envelope_summary(rows)
        text += envelope_markdown(envelope)
    out.with_suffix(".md").write_text(text)
    out.with_suffix(".summary.json").write_text(json.dumps(doc, indent=2) + "\n")
    if not args.no_plots and rows:
        plot(rows, summary, out.with_suffix(".png"), list(spec.grid))
        if spec.envelope:
            envelope_plot(rows, out.with_name(out.stem + "-envelope.png"))
    try:
        print(text, flush=True)
    except BrokenPipeError:  # stdout closed early (| head): the files are written
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    if not args.quiet:
        print(f"hil-sweep: {out} ({len(rows)} rows), {out.with_suffix('.md')}, {out.with_suffix('.summary.json')}"
              + ("" if args.no_plots else f", {out.with_suffix('.png')}")
              + (f", {out.with_name(out.stem + '-envelope.png')}" if spec.envelope and not args.no_plots else ""),
              file=sys.stderr)
    return status


if __name__ == "__main__":
    sys.exit(main())
