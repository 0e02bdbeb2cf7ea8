"""Driveline dynamics, eqs (1)-(3) of [P19]: slipping and locked phases, road load, hill holder.

Shafts: omega_e engine, omega_w wheels, omega_c = r_1 r_d omega_w clutch disc (gearbox input),
omega_sl = omega_e - omega_c, all rad/s. Torques in N*m. The EM sits mechanically on the
secondary shaft (s = 1 physically: J_m and b_m always included); a TCU in ICE mode commands
T_m = 0. Sign convention of T_brake: as a term of eq (3), positive opposes forward motion; the
hill holder reacts the grade with T_brake < 0 (it pushes uphill), so that T_w is the torque the
wheels actually see and eq (2) gives d omega_w/dt = 0 while the car is held.

All functions are pure; :func:`driveline_constants` precomputes the lumped coefficients once.
"""
from __future__ import annotations

import math
from typing import NamedTuple

from .params import PlantParams

__all__ = [
    "DrivelineConstants",
    "driveline_constants",
    "grade_rolling_torque",
    "hill_holder",
    "slipping_rates",
    "locked_rates",
    "merge_speeds",
]


class DrivelineConstants(NamedTuple):
    """Lumped coefficients of eqs (1)-(3) of [P19] for one vehicle on one road slope."""

    J_ef: float  # engine + flywheel inertia, kg*m^2
    J_v: float  # vehicle-side inertia at the wheels, eq (2) with s = 1, kg*m^2
    J_lock: float  # locked driveline at the wheels, J_ef (r1 rd)^2 + J_v, kg*m^2
    r1rd: float  # r_1 r_d, engine-side overall reduction, -
    r2rd: float  # r_2 r_d, EM-side overall reduction, -
    b_e: float  # engine damping, N*m*s/rad
    B_slip: float  # b_g (r1 rd)^2 + b_m (r2 rd)^2, wheel-referred vehicle-side damping, N*m*s/rad
    B_lock: float  # (b_e + b_g)(r1 rd)^2 + b_m (r2 rd)^2, wheel-referred locked damping, N*m*s/rad
    T_grade_roll: float  # m g R_w (sin phi + f cos phi), N*m
    k_aero: float  # 1/2 rho A C_x R_w^3, so that the drag torque is k_aero omega_w^2, N*m*s^2/rad^2
    R_w: float  # wheel radius, m


def grade_rolling_torque(slope_deg: float, params: PlantParams) -> float:
    """Grade + rolling part of eq (3) of [P19], m g R_w (sin phi + f cos phi), N*m at the wheels."""
    rp = params.road
    phi = math.radians(slope_deg)
    return rp.m * rp.g * rp.R_w * (math.sin(phi) + rp.f * math.cos(phi))


def driveline_constants(params: PlantParams, slope_deg: float) -> DrivelineConstants:
    """Precompute the coefficients of eqs (1)-(3) of [P19] (1st gear, s = 1) for a road slope in degrees."""
    d, rp = params.driveline, params.road
    r1rd, r2rd = d.r_1 * d.r_d, d.r_2 * d.r_d
    J_v = params.J_v
    return DrivelineConstants(
        J_ef=d.J_ef,
        J_v=J_v,
        J_lock=d.J_ef * r1rd**2 + J_v,
        r1rd=r1rd,
        r2rd=r2rd,
        b_e=d.b_e,
        B_slip=d.b_g * r1rd**2 + d.b_m * r2rd**2,
        B_lock=(d.b_e + d.b_g) * r1rd**2 + d.b_m * r2rd**2,
        T_grade_roll=grade_rolling_torque(slope_deg, params),
        k_aero=0.5 * rp.rho * rp.A * rp.C_x * rp.R_w**3,
        R_w=rp.R_w,
    )


def hill_holder(T_drive: float, omega_w: float, brake_hold: bool, c: DrivelineConstants) -> tuple[bool, float]:
    """Ideal hill-holder / parking brake of eq (3) of [P19] ([A], parameters.md §1.3).

    The brake acts only with the car at rest (omega_w <= 0). It then holds the car when the
    driver presses the brake pedal, or when the drive torque does not exceed the grade + rolling
    torque (no roll-back); T_brake = T_drive - T_grade_roll makes the net wheel torque zero.
    Otherwise it is released (T_brake = 0).

    :param T_drive: drive torque at the wheels at rest (clutch and EM contributions), N*m.
    :param omega_w: wheel speed, rad/s.
    :param brake_hold: the driver holds the brake pedal.
    :returns: (held, T_brake in N*m).
    """
    if omega_w <= 0.0 and (brake_hold or T_drive <= c.T_grade_roll):
        return True, T_drive - c.T_grade_roll
    return False, 0.0


def slipping_rates(
    omega_e: float, omega_w: float, T_e: float, T_fc: float, T_m: float, brake_hold: bool, c: DrivelineConstants,
    T_fb: float = 0.0,
) -> tuple[float, float, float]:
    """Slipping phase, eqs (1)-(2) of [P19] with eq (3) as T_w.

    (1) J_ef d omega_e/dt = T_e - b_e omega_e - T_fc
    (2) J_v d omega_w/dt = r1 rd T_fc + r2 rd T_m - [b_g (r1 rd)^2 + b_m (r2 rd)^2] omega_w - T_w

    :param T_fc: transmitted clutch torque, signed (= capacity * sign(omega_sl)), N*m.
    :param T_fb: friction brake torque at the wheels while the car moves (>= 0, opposes the motion; a term of
        eq (3)'s T_brake), N*m; at rest the hill holder takes over.
    :returns: (d omega_e/dt, d omega_w/dt in rad/s^2, T_brake in N*m). A stalled engine
        (omega_e <= 0 with a negative net torque) stays at 0 rad/s.
    """
    dwe = (T_e - c.b_e * omega_e - T_fc) / c.J_ef
    if omega_e <= 0.0 and dwe < 0.0:
        dwe = 0.0
    T_drive = c.r1rd * T_fc + c.r2rd * T_m
    held, T_brake = hill_holder(T_drive, omega_w, brake_hold, c)
    if held:
        return dwe, 0.0, T_brake  # exactly zero: a rounding residue must not release the brake
    T_w = c.T_grade_roll + c.k_aero * omega_w * omega_w + T_fb
    return dwe, (T_drive - c.B_slip * omega_w - T_w) / c.J_v, T_fb


def locked_rates(
    omega_w: float, T_e: float, T_m: float, brake_hold: bool, c: DrivelineConstants, T_fb: float = 0.0
) -> tuple[float, float, float]:
    """Locked phase: eqs (1)-(2) of [P19] reduced to the wheel shaft, omega_e = omega_c = r1 rd omega_w.

    (J_ef (r1 rd)^2 + J_v) d omega_w/dt = r1 rd T_e + r2 rd T_m - [(b_e + b_g)(r1 rd)^2 + b_m (r2 rd)^2] omega_w - T_w
    internal clutch torque (from eq (1)): T_fc = T_e - b_e omega_e - J_ef d omega_e/dt

    :param T_fb: friction brake torque at the wheels while the car moves, N*m (as :func:`slipping_rates`).
    :returns: (d omega_w/dt in rad/s^2, T_brake in N*m, T_fc needed to stay locked in N*m).
    """
    omega_e = c.r1rd * omega_w
    T_drive = c.r1rd * T_e + c.r2rd * T_m
    held, T_brake = hill_holder(T_drive, omega_w, brake_hold, c)
    if held:
        dww = 0.0  # exactly zero: a rounding residue must not release the brake
    else:
        T_brake = T_fb
        dww = (T_drive - c.B_lock * omega_w - c.T_grade_roll - c.k_aero * omega_w * omega_w - T_fb) / c.J_lock
    T_fc = T_e - c.b_e * omega_e - c.J_ef * c.r1rd * dww
    return dww, T_brake, T_fc


def merge_speeds(omega_e: float, omega_w: float, c: DrivelineConstants) -> float:
    """Common wheel speed at lock-up by conservation of angular momentum at the clutch, rad/s.

    (J_ef + J_v/(r1 rd)^2) omega_c,new = J_ef omega_e + J_v/(r1 rd)^2 omega_c, omega_c = r1 rd omega_w.
    """
    return (c.J_ef * c.r1rd * omega_e + c.J_v * omega_w) / c.J_lock
