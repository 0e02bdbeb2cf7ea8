"""Engine ECU model: static torque map, turbo torque build-up, idle-speed governor.

Pure: no bus. The map and the turbo lag follow parameters.md §1.6 ([P19] section
"Internal combustion engine model"): ``T_e = T_0(ω) + α_p (T_fl(ω) − T_0(ω))`` with the
motoring curve ``T_0(ω) = −(c_0 + c_2 ω²)`` and the full-load curve ``T_fl`` tabulated;
the part of the demanded torque above the naturally aspirated level follows a
first-order boost lag ``τ_tb``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from dbc.config import ConfigError, load_section, param
from dbc.table import interp


@dataclass(frozen=True)
class EngineParams:
    """Section ``[engine]`` of the vehicle file."""

    omega_map: tuple[float, ...] = param("rad/s", 0.0, 1000.0, "speed breakpoints of the full-load curve")
    T_fl: tuple[float, ...] = param("N*m", 0.0, 1000.0, "full-load torque at omega_map")
    c_0: float = param("N*m", 0.0, 100.0, "motoring curve constant: T_0 = -(c_0 + c_2 omega^2)")
    c_2: float = param("N*m*s^2/rad^2", 0.0, 1e-2, "motoring curve quadratic coefficient")
    T_min: float = param("N*m", -500.0, 0.0, "lowest engine torque, constraint (7)")
    T_max: float = param("N*m", 0.0, 1000.0, "highest engine torque, constraint (7)")
    omega_min: float = param("rad/s", 0.0, 1000.0, "no-kill speed, lower limit of constraint (10)")
    omega_max: float = param("rad/s", 0.0, 2000.0, "highest speed before critical conditions, upper limit of (10)")
    T_NA: float = param("N*m", 0.0, 1000.0, "naturally aspirated torque level, available without boost")
    tau_tb: float = param("s", 1e-3, 10.0, "turbo torque build-up time constant")
    omega_idle: float = param("rad/s", 0.0, 300.0, "idle governor set point")
    K_p_idle: float = param("1/(rad/s)", 0.0, 1.0, "idle governor proportional gain, pedal fraction per rad/s")
    K_i_idle: float = param("1/rad", 0.0, 10.0, "idle governor integral gain, pedal fraction per rad")


def full_load_torque(p: EngineParams, omega: float) -> float:
    """Full-load torque T_fl(omega) of the map (linear interpolation, held beyond the ends), N·m."""
    return interp(omega, p.omega_map, p.T_fl)


def motoring_torque(p: EngineParams, omega: float) -> float:
    """Motoring (zero-pedal) torque T_0(omega) = -(c_0 + c_2 omega^2), N·m."""
    return -(p.c_0 + p.c_2 * omega * omega)


def engine_params(doc: dict, path: str) -> EngineParams:
    """The ``[engine]`` section of a read vehicle file, checked as a whole.

    :raises ConfigError: naming the file and the key, for a value out of its range (see
        :func:`dbc.config.load_section`), a full-load curve whose speeds do not increase or whose
        arrays differ in length, limits in the wrong order, or a full-load torque at idle below the
        motoring loss there (the idle governor could not hold the engine: it would die at standstill).
    """
    where = f"{path}: [engine]"
    if "engine" not in doc:
        raise ConfigError(f"{path}: missing section [engine]")
    p = load_section(EngineParams, doc["engine"], where)
    if len(p.omega_map) != len(p.T_fl) or len(p.T_fl) < 2:
        raise ConfigError(f"{where}.T_fl: expected as many entries as omega_map (>= 2), got {len(p.T_fl)} and "
                          f"{len(p.omega_map)}")
    if any(b <= a for a, b in zip(p.omega_map, p.omega_map[1:])):
        raise ConfigError(f"{where}.omega_map: expected strictly increasing speeds, got {list(p.omega_map)}")
    for lo, hi in (("T_min", "T_max"), ("omega_min", "omega_max")):
        if not getattr(p, lo) < getattr(p, hi):
            raise ConfigError(f"{where}.{lo}: expected {lo} < {hi}, got {getattr(p, lo):g} and {getattr(p, hi):g}")
    t_fl, t_0 = full_load_torque(p, p.omega_idle), motoring_torque(p, p.omega_idle)
    if not t_fl > -t_0:
        raise ConfigError(f"{where}.T_fl: expected a full-load torque at idle (omega_idle = {p.omega_idle:g} rad/s) "
                          f"above the motoring loss there, {-t_0:.3g} N*m, so that the idle governor can hold the "
                          f"engine, got {t_fl:g} N*m")
    return p


@dataclass(frozen=True)
class EngineInputs:
    """``pedal_pct``: accelerator pedal request, %; ``omega_e``: crank speed, rad/s."""

    pedal_pct: float = 0.0
    omega_e: float = 0.0


@dataclass(frozen=True)
class EngineOutputs:
    """``T_e``: engine torque actual, N·m; ``pedal_pct``: effective pedal incl. the governor, %."""

    T_e: float
    omega_e: float
    pedal_pct: float


class EngineEcu:
    """The engine and its ECU as one model: ``step(dt, inputs) -> outputs``."""

    def __init__(self, p: EngineParams) -> None:
        if len(p.omega_map) != len(p.T_fl) or list(p.omega_map) != sorted(p.omega_map):
            raise ValueError("engine map: omega_map must be increasing and as long as T_fl")
        self.p = p
        self.z = 0.0          # boost state of the turbo lag, 0..1
        # idle governor integrator, pedal fraction: the engine has been idling before the
        # run starts [A], so it starts at the pedal that balances the motoring torque at idle
        t_0, t_fl = self.T_0(p.omega_idle), self.T_fl(p.omega_idle)
        self.i_idle = -t_0 / (t_fl - t_0)
        self.out = EngineOutputs(0.0, 0.0, 0.0)

    def T_fl(self, omega: float) -> float:
        """Full-load torque at ``omega`` (linear interpolation, held beyond the ends), N·m."""
        return full_load_torque(self.p, omega)

    def T_0(self, omega: float) -> float:
        """Motoring (zero-pedal) torque at ``omega``, N·m."""
        return motoring_torque(self.p, omega)

    def step(self, dt: float, u: EngineInputs) -> EngineOutputs:
        p = self.p
        omega = max(0.0, u.omega_e)
        alpha_cmd = min(1.0, max(0.0, u.pedal_pct / 100.0)) if math.isfinite(u.pedal_pct) else 0.0
        # idle governor: a floor on the pedal below the idle speed (anti-stall)
        e = p.omega_idle - omega
        if e > 0.0:
            self.i_idle = min(1.0, self.i_idle + p.K_i_idle * e * dt)
        else:
            self.i_idle = max(0.0, self.i_idle + p.K_i_idle * e * dt)
        alpha_gov = min(1.0, max(0.0, p.K_p_idle * e + self.i_idle))
        alpha = max(alpha_cmd, alpha_gov)
        t_fl, t_0 = self.T_fl(omega), self.T_0(omega)
        T_cmd = t_0 + alpha * (t_fl - t_0)
        # turbo torque build-up: the part above the naturally aspirated level lags
        t_na = min(p.T_NA, t_fl)
        span = t_fl - t_na
        z_dem = min(1.0, max(0.0, (T_cmd - t_na) / span)) if span > 1e-9 else 0.0
        self.z += (1.0 - math.exp(-dt / p.tau_tb)) * (z_dem - self.z)
        T_e = min(T_cmd, t_na + self.z * span)
        T_e = min(p.T_max, max(p.T_min, T_e))
        self.out = EngineOutputs(T_e=T_e, omega_e=omega, pedal_pct=100.0 * alpha)
        return self.out
