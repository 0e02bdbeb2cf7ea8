"""A node's fault memory (issue 25): DTCs with the status bits of ISO 14229-1, pure (no bus, no I/O).

Each DTC of a node's table (the TCU's ``tcu/diag/dtcs.toml``, the emulators' ``ecu_emulators/data/dtcs.toml``:
its 3-byte code, the monitor it comes from, a debounce and a text) has one status byte (ISO 14229-1 D.2), a
snapshot of the car when it first failed (for a node that takes one) and the counters of its extended data:

=====  ==========================================  ==============================================================
bit    name                                        set / cleared
=====  ==========================================  ==============================================================
0x01   testFailed (TF)                             the monitor's failure report (after ``debounce_steps`` steps in
                                                   a row) / its pass report, a clear
0x02   testFailedThisOperationCycle (TFTOC)        a failure / the start of an operation cycle, a clear
0x04   pendingDTC (PDTC)                           a failure / the start of a cycle after one that completed the
                                                   test without a failure, a clear
0x08   confirmedDTC (CDTC)                         failures in ``confirm_cycles`` operation cycles / aged out after
                                                   ``aging_cycles`` cycles in a row completed without a failure,
                                                   a clear
0x10   testNotCompletedSinceLastClear (TNCSLC)     a clear / the first report (pass or failure) after it
0x20   testFailedSinceLastClear (TFSLC)            a failure / a clear (not ageing: the history stays)
0x40   testNotCompletedThisOperationCycle (TNCTOC) the start of a cycle, a clear / the first report in the cycle
0x80   warningIndicatorRequested (WIR)             confirmed, for a DTC with ``warning`` (the SafeState ones) /
                                                   aged out, a clear
=====  ==========================================  ==============================================================

An *operation cycle* is a key cycle: one run of the node's process (:meth:`FaultMemory.start_cycle` at
start-up; UDS ECUReset starts one too). A DTC's *occurrence counter* counts its testFailed transitions 0 → 1 (up
to 255); the *failed cycles* counter the operation cycles with a failure since the last clear (it confirms);
the *aging counter* the cycles in a row completed without a failure since the last one (it ages out).
The snapshot (the TCU's: :data:`tcu.diag.dtc.SNAPSHOT_KEYS`) is taken at the first failure after a clear and
kept until the next clear.

:meth:`FaultMemory.report` is fed once a control step with the monitors that fail; the monitors that ran
are needed only while some DTC has not completed its test in this cycle (a few steps after start-up).
With nothing failing, nothing failed before and every test completed, a step costs one comparison.
"""
from __future__ import annotations

import functools
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Mapping

from ..config import ConfigError, MissingFile, read_text

__all__ = ["DtcSpec", "DtcTable", "DtcRecord", "FaultMemory", "load_dtc_table", "TF", "TFTOC", "PDTC", "CDTC",
           "TNCSLC", "TFSLC", "TNCTOC", "WIR", "STATUS_AVAILABILITY", "CLEARED", "format_dtc"]

TF, TFTOC, PDTC, CDTC, TNCSLC, TFSLC, TNCTOC, WIR = (1 << i for i in range(8))
#: the status bits this ECU supports (all eight): DTCStatusAvailabilityMask of ReadDTCInformation
STATUS_AVAILABILITY = 0xFF
#: a cleared DTC (and every DTC at the first start): no test completed yet
CLEARED = TNCSLC | TNCTOC


def format_dtc(code: int) -> str:
    """``code`` (3 bytes) as SAE J2012 writes it, e.g. ``0xC10087`` -> ``U0100-87``."""
    return f"{'PCBU'[(code >> 22) & 3]}{(code >> 20) & 3}{(code >> 8) & 0xFFF:03X}-{code & 0xFF:02X}"


@dataclass(frozen=True, slots=True)
class DtcSpec:
    """One row of the DTC table."""

    code: int
    monitor: str
    debounce_steps: int
    warning: bool
    text: str


@dataclass(frozen=True)
class DtcTable:
    """The DTC table and the memory's parameters."""

    dtcs: tuple[DtcSpec, ...]
    confirm_cycles: int
    aging_cycles: int
    path: str

    def by_monitor(self) -> dict[str, DtcSpec]:
        return {d.monitor: d for d in self.dtcs}


def load_dtc_table(path: str | Path, monitor_kinds: tuple[str, ...]) -> DtcTable:
    """The DTC table of ``path`` (read once a process: a table is immutable; every node takes one), each
    monitor ``KIND[:NAME]`` of one of ``monitor_kinds``.

    :raises ConfigError: naming the file and the key, for a missing file, bad TOML, a code that is not 3 bytes
        or used twice, a monitor of an unknown kind or listed twice, a debounce or cycle count below 1.
    """
    return _load_dtc_table(str(path), tuple(monitor_kinds))


@functools.lru_cache(maxsize=8)
def _load_dtc_table(name: str, monitor_kinds: tuple[str, ...]) -> DtcTable:
    path = Path(name)
    try:
        doc = tomllib.loads(read_text(path))
    except MissingFile:
        raise ConfigError(f"{path}: DTC table not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
    mem = doc.get("memory", {})
    out, codes, monitors = [], set(), set()
    try:
        confirm, aging = int(mem["confirm_cycles"]), int(mem["aging_cycles"])
        if not (1 <= confirm <= 255 and 1 <= aging <= 255):
            raise ValueError("[memory].confirm_cycles and aging_cycles: expected 1..255")
        for i, row in enumerate(doc["dtc"]):
            where = f"[[dtc]] #{i + 1}"
            code = int(str(row["code"]), 0)
            if not 0 < code <= 0xFFFFFF or code in codes:
                raise ValueError(f"{where}: code {row['code']!r}: expected 3 bytes, not 0, each code once")
            mon = str(row["monitor"])
            if mon.split(":")[0] not in monitor_kinds or mon in monitors:
                raise ValueError(f"{where}: monitor {mon!r}: expected one of {', '.join(monitor_kinds)}[:name], each once")
            deb = int(row["debounce_steps"])
            if deb < 1:
                raise ValueError(f"{where}: debounce_steps {deb}: expected >= 1")
            codes.add(code)
            monitors.add(mon)
            out.append(DtcSpec(code, mon, deb, bool(row["warning"]), str(row["text"])))
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f"{path}: {exc}; expected [memory] confirm_cycles, aging_cycles and [[dtc]] rows with "
                          f"code, monitor, debounce_steps, warning, text") from None
    return DtcTable(tuple(out), confirm, aging, str(path))


@dataclass
class DtcRecord:
    """The memory of one DTC: its status byte, counters and snapshot."""

    status: int = CLEARED
    occurrences: int = 0
    failed_cycles: int = 0
    aging: int = 0
    snapshot: dict | None = None
    #: steps in a row the monitor has reported a failure (the counter debounce), not kept across cycles
    debounce: int = field(default=0, repr=False)

    def as_dict(self) -> dict:
        return {"status": self.status, "occurrences": self.occurrences, "failed_cycles": self.failed_cycles,
                "aging": self.aging, "snapshot": self.snapshot}


class FaultMemory:
    """The DTCs of ``table`` and their status (module docstring); ``saved``: what :meth:`as_dict` gave at the
    end of the last operation cycle (the TCU's ``--state`` file's), or None for a memory never used, a saved
    snapshot restored with its ``snapshot_keys``.

    :meth:`start_cycle` must be called once before the first :meth:`report` of a cycle.
    """

    def __init__(self, table: DtcTable, saved: Mapping[str, Mapping] | None = None,
                 snapshot_keys: tuple[str, ...] = ()) -> None:
        self.table = table
        self.specs = {d.code: d for d in table.dtcs}
        self.by_monitor = {d.monitor: d.code for d in table.dtcs}
        self.records = {d.code: DtcRecord() for d in table.dtcs}
        for key, r in (saved or {}).items():
            code = int(key, 0)
            if code in self.records:  # a DTC no longer in the table is forgotten
                rec = self.records[code]
                rec.status, rec.occurrences = int(r["status"]) & 0xFF, int(r["occurrences"])
                rec.failed_cycles, rec.aging = int(r["failed_cycles"]), int(r["aging"])
                snap = r.get("snapshot")
                rec.snapshot = {k: snap[k] for k in snapshot_keys} if snap else None
        #: ControlDTCSetting off: reports change nothing
        self.setting_on = True
        #: codes whose testFailed is set or whose debounce counts (a pass report matters to them)
        self._active = {c for c, r in self.records.items() if r.status & TF}
        #: codes not yet reported in this cycle
        self._incomplete = set(self.records)
        #: the memory changed since :meth:`changed` was last asked
        self._dirty = False
        #: the last tuple of monitors that ran a :meth:`report` was given, and its codes (asked again each step
        #: while a test has never run: the same tuple, the same codes)
        self._ran_monitors: tuple[str, ...] | None = None
        self._ran_codes: set[int] = set()

    # ------------------------------------------------------------------ operation cycles
    def start_cycle(self) -> None:
        """A new operation cycle (ISO 14229-1 D.2): each DTC whose test completed in the last cycle without a
        failure has pendingDTC cleared and, confirmed, one cycle more towards ageing out; TFTOC cleared and
        TNCTOC set for all."""
        n_age = self.table.aging_cycles
        for rec in self.records.values():
            s = rec.status
            if not s & TNCTOC and not s & TFTOC:  # completed, no failure
                s &= ~PDTC
                if s & CDTC:
                    rec.aging = min(rec.aging + 1, 255)
                    if rec.aging >= n_age:
                        s &= ~(CDTC | WIR)
            rec.status = (s & ~TFTOC) | TNCTOC
            rec.debounce = 0
        self._incomplete = set(self.records)
        self._active = {c for c, r in self.records.items() if r.status & TF}
        self._dirty = True

    def clear(self, codes: Iterable[int] | None = None) -> None:
        """ClearDiagnosticInformation: the DTCs ``codes`` (all by default) back to their cleared state."""
        for code in (self.records if codes is None else codes):
            self.records[code] = DtcRecord()
            self._active.discard(code)
            self._incomplete.add(code)
        self._dirty = True

    # ------------------------------------------------------------------ monitor reports
    @property
    def quiet(self) -> bool:
        """No DTC failing (or counting its debounce) and every test completed in this cycle: a step without a
        failure report changes nothing (or ControlDTCSetting is off)."""
        return not self._active and not self._incomplete or not self.setting_on

    def report(self, failing: Iterable[str], ran: Callable[[], Iterable[str]] | None = None,
               snapshot: Callable[[], dict] | None = None) -> None:
        """One step's reports: every monitor in ``failing`` failed; every other monitor that ran passed.

        :param ran: the monitors that ran this step (a callable: asked only while some DTC fails or has not
            completed its test in this cycle); None: all of them. A tuple is immutable: when it is the very tuple
            the last report had, its codes are not worked out again.
        :param snapshot: the car now (the node's snapshot keys), asked only at a DTC's first failure after a clear.
        """
        if not self.setting_on:
            return
        by_monitor = self.by_monitor
        codes = {by_monitor[m] for m in failing if m in by_monitor} if failing else set()
        if not codes and not self._active and not self._incomplete:
            return
        ran_codes = None
        if ran is not None:
            monitors = ran()
            if monitors is self._ran_monitors:  # the same tuple as last time (immutable): the same codes
                ran_codes = self._ran_codes
            else:
                ran_codes = {by_monitor[m] for m in monitors if m in by_monitor}
                if type(monitors) is tuple:
                    self._ran_monitors, self._ran_codes = monitors, ran_codes
        # a pass is a test that ran without failing: a DTC failing before, or whose test had not completed
        passed = [c for c in self._active | self._incomplete if c not in codes and (ran_codes is None or c in ran_codes)]
        for code in passed:
            self._pass(code)
        for code in codes:
            self._fail(code, snapshot)

    def _pass(self, code: int) -> None:
        rec = self.records[code]
        before = rec.status
        rec.status &= ~(TF | TNCSLC | TNCTOC)
        rec.debounce = 0
        self._active.discard(code)
        self._incomplete.discard(code)
        if rec.status != before:
            self._dirty = True

    def _fail(self, code: int, snapshot: Callable[[], dict] | None) -> None:
        rec = self.records[code]
        rec.debounce += 1
        self._active.add(code)
        if rec.debounce < self.specs[code].debounce_steps:
            return
        s = rec.status
        if s & TF and s & TFTOC:
            return  # still failing in this cycle: nothing new
        if not s & TFTOC:  # the first failure of this operation cycle (perhaps still failing since the last one)
            rec.failed_cycles = min(rec.failed_cycles + 1, 255)
        if not s & TF:  # an occurrence: testFailed 0 -> 1
            rec.occurrences = min(rec.occurrences + 1, 255)
        rec.aging = 0
        s = (s | TF | TFTOC | PDTC | TFSLC) & ~(TNCSLC | TNCTOC)
        if rec.failed_cycles >= self.table.confirm_cycles:
            s |= CDTC | (WIR if self.specs[code].warning else 0)
        if rec.snapshot is None and snapshot is not None:
            rec.snapshot = snapshot()
        rec.status = s
        self._incomplete.discard(code)
        self._dirty = True

    # ------------------------------------------------------------------ reading
    def matching(self, mask: int) -> list[tuple[int, int]]:
        """``(code, status)`` of each DTC whose status has a bit of ``mask`` (ReadDTCInformation 0x02), in code order."""
        return sorted((c, r.status) for c, r in self.records.items() if r.status & mask)

    def changed(self) -> bool:
        """The memory changed since the last call (the state file is then worth writing)."""
        d, self._dirty = self._dirty, False
        return d

    def as_dict(self) -> dict[str, dict]:
        """What a state file keeps (the TCU's ``--state``): every DTC that is not in its cleared state, by code in hex."""
        return {f"0x{c:06X}": r.as_dict() for c, r in sorted(self.records.items())
                if r.status != CLEARED or r.occurrences or r.snapshot is not None}

