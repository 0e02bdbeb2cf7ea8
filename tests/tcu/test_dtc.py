"""The TCU's fault memory (issue 25): the DTC table covers every monitor, ISO 14229-1 status bits across
operation cycles, snapshots, counters, and the --state file keeps it."""
from __future__ import annotations

import json

import pytest

from dbc.config import ConfigError
from tcu.bus_io import LOCKSTEP_TICK, RX_MESSAGES, REQUIRED, REQUIRED_HEV, SAFE_STATE_CAUSES, SEC_EVENT_CLASS
from tcu.control.plausibility import CHECKS
from tcu.diag.dtc import (CDTC, PDTC, TF, TFSLC, TFTOC, TNCSLC, TNCTOC, WIR, FaultMemory, format_dtc,
                          load_dtc_table)
from tcu.state import load_state, save_state

TABLE = load_dtc_table()
MON = TABLE.by_monitor()


def test_the_table_has_a_dtc_for_every_monitor_and_every_safe_state_cause():
    assert {f"plausibility:{c}" for c in CHECKS} <= set(MON)
    assert {f"timeout:{m}" for m in RX_MESSAGES if m != LOCKSTEP_TICK} <= set(MON)  # the tick is no input
    assert {f"{k}:{m}" for m in set(REQUIRED) | set(REQUIRED_HEV) for k in ("e2e_bad", "missing")} <= set(MON)
    assert {f"security:{c}" for c in SEC_EVENT_CLASS.values()} <= set(MON)
    kinds = {"lost": "timeout", "bad": "e2e_bad", "missing": "missing"}
    for cause in SAFE_STATE_CAUSES:
        if cause == "None":
            continue
        msg, _, kind = cause.rpartition("_")
        monitor = ("nonfinite" if cause == "measurement_nonfinite" else f"{kinds[kind]}:{msg}" if kind in kinds
                   else f"plausibility:{cause}")
        assert monitor in MON, cause
    codes = [d.code for d in TABLE.dtcs]
    assert len(codes) == len(set(codes)) and all(0 < c <= 0xFFFFFF for c in codes)
    assert format_dtc(MON["timeout:ECM_Status"].code) == "U0100-87"  # SAE J2012: lost communication with the ECM
    assert TABLE.confirm_cycles == 2 and TABLE.aging_cycles == 3


def test_a_broken_table_is_named(tmp_path):
    f = tmp_path / "dtcs.toml"
    f.write_text('[memory]\nconfirm_cycles = 2\naging_cycles = 3\n[[dtc]]\ncode = "0x1000000"\nmonitor = "nonfinite"\n'
                 'debounce_steps = 1\nwarning = true\ntext = "x"\n')
    with pytest.raises(ConfigError, match=f"{f}: .*code '0x1000000': expected 3 bytes"):
        load_dtc_table(f)
    f.write_text(f.read_text().replace("0x1000000", "0x172064").replace('"nonfinite"', '"weather:rain"'))
    with pytest.raises(ConfigError, match="monitor 'weather:rain'"):
        load_dtc_table(f)


def _snap(t=1.0):
    return lambda: {"t": t, "omega_e": 150.0, "omega_c": 40.0, "theta_cm_hat": 215.0, "phase": 1, "soc": 70.0}


GEAR = "plausibility:gear_speeds"
ALL = list(MON)


def test_status_bits_pending_then_confirmed_in_the_second_failing_cycle_then_aged_out():
    m = FaultMemory(TABLE)
    code = MON[GEAR].code
    m.start_cycle()
    assert m.records[code].status == TNCSLC | TNCTOC  # never tested
    m.report([], lambda: ALL)
    assert m.records[code].status == 0  # tested, passed
    m.report([GEAR], lambda: ALL, _snap(1.0))
    assert m.records[code].status == TF | TFTOC | PDTC | TFSLC  # pending, not yet confirmed (1 of 2 cycles)
    m.report([GEAR], lambda: ALL, _snap(2.0))  # still failing: no new occurrence
    m.report([], lambda: ALL)
    m.report([GEAR], lambda: ALL, _snap(3.0))  # a second occurrence in the same cycle
    rec = m.records[code]
    assert (rec.occurrences, rec.failed_cycles, rec.snapshot["t"]) == (2, 1, 1.0)  # the snapshot of the first
    m.report([], lambda: ALL)
    assert m.records[code].status == TFTOC | PDTC | TFSLC
    # cycle 2: fails again -> confirmed, and the warning indicator (a SafeState DTC)
    m.start_cycle()
    assert m.records[code].status == PDTC | TFSLC | TNCTOC
    m.report([GEAR], lambda: ALL, _snap(4.0))
    assert m.records[code].status == TF | TFTOC | PDTC | CDTC | TFSLC | WIR
    assert (m.records[code].failed_cycles, m.records[code].occurrences) == (2, 3)
    m.report([], lambda: ALL)
    # cycle 3 starts after a cycle that failed: still pending; then clean cycles age it out after 3
    m.start_cycle()
    assert m.records[code].status & (PDTC | CDTC) == PDTC | CDTC
    m.report([], lambda: ALL)
    for n in (1, 2, 3):
        m.start_cycle()  # the last cycle completed without a failure
        assert not m.records[code].status & PDTC
        assert m.records[code].aging == n
        assert bool(m.records[code].status & CDTC) == (n < 3), n
        m.report([], lambda: ALL)
    assert m.records[code].status == TFSLC  # aged out, the history kept
    # a cycle in which the test never ran does not age anything: its status stays as it was
    other = MON["plausibility:locked_slip"].code
    m.report([GEAR.replace("gear_speeds", "locked_slip")], lambda: ALL)
    m.start_cycle()
    m.report([GEAR.replace("gear_speeds", "locked_slip")], lambda: ALL)
    m.report([], lambda: ALL)
    m.start_cycle()
    m.start_cycle()  # no report at all in this cycle: not completed, no ageing
    assert m.records[other].aging == 0 and m.records[other].status & CDTC


def test_a_monitor_that_did_not_run_reports_nothing_and_debounce_counts_steps_in_a_row(tmp_path):
    m = FaultMemory(TABLE)
    m.start_cycle()
    code = MON[GEAR].code
    m.report([], lambda: [x for x in ALL if x != GEAR])
    assert m.records[code].status == TNCSLC | TNCTOC
    f = tmp_path / "t.toml"
    f.write_text(open(TABLE.path).read().replace('monitor = "plausibility:gear_speeds"\ndebounce_steps = 1',
                                                 'monitor = "plausibility:gear_speeds"\ndebounce_steps = 3'))
    m = FaultMemory(load_dtc_table(f))
    m.start_cycle()
    for _ in range(2):
        m.report([GEAR], lambda: ALL)
    m.report([], lambda: ALL)  # the debounce starts again
    m.report([GEAR], lambda: ALL)
    m.report([GEAR], lambda: ALL)
    assert not m.records[code].status & TF
    m.report([GEAR], lambda: ALL)
    assert m.records[code].status & TF and m.records[code].occurrences == 1


def test_clear_and_control_dtc_setting():
    m = FaultMemory(TABLE)
    m.start_cycle()
    m.report([GEAR, "timeout:ECM_Status"], lambda: ALL, _snap())
    m.setting_on = False  # ControlDTCSetting off: frozen
    m.report([], lambda: ALL)
    assert m.records[MON[GEAR].code].status & TF
    m.setting_on = True
    m.clear([MON[GEAR].code])
    assert m.records[MON[GEAR].code].status == TNCSLC | TNCTOC and m.records[MON[GEAR].code].snapshot is None
    assert m.records[MON["timeout:ECM_Status"].code].status & TF
    m.clear()
    assert m.matching(TF | PDTC | CDTC | TFSLC) == []


def test_the_state_file_keeps_the_memory_and_older_versions_are_read(tmp_path):
    f = tmp_path / "s.json"
    m = FaultMemory(TABLE)
    m.start_cycle()
    m.report([GEAR], lambda: ALL, _snap(1.5))
    save_state(f, (201.0, 215.5, 199.0), 1234.5, None, m.as_dict())
    saved = load_state(f)
    assert json.loads(f.read_text())["version"] == 3
    again = FaultMemory(TABLE, saved.dtcs)
    rec = again.records[MON[GEAR].code]
    assert (rec.status, rec.occurrences, rec.failed_cycles, rec.snapshot) == (TF | TFTOC | PDTC | TFSLC, 1, 1, _snap(1.5)())
    again.start_cycle()
    again.report([GEAR], lambda: ALL)
    assert again.records[MON[GEAR].code].status & CDTC  # confirmed in the second cycle: across runs
    for version in (1, 2):  # before the fault memory: every DTC cleared
        f.write_text(json.dumps({"version": version, "theta_b_C": 1, "theta_cm_C": 2, "theta_fs_C": 3,
                                 "saved_at_unix_s": 0}))
        assert load_state(f).dtcs is None
    doc = json.loads(json.dumps({"version": 3, "theta_b_C": 1, "theta_cm_C": 2, "theta_fs_C": 3, "saved_at_unix_s": 0,
                                 "dtcs": {"0x170664": {"status": 300, "occurrences": 1, "failed_cycles": 1, "aging": 0,
                                                       "snapshot": None}}}))
    f.write_text(json.dumps(doc))
    with pytest.raises(ConfigError, match=r"not a TCU state file \(dtcs.0x170664.status: expected an integer 0..255"):
        load_state(f)
