"""The TCU's clutch thermal observer: its own copy of eq. (5) of [P19].

The paper's TCU runs the lumped model of eq. (5), fed with the *reference* clutch torque (second
MPC output) and the measured engine and clutch speeds, and uses the clutch-material estimate
θ̂_cm to switch the EM weights at 200 °C. Reconstructed form (parameters.md §1.5), state
θ = [θ_b, θ_cm, θ_fs] in °C, slip power P = T_fc^ref |ω_e − ω_c| in W::

    dθ_b /dt =  α1 β (θ_cm − θ_b) − α2 (2 − β)(θ_b − θ_h) + α3 P/2
    dθ_cm/dt = −α4 β (θ_cm − θ_b) − α5 (1 − β)(θ_cm − θ_h) − α6 β (θ_cm − θ_fs) + α7 P/2
    dθ_fs/dt =  α8 (θ_cm − θ_fs) − α9 (1 − β)(θ_fs − θ_h)

β = 0 open (no facing contact, P = 0), β = 1 clamped (slipping or locked). For a fixed β this is
the linear system dθ/dt = A_β θ + B_β [P, 1]ᵀ (θ_h folded into the constant input), so one step of
length dt with P held is the exact zero-order-hold map θ⁺ = Φ θ + Γ [P, 1]ᵀ,
[Φ Γ; 0 I] = expm([A_β B_β; 0 0] dt). The (Φ, Γ) pairs are cached per (β, dt to the ns), as Python
floats: the step is nine products on a 3-vector, which numpy's call overhead made the TCU step's
third-largest cost.

With ``tau_c`` the reference reaches eq. (5) through the clutch actuator's unit-gain first-order lag of
[P19] (τ_c = 0.1 s): the torque the clutch transmits follows T_fc^ref with that lag, so while the
reference rises at the launch start the slip power is the lagged torque's, not the reference's
(without it the estimate ran 3-4 K ahead of the truth there and the EM switched on that much too
early). Over a step with the reference r held the lag's mean, r + (T_a − r)(τ_c/dt)(1 − e^(−dt/τ_c)),
is the torque that heats.

This is deliberately a separate implementation from the plant's (the TCU never shares code
with the emulators).
"""
from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm

from tcu.params import ThermalParams

__all__ = ["ThermalObserver"]

_CACHE_MAX = 32


class ThermalObserver:
    """Discrete-time eq. (5) observer.

    :param prm: the α's and θ_h.
    :param theta_0: initial estimate, °C: one value for all three nodes, or (θ_b, θ_cm, θ_fs).
    :param dt_nominal: step length whose (Φ, Γ) for both β are computed now rather than at first use, s.
    :param tau_c: clutch actuator time constant, s: the reference passes through its first-order lag
        (module doc); None: the reference heats as given.
    """

    def __init__(self, prm: ThermalParams, theta_0: float | tuple[float, float, float],
                 dt_nominal: float | None = None, tau_c: float | None = None):
        self._prm = prm
        self._tau_c = tau_c if tau_c is not None and tau_c > 0.0 else None
        #: the clutch torque the actuator transmits (the lag's state), N·m
        self.T_fc_actuator = 0.0
        th = np.broadcast_to(np.asarray(theta_0, dtype=float), (3,)).copy()
        if not np.all(np.isfinite(th)):
            raise ValueError(f"theta_0 must be finite, got {theta_0!r}")
        self._theta: tuple[float, float, float] = (float(th[0]), float(th[1]), float(th[2]))  # (θ_b, θ_cm, θ_fs), °C
        #: (β, dt in ns) -> (Φ's rows, Γ's P column, Γ's constant column), floats
        self._cache: dict[tuple[int, int], tuple[tuple[tuple[float, float, float], ...], tuple[float, ...],
                                                 tuple[float, ...]]] = {}
        if dt_nominal is not None and dt_nominal > 0.0:
            for beta in (0, 1):
                self._zoh(beta, int(round(dt_nominal * 1e9)))

    def continuous_matrices(self, beta: int) -> tuple[np.ndarray, np.ndarray]:
        """(A_β, B_β) of eq. (5) with inputs [P (W), 1]; rows θ_b, θ_cm, θ_fs."""
        a = self._prm
        b = float(beta)
        A = np.array([
            [-a.alpha_1 * b - a.alpha_2 * (2.0 - b), a.alpha_1 * b, 0.0],
            [a.alpha_4 * b, -a.alpha_4 * b - a.alpha_5 * (1.0 - b) - a.alpha_6 * b, a.alpha_6 * b],
            [0.0, a.alpha_8, -a.alpha_8 - a.alpha_9 * (1.0 - b)],
        ])
        B = np.array([
            [a.alpha_3 / 2.0, a.alpha_2 * (2.0 - b) * a.theta_h],
            [a.alpha_7 / 2.0, a.alpha_5 * (1.0 - b) * a.theta_h],
            [0.0, a.alpha_9 * (1.0 - b) * a.theta_h],
        ])
        return A, B

    def _zoh(self, beta: int, dt_ns: int):
        key = (beta, dt_ns)
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        A, B = self.continuous_matrices(beta)
        M = np.zeros((5, 5))
        M[:3, :3], M[:3, 3:] = A, B
        E = expm(M * (dt_ns * 1e-9))
        hit = (tuple((float(row[0]), float(row[1]), float(row[2])) for row in E[:3, :3]), tuple(float(v) for v in E[:3, 3]),
               tuple(float(v) for v in E[:3, 4]))
        if len(self._cache) >= _CACHE_MAX:
            self._cache.pop(next(iter(self._cache)))
        self._cache[key] = hit
        return hit

    def update(self, dt: float, T_fc_ref: float, omega_e: float, omega_c: float, clamped: bool) -> float:
        """Advance the estimate by ``dt`` seconds and return θ̂_cm, °C.

        :param dt: step length, s (≤ 0 or non-finite: no change).
        :param T_fc_ref: clutch torque reference held over the step, N·m (negative or non-finite taken as 0;
            through the actuator lag when ``tau_c`` was given).
        :param omega_e: measured engine speed, rad/s.
        :param omega_c: measured clutch speed, rad/s.
        :param clamped: facings in contact (β = 1); False means open (β = 0, no slip power).
        A non-finite power input is taken as 0 W, so the estimate never becomes NaN.
        """
        if not (dt > 0.0 and math.isfinite(dt)):
            return self._theta[1]
        beta = 1 if clamped else 0
        T = max(T_fc_ref, 0.0) if math.isfinite(T_fc_ref) else 0.0
        if self._tau_c is not None:
            T0, e = self.T_fc_actuator, math.exp(-dt / self._tau_c)
            self.T_fc_actuator = T + (T0 - T) * e
            T += (T0 - T) * self._tau_c / dt * (1.0 - e)  # the lag's mean over the step
        P = T * abs(omega_e - omega_c) if clamped else 0.0
        if not math.isfinite(P):
            P = 0.0
        Phi, g_P, g_1 = self._zoh(beta, int(round(dt * 1e9)))
        b, cm, fs = self._theta
        b1, cm1, fs1 = (r0 * b + r1 * cm + r2 * fs + gp * P + g1 for (r0, r1, r2), gp, g1 in zip(Phi, g_P, g_1))
        self._theta = (b1, cm1, fs1)
        return self._theta[1]

    @property
    def theta_cm(self) -> float:
        """Clutch-material (interface) temperature estimate θ̂_cm, °C."""
        return self._theta[1]

    @property
    def state(self) -> tuple[float, float, float]:
        """(θ̂_b, θ̂_cm, θ̂_fs), °C (a copy: the state is read-only)."""
        return self._theta
