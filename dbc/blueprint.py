"""The Rerun layout of the paper's figures 4-9, per scenario, ICE and HEV overlaid.

Shared by every program that records a launch: ``hil-launch``, ``hil-sweep``, and the separate
processes ``python -m ecu_emulators`` and ``tcu`` (each with the one run it records).

Per scenario one tab with: speeds and their set points (Figs. 4/7), the engine, clutch
and EM torques reduced to the engine shaft (Figs. 5/8), the clutch material temperature,
truth and the TCU's estimate (Figs. 6/9), and the MPC solve time. Colours follow the
paper: HEV red, ICE blue, set points black. With HEV runs, a "battery & EM" tab (issue 21) overlays
them: the pack's state of charge, voltage and current, the EM torque against its bound and what the
inverter has available, the winding temperature, and when the assist was cut by a limit.
"""
from __future__ import annotations

import rerun as rr
import rerun.blueprint as rrb

MODE_COLOURS = {"hev": (220, 40, 40), "ice": (40, 90, 220)}
SETPOINT_COLOUR = (20, 20, 20)

#: (entity under the run prefix, label, colour shade 0 = the mode colour, 1 = lighter)
SPEEDS = [("/plant/omega_e", "omega_e", 0), ("/plant/omega_c", "omega_c", 1)]
SETPOINTS = [("/tcu/omega_e_ref", "omega_e set point"), ("/tcu/omega_c_ref", "omega_c set point")]
TORQUES = [("/plant/T_e", "T_e", 0), ("/plant/T_fc", "T_fc", 1), ("/plant/T_m_engine_shaft", "T_m r2/r1", 2)]
TEMPERATURES = [("/plant/theta_cm", "theta_cm truth", 0), ("/tcu/theta_cm_hat", "theta_cm estimate", 1)]
SOLVE = [("/tcu/mpc/solve_time_us", "MPC solve time", 0)]
#: the battery & EM tab: (view title, [(entity, label, shade)]), every entity the bus's or the TCU's
BATTERY = [
    ("state of charge, %", [("/bus/BMS_Status/StateOfCharge", "SOC", 0)]),
    ("pack voltage, V", [("/bus/BMS_Status/PackVoltage", "V_pack", 0)]),
    ("pack current, A", [("/bus/INV_Status/DcCurrent", "DC current (inverter)", 0),
                         ("/bus/BMS_Status/PackCurrent", "pack current (BMS)", 1),
                         ("/bus/BMS_Status/DischargeCurrentLimit", "discharge limit (BMS)", 2)]),
    ("EM torque and its bound, N*m", [("/tcu/T_m_ref", "T_m request", 0), ("/tcu/T_m_bound", "T_m bound (TCU)", 1),
                                      ("/bus/INV_Thermal/MotorTorqueAvailable", "T_m available (inverter)", 2),
                                      ("/bus/INV_Status/MotorTorqueActual", "T_m actual", 1)]),
    ("EM winding and housing, degC", [("/bus/INV_Thermal/WindingTemp", "winding", 0),
                                      ("/bus/INV_Thermal/HousingTemp", "housing", 2)]),
    ("assist cut by a battery or EM limit", [("/tcu/em_limited", "assist limited", 0)]),
]
#: the paper's figure numbers of each scenario: speeds, torques, temperature
FIGURES = {"paper-1": (4, 5, 6), "paper-2": (7, 8, 9)}


def _shade(rgb: tuple[int, int, int], k: int) -> list[int]:
    return [min(255, int(c + (255 - c) * 0.35 * k)) for c in rgb]


def series_styles(prefix: str, mode: str) -> list[tuple[str, rr.SeriesLines]]:
    """The static line styles of one run's entities (log them once, statically)."""
    out = []
    for group in (SPEEDS, TORQUES, TEMPERATURES, SOLVE, *(series for _, series in BATTERY)):
        for path, label, k in group:
            out.append((prefix + path, rr.SeriesLines(colors=[_shade(MODE_COLOURS[mode], k)],
                                                     names=[f"{label} {mode.upper()}"])))
    for path, label in SETPOINTS:
        out.append((prefix + path, rr.SeriesLines(colors=[list(SETPOINT_COLOUR)], names=[f"{label} {mode.upper()}"],
                                                 widths=[1.0])))
    return out


def log_series_styles(rec: rr.RecordingStream | None, prefix: str, mode: str) -> None:
    """Log :func:`series_styles` of one run into ``rec`` (statically, once per run); nothing without one."""
    if rec is None:
        return
    for path, style in series_styles(prefix, mode):
        rec.log(path, style, static=True)


def launch_blueprint(runs: list[tuple[str, str]]) -> rrb.Blueprint:
    """A tab per scenario with the paper's figures; ``runs`` are (scenario, mode) pairs."""
    tabs = []
    for scenario in dict.fromkeys(s for s, _ in runs):
        modes = [m for s, m in runs if s == scenario]
        pre = [f"/{scenario}/{m}" for m in modes]
        figs = FIGURES.get(scenario)
        cite = (lambda i: f" (Fig. {figs[i]})") if figs else (lambda i: "")

        def view(name, paths):
            return rrb.TimeSeriesView(name=name, origin="/", contents=[p + q for p in pre for q in paths])
        tabs.append(rrb.Vertical(
            view(f"{scenario}: engine and clutch speeds with set points{cite(0)}", [p for p, *_ in SPEEDS + SETPOINTS]),
            view(f"{scenario}: torques reduced to the engine shaft{cite(1)}", [p for p, *_ in TORQUES]),
            view(f"{scenario}: clutch material temperature{cite(2)}", [p for p, *_ in TEMPERATURES]),
            view(f"{scenario}: MPC solve time", [p for p, *_ in SOLVE]),
            row_shares=[3, 3, 3, 1], name=scenario))
    hev = [f"/{s}/{m}" for s, m in runs if m == "hev"]
    if hev:
        tabs.append(rrb.Vertical(*(rrb.TimeSeriesView(name=f"battery & EM: {title}", origin="/",
                                                      contents=[p + q for p in hev for q, *_ in series])
                                   for title, series in BATTERY), name="battery & EM"))
    return rrb.Blueprint(rrb.Tabs(*tabs), collapse_panels=False)
