"""Diagnostics in a bench run (issue 25): a fault injected in a lockstep launch sets its DTC with a snapshot, read
through UDS by a tester on the bus (udsoncan's requests and responses over can-isotp); while the launch slips the
TCU refuses to clear its memory or reset (conditionsNotCorrect)."""
from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
import udsoncan
from udsoncan import services

from dbc.codec import Codec
from ecu_emulators.faults import parse_fault
from ecu_emulators.params import load_vehicle
from ecu_emulators.scenario import get_scenario
from hil_bench.diag import LockstepTester, client_config
from hil_bench.launch import LaunchRun
from tcu.diag.dtc import CDTC, PDTC, TF, TFSLC, TFTOC, WIR, format_dtc
from tcu.interface import LaunchPhase
from tcu.params import load_tcu_params

CODEC = Codec()
RDTCI = services.ReadDTCInformation


def _run(faults, script, duration_s=3.0):
    testers = []

    def make(bus):
        testers.append(LockstepTester(bus, CODEC, script))
        return testers[-1]

    run = LaunchRun(get_scenario("paper-2"), "hev", load_vehicle(), load_tcu_params(),
                    faults=tuple(parse_fault(f, CODEC) for f in faults), extra_nodes=(make,), duration_s=duration_s)
    summary = run.run()
    return run, summary, testers[0]


def _interpret(service, payload: bytes, **kw):
    resp = udsoncan.Response.from_payload(payload)
    if resp.positive:
        service.interpret_response(resp, **kw)
    return resp


def test_a_stuck_wheel_speed_sets_its_dtc_with_a_snapshot_read_through_uds():
    script = [(0.5, services.ClearDiagnosticInformation.make_request(group=0xFFFFFF).get_payload()),
              (0.6, services.ECUReset.make_request(reset_type=1).get_payload()),
              (2.9, RDTCI.make_request(RDTCI.Subfunction.reportDTCByStatusMask, status_mask=TF | PDTC).get_payload())]
    run, summary, tester = _run(["stuck:VEH_Speeds.WheelSpeed@1.0"], script)
    (t_clear, _, clear), (t_reset, _, reset), (_, _, by_mask) = tester.responses
    phases = {round(k * 0.01, 2): c.phase for k, c in enumerate(run.commands)}
    assert phases[round(t_clear, 2)] is LaunchPhase.Slipping and phases[round(t_reset, 2)] is LaunchPhase.Slipping
    assert clear == b"\x7f\x14\x22" and reset == b"\x7f\x11\x22"  # conditionsNotCorrect while slipping
    resp = _interpret(RDTCI, by_mask, subfunction=RDTCI.Subfunction.reportDTCByStatusMask)
    found = {format_dtc(d.id): d.status.get_byte_as_int() for d in resp.service_data.dtcs}
    mem = run.tcu.dtcs
    gear = mem.by_monitor["plausibility:gear_speeds"]
    assert found[format_dtc(gear)] == TF | TFTOC | PDTC | TFSLC and format_dtc(gear) == "P1706-64"
    assert set(found) == {format_dtc(c) for c, s in mem.matching(TF | PDTC)}
    snap = mem.records[gear].snapshot
    # the fault from 1.0 s, the gear check's 30 ms debounce: seen while slipping, the SOC of the BMS
    assert 1.0 < snap["t"] <= 1.1 and snap["phase"] == LaunchPhase.Slipping and snap["soc"] == pytest.approx(70.0)


def test_the_snapshot_through_uds_is_the_tcu_at_its_first_failure():
    req = RDTCI.make_request(RDTCI.Subfunction.reportDTCSnapshotRecordByDTCNumber, dtc=0x170664,
                             snapshot_record_number=1).get_payload()
    ext = RDTCI.make_request(RDTCI.Subfunction.reportDTCExtendedDataRecordByDTCNumber, dtc=0x170664,
                             extended_data_record_number=1).get_payload()
    run, _, tester = _run(["stuck:VEH_Speeds.WheelSpeed@1.0"], [(2.5, req), (2.6, ext)])
    cfg = client_config()
    resp = _interpret(RDTCI, tester.responses[0][2], subfunction=RDTCI.Subfunction.reportDTCSnapshotRecordByDTCNumber,
                      didconfig=cfg["data_identifiers"])
    got = {s.did: s.data for s in resp.service_data.dtcs[0].snapshots}
    snap = run.tcu.dtcs.records[0x170664].snapshot
    assert got[0xD110] == pytest.approx(snap["omega_e"], abs=0.005) and got[0xD111] == pytest.approx(snap["omega_c"], abs=0.005)
    assert got[0xD101] == pytest.approx(snap["theta_cm_hat"], abs=0.005)
    assert got[0xD112] == LaunchPhase.Slipping and got[0xD113] == pytest.approx(70.0, abs=0.25)
    # the measurement the TCU had at that step: the stuck wheel speed's clutch speed, a moving engine
    k = round(snap["t"] / 0.01)
    assert run.commands[k].phase is LaunchPhase.SafeState and run.commands[k - 1].phase is LaunchPhase.Slipping
    resp = _interpret(RDTCI, tester.responses[1][2], subfunction=RDTCI.Subfunction.reportDTCExtendedDataRecordByDTCNumber,
                      extended_data_size=3)
    occurrences, aging, failed_cycles = resp.service_data.dtcs[0].extended_data[0].raw_data
    assert (occurrences, aging, failed_cycles) == (run.tcu.dtcs.records[0x170664].occurrences, 0, 1)
    assert occurrences >= 1


def test_a_healthy_launch_sets_no_dtc():
    req = RDTCI.make_request(RDTCI.Subfunction.reportNumberOfDTCByStatusMask, status_mask=0x2F).get_payload()
    run, summary, tester = _run([], [(2.9, req)])
    resp = _interpret(RDTCI, tester.responses[0][2], subfunction=RDTCI.Subfunction.reportNumberOfDTCByStatusMask)
    assert resp.service_data.dtc_count == 0
    assert summary["lockup_time_s"] is not None


@pytest.mark.slow
def test_hil_launch_reads_the_dtcs_and_two_runs_are_two_operation_cycles(tmp_path):
    """``hil-launch --fault``: the table's DTC column and each JSON run's ``dtcs`` as a tester read them at the run's
    end; with ``--tcu-state`` the fault memory goes from run to run, each an operation cycle: the gear check's DTC
    pending after the first, confirmed (and the warning lamp) after the second; a clean third starts ageing."""
    from test_hil_launch import _hil

    state = tmp_path / "tcu.json"
    args = ("--scenario", "paper-2", "--modes", "hev", "--duration", "1.5", "--tcu-state", str(state))
    gear = "0x170664"
    seen = []
    for i, fault in enumerate(("stuck:VEH_Speeds.WheelSpeed@1.0", "stuck:VEH_Speeds.WheelSpeed@1.0", None)):
        r = _hil(tmp_path, *args, *(("--fault", fault) if fault else ("--dtcs",)), "--json", str(tmp_path / f"{i}.json"))
        assert r.returncode == (0 if fault else 1), r.stderr  # the clean 1.5 s run does not lock up: status 1
        (run,) = json.loads((tmp_path / f"{i}.json").read_text())["runs"]
        status = {d["code"]: d["status"] for d in run["dtcs"]}
        seen.append(status[gear])
        assert "DTCs (read through UDS)" in r.stdout and "P1706-64" in r.stdout
    assert seen[0] == TF | TFTOC | PDTC | TFSLC
    assert seen[1] == TF | TFTOC | PDTC | CDTC | TFSLC | WIR
    assert seen[2] == PDTC | CDTC | TFSLC | WIR  # passed in the third cycle; pending until a cycle completes clean
    saved = json.loads(state.read_text())
    assert saved["version"] == 3 and saved["dtcs"][gear]["failed_cycles"] == 2


SESSION = Path(__file__).resolve().parent.parent / "docs" / "diagnostics_session.py"


@pytest.mark.slow
def test_a_tester_in_another_process_reads_the_tcu_across_processes(tmp_path):
    """udp_multicast in a private network namespace: the TCU and the emulators as processes (lockstep, the stuck
    wheel speed at 1.0 s), then the user's udsoncan session of docs/diagnostics.md in a third process."""
    from netns import run_in_netns

    r = run_in_netns(f"""
        trap 'kill $(jobs -p) 2> /dev/null || true' EXIT
        $PY -m tcu $BUS --lockstep --mode hev --theta-0 210 2> tcu.err & T=$!
        $PY -m ecu_emulators $BUS --lockstep --scenario paper-2 --duration 2.5 \\
            --fault stuck:VEH_Speeds.WheelSpeed@1.0 2> emu.err
        $PY {SESSION} > session.out 2> session.err
        stop $T tcu.err; wait $T || test $? -eq 143
        cat tcu.err session.err >&2
    """, tmp_path, timeout=300.0)
    assert r.returncode == 0, r.stderr
    out = (tmp_path / "session.out").read_text()
    lines = out.splitlines()
    assert "P1706-64 status 0x27" in lines  # the gear check: failed, this cycle, pending, since the last clear
    assert "'0xD112': 1" in out  # seen while the launch slipped
    assert re.search(r"^occurrences, aging, failed cycles: \[[1-9]\d*, 0, 1\]$", out, re.M), out
    assert "MHEVHILBENCH00001" in out
    assert re.search(r"tcu: diagnostics: \d+ frames in, \d+ out, 5 UDS requests; ISO-TP errors: none", r.stderr), r.stderr
    print("\n" + out)


def test_a_tester_polling_at_10_hz_changes_nothing_of_the_launch():
    """TesterPresent and a three-DID read alternated every 100 ms through a whole launch (bench_loop --tester-hz 10):
    every request answered, the launch's summary the one without a tester."""
    script = [(k / 10, b"\x3e\x00" if k % 2 else b"\x22\xd1\x01\xd1\x10\xd1\x11") for k in range(40)]
    run, summary, tester = _run([], script, duration_s=4.0)
    alone = LaunchRun(get_scenario("paper-2"), "hev", load_vehicle(), load_tcu_params(), duration_s=4.0).run()
    assert summary == alone
    assert len(tester.responses) == 40 and all(r[2][0] in (0x62, 0x7E) for r in tester.responses)
    assert run.tcu.diag.errors == {} and run.tcu.uds.nrcs == {}
