"""48 V Li-ion pack and its BMS: state of charge, terminal voltage, lumped temperature, current limits.

[P19] closes with the battery status as future work ("a more complex HEV model to include also the
thermal evolution of the electric motor as well as the battery status"); the pack and its values are
``[bms]`` of the vehicle file, each with its source. The pack is ``n_s`` cells in series, an equivalent
circuit of one open-circuit voltage and one internal resistance (the R_int model):

- state of charge (coulomb counting):  d SOC/dt = −I / (3600 Q),  I > 0 discharging, Q in Ah;
- terminal voltage:  V = n_s OCV_cell(SOC) − I R_i(θ),  OCV_cell from the ``[bms]`` table (linear between
  its points);
- internal resistance rising at low temperature (Arrhenius):  R_i(θ) = R_25 exp(B (1/T − 1/T_25)), T in K;
- one lumped thermal mass cooled to ambient:  C dθ/dt = I² R_i − hA (θ − θ_amb)  (Joule heat only; the
  reversible heat is left out);

and the BMS's own limits, each a current, positive, from the SOC window, the temperature and the cell voltage
window (the lowest cell at ``v_cell_min`` while discharging, the highest at ``v_cell_max`` while charging):

- discharge:  I_dis = min(I_dis,max f_SOC,dis f_θ,  (n_s OCV − n_s v_cell_min) / R_i),
  f_SOC,dis = clip((SOC − SOC_min) / ΔSOC, 0, 1);
- charge:     I_chg = min(I_chg,max f_SOC,chg f_θ,  (n_s v_cell_max − n_s OCV) / R_i),
  f_SOC,chg = clip((SOC_max − SOC) / ΔSOC, 0, 1);
- f_θ = 1 between θ_low and θ_high, falling linearly to 0 at θ_min and θ_max.

A fault (latched) is a cell voltage outside [v_cell_min − v_fault_margin, v_cell_max + v_fault_margin] or the
pack above θ_max: a load that drew more than the limits allowed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from dbc.config import ConfigError, load_section, param
from dbc.table import interp

#: 0 °C in K
T_0_K = 273.15


@dataclass(frozen=True)
class BmsParams:
    """Section ``[bms]`` of the vehicle file."""

    n_s: float = param("-", 1, 100, "cells in series (a whole number)")
    Q_Ah: float = param("A*h", 0.1, 1000.0, "cell (and pack) capacity")
    soc_table: tuple[float, ...] = param("%", 0.0, 100.0, "state of charge points of the OCV table, increasing")
    ocv_table: tuple[float, ...] = param("V", 1.0, 5.0, "cell open-circuit voltage at each SOC point, increasing")
    R_25: float = param("ohm", 1e-4, 1.0, "pack internal resistance at 25 degC")
    B_R: float = param("K", 0.0, 20000.0, "Arrhenius temperature coefficient of the internal resistance")
    C_th: float = param("J/K", 1.0, 1e7, "lumped heat capacity of the pack")
    hA: float = param("W/K", 0.0, 1e4, "heat transfer to ambient")
    theta_amb: float = param("degC", -40.0, 60.0, "ambient (cooling air) temperature")
    v_cell_min: float = param("V", 1.0, 5.0, "lowest cell voltage the BMS allows (end of discharge)")
    v_cell_max: float = param("V", 1.0, 5.0, "highest cell voltage the BMS allows (end of charge)")
    v_fault_margin: float = param("V", 0.0, 1.0, "a cell this far outside its window is a fault")
    soc_min: float = param("%", 0.0, 100.0, "bottom of the usable SOC window: no discharge below it")
    soc_max: float = param("%", 0.0, 100.0, "top of the usable SOC window: no charge above it")
    soc_band: float = param("%", 0.1, 50.0, "width of the linear current derating inside each end of the window")
    I_dis_max: float = param("A", 0.0, 2000.0, "discharge current limit inside the windows")
    I_chg_max: float = param("A", 0.0, 2000.0, "charge current limit inside the windows")
    theta_min: float = param("degC", -60.0, 60.0, "no current below this pack temperature")
    theta_low: float = param("degC", -60.0, 60.0, "full current from this pack temperature")
    theta_high: float = param("degC", 0.0, 100.0, "full current up to this pack temperature")
    theta_max: float = param("degC", 0.0, 100.0, "no current above this pack temperature; above it, a fault")


def bms_params(doc: dict, path: str) -> BmsParams:
    """The ``[bms]`` section of a read vehicle file, checked as a whole.

    :raises ConfigError: naming the file and the key, for a value out of its range (see
        :func:`dbc.config.load_section`), a cell count that is not whole, an OCV table whose SOC points or
        voltages do not increase or whose arrays differ in length, windows in the wrong order, a cell
        voltage window outside the OCV table, or limits that leave no usable window.
    """
    where = f"{path}: [bms]"
    if "bms" not in doc:
        raise ConfigError(f"{path}: missing section [bms]")
    p = load_section(BmsParams, doc["bms"], where)
    if p.n_s != int(p.n_s):
        raise ConfigError(f"{where}.n_s: expected a whole number of cells, got {p.n_s:g}")
    soc, ocv = p.soc_table, p.ocv_table
    if len(soc) != len(ocv) or len(soc) < 2:
        raise ConfigError(f"{where}.ocv_table: expected as many entries as soc_table (>= 2), got {len(ocv)} and "
                          f"{len(soc)}")
    if any(b <= a for a, b in zip(soc, soc[1:])):
        raise ConfigError(f"{where}.soc_table: expected strictly increasing SOC points, got {list(soc)}")
    if any(b <= a for a, b in zip(ocv, ocv[1:])):
        raise ConfigError(f"{where}.ocv_table: expected an open-circuit voltage rising with SOC, got {list(ocv)}")
    for lo, hi in (("v_cell_min", "v_cell_max"), ("soc_min", "soc_max"), ("theta_min", "theta_low"),
                   ("theta_low", "theta_high"), ("theta_high", "theta_max")):
        if not getattr(p, lo) < getattr(p, hi):
            raise ConfigError(f"{where}.{lo}: expected {lo} < {hi}, got {getattr(p, lo):g} and {getattr(p, hi):g}")
    if not (ocv[0] <= p.v_cell_min and p.v_cell_max <= ocv[-1]):
        raise ConfigError(f"{where}.v_cell_max: expected the cell voltage window inside the ocv_table's "
                          f"{ocv[0]:g}-{ocv[-1]:g} V, got {p.v_cell_min:g}-{p.v_cell_max:g} V")
    if p.soc_min + 2 * p.soc_band > p.soc_max:
        raise ConfigError(f"{where}.soc_band: expected room for both derating bands in the SOC window "
                          f"{p.soc_min:g}-{p.soc_max:g} %, got {p.soc_band:g} %")
    return p


@dataclass
class BmsOutputs:
    """What the BMS reports (``BMS_Status``) after a step."""

    soc_pct: float
    V: float
    I: float
    theta: float
    I_dis_lim: float
    I_chg_lim: float
    fault: bool


def ramp(x: float, zero: float, full: float) -> float:
    """0 at ``zero``, 1 at ``full``, linear between (either order), clipped to [0, 1]."""
    return min(1.0, max(0.0, (x - zero) / (full - zero)))


class Battery:
    """``step(dt, I)``: the pack's state over ``dt`` at current ``I`` (A, > 0 discharging); ``out``: its status.

    :param soc_0_pct: state of charge at the start, %; :param theta_0: pack temperature at the start, °C.
    """

    def __init__(self, p: BmsParams, soc_0_pct: float, theta_0: float) -> None:
        self.p = p
        self.soc = soc_0_pct / 100.0
        self.theta = theta_0
        self.I = 0.0
        self.fault = False
        #: energy taken at the terminals, J: net (discharge positive) and discharged only
        self.E_net = 0.0
        self.E_out = 0.0
        #: charge taken, A·s (net)
        self.Q_net = 0.0

    # -- the equivalent circuit -----------------------------------------------------------------
    def ocv(self, soc_pct: float | None = None) -> float:
        """Pack open-circuit voltage, V: ``n_s`` OCV_cell(SOC)."""
        p = self.p
        return p.n_s * interp(self.soc * 100.0 if soc_pct is None else soc_pct, p.soc_table, p.ocv_table)

    def R_i(self, theta: float | None = None) -> float:
        """Pack internal resistance at ``theta`` (°C; default the pack's), Ω: Arrhenius from R_25."""
        p = self.p
        T = (self.theta if theta is None else theta) + T_0_K
        return p.R_25 * math.exp(p.B_R * (1.0 / T - 1.0 / (25.0 + T_0_K)))

    def voltage(self, I: float) -> float:
        """Terminal voltage at current ``I`` now, V."""
        return self.ocv() - I * self.R_i()

    def limits(self) -> tuple[float, float]:
        """``(discharge, charge)`` current limits now, A (>= 0)."""
        p = self.p
        soc, ocv, R = self.soc * 100.0, self.ocv(), self.R_i()
        f_theta = min(ramp(self.theta, p.theta_min, p.theta_low), ramp(self.theta, p.theta_max, p.theta_high))
        dis = min(p.I_dis_max * ramp(soc, p.soc_min, p.soc_min + p.soc_band) * f_theta,
                  (ocv - p.n_s * p.v_cell_min) / R)
        chg = min(p.I_chg_max * ramp(soc, p.soc_max, p.soc_max - p.soc_band) * f_theta,
                  (p.n_s * p.v_cell_max - ocv) / R)
        if self.fault:
            return 0.0, 0.0
        return max(0.0, dis), max(0.0, chg)

    # -- time ----------------------------------------------------------------------------------------
    def step(self, dt: float, I: float) -> None:
        """Advance ``dt`` s at current ``I`` (A, held; > 0 discharging); :attr:`out` is what it reports then."""
        p = self.p
        if not math.isfinite(I):
            I = 0.0
        R = self.R_i()
        V = self.ocv() - I * R
        self.E_net += V * I * dt
        if I > 0.0:
            self.E_out += V * I * dt
        self.Q_net += I * dt
        self.soc -= I * dt / (3600.0 * p.Q_Ah)
        # Joule heat and cooling, exact for the held power
        theta_inf = p.theta_amb + I * I * R / p.hA if p.hA > 0 else None
        if theta_inf is None:
            self.theta += I * I * R * dt / p.C_th
        else:
            self.theta = theta_inf + (self.theta - theta_inf) * math.exp(-p.hA * dt / p.C_th)
        self.I = I
        v_cell = V / p.n_s
        if (v_cell < p.v_cell_min - p.v_fault_margin or v_cell > p.v_cell_max + p.v_fault_margin
                or self.theta > p.theta_max):
            self.fault = True

    @property
    def out(self) -> BmsOutputs:
        """What the BMS reports now (its limits computed here: the status goes out every 100 ms, the step runs
        every 10 ms)."""
        dis, chg = self.limits()
        return BmsOutputs(soc_pct=self.soc * 100.0, V=self.voltage(self.I), I=self.I, theta=self.theta,
                          I_dis_lim=dis, I_chg_lim=chg, fault=self.fault)
