"""The TCU's fault memory (issue 25): the generic memory of :mod:`dbc.diag.dtc` (ISO 14229-1 status bits,
operation cycles, counters, aging) over the TCU's table ``tcu/diag/dtcs.toml`` (a DTC per monitor of
:mod:`tcu.diag.monitors`), with the TCU's snapshot.

The snapshot (``omega_e``, ``omega_c`` rad/s, ``theta_cm_hat`` °C, ``phase``, ``soc`` % or None without a
BMS, ``t`` s on the TCU clock) is taken at a DTC's first failure after a clear and kept until the next clear;
the memory goes from run to run in ``tcu --state`` (:mod:`tcu.state`).
"""
from __future__ import annotations

import math
from pathlib import Path

from dbc.diag.dtc import (CDTC, CLEARED, PDTC, STATUS_AVAILABILITY, TF, TFSLC, TFTOC, TNCSLC, TNCTOC, WIR, DtcRecord,
                          DtcSpec, DtcTable, format_dtc)
from dbc.diag.dtc import FaultMemory as _FaultMemory
from dbc.diag.dtc import load_dtc_table as _load_dtc_table

__all__ = ["DtcSpec", "DtcTable", "DtcRecord", "FaultMemory", "load_dtc_table", "DEFAULT_DTC_TABLE", "TF", "TFTOC",
           "PDTC", "CDTC", "TNCSLC", "TFSLC", "TNCTOC", "WIR", "CLEARED", "STATUS_AVAILABILITY", "SNAPSHOT_KEYS",
           "MONITOR_KINDS", "format_dtc", "snapshot_of"]

DEFAULT_DTC_TABLE = Path(__file__).with_name("dtcs.toml")
#: what a snapshot holds
SNAPSHOT_KEYS = ("t", "omega_e", "omega_c", "theta_cm_hat", "phase", "soc")
#: the kinds of the TCU's monitors (:mod:`tcu.diag.monitors`)
MONITOR_KINDS = ("plausibility", "timeout", "e2e_bad", "missing", "security", "nonfinite")


def load_dtc_table(path: str | Path = DEFAULT_DTC_TABLE) -> DtcTable:
    """The TCU's DTC table (:func:`dbc.diag.dtc.load_dtc_table` with :data:`MONITOR_KINDS`).

    :raises ConfigError: naming the file and the key.
    """
    return _load_dtc_table(path, MONITOR_KINDS)


class FaultMemory(_FaultMemory):
    """The TCU's fault memory: :class:`dbc.diag.dtc.FaultMemory` with the snapshot :data:`SNAPSHOT_KEYS`."""

    def __init__(self, table: DtcTable, saved=None) -> None:
        super().__init__(table, saved, SNAPSHOT_KEYS)


def snapshot_of(t: float, omega_e: float, omega_c: float, theta_cm_hat: float, phase: int,
                soc: float | None) -> dict:
    """A snapshot record (:data:`SNAPSHOT_KEYS`); non-finite values become None."""
    fin = lambda v: float(v) if v is not None and math.isfinite(v) else None  # noqa: E731
    return {"t": fin(t), "omega_e": fin(omega_e), "omega_c": fin(omega_c), "theta_cm_hat": fin(theta_cm_hat),
            "phase": int(phase), "soc": fin(soc)}
