"""The emulated ECUs' UDS servers (issue 25) against udsoncan's client, on the inproc bus: each emulator answers
TesterPresent, its identification and its fault memory; the fault that sets its fault bit sets its documented DTC
(``ecu_emulators/data/dtcs.toml``), read back by a tester, alone and at the end of a whole lockstep launch."""
from __future__ import annotations

import contextlib
import uuid
from pathlib import Path

import can
import pytest
from udsoncan.exceptions import NegativeResponseException

from dbc.codec import Codec
from dbc.config import ConfigError
from dbc.diag.dtc import CLEARED, PDTC, TF, TFSLC, TFTOC, format_dtc
from dbc.diag.uds import decode_ascii, encode_ascii
from diag_harness import Served
from ecu_emulators.diag import emulator_dtc_table, identity
from ecu_emulators.faults import FaultInjector, parse_fault
from ecu_emulators.params import load_vehicle
from ecu_emulators.registry import spec
from ecu_emulators.scenario import get_scenario
from hil_bench.diag import open_tester, read_dtcs
from hil_bench.launch import LaunchRun
from tcu.params import load_tcu_params

CODEC = Codec()
VEHICLE = load_vehicle()
SCENARIO = get_scenario("paper-2")
#: command-line name, DBC node, the fault that sets its fault bit, its DTC (SAE J2012 form)
FAULT_BITS = [("inverter", "EM_INV", "stuck:INV_Status.InverterFault@0.3,value=1", "P0A78-96"),
              ("clutch", "CLUTCH_ACT", "stuck:CLU_Status.ActuatorFault@0.3,value=1", "P0900-96"),
              ("bms", "BMS", "stuck:BMS_Status.BmsFault@0.3,value=1", "P0A1F-96")]
FAILED = TF | TFTOC | PDTC | TFSLC


class Alone(Served):
    """One emulator on an inproc bus, run in real-time fashion (its task once a tick, on a clock the test moves);
    its frames (a tester's requests) handled by a thread, as the runner's poll would between tasks."""

    def __init__(self, name: str, faults: tuple[str, ...] = ()) -> None:
        self.channel = f"uds-emu-{uuid.uuid4().hex}"
        bus = can.Bus(interface="inproc", channel=self.channel)
        node = spec(name).build(bus, CODEC, VEHICLE, SCENARIO, None)
        node.filter_bus()
        injector = FaultInjector(node.name, [parse_fault(f, CODEC) for f in faults], CODEC)
        node.faults = injector if injector.faults else None
        self.k = 0
        super().__init__(bus, node, node.diag)

    def ticks(self, n: int) -> None:
        with self.lock:
            for _ in range(n):
                self.k += 1
                self.node.task(CODEC.tick_s, self.k * CODEC.tick_s)


@contextlib.contextmanager
def _tester(alone: Alone, node: str, functional: bool = False):
    bus = can.Bus(interface="inproc", channel=alone.channel)
    try:
        with open_tester(bus, CODEC, node=node, functional=functional) as client:
            yield client
    finally:
        bus.shutdown()


@pytest.mark.parametrize("name,node,fault,dtc", FAULT_BITS, ids=[f[0] for f in FAULT_BITS])
def test_each_emulator_answers_and_its_fault_bit_sets_its_dtc(name, node, fault, dtc):
    alone = Alone(name, (fault,))
    try:
        with _tester(alone, node) as client:
            assert client.tester_present().positive
            assert client.change_session(3).positive
            values = client.read_data_by_identifier([0xF187, 0xF189, 0xF18C]).service_data.values
            assert values == {did: decode_ascii(encode_ascii(v)) for did, v in identity(node).items()}
            with pytest.raises(NegativeResponseException) as e:
                client.read_data_by_identifier(0xD101)  # a TCU DID: not this ECU's
            assert e.value.response.code == 0x31  # requestOutOfRange
            # the memory of one DTC, its test not yet completed: listed by its TNCSLC/TNCTOC bits, none failed
            assert client.get_number_of_dtc_by_status_mask(0xFF).service_data.dtc_count == 1
            assert read_dtcs(client) == [{"code": read_dtcs(client)[0]["code"], "status": CLEARED}]
            (code,) = (d.code for d in emulator_dtc_table(CODEC).dtcs if format_dtc(d.code) == dtc)
            alone.ticks(20)  # 0.2 s clean: a BMS_Status every 10 ticks, the others every tick, the bit clear
            assert client.get_number_of_dtc_by_status_mask(0xFF).service_data.dtc_count == 0
            alone.ticks(20)  # the fault from 0.3 s
            assert read_dtcs(client, TF) == [{"code": f"0x{code:06X}", "status": FAILED}]
            (ext,) = client.get_dtc_extended_data_by_dtc_number(code, record_number=1).service_data.dtcs[0].extended_data
            assert list(ext.raw_data) == [1, 0, 1]  # one occurrence, not aged, one failed cycle
            # clear: back to "not completed"; the bit still set, the next frame fails it again
            assert client.clear_dtc(0xFFFFFF).positive
            assert read_dtcs(client) == [{"code": f"0x{code:06X}", "status": CLEARED}]
            alone.ticks(10)
            assert read_dtcs(client) == [{"code": f"0x{code:06X}", "status": FAILED}]
            # ECUReset: a new operation cycle (TFTOC cleared), the DTC still failing and pending
            assert client.ecu_reset(1).positive
            assert read_dtcs(client) == [{"code": f"0x{code:06X}", "status": TF | PDTC | TFSLC | 0x40}]
            with pytest.raises(NegativeResponseException) as e:
                client.clear_dtc(0x123456)  # no DTC of this ECU
            assert e.value.response.code == 0x31
        with _tester(alone, node, functional=True) as client:  # DIAG_Functional 0x7DF reaches it too
            assert client.tester_present().positive
    finally:
        alone.close()
    assert alone.node.diag.errors == {}
    assert alone.node.rx.counts.invalid == 0  # no diagnostic frame counted as a bad frame of the matrix


def test_the_ecm_answers_with_no_fault_memory_and_a_fault_elsewhere_sets_nothing():
    """The ECM has no fault bit (ECM_Status): it answers TesterPresent, its identification and an empty fault
    memory; the inverter's memory stays clean under a fault of another kind on its own frames."""
    alone = Alone("ecm")
    inv = Alone("inverter", ("stuck:INV_Status.MotorTorqueActual@0.1,value=0", "noise:INV_Status.DcCurrent@0.1,sigma=5"))
    try:
        with _tester(alone, "ECM") as client:
            assert client.tester_present().positive
            assert client.read_data_by_identifier(0xF187).service_data.values[0xF187] == "MHEV-ECM-EMU-01"
            assert client.get_number_of_dtc_by_status_mask(0xFF).service_data.dtc_count == 0
            assert read_dtcs(client) == []
        inv.ticks(50)
        with _tester(inv, "EM_INV") as client:
            assert client.get_number_of_dtc_by_status_mask(0xFF).service_data.dtc_count == 0  # tested, passed
    finally:
        alone.close()
        inv.close()


def test_only_the_addressed_emulator_answers():
    """Two emulators on one bus: a physical request reaches only its ECU (the other's frames are ignored)."""
    a = Alone("inverter")
    bus = can.Bus(interface="inproc", channel=a.channel)
    clutch = spec("clutch").build(bus, CODEC, VEHICLE, SCENARIO, None)
    clutch.filter_bus()
    try:
        with _tester(a, "EM_INV") as client:
            for _ in range(3):
                assert client.tester_present().positive
        clutch.poll()
        assert clutch.diag.frames_in == 0 and a.node.diag.frames_in == 3
    finally:
        a.close()
        bus.shutdown()


@pytest.mark.parametrize("name,node,fault,dtc", FAULT_BITS, ids=[f[0] for f in FAULT_BITS])
def test_after_a_lockstep_launch_a_tester_reads_the_emulators_dtc(name, node, fault, dtc):
    """The whole bench in one process (LaunchRun, lockstep): the fault bit from 1.0 s; at the end a tester reads
    the ECU's DTC (and the TCU's reaction's) through UDS, as hil-launch and the fault report do."""
    fault = fault.replace("@0.3", "@1.0")
    run = LaunchRun(SCENARIO, "hev", VEHICLE, load_tcu_params(), faults=(parse_fault(fault, CODEC),), duration_s=1.5,
                    read_dtcs=True)
    summary = run.run()
    ecu = {n: [(format_dtc(int(d["code"], 16)), d["status"]) for d in found] for n, found in summary["ecu_dtcs"].items()}
    assert set(ecu) == {"ECM", "CLUTCH_ACT", "EM_INV", "BMS"}
    assert ecu[node] == [(dtc, FAILED)]
    assert all(found == [] for n, found in ecu.items() if n != node)  # no other ECU's
    tcu = {format_dtc(int(d["code"], 16)) for d in summary["dtcs"]}
    assert {"EM_INV": "P1702-96", "CLUTCH_ACT": "P1701-96", "BMS": "P170E-96"}[node] in tcu, tcu


def test_a_broken_emulator_dtc_table_is_named(tmp_path):
    f = tmp_path / "dtcs.toml"
    f.write_text('[memory]\nconfirm_cycles = 2\naging_cycles = 3\n[[dtc]]\ncode = "0x0A7896"\n'
                 'monitor = "fault_bit:INV_Status.NoSuchBit"\ndebounce_steps = 1\nwarning = true\ntext = "x"\n')
    with pytest.raises(ConfigError, match=r"dtcs.toml: monitor 'fault_bit:INV_Status.NoSuchBit': expected"):
        emulator_dtc_table(CODEC, f)


DOC_SESSION = Path(__file__).resolve().parent.parent / "docs" / "diagnostics_emulator_session.py"
SESSION = '''
import sys
import can
from dbc.diag.dtc import format_dtc
from hil_bench.diag import open_tester, read_dtcs

for node in sys.argv[1:]:
    bus = can.Bus(interface="udp_multicast", channel="239.74.163.2", fd=True)
    with open_tester(bus, node=node) as client:
        assert client.tester_present().positive
        for d in read_dtcs(client, 0xAF):
            print(node, format_dtc(int(d["code"], 16)), f"0x{d['status']:02X}")
        print(node, "answered")
    bus.shutdown()
'''


@pytest.mark.slow
def test_across_processes_the_inverter_and_the_tcu_keep_their_dtcs_and_the_tcus_survive_its_restart(tmp_path):
    """udp_multicast in a private network namespace, every node a process of its own as on a bench of real ECUs: the
    TCU (``--state``), the actuator ECUs and the BMS (they go on answering once the launch is over), the plant (the
    lockstep time master, 2 s of paper-2, the inverter's fault bit from 1.0 s). A tester in another process reads
    the inverter's DTC and the TCU's; the TCU is stopped and started again on its state file (a key cycle) and the
    tester reads its DTC again: still failed and pending, in a new operation cycle."""
    from netns import run_in_netns

    (tmp_path / "session.py").write_text(SESSION)
    fault = "stuck:INV_Status.InverterFault@1.0,value=1"
    r = run_in_netns(f"""
        trap 'kill $(jobs -p) 2> /dev/null || true' EXIT
        $PY -m tcu $BUS --lockstep --mode hev --theta-0 210 --state s.json 2> tcu1.err & T=$!
        $PY -m ecu_emulators $BUS --lockstep --nodes ecm,clutch,inverter,bms --duration 1000 --fault {fault} \\
            2> ecus.err & E=$!
        $PY -m ecu_emulators $BUS --lockstep --nodes plant --scenario paper-2 --duration 2.0 2> plant.err || true
        $PY session.py EM_INV CLUTCH_ACT BMS ECM TCU > first.out 2> first.err
        $PY {DOC_SESSION} > doc.out 2> doc.err
        stop $T tcu1.err; wait $T || test $? -eq 143
        $PY -m tcu $BUS --lockstep --mode hev --theta-0 210 --state s.json 2> tcu2.err & T=$!
        for i in $(seq 300); do grep -q "initial clutch estimate" tcu2.err && break; sleep 0.1; done
        $PY session.py TCU > second.out 2> second.err
        stop $T tcu2.err; wait $T || test $? -eq 143
        stop $E ecus.err; wait $E || test $? -eq 143
        cat tcu1.err tcu2.err ecus.err plant.err first.err doc.err second.err >&2
    """, tmp_path, timeout=300.0)
    assert r.returncode == 0, r.stderr
    first = (tmp_path / "first.out").read_text().splitlines()
    second = (tmp_path / "second.out").read_text().splitlines()
    print("\n" + "\n".join(first + ["-- the TCU restarted on its state file:"] + second))
    assert "EM_INV P0A78-96 0x27" in first  # failed, this cycle, pending, since the last clear: the ECU's own
    assert [ln for ln in first if ln.split()[0] in ("CLUTCH_ACT", "BMS", "ECM")] == [
        "CLUTCH_ACT answered", "BMS answered", "ECM answered"]  # no DTC of theirs
    assert "TCU P1702-96 0x27" in first  # the TCU's inverter_fault check: EM off
    # the next key cycle: testFailedThisOperationCycle cleared, testNotCompletedThisOperationCycle set; still
    # failed (its last report) and pending (the last cycle failed), its history kept
    assert "TCU P1702-96 0x65" in second, second
    assert "TCU answered" in second
    # the user's udsoncan session of docs/diagnostics.md, against the inverter
    doc = (tmp_path / "doc.out").read_text()
    print("-- docs/diagnostics_emulator_session.py:\n" + doc)
    assert doc.splitlines() == ["True", "{61831: 'MHEV-INV-EMU-01', 61836: 'HIL-INV-0000001'}", "DTCs: 1",
                                "P0A78-96 status 0x27", "occurrences, aging, failed cycles: [1, 0, 1]"], doc
