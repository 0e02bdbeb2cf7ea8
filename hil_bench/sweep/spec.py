"""Campaign specs: scenarios × modes × a grid of variables × Monte Carlo samples.

A spec is a TOML file (or the options of ``hil-sweep`` alone)::

    seed = 16                       # the whole campaign follows from it
    scenarios = ["paper-1", "paper-2"]
    modes = ["ice", "hev"]
    controllers = ["mpc"]           # optional: the TCU's Slipping-phase laws (mpc, pi)
    duration_s = 4.0                # optional: simulated seconds per run (default: the scenario's)
    faults = []                     # optional: fault specs injected in every run

    [files]                         # optional, relative to the spec: the nominal parameter files
    vehicle = "vehicle.toml"        # and tcu, scenarios

    [grid]                          # optional: every combination of these values runs
    slope_deg = [5.0, 10.0]
    "road.m" = [1400.0, 1600.0]

    [monte_carlo]                   # optional: samples of the plant's truth
    samples = 500
    [monte_carlo.vary]
    "thermal.alpha_*" = { dist = "normal", sigma = "file" }   # the sigma of the vehicle file
    "clutch_actuator.tau_c" = { dist = "uniform", low = 0.08, high = 0.12 }
    friction_scale = { dist = "normal", mean = 1.0, sigma = 0.05 }

Variables (:func:`variables`): a scenario's numbers (``slope_deg``, ``theta_0_C``, ...), every scalar
of the vehicle file as ``<section>.<key>`` (the emulators' truth: the TCU keeps its own nominal
file) and ``friction_scale`` (a factor on the plant's ``clutch.mu_0``). Monte Carlo keys may be
``fnmatch`` patterns. The spec is checked here (names, distributions and their parameters); the
values themselves are checked when a run builds its model, so a value outside a model's range
makes that run an error row, not the campaign's end.
"""
from __future__ import annotations

import dataclasses
import fnmatch
import functools
import hashlib
import itertools
import json
import math
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.special import ndtr, ndtri

from dbc.codec import Codec
from dbc.config import ConfigError, read_toml
from dbc.secoc import KeyRing
from ecu_emulators.faults import parse_faults
from ecu_emulators.params import DEFAULT_VEHICLE, sigmas_from_doc, vehicle_from_doc
from ecu_emulators.registry import NODES
from ecu_emulators.scenario import DEFAULT_SCENARIOS, Scenario, scenarios_from_doc
from tcu.control import CONTROLLERS
from tcu.params import DEFAULT_TCU_PARAMS, TcuParams, load_tcu_params

from ..hil_launch import MODES, PAPER_SCENARIOS
from .envelope import envelope_ranges

__all__ = ["DEFAULT_FILES", "MODES", "PAPER_SCENARIOS", "Distribution", "Inputs", "Spec", "RunTask", "variables",
           "load_spec", "options_spec", "plan", "campaign_id", "envelope_vary", "FRICTION_SCALE", "FULL_LOAD_SCALE",
           "KISS_SHIFT", "OFFSET_PREFIX", "OFFSET_SIGNALS", "STOCHASTIC_FAULTS", "DESIGNS"]

#: the derived variables: a factor on the plant's friction coefficient clutch.mu_0, a factor on its engine's
#: full-load curve engine.T_fl, the shift of its clutch's kiss point (bearing travel, mm; positive: the
#: clutch touches at a larger travel, earlier), and a sensor offset of each signal of OFFSET_SIGNALS
FRICTION_SCALE = "friction_scale"
FULL_LOAD_SCALE = "full_load_scale"
KISS_SHIFT = "kiss_shift_mm"
#: the signals a spec may offset (``offset.<MESSAGE>.<SIGNAL>``: an ``offset`` fault for the whole run)
OFFSET_SIGNALS = ("ECM_Status.EngineSpeed", "ECM_Status.EngineTorqueActual", "CLU_Status.ThrowoutPosActual",
                  "INV_Status.MotorTorqueActual", "VEH_Speeds.ClutchSpeed", "VEH_Speeds.WheelSpeed",
                  "VEH_RoadLoad.RoadLoadTorque")
OFFSET_PREFIX = "offset."
#: fault kinds that draw random numbers: a run gives them its own seed unless the spec gives one
STOCHASTIC_FAULTS = ("noise", "flip-bits")
#: the nominal parameter files, as ``[files]`` of a spec names them
DEFAULT_FILES = {"vehicle": str(DEFAULT_VEHICLE), "tcu": str(DEFAULT_TCU_PARAMS), "scenarios": str(DEFAULT_SCENARIOS)}
_TOP_KEYS = ("seed", "scenarios", "modes", "controllers", "duration_s", "faults", "files", "grid", "monte_carlo",
             "envelope", "launches")
_FILE_KEYS = ("vehicle", "tcu", "scenarios")
_DISTS = {"normal": ("mean", "sigma"), "uniform": ("low", "high"), "truncnormal": ("mean", "sigma", "n_sigma")}
#: how a campaign draws its samples: independent draws, or a Latin hypercube (each variable's range cut in
#: as many strata as samples, each stratum drawn once, the strata of different variables paired at random)
DESIGNS = ("monte_carlo", "lhs")


@dataclass(frozen=True)
class Distribution:
    """A Monte Carlo variable's law: ``normal`` (``a`` mean or None for the nominal, ``b`` σ), ``uniform``
    (``a`` low, ``b`` high) or ``truncnormal`` (a normal cut at ± ``k`` σ)."""

    kind: str
    a: float | None
    b: float
    k: float | None = None

    def draw(self, rng: np.random.Generator, nominal: float) -> float:
        """One independent draw (Monte Carlo)."""
        if self.kind == "normal":
            return float((nominal if self.a is None else self.a) + self.b * rng.standard_normal())
        if self.kind == "truncnormal":
            return self.ppf(float(rng.random()), nominal)
        assert self.a is not None  # uniform: a is its low end
        return float(self.a + (self.b - self.a) * rng.random())

    def ppf(self, u: float, nominal: float) -> float:
        """The value at the cumulative probability ``u`` in (0, 1) (a Latin hypercube's draw)."""
        if self.kind == "uniform":
            assert self.a is not None  # its low end
            return float(self.a + (self.b - self.a) * u)
        mean = nominal if self.a is None else self.a
        if self.kind == "normal":
            return float(mean + self.b * ndtri(u))
        assert self.k is not None  # truncnormal: its cut, standard deviations
        lo = ndtr(-self.k)
        return float(mean + self.b * ndtri(lo + u * (1.0 - 2.0 * lo)))


@dataclass(frozen=True)
class Inputs:
    """The nominal parameter files every run starts from, read once and shipped with each run
    (so a worker on another machine needs none of the files), and the SecOC keys."""

    vehicle_doc: dict
    vehicle_path: str
    scenario_doc: dict
    scenario_path: str
    tcu_params: TcuParams
    #: the key ring's (keys, source, demo), or None for a bus without SecOC (a key ring holds
    #: CMAC objects once used: a run makes its own from these)
    secoc: tuple[dict[str, bytes], str, bool] | None = None

    @classmethod
    def read(cls, vehicle: str | Path, scenarios: str | Path, tcu: str | Path,
             keys: KeyRing | None = None) -> "Inputs":
        """Read and check the three files; ``keys``: the SecOC keys of every run, checked against
        the DBC (``None``: SecOC off).

        :raises ConfigError: naming the file and the key.
        """
        vdoc, sdoc = read_toml(vehicle), read_toml(scenarios)
        vehicle_from_doc(vdoc, vehicle)
        scenarios_from_doc(sdoc, scenarios)
        secoc = None
        if keys is not None:
            codec = Codec()
            keys.require(codec, codec.by_name)
            secoc = (dict(keys.keys), keys.source, keys.demo)
        return cls(vdoc, str(vehicle), sdoc, str(scenarios), load_tcu_params(tcu), secoc)

    def keys(self) -> KeyRing | None:
        """A key ring of the run's own (``None``: SecOC off)."""
        return None if self.secoc is None else KeyRing(*self.secoc)

    def scenario(self, name: str) -> Scenario:
        return scenarios_from_doc({name: self.scenario_doc[name]}, self.scenario_path)[name]

    @functools.cached_property
    def variables(self) -> dict[str, Variable]:
        """:func:`variables` of these files, worked out once (checking a spec and planning it both ask)."""
        return variables(self)

    def __getstate__(self) -> dict:
        # every run ships its Inputs to a worker: not the cached variables, which only the planning needs
        return {k: v for k, v in self.__dict__.items() if k != "variables"}


@dataclass(frozen=True)
class Variable:
    """What a spec may vary: its unit, its nominal value in a scenario, the σ its file gives."""

    name: str
    unit: str
    kind: str  # "scenario", "vehicle", "derived" (a factor, nominal 1) or "shift" (nominal 0)
    sigma: float | None = None

    def nominal(self, inputs: Inputs, scenario: Scenario) -> float:
        if self.kind == "scenario":
            return float(getattr(scenario, self.name))
        if self.kind == "vehicle":
            section, key = self.name.split(".", 1)
            return float(inputs.vehicle_doc[section][key]["value"])
        return 1.0 if self.kind == "derived" else 0.0


def variables(inputs: Inputs) -> dict[str, Variable]:
    """Every variable a spec may name, from the scenario dataclass and the vehicle file's sections."""
    out = {f.name: Variable(f.name, f.metadata["unit"], "scenario") for f in dataclasses.fields(Scenario)
           if f.metadata.get("unit")}
    sigmas = {f"{sec}.{k}": v for sec, table in sigmas_from_doc(inputs.vehicle_doc, inputs.vehicle_path).items()
              for k, v in table.items()}
    for node in NODES:
        for section, cls in node.sections.items():
            for f in dataclasses.fields(cls):
                entry = inputs.vehicle_doc[section].get(f.name)
                if f.metadata.get("unit") and isinstance(entry, dict) and not isinstance(entry.get("value"), list):
                    name = f"{section}.{f.name}"
                    out[name] = Variable(name, f.metadata["unit"], "vehicle", sigmas.get(name))
    out[FRICTION_SCALE] = Variable(FRICTION_SCALE, "-", "derived")
    out[FULL_LOAD_SCALE] = Variable(FULL_LOAD_SCALE, "-", "derived")
    out[KISS_SHIFT] = Variable(KISS_SHIFT, "mm", "shift")
    codec = Codec()
    for target in OFFSET_SIGNALS:
        msg, sig = target.split(".")
        unit = codec.by_name[msg].message.get_signal_by_name(sig).unit or "-"
        out[OFFSET_PREFIX + target] = Variable(OFFSET_PREFIX + target, unit, "shift")
    return out


@dataclass(frozen=True)
class Spec:
    """A checked campaign: what runs, before any run is planned."""

    seed: int
    scenarios: tuple[str, ...]
    modes: tuple[str, ...]
    controllers: tuple[str, ...]
    duration_s: float | None
    faults: tuple[str, ...]
    grid: dict[str, tuple[float, ...]]
    samples: int  # 0: no Monte Carlo, the nominal plant
    vary: dict[str, Distribution]
    #: how the samples are drawn (:data:`DESIGNS`)
    design: str = "monte_carlo"
    #: launches of each run, one after the other on the same car, the TCU's learnt state carried
    launches: int = 1
    #: the cars are drawn from the TCU's envelope (``[envelope]`` of the spec)
    envelope: bool = False

    def identity(self) -> dict:
        """What the rows of a campaign depend on besides their own key (not the sample count of a Monte
        Carlo campaign: it may be extended by more samples with ``--resume``; a Latin hypercube's strata
        depend on it)."""
        out = {"seed": self.seed, "scenarios": self.scenarios, "modes": self.modes, "controllers": self.controllers,
               "duration_s": self.duration_s,
               "faults": self.faults, "grid": self.grid,
               "vary": {k: dataclasses.astuple(d) for k, d in self.vary.items()}}
        if self.design != "monte_carlo":
            out.update(design=self.design, samples=self.samples)
        if self.launches != 1:
            out["launches"] = self.launches
        return out


@dataclass(frozen=True)
class RunTask:
    """One run of a campaign: everything a worker needs, nothing it has to read from disk."""

    key: str
    scenario: str
    mode: str
    controller: str
    sample: int | None
    seed: int
    sample_seed: int | None
    run_seed: int
    #: the variables this run sets (grid point and Monte Carlo draws), by name
    values: dict[str, float]
    #: the scenario's numbers as this run uses them, by field (its duration included)
    scenario_values: dict[str, float]
    faults: tuple[str, ...]
    inputs: Inputs
    interface: str = "inproc"
    record: bool = False
    #: launches on the same car, the TCU's learnt state carried from one to the next
    launches: int = 1

    def row(self) -> dict[str, Any]:
        """The leading columns of this run's row: its key, seeds and parameters."""
        params = {f"param.{k}": v for k, v in self.scenario_values.items()}
        params.update({f"param.{k}": v for k, v in self.values.items()})
        return {"run_key": self.key, "scenario": self.scenario, "mode": self.mode, "controller": self.controller,
                "secoc": self.inputs.secoc is not None, "sample": self.sample,
                "seed": self.seed, "sample_seed": self.sample_seed, "run_seed": self.run_seed, **params}


# --- reading a spec ---------------------------------------------------------------------------


def _number(where: str, x: Any) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
        raise ConfigError(f"{where}: expected a finite number, got {x!r}")
    return float(x)


def _names(where: str, x: Any, allowed: tuple[str, ...] | list[str], what: str) -> tuple[str, ...]:
    if isinstance(x, str):
        x = [n.strip() for n in x.split(",") if n.strip()]
    if not isinstance(x, list) or not x or not all(isinstance(n, str) for n in x):
        raise ConfigError(f"{where}: expected a non-empty list of {what} ({', '.join(allowed)}), got {x!r}")
    for n in x:
        if n not in allowed:
            raise ConfigError(f"{where}: unknown {what[:-1]} {n!r} (expected one of {', '.join(allowed)})")
    return tuple(dict.fromkeys(x))


def _unknown_variable(where: str, name: str, known: dict[str, Variable]) -> ConfigError:
    scen = ", ".join(n for n, v in known.items() if v.kind == "scenario")
    sections = ", ".join(dict.fromkeys(n.split(".")[0] for n, v in known.items() if v.kind == "vehicle"))
    what = f"pattern {name!r} matches no variable" if any(c in name for c in "*?[") else f"unknown variable {name!r}"
    return ConfigError(f"{where}: {what} (expected a scenario variable ({scen}), a vehicle "
                       f"parameter SECTION.KEY of the vehicle file (sections {sections}), {FRICTION_SCALE}, "
                       f"{FULL_LOAD_SCALE}, {KISS_SHIFT} or {OFFSET_PREFIX}MESSAGE.SIGNAL of "
                       f"{', '.join(OFFSET_SIGNALS)})")


def _distribution(where: str, table: Any, var: Variable) -> Distribution:
    if not isinstance(table, dict) or "dist" not in table:
        raise ConfigError(f"{where}: expected {{ dist = \"normal\", sigma = ... [, mean = ...] }}, "
                          f"{{ dist = \"truncnormal\", sigma = ..., n_sigma = ... [, mean = ...] }} or "
                          f"{{ dist = \"uniform\", low = ..., high = ... }}, got {table!r}")
    kind = table["dist"]
    if kind not in _DISTS:
        raise ConfigError(f"{where}.dist: unknown distribution {kind!r} (expected one of {', '.join(_DISTS)})")
    allowed = ("dist", *_DISTS[kind])
    extra = sorted(set(table) - set(allowed))
    if extra:
        raise ConfigError(f"{where}: unknown key {extra[0]!r} for a {kind} distribution "
                          f"(expected {', '.join(allowed)})")
    if kind == "truncnormal":
        if "n_sigma" not in table:
            raise ConfigError(f"{where}.n_sigma: missing (a truncated normal needs n_sigma, the cut at +- n_sigma "
                              f"standard deviations, > 0)")
        k = _number(f"{where}.n_sigma", table["n_sigma"])
        if k <= 0:
            raise ConfigError(f"{where}.n_sigma: expected a cut > 0 standard deviations, got {k:g}")
        normal = _distribution(where, {kk: v for kk, v in table.items() if kk != "n_sigma"} | {"dist": "normal"}, var)
        return Distribution(kind, normal.a, normal.b, k)
    if kind == "uniform":
        for end in ("low", "high"):
            if end not in table:
                raise ConfigError(f"{where}.{end}: missing (a uniform distribution needs low and high, in {var.unit})")
        low, high = _number(f"{where}.low", table["low"]), _number(f"{where}.high", table["high"])
        if low > high:
            raise ConfigError(f"{where}: expected low <= high, got low = {low:g}, high = {high:g}")
        return Distribution(kind, low, high)
    if "sigma" not in table:
        raise ConfigError(f"{where}.sigma: missing (a normal distribution needs sigma, a number >= 0 in {var.unit} "
                          f"or \"file\" for the sigma of the vehicle file)")
    sigma = table["sigma"]
    if sigma == "file":
        if var.sigma is None:
            raise ConfigError(f"{where}.sigma: \"file\", but the vehicle file gives {var.name} no sigma (expected a "
                              f"number >= 0 in {var.unit}, or a sigma beside the value in the vehicle file)")
        sigma = var.sigma
    sigma = _number(f"{where}.sigma", sigma)
    if sigma < 0:
        raise ConfigError(f"{where}.sigma: expected a standard deviation >= 0 (in {var.unit}), got {sigma:g}")
    mean = _number(f"{where}.mean", table["mean"]) if "mean" in table else None
    return Distribution(kind, mean, sigma)


def _spec_from_doc(doc: dict, where: str, inputs: Inputs, labels: dict[str, str] | None = None) -> Spec:
    """:param labels: how errors name a top-level key (the options' names), default ``"<where>: <key>"``."""
    at = lambda key: (labels or {}).get(key) or f"{where}: {key}"
    unknown = sorted(set(doc) - set(_TOP_KEYS))
    if unknown:
        raise ConfigError(f"{where}: unknown key {unknown[0]!r} (expected {', '.join(_TOP_KEYS)})")
    seed = doc.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(f"{at('seed')}: expected an integer >= 0, got {seed!r}")
    scenarios = _names(at("scenarios"), doc.get("scenarios", list(PAPER_SCENARIOS)), list(inputs.scenario_doc),
                       "scenarios")
    modes = _names(at("modes"), doc.get("modes", list(MODES)), MODES, "modes")
    controllers = _names(at("controllers"), doc.get("controllers", ["mpc"]), CONTROLLERS, "controllers")
    duration = None
    if "duration_s" in doc:
        duration = _number(at("duration_s"), doc["duration_s"])
        if duration <= 0:
            raise ConfigError(f"{at('duration_s')}: expected a positive number of seconds, got {duration:g}")
    faults = doc.get("faults", [])
    if not isinstance(faults, list) or not all(isinstance(f, str) for f in faults):
        raise ConfigError(f"{at('faults')}: expected a list of fault specs (strings), got {faults!r}")
    parse_faults(faults, Codec(), f"{at('faults')}:")
    known = inputs.variables
    grid_doc = doc.get("grid", {})
    if not isinstance(grid_doc, dict):
        raise ConfigError(f"{where}: [grid]: expected a table of variable = [values], got {grid_doc!r}")
    grid: dict[str, tuple[float, ...]] = {}
    for name, values in grid_doc.items():
        key = f"{where}: [grid].{name}"
        if name not in known:
            raise _unknown_variable(key, name, known)
        values = values if isinstance(values, list) else [values]
        if not values:
            raise ConfigError(f"{key}: expected a non-empty list of numbers in {known[name].unit}")
        grid[name] = tuple(_number(f"{key}[{i}]", v) for i, v in enumerate(values))
    mc = doc.get("monte_carlo", {})
    if not isinstance(mc, dict):
        raise ConfigError(f"{where}: [monte_carlo]: expected a table with samples and [monte_carlo.vary], got {mc!r}")
    extra = sorted(set(mc) - {"samples", "vary"})
    if extra:
        raise ConfigError(f"{where}: [monte_carlo]: unknown key {extra[0]!r} (expected samples, vary)")
    samples, vary = 0, {}
    if mc:
        got = mc.get("samples")
        if isinstance(got, bool) or not isinstance(got, int) or got < 1:
            raise ConfigError(f"{where}: [monte_carlo].samples: expected an integer >= 1, got {got!r}")
        samples = got
        vary_doc = mc.get("vary")
        if not isinstance(vary_doc, dict) or not vary_doc:
            raise ConfigError(f"{where}: [monte_carlo.vary]: expected a table of variable = {{ dist = ..., ... }}, "
                              f"got {vary_doc!r}")
        for pattern, table in vary_doc.items():
            key = f"{where}: [monte_carlo.vary].{json.dumps(pattern) if '.' in pattern else pattern}"
            names = [n for n in known if fnmatch.fnmatchcase(n, pattern)]
            if not names:
                raise _unknown_variable(key, pattern, known)
            for n in names:
                if n in grid:
                    raise ConfigError(f"{key}: {n} is already a [grid] variable (a variable is either in the grid "
                                      f"or drawn)")
                vary[n] = _distribution(key, table, known[n])
    design = "monte_carlo"
    env = doc.get("envelope")
    if env is not None:
        key = f"{where}: [envelope]"
        if mc:
            raise ConfigError(f"{key}: a campaign draws its cars from the envelope or from [monte_carlo], not both")
        if not isinstance(env, dict) or sorted(set(env) - {"samples", "design"}):
            raise ConfigError(f"{key}: expected a table of samples = N and design = "
                              f"{' or '.join(map(json.dumps, DESIGNS))}, got {env!r}")
        got = env.get("samples")
        if isinstance(got, bool) or not isinstance(got, int) or got < 1:
            raise ConfigError(f"{key}.samples: expected an integer >= 1, got {got!r}")
        samples = got
        design = env.get("design", "lhs")
        if design not in DESIGNS:
            raise ConfigError(f"{key}.design: expected one of {', '.join(DESIGNS)}, got {design!r}")
        for n in envelope_vary(inputs):
            if n in grid:
                raise ConfigError(f"{key}: {n} is drawn from the envelope and a [grid] variable (either, not both)")
        vary = envelope_vary(inputs)
    launches = doc.get("launches", 1)
    if isinstance(launches, bool) or not isinstance(launches, int) or not 1 <= launches <= 100:
        raise ConfigError(f"{at('launches')}: expected an integer 1..100 (launches of each run on the same car, the "
                          f"TCU's learnt state carried), got {launches!r}")
    return Spec(seed, scenarios, modes, controllers, duration, tuple(faults), grid, samples, vary, design, launches,
                env is not None)


def load_spec(path: str | Path, files: dict[str, str] = DEFAULT_FILES, keys: KeyRing | None = None
              ) -> tuple[Spec, Inputs]:
    """Read a spec file and the parameter files it names (``[files]``, relative to the spec; else ``files``);
    ``keys``: the runs' SecOC keys (:class:`Inputs`).

    :raises ConfigError: naming the spec (or parameter) file, the key and what was expected.
    """
    doc = read_toml(path)
    where = str(path)
    given = doc.get("files", {})
    if not isinstance(given, dict) or sorted(set(given) - set(_FILE_KEYS)):
        raise ConfigError(f"{where}: [files]: expected a table of {', '.join(_FILE_KEYS)} = \"path\", got {given!r}")
    files = dict(files)
    for k, v in given.items():
        if not isinstance(v, str):
            raise ConfigError(f"{where}: [files].{k}: expected a path (a string), got {v!r}")
        files[k] = str(Path(path).parent / v)
    inputs = Inputs.read(files["vehicle"], files["scenarios"], files["tcu"], keys)
    return _spec_from_doc(doc, where, inputs), inputs


def options_spec(scenarios: str, modes: str, samples: int, seed: int, duration_s: float | None,
                 files: dict[str, str], controllers: str = "mpc", keys: KeyRing | None = None
                 ) -> tuple[Spec, Inputs]:
    """The options-only campaign: ``samples`` draws of the thermal α's with the σ of the vehicle file.

    :raises ConfigError: naming the option and what was expected.
    """
    inputs = Inputs.read(files["vehicle"], files["scenarios"], files["tcu"], keys)
    names = list(PAPER_SCENARIOS) if scenarios == "all" else scenarios
    doc: dict[str, Any] = {"seed": seed, "scenarios": names, "modes": modes, "controllers": controllers}
    if duration_s is not None:
        doc["duration_s"] = duration_s
    if samples:
        doc["monte_carlo"] = {"samples": samples, "vary": {"thermal.alpha_*": {"dist": "normal", "sigma": "file"}}}
    labels = {"scenarios": "--scenario", "modes": "--modes", "controllers": "--controllers", "seed": "--seed",
              "duration_s": "--duration"}
    return _spec_from_doc(doc, "options", inputs, labels), inputs


# --- planning the runs ------------------------------------------------------------------------


def _digest(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def _seed(*parts: int) -> int:
    """A 32-bit seed derived from ``parts`` by numpy's SeedSequence (stable across versions)."""
    return int(np.random.SeedSequence(list(parts)).generate_state(1)[0])


def _crc(text: str) -> int:
    return zlib.crc32(text.encode())


def campaign_id(spec: Spec, inputs: Inputs) -> str:
    """What a campaign's rows depend on besides their keys: the spec (but its sample count), the
    nominal parameter files' contents and whether SecOC is on (not its keys). ``--resume`` refuses a
    file of another campaign."""
    tcu = dataclasses.asdict(inputs.tcu_params)
    tcu.pop("path", None)
    return _digest({"spec": spec.identity(), "vehicle": inputs.vehicle_doc, "scenarios": inputs.scenario_doc,
                    "tcu": tcu, "secoc": inputs.secoc is not None})[:16]


def envelope_vary(inputs: Inputs) -> dict[str, Distribution]:
    """The variables of an envelope campaign and their laws, from the TCU file's ``[envelope]``
    (:mod:`hil_bench.sweep.envelope`)."""
    sigmas = {n: v.sigma for n, v in inputs.variables.items() if v.sigma is not None}
    return {n: Distribution(*law) for n, law in
            envelope_ranges(inputs.tcu_params.envelope, inputs.vehicle_doc, sigmas).items()}


def _latin_hypercube(spec: Spec) -> dict[str, np.ndarray]:
    """A Latin hypercube of ``spec.samples`` points: per variable, the cumulative probabilities of its
    samples, one in each of ``samples`` equal strata, the strata in a random order of the variable's own
    (seeded by the campaign seed and the variable's name, so adding a variable leaves the others alone)."""
    n = spec.samples
    out = {}
    for var in spec.vary:
        rng = np.random.default_rng([spec.seed, _crc(var), n])
        out[var] = (rng.permutation(n) + rng.random(n)) / n
    return out


def _with_seed(fault: str, seed: int) -> str:
    kind = fault.split(":", 1)[0]
    opts = fault.split(",")[1:]
    if kind in STOCHASTIC_FAULTS and not any(o.startswith("seed=") for o in opts):
        return f"{fault},seed={seed}"
    return fault


def plan(spec: Spec, inputs: Inputs, interface: str = "inproc", record: bool = False) -> list[RunTask]:
    """Every run of the campaign, in a fixed order: scenario, grid point, sample, controller, mode.

    Seeds: sample ``i`` draws each variable from its own stream, seeded by (campaign seed, i, the
    variable's name), so a variable's draws do not change when another is added; all modes and
    grid points and controllers of a sample share its draws (the HEV-vs-ICE comparison is paired). A run's own
    seed (for faults that draw random numbers and name no seed) follows from the campaign seed,
    the sample and the grid point, shared by the modes. The key hashes what the run does: its
    scenario, mode, values, sample, seed, duration and faults.
    """
    known = inputs.variables
    grid_names = list(spec.grid)
    points = [dict(zip(grid_names, combo)) for combo in itertools.product(*spec.grid.values())]
    strata = _latin_hypercube(spec) if spec.design == "lhs" else {}
    tasks = []
    for name in spec.scenarios:
        sc = inputs.scenario(name)
        for point in points:
            for sample in (range(spec.samples) if spec.samples else (None,)):
                sample_seed = None if sample is None else _seed(spec.seed, sample)
                values = dict(point)
                for var, dist in spec.vary.items():
                    nominal = known[var].nominal(inputs, sc)
                    if strata:
                        values[var] = dist.ppf(float(strata[var][sample]), nominal)
                    else:
                        assert sample_seed is not None  # variables are drawn only in a campaign with samples
                        values[var] = dist.draw(np.random.default_rng([sample_seed, _crc(var)]), nominal)
                scenario_values = {f.name: float(values.get(f.name, getattr(sc, f.name)))
                                   for f in dataclasses.fields(Scenario) if f.metadata.get("unit")}
                if spec.duration_s is not None and "duration_s" not in values:
                    scenario_values["duration_s"] = spec.duration_s
                run_seed = _seed(spec.seed, 0 if sample is None else sample + 1, _crc(_digest(point)), _crc(name))
                faults = tuple(_with_seed(f, run_seed) for f in spec.faults)
                for controller, mode in itertools.product(spec.controllers, spec.modes):
                    what = {"scenario": name, "mode": mode, "controller": controller, "sample": sample,
                            "seed": spec.seed, "values": values, "duration_s": scenario_values["duration_s"],
                            "faults": faults}
                    if spec.launches != 1:
                        what["launches"] = spec.launches
                    tasks.append(RunTask(_digest(what)[:16], name, mode, controller, sample, spec.seed, sample_seed,
                                         run_seed, values, scenario_values, faults, inputs, interface, record,
                                         spec.launches))
    return tasks
