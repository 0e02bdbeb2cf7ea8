"""The PI law's no-kill floor against a clutch stronger or weaker than the TCU's model (tcu/control/laws.py
PiLaw): the clutch torque the engine feels, eq. (1) inverted, over the torque commanded."""
from __future__ import annotations

import math

import pytest

from tcu.control.laws import PiLaw
from tcu.interface import TcuMeasurement
from tcu.params import load_tcu_params

PRM = load_tcu_params()
TS = PRM.mpc.Ts


def _drive(gain: float, T_e: float = 130.0, t_end: float = 2.0):
    """The PI law on an engine shaft (eq. (1), the TCU's own J_ef and b_e) whose clutch transmits ``gain`` times
    the commanded torque through the actuator's lag τ_c, slipping against a clutch speed that climbs at
    40 rad/s²; the engine delivers ``T_e`` N·m whatever is asked (at full load). Returns (ρ̂, ω_e) per step."""
    mdl = PRM.model
    law = PiLaw(PRM, "ice")
    we, T_fc_lag, u = 120.0, 0.0, (T_e, 0.0, 0.0)
    a = 1.0 - math.exp(-TS / mdl.tau_c)
    out = []
    for k in range(round(t_end / TS)):
        wc = 40.0 * k * TS
        meas = TcuMeasurement(k * TS, we, wc, wc / (mdl.r_1 * mdl.r_d), 300.0, T_e_actual=T_e, x_to_actual_mm=3.0)
        if k == 0:
            law.start(meas)
        o = law.step(meas, 0.5 + k * TS, 100.0, u)
        u = (o.T_e, o.T_fc, o.T_m)
        T_fc_lag += a * (o.T_fc - T_fc_lag)
        we += TS * (T_e - mdl.b_e * we - gain * T_fc_lag) / mdl.J_ef
        out.append((law.rho, we))
        if we - wc < 1.0:
            break
    return out


@pytest.mark.parametrize("gain", [0.85, 1.0, 1.25])
def test_the_pi_law_feels_the_clutch_it_drives(gain):
    rho = [r for r, _ in _drive(gain)]
    late = rho[len(rho) // 2:]
    assert all(abs(r / gain - 1.0) < 0.05 for r in late)


def test_a_stronger_clutch_drags_the_engine_no_faster_than_the_floor_allows():
    # the floor: dω_e/dt ≥ −K_floor (ω_e − ω_e,min − omega_floor), so ω_e stays above ω_e,min + omega_floor; with
    # a clutch 25 % stronger than commanded and the floor set with the commanded torque alone, the engine is
    # dragged past it
    g, lim = PRM.pi, PRM.limits
    floor = lim.omega_e_min + g.omega_floor
    for gain in (1.0, 1.25):
        omega_e = [w for _, w in _drive(gain, T_e=100.0)]
        assert min(omega_e) > floor - 1.0, gain
