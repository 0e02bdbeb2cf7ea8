"""E2E profile 2 on a receiving node: bad frames are rejected, counted, and never reach the model."""
from __future__ import annotations

import math

import can
import pytest
from cantools.autosar.end_to_end import compute_profile2_crc
from hypothesis import given, settings
from hypothesis import strategies as st

from dbc.codec import Codec, Receiver, Transmitter, profile2_crc
from ecu_emulators.clutch_actuator.adapter import ClutchActuatorNode
from ecu_emulators.clutch_actuator.model import ClutchActuator
from ecu_emulators.params import load_vehicle


@pytest.fixture
def rig(open_virtual):
    codec = Codec()
    node = ClutchActuatorNode(open_virtual(), codec, ClutchActuator(load_vehicle().clutch_actuator))
    tester = open_virtual()
    return codec, node, tester


def frame(codec, x_mm, counter):
    return codec.encode("TCU_ClutchRequest", {"ThrowoutPosRequest": x_mm, "ClutchTorqueRef": 0.0}, counter)


def send(tester, data, fid=0x101):
    tester.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))


def sync(codec, tester, tick):
    send(tester, codec.encode("HIL_Sync", {"SimTick": tick}), 0x010)


def corrupt_crc(data):
    return bytes([data[0] ^ 0x5A]) + data[1:]


@pytest.mark.parametrize("kind, bad", [
    ("crc", lambda codec: corrupt_crc(frame(codec, 1.0, 1))),
    ("counter", lambda codec: frame(codec, 1.0, 0)),                 # repeated counter
    ("counter", lambda codec: frame(codec, 1.0, 5)),                 # jump of 5 > max delta 3
    ("dlc", lambda codec: frame(codec, 1.0, 1)[:6]),
])
def test_bad_frame_rejected_counted_and_kept_from_the_model(rig, kind, bad):
    codec, node, tester = rig
    send(tester, frame(codec, 6.0, 0))          # valid: request 6 mm
    send(tester, bad(codec))                    # invalid: request 1 mm
    sync(codec, tester, 1)
    node.poll()
    assert getattr(node.rx.counts, kind) == 1
    assert node.rx.counts.ok == 2               # the first request and HIL_Sync
    assert node.latest["TCU_ClutchRequest"]["ThrowoutPosRequest"] == pytest.approx(6.0)
    # the actuator moved from 9.5 mm toward 6 mm, not toward 1 mm
    assert 6.0 < node.model.x_to_mm < 9.5
    x_expected = 9.5 + (6.0 - 9.5) * (1 - math.exp(-0.01 / 0.1))
    assert node.model.x_to_mm == pytest.approx(x_expected, abs=1e-9)


def test_counter_jump_within_delta_is_accepted_and_counted_lost(rig):
    codec, node, tester = rig
    send(tester, frame(codec, 6.0, 0))
    send(tester, frame(codec, 4.0, 3))          # counters 1 and 2 were lost on the way
    node.poll()
    assert node.rx.counts.ok == 2 and node.rx.counts.lost == 2 and node.rx.counts.invalid == 0
    assert node.latest["TCU_ClutchRequest"]["ThrowoutPosRequest"] == pytest.approx(4.0)


def test_counter_wraps_at_16(rig):
    codec, node, tester = rig
    for i in range(40):
        send(tester, frame(codec, 5.0, i % 16))
    node.poll()
    assert node.rx.counts.ok == 40 and node.rx.counts.invalid == 0


def test_out_of_range_value_with_valid_crc_is_rejected(rig):
    codec, node, tester = rig
    send(tester, frame(codec, 6.0, 0))
    raw = bytearray(codec.by_name["TCU_ClutchRequest"].message.encode(
        {"CRC": 0, "AliveCounter": 1, "ThrowoutPosRequest": 30.0, "ClutchTorqueRef": 0.0}, strict=False))
    raw[0] = compute_profile2_crc(bytes(raw), codec.by_name["TCU_ClutchRequest"].data_id)
    send(tester, bytes(raw))
    node.poll()
    assert node.rx.counts.range == 1
    assert node.latest["TCU_ClutchRequest"]["ThrowoutPosRequest"] == pytest.approx(6.0)


def test_unknown_id_counted_and_foreign_matrix_frames_ignored(rig):
    codec, node, tester = rig
    send(tester, bytes(8), 0x7FF)
    send(tester, codec.encode("VEH_RoadLoad", {"RoadLoadTorque": 900.0, "RoadSlope": 10.0}), 0x301)
    node.poll()
    assert node.rx.counts.unknown_id == 1 and node.rx.counts.invalid == 1
    assert node.ignored == 1


def test_e2e_crc_matches_cantools_profile2_with_the_dbc_data_id():
    codec = Codec()
    for spec in codec.by_name.values():
        if spec.data_id is None:
            continue
        values = {s: spec.limits[s][0] for s in spec.payload}
        data = codec.encode(spec.name, values, counter=9)
        assert data[1] & 0x0F == 9
        assert data[0] == compute_profile2_crc(data, spec.data_id)


@settings(max_examples=500, deadline=None)
@given(payload=st.binary(min_size=2, max_size=8), data_id=st.integers(0, 255))
def test_table_crc_equals_cantools_profile2_crc(payload, data_id):
    # the codec's table CRC must be cantools' profile 2 CRC for any frame and data id
    assert profile2_crc(payload, data_id) == compute_profile2_crc(payload, data_id)


def test_receivers_sharing_a_codec_get_the_same_signals_and_each_their_own_dict():
    codec = Codec()
    spec = codec.by_name["VEH_Speeds"]
    a, b = Receiver(codec, ["VEH_Speeds"]), Receiver(codec, ["VEH_Speeds"])
    tx = Transmitter(codec, ["VEH_Speeds"])
    for wheel in (10.0, 10.0, 55.5):  # the same payload twice but a new counter, then a new value
        fid, data = tx.encode("VEH_Speeds", {"ClutchSpeed": 30.0, "WheelSpeed": wheel, "VehicleSpeed": 5.0})
        name_a, va = a.check(fid, data)
        name_b, vb = b.check(fid, data)
        assert name_a == name_b == "VEH_Speeds" and va == vb and va is not vb
        assert va == pytest.approx(spec.message.decode(data, decode_choices=False))
        assert va["WheelSpeed"] == pytest.approx(wheel, abs=0.01)
        va["WheelSpeed"] = -1.0  # one node's dict is its own
    # out of range: both reject it (the second from the first one's decoding), and it never reaches a node
    raw = bytearray(codec.encode("VEH_Speeds", {"ClutchSpeed": 30.0, "WheelSpeed": 0.0, "VehicleSpeed": 5.0},
                                 counter=(data[1] + 1) & 0xF))
    sig = spec.message.get_signal_by_name("WheelSpeed")
    assert sig.start == 32 and sig.length == 16 and sig.byte_order == "little_endian" and sig.is_signed
    raw[4:6] = (0x7FFF).to_bytes(2, "little")  # 163.835 rad/s, past the DBC maximum of 160
    raw[0] = profile2_crc(raw, spec.data_id)
    assert a.check(fid, bytes(raw)) is None and b.check(fid, bytes(raw)) is None
    assert a.counts.range == b.counts.range == 1


def test_the_dbc_says_its_e2e_convention_in_attributes_a_tool_can_read():
    """E2EProfile names the profile; E2EDataIDList gives profile 2's DataIDList in full (for this
    matrix E2EDataID for every counter value): an outside checker needs nothing but the DBC."""
    codec = Codec()
    protected = [s for s in codec.by_name.values() if s.data_id is not None]
    assert protected
    for spec in protected:
        attrs = spec.message.dbc.attributes
        assert attrs["E2EProfile"].value == "AUTOSAR_P02"
        listed = [int(x) for x in attrs["E2EDataIDList"].value.split(",")]
        assert listed == [attrs["E2EDataID"].value] * 16 == list(spec.data_ids)


def _matrix_with(tmp_path, message_id: int, id_list: str):
    from dbc import DBC_PATH
    text = DBC_PATH.read_text()
    old = next(line for line in text.splitlines() if line.startswith(f'BA_ "E2EDataIDList" BO_ {message_id} '))
    f = tmp_path / "m.dbc"
    f.write_text(text.replace(old, f'BA_ "E2EDataIDList" BO_ {message_id} "{id_list}";'))
    return f


def test_a_real_per_counter_data_id_list_is_what_the_crc_covers(tmp_path):
    ids = [0x40 + 3 * k for k in range(16)]
    codec = Codec(str(_matrix_with(tmp_path, 0x101, ",".join(map(str, ids)))))
    spec = codec.by_name["TCU_ClutchRequest"]
    rx = Receiver(codec, ["TCU_ClutchRequest"])
    for counter in range(16):
        data = codec.encode("TCU_ClutchRequest", {"ThrowoutPosRequest": 3.0, "ClutchTorqueRef": 0.0}, counter)
        pdu = data[:8]
        assert pdu[0] == compute_profile2_crc(pdu, ids[counter])  # cantools, with this counter's data id
        assert pdu[0] != compute_profile2_crc(pdu, spec.data_id) or ids[counter] == spec.data_id
        assert rx.check(spec.frame_id, data) is not None


@pytest.mark.parametrize("bad", ["1,2,3", "300," * 15 + "300", "a," * 15 + "a"])
def test_a_data_id_list_that_is_not_16_bytes_is_refused_naming_the_message(tmp_path, bad):
    from dbc.codec import DbcError
    with pytest.raises(DbcError, match=r"TCU_ClutchRequest: E2EDataIDList .* expected 16 data ids 0\.\.255"):
        Codec(str(_matrix_with(tmp_path, 0x101, bad)))
