"""The launch summary, computed from the frames as they crossed the bus.

Every figure comes from what a bus logger saw: the plant's truth frames
(``HIL_ClutchThermal``, ``HIL_ClutchTorque``, ``HIL_EngineShaft``), the car frames
(``VEH_Speeds``, ``DRV_Request``, ``INV_Status``) and the TCU's requests. Times are
seconds after the driver's ``LaunchRequest`` rose.
"""
from __future__ import annotations

import math
from typing import Iterable, Mapping

#: (7)-(9) on the TCU's requests, (10)-(11) on the plant's speeds: (message, signal, low, high)
CONSTRAINTS = (
    ("TCU_EngineRequest", "EngineTorqueRef", -82.0, 334.0),     # (7)
    ("TCU_ClutchRequest", "ClutchTorqueRef", 0.0, 400.0),       # (8)
    ("TCU_MotorRequest", "MotorTorqueRequest", 0.0, 140.0),     # (9)
    ("HIL_EngineShaft", "CrankSpeed", 80.0, 500.0),             # (10)
    ("VEH_Speeds", "ClutchSpeed", 0.0, math.inf),               # (11)
)
#: EM counted as running above this torque, N·m
EM_ON_NM = 1.0
#: slip counted as zero (lock-up) below this, rad/s: one resolution step of SlipSpeed
LOCK_SLIP_RAD_S = 0.02

Frame = tuple[float, str, Mapping[str, float]]


def summarize(frames: Iterable[Frame], scenario: str, mode: str, em_on_nm: float = EM_ON_NM) -> dict:
    """One run's row of the summary (keys as in the JSON's ``runs``)."""
    t_launch = None
    theta = []
    slip_energy_kJ = 0.0
    omega_e_min = math.inf
    em_on = None
    lockup = None
    violations = 0
    limits = {}
    for msg, sig, lo, hi in CONSTRAINTS:
        limits.setdefault(msg, []).append((sig, lo, hi))
    for t, name, v in frames:
        if name == "DRV_Request" and t_launch is None and v["LaunchRequest"] >= 0.5:
            t_launch = t
        elif name == "HIL_ClutchThermal":
            theta.append(v["ClutchMaterialTemp"])
        elif name == "HIL_ClutchTorque":
            slip_energy_kJ += v["SlipPower"] * 0.01
            if t_launch is not None and lockup is None and abs(v["SlipSpeed"]) <= LOCK_SLIP_RAD_S and t > t_launch:
                lockup = t - t_launch
        elif name == "HIL_EngineShaft":
            omega_e_min = min(omega_e_min, v["CrankSpeed"])
        elif name == "INV_Status" and em_on is None and t_launch is not None and v["MotorTorqueActual"] > em_on_nm:
            em_on = t - t_launch
        for sig, lo, hi in limits.get(name, ()):
            tol = 1e-6 + (0.02 if sig != "CrankSpeed" else 0.0)
            if not (lo - tol <= v[sig] <= hi + tol):
                violations += 1
    return {
        "scenario": scenario,
        "mode": mode,
        # None when no truth frame crossed the bus (a run with the HIL frames suppressed)
        "theta_cm_initial_C": round(theta[0], 2) if theta else None,
        "theta_cm_peak_C": round(max(theta), 2) if theta else None,
        "theta_cm_rise_C": round(max(theta) - theta[0], 2) if theta else None,
        "em_on_time_s": None if em_on is None else round(em_on, 3),
        "lockup_time_s": None if lockup is None else round(lockup, 3),
        "slip_energy_kJ": round(slip_energy_kJ, 3),
        "omega_e_min_rad_s": round(omega_e_min, 2),
        "constraint_violations": violations,
    }


def compare(runs: list[dict]) -> list[dict]:
    """ICE against HEV per scenario: how much less the clutch heats with the EM."""
    out = []
    by = {(r["scenario"], r["mode"]): r for r in runs}
    for scenario in dict.fromkeys(r["scenario"] for r in runs):
        ice, hev = by.get((scenario, "ice")), by.get((scenario, "hev"))
        if ice is None or hev is None:
            continue
        rise = ice["theta_cm_rise_C"]
        out.append({
            "scenario": scenario,
            "rise_reduction_pct": round(100.0 * (rise - hev["theta_cm_rise_C"]) / rise, 1) if rise > 0 else None,
            "peak_reduction_C": round(ice["theta_cm_peak_C"] - hev["theta_cm_peak_C"], 2),
        })
    return out
