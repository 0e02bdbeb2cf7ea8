"""The driver of the plant: the paper's single scripted launch, or a stop-and-go cycle of N uphill launches.

Pure models (no bus, no clock): :meth:`update` takes the time and the vehicle speed the plant has at that
instant and returns what the driver does until the next call, ``(launch_request, pedal %, brake pedal %)``.

:class:`ScriptedDriver` is [P19]'s launch: brake held and no request until ``launch_time_s``, then the brake
released, the launch requested, the pedal at ``driver_pedal_pct`` for the rest of the run.

:class:`CycleDriver` drives the ``stop-and-go`` scenario (issue 22: [P19] "repeated uphill launch manoeuvres in
crowded traffic conditions"), a loop of ``n_launches`` times:

1. **launch and drive**: request raised, brake released, accelerator pedal from a speed-following PI driver
   (the usual driver model of drive-cycle simulation, e.g. Guzzella & Sciarretta, *Vehicle Propulsion Systems*,
   section 2.4 / ADVISOR's and FASTSim's): pedal = driver_pedal_pct + K_p (v_cruise - v) + I, the integral
   I' = K_i (v_cruise - v) only once the car has reached the cruise band (no wind-up over the launch, while the
   TCU owns the engine), pedal within [0, ``pedal_max``];
2. **cruise**: from the first time the speed is within ``v_band_kmh`` of ``v_cruise_kmh``, for ``cruise_s``;
3. **brake**: accelerator released at once, brake pedal raised at ``brake_rate`` to the scenario's
   ``brake_pedal_pct`` and held, the request still held (the driver is still "in drive"): the TCU opens the
   clutch before the engine reaches its no-kill speed;
4. **stop**: once the car stands (wheel speed 0: the hill holder holds it), brake pedal to 100 %, request
   dropped, the clutch open; the next launch after a gap ``gap_s`` + U(-``gap_jitter_s``, ``gap_jitter_s``),
   drawn from a generator seeded with ``driver_seed`` (the same cycle for the same seed).

After the last stop the driver stands for ``hold_end_s`` and :attr:`CycleDriver.done` turns true.
"""
from __future__ import annotations

import random
from dataclasses import dataclass

from dbc.config import param

__all__ = ["DriverParams", "ScriptedDriver", "CycleDriver", "STAND", "DRIVE", "CRUISE", "BRAKE"]

#: the cycle driver's phases
STAND, DRIVE, CRUISE, BRAKE = "stand", "drive", "cruise", "brake"


@dataclass(frozen=True)
class DriverParams:
    """Section ``[driver]`` of the vehicle file: how the cycle driver follows a speed and brakes."""

    K_p_v: float = param("%/(km/h)", 0.0, 100.0, "speed-following pedal gain")
    K_i_v: float = param("%/(km/h*s)", 0.0, 100.0, "speed-following integral gain (in the cruise band only)")
    pedal_max: float = param("%", 0.0, 100.0, "the largest pedal the cycle driver presses")
    v_band_kmh: float = param("km/h", 0.01, 20.0, "cruise reached within this of the cruise speed")
    brake_rate: float = param("%/s", 1.0, 10000.0, "how fast the driver's foot presses the brake pedal")
    hold_end_s: float = param("s", 0.0, 60.0, "standstill after the last stop before the cycle ends")


class ScriptedDriver:
    """[P19]'s launch: brake until ``launch_time_s``, then request and ``pedal_pct`` for good."""

    done = False

    def __init__(self, launch_time_s: float, pedal_pct: float) -> None:
        self.launch_time_s, self.pedal_pct = launch_time_s, pedal_pct

    def update(self, t: float, v_kmh: float, standing: bool) -> tuple[bool, float, float]:
        """``(launch_request, pedal %, brake pedal %)`` at time ``t`` (s); the speed is not looked at."""
        if t >= self.launch_time_s - 1e-9:
            return True, self.pedal_pct, 0.0
        return False, 0.0, 100.0


class CycleDriver:
    """The stop-and-go driver of the module doc.

    :param p: its gains (``[driver]`` of the vehicle file).
    :param n_launches: launches of the cycle, >= 1.
    :param launch_time_s: the first launch's request, s.
    :param pedal_pct: the pedal's offset of the speed-following law (the scenario's ``driver_pedal_pct``), %.
    :param v_cruise_kmh, cruise_s: the cruise speed and how long it is held.
    :param brake_pedal_pct: the brake pedal of each stop, %.
    :param gap_s, gap_jitter_s: the standstill between a stop and the next launch and its random spread, s.
    :param seed: seed of the gaps' generator.
    """

    def __init__(self, p: DriverParams, n_launches: int, launch_time_s: float, pedal_pct: float, v_cruise_kmh: float,
                 cruise_s: float, brake_pedal_pct: float, gap_s: float, gap_jitter_s: float, seed: int) -> None:
        self.p = p
        self.n_launches = n_launches
        self.pedal_0, self.v_cruise, self.cruise_s = pedal_pct, v_cruise_kmh, cruise_s
        self.brake_stop = brake_pedal_pct
        rng = random.Random(seed)
        #: the gap before each launch after the first, s
        self.gaps = [max(0.0, gap_s + rng.uniform(-gap_jitter_s, gap_jitter_s)) for _ in range(n_launches - 1)]
        self.phase = STAND
        #: launches begun so far (the one under way is number ``launch``, 1-based)
        self.launch = 0
        #: when the next launch begins (in STAND), or the cycle ends (after the last stop), s
        self.t_next = launch_time_s
        self.t_phase = 0.0  # when the phase began, s
        self.integral = 0.0  # the PI driver's integral, %
        self._t_last: float | None = None
        #: the time each launch began and each stop came, s
        self.launch_times: list[float] = []
        self.stop_times: list[float] = []
        self.done = False

    def update(self, t: float, v_kmh: float, standing: bool) -> tuple[bool, float, float]:
        """``(launch_request, pedal %, brake pedal %)`` from time ``t`` (s) at vehicle speed ``v_kmh`` (km/h);
        ``standing``: the wheels stand still (held by the hill holder)."""
        dt = 0.0 if self._t_last is None else max(0.0, t - self._t_last)
        self._t_last = t
        p = self.p
        if self.phase == STAND:
            if self.launch < self.n_launches and t >= self.t_next - 1e-9:
                self.launch += 1
                self.launch_times.append(t)
                self._enter(DRIVE, t)
                self.integral = 0.0
            else:
                if self.launch >= self.n_launches and t >= self.t_next - 1e-9:
                    self.done = True
                return False, 0.0, 100.0
        e = self.v_cruise - v_kmh
        if self.phase == DRIVE and abs(e) <= p.v_band_kmh:
            self._enter(CRUISE, t)
        if self.phase == CRUISE:
            self.integral = min(p.pedal_max, max(-p.pedal_max, self.integral + p.K_i_v * e * dt))
            if t - self.t_phase >= self.cruise_s - 1e-9:
                self._enter(BRAKE, t)
        if self.phase == BRAKE:
            if standing:
                self.stop_times.append(t)
                last = self.launch >= self.n_launches
                self.t_next = t + (p.hold_end_s if last else self.gaps[self.launch - 1])
                self._enter(STAND, t)
                return False, 0.0, 100.0
            return True, 0.0, min(self.brake_stop, p.brake_rate * (t - self.t_phase))
        pedal = min(p.pedal_max, max(0.0, self.pedal_0 + p.K_p_v * e + self.integral))
        return True, pedal, 0.0

    def _enter(self, phase: str, t: float) -> None:
        self.phase, self.t_phase = phase, t
