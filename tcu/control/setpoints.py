"""Launch set points ω_e^ref(t), ω_c^ref(t) (parameters.md §3; [P19] Figs. 4 and 7 show them only
as black lines).

With τ = t / t_lock ∈ [0, 1]::

    ω_c^ref = ω_lock (3τ² − 2τ³)
    ω_e^ref = ω_c^ref + ω_idle (1 − 3τ² + 2τ³) + A_s τ² (1 − τ)²

and ω_e^ref = ω_c^ref = ω_lock for t ≥ t_lock, ω_e^ref = ω_idle, ω_c^ref = 0 for t ≤ 0. Slip and
slip rate both vanish at t_lock (no-lurch: equal accelerations at lock-up), and ω_e^ref(0) = ω_idle
is above the no-kill limit of eq. (10).

**Final approach** (:meth:`SetpointTable.window` given the measured speeds). Near t_lock the slip
set point closes as (1 − τ)², faster and faster in relative terms, and a controller that lags it by
a fraction of a rad/s closes the last rad/s of slip at 20-30 rad/s²: the engine and clutch
accelerations still differ by that much at lock-up (the lurch). So once the set points' slip closes
faster than e^(−t/T_sync), the references are re-planned every step from the measured speeds::

    r_c,j = ω_c + (ω_c^ref(t + j T_s) − ω_c^ref(t)),    r_e,j = r_c,j + (ω_e − ω_c + ε_lock) e^(−j T_s/T_sync) − ε_lock

the clutch following the set points' increments, the slip decaying exponentially from where it is
towards −ε_lock, so it crosses the lock-up threshold ε_lock in finite time, at a slip rate of
2 ε_lock/T_sync whatever the tracking error was. It
starts where the set points' slip first closes faster than the exponential (≈ 2 T_sync before
t_lock), or earlier once the measured slip is below the set points' slip there.
"""
from __future__ import annotations

import math

import numpy as np

from tcu.params import SetpointParams

__all__ = ["setpoints", "SetpointTable"]


def setpoints(t: float | np.ndarray, sp: SetpointParams) -> tuple[np.ndarray, np.ndarray]:
    """Set points at the times ``t`` since the launch start (s), vectorised.

    :param t: scalar or array of times since the Standby → Slipping transition, s.
    :returns: ``(omega_e_ref, omega_c_ref)`` in rad/s, arrays of the shape of ``t`` (0-d for a scalar).
    """
    tau = np.minimum(np.maximum(np.asarray(t, dtype=float) * (1.0 / sp.t_lock), 0.0), 1.0)
    tau2 = tau * tau
    s = tau2 * (3.0 - 2.0 * tau)  # smoothstep 3τ² − 2τ³
    omega_c = sp.omega_lock * s
    omega_e = omega_c + sp.omega_idle * (1.0 - s) + sp.A_s * tau2 * (1.0 - tau) ** 2
    return omega_e, omega_c


class SetpointTable:
    """The set points sampled on the control grid since the launch start, computed once.

    :param sp: set-point parameters.
    :param Ts: control period, s.
    :param n: samples after the current one that :meth:`window` returns (the MPC's p, 1 for a PI).
    :param eps_lock: the lock-up threshold, rad/s: the final approach's slip decays towards −eps_lock, so
        it crosses +eps_lock in finite time (0: towards 0).
    """

    def __init__(self, sp: SetpointParams, Ts: float, n: int, eps_lock: float = 0.0):
        self._sp, self._Ts, self._n = sp, Ts, n
        self._offsets = np.arange(n + 1) * Ts
        n_grid = int(math.ceil(sp.t_lock / Ts)) + 2 * (n + 1)
        self._grid = setpoints(np.arange(n_grid) * Ts, sp)
        self._last = n_grid - n - 1  # past t_lock + n Ts the set points are constant
        slip = self._grid[0] - self._grid[1]
        self._q = math.exp(-Ts / sp.T_sync)
        self._decay = self._q ** np.arange(n + 1)
        # after its maximum, the first sample where the set points' slip closes faster than the
        # exponential: the final approach starts there, or earlier if the measured slip is already below
        # the set points' slip there (a launch that closes its slip ahead of them)
        k0 = int(np.argmax(slip))
        faster = np.flatnonzero(slip[k0 + 1:] < slip[k0:-1] * self._q)
        k_f = k0 + int(faster[0]) if faster.size else len(slip) - 1
        #: time (s) and set-point slip (rad/s) at which the final approach starts at the latest
        self.t_final, self.slip_final = k_f * Ts, float(slip[k_f])
        self._t_peak = k0 * Ts
        self.final = False  #: the final approach has started (latched until :meth:`reset`)
        self._eps = eps_lock

    def reset(self) -> None:
        """A new launch: no final approach yet."""
        self.final = False

    def window(self, ts: float, omega_e: float | None = None, omega_c: float | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
        """``(omega_e_ref, omega_c_ref)`` at ts, ts + Ts, ..., ts + n Ts (ts = time since the launch
        start, s), rad/s; off the grid (a jittered clock) they are evaluated instead of looked up.

        :param omega_e, omega_c: the measured speeds, rad/s: with them, the final approach of the module
            doc replaces the set points once their slip closes faster than e^(−t/T_sync).
        """
        k = round(ts / self._Ts)
        if abs(ts - k * self._Ts) < 1e-9 and k >= 0:
            k = min(k, self._last)
            r_e, r_c = self._grid[0][k:k + self._n + 1], self._grid[1][k:k + self._n + 1]
        else:
            r_e, r_c = setpoints(ts + self._offsets, self._sp)
        if omega_e is None or omega_c is None or not (math.isfinite(omega_e) and math.isfinite(omega_c)):
            return r_e, r_c
        if not self.final and ts > self._t_peak:
            self.final = ts >= self.t_final - 1e-9 or omega_e - omega_c < self.slip_final
        if not self.final:
            return r_e, r_c
        r_c = omega_c + (r_c - r_c[0])
        d = self._eps
        return r_c + (max(omega_e - omega_c, 0.0) + d) * self._decay - d, r_c
