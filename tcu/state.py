"""What the TCU carries across key cycles (``tcu --state FILE``): its clutch temperature estimate and
what it learnt of the car.

A real TCU keeps its clutch thermal estimate when it is switched off and, at the next start,
lets it cool for the time it was off: a clutch heated by a launch a minute ago is still hot. The
file holds the observer's three nodes (θ̂_b, θ̂_cm, θ̂_fs of eq. (5) of [P19]) and the wall-clock
time they were saved; at start-up the estimate is cooled over the time since with the observer's
own model of eq. (5) with the clutch open (β = 0: convection to the bell housing only), exact for
any length of time (:class:`tcu.control.thermal_observer.ThermalObserver` steps by the matrix
exponential). It also holds the adaptation (:class:`tcu.control.adaptation.Learnt`: the engine's torque
build-up, the clutch's friction level and kiss point), kept as learnt and bounded by the envelope when
read (a file of version 1, before adaptation, has none: the nominal models), and (version 3) the fault memory
(:class:`tcu.diag.dtc.FaultMemory`: each DTC's status byte, counters and snapshot; a file of version 1 or 2 has
none: a memory never used, every DTC cleared).
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from typing import Any
from pathlib import Path

from dbc.config import ConfigError, MissingFile, read_text

from .control.adaptation import Learnt
from .control.thermal_observer import ThermalObserver
from .diag.dtc import SNAPSHOT_KEYS
from .params import ThermalParams

__all__ = ["SavedEstimate", "load_state", "save_state", "cooled"]

_VERSION = 3
#: what the file keeps of each DTC, the integers with their range (:meth:`tcu.diag.dtc.DtcRecord.as_dict`)
_DTC_INTS = {"status": 255, "occurrences": 255, "failed_cycles": 255, "aging": 255}
#: the adaptation's keys in the file (:class:`tcu.control.adaptation.Learnt`'s fields)
_LEARNT = ("T_NA", "tau_tb", "clutch_scale", "kiss_shift_mm", "launches")
#: temperatures a saved estimate may hold, °C: the DBC range of ``TCU_Status.ClutchTempEstimate``
_THETA_RANGE = (-40.0, 400.0)


@dataclass(frozen=True)
class SavedEstimate:
    """θ̂_b, θ̂_cm, θ̂_fs (°C) as saved at ``saved_at`` (Unix time, s), what was learnt (None: nothing, a
    version 1 file) and the fault memory (DTC code in hex -> record; None: every DTC cleared, or a file of version 1
    or 2)."""

    theta: tuple[float, float, float]
    saved_at: float
    learnt: Learnt | None = None
    dtcs: dict[str, dict] | None = None


def load_state(path: str | Path) -> SavedEstimate | None:
    """The saved estimate, or ``None`` when the file does not exist yet (the first start).

    :raises ConfigError: naming the file and what was expected, when it exists but is not a state file.
    """
    path = Path(path)
    try:
        doc = json.loads(read_text(path))
    except MissingFile:
        return None
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{path}: not a TCU state file ({exc}); delete it to start from the ambient estimate") from None
    try:
        if doc["version"] not in (1, 2, _VERSION):
            raise ValueError(f"version {doc['version']!r}, expected 1 to {_VERSION}")
        theta = (float(doc["theta_b_C"]), float(doc["theta_cm_C"]), float(doc["theta_fs_C"]))
        saved_at = float(doc["saved_at_unix_s"])
        lo, hi = _THETA_RANGE
        if not all(math.isfinite(x) and lo <= x <= hi for x in theta) or not math.isfinite(saved_at):
            raise ValueError(f"temperatures must be finite within [{lo:g}, {hi:g}] degC and the time finite")
        learnt = None
        if doc["version"] >= 2 and "learnt" in doc:  # a TCU that has learnt nothing yet writes none
            got = doc["learnt"]
            values = [float(got[k]) for k in _LEARNT]
            if not all(map(math.isfinite, values)):
                raise ValueError("learnt values must be finite")
            T_NA, tau_tb, clutch_scale, kiss_shift_mm, launches = values
            learnt = Learnt(T_NA, tau_tb, clutch_scale, kiss_shift_mm, launches=int(launches))
        dtcs = _dtcs(doc["dtcs"]) if doc["version"] >= 3 and "dtcs" in doc else None
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f"{path}: not a TCU state file ({exc}); expected keys version, theta_b_C, theta_cm_C, "
                          f"theta_fs_C, saved_at_unix_s, (version 2) learnt with {', '.join(_LEARNT)} and (version 3) "
                          f"dtcs, by code, with {', '.join(_DTC_INTS)}, snapshot") from None
    return SavedEstimate(theta, saved_at, learnt, dtcs)


def _dtcs(got: dict) -> dict[str, dict]:
    """The fault memory of a version 3 file, checked: codes of 3 bytes, counters in their range, a snapshot of
    finite numbers (or null)."""
    out = {}
    for key, r in got.items():
        code = int(key, 0)
        if not 0 < code <= 0xFFFFFF:
            raise ValueError(f"dtcs: code {key!r}: expected 3 bytes")
        rec = {}
        for k, hi in _DTC_INTS.items():
            v = r[k]
            if not isinstance(v, int) or not 0 <= v <= hi:
                raise ValueError(f"dtcs.{key}.{k}: expected an integer 0..{hi}, got {v!r}")
            rec[k] = v
        snap = r["snapshot"]
        if snap is not None:
            snap = {k: (None if snap[k] is None else float(snap[k])) for k in SNAPSHOT_KEYS}
            if not all(v is None or math.isfinite(v) for v in snap.values()) or snap["phase"] is None:
                raise ValueError(f"dtcs.{key}.snapshot: expected finite numbers (or null) for {', '.join(SNAPSHOT_KEYS)}")
            snap["phase"] = int(snap["phase"])
        rec["snapshot"] = snap
        out[f"0x{code:06X}"] = rec
    return out


def save_state(path: str | Path, theta: tuple[float, float, float], now_unix_s: float,
               learnt: Learnt | None = None, dtcs: dict[str, dict] | None = None) -> None:
    """Write the estimate, what was learnt and the fault memory (:meth:`tcu.diag.dtc.FaultMemory.as_dict`)
    atomically (a TCU killed while writing leaves the previous file)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    doc: dict[str, Any] = {"version": _VERSION, "theta_b_C": theta[0], "theta_cm_C": theta[1], "theta_fs_C": theta[2],
           "saved_at_unix_s": now_unix_s}
    if learnt is not None:
        doc["learnt"] = {k: getattr(learnt, k) for k in _LEARNT}
    if dtcs:  # a memory with every DTC cleared writes none
        doc["dtcs"] = dtcs
    tmp.write_text(json.dumps(doc, indent=2) + "\n")
    os.replace(tmp, path)


def cooled(saved: SavedEstimate, now_unix_s: float, prm: ThermalParams) -> tuple[float, float, float]:
    """The saved estimate after the time the TCU was off, the clutch open (eq. (5), β = 0), °C.

    A save time in the future (a clock set back) is taken as no time at all.
    """
    off_s = max(0.0, now_unix_s - saved.saved_at)
    obs = ThermalObserver(prm, saved.theta)
    if off_s > 0.0:
        obs.update(off_s, 0.0, 0.0, 0.0, clamped=False)
    return obs.state
