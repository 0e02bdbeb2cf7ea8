"""The TCU's nominal model of the torque the engine can deliver: full-load curve and turbo torque
build-up (parameters.md §1.6; [P19]: "the delay introduced by the so-called engine torque build-up
is modelled in all the performed simulations").

The engine delivers ``T_e = min(T_cmd, T_NA,eff + z (T_fl(ω) − T_NA,eff))``, ``T_NA,eff = min(T_NA, T_fl(ω))``:
torque up to the naturally aspirated level at once, the boost part with the boost state z ∈ [0, 1],
which lags its demand ``z_dem = clip((T_cmd − T_NA,eff)/(T_fl(ω) − T_NA,eff), 0, 1)`` with τ_tb::

    z_{k+1} = z_k + (1 − e^(−T_s/τ_tb)) (z_dem,k − z_k)

The TCU keeps its own z. Each step (:meth:`EngineTorqueModel.observe`) it advances z with the
request it sent last and, when the ECM reports less torque than that request (the engine is
boost-limited), reads z off the reported ``EngineTorqueActual``, so a mismatch of τ_tb or T_NA does
not accumulate. :meth:`~EngineTorqueModel.available` is then the most the engine delivers over the
sample the next request acts on: the MPC's upper bound on T_e (docs/tcu.md, "Engine torque").
"""
from __future__ import annotations

import math

from tcu.control.inversions import EngineMapInverse
from tcu.params import EngineMapParams

__all__ = ["EngineTorqueModel"]


class EngineTorqueModel:
    """What the engine can deliver, from the nominal map and turbo build-up of ``[engine_map]``.

    :param prm: the nominal engine map with ``T_NA``, ``tau_tb`` and ``T_limit_tol``.
    :param Ts: control period, s.
    """

    def __init__(self, prm: EngineMapParams, Ts: float):
        self._map = EngineMapInverse(prm)
        self._T_NA, self._tol = prm.T_NA, prm.T_limit_tol
        self._a = 1.0 - math.exp(-Ts / prm.tau_tb)
        self.reset()

    def reset(self) -> None:
        """A launch starts from an idling engine: no boost, no request sent yet."""
        #: boost state over the present sample, 0..1
        self.z = 0.0
        self._T_req: float | None = None

    def _span(self, omega_e: float) -> tuple[float, float]:
        """``(T_NA,eff, T_fl − T_NA,eff)`` at ``omega_e``, N·m."""
        t_fl = self._map.full_load(omega_e)
        t_na = min(self._T_NA, t_fl)
        return t_na, t_fl - t_na

    def _z_dem(self, T_request: float, omega_e: float) -> float:
        t_na, span = self._span(omega_e)
        return min(1.0, max(0.0, (T_request - t_na) / span)) if span > 1e-9 else 0.0

    def observe(self, T_e_actual: float, omega_e: float) -> None:
        """Advance the boost state with the last request and correct it from the torque the ECM reports
        now (``EngineTorqueActual``, N·m) at the measured ``omega_e`` (rad/s). A non-finite report
        leaves the model's own prediction."""
        if self._T_req is None:
            return
        self.z += self._a * (self._z_dem(self._T_req, omega_e) - self.z)
        if not math.isfinite(T_e_actual):
            return
        t_na, span = self._span(omega_e)
        if span <= 1e-9:
            return
        z_seen = min(1.0, max(0.0, (T_e_actual - t_na) / span))
        # boost-limited (less than asked): the report tells the boost; else it only bounds it from below
        self.z = z_seen if T_e_actual < self._T_req - self._tol else max(self.z, z_seen)

    def available(self, T_request: float, omega_e: float) -> float:
        """The most the engine delivers over the sample a request of ``T_request`` N·m acts on, at
        ``omega_e`` rad/s: ``T_NA,eff + z_{k+1} (T_fl − T_NA,eff)``, z advanced towards that request's
        demand. Pure: the state moves on only in :meth:`commit`."""
        t_na, span = self._span(omega_e)
        z_next = self.z + self._a * (self._z_dem(T_request, omega_e) - self.z)
        return t_na + z_next * span

    def commit(self, T_request: float) -> None:
        """The request sent this step (N·m): the next :meth:`observe` advances the boost with it."""
        self._T_req = float(T_request) if math.isfinite(T_request) else self._T_req
