"""What the TCU learns of the car it drives, as production TCUs do (``docs/envelope.md``, "Adaptation").

The TCU's models are nominal (``tcu/data/tcu.toml``); the car is anywhere in the declared envelope
(``[envelope]``). Three things are learnt from what the bus shows, each bounded by the envelope:

* **The engine map's offset** (:class:`EngineMapOffset`, every step): the torque the ECM reports beyond
  what the TCU's nominal map gives for the pedal it sent (another engine of the class, its full-load
  curve ±10 %, the ECM's estimate's bias). The pedal of the next request is inverted for the
  reference minus that offset, so the engine delivers what the MPC planned. Without it, an engine
  that gives 10 N·m more than asked at the end of the slip holds the slip open: the final approach's
  engine move is eaten by the mismatch each step (measured: a steady 2.2 rad/s, no lock-up).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from tcu.control.inversions import ClutchModelInverse, EngineMapInverse
from tcu.interface import TcuMeasurement
from tcu.params import EngineMapParams, EnvelopeParams, TcuParams

__all__ = ["EngineMapOffset", "Learnt", "ClutchCharacteristic", "BuildUpFit", "clutch_scale_range", "shift_range"]


class EngineMapOffset:
    """The engine's torque beyond the TCU's nominal map for the pedal it was sent, N·m.

    Each step with the engine above the idle governor's reach (there the ECM may add torque of its
    own): the error e = T_e,actual − (T_map(pedal sent, ω_e) + ΔT) moves ΔT by ``gain`` · e. An engine
    that gives more than the map and the offset say is learnt at once. One that gives less may be
    boost-limited (the turbo build-up, parameters.md §1.6), which the map cannot tell from a weaker
    engine, except below the envelope's lowest torque without boost, ``T_NA_min``: no engine of the
    envelope is boost-limited there, so a shortfall there is learnt too, above it ΔT only falls back
    towards 0 (the engine cap and the MPC handle a turbo that lags). Both matter at the end of the slip:
    the final approach moves the engine onto the clutch's speed, and a mismatch eats that move each
    step (measured before: an engine 10 N·m above its map held a steady 2.2 rad/s of slip; one 6 N·m
    below it, on a flat road with the EM pulling, a steady −0.5 rad/s; neither locked up). ΔT is bounded
    by the envelope: ± the full-load curve's ``T_fl_rel`` at ω_e plus ``offset_T_e``.

    :param engine: the TCU's nominal engine map.
    :param env: the envelope (the bound, ``T_NA_min``).
    :param omega_min: ω_e below which nothing is learnt (the idle governor's reach), rad/s.
    :param gain: the fraction of the error learnt per step.
    """

    def __init__(self, engine: EngineMapInverse, env: EnvelopeParams, omega_min: float, gain: float = 0.3):
        self._map, self._env, self._omega_min, self._gain = engine, env, omega_min, gain
        self.dT = 0.0

    def reset(self) -> None:
        """A new launch: no offset yet (the offset of one operating point is not the next launch's)."""
        self.dT = 0.0

    def observe(self, T_e_actual: float, omega_e: float, pedal_sent_pct: float | None) -> None:
        """Learn from ``EngineTorqueActual`` (N·m) at ``omega_e`` (rad/s), the answer to ``pedal_sent_pct``."""
        if pedal_sent_pct is None or not (math.isfinite(T_e_actual) and math.isfinite(omega_e)) \
                or omega_e < self._omega_min:
            return
        T_map = self._map.torque(pedal_sent_pct, omega_e)
        e = T_e_actual - (T_map + self.dT)
        dT = self.dT + self._gain * e
        if e < 0.0 and T_map + self.dT > self._env.T_NA_min:  # may be the turbo: fall back to 0 at most
            dT = max(dT, min(self.dT, 0.0))
        bound = self._env.T_fl_rel * self._map.full_load(omega_e) + self._env.offset_T_e
        self.dT = min(max(dT, -bound), bound)

    def pedal(self, T_e_ref: float, omega_e: float) -> float:
        """The pedal (%) that gives ``T_e_ref`` (N·m) at ``omega_e`` (rad/s) from this engine."""
        return self._map.pedal(T_e_ref - self.dT, omega_e)


@dataclass(frozen=True)
class Learnt:
    """What the TCU has learnt of the car and carries from launch to launch (``tcu --state``), each value
    inside the envelope.

    Attributes:
        T_NA: the engine's torque without boost, N·m (the nominal ``[engine_map].T_NA`` until learnt).
        tau_tb: its turbo build-up time constant, s.
        clutch_scale: the clutch's torque against the nominal model's at the same (shifted) position.
        kiss_shift_mm: its kiss point against the nominal model's, mm of bearing travel (positive: it
            touches at a larger travel, earlier).
        launches: the launches learnt from.
    """

    T_NA: float
    tau_tb: float
    clutch_scale: float = 1.0
    kiss_shift_mm: float = 0.0
    launches: int = 0

    @classmethod
    def nominal(cls, params: TcuParams) -> "Learnt":
        """Nothing learnt yet: the TCU's nominal models."""
        return cls(params.engine_map.T_NA, params.engine_map.tau_tb)

    def bounded(self, params: TcuParams) -> "Learnt":
        """The same, each value clipped into the envelope (a state file of another car or TCU build)."""
        env = params.envelope
        clip = lambda x, lo, hi: min(max(float(x), lo), hi)  # noqa: E731
        return Learnt(clip(self.T_NA, env.T_NA_min, env.T_NA_max), clip(self.tau_tb, env.tau_tb_min, env.tau_tb_max),
                      clip(self.clutch_scale, *clutch_scale_range(params)), clip(self.kiss_shift_mm, *shift_range(env)),
                      max(0, int(self.launches)))

    def engine_map(self, prm: EngineMapParams) -> EngineMapParams:
        """The engine map with the learnt torque build-up."""
        return dataclasses.replace(prm, T_NA=self.T_NA, tau_tb=self.tau_tb)


def clutch_scale_range(params: TcuParams) -> tuple[float, float]:
    """The clutch's torque against the nominal model's over the envelope, (lowest, highest): its friction
    and clamp load, the fade's lowest factor included."""
    env, mu = params.envelope, params.clutch_model.mu_nom
    return env.mu_min * env.clamp_lo * env.fade[-1] / mu, env.mu_max * env.clamp_hi / mu


def shift_range(env: EnvelopeParams) -> tuple[float, float]:
    """The kiss point's shift over the envelope, mm: −``kiss_mm`` .. ``kiss_mm`` + ``kiss_hot_mm``."""
    return -env.kiss_mm, env.kiss_mm + env.kiss_hot_mm


class ClutchCharacteristic:
    """The car's clutch torque characteristic, learnt while it slips from eq. (1) of [P19] inverted:

        T_fc = T_e − b_e ω_e − J_ef dω_e/dt

    with the engine torque the ECM reports and the measured engine speed, one 10 ms step at a time (the
    step's actuals explain the speed change over it, as the plausibility checks take them). The model
    is ``T_fc = scale · T_nom(x − shift)``, the nominal cushion-spring curve moved by ``shift`` (the kiss
    point) and scaled by ``scale`` (the friction level and clamp load); for every shift of a grid over
    the envelope's range the least-squares scale is kept in running sums with a forgetting factor (a
    memory of about a second: the friction moves with the sliding speed and the temperature during a
    launch), and the estimate is the shift with the smallest residual. Steps count only while the clutch
    clearly slips (``slip_min``) inside its engaged stroke; before ``n_min`` of them, the prior holds
    (what was learnt before, or the nominal model).

    :param clutch: the TCU's clutch model (its nominal curve).
    :param params: the TCU's parameters (the model's J_ef, b_e, the envelope's bounds, the period).
    """

    #: grid step of the shift, mm; forgetting factor per step; steps before the estimate holds; slip, rad/s
    STEP_MM, FORGET, N_MIN, SLIP_MIN = 0.025, 0.99, 20, 2.0

    def __init__(self, clutch: ClutchModelInverse, params: TcuParams):
        self._clutch = clutch
        self._J_ef, self._b_e, self._Ts = params.model.J_ef, params.model.b_e, params.mpc.Ts
        lo, hi = shift_range(params.envelope)
        self.shifts = np.arange(lo, hi + 1e-9, self.STEP_MM)
        self._scale_range = clutch_scale_range(params)
        self._x_lo = clutch.x_full_clamp_mm + lo  # past it the cushion spring is solid: no information
        self.reset(1.0, 0.0)

    def reset(self, scale: float, shift_mm: float) -> None:
        """A new launch from the prior (``scale``, ``shift_mm``)."""
        self.prior = (scale, shift_mm)
        n = len(self.shifts)
        self._sxy, self._sxx = np.zeros(n), np.zeros(n)
        self._syy = self._n = 0.0
        self.samples = 0  #: steps learnt from in this launch
        self._last: tuple[int, tuple[float, float]] = (-1, self.prior)  # (samples, estimate) of the last fit

    def observe(self, prev: TcuMeasurement, meas: TcuMeasurement) -> None:
        """One step: ``prev``'s actuals over the step to ``meas`` (both valid, nothing suspect)."""
        x = prev.x_to_actual_mm
        if not (prev.omega_e - prev.omega_c > self.SLIP_MIN and x > self._x_lo and math.isfinite(x)):
            return
        T = prev.T_e_actual - self._b_e * prev.omega_e - self._J_ef * (meas.omega_e - prev.omega_e) / self._Ts
        if not math.isfinite(T):
            return
        t_nom = self._clutch.torque_nominal_array(x - self.shifts)
        f = self.FORGET
        self._sxy = f * self._sxy + t_nom * T
        self._sxx = f * self._sxx + t_nom * t_nom
        self._syy = f * self._syy + T * T
        self._n = f * self._n + 1.0
        self.samples += 1

    def estimate(self) -> tuple[float, float]:
        """``(scale, shift_mm)``: the prior until ``N_MIN`` steps were learnt, then the best fit, bounded."""
        if self.samples < self.N_MIN:
            return self.prior
        if self._last[0] == self.samples:
            return self._last[1]  # nothing learnt since the last fit
        sxy, sxx = self._sxy, self._sxx
        ok = sxx > 1e-9
        if not ok.any():
            return self.prior
        # the least-squares scale of each shift, bounded (where sxx is 0 the shift explains nothing: its
        # residual is infinite, whatever its scale); numpy's methods and operators, not its functions
        # (np.clip and np.argmin cost their Python wrappers: this runs every step of a launch)
        lo, hi = self._scale_range
        scale = np.minimum(np.maximum(sxy / np.maximum(sxx, 1e-9), lo), hi)
        resid = np.where(ok, self._syy - 2.0 * scale * sxy + scale * scale * sxx, np.inf)
        i = int(resid.argmin())
        self._last = (self.samples, (float(scale[i]), float(self.shifts[i])))
        return self._last[1]


class BuildUpFit:
    """The engine's torque build-up (parameters.md §1.6: the torque without boost T_NA at once, the rest
    through the turbo lag τ_tb), fitted to one launch: the torque the TCU asked for each step (its
    ``EngineTorqueRef``, which the pedal delivers once :class:`EngineMapOffset` has learnt the map) against
    the ``EngineTorqueActual`` the ECM answered with, the boost state of every candidate simulated over the
    launch as the TCU's own model does it (:class:`tcu.control.engine_torque.EngineTorqueModel`), on a grid
    of T_NA and τ_tb over the envelope; the candidate with the smallest squared error wins. A launch in
    which the engine never delivered less than asked (``MIN_LIMITED`` steps) says nothing of its build-up:
    the fit keeps what it had.

    :param engine: the TCU's nominal engine map (its full-load curve).
    :param env: the envelope (the grid's ranges).
    :param Ts: control period, s.
    :param tol: the engine counts as boost-limited when it gives this much less than asked, N·m.
    """

    MIN_LIMITED = 5
    N_T_NA, N_TAU = 51, 40

    def __init__(self, engine: EngineMapInverse, env: EnvelopeParams, Ts: float, tol: float):
        self._map, self._Ts, self._tol = engine, Ts, tol
        self.T_NA = np.linspace(env.T_NA_min, env.T_NA_max, self.N_T_NA)[:, None]
        self.tau = np.geomspace(env.tau_tb_min, env.tau_tb_max, self.N_TAU)[None, :]
        self.reset()

    def reset(self) -> None:
        """A new launch: no samples."""
        self._rows: list[tuple[float, float, float]] = []  # (asked, answered, full load at ω_e), N·m

    def observe(self, T_asked: float, T_e_actual: float, omega_e: float) -> None:
        """One step: the ECM's answer ``T_e_actual`` to the torque asked last step, at ``omega_e``."""
        if all(map(math.isfinite, (T_asked, T_e_actual, omega_e))):
            self._rows.append((T_asked, T_e_actual, self._map.full_load(omega_e)))

    def fit(self) -> tuple[float, float] | None:
        """``(T_NA, tau_tb)`` of the launch, or None when it says nothing of the build-up."""
        if sum(1 for a, y, _ in self._rows if y < a - self._tol) < self.MIN_LIMITED:
            return None
        a = 1.0 - np.exp(-self._Ts / self.tau)
        z = np.zeros((self.N_T_NA, self.N_TAU))
        err = np.zeros_like(z)
        for asked, answered, t_fl in self._rows:
            t_na = np.minimum(self.T_NA, t_fl)
            span = np.maximum(t_fl - t_na, 1e-9)
            z = z + a * (np.clip((asked - t_na) / span, 0.0, 1.0) - z)
            err += (np.minimum(asked, t_na + z * span) - answered) ** 2
        i, j = np.unravel_index(int(np.argmin(err)), err.shape)
        return float(self.T_NA[i, 0]), float(self.tau[0, j])
