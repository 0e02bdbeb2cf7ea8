"""Every node's receive path under arbitrary frames: no exception, every frame counted, no
invalid frame reaches a model, no NaN or infinity either; with SecOC and without. (The same through
``udp_multicast``'s own ``recv``, raw datagrams too, is in ``tests/test_multiprocess.py``.)"""
from __future__ import annotations

import copy
import math

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dbc.codec import Codec
from ecu_emulators.registry import NODE_NAMES
from dbc.secoc import KeyRing
from ecu_emulators.runner import build_nodes
from ecu_emulators.params import load_vehicle
from ecu_emulators.scenario import get_scenario
from tcu.bus_io import TcuNode
from tcu.control import TcuController
from tcu.params import load_tcu_params

CODEC = Codec()
KEYS = KeyRing.load()
VEHICLE, TCU_PARAMS, SCENARIO = load_vehicle(), load_tcu_params(), get_scenario("paper-2")
MATRIX_IDS = sorted(CODEC.by_id)


def make_node(kind: str, bus: can.BusABC, keys: KeyRing | None = None):
    if kind == "tcu":
        return TcuNode(bus, CODEC, TcuController(TCU_PARAMS, "hev", SCENARIO.theta_0_C), keys=keys)
    return build_nodes([kind], VEHICLE, SCENARIO, lambda _n: bus, CODEC, keys=keys)[kind]


frames = st.lists(st.tuples(
    st.one_of(st.sampled_from(MATRIX_IDS), st.integers(0, 0x7FF), st.integers(0x800, 0x1FFFFFFF)),
    st.binary(min_size=0, max_size=64),
    st.booleans(),  # remote frame
    st.booleans(),  # CAN FD
    st.booleans(),  # bit-rate switch
    st.integers(-1, 2),  # DLC off by
), min_size=1, max_size=120)


def model_state(node):
    model = getattr(node, "model", None) or getattr(node, "controller", None)
    return copy.deepcopy({k: v for k, v in vars(model).items() if isinstance(v, (int, float, bool, str))})


@pytest.mark.parametrize("secoc", [False, True], ids=["e2e", "secoc"])
@pytest.mark.parametrize("kind", [*NODE_NAMES, "tcu"])
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(batch=frames)
def test_arbitrary_frames_never_raise_and_are_all_counted(kind, secoc, batch):
    with can.Bus(interface="virtual", channel=f"fuzz-{kind}", preserve_timestamps=True) as bus, \
            can.Bus(interface="virtual", channel=f"fuzz-{kind}", preserve_timestamps=True) as tester:
        node = make_node(kind, bus, KEYS if secoc else None)
        latest0, state0 = copy.deepcopy(getattr(node, "latest", {})), model_state(node)
        sent = 0
        for fid, data, remote, fd, brs, off in batch:
            extended = fid > 0x7FF
            data = b"" if remote else data
            # python-can's virtual bus delivers what was sent, valid CAN or not (no check)
            tester.send(can.Message(arbitration_id=fid, data=data, dlc=max(0, len(data) + off), is_extended_id=extended,
                                    is_remote_frame=remote, is_fd=fd, bitrate_switch=brs, check=False))
            sent += 1
        node.poll()
        c = node.rx.counts
        # a diagnostic frame (a tester's ISO-TP on the node's request ids) is counted by its diagnostics (TCU, ECUs)
        diag = getattr(getattr(node, "diag", None), "frames_in", 0)
        assert c.ok + c.invalid + c.repeat + c.secoc + node.ignored + diag == sent
        if c.ok == 0:  # nothing valid arrived: nothing may have changed
            assert getattr(node, "latest", {}) == latest0
            assert model_state(node) == state0
        for values in getattr(node, "latest", {}).values():
            assert all(math.isfinite(v) for v in values.values())


@pytest.mark.parametrize("kind", [*NODE_NAMES, "tcu"])
@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_frames_with_a_valid_crc_and_wild_payloads_are_range_checked(kind, data):
    """A sender with a correct E2E layer but garbage values: out-of-range frames are dropped whole."""
    with can.Bus(interface="virtual", channel=f"fuzz2-{kind}", preserve_timestamps=True) as bus, \
            can.Bus(interface="virtual", channel=f"fuzz2-{kind}", preserve_timestamps=True) as tester:
        node = make_node(kind, bus)
        names = sorted(node.rx.specs_by_name)
        from cantools.autosar.end_to_end import compute_profile2_crc
        counters = {}
        for _ in range(data.draw(st.integers(1, 40))):
            spec = CODEC.by_name[data.draw(st.sampled_from(names))]
            if spec.data_id is None:
                continue
            raw = bytearray(data.draw(st.binary(min_size=8, max_size=8)))
            counters[spec.name] = (counters.get(spec.name, -1) + 1) & 0xF
            raw[1] = (raw[1] & 0xF0) | counters[spec.name]
            raw[0] = compute_profile2_crc(bytes(raw), spec.data_id)
            tester.send(can.Message(arbitration_id=spec.frame_id, data=bytes(raw), is_extended_id=False))
            node.poll()
        for name, values in getattr(node, "latest", {}).items():
            spec = CODEC.by_name[name]
            for sig, v in values.items():
                lo, hi = spec.limits[sig]
                assert math.isfinite(v) and lo - spec.resolution[sig] <= v <= hi + spec.resolution[sig]
