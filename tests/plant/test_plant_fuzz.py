"""Random actuator sequences: the plant stays physical (no roll-back, no reverse engine, finite, E_sl grows)."""
import math

from hypothesis import given, settings
from hypothesis import strategies as st

from ecu_emulators.plant import PlantInputs, VehiclePlant, load_plant_params
from ecu_emulators.scenario import get_scenario

P = load_plant_params()
SCENARIOS = {name: get_scenario(name) for name in ("paper-1", "paper-2", "flat")}

inputs = st.builds(
    PlantInputs,
    T_e=st.floats(-82.0, 334.0),
    x_to_mm=st.one_of(st.floats(0.0, 9.5), st.sampled_from([0.0, 4.9, 5.0, 5.1, 9.5])),
    T_m=st.floats(0.0, 140.0),
)


@settings(max_examples=60, deadline=None)
@given(name=st.sampled_from(sorted(SCENARIOS)), seq=st.lists(st.tuples(inputs, st.integers(1, 40)), min_size=1, max_size=12))
def test_plant_stays_physical(name, seq):
    plant = VehiclePlant(P, SCENARIOS[name])
    E = 0.0
    for u, n in seq:
        for _ in range(n):
            o = plant.step(0.01, u)
            assert o.omega_w >= 0.0 and o.omega_e >= 0.0
            assert all(math.isfinite(x) for x in (o.omega_e, o.omega_w, o.T_fc, o.theta_cm, o.theta_b, o.theta_fs, o.T_w))
            assert o.E_sl >= E - 1e-6
            E = o.E_sl
            if o.locked:
                assert o.omega_sl == 0.0 and o.P_sl == 0.0
            else:
                assert abs(o.T_fc) == o.T_fc_capacity
            assert 0.0 <= o.T_fc_capacity <= 450.0
