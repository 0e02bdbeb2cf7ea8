"""Launch scenarios: the road, the clutch's initial temperature and the driver's timing.

Scenarios are data (``ecu_emulators/data/scenarios.toml``), one table per name, each
value with its unit and source; :func:`load_scenarios` reads and checks them.

A scenario with ``n_launches`` >= 1 is a stop-and-go cycle (issue 22): that many launches on its slope, each
driven to ``v_cruise_kmh``, held for ``cruise_s``, braked to a stop with ``brake_pedal_pct`` and followed by a
standstill of ``gap_s`` (± ``gap_jitter_s``, seeded by ``driver_seed``) with the clutch open
(:class:`ecu_emulators.plant.driver.CycleDriver`); ``n_launches`` = 0 (the default) is [P19]'s single launch.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from dbc.config import ConfigError, load_section, param, read_toml, text

DEFAULT_SCENARIOS = Path(__file__).with_name("data") / "scenarios.toml"


@dataclass(frozen=True)
class Scenario:
    """One launch manoeuvre ([P19] section "Simulation Results")."""

    description: str = text("what the scenario is, in one line")
    slope_deg: float = param("deg", -30.0, 30.0, "road slope phi of eq (3)")
    theta_0_C: float = param("degC", -40.0, 350.0, "initial temperature of all three clutch nodes of eq (5)")
    theta_h_C: float = param("degC", -40.0, 150.0, "bell-housing ambient theta_h of eq (5)")
    omega_e_0: float = param("rad/s", 0.0, 500.0, "initial (idle) engine speed")
    launch_time_s: float = param("s", 0.0, 60.0, "sim time at which the driver raises LaunchRequest")
    driver_pedal_pct: float = param("%", 0.0, 100.0, "driver's accelerator pedal after the launch request")
    duration_s: float = param("s", 0.1, 7200.0, "default length of a run (a cycle ends earlier once its driver is done)")
    soc_0_pct: float = param("%", 0.0, 100.0, "state of charge of the 48 V pack at the start", default=70.0)
    theta_w_0_C: float = param("degC", -40.0, 250.0, "EM winding temperature at the start", default=60.0)
    theta_bat_0_C: float = param("degC", -40.0, 80.0, "48 V pack temperature at the start", default=25.0)
    n_launches: float = param("-", 0.0, 200.0, "launches of a stop-and-go cycle; 0: [P19]'s single launch",
                              default=0.0)
    gap_s: float = param("s", 0.0, 600.0, "cycle: standstill between a stop and the next launch", default=15.0)
    gap_jitter_s: float = param("s", 0.0, 60.0, "cycle: the gap's uniform random spread, +-", default=0.0)
    v_cruise_kmh: float = param("km/h", 1.0, 60.0, "cycle: the speed the driver drives to after each launch",
                                default=12.0)
    cruise_s: float = param("s", 0.0, 600.0, "cycle: how long the cruise speed is held before braking", default=5.0)
    brake_pedal_pct: float = param("%", 1.0, 100.0, "cycle: the brake pedal of each stop", default=8.0)
    driver_seed: float = param("-", 0.0, 2.0**31, "cycle: seed of the driver's random gaps", default=0.0)
    name: str = ""

    @property
    def cycle(self) -> bool:
        """A stop-and-go cycle of ``n_launches`` launches (not [P19]'s single launch)."""
        return self.n_launches >= 1
    #: fault specs (:mod:`ecu_emulators.faults`) injected in every run of the scenario
    faults: tuple[str, ...] = ()


def load_scenarios(path: str | Path = DEFAULT_SCENARIOS) -> dict[str, Scenario]:
    """Read every scenario of a scenario file.

    :raises ConfigError: naming the file, the scenario and the key at fault.
    """
    return scenarios_from_doc(read_toml(path), path)


def scenarios_from_doc(doc: dict, path: str | Path) -> dict[str, Scenario]:
    """The scenarios of an already read scenario file ``doc`` (see :func:`load_scenarios`).

    :param path: the file's name (or what the values come from), the prefix of every error.
    """
    if not doc:
        raise ConfigError(f"{path}: no scenario defined")
    out = {}
    for name, table in doc.items():
        where = f"{path}: [{name}]"
        table = dict(table) if isinstance(table, dict) else table
        faults = table.pop("faults", []) if isinstance(table, dict) else []
        if not isinstance(faults, list) or not all(isinstance(f, str) for f in faults):
            raise ConfigError(f"{where}.faults: expected a list of fault specs (strings), got {faults!r}")
        sc = load_section(Scenario, table, where)
        for key in ("n_launches", "driver_seed"):
            if getattr(sc, key) != int(getattr(sc, key)):
                raise ConfigError(f"{where}.{key}: expected a whole number, got {getattr(sc, key)!r}")
        if sc.n_launches >= 1 and sc.gap_jitter_s > sc.gap_s:
            raise ConfigError(f"{where}.gap_jitter_s: expected at most gap_s = {sc.gap_s:g} s (a gap cannot be "
                              f"negative), got {sc.gap_jitter_s:g} s")
        out[name] = Scenario(**{**sc.__dict__, "name": name, "faults": tuple(faults)})
    return out


def get_scenario(name: str, path: str | Path = DEFAULT_SCENARIOS) -> Scenario:
    """Look up one scenario by name.

    :raises ConfigError: when the file has no scenario of that name (the message lists those it has).
    """
    scenarios = load_scenarios(path)
    if name not in scenarios:
        raise ConfigError(f"{path}: unknown scenario {name!r} (expected one of {', '.join(scenarios)})")
    return scenarios[name]
