"""The TCU's UDS server (issue 25) against udsoncan's client, on the inproc bus: each service's positive and
negative responses, the fault memory as a tester reads it, the frames no other node counts as invalid."""
from __future__ import annotations

import time
import uuid

import can
import pytest
import udsoncan
from udsoncan.exceptions import NegativeResponseException

from dbc.codec import Codec
from diag_harness import Served
from hil_bench.diag import open_tester, read_dtcs
from tcu.bus_io import BENCH_VIN, PART_NUMBER, TcuNode, bus_filter_kwargs
from tcu.control.controller import TcuController
from tcu.diag.dtc import CDTC, PDTC, TF, TFSLC, TFTOC, TNCSLC, TNCTOC, WIR, format_dtc
from tcu.interface import LaunchPhase
from tcu.params import load_tcu_params

CODEC = Codec()
PARAMS = load_tcu_params()
#: steps past the start-up window ([safe_state].t_startup, 1 s): every input still missing, SafeState
STEPS = 110


class Driven(Served):
    """A TCU alone on an inproc bus, its loop (frames, ISO-TP) run by a thread as ``tcu``'s own loop runs it."""

    def __init__(self, steps: int = STEPS, theta: float = 215.0, interface: str = "inproc") -> None:
        self.channel = f"uds-{uuid.uuid4().hex}"
        bus = can.Bus(interface=interface, channel=self.channel, **bus_filter_kwargs(interface, CODEC))
        node = TcuNode(bus, CODEC, TcuController(PARAMS, "hev", theta))
        for _ in range(steps):
            node.control_step()
        super().__init__(bus, node, node.diag)

    def steps(self, n: int) -> None:
        """``n`` control steps, between two frames of the loop (as a trigger frame would run them)."""
        with self.lock:
            for _ in range(n):
                self.node.control_step()


@pytest.fixture
def tcu():
    d = Driven()
    yield d
    d.close()


@pytest.fixture
def client(tcu):
    bus = can.Bus(interface="inproc", channel=tcu.channel)
    try:
        with open_tester(bus, CODEC) as c:
            yield c
    finally:
        bus.shutdown()


def nrc(call, *args) -> int:
    with pytest.raises(NegativeResponseException) as e:
        call(*args)
    return e.value.response.code


def test_session_tester_present_and_dids(client, tcu):
    r = client.change_session(3)
    assert r.positive and r.service_data.p2_server_max == 0.05 and r.service_data.p2_star_server_max == 5.0
    assert client.tester_present().positive
    ident = client.read_data_by_identifier([0xF187, 0xF189, 0xF18C, 0xF190]).service_data.values
    assert ident[0xF187] == PART_NUMBER and ident[0xF190] == BENCH_VIN and ident[0xF189].startswith("mhev-launch-hil")
    bench = client.read_data_by_identifier([0xD101, 0xD102, 0xD103, 0xD104, 0xD112, 0xD113]).service_data.values
    assert bench[0xD101] == pytest.approx(tcu.node.controller.theta_cm_hat, abs=0.01)
    learnt = tcu.node.controller.learnt
    assert bench[0xD102] == pytest.approx((learnt.T_NA, learnt.tau_tb, learnt.clutch_scale, learnt.kiss_shift_mm),
                                          abs=1e-3)
    assert bench[0xD103] == learnt.launches == 0
    assert bench[0xD104] == dict.fromkeys(("Format", "Auth", "Replay", "E2E", "Range", "Masquerade"), 0)
    assert bench[0xD112] == LaunchPhase.SafeState and bench[0xD113] is None  # no BMS heard: not available
    assert client.change_session(1).positive


def test_negative_responses(client, tcu):
    assert nrc(client.change_session, 0x02) == 0x12  # programming session: subFunctionNotSupported
    assert nrc(client.control_dtc_setting, 0x02) == 0x7F  # default session: serviceNotSupportedInActiveSession
    assert nrc(client.get_dtc_snapshot_by_dtc_number, 0x123456, 1) == 0x31  # not a DTC of the table
    assert nrc(client.clear_dtc, 0x123456) == 0x31
    # raw requests: an unknown service, a wrong length, an unknown sub-function
    conn = client.conn
    for req, expected in ((b"\x22\x12\x34", b"\x7f\x22\x31"),  # an unknown DID: requestOutOfRange
                          (b"\x22\x12\x34\xd1\x12", b"\x62\xd1\x12\x03"),  # with a known one: that one
                          (b"\x27\x01", b"\x7f\x27\x11"), (b"\x31\x01\xff\x00", b"\x7f\x31\x11"),
                          (b"\x10\x01\x00", b"\x7f\x10\x13"), (b"\x22\xf1", b"\x7f\x22\x13"),
                          (b"\x3e\x05", b"\x7f\x3e\x12"), (b"\x19\x0a", b"\x7f\x19\x12"), (b"\x19\x02", b"\x7f\x19\x13"),
                          (b"\x14\xff\xff", b"\x7f\x14\x13"), (b"\x11\x04", b"\x7f\x11\x12")):
        conn.empty_rxqueue()
        conn.send(req)
        assert conn.wait_frame(timeout=2) == expected, req
    conn.send(b"\x3e\x80")  # suppressPosRspMsgIndicationBit: no answer
    assert conn.wait_frame(timeout=0.3) is None
    assert tcu.node.uds.nrcs[0x11] == 2


def test_the_fault_memory_as_a_tester_reads_it_and_clears_it(client, tcu):
    """A TCU that never heard its inputs: after the start-up window each required one is missing (SafeState)."""
    missing = {f"0x{tcu.node.dtcs.by_monitor[f'missing:{m}']:06X}" for m in tcu.node.required}
    dtcs = read_dtcs(client, TF | PDTC)
    assert {d["code"] for d in dtcs} == missing
    assert all(d["status"] == TF | TFTOC | PDTC | TFSLC for d in dtcs)  # first cycle: pending, not confirmed
    n = client.get_number_of_dtc_by_status_mask(TF).service_data
    assert n.dtc_count == len(missing) and n.dtc_format == udsoncan.Dtc.Format.ISO14229_1
    code = tcu.node.dtcs.by_monitor["missing:VEH_Speeds"]
    assert format_dtc(code) == "U3003-31"
    snaps = client.get_dtc_snapshot_by_dtc_number(code, 1).service_data.dtcs[0].snapshots
    assert {s.record_number for s in snaps} == {1}
    snap = {s.did: s.data for s in snaps}
    assert list(snap) == [0xD110, 0xD111, 0xD101, 0xD112, 0xD113]
    assert snap[0xD112] == LaunchPhase.Standby  # seen in Standby, before its reaction (SafeState)
    # the estimate when it failed, at the end of the start-up window: cooled from 215 degC, more since
    assert tcu.node.controller.theta_cm_hat < snap[0xD101] < 215.0 and snap[0xD113] is None
    ext = client.get_dtc_extended_data_by_dtc_number(code, 1).service_data.dtcs[0].extended_data[0]
    assert (ext.record_number, bytes(ext.raw_data)) == (1, bytes((1, 0, 1)))  # occurrences, aging, failed cycles
    # ControlDTCSetting off (extended session): a new failure sets nothing; on again, it does
    client.change_session(3)
    assert client.control_dtc_setting(2).positive
    tcu.node.dtcs.clear()
    tcu.steps(5)
    assert read_dtcs(client, TF) == []
    assert client.control_dtc_setting(1).positive
    tcu.steps(1)
    assert {d["code"] for d in read_dtcs(client, TF)} == missing
    assert client.clear_dtc(0xFFFFFF).positive
    assert read_dtcs(client, TF | PDTC | CDTC | TFSLC) == []
    assert {d["status"] for d in read_dtcs(client, 0xFF)} == {TNCSLC | TNCTOC}  # cleared: not tested since
    # ECUReset: a new operation cycle (and the default session)
    tcu.steps(1)
    assert client.ecu_reset(1).positive
    statuses = {d["code"]: d["status"] for d in read_dtcs(client, 0xFF)}
    assert all(statuses[c] == TF | PDTC | TFSLC | TNCTOC for c in missing)
    tcu.steps(1)
    assert all(s["status"] == TF | TFTOC | PDTC | CDTC | TFSLC | WIR for s in read_dtcs(client, TF))  # 2nd cycle
    assert nrc(client.control_dtc_setting, 0x02) == 0x7F  # back in the default session


def test_functional_requests_single_frame_and_no_nrc_for_unsupported(tcu):
    bus = can.Bus(interface="inproc", channel=tcu.channel)
    try:
        with open_tester(bus, CODEC, functional=True) as c:
            assert c.tester_present().positive
            c.conn.empty_rxqueue()
            c.conn.send(b"\x27\x01")  # serviceNotSupported: not answered to a functional request
            assert c.conn.wait_frame(timeout=0.3) is None
            c.conn.send(b"\x22\x12\x34")  # requestOutOfRange: not either
            assert c.conn.wait_frame(timeout=0.3) is None
            assert c.read_data_by_identifier(0xD112).service_data.values[0xD112] == LaunchPhase.SafeState
    finally:
        bus.shutdown()


def test_diag_frames_are_no_invalid_frame_to_the_other_nodes():
    """Every emulator on the bus drops the diagnostic frames unread (acceptance filter, or frames of the matrix
    for another node): none counts one as invalid, none as a security event."""
    from ecu_emulators.params import load_vehicle
    from ecu_emulators.registry import NODE_NAMES
    from ecu_emulators.runner import build_nodes
    from ecu_emulators.scenario import get_scenario

    for iface in ("inproc", "virtual"):
        tcu = Driven(interface=iface)
        ch = tcu.channel
        buses: list[can.BusABC] = []

        def new_bus(_n, iface=iface, ch=ch):
            buses.append(can.Bus(interface=iface, channel=ch))
            return buses[-1]

        nodes = build_nodes(NODE_NAMES, load_vehicle(), get_scenario("paper-2"), new_bus, CODEC, (), None)
        for n in nodes.values():
            n.filter_bus()
        tb = new_bus(None)
        with open_tester(tb, CODEC) as c:
            c.change_session(3)
            c.read_data_by_identifier([0xF187, 0xF190, 0xD104])  # multi-frame responses, flow control
            # a long response (every DTC with a status bit: ~130 bytes, 20 frames)
            assert len(read_dtcs(c)) == sum(1 for r in tcu.node.dtcs.records.values() if r.status) > 30
        time.sleep(0.05)
        for name, n in nodes.items():
            n.poll()
            assert n.rx.counts.invalid == 0 and n.event_count == 0, (iface, name, n.rx.counts)
        assert tcu.node.rx.counts.invalid == 0 and tcu.node.diag.frames_out > 10, iface
        for b in buses:
            b.shutdown()
        tcu.close()
