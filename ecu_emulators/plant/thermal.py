"""Three-node clutch thermal model, eq (5) of [P19], as reconstructed in parameters.md §1.5.

    (5a) d theta_b/dt  =  a1 beta (theta_cm - theta_b) - a2 (2 - beta)(theta_b - theta_h) + a3 P/2
    (5b) d theta_cm/dt = -a4 beta (theta_cm - theta_b) - a5 (1 - beta)(theta_cm - theta_h)
                         - a6 beta (theta_cm - theta_fs) + a7 P/2
    (5c) d theta_fs/dt =  a8 (theta_cm - theta_fs) - a9 (1 - beta)(theta_fs - theta_h)

theta_b body (pressure plate / flywheel), theta_cm clutch material (interface), theta_fs cushion
spring, theta_h ambient (bell housing), all degC. beta = 0 clutch open (no clamp force), 1 facings
clamped (slipping or locked). P = T_fc |omega_sl| is the slip power, W; each half-clutch node set
receives P/2. Note (5c) has no beta while (5b) has beta on a6, as printed in [P19]: with the clutch
open the cushion spring still exchanges heat with the facings but the facing node does not see it.
"""
from __future__ import annotations

from .params import ThermalParams

__all__ = ["thermal_derivatives"]


def thermal_derivatives(
    theta_b: float,
    theta_cm: float,
    theta_fs: float,
    P_sl: float,
    beta: float,
    theta_h: float,
    tp: ThermalParams,
) -> tuple[float, float, float]:
    """Right-hand side of eq (5) of [P19]: (d theta_b/dt, d theta_cm/dt, d theta_fs/dt), K/s.

    :param theta_b, theta_cm, theta_fs: node temperatures, degC.
    :param P_sl: slip power T_fc |omega_sl| of the whole clutch, W (split /2 per half inside).
    :param beta: 0 open, 1 clamped (slipping or locked).
    :param theta_h: ambient temperature, degC.
    """
    half = 0.5 * P_sl
    d_cb = theta_cm - theta_b
    d_cf = theta_cm - theta_fs
    open_ = 1.0 - beta
    d_b = tp.alpha_1 * beta * d_cb - tp.alpha_2 * (2.0 - beta) * (theta_b - theta_h) + tp.alpha_3 * half
    d_cm = (
        -tp.alpha_4 * beta * d_cb
        - tp.alpha_5 * open_ * (theta_cm - theta_h)
        - tp.alpha_6 * beta * d_cf
        + tp.alpha_7 * half
    )
    d_fs = tp.alpha_8 * d_cf - tp.alpha_9 * open_ * (theta_fs - theta_h)
    return d_b, d_cm, d_fs
