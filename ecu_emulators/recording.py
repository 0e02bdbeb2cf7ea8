"""What the emulators record of themselves: the plant's truth and the actuals it integrates with."""
from __future__ import annotations

from dbc.recording import ColumnRecorder

from .plant.adapter import PlantNode

__all__ = ["record_plant"]


def record_plant(rec: ColumnRecorder, plant: PlantNode) -> None:
    """Record the plant's truth and the actuals it integrates with under ``/plant/``."""
    o, u = plant.model.outputs, plant.inputs()
    d = plant.model.params.driveline
    for name in ("omega_e", "omega_c", "omega_w", "T_fc", "theta_cm", "theta_b", "theta_fs", "P_sl", "T_w", "v_kmh"):
        rec.scalar(f"/plant/{name}", o.t, getattr(o, name))
    rec.scalar("/plant/T_e", o.t, u.T_e)
    rec.scalar("/plant/T_m", o.t, u.T_m)
    rec.scalar("/plant/T_m_engine_shaft", o.t, u.T_m * d.r_2 / d.r_1)  # [P19] Figs. 5, 8
    rec.scalar("/plant/x_to_mm", o.t, u.x_to_mm)
    rec.scalar("/plant/locked", o.t, float(o.locked))
