"""Parameters of the vehicle plant, read from ``ecu_emulators/data/vehicle.toml``.

One frozen dataclass per TOML section, field names after [P19] (Pisaturo & Senatore 2019)
and ``reference/parameters.md``; every field declares its unit and a physical range
(:func:`dbc.config.param`). Derived quantities (J_v, R_m, A_f, the thermal network's
conductances) are properties computed here, never stored in the file.

Only the sections listed in :data:`PLANT_SECTIONS` are read ([brakes] and [driver]: the service brakes and
the stop-and-go driver), so the same file may hold
the sections of other emulators (engine, clutch actuator, inverter).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dbc.config import ConfigError, load_section, param, read_toml

from .driver import DriverParams

__all__ = [
    "DEFAULT_VEHICLE",
    "PLANT_SECTIONS",
    "DrivelineParams",
    "RoadParams",
    "ClutchParams",
    "ThermalParams",
    "BrakeParams",
    "DriverParams",
    "PlantParams",
    "load_plant_params",
    "plant_params",
]

DEFAULT_VEHICLE = Path(__file__).resolve().parent.parent / "data" / "vehicle.toml"

_POS = 1e-9  # lower bound of quantities that must be strictly positive


@dataclass(frozen=True)
class DrivelineParams:
    """Inertias, damping and ratios of eqs (1)-(2) of [P19] (1st gear, EM on the secondary shaft)."""

    J_ef: float = param("kg*m^2", _POS, 5.0, "engine + flywheel inertia J_e + J_f")
    J_w_wheels: float = param("kg*m^2", 0.0, 50.0, "rotating inertia of the four wheels (without the vehicle mass)")
    J_d: float = param("kg*m^2", 0.0, 5.0, "differential, at wheel speed")
    J_g1: float = param("kg*m^2", 0.0, 1.0, "gearbox primary shaft, at clutch speed")
    J_g2: float = param("kg*m^2", 0.0, 1.0, "gearbox secondary shaft, at r_d * wheel speed")
    J_g3: float = param("kg*m^2", 0.0, 1.0, "EM-side gear, at EM speed")
    J_c: float = param("kg*m^2", 0.0, 1.0, "clutch disc, at clutch speed")
    J_m: float = param("kg*m^2", 0.0, 1.0, "EM rotor")
    b_e: float = param("N*m*s/rad", 0.0, 10.0, "engine viscous damping")
    b_g: float = param("N*m*s/rad", 0.0, 10.0, "gearbox damping, primary-shaft referred")
    b_m: float = param("N*m*s/rad", 0.0, 10.0, "EM damping, EM-shaft referred")
    r_1: float = param("-", 0.1, 20.0, "1st gear reduction ratio (omega_in/omega_out)")
    r_2: float = param("-", 0.1, 20.0, "EM-side reduction ratio")
    r_d: float = param("-", 0.1, 20.0, "final drive reduction ratio")


@dataclass(frozen=True)
class RoadParams:
    """Vehicle and road-load parameters of eq (3) of [P19]."""

    m: float = param("kg", 100.0, 40000.0, "vehicle mass with occupants")
    g: float = param("m/s^2", 9.0, 10.5, "gravitational acceleration")
    R_w: float = param("m", 0.1, 1.0, "wheel rolling radius")
    A: float = param("m^2", 0.1, 20.0, "frontal area")
    C_x: float = param("-", 0.0, 2.0, "drag coefficient")
    f: float = param("-", 0.0, 0.1, "rolling-resistance coefficient")
    rho: float = param("kg/m^3", 0.5, 1.5, "air density")


@dataclass(frozen=True)
class ClutchParams:
    """Torque transmissibility of eq (4) of [P19]: friction law and clamp-force chain (parameters.md §1.4)."""

    n: float = param("-", 1.0, 20.0, "number of friction surfaces")
    R_o: float = param("m", 0.01, 0.5, "outer facing radius")
    R_i: float = param("m", 0.005, 0.5, "inner facing radius")
    mu_0: float = param("-", 0.01, 1.0, "friction coefficient scale")
    a_v: float = param("-", 0.0, 0.9, "static-to-kinetic drop of mu at zero sliding speed")
    v_c: float = param("m/s", _POS, 50.0, "sliding-speed scale of mu")
    k_p: float = param("1/MPa", -3.0, 3.0, "pressure slope of mu")
    p_0: float = param("MPa", 0.0, 5.0, "reference contact pressure of mu")
    c_1: float = param("1/K", 0.0, 0.01, "mild fade slope of mu above theta_1")
    theta_1: float = param("degC", -40.0, 400.0, "onset of mild fade")
    Delta_fade: float = param("-", 0.0, 0.95, "depth of the resin-decomposition fade")
    theta_fade: float = param("degC", 100.0, 600.0, "centre of the resin-decomposition fade")
    w_theta: float = param("K", _POS, 200.0, "width of the resin-decomposition fade")
    F_max: float = param("N", 100.0, 50000.0, "cushion-spring load at delta_max = diaphragm-spring load F_ds")
    delta_max: float = param("mm", _POS, 5.0, "cushion-spring travel to full compression")
    kappa: float = param("-", _POS, 20.0, "progressivity of the cushion-spring curve")
    g_0: float = param("mm", 0.0, 5.0, "pressure-plate gap from open to kiss point")
    i_lev: float = param("-", 1.0, 10.0, "diaphragm-finger lever ratio x_eng / x_pp")
    x_stroke: float = param("mm", 1.0, 30.0, "throwout-bearing stroke (rest = engaged to fully released)")
    k_th: float = param("mm/K", 0.0, 0.01, "thermal growth of the stack")
    k_E: float = param("1/K", 0.0, 0.002, "E-modulus softening of the cushion spring")
    theta_ref: float = param("degC", -40.0, 100.0, "temperature of the reference cushion curve F_cs20")

    @property
    def R_m(self) -> float:
        """Mean friction radius (R_o + R_i)/2, m (uniform wear)."""
        return 0.5 * (self.R_o + self.R_i)

    @property
    def A_f(self) -> float:
        """Facing area of one friction surface pi (R_o^2 - R_i^2), m^2."""
        return math.pi * (self.R_o**2 - self.R_i**2)


@dataclass(frozen=True)
class ThermalParams:
    """Three-node thermal model of eq (5) of [P19] (per clutch half), plus the node capacities.

    alpha_1, 2, 4, 5, 6, 8, 9 in 1/s; alpha_3, alpha_7 in K/J. The capacities C_b, C_cm, C_fs are
    per half-clutch (each half receives P/2) and are needed only for energy accounting.
    """

    alpha_1: float = param("1/s", 0.0, 10.0, "body <- interface conduction (G_cb/C_b)")
    alpha_2: float = param("1/s", 0.0, 10.0, "body convection (hA_b/C_b)")
    alpha_3: float = param("K/J", 0.0, 1.0, "share of P/2 heating the body ((1-chi)/C_b)")
    alpha_4: float = param("1/s", 0.0, 10.0, "interface -> body conduction (G_cb/C_cm)")
    alpha_5: float = param("1/s", 0.0, 10.0, "interface convection (hA_cm/C_cm)")
    alpha_6: float = param("1/s", 0.0, 10.0, "interface -> cushion spring conduction (G_cf/C_cm)")
    alpha_7: float = param("K/J", 0.0, 1.0, "share of P/2 heating the interface (chi/C_cm)")
    alpha_8: float = param("1/s", 0.0, 10.0, "cushion spring <- interface conduction (G_cf/C_fs)")
    alpha_9: float = param("1/s", 0.0, 10.0, "cushion-spring convection (hA_fs/C_fs)")
    C_cm: float = param("J/K", _POS, 1e5, "interface (clutch material) node capacity, per half")
    C_b: float = param("J/K", _POS, 1e5, "body node capacity, per half")
    C_fs: float = param("J/K", _POS, 1e5, "cushion-spring node capacity, per half")

    @property
    def energy_residuals(self) -> tuple[float, float, float]:
        """How far the stored alphas are from a conservative network (parameters.md §1.5).

        Returns (alpha_1 C_b - alpha_4 C_cm [W/K], alpha_6 C_cm - alpha_8 C_fs [W/K],
        alpha_3 C_b + alpha_7 C_cm - 1 [-]); all zero for an exactly conservative set.
        """
        return (
            self.alpha_1 * self.C_b - self.alpha_4 * self.C_cm,
            self.alpha_6 * self.C_cm - self.alpha_8 * self.C_fs,
            self.alpha_3 * self.C_b + self.alpha_7 * self.C_cm - 1.0,
        )


@dataclass(frozen=True)
class BrakeParams:
    """The service brakes of eq (3)'s T_brake while the car moves (:mod:`ecu_emulators.plant.driveline`).

    Friction brake torque at the wheels T_fb = (brake pedal / 100) T_fb_max - T_regen: the brake system blends
    the EM's regenerative torque in (series blending: the friction brakes give what the EM's negative torque
    does not, never less than 0).
    """

    T_fb_max: float = param("N*m", 0.0, 1e5, "friction brake torque at the wheels at full brake pedal")


@dataclass(frozen=True)
class PlantParams:
    """Everything the vehicle plant needs, one field per TOML section."""

    driveline: DrivelineParams
    road: RoadParams
    clutch: ClutchParams
    thermal: ThermalParams
    brakes: BrakeParams
    driver: DriverParams

    @property
    def J_w(self) -> float:
        """Wheel-shaft inertia incl. the vehicle's translational inertia, J_wheels + m R_w^2, kg*m^2."""
        return self.driveline.J_w_wheels + self.road.m * self.road.R_w**2

    @property
    def J_v(self) -> float:
        """Vehicle-side inertia at the wheels, J_v of eq (2) of [P19] with s = 1 (EM always coupled), kg*m^2."""
        d = self.driveline
        r1rd, r2rd = d.r_1 * d.r_d, d.r_2 * d.r_d
        return self.J_w + d.J_d + d.J_g2 * d.r_d**2 + (d.J_g1 + d.J_c) * r1rd**2 + (d.J_g3 + d.J_m) * r2rd**2


PLANT_SECTIONS = {"driveline": DrivelineParams, "road": RoadParams, "clutch": ClutchParams, "thermal": ThermalParams,
                  "brakes": BrakeParams, "driver": DriverParams}


def load_plant_params(path: str | Path = DEFAULT_VEHICLE) -> PlantParams:
    """Read the plant's sections of a vehicle file (other sections are ignored).

    :raises ConfigError: naming the file, section and key when a section is missing, a key is
        missing or unknown, a unit is wrong or a value is outside its physical range, or when
        the clutch radii are inconsistent (R_i >= R_o).
    """
    return plant_params(read_toml(path), path)


def plant_params(doc: dict, path: str | Path) -> PlantParams:
    """The plant's sections of an already read vehicle file ``doc`` (see :func:`load_plant_params`)."""
    sections: dict[str, Any] = {}  # each section its own dataclass (PLANT_SECTIONS)
    for name, cls in PLANT_SECTIONS.items():
        if name not in doc:
            raise ConfigError(f"{path}: missing section [{name}]")
        sections[name] = load_section(cls, doc[name], f"{path}: [{name}]")
    clutch = sections["clutch"]
    if clutch.R_i >= clutch.R_o:
        raise ConfigError(f"{path}: [clutch]: R_i = {clutch.R_i:g} m must be smaller than R_o = {clutch.R_o:g} m")
    return PlantParams(**sections)
