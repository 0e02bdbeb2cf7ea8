"""The vehicle plant: driveline (eqs 1-3), clutch torque (eq 4) and clutch thermal truth (eq 5) of [P19].

:class:`VehiclePlant` is a pure model (no bus, no clock): ``step(dt, inputs) -> outputs``.
Inside a step it integrates with Heun's method (explicit trapezoidal rule) on substeps of at
most 1 ms, inputs held constant over the step; the clamp force and the temperature factor of mu
are held over a substep, the sliding-speed factor of mu is evaluated at every stage. A zero
crossing of the slip is located inside the substep (linear interpolation, then the substep is
split there); at that instant the speeds are merged by conservation of momentum and the clutch
locks if the torque needed to stay locked is within the static capacity n mu(0, p, theta_cm)
R_m F_fc, otherwise the slip reverses. A locked clutch breaks away when the needed torque
exceeds the static capacity. The slip energy E_sl and the thermal input of eq (5) use the same
trapezoidal samples of P = T_fc omega_sl, so heat and work balance exactly.

The driver (:mod:`ecu_emulators.plant.driver`) is [P19]'s script (brake held and no launch request until
``scenario.launch_time_s``, then brake released, launch requested, pedal at ``scenario.driver_pedal_pct``), or,
for a scenario with ``n_launches`` >= 1, the stop-and-go driver of that many launches. It acts once a step, at
the step's start, on the speed the plant has then. Its brake pedal sets the service brakes' torque while the
car moves, T_fb = (brake / 100) T_fb_max + r_2 r_d min(T_m, 0) (>= 0: the EM's regenerative torque blended in),
a term of eq (3)'s T_brake; at rest the hill holder holds the car while the pedal is pressed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from ecu_emulators.scenario import Scenario
from .clutch import speed_factor, torque_base, torque_capacity
from .driveline import driveline_constants, locked_rates, merge_speeds, slipping_rates
from .driver import CycleDriver, ScriptedDriver
from .params import PlantParams
from .thermal import thermal_derivatives

__all__ = ["PlantInputs", "PlantOutputs", "VehiclePlant", "MAX_SUBSTEP_S"]

MAX_SUBSTEP_S = 1e-3
"""Longest internal integration substep, s."""
#: the integrated state (omega_e, omega_w, theta_b, theta_cm, theta_fs, E_sl): rad/s, rad/s, degC x3, J
_State = tuple[float, float, float, float, float, float]

_MS_TO_KMH = 3.6


@dataclass(frozen=True, slots=True)
class PlantInputs:
    """Actuator actuals the plant receives each step.

    Attributes:
        T_e: engine torque actual, N*m.
        x_to_mm: throwout-bearing travel from rest, mm (0 = engaged, 9.5 = fully released).
        T_m: EM torque actual at the EM shaft, N*m.
    """

    T_e: float = 0.0
    x_to_mm: float = 9.5
    T_m: float = 0.0


@dataclass(frozen=True, slots=True)
class PlantOutputs:
    """Plant state and truth after a step (SI, names after [P19]).

    Attributes:
        t: simulation time, s.
        omega_e: engine speed, rad/s.
        omega_c: clutch-disc (gearbox input) speed r_1 r_d omega_w, rad/s.
        omega_w: wheel speed, rad/s.
        v_kmh: vehicle speed R_w omega_w, km/h.
        T_w: road load at the wheels incl. T_brake, eq (3), N*m (the TCU's measured disturbance).
        T_brake: hill-holder / brake torque inside T_w, N*m (< 0 while holding the car on a grade).
        slope_deg: road slope, deg.
        T_fc: true transmitted clutch torque, N*m (capacity * sign(omega_sl) when slipping, the
            internal torque when locked, 0 when open).
        T_fc_capacity: transmissible torque n mu R_m F_fc at the present slip speed, N*m (the
            static capacity when locked).
        omega_sl: slip speed omega_e - omega_c, rad/s.
        P_sl: slip power T_fc omega_sl, W.
        E_sl: slip energy integrated since the start, J.
        theta_b, theta_cm, theta_fs: body, clutch-material and cushion-spring temperatures, degC.
        locked: the clutch is locked up (no slip).
        launch_request: the driver asks for a launch.
        driver_pedal_pct: driver's accelerator pedal, %.
        brake_pedal_pct: driver's brake pedal, %.
    """

    t: float
    omega_e: float
    omega_c: float
    omega_w: float
    v_kmh: float
    T_w: float
    T_brake: float
    slope_deg: float
    T_fc: float
    T_fc_capacity: float
    omega_sl: float
    P_sl: float
    E_sl: float
    theta_b: float
    theta_cm: float
    theta_fs: float
    locked: bool
    launch_request: bool
    driver_pedal_pct: float
    brake_pedal_pct: float


class VehiclePlant:
    """Longitudinal mild-HEV plant in 1st gear with a dry clutch (eqs (1)-(5) of [P19]).

    :param params: vehicle parameters (:func:`~ecu_emulators.plant.params.load_plant_params`).
    :param scenario: road slope, initial temperatures, idle speed and driver timing.

    Initial state: omega_e = scenario.omega_e_0, car at rest, clutch open (last inputs =
    ``PlantInputs()``), theta_b = theta_cm = theta_fs = scenario.theta_0_C, theta_h = scenario.theta_h_C.
    """

    def __init__(self, params: PlantParams, scenario: Scenario) -> None:
        self.params = params
        self.scenario = scenario
        self._c = driveline_constants(params, scenario.slope_deg)
        self._theta_h = scenario.theta_h_C
        self.t = 0.0
        self.omega_e = scenario.omega_e_0
        self.omega_w = 0.0
        self.theta_b = self.theta_cm = self.theta_fs = scenario.theta_0_C
        self.E_sl = 0.0
        self.locked = False
        self._dir = 1.0  # direction of slip used for sign(omega_sl) when omega_sl == 0
        self._inputs = PlantInputs()
        self.driver = make_driver(params, scenario)
        self._drv = (False, 0.0, 100.0)  # the driver's (launch_request, pedal %, brake %) since the last output
        self._outputs = self._make_outputs()

    def brake_torque(self, brake_pct: float, T_m: float) -> float:
        """The service brakes' friction torque at the wheels while the car moves, N*m (>= 0): the pedal's demand
        less the EM's regenerative torque at the wheels (series blending)."""
        if brake_pct <= 0.0:
            return 0.0
        return max(0.0, brake_pct * 0.01 * self.params.brakes.T_fb_max + self._c.r2rd * min(T_m, 0.0))

    @property
    def outputs(self) -> PlantOutputs:
        """The outputs at the present time, without stepping."""
        return self._outputs

    # ---------------------------------------------------------------- step
    def step(self, dt: float, inputs: PlantInputs) -> PlantOutputs:
        """Advance the plant by dt seconds with the actuator actuals held constant.

        :param dt: step length, s (normally 0.01); split into substeps of at most 1 ms.
        :raises ValueError: if dt is not a positive finite number.
        """
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt must be a positive finite number of seconds, got {dt!r}")
        self._inputs = inputs
        n_sub = max(1, math.ceil(dt / MAX_SUBSTEP_S - 1e-9))
        h = dt / n_sub
        brake_hold = self._drv[2] > 0.0
        T_e, x_to, T_m = inputs.T_e, inputs.x_to_mm, inputs.T_m
        T_fb = self.brake_torque(self._drv[2], T_m)
        c, cp = self._c, self.params.clutch
        r1rd = c.r1rd
        x = (self.omega_e, self.omega_w, self.theta_b, self.theta_cm, self.theta_fs, self.E_sl)
        locked, sdir = self.locked, self._dir
        for _ in range(n_sub):
            left = h
            events = 0
            while left > 0.0:
                # clutch state: clamp force (eq 4 chain) and mu without its speed factor, held over the substep
                F, base = torque_base(x_to, x[3], x[4], cp)
                beta = 1.0 if F > 0.0 else 0.0
                T_static = base * speed_factor(0.0, cp)
                if locked:
                    T_need = locked_rates(x[1], T_e, T_m, brake_hold, c, T_fb)[2]
                    if F > 0.0 and abs(T_need) <= T_static:
                        x = self._locked_heun(x, left, T_e, T_m, brake_hold, T_fb)
                        break
                    locked = False  # break-away: the needed torque exceeds the static capacity
                    sdir = 1.0 if T_need >= 0.0 else -1.0
                sl0 = x[0] - r1rd * x[1]
                if sl0 == 0.0:
                    # no slip: stick (lock) if the static capacity holds the driveline, else slip the torque's way
                    T_need = locked_rates(x[1], T_e, T_m, brake_hold, c, T_fb)[2]
                    if F > 0.0 and abs(T_need) <= T_static:
                        locked = True
                        continue
                    sdir = 1.0 if T_need >= 0.0 else -1.0
                elif sdir * sl0 < 0.0:
                    sdir = -sdir
                x1 = self._slip_heun(x, left, T_e, T_m, brake_hold, base, beta, sdir, T_fb)
                sl = x1[0] - r1rd * x1[1]
                if sdir * sl > 0.0 or sl0 == 0.0 or events >= 3:
                    x = x1
                    break
                # the slip reaches zero inside the substep: integrate up to the crossing only, then
                # merge the speeds (conservation of momentum) and decide lock-up / reversal at the top
                events += 1
                frac = sl0 / (sl0 - sl)
                if frac < 1.0:
                    x1 = self._slip_heun(x, left * frac, T_e, T_m, brake_hold, base, beta, sdir, T_fb)
                wm = merge_speeds(x1[0], x1[1], c)
                x = (r1rd * wm, wm) + x1[2:]
                left -= left * frac
                if left <= 1e-9 * h:
                    # crossing at the end of the substep: decide now, the next substep starts from it
                    T_need = locked_rates(wm, T_e, T_m, brake_hold, c, T_fb)[2]
                    if F > 0.0 and abs(T_need) <= T_static:
                        locked = True
                    else:
                        sdir = 1.0 if T_need >= 0.0 else -1.0
                    break
        (self.omega_e, self.omega_w, self.theta_b, self.theta_cm, self.theta_fs, self.E_sl) = x
        self.locked, self._dir = locked, sdir
        self.t += dt
        self._outputs = self._make_outputs()
        return self._outputs

    def _locked_heun(self, x: _State, h: float, T_e: float, T_m: float, brake_hold: bool, T_fb: float = 0.0) -> _State:
        """One Heun step of the locked phase (wheel-shaft form) and of eq (5) with beta = 1, P = 0."""
        c, tp, th = self._c, self.params.thermal, self._theta_h
        we, ww, tb, tc, tf, E = x
        dww1 = locked_rates(ww, T_e, T_m, brake_hold, c, T_fb)[0]
        w1 = max(0.0, ww + h * dww1)
        dww2 = locked_rates(w1, T_e, T_m, brake_hold, c, T_fb)[0]
        ww = max(0.0, ww + 0.5 * h * (dww1 + dww2))
        k1 = thermal_derivatives(tb, tc, tf, 0.0, 1.0, th, tp)
        k2 = thermal_derivatives(tb + h * k1[0], tc + h * k1[1], tf + h * k1[2], 0.0, 1.0, th, tp)
        hh = 0.5 * h
        return (c.r1rd * ww, ww, tb + hh * (k1[0] + k2[0]), tc + hh * (k1[1] + k2[1]), tf + hh * (k1[2] + k2[2]), E)

    def _slip_heun(
        self, x: _State, h: float, T_e: float, T_m: float, brake_hold: bool, base: float, beta: float, sdir: float,
        T_fb: float = 0.0,
    ) -> _State:
        """One Heun step of the slipping phase, eqs (1)-(2), with eq (5) and the slip energy.

        T_fc = sdir * base * speed_factor(R_m omega_sl): the slip direction is held over the step.
        """
        c, cp, tp, th = self._c, self.params.clutch, self.params.thermal, self._theta_h
        R_m, r1rd = cp.R_m, c.r1rd
        we, ww, tb, tc, tf, E = x
        sl0 = we - r1rd * ww
        T1 = sdir * base * speed_factor(R_m * sl0, cp)
        dwe1, dww1, _ = slipping_rates(we, ww, T_e, T1, T_m, brake_hold, c, T_fb)
        P1 = T1 * sl0
        k1 = thermal_derivatives(tb, tc, tf, P1, beta, th, tp)
        we1 = max(0.0, we + h * dwe1)
        ww1 = max(0.0, ww + h * dww1)
        sl1 = we1 - r1rd * ww1
        T2 = sdir * base * speed_factor(R_m * sl1, cp)
        dwe2, dww2, _ = slipping_rates(we1, ww1, T_e, T2, T_m, brake_hold, c, T_fb)
        P2 = T2 * sl1
        k2 = thermal_derivatives(tb + h * k1[0], tc + h * k1[1], tf + h * k1[2], P2, beta, th, tp)
        hh = 0.5 * h
        return (
            max(0.0, we + hh * (dwe1 + dwe2)),  # the engine cannot turn backwards
            max(0.0, ww + hh * (dww1 + dww2)),  # hill holder: no roll-back
            tb + hh * (k1[0] + k2[0]),
            tc + hh * (k1[1] + k2[1]),
            tf + hh * (k1[2] + k2[2]),
            E + hh * (P1 + P2),
        )

    # ---------------------------------------------------------------- outputs
    def _make_outputs(self) -> PlantOutputs:
        c, cp = self._c, self.params.clutch
        we, ww = self.omega_e, self.omega_w
        self._drv = launch, pedal, brake = self.driver.update(self.t, c.R_w * ww * _MS_TO_KMH, ww <= 0.0)
        u = self._inputs
        T_fb = self.brake_torque(brake, u.T_m)
        sl = 0.0 if self.locked else we - c.r1rd * ww
        cap = torque_capacity(sl, u.x_to_mm, self.theta_cm, self.theta_fs, cp)
        if self.locked:
            _, T_brake, T_fc = locked_rates(ww, u.T_e, u.T_m, brake > 0.0, c, T_fb)
        else:
            T_fc = (1.0 if sl > 0.0 else -1.0 if sl < 0.0 else self._dir) * cap
            T_brake = slipping_rates(we, ww, u.T_e, T_fc, u.T_m, brake > 0.0, c, T_fb)[2]
        T_w = c.T_grade_roll + c.k_aero * ww * ww + T_brake
        return PlantOutputs(
            t=self.t,
            omega_e=we,
            omega_c=c.r1rd * ww,
            omega_w=ww,
            v_kmh=c.R_w * ww * _MS_TO_KMH,
            T_w=T_w,
            T_brake=T_brake,
            slope_deg=self.scenario.slope_deg,
            T_fc=T_fc,
            T_fc_capacity=cap,
            omega_sl=sl,
            P_sl=T_fc * sl,
            E_sl=self.E_sl,
            theta_b=self.theta_b,
            theta_cm=self.theta_cm,
            theta_fs=self.theta_fs,
            locked=self.locked,
            launch_request=launch,
            driver_pedal_pct=pedal,
            brake_pedal_pct=brake,
        )


def make_driver(params: PlantParams, scenario: Scenario) -> ScriptedDriver | CycleDriver:
    """The scenario's driver: [P19]'s scripted launch, or the stop-and-go driver of ``n_launches`` >= 1."""
    sc = scenario
    if sc.n_launches < 1:
        return ScriptedDriver(sc.launch_time_s, sc.driver_pedal_pct)
    return CycleDriver(params.driver, int(sc.n_launches), sc.launch_time_s, sc.driver_pedal_pct, sc.v_cruise_kmh,
                       sc.cruise_s, sc.brake_pedal_pct, sc.gap_s, sc.gap_jitter_s, int(sc.driver_seed))
