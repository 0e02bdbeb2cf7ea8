"""What the emulators record of themselves: the plant's truth and the actuals it integrates with."""
from __future__ import annotations

from dbc.recording import ColumnRecorder

from .plant.adapter import PlantNode

__all__ = ["record_plant"]


_OUTPUTS = ("omega_e", "omega_c", "omega_w", "T_fc", "theta_cm", "theta_b", "theta_fs", "P_sl", "T_w", "v_kmh")
#: the paths of one sample, in the order :func:`record_plant` gives their values
_PATHS = (*(f"/plant/{name}" for name in _OUTPUTS), "/plant/T_e", "/plant/T_m", "/plant/T_m_engine_shaft",
          "/plant/x_to_mm", "/plant/locked")


def record_plant(rec: ColumnRecorder, plant: PlantNode) -> None:
    """Record the plant's truth and the actuals it integrates with under ``/plant/``."""
    o, u = plant.model.outputs, plant.inputs()
    d = plant.model.params.driveline
    rec.row(o.t, _PATHS, (*(getattr(o, name) for name in _OUTPUTS), u.T_e, u.T_m,
                          u.T_m * d.r_2 / d.r_1,  # [P19] Figs. 5, 8
                          u.x_to_mm, float(o.locked)))
