"""The adaptation's estimators on their own (tcu/control/adaptation.py): the clutch characteristic where
the shift is not observable, and the engine map's offset behind a turbo that has long built up."""
from __future__ import annotations

import math

import pytest

from tcu.control.adaptation import ClutchCharacteristic, EngineMapOffset, shift_range
from tcu.control.inversions import ClutchModelInverse, EngineMapInverse
from tcu.interface import TcuMeasurement
from tcu.params import load_tcu_params

PRM = load_tcu_params()
TS = PRM.mpc.Ts


def _feed(fit: ClutchCharacteristic, truth: ClutchModelInverse, positions) -> None:
    """Steps of a slipping clutch at ``positions`` (mm) with a steady engine: eq. (1) gives the clutch's
    torque back exactly (dω_e = 0, so T_fc = T_e − b_e ω_e)."""
    w_e, w_c = 150.0, 50.0
    for x in positions:
        T_e = truth.torque(x) + PRM.model.b_e * w_e
        m = TcuMeasurement(0.0, w_e, w_c, 0.0, 0.0, T_e_actual=T_e, x_to_actual_mm=x)
        fit.observe(m, m)


def _truth(scale: float, shift: float) -> ClutchModelInverse:
    c = ClutchModelInverse(PRM.clutch_model)
    c.adapt(scale, shift)
    return c


def test_a_clutch_slipping_far_from_its_kiss_point_keeps_the_prior_shift_and_learns_its_scale():
    """At 2.6-2.7 mm the cushion spring's exponential makes every shift fit with its own scale: the fit
    keeps the prior's shift (within a grid step or two) instead of wandering to the envelope's bounds,
    and its torque there is the truth's."""
    truth = _truth(1.08, 0.0)
    fit = ClutchCharacteristic(ClutchModelInverse(PRM.clutch_model), PRM)
    _feed(fit, truth, [2.6 + 0.1 * math.sin(k / 7.0) for k in range(300)])
    scale, shift = fit.estimate()
    lo, hi = shift_range(PRM.envelope)
    assert abs(shift) <= 0.05 and lo < shift < hi
    model = _truth(scale, shift)
    assert model.torque(2.65) == pytest.approx(truth.torque(2.65), rel=0.01)
    assert scale == pytest.approx(1.08, abs=0.03)


@pytest.mark.parametrize("scale, shift", [(0.9, 0.3), (1.0, -0.3), (1.1, 0.5)])
def test_a_clutch_seen_from_its_kiss_point_on_is_learnt_where_it_was_seen(scale, shift):
    """Over 3-4.5 mm (its engagement, 110-20 N·m) the learnt model gives the truth's torque within 2.5 N·m
    or 2 % (2.2 N·m at most measured),
    and its kiss
    point moves from the prior's towards the truth's, no further: the prior holds back a shift the data
    barely tell from a scale (a third to two thirds of the way here, with exact data)."""
    truth = _truth(scale, shift)
    fit = ClutchCharacteristic(ClutchModelInverse(PRM.clutch_model), PRM)
    xs = [3.0 + 1.5 * (k % 60) / 60.0 for k in range(300)]
    _feed(fit, truth, xs)
    model = _truth(*fit.estimate())
    for x in (3.0, 3.5, 4.0, 4.4):
        assert model.torque(x) == pytest.approx(truth.torque(x), abs=max(2.5, 0.02 * truth.torque(x))), x
    learnt = fit.estimate()[1]
    assert 0.25 * abs(shift) <= abs(learnt) <= abs(shift) + 1e-9 and learnt * shift > 0.0


def test_a_shift_that_saw_no_torque_is_never_the_estimate():
    """The fit's rule for a shift at which no seen position is inside the cushion spring (Σ t_nom² = 0): it
    explains nothing, its residual is infinite whatever its scale, so it is never the estimate, not even
    the prior's own shift. A clutch that touches 0.3 mm later than the nominal one, as learnt before, seen
    only where it carries nothing: the estimate moves to a shift at which some seen position carries torque."""
    truth = _truth(1.0, -0.3)
    nominal = ClutchModelInverse(PRM.clutch_model)
    fit = ClutchCharacteristic(nominal, PRM)
    fit.reset(1.0, -0.3)
    xs = [nominal.x_kiss_mm - 0.05 - 0.2 * (k % 10) / 10.0 for k in range(100)]
    assert all(truth.torque(x) == 0.0 for x in xs)
    _feed(fit, truth, xs)
    shift = fit.estimate()[1]
    assert max(nominal.torque_nominal(x - shift) for x in xs) > 0.0


def _engine(dT_true: float, boost):
    """An engine that gives the nominal map + ``dT_true``, limited by ``boost(k)`` N·m at step k."""
    m = EngineMapInverse(PRM.engine_map)
    return m, lambda pedal, w, k: min(m.torque(pedal, w) + dT_true, boost(k))


def test_an_engine_short_of_its_map_behind_a_built_up_turbo_has_the_shortfall_learnt():
    """The envelope's slowest turbo has long built up what is asked: a steady shortfall is the map's
    (a full-load curve 5 % low), learnt, not taken for the turbo."""
    m, engine = _engine(-10.0, lambda k: 1e9)
    off = EngineMapOffset(m, PRM.envelope, 100.0, TS)
    w = 170.0
    for k in range(600):  # 6 s, four slowest lags
        pedal = off.pedal(150.0, w)
        off.observe(engine(pedal, w, k), w, pedal)
    assert off.dT == pytest.approx(-10.0, abs=0.5)


def test_an_engine_behind_its_turbo_at_the_launch_start_keeps_no_negative_offset():
    """Early in a launch the slowest turbo cannot have built its boost: a shortfall there may be the
    turbo's, and the offset does not follow it down."""
    m, engine = _engine(0.0, lambda k: 90.0 + 0.5 * k)  # a turbo building up 50 N·m/s from 90 N·m
    off = EngineMapOffset(m, PRM.envelope, 100.0, TS)
    w = 170.0
    for k in range(60):  # 0.6 s: far less than the slowest lag
        pedal = off.pedal(200.0, w)
        off.observe(engine(pedal, w, k), w, pedal)
    assert off.dT >= -0.5


def _buildup_rows(fit, T_NA: float, tau_tb: float, n: int = 250) -> None:
    """A launch's requests and the answers of an engine of this ``T_NA`` and ``tau_tb`` (the TCU's own model
    of the build-up, tcu/control/engine_torque.py, on the nominal full-load curve) at a rising engine speed."""
    import dataclasses

    from tcu.control.engine_torque import EngineTorqueModel

    eng = EngineTorqueModel(dataclasses.replace(PRM.engine_map, T_NA=T_NA, tau_tb=tau_tb), TS)
    eng.reset()
    for k in range(n):
        w = 90.0 + 0.4 * k
        asked = min(60.0 + 2.0 * k, 300.0)
        answered = min(asked, eng.available(asked, w))
        eng.commit(asked)
        eng.observe(answered, w)
        fit.observe(asked, answered, w)


def test_the_build_up_fit_spread_over_steps_gives_the_fit_at_once():
    """The build-up fit (~8 ms at once) is carried on a few rows a step after lock-up: done in chunks it is
    the same fit, bit for bit, and it finds the engine it was fed (T_NA, tau_tb within a grid step)."""
    from tcu.control.adaptation import BuildUpFit

    env = PRM.envelope
    whole = BuildUpFit(EngineMapInverse(PRM.engine_map), env, TS, PRM.engine_map.T_limit_tol)
    chunks = BuildUpFit(EngineMapInverse(PRM.engine_map), env, TS, PRM.engine_map.T_limit_tol)
    for f in (whole, chunks):
        _buildup_rows(f, 120.0, 0.6)
    at_once = whole.fit()
    assert chunks.start() and chunks.pending
    out, steps = None, 0
    while out is None:
        out = chunks.advance(BuildUpFit.ROWS_PER_STEP)
        steps += 1
    assert out == at_once and not chunks.pending
    assert steps == -(-250 // BuildUpFit.ROWS_PER_STEP)
    T_NA, tau = at_once
    assert abs(T_NA - 120.0) <= (env.T_NA_max - env.T_NA_min) / (BuildUpFit.N_T_NA - 1)
    assert abs(math.log(tau / 0.6)) <= math.log(env.tau_tb_max / env.tau_tb_min) / (BuildUpFit.N_TAU - 1)


def test_the_controller_fits_the_build_up_after_its_lock_up_step_not_in_it():
    """The lock-up step keeps the clutch's lesson at once and begins the build-up fit; the steps after carry
    it on, and the learnt T_NA and tau_tb are then the fit of the launch's rows."""
    from tcu_simple_plant import run_launch

    from tcu.control import TcuController
    from tcu.control.adaptation import BuildUpFit
    from tcu.interface import LaunchPhase

    ctl = TcuController(PRM, "ice", 150.0)
    seen = []

    class Watch:
        def step(self, meas):
            cmd = ctl.step(meas)
            seen.append((cmd.phase, ctl.buildup_fit.pending, ctl.learnt))
            return cmd

    run_launch(Watch(), 0)
    k_lock = next(k for k, (ph, *_) in enumerate(seen) if ph is LaunchPhase.Locked)
    assert seen[k_lock][1], "the fit should be begun, not done, in the lock-up step"
    assert seen[k_lock][2].launches == 1 and seen[k_lock][2].T_NA == PRM.engine_map.T_NA
    k_done = next(k for k in range(k_lock, len(seen)) if not seen[k][1])
    rows = len(ctl.buildup_fit._rows)
    assert k_done - k_lock == -(-rows // BuildUpFit.ROWS_PER_STEP)
    T_NA, tau = ctl.buildup_fit.fit()
    learnt = seen[k_done][2]
    assert (learnt.T_NA, learnt.tau_tb) == (T_NA, tau) and learnt.launches == 1
