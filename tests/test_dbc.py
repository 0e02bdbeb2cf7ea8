"""The communication matrix: parses strictly in two independent parsers, round-trips, fits the bus."""
from __future__ import annotations

import math

import cantools
import canmatrix.formats
import pytest

from dbc import DBC_PATH
from dbc.codec import Codec, load_database

# DESIGN.md section 3: the contract outside tools rely on
MATRIX = {
    0x100: ("TCU_EngineRequest", "TCU", {"AccelPedalRequest", "EngineTorqueRef", "LaunchPhase"}),
    0x101: ("TCU_ClutchRequest", "TCU", {"ThrowoutPosRequest", "ClutchTorqueRef"}),
    0x102: ("TCU_MotorRequest", "TCU", {"MotorTorqueRequest", "MotorEnable"}),
    0x103: ("TCU_Status", "TCU", {"ClutchTempEstimate", "EmAssistActive", "MpcSolveTime", "MpcStatus"}),
    0x200: ("ECM_Status", "ECM", {"EngineSpeed", "EngineTorqueActual", "AccelPedalActual"}),
    0x201: ("CLU_Status", "CLUTCH_ACT", {"ThrowoutPosActual", "ActuatorFault"}),
    0x202: ("INV_Status", "EM_INV", {"MotorTorqueActual", "MotorSpeed", "InverterFault"}),
    0x300: ("VEH_Speeds", "PLANT", {"ClutchSpeed", "WheelSpeed", "VehicleSpeed"}),
    0x301: ("VEH_RoadLoad", "PLANT", {"RoadLoadTorque", "RoadSlope"}),
    0x302: ("DRV_Request", "PLANT", {"LaunchRequest", "DriverPedal", "BrakePedal"}),
    0x400: ("HIL_EngineShaft", "PLANT", {"CrankSpeed"}),
    0x401: ("HIL_ClutchThermal", "PLANT", {"ClutchMaterialTemp", "ClutchBodyTemp", "CushionSpringTemp"}),
    0x402: ("HIL_ClutchTorque", "PLANT", {"ClutchTorqueTrue", "SlipSpeed", "SlipPower"}),
    0x010: ("HIL_Sync", "PLANT", {"SimTick"}),
}


def test_matrix_is_design_section_3():
    db = load_database()
    assert {m.frame_id for m in db.messages} == set(MATRIX)
    data_ids = []
    for m in db.messages:
        name, sender, payload = MATRIX[m.frame_id]
        assert (m.name, m.senders, m.length, m.cycle_time) == (name, [sender], 8, 10)
        names = {s.name for s in m.signals}
        if name == "HIL_Sync":
            assert names == payload and "E2EDataID" not in m.dbc.attributes
            continue
        assert names == payload | {"CRC", "AliveCounter"}
        crc, ctr = m.get_signal_by_name("CRC"), m.get_signal_by_name("AliveCounter")
        assert (crc.start, crc.length, ctr.start, ctr.length) == (0, 8, 8, 4)
        assert all(s.start >= 16 for s in m.signals if s.name in payload)
        assert all(s.byte_order == "little_endian" for s in m.signals)
        data_ids.append(m.dbc.attributes["E2EDataID"].value)
    assert len(data_ids) == len(set(data_ids)) == 13
    phase = db.get_message_by_name("TCU_EngineRequest").get_signal_by_name("LaunchPhase")
    assert {int(k): str(v) for k, v in phase.choices.items()} == {0: "Standby", 1: "Slipping", 2: "Locked", 3: "SafeState"}


def test_hil_frames_never_addressed_to_the_tcu():
    codec = Codec()
    tcu_rx = {s.name for s in codec.received_by("TCU")}
    assert tcu_rx == {"ECM_Status", "CLU_Status", "INV_Status", "VEH_Speeds", "VEH_RoadLoad", "DRV_Request"}


def test_canmatrix_reads_the_same_matrix():
    db = load_database()
    cm = canmatrix.formats.loadp_flat(str(DBC_PATH))
    assert {f.arbitration_id.id: f.name for f in cm.frames} == {m.frame_id: m.name for m in db.messages}
    for f in cm.frames:
        m = db.get_message_by_frame_id(f.arbitration_id.id)
        assert f.size == m.length
        assert {s.name for s in f.signals} == {s.name for s in m.signals}
        for s in f.signals:
            c = m.get_signal_by_name(s.name)
            assert (s.start_bit, s.size, s.is_signed) == (c.start, c.length, c.is_signed)
            assert math.isclose(float(s.factor), c.scale) and math.isclose(float(s.offset), c.offset)
            assert math.isclose(float(s.min), c.minimum) and math.isclose(float(s.max), c.maximum)
            assert s.unit == (c.unit or "")


@pytest.mark.parametrize("name", [m[0] for m in MATRIX.values()])
def test_every_message_round_trips_within_one_step(name):
    codec = Codec()
    spec = codec.by_name[name]
    for frac in (0.0, 0.137, 0.5, 0.861, 1.0):
        values = {}
        for sig in spec.payload:
            lo, hi = spec.limits[sig]
            v = lo + frac * (hi - lo)
            values[sig] = round(v) if spec.resolution[sig] == 1 else v
        data = codec.encode(name, values, counter=7)
        back = codec.db.decode_message(spec.frame_id, decode_choices=False, data=data)
        for sig, v in values.items():
            assert abs(back[sig] - v) <= spec.resolution[sig] + 1e-9, (name, sig, v, back[sig])


def test_out_of_range_value_refused_at_encode_time():
    codec = Codec()
    with pytest.raises(cantools.database.EncodeError):
        codec.encode("TCU_MotorRequest", {"MotorTorqueRequest": 141.0, "MotorEnable": 1})
    with pytest.raises(cantools.database.EncodeError):
        codec.encode("TCU_EngineRequest", {"AccelPedalRequest": 10.0, "EngineTorqueRef": -90.0, "LaunchPhase": 1})


def worst_case_bits(dlc: int, extended: bool = False) -> int:
    """Bits of a classic CAN frame with worst-case stuffing (Davis et al. 2007)."""
    g, stuffable = (67, 54) if extended else (47, 34)
    return g + 8 * dlc + (stuffable + 8 * dlc - 1) // 4


def test_bus_load_under_40_percent_at_500_kbit():
    db = load_database()
    bits_per_s = sum(worst_case_bits(m.length, m.is_extended_frame) * 1000.0 / m.cycle_time for m in db.messages)
    load = bits_per_s / 500_000
    assert worst_case_bits(8) == 135
    assert load < 0.40, f"bus load {load:.1%}"
