"""Dry-clutch torque transmissibility, eq (4) of [P19], with the sub-models of parameters.md §1.4.

    T_fc = n mu(v_s, p, theta_cm) R_m F_fc(delta_f(x_pp(x_to, theta_fs), theta_fs))

Conventions: x_to_mm is the throwout-bearing travel from its rest position, mm; 0 mm = rest =
clutch fully engaged (normally closed clutch), x_stroke = 9.5 mm = fully released; the kiss
point is at x_to = x_stroke - i_lev g_0 = 5.0 mm at 20 degC and moves towards larger x_to
(earlier contact) when the cushion spring is hot. Temperatures in degC, forces in N, pressures
in MPa, lengths in mm (bearing / pressure plate / cushion spring) or m (radii, sliding speed).

All functions are pure and take the :class:`~ecu_emulators.plant.params.ClutchParams` last.
"""
from __future__ import annotations

import math

from .params import ClutchParams

__all__ = [
    "f_theta",
    "speed_factor",
    "pressure_factor",
    "friction_coefficient",
    "cushion_spring_force_20",
    "cushion_deflection",
    "clamp_force",
    "contact_pressure",
    "torque_base",
    "torque_capacity",
]


#: the largest exponent of the cushion-spring curve evaluated: e^600 ~ 1e260, still a finite float
_EXP_MAX = 600.0


def f_theta(theta_cm: float, cp: ClutchParams) -> float:
    """Temperature factor of mu, part of eq (4) of [P19] (parameters.md §1.4), dimensionless.

    f_theta = 1 - c_1 max(0, theta_cm - theta_1) - Delta_fade / (1 + exp(-(theta_cm - theta_fade)/w_theta))

    :param theta_cm: clutch-material (interface) temperature, degC.
    """
    z = -(theta_cm - cp.theta_fade) / cp.w_theta
    fade = cp.Delta_fade / (1.0 + math.exp(z)) if z < 700.0 else 0.0
    return 1.0 - cp.c_1 * max(0.0, theta_cm - cp.theta_1) - fade


def speed_factor(v_s: float, cp: ClutchParams) -> float:
    """Sliding-speed factor of mu, 1 - a_v exp(-|v_s|/v_c), part of eq (4) of [P19]; v_s in m/s."""
    return 1.0 - cp.a_v * math.exp(-abs(v_s) / cp.v_c)


def pressure_factor(p: float, cp: ClutchParams) -> float:
    """Pressure factor of mu, 1 + k_p (p - p_0), part of eq (4) of [P19]; p in MPa."""
    return 1.0 + cp.k_p * (p - cp.p_0)


def friction_coefficient(v_s: float, p: float, theta_cm: float, cp: ClutchParams) -> float:
    """Friction coefficient mu(v_s, p, theta_cm) of eq (4) of [P19] (form of parameters.md §1.4).

    mu = mu_0 [1 - a_v exp(-v_s/v_c)] [1 + k_p (p - p_0)] f_theta(theta_cm)

    :param v_s: sliding speed at the mean radius, R_m |omega_sl|, m/s (its sign is ignored).
    :param p: contact pressure F_fc / A_f, MPa.
    :param theta_cm: clutch-material temperature, degC.
    :returns: mu, dimensionless; mu(0, p, theta_cm) is the static coefficient mu_s.
    """
    return cp.mu_0 * speed_factor(v_s, cp) * pressure_factor(p, cp) * f_theta(theta_cm, cp)


def cushion_spring_force_20(delta_mm: float, cp: ClutchParams) -> float:
    """Progressive cushion-spring load-deflection curve F_cs20(delta) at theta_ref, N (eq (4) chain).

    F_cs20 = F_max (exp(kappa delta/delta_max) - 1) / (exp(kappa) - 1) for delta >= 0, 0 below.
    Beyond delta_max the same exponential continues (the spring goes solid, very stiff); the clamp
    force is then capped at the diaphragm load by :func:`clamp_force`.

    :param delta_mm: cushion-spring deflection delta_f, mm.
    """
    if delta_mm <= 0.0:
        return 0.0
    # far beyond delta_max (a tiny delta_max) the exponential would overflow a float; capped where it
    # is already far above any diaphragm load, which clamp_force caps it to
    return cp.F_max * math.expm1(min(cp.kappa * delta_mm / cp.delta_max, _EXP_MAX)) / math.expm1(cp.kappa)


def cushion_deflection(x_to_mm: float, theta_fs: float, cp: ClutchParams) -> float:
    """Cushion-spring deflection delta_f(x_pp(x_to, theta_fs), theta_fs) of eq (4) of [P19], mm.

    x_eng = x_stroke - x_to, x_pp = x_eng / i_lev, delta_f = max(0, x_pp - g_0 + k_th (theta_fs - theta_ref)).
    The bearing travel is clipped to [0, x_stroke] (its mechanical stops).

    :param x_to_mm: throwout-bearing travel from rest, mm (0 = engaged, x_stroke = released).
    :param theta_fs: cushion-spring temperature, degC.
    """
    x_to = min(max(x_to_mm, 0.0), cp.x_stroke)
    x_pp = (cp.x_stroke - x_to) / cp.i_lev
    return max(0.0, x_pp - cp.g_0 + cp.k_th * (theta_fs - cp.theta_ref))


def clamp_force(x_to_mm: float, theta_fs: float, cp: ClutchParams) -> float:
    """Clamp force F_fc of eq (4) of [P19], N: cushion spring with thermal shift and E-softening.

    F_fc = min(k_E(theta_fs) F_cs20(delta_f), F_ds),  k_E(theta) = 1 - k_E (theta - theta_ref),
    F_ds = F_max (diaphragm-spring load near the engaged position).

    :param x_to_mm: throwout-bearing travel from rest, mm.
    :param theta_fs: cushion-spring temperature, degC.
    """
    delta = cushion_deflection(x_to_mm, theta_fs, cp)
    if delta <= 0.0:
        return 0.0
    k_E = max(0.0, 1.0 - cp.k_E * (theta_fs - cp.theta_ref))
    return min(k_E * cushion_spring_force_20(delta, cp), cp.F_max)


def contact_pressure(F_fc: float, cp: ClutchParams) -> float:
    """Mean contact pressure p = F_fc / A_f of eq (4) of [P19], MPa (F_fc in N)."""
    return F_fc / cp.A_f * 1e-6


def torque_base(x_to_mm: float, theta_cm: float, theta_fs: float, cp: ClutchParams) -> tuple[float, float]:
    """Eq (4) of [P19] without the sliding-speed factor of mu: ``(F_fc, n mu(v_s -> inf, p, theta_cm) R_m F_fc)``.

    The plant holds this over an integration substep and multiplies it by :func:`speed_factor` at
    each stage (the speed factor is 1 at v_s -> inf). Forces in N, torque in N*m.
    """
    F = clamp_force(x_to_mm, theta_fs, cp)
    if F <= 0.0:
        return 0.0, 0.0
    return F, cp.n * friction_coefficient(math.inf, contact_pressure(F, cp), theta_cm, cp) * cp.R_m * F


def torque_capacity(omega_sl: float, x_to_mm: float, theta_cm: float, theta_fs: float, cp: ClutchParams) -> float:
    """Transmissible (kinetic) clutch torque T_fc = n mu(v_s, p, theta_cm) R_m F_fc, eq (4) of [P19], N*m.

    :param omega_sl: slip speed omega_e - omega_c, rad/s (v_s = R_m |omega_sl|; 0 gives the static capacity).
    :param x_to_mm: throwout-bearing travel from rest, mm.
    :param theta_cm: clutch-material temperature, degC.
    :param theta_fs: cushion-spring temperature, degC.
    :returns: the magnitude (>= 0); the torque acts with sign(omega_sl).
    """
    return torque_base(x_to_mm, theta_cm, theta_fs, cp)[1] * speed_factor(cp.R_m * omega_sl, cp)
