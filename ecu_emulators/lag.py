"""The unit-gain first-order lag of the clutch actuator and the EM ([P19] sections
"Dry clutch model" and "Electric motor model"), discretised exactly for a held input."""
from __future__ import annotations

import math


def first_order_lag(y: float, u: float, dt: float, tau: float) -> float:
    """Advance ``tau·dy/dt = u − y`` by ``dt`` with ``u`` held (exact ZOH step)."""
    return y + (1.0 - math.exp(-dt / tau)) * (u - y)
