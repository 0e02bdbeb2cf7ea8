"""The TCU's start-up check that its control step fits its period (issue 12, item 5).

A horizon that passes the parameter checks (eq. (12), p Ts within the planned slipping phase) can
still cost more than a 10 ms period on this machine: the condensed QP grows with p and m. Before it
goes on the bus, ``tcu`` times its control law on a synthetic launch (the set points' speeds, the
clutch hot enough for the EM assist: the larger QP) and refuses, with exit status 2, a step whose
median CPU time exceeds ``[mpc].step_budget`` of the period. CPU time (``time.thread_time``), not
wall time: a descheduled process (another job, a VM stall) says nothing of what the step costs.
"""
from __future__ import annotations

import time
from typing import Callable

from dbc.config import ConfigError

from .control.controller import TcuController
from .control.setpoints import setpoints
from .interface import TcuMeasurement
from .params import TcuParams

__all__ = ["time_steps", "check_step_budget", "TIMED_STEPS"]

#: Slipping steps timed at start-up (after one Standby step)
TIMED_STEPS = 20


def time_steps(params: TcuParams, law: str, mode: str, n: int = TIMED_STEPS,
               clock: Callable[[], float] = time.thread_time) -> list[float]:
    """CPU seconds of ``n`` control steps of a synthetic launch start, on a throwaway controller.

    The measurement follows the launch set points (ω_e, ω_c = r₁r_d ω_w) on a flat road, the clutch
    estimate above θ_on (the EM assists: the HEV QP with its target); the plausibility checks are off
    (the speeds follow the set points, not a plant, and they cost microseconds).
    """
    theta = params.launch.theta_on + 10.0
    c = TcuController(params, mode, theta, law=law, plausibility=False)
    r1rd = params.model.r_1 * params.model.r_d
    Ts = params.mpc.Ts
    out = []
    for k in range(n + 1):
        w_e, w_c = (float(x) for x in setpoints(max(0, k - 1) * Ts, params.setpoints))
        meas = TcuMeasurement(t=k * Ts, omega_e=w_e, omega_c=w_c, omega_w=w_c / r1rd, T_w=0.0,
                              launch_request=k > 0, x_to_actual_mm=params.clutch_model.x_stroke)
        t0 = clock()
        c.step(meas)
        if k > 0:
            out.append(clock() - t0)
    return out


def check_step_budget(params: TcuParams, law: str, mode: str, period_s: float) -> float:
    """Time the control step (:func:`time_steps`) and return its median, s.

    :raises ConfigError: naming the parameter file and the horizons, when the median exceeds
        ``[mpc].step_budget`` × ``period_s``.
    """
    ts = sorted(time_steps(params, law, mode))
    median, worst = ts[len(ts) // 2], ts[-1]
    budget = params.mpc.step_budget
    if median > budget * period_s:
        mp = params.mpc
        raise ConfigError(
            f"{params.path}: [mpc].p, [mpc].m: expected a control step that fits the {period_s * 1e3:g} ms period "
            f"with margin (at most [mpc].step_budget = {budget:g} of it, {budget * period_s * 1e3:g} ms of CPU), "
            f"got {median * 1e3:.3g} ms (median of {len(ts)} timed {law} steps with p = {mp.p}, m = {mp.m}; "
            f"the slowest {worst * 1e3:.3g} ms): shorten the horizons")
    return median
