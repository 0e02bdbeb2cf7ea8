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
    engine, except where even the envelope's weakest and slowest engine would have delivered what was
    asked by now: its torque without boost ``T_NA_min`` plus the boost its slowest lag ``tau_tb_max``
    has built up since the launch began towards what was asked (simulated here as the plausibility's low
    engine band does it). A shortfall there is the map's (a full-load curve lower than the nominal one
    included) and is learnt too; elsewhere ΔT only
    falls back towards 0 (the engine cap and the MPC handle a turbo that lags). Both matter at the end
    of the slip: the final approach moves the engine onto the clutch's speed, and a mismatch eats that
    move each step (measured before: an engine 10 N·m above its map held a steady 2.2 rad/s of slip; one
    6 N·m below it, on a flat road with the EM pulling, a steady −0.5 rad/s; neither locked up). And
    while it slips long: an engine with a full-load curve 5 % low gave 11 N·m less than asked for 3 s
    of a heavy car's launch up a 13.6° slope with its turbo long built up, which the PI law took for a
    lagging turbo and never asked more of (no lock-up in 6 s). ΔT is bounded by the envelope: ± the
    full-load curve's ``T_fl_rel`` at ω_e plus ``offset_T_e``.

    :param engine: the TCU's nominal engine map.
    :param env: the envelope (the bound, ``T_NA_min``, ``tau_tb_max``, ``T_fl_rel``).
    :param omega_min: ω_e below which nothing is learnt (the idle governor's reach), rad/s.
    :param Ts: the step, s.
    :param gain: the fraction of the error learnt per step.
    :param tol: how far below what the slowest engine gives by now a request must be for its shortfall
        to be learnt, N·m (the boost state converges on the request from below).
    """

    def __init__(self, engine: EngineMapInverse, env: EnvelopeParams, omega_min: float, Ts: float = 0.01,
                 gain: float = 0.3, tol: float = 2.0):
        self._map, self._env, self._omega_min, self._gain, self._tol = engine, env, omega_min, gain, tol
        self._a_slow = 1.0 - math.exp(-Ts / env.tau_tb_max)
        self.reset()

    def reset(self) -> None:
        """A new launch: no offset yet (the offset of one operating point is not the next launch's), the
        slowest engine's boost not built up."""
        self.dT = 0.0
        self.z_slow = 0.0  #: the boost state of the envelope's slowest engine since the launch began, 0..1

    def slowest_torque(self, T_asked: float, omega_e: float) -> float:
        """What the envelope's slowest engine with the least torque without boost gives for ``T_asked`` (N·m)
        at ``omega_e`` (rad/s), its boost built up as far as :attr:`z_slow` says, on the nominal full-load
        curve (one 10 % lower is the map's offset, which this learns, not the turbo's), N·m."""
        return self._slowest(T_asked, self._map.full_load(omega_e))

    def _slowest(self, T_asked: float, fl: float) -> float:
        """:meth:`slowest_torque` on the full-load torque ``fl`` (N·m) at the engine speed."""
        t_na = min(self._env.T_NA_min, fl)
        return min(T_asked, t_na + self.z_slow * max(fl - t_na, 0.0))

    def observe(self, T_e_actual: float, omega_e: float, pedal_sent_pct: float | None) -> None:
        """Learn from ``EngineTorqueActual`` (N·m) at ``omega_e`` (rad/s), the answer to ``pedal_sent_pct``."""
        if pedal_sent_pct is None or not (math.isfinite(T_e_actual) and math.isfinite(omega_e)) \
                or omega_e < self._omega_min:
            return
        T_map = self._map.torque(pedal_sent_pct, omega_e)
        T_asked = T_map + self.dT
        fl = self._map.full_load(omega_e)
        boost_limited = self._slowest(T_asked, fl) < min(T_asked, fl) - self._tol  # may be the turbo's
        t_na = min(self._env.T_NA_min, fl)
        if fl - t_na > 1e-9:  # the slowest engine's boost builds towards what was asked
            self.z_slow += self._a_slow * (min(max((T_asked - t_na) / (fl - t_na), 0.0), 1.0) - self.z_slow)
        e = T_e_actual - T_asked
        dT = self.dT + self._gain * e
        if e < 0.0 and boost_limited:  # may be the turbo: fall back to 0 at most
            dT = max(dT, min(self.dT, 0.0))
        bound = self._env.T_fl_rel * fl + self._env.offset_T_e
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

    Far from the kiss point the cushion spring's exponential curve makes a shift look like a scale
    (T_nom(x − s) ≈ e^(κ s / (i_lev δ_max)) T_nom(x)): there every shift explains the torque with its own
    scale, and a least-squares fit alone wandered along that valley to the envelope's bounds (an envelope
    car slipping 3 s at 2.4-2.7 mm, 13.6°, 1920 kg: learnt 0.54 and +0.75 mm, then no lock-up in its next
    launch). So the shift is chosen by its mean squared residual plus a prior, ``PRIOR_NM``² ((s − s₀) /
    kiss_mm)², s₀ the prior's shift: a shift moves by the envelope's kiss_mm only where that lowers the
    residual by more than ``PRIOR_NM`` RMS, which near the kiss point a wrong shift does by far.

    :param clutch: the TCU's clutch model (its nominal curve).
    :param params: the TCU's parameters (the model's J_ef, b_e, the envelope's bounds, the period).
    """

    #: grid step of the shift, mm; forgetting factor per step; steps before the estimate holds; slip, rad/s
    STEP_MM, FORGET, N_MIN, SLIP_MIN = 0.025, 0.99, 20, 2.0
    #: the prior's weight on the shift: the RMS residual (N·m) worth moving it by the envelope's kiss_mm
    PRIOR_NM = 3.0

    def __init__(self, clutch: ClutchModelInverse, params: TcuParams):
        self._clutch = clutch
        self._J_ef, self._b_e, self._Ts = params.model.J_ef, params.model.b_e, params.mpc.Ts
        lo, hi = shift_range(params.envelope)
        self.shifts = np.arange(lo, hi + 1e-9, self.STEP_MM)
        self._scale_range = clutch_scale_range(params)
        self._kiss_mm = params.envelope.kiss_mm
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
        #: the prior on the shift, N·m² for each shift of the grid (class doc)
        self._prior_cost = self.PRIOR_NM ** 2 * ((self.shifts - shift_mm) / self._kiss_mm) ** 2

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
        if not sxx.max() > 1e-9:
            return self.prior
        # the least-squares scale of each shift, bounded (where sxx is 0 the shift explains nothing: its
        # residual is infinite, whatever its scale); numpy's methods and operators, not its functions
        # (np.clip, np.argmin, np.where and ndarray.any cost their Python wrappers: this runs every step of a
        # launch)
        lo, hi = self._scale_range
        scale = np.minimum(np.maximum(sxy / np.maximum(sxx, 1e-9), lo), hi)
        mse = (self._syy - 2.0 * scale * sxy + scale * scale * sxx) / self._n
        cost = mse + self._prior_cost
        if not sxx.min() > 1e-9:
            cost[~(sxx > 1e-9)] = np.inf
        i = int(cost.argmin())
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
    #: rows of the fit carried on per TCU step after lock-up (:meth:`advance`): ~0.25 ms of a step
    ROWS_PER_STEP = 8
    N_T_NA, N_TAU = 51, 40

    def __init__(self, engine: EngineMapInverse, env: EnvelopeParams, Ts: float, tol: float):
        self._map, self._Ts, self._tol = engine, Ts, tol
        self.T_NA = np.linspace(env.T_NA_min, env.T_NA_max, self.N_T_NA)[:, None]
        self.tau = np.geomspace(env.tau_tb_min, env.tau_tb_max, self.N_TAU)[None, :]
        self.reset()

    def reset(self) -> None:
        """A new launch: no samples, no fit begun."""
        self._rows: list[tuple[float, float, float]] = []  # (asked, answered, full load at ω_e), N·m
        self._job: dict | None = None

    def observe(self, T_asked: float, T_e_actual: float, omega_e: float) -> None:
        """One step: the ECM's answer ``T_e_actual`` to the torque asked last step, at ``omega_e``."""
        if all(map(math.isfinite, (T_asked, T_e_actual, omega_e))):
            self._rows.append((T_asked, T_e_actual, self._map.full_load(omega_e)))

    def fit(self) -> tuple[float, float] | None:
        """``(T_NA, tau_tb)`` of the launch, or None when it says nothing of the build-up: :meth:`start`, then
        :meth:`advance` over every row at once."""
        return self.finish() if self.start() else None

    def start(self) -> bool:
        """Begin the fit of the launch's rows, to be carried on by :meth:`advance` a few rows a step (the whole
        fit takes ~8 ms on this machine's cores: a 10 ms step's budget, so the TCU spreads it over the steps
        after lock-up, where it has nothing else to do). False (nothing begun) when the launch says nothing of
        the build-up."""
        self._job = None
        if sum(1 for a, y, _ in self._rows if y < a - self._tol) < self.MIN_LIMITED:
            return False
        rows = np.asarray(self._rows, dtype=float)
        asked, t_fl = rows[:, 0:1], rows[:, 2:3]
        t_na = np.minimum(self.T_NA[:, 0][None, :], t_fl)  # (rows, N_T_NA): what needs no z
        span = np.maximum(t_fl - t_na, 1e-9)
        z_dem = np.clip((asked - t_na) / span, 0.0, 1.0)
        self._job = {"k": 0, "rows": rows, "t_na": t_na, "span": span, "z_dem": z_dem,
                     "a": 1.0 - np.exp(-self._Ts / self.tau), "z": np.zeros((self.N_T_NA, self.N_TAU)),
                     "err": np.zeros((self.N_T_NA, self.N_TAU))}
        return True

    @property
    def pending(self) -> bool:
        """A fit was begun and is not finished."""
        return self._job is not None

    def finish(self) -> tuple[float, float] | None:
        """The begun fit over every row left at once (a new launch starts before it was over)."""
        return self.advance(len(self._rows))

    def advance(self, n_rows: int) -> tuple[float, float] | None:
        """Carry the begun fit over up to ``n_rows`` more rows: ``(T_NA, tau_tb)`` once every row is in (the
        fit is then over), else None. The boost state of every candidate is simulated as
        :class:`tcu.control.engine_torque.EngineTorqueModel` does it, row after row."""
        job = self._job
        if job is None:
            return None
        k0, rows, z, err, a = job["k"], job["rows"], job["z"], job["err"], job["a"]
        k1 = min(len(rows), k0 + max(1, int(n_rows)))
        t_na, span, z_dem = job["t_na"], job["span"], job["z_dem"]
        for k in range(k0, k1):
            tn, sp = t_na[k][:, None], span[k][:, None]
            z += a * (z_dem[k][:, None] - z)
            err += (np.minimum(rows[k, 0], tn + z * sp) - rows[k, 1]) ** 2
        job["k"] = k1
        if k1 < len(rows):
            return None
        self._job = None
        i, j = np.unravel_index(int(np.argmin(err)), err.shape)
        return float(self.T_NA[i, 0]), float(self.tau[0, j])
