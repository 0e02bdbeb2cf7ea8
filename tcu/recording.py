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


#: the paths sampled at the step's time, in the order :func:`record_command` gives their values
_PATHS = (*(f"/tcu/{name}" for name in _FIELDS), "/tcu/phase", "/tcu/em_assist_active", "/tcu/mpc/solve_time_us",
          "/tcu/mpc/iterations", "/tcu/mpc/slack", "/tcu/em_inhibited", "/tcu/T_m_bound", "/tcu/em_limited",
          *(f"/tcu/plausibility/{name}" for name in CHECKS))  # 1 while the plausibility check is failing
_PRED_PATHS = tuple((q, j, f"/tcu/mpc/{q}_pred_{j}") for q in ("omega_e", "omega_c") for j in PRED_STEPS)
_ADAPT_PATHS: dict[tuple[str, ...], tuple[str, ...]] = {}  # the /tcu/adapt/* paths of each set of names


def record_command(rec: ColumnRecorder, t: float, c: TcuCommand, period_s: float = 0.01) -> None:
    """Record one step's command and internals at the TCU's time ``t`` (s)."""
    faults = c.plausibility_faults
    rec.row(t, _PATHS, (*(getattr(c, name) for name in _FIELDS), int(c.phase), float(c.em_assist_active),
                        c.mpc_solve_time_us, c.mpc_iterations, c.mpc_slack, float(c.em_inhibited), c.T_m_bound,
                        float(c.em_limited),
                        *(float(name in faults) for name in CHECKS)))
    if c.adaptation:  # what the TCU knows of the car (tcu.control.adaptation)
        names = tuple(name for name, _ in c.adaptation)
        paths = _ADAPT_PATHS.get(names)
        if paths is None:
            paths = _ADAPT_PATHS[names] = tuple(f"/tcu/adapt/{name}" for name in names)
        rec.row(t, paths, tuple(value for _, value in c.adaptation))
    preds = {"omega_e": c.omega_e_pred, "omega_c": c.omega_c_pred}
    for q, j, path in _PRED_PATHS:
        pred = preds[q]
        if len(pred) >= j:
            rec.scalar(path, t + j * period_s, pred[j - 1])
