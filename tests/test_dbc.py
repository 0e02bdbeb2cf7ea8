"""The communication matrix: parses strictly in two independent parsers, round-trips, fits the bus."""
from __future__ import annotations

import math

import cantools
import canmatrix.formats
import pytest

from dbc import DBC_PATH
from dbc.busload import bitrates, bus_load, frame_bits
from dbc.codec import Codec, load_database
from ecu_emulators.lockstep import stepping_nodes

# DESIGN.md section 3: the contract outside tools rely on
MATRIX = {
    0x100: ("TCU_EngineRequest", "TCU", {"AccelPedalRequest", "EngineTorqueRef", "LaunchPhase", "SafeStateCause",
                                         "FadeWarning", "LaunchInhibited"}),
    0x101: ("TCU_ClutchRequest", "TCU", {"ThrowoutPosRequest", "ClutchTorqueRef"}),
    0x102: ("TCU_MotorRequest", "TCU", {"MotorTorqueRequest", "MotorEnable"}),
    0x103: ("TCU_Status", "TCU", {"ClutchTempEstimate", "EmAssistActive", "EmAssistLimited", "MpcSolveTime", "MpcStatus",
                                  "SecEventKind", "SecEventCount"}),
    0x200: ("ECM_Status", "ECM", {"EngineSpeed", "EngineTorqueActual", "AccelPedalActual"}),
    0x201: ("CLU_Status", "CLUTCH_ACT", {"ThrowoutPosActual", "ActuatorFault"}),
    0x202: ("INV_Status", "EM_INV", {"MotorTorqueActual", "MotorSpeed", "InverterFault", "DcCurrent"}),
    0x203: ("INV_Thermal", "EM_INV", {"MotorTorqueAvailable", "WindingTemp", "HousingTemp"}),
    0x210: ("BMS_Status", "BMS", {"StateOfCharge", "PackVoltage", "PackCurrent", "PackTemp", "DischargeCurrentLimit",
                                  "ChargeCurrentLimit", "BmsFault"}),
    0x300: ("VEH_Speeds", "PLANT", {"ClutchSpeed", "WheelSpeed", "VehicleSpeed"}),
    0x301: ("VEH_RoadLoad", "PLANT", {"RoadLoadTorque", "RoadSlope"}),
    0x302: ("DRV_Request", "PLANT", {"LaunchRequest", "DriverPedal", "BrakePedal"}),
    0x400: ("HIL_EngineShaft", "PLANT", {"CrankSpeed", "ClutchShaftSpeed"}),
    0x401: ("HIL_ClutchThermal", "PLANT", {"ClutchMaterialTemp", "ClutchBodyTemp", "CushionSpringTemp"}),
    0x402: ("HIL_ClutchTorque", "PLANT", {"ClutchTorqueTrue", "SlipSpeed", "SlipPower"}),
    0x010: ("HIL_Sync", "PLANT", {"SimTick"}),
}


#: the messages secured with SecOC: they move an actuator or decide the TCU's state (issue 11), and the lockstep tick
SECURED = {"TCU_EngineRequest", "TCU_ClutchRequest", "TCU_MotorRequest", "ECM_Status", "CLU_Status", "INV_Status",
           "VEH_Speeds", "VEH_RoadLoad", "DRV_Request", "HIL_Sync", "INV_Thermal", "BMS_Status"}
#: cycle times other than the tick's 10 ms (issue 21: a bus with more than one rate)
CYCLE_MS = {"INV_Thermal": 100, "BMS_Status": 100}
#: SecOC's own messages: the freshness challenge (any node) and each sender's freshness sync
MANAGEMENT = {0x6F0: ("SEC_FvChallenge", "Challenge"), 0x6F1: ("TCU_FvSync", "FvSync"), 0x6F2: ("ECM_FvSync", "FvSync"),
              0x6F3: ("CLU_FvSync", "FvSync"), 0x6F4: ("INV_FvSync", "FvSync"), 0x6F5: ("VEH_FvSync", "FvSync"),
              0x6F6: ("BMS_FvSync", "FvSync")}

#: UDS on ISO-TP (issue 25): OBD's functional id and the transmission's physical pair, classic 8-byte frames; the
#: emulated ECUs' pairs beside it (OBD's engine pair 0x7E0/0x7E8 for the ECM), each response its request + 8
DIAG = {0x7DF: ("DIAG_Functional", "Functional"), 0x7E1: ("TCU_DiagRequest", "Request"),
        0x7E9: ("TCU_DiagResponse", "Response"), 0x7E0: ("ECM_DiagRequest", "Request"),
        0x7E8: ("ECM_DiagResponse", "Response"), 0x7E2: ("INV_DiagRequest", "Request"),
        0x7EA: ("INV_DiagResponse", "Response"), 0x7E3: ("BMS_DiagRequest", "Request"),
        0x7EB: ("BMS_DiagResponse", "Response"), 0x7E4: ("CLU_DiagRequest", "Request"),
        0x7EC: ("CLU_DiagResponse", "Response")}
#: the node each diagnostic pair belongs to
DIAG_NODES = {"TCU": "TCU", "ECM": "ECM", "INV": "EM_INV", "BMS": "BMS", "CLU": "CLUTCH_ACT"}


def test_matrix_is_design_section_4():
    db = load_database()
    codec = Codec()
    assert {m.frame_id for m in db.messages} == set(MATRIX) | set(MANAGEMENT) | set(DIAG)
    data_ids, secoc_ids = [], []
    for m in db.messages:
        if m.frame_id in MANAGEMENT:
            assert (m.name, codec.by_name[m.name].management) == MANAGEMENT[m.frame_id] and not m.cycle_time
            continue
        if m.frame_id in DIAG:  # no cycle time, no E2E, no SecOC: ISO-TP frames of a tester and the TCU
            spec = codec.by_name[m.name]
            assert (m.name, spec.diag) == DIAG[m.frame_id]
            assert (m.length, m.is_fd, m.cycle_time, spec.data_id, spec.secoc) == (8, False, None, None, None)
            assert [(s.name, s.start, s.length) for s in m.signals] == [(f"DiagByte{i}", 8 * i, 8) for i in range(8)]
            continue
        name, sender, payload = MATRIX[m.frame_id]
        secured = name in SECURED
        assert (m.name, m.senders, m.length, m.is_fd, m.cycle_time) == (name, [sender], 12 if secured else 8, secured,
                                                                          CYCLE_MS.get(name, 10))
        names = {s.name for s in m.signals}
        assert names == payload | {"CRC", "AliveCounter"} | ({"FreshnessValue", "Authenticator"} if secured else set())
        crc, ctr = m.get_signal_by_name("CRC"), m.get_signal_by_name("AliveCounter")
        assert (crc.start, crc.length, ctr.start, ctr.length) == (0, 8, 8, 4)
        assert all(16 <= s.start and s.start + s.length <= 64 for s in m.signals if s.name in payload)
        assert all(s.byte_order == "little_endian" for s in m.signals)
        data_ids.append(m.dbc.attributes["E2EDataID"].value)
        sec = codec.by_name[name].secoc
        assert (sec is not None) == secured
        if secured:  # profile 1: 8-bit truncated freshness at byte 8, then the 24-bit truncated CMAC
            fv, mac = m.get_signal_by_name("FreshnessValue"), m.get_signal_by_name("Authenticator")
            assert (fv.start, fv.length, mac.start, mac.length) == (64, 8, 72, 24)
            assert (sec.payload_length, sec.fv_bits, sec.fv_tx_bits, sec.auth_tx_bits) == (8, 64, 8, 24)
            assert sec.key_id == sender
            secoc_ids.append(sec.data_id)
    assert len(data_ids) == len(set(data_ids)) == len(MATRIX)
    assert len(secoc_ids) == len(set(secoc_ids)) == len(SECURED)
    phase = db.get_message_by_name("TCU_EngineRequest").get_signal_by_name("LaunchPhase")
    assert {int(k): str(v) for k, v in phase.choices.items()} == {0: "Standby", 1: "Slipping", 2: "Locked", 3: "SafeState"}


def test_hil_frames_never_addressed_to_the_tcu():
    """The bench's truth frames never reach the TCU; of the lockstep tick it takes the frame (to know a master
    waits for it), never the tick number the emulators step on."""
    codec = Codec()
    tcu_rx = {s.name for s in codec.received_by("TCU")}
    assert tcu_rx == {"ECM_Status", "CLU_Status", "INV_Status", "INV_Thermal", "BMS_Status", "VEH_Speeds", "VEH_RoadLoad",
                      "DRV_Request", "HIL_Sync"}
    sync = codec.db.get_message_by_name("HIL_Sync")
    assert "TCU" not in sync.get_signal_by_name("SimTick").receivers
    assert "TCU" not in stepping_nodes(codec) and stepping_nodes(codec) < codec.by_name["HIL_Sync"].receivers
    # its diagnostics apart from the application's messages; each ECU its own pair and the functional id, the
    # plant (no ECU of the car) none
    for prefix, node in DIAG_NODES.items():
        assert {r: s.name for r, s in codec.diagnostics(node).items()} == {
            r: n for n, r in DIAG.values() if n.startswith(prefix + "_") or r == "Functional"}
        roles = codec.diagnostics(node)
        assert roles["Response"].frame_id == roles["Request"].frame_id + 8 and roles["Response"].sender == node
    assert codec.diagnostics("PLANT") == {}


def test_canmatrix_reads_the_same_matrix():
    db = load_database()
    cm = canmatrix.formats.loadp_flat(str(DBC_PATH))
    assert {f.arbitration_id.id: f.name for f in cm.frames} == {m.frame_id: m.name for m in db.messages}
    for f in cm.frames:
        m = db.get_message_by_frame_id(f.arbitration_id.id)
        assert (f.size, f.is_fd) == (m.length, m.is_fd)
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
        back = spec.message.decode(data, decode_choices=False)  # the authentic PDU (SecOC's trailer is not the codec's)
        for sig, v in values.items():
            assert abs(back[sig] - v) <= spec.resolution[sig] + 1e-9, (name, sig, v, back[sig])


def test_out_of_range_value_refused_at_encode_time():
    codec = Codec()
    with pytest.raises(cantools.database.EncodeError):
        codec.encode("TCU_MotorRequest", {"MotorTorqueRequest": 141.0, "MotorEnable": 1})
    with pytest.raises(cantools.database.EncodeError):
        codec.encode("TCU_EngineRequest", {"AccelPedalRequest": 10.0, "EngineTorqueRef": -90.0, "LaunchPhase": 1})


def test_bus_load_under_40_percent_at_500_kbit():
    """The whole matrix, HIL_Sync included, worst-case stuffing: with SecOC its secured frames are CAN FD
    with a 2 Mbit/s data phase; without, the classic matrix as it was."""
    codec = Codec()
    assert frame_bits(8, fd=False) == (135, 0)  # Davis et al. 2007: 8n + 47 + floor((34 + 8n - 1) / 4)
    assert frame_bits(8, fd=False, worst=False) == (111, 0)
    # CAN FD, 12 bytes: 30 arbitration-rate bits, ESI+DLC 5, 96 data, stuff count 4, CRC-17, 6 fixed stuff bits
    assert frame_bits(12, fd=True, worst=False) == (30, 5 + 96 + 4 + 17 + 6)
    assert bitrates(codec) == (500_000.0, 2_000_000.0)
    on, off = bus_load(codec, secoc=True), bus_load(codec, secoc=False)
    assert on < 0.40 and off < 0.40, (on, off)
    # by hand: 10 secured FD frames of 34 + 153 bits (the data phase at 4x the rate) and 4 classic of 135 at 100 Hz,
    # two secured FD frames at 10 Hz (INV_Thermal and BMS_Status, 100 ms)
    assert on == pytest.approx(100 * (10 * (34 / 500e3 + 153 / 2e6) + 4 * 135 / 500e3) + 20 * (34 / 500e3 + 153 / 2e6))
    # the FD data phase at the arbitration rate would not fit: the bit-rate switch is what makes room for SecOC
    assert bus_load(codec, secoc=True, data_bps=500_000) > 0.40
    # a tester's ISO-TP frames are classic 8-byte frames, with SecOC too: 30 a second of 135 bits
    assert bus_load(codec, secoc=True, diag_frames_per_s=30.0) - on == pytest.approx(30 * 135 / 500e3)


def test_busload_counts_a_tester_polling_every_ecu_that_answers(capsys):
    """``python -m dbc.busload``: the tester's rows, for the TCU alone and for each ECU the DBC gives a diagnostic
    response (the TCU and the four emulated ECUs), 30 classic frames a second each."""
    from dbc.busload import TESTER_FRAMES_PER_S, main

    codec = Codec()
    assert main([]) == 0
    out = capsys.readouterr().out
    ecus = sorted(s.sender for s in codec.by_name.values() if s.diag == "Response")
    assert ecus == ["BMS", "CLUTCH_ACT", "ECM", "EM_INV", "TCU"]
    n, d = bitrates(codec)
    for label, k in (("a tester polling at 10 Hz", 1), (f"polling each of the {len(ecus)} ECUs that answer", len(ecus))):
        worst = bus_load(codec, True, False, True, n, d, diag_frames_per_s=TESTER_FRAMES_PER_S * k)
        (line,) = [ln for ln in out.splitlines() if label in ln]
        assert f"{100 * worst:5.1f} %" in line
