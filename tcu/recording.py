"""What the TCU records of itself: set points, estimate, weight switch, MPC internals.

Entity paths under ``/tcu/`` (the conventions of :mod:`dbc.recording`); the same code
serves the ``tcu`` process and the in-process bench.
"""
from __future__ import annotations

from dbc.recording import ColumnRecorder

from .control.plausibility import CHECKS
from .interface import TcuCommand

_FIELDS = ("omega_e_ref", "omega_c_ref", "theta_cm_hat", "T_e_ref", "T_fc_ref", "T_m_ref", "accel_pedal_pct",
           "x_to_ref_mm")
#: horizon steps whose prediction is recorded, at the time it predicts: the clutch delay and the end
PRED_STEPS = (10, 25)


def record_command(rec: ColumnRecorder, t: float, c: TcuCommand, period_s: float = 0.01) -> None:
    """Record one step's command and internals at the TCU's time ``t`` (s)."""
    for name in _FIELDS:
        rec.scalar(f"/tcu/{name}", t, getattr(c, name))
    rec.scalar("/tcu/phase", t, int(c.phase))
    rec.scalar("/tcu/em_assist_active", t, float(c.em_assist_active))
    rec.scalar("/tcu/mpc/solve_time_us", t, c.mpc_solve_time_us)
    rec.scalar("/tcu/mpc/iterations", t, c.mpc_iterations)
    rec.scalar("/tcu/mpc/slack", t, c.mpc_slack)
    rec.scalar("/tcu/em_inhibited", t, float(c.em_inhibited))
    for name, value in c.adaptation:  # what the TCU knows of the car (tcu.control.adaptation)
        rec.scalar(f"/tcu/adapt/{name}", t, value)
    for name in CHECKS:  # 1 while the plausibility check is failing
        rec.scalar(f"/tcu/plausibility/{name}", t, float(name in c.plausibility_faults))
    for q, pred in (("omega_e", c.omega_e_pred), ("omega_c", c.omega_c_pred)):
        for j in PRED_STEPS:
            if len(pred) >= j:
                rec.scalar(f"/tcu/mpc/{q}_pred_{j}", t + j * period_s, pred[j - 1])
