"""Safe values (issue 12, item 4): a NaN, infinite or out-of-range command goes on the bus as its
DBC ``SafeValue``, never as the low end of its range; a status without one is rejected, not faked."""
from __future__ import annotations

import math

import pytest

from dbc import DBC_PATH
from dbc.codec import SAFE_VALUE, Codec, DbcError, Receiver, Transmitter, load_database
from tcu.bus_io import TX_MESSAGES, TcuNode
from tcu.control import TcuController
from tcu.interface import LaunchPhase, TcuCommand
from tcu.params import load_tcu_params

CODEC = Codec()
#: DESIGN.md section 3: 0 mm = rest = clutch fully engaged, 9.5 mm = fully released
CLUTCH_RELEASED_MM = 9.5
#: what each TCU command must fall back to, by the reasoning of the SafeState design (DESIGN.md and
#: tcu/control/controller.py): engine to idle, clutch released, EM off, the phase SafeState
EXPECTED_SAFE = {
    ("TCU_EngineRequest", "AccelPedalRequest"): 0.0,
    ("TCU_EngineRequest", "EngineTorqueRef"): 0.0,
    ("TCU_EngineRequest", "LaunchPhase"): 3.0,
    ("TCU_ClutchRequest", "ThrowoutPosRequest"): CLUTCH_RELEASED_MM,
    ("TCU_ClutchRequest", "ClutchTorqueRef"): 0.0,
    ("TCU_MotorRequest", "MotorTorqueRequest"): 0.0,
    ("TCU_MotorRequest", "MotorEnable"): 0.0,
}
TCU_SIGNALS = [(m, s) for m in TX_MESSAGES for s in CODEC.by_name[m].payload]


def _decode(fid: int, data: bytes) -> dict:
    pdu = CODEC.by_id[fid].message  # the authentic PDU: the whole frame without SecOC, its first bytes with
    return pdu.decode(bytes(data)[:pdu.length], decode_choices=False)


def _sent(name: str, values: dict) -> dict:
    tx = Transmitter(CODEC, [name])
    fid, data = tx.encode(name, values)
    return _decode(fid, data)


def _nominal(name: str) -> dict:
    spec = CODEC.by_name[name]
    return {s: spec.limits[s][0] for s in spec.payload}


def test_every_signal_the_tcu_sends_has_a_safe_value_inside_its_range():
    for msg, sig in TCU_SIGNALS:
        spec = CODEC.by_name[msg]
        assert sig in spec.safe, f"{msg}.{sig} has no {SAFE_VALUE}"
        lo, hi = spec.limits[sig]
        assert lo <= spec.safe[sig] <= hi


def test_the_commands_safe_values_are_the_safe_state_outputs():
    for (msg, sig), v in EXPECTED_SAFE.items():
        assert CODEC.by_name[msg].safe[sig] == v, (msg, sig)
    assert CODEC.by_name["TCU_EngineRequest"].safe["LaunchPhase"] == int(LaunchPhase.SafeState)


@pytest.mark.parametrize("msg,sig", TCU_SIGNALS)
@pytest.mark.parametrize("kind", ["nan", "+inf", "-inf", "below", "above"])
def test_a_command_it_cannot_send_goes_out_as_its_safe_value(msg, sig, kind):
    spec = CODEC.by_name[msg]
    lo, hi = spec.limits[sig]
    step = spec.resolution[sig]
    bad = {"nan": math.nan, "+inf": math.inf, "-inf": -math.inf, "below": lo - 2 * step - 1.0,
           "above": hi + 2 * step + 1.0}[kind]
    values = {**_nominal(msg), sig: bad}
    got = _sent(msg, values)
    assert got[sig] == pytest.approx(spec.safe[sig], abs=step / 2)
    # the other signals of the frame are sent as they were
    for other in spec.payload:
        if other != sig:
            assert got[other] == pytest.approx(values[other], abs=step)


def test_a_nan_clutch_request_releases_the_clutch_not_engages_it():
    got = _sent("TCU_ClutchRequest", {"ThrowoutPosRequest": math.nan, "ClutchTorqueRef": 50.0})
    assert got["ThrowoutPosRequest"] == CLUTCH_RELEASED_MM


@pytest.mark.parametrize("msg,sig", TCU_SIGNALS)
def test_rounding_at_the_ends_is_not_a_fault(msg, sig):
    spec = CODEC.by_name[msg]
    lo, hi = spec.limits[sig]
    eps = 0.4 * spec.resolution[sig]
    assert _sent(msg, {**_nominal(msg), sig: hi + eps})[sig] == pytest.approx(hi)
    assert _sent(msg, {**_nominal(msg), sig: lo - eps})[sig] == pytest.approx(lo)


def test_a_nan_status_without_a_safe_value_is_rejected_by_its_receivers_and_clipped_when_finite():
    rx = Receiver(CODEC, ["ECM_Status"])
    fid, data = Transmitter(CODEC, ["ECM_Status"]).encode(
        "ECM_Status", {"EngineSpeed": math.nan, "EngineTorqueActual": 20.0, "AccelPedalActual": 0.0})
    assert rx.check(fid, data) is None and rx.counts.range == 1  # not a made-up 0 rad/s
    fid, data = Transmitter(CODEC, ["ECM_Status"]).encode(
        "ECM_Status", {"EngineSpeed": 600.0, "EngineTorqueActual": 20.0, "AccelPedalActual": 0.0})
    name, values = Receiver(CODEC, ["ECM_Status"]).check(fid, data)
    assert values["EngineSpeed"] == pytest.approx(CODEC.by_name["ECM_Status"].limits["EngineSpeed"][1])


def test_fault_flags_of_the_actuators_are_safe_as_a_fault():
    assert CODEC.by_name["CLU_Status"].safe["ActuatorFault"] == 1.0
    assert CODEC.by_name["INV_Status"].safe["InverterFault"] == 1.0
    assert _sent("INV_Status", {"MotorTorqueActual": 0.0, "MotorSpeed": 0.0, "InverterFault": math.nan,
                                "DcCurrent": 0.0})[
        "InverterFault"] == 1.0


def test_the_tcu_node_puts_safe_values_on_the_bus_for_a_nan_command(open_virtual):
    listener = open_virtual()
    node = TcuNode(open_virtual(), CODEC, TcuController(load_tcu_params(), "hev", 40.0))
    nan = math.nan
    node.send_command(TcuCommand(phase=LaunchPhase.Slipping, accel_pedal_pct=nan, T_e_ref=nan, x_to_ref_mm=nan,
                                 T_fc_ref=nan, T_m_ref=nan, motor_enable=True, theta_cm_hat=nan,
                                 mpc_solve_time_us=nan), 0.0)
    got = {}
    while (msg := listener.recv(0)) is not None:
        got[CODEC.by_id[msg.arbitration_id].name] = _decode(msg.arbitration_id, msg.data)
    assert got["TCU_ClutchRequest"]["ThrowoutPosRequest"] == CLUTCH_RELEASED_MM
    assert got["TCU_EngineRequest"]["AccelPedalRequest"] == 0.0
    assert got["TCU_MotorRequest"]["MotorTorqueRequest"] == 0.0
    assert got["TCU_MotorRequest"]["MotorEnable"] == 1  # a finite flag is sent as it is


def test_a_safe_value_outside_its_range_is_a_dbc_error(tmp_path):
    bad = tmp_path / "bad.dbc"
    bad.write_text(DBC_PATH.read_text().replace('BA_ "SafeValue" SG_ 257 ThrowoutPosRequest 9.5;',
                                                'BA_ "SafeValue" SG_ 257 ThrowoutPosRequest 12;'))
    with pytest.raises(DbcError, match=r"bad\.dbc: TCU_ClutchRequest\.ThrowoutPosRequest: SafeValue 12"):
        Codec(str(bad))


@pytest.mark.parametrize("content,match", [
    (None, "DBC file not found"),
    ("BO_ 256 TCU_EngineRequest: 8 TCU\n SG_ CRC : 0|8@1+ (1,0) [0|255] \"\" ECM\n garbage {{{", "not a valid DBC"),
    ("\x00\xff\xfe binary", "not a valid DBC"),
])
def test_a_missing_or_corrupt_dbc_is_a_config_error_naming_the_file(tmp_path, content, match):
    path = tmp_path / "launch.dbc"
    if content is not None:
        path.write_bytes(content.encode("latin-1"))
    with pytest.raises(DbcError, match=match) as exc:
        load_database(str(path))
    assert str(path) in str(exc.value)


def test_a_signal_without_a_range_is_a_dbc_error_naming_it(tmp_path):
    bad = tmp_path / "bad.dbc"
    line = ' SG_ ThrowoutPosRequest : 16|16@1+ (0.001,0) [0|9.5] "mm" CLUTCH_ACT'
    text = DBC_PATH.read_text()
    assert line in text
    bad.write_text(text.replace(line, line.replace("[0|9.5]", "[0|0]")))  # cantools: no minimum, no maximum
    with pytest.raises(DbcError, match=r"bad\.dbc: TCU_ClutchRequest\.ThrowoutPosRequest: expected a range"):
        Codec(str(bad))


def test_a_timeout_attribute_without_a_default_means_three_cycles(tmp_path):
    text = DBC_PATH.read_text()
    default = 'BA_DEF_DEF_ "RxTimeoutCycles" 3;\n'
    assert default in text
    path = tmp_path / "nodefault.dbc"
    path.write_text(text.replace(default, ""))
    assert {n: s.timeout_s for n, s in Codec(str(path)).by_name.items()} == {
        n: s.timeout_s for n, s in Codec().by_name.items()}
