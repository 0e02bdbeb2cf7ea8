"""EM inverter model: torque through a unit-gain first-order lag, losses, winding heat, derating, DC current.

[P19] section "Electric motor model": "a simple unitary gain, first-order transfer
function with a time constant equal to 0.05 s"; constraint (9) bounds 0 ≤ T_m ≤ 140 N·m
(no regeneration). The rotor turns at ``r_2 r_d ω_w`` (the EM drives the secondary shaft).

[P19]'s future work ("the thermal evolution of the electric motor as well as the battery status"), as
``[inverter]`` of the vehicle file gives it, each value with its source:

- losses:  P_loss = k_cu T_m² (copper: the current goes with the torque) + k_fe |ω_m| (iron) + P_0
  (the inverter's own), the last two while the inverter is active (enabled, or torque still flowing);
- DC power and current:  P_dc = T_m ω_m + P_loss,  I = P_dc / V_pack (the pack voltage the BMS reports);
- two-node winding/housing thermal model to the coolant:
  C_w dθ_w/dt = k_cu T_m² − G_wh (θ_w − θ_h),
  C_h dθ_h/dt = k_fe |ω_m| + G_wh (θ_w − θ_h) − G_hc (θ_h − θ_cool);
- available torque:  T_avail = min(T_m,max f_θ(θ_w), T_bat),  f_θ falling linearly from 1 at
  ``theta_derate_start`` (150 °C) to 0 at ``theta_derate_end`` (180 °C, insulation class H), and T_bat the
  torque whose P_dc at ω_m is the BMS's discharge current limit times V_pack (the positive root of
  k_cu T² + ω_m T = I_lim V_pack − k_fe |ω_m| − P_0); the torque is clipped to it after the lag as well, so
  the inverter never draws more than the BMS allows (at the voltage it was told);
- regeneration (issue 22): a negative torque request makes the EM a generator, down to T_m,min f_θ(θ_w) and
  within the BMS's charge current limit: P_dc = T_m ω_m + P_loss ≥ −I_chg,lim V_pack, i.e. with u = −T_m the
  smaller root of k_cu u² − ω_m u + (I_chg,lim V_pack + k_fe |ω_m| + P_0) = 0 (no bound where there is none:
  the losses take the whole power).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from dbc.config import ConfigError, load_section, param

from ..lag import first_order_lag


@dataclass(frozen=True)
class InverterParams:
    """Section ``[inverter]`` of the vehicle file."""

    tau_m: float = param("s", 1e-3, 10.0, "EM torque time constant")
    T_m_min: float = param("N*m", -1000.0, 0.0, "lowest EM torque (regenerative braking; constraint (9) of a launch is 0)")
    T_m_max: float = param("N*m", 0.0, 1000.0, "highest EM torque, constraint (9)")
    ramp_out_rate: float = param("N*m/s", 1.0, 1e5, "torque ramp to 0 when the torque request is lost")
    k_cu: float = param("W/(N*m)^2", 0.0, 10.0, "copper loss per squared torque")
    k_fe: float = param("W/(rad/s)", 0.0, 100.0, "iron loss per rotor speed")
    P_0: float = param("W", 0.0, 5000.0, "the inverter's own loss while it is active")
    C_w: float = param("J/K", 1.0, 1e6, "heat capacity of the winding")
    C_h: float = param("J/K", 1.0, 1e7, "heat capacity of the stator core and housing")
    G_wh: float = param("W/K", 0.01, 1e4, "conductance winding -> housing (slot insulation)")
    G_hc: float = param("W/K", 0.01, 1e5, "conductance housing -> coolant (water jacket)")
    theta_cool: float = param("degC", -40.0, 120.0, "coolant temperature")
    theta_derate_start: float = param("degC", 0.0, 250.0, "winding temperature where torque derating starts")
    theta_derate_end: float = param("degC", 0.0, 250.0, "winding temperature of zero available torque")


def battery_torque(p: InverterParams, omega_m: float, P_avail: float) -> float:
    """The torque whose DC power at ``omega_m`` (rad/s) is ``P_avail`` (W) beyond the speed's iron and the
    constant loss: the positive root of k_cu T² + ω T = P_avail (0 for P_avail <= 0)."""
    if P_avail <= 0.0:
        return 0.0
    w = abs(omega_m)
    return 2.0 * P_avail / (w + math.sqrt(w * w + 4.0 * p.k_cu * P_avail))


#: a disabled generator's torque within this of 0 is 0 (``INV_Status.MotorTorqueActual``'s resolution), N·m: the
#: first-order lag alone never reaches 0, and an inverter with torque stays active (its P_0 and iron losses)
REGEN_SNAP_NM = 0.01


def regen_torque(p: InverterParams, omega_m: float, P_chg: float) -> float:
    """The largest generating torque magnitude u (N·m, >= 0) whose DC power charges the pack by at most
    ``P_chg`` (W, the charge current limit times the voltage) at ``omega_m`` (rad/s): the smaller root of
    k_cu u² − |ω| u + (P_chg + k_fe |ω| + P_0) = 0; ``inf`` where it has none (the losses take it all)."""
    w = abs(omega_m)
    Pc = max(0.0, P_chg) + p.k_fe * w + p.P_0
    disc = w * w - 4.0 * p.k_cu * Pc
    if disc < 0.0:
        return math.inf
    return 2.0 * Pc / (w + math.sqrt(disc))


class Inverter:
    """``step(dt, T_m_ref, enable, omega_m, V_pack, I_dis_lim) -> T_m``; ``motor_speed(omega_w)`` gives the rotor
    speed. ``V_pack`` <= 0: no pack voltage known (no BMS status), the inverter delivers nothing.

    :param theta_w_0: winding temperature at the start, °C; the housing starts where it would stand in steady
        state with that winding (θ_cool + (θ_w,0 − θ_cool) G_wh / (G_wh + G_hc)).
    """

    def __init__(self, p: InverterParams, r_2: float, r_d: float, theta_w_0: float = 60.0) -> None:
        self.p = p
        self.r_2r_d = r_2 * r_d
        self.T_m = 0.0
        self.theta_w = theta_w_0
        self.theta_h = p.theta_cool + (theta_w_0 - p.theta_cool) * p.G_wh / (p.G_wh + p.G_hc)
        #: the torque it can deliver now, N·m (and as a generator, a magnitude >= 0); its last DC power (W) and
        #: current (A, > 0 discharging)
        self.T_avail = 0.0
        self.T_regen_avail = 0.0
        self.P_dc = 0.0
        self.P_loss = 0.0
        self.I_dc = 0.0
        #: energies since the start, J: at the shaft, lost, drawn from the DC link
        self.E_shaft = 0.0
        self.E_loss = 0.0
        self.E_dc = 0.0
        #: time the delivered torque was cut below the request by the winding or the battery, s
        self.limited_s = 0.0

    def f_theta(self) -> float:
        """The winding's derating factor now: 1 up to ``theta_derate_start``, 0 from ``theta_derate_end``."""
        p = self.p
        span = p.theta_derate_end - p.theta_derate_start
        return min(1.0, max(0.0, (p.theta_derate_end - self.theta_w) / span))

    def available(self, omega_m: float, V_pack: float, I_dis_lim: float) -> float:
        """The torque the inverter may deliver now, N·m: T_m,max derated by the winding, within the BMS's limit."""
        p = self.p
        if V_pack <= 0.0:
            return 0.0
        T_bat = battery_torque(p, omega_m, I_dis_lim * V_pack - p.k_fe * abs(omega_m) - p.P_0)
        return max(0.0, min(p.T_m_max * self.f_theta(), T_bat))

    def regen_available(self, omega_m: float, V_pack: float, I_chg_lim: float) -> float:
        """The generating torque magnitude the inverter may take now, N·m (>= 0): |T_m,min| derated by the
        winding, within the BMS's charge current limit (:func:`regen_torque`); 0 without a pack voltage."""
        if V_pack <= 0.0:
            return 0.0
        return max(0.0, min(-self.p.T_m_min * self.f_theta(), regen_torque(self.p, omega_m, I_chg_lim * V_pack)))

    def step(self, dt: float, T_m_ref: float, enable: bool, omega_m: float = 0.0, V_pack: float = 0.0,
             I_dis_lim: float = 0.0, I_chg_lim: float = 0.0) -> float:
        p = self.p
        if not enable or not math.isfinite(T_m_ref):
            T_m_ref = 0.0
        self.T_avail = avail = self.available(omega_m, V_pack, I_dis_lim)
        self.T_regen_avail = lo = self.regen_available(omega_m, V_pack, I_chg_lim)
        ref = min(p.T_m_max, max(p.T_m_min, T_m_ref))
        self.T_m = min(avail, max(-lo, first_order_lag(self.T_m, min(max(ref, -lo), avail), dt, p.tau_m)))
        if not enable and -REGEN_SNAP_NM < self.T_m < 0.0:
            self.T_m = 0.0  # a generator switched off: its lag's tail ends at the bus's resolution, it goes idle
        if self.T_m < ref - 0.01 and ref > avail:
            self.limited_s += dt
        self._power(dt, omega_m, V_pack, enable)
        return self.T_m

    def ramp_out(self, dt: float, omega_m: float = 0.0, V_pack: float = 0.0, I_dis_lim: float = 0.0) -> float:
        """The request is lost: ramp the torque to 0 at ``ramp_out_rate`` (within what is available)."""
        self.T_avail = self.available(omega_m, V_pack, I_dis_lim)
        step = self.p.ramp_out_rate * dt
        if self.T_m < 0.0:  # a generator ramps up to 0 (the charge limit is not known any more: none taken)
            self.T_m = min(0.0, self.T_m + step)
        else:
            self.T_m = min(self.T_avail, max(0.0, self.T_m - step))
        self._power(dt, omega_m, V_pack, False)
        return self.T_m

    def _power(self, dt: float, omega_m: float, V_pack: float, enable: bool) -> None:
        """Losses, DC power and current of the torque just set, and the winding/housing over ``dt``."""
        p = self.p
        w = abs(omega_m)
        P_cu = p.k_cu * self.T_m * self.T_m
        active = V_pack > 0.0 and (enable or self.T_m != 0.0)
        P_fe = p.k_fe * w if active else 0.0
        self.P_loss = P_cu + P_fe + (p.P_0 if active else 0.0)
        self.P_dc = self.T_m * omega_m + self.P_loss
        self.I_dc = self.P_dc / V_pack if V_pack > 0.0 else 0.0
        self.E_shaft += self.T_m * omega_m * dt
        self.E_loss += self.P_loss * dt
        self.E_dc += self.P_dc * dt
        q_wh = p.G_wh * (self.theta_w - self.theta_h)
        self.theta_w += (P_cu - q_wh) * dt / p.C_w
        self.theta_h += (P_fe + q_wh - p.G_hc * (self.theta_h - p.theta_cool)) * dt / p.C_h

    def motor_speed(self, omega_w: float) -> float:
        """EM rotor speed for wheel speed ``omega_w``, rad/s."""
        return self.r_2r_d * omega_w


def inverter_params(doc: dict, path: str) -> InverterParams:
    """The ``[inverter]`` section of a read vehicle file, checked as a whole.

    :raises ConfigError: naming the file and the key, for a value out of its range (see
        :func:`dbc.config.load_section`) or a derating that does not start below where it ends.
    """
    where = f"{path}: [inverter]"
    if "inverter" not in doc:
        raise ConfigError(f"{path}: missing section [inverter]")
    p = load_section(InverterParams, doc["inverter"], where)
    if not p.theta_derate_start < p.theta_derate_end:
        raise ConfigError(f"{where}.theta_derate_start: expected theta_derate_start < theta_derate_end, got "
                          f"{p.theta_derate_start:g} and {p.theta_derate_end:g}")
    return p
