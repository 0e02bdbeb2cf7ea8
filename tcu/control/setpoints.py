"""Launch set points ω_e^ref(t), ω_c^ref(t) (parameters.md §3; [P19] Figs. 4 and 7 show them only
as black lines).

With τ = t / t_lock ∈ [0, 1]::

    ω_c^ref = ω_lock (3τ² − 2τ³)
    ω_e^ref = ω_c^ref + ω_idle (1 − 3τ² + 2τ³) + A_s τ² (1 − τ)²

and ω_e^ref = ω_c^ref = ω_lock for t ≥ t_lock, ω_e^ref = ω_idle, ω_c^ref = 0 for t ≤ 0. Slip and
slip rate both vanish at t_lock (no-lurch: equal accelerations at lock-up), and ω_e^ref(0) = ω_idle
is above the no-kill limit of eq. (10).
"""
from __future__ import annotations

import numpy as np

from tcu.params import SetpointParams

__all__ = ["setpoints"]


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
