"""Launch set points ω_e^ref(t), ω_c^ref(t) (parameters.md §3; [P19] Figs. 4 and 7 show them only
as black lines).

With τ = t / t_lock ∈ [0, 1]::

    ω_c^ref = ω_lock (3τ² − 2τ³)
    ω_e^ref = ω_c^ref + ω_idle (1 − 3τ² + 2τ³) + A_s τ² (1 − τ)²

and ω_e^ref = ω_c^ref = ω_lock for t ≥ t_lock, ω_e^ref = ω_idle, ω_c^ref = 0 for t ≤ 0. Slip and
slip rate both vanish at t_lock (no-lurch: equal accelerations at lock-up), and ω_e^ref(0) = ω_idle
is above the no-kill limit of eq. (10).

The end of the slip is not the set points' but the final approach's (:mod:`tcu.control.final_approach`):
it replaces them about 2 T_sync before t_lock, or once the measured slip closes fast.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # tcu.params checks its file with these set points: it imports this module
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
    """

    def __init__(self, sp: SetpointParams, Ts: float, n: int):
        self._sp, self._Ts, self._n = sp, Ts, n
        self._offsets = np.arange(n + 1) * Ts
        n_grid = int(math.ceil(sp.t_lock / Ts)) + 2 * (n + 1)
        self._grid = setpoints(np.arange(n_grid) * Ts, sp)
        self._last = n_grid - n - 1  # past t_lock + n Ts the set points are constant

    def window(self, ts: float) -> tuple[np.ndarray, np.ndarray]:
        """``(omega_e_ref, omega_c_ref)`` at ts, ts + Ts, ..., ts + n Ts (ts = time since the launch
        start, s), rad/s; off the grid (a jittered clock) they are evaluated instead of looked up."""
        k = round(ts / self._Ts)
        if abs(ts - k * self._Ts) < 1e-9 and k >= 0:
            k = min(k, self._last)
            return self._grid[0][k:k + self._n + 1], self._grid[1][k:k + self._n + 1]
        return setpoints(ts + self._offsets, self._sp)
