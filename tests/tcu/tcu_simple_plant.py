"""A SIMPLE two-inertia launch plant for the TCU's closed-loop tests (not the emulators).

Independent of ``tcu`` and of ``ecu_emulators``: its own numbers, written from parameters.md
§1.1-1.7 in their simplest form, with two deliberate mismatches against the TCU's nominal models:

* the clutch torque is the nominal cushion-spring model times ``clutch_gain`` (e.g. 0.85 or 1.15),
* the engine's torque build-up differs from the TCU's nominal one (``[engine_map]`` T_NA 70 N m at
  once, the rest with a 1.2 s turbo lag): 80 N m at once and a 0.6 s lag, a faster engine the TCU's
  engine model reads off the reported torque and its plausibility band accepts (T_e_tol, tau_tb_min).

Slip/lock logic: the clutch locks when the slip reaches zero with a transmissible torque inside
the capacity, and unlocks when the needed torque exceeds it. A hill-holder keeps the wheel at rest
while the drive torque is below the road load (eq. (3) with T_brake).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from tcu.interface import TcuCommand, TcuMeasurement

J_EF = 0.20
R1RD, R2RD = 3.8 * 3.9, 1.33 * 3.9  # r_2 = 1.33: the vehicle's [C] value (parameters.md §2 had 1.7)
# J_v of parameters.md §1.1 with §2's inertias: s = 0, and s = 1 with the EM rotor
J_V = {s: 157.36 + 0.05 + 0.020 * 3.9**2 + 0.015 * R1RD**2 + (0.002 + s * 0.030) * R2RD**2 for s in (0, 1)}
B_E = B_G = 0.03
M_VEH, G, R_W, F_ROLL, RHO, A_F, C_X = 1600.0, 9.81, 0.31, 0.012, 1.2, 2.2, 0.32
TAU_C, TAU_M, TAU_TB, T_NA = 0.10, 0.05, 0.60, 80.0
W_FL = np.array([80, 105, 130, 157, 183, 210, 262, 314, 366, 419, 471, 500], float)
T_FL = np.array([150, 200, 270, 320, 334, 334, 334, 315, 285, 245, 195, 160], float)


def clutch_capacity(x_to_mm: float, gain: float) -> float:
    """n mu R_m F(delta) with mu = 0.33 * gain; x_to from rest (0 engaged, 9.5 released)."""
    delta = (9.5 - x_to_mm) / 4.5 - 1.0
    if delta <= 0.0:
        return 0.0
    f = 6100.0 * math.expm1(3.0 * min(delta, 0.8) / 0.8) / math.expm1(3.0)
    return 2 * 0.33 * gain * 0.100 * f


@dataclass
class SimplePlant:
    s: int = 1
    slope_deg: float = 10.0
    clutch_gain: float = 1.0
    report_brake_in_T_w: bool = False
    dt: float = 1e-3
    omega_e: float = 85.0
    omega_w: float = 0.0
    x_to: float = 9.5
    T_m: float = 0.0
    z_tb: float = 0.0
    locked: bool = False
    T_fc: float = 0.0
    T_e: float = 0.0
    T_brake: float = 0.0
    log: list = field(default_factory=list)

    def road_load(self) -> float:
        phi = math.radians(self.slope_deg)
        v = R_W * self.omega_w
        return M_VEH * G * R_W * (math.sin(phi) + F_ROLL * math.cos(phi)) + 0.5 * RHO * A_F * C_X * v * v * R_W

    def engine_torque(self, pedal: float) -> float:
        w = self.omega_e
        t0 = -(16.3 + 2.627e-4 * w * w)
        tfl = float(np.interp(w, W_FL, T_FL))
        cmd = t0 + pedal / 100.0 * (tfl - t0)
        if pedal <= 0.0:  # idle governor of the engine ECU
            cmd = max(cmd, min(max(B_E * 85.0 + 8.0 * (85.0 - w), 0.0), 60.0))
        na = min(T_NA, tfl)
        z_dem = min(max((cmd - na) / max(tfl - na, 1e-9), 0.0), 1.0)
        self.z_tb += self.dt * (z_dem - self.z_tb) / TAU_TB
        return min(cmd, na + self.z_tb * (tfl - na))

    def advance(self, cmd: TcuCommand, duration: float) -> None:
        for _ in range(int(round(duration / self.dt))):
            self._substep(cmd)

    def _substep(self, cmd: TcuCommand) -> None:
        dt, s = self.dt, self.s
        self.x_to += dt * (cmd.x_to_ref_mm - self.x_to) / TAU_C
        T_m_ref = min(max(cmd.T_m_ref, 0.0), 140.0) if (cmd.motor_enable and s) else 0.0
        self.T_m += dt * (T_m_ref - self.T_m) / TAU_M
        T_e = self.T_e = self.engine_torque(cmd.accel_pedal_pct)
        cap = clutch_capacity(self.x_to, self.clutch_gain)
        T_load = self.road_load()
        drive_em = s * R2RD * self.T_m
        J_v = J_V[s]
        if self.locked:
            J_tot = J_EF * R1RD**2 + J_v
            acc_w = (R1RD * (T_e - B_E * self.omega_e) + drive_em - B_G * R1RD**2 * self.omega_w - T_load) / J_tot
            T_need = T_e - B_E * self.omega_e - J_EF * R1RD * acc_w
            if abs(T_need) > cap:
                self.locked = False
            else:
                self.T_fc = T_need
                self.omega_w += dt * acc_w
                self.omega_e = R1RD * self.omega_w
                self.T_brake = 0.0
                return
        slip = self.omega_e - R1RD * self.omega_w
        T_fc = self.T_fc = cap if slip > 0 else -cap
        acc_e = (T_e - B_E * self.omega_e - T_fc) / J_EF
        net = R1RD * T_fc + drive_em - B_G * R1RD**2 * self.omega_w - T_load
        self.T_brake = 0.0
        if self.omega_w <= 0.0 and net < 0.0:  # hill-holder
            self.T_brake, net, self.omega_w = -net, 0.0, 0.0
        we_new = self.omega_e + dt * acc_e
        ww_new = self.omega_w + dt * net / J_v
        new_slip = we_new - R1RD * ww_new
        if slip > 0 and new_slip <= 0 and cap > 0:  # slip crosses zero: try to lock (momentum kept)
            J_tot = J_EF * R1RD**2 + J_v
            ww = (J_EF * R1RD * we_new + J_v * ww_new) / J_tot
            self.omega_w, self.omega_e, self.locked = ww, R1RD * ww, True
            return
        self.omega_e, self.omega_w = we_new, ww_new

    def measure(self, t: float, launch_request: bool) -> TcuMeasurement:
        T_w = self.road_load() + (self.T_brake if self.report_brake_in_T_w else 0.0)
        return TcuMeasurement(t=t, omega_e=self.omega_e, omega_c=R1RD * self.omega_w, omega_w=self.omega_w,
                              T_w=T_w, slope_deg=self.slope_deg, launch_request=launch_request,
                              T_e_actual=self.T_e, x_to_actual_mm=self.x_to, T_m_actual=self.T_m)


def run_launch(controller, s: int, clutch_gain: float = 1.0, t_request: float = 0.2, t_end: float = 3.6,
               report_brake_in_T_w: bool = False, timer=None):
    """Closed loop: TCU every 10 ms, plant at 1 ms. Returns a dict of arrays (one row per TCU step)."""
    plant = SimplePlant(s=s, clutch_gain=clutch_gain, report_brake_in_T_w=report_brake_in_T_w)
    rows = []
    n = int(round(t_end / 0.01))
    for k in range(n):
        t = k * 0.01
        meas = plant.measure(t, t >= t_request - 1e-9)
        if timer is not None:
            t0 = timer()
            cmd = controller.step(meas)
            timer.samples.append(timer() - t0)
        else:
            cmd = controller.step(meas)
        rows.append((t, meas.omega_e, meas.omega_c, cmd.phase.value, cmd.T_e_ref, cmd.T_fc_ref, cmd.T_m_ref,
                     cmd.accel_pedal_pct, cmd.x_to_ref_mm, cmd.theta_cm_hat, plant.T_fc, plant.T_m, plant.T_e,
                     float(plant.locked), cmd.omega_e_ref, cmd.omega_c_ref, cmd.mpc_status.value,
                     cmd.mpc_solve_time_us, cmd.mpc_iterations, cmd.mpc_slack, float(cmd.motor_enable)))
        plant.advance(cmd, 0.01)
    names = ("t", "omega_e", "omega_c", "phase", "T_e_ref", "T_fc_ref", "T_m_ref", "pedal", "x_to_ref",
             "theta_hat", "T_fc", "T_m", "T_e", "locked", "omega_e_ref", "omega_c_ref", "status",
             "solve_us", "iters", "slack", "motor_enable")
    arr = np.array(rows)
    return {nm: arr[:, i] for i, nm in enumerate(names)}
