"""The paper's figures 4-9 as PNG files, from the frames of a bench run (``hil-launch --figures DIR``).

Per scenario three figures, ICE and HEV overlaid as in [P19] (HEV red, ICE blue, set points and the
EM torque black):

* speeds (Figs. 4/7): ω_e and ω_c as the plant reports them (``HIL_EngineShaft.CrankSpeed``,
  ``VEH_Speeds.ClutchSpeed``) and the set points of parameters.md §3 (the TCU's file);
* torques reduced to the engine shaft (Figs. 5/8): the engine's actual torque
  (``ECM_Status.EngineTorqueActual``), the transmitted clutch torque (``HIL_ClutchTorque.ClutchTorqueTrue``)
  and the EM's (``INV_Status.MotorTorqueActual``) times r₂/r₁ of the vehicle;
* clutch material temperature (Figs. 6/9): the truth (``HIL_ClutchThermal``) and the TCU's estimate
  (``TCU_Status.ClutchTempEstimate``, dashed).

A stop-and-go cycle (issue 22, :func:`write_cycle_figures`) gets one figure over the whole cycle, ICE and HEV
overlaid: θ_cm (truth and the TCU's estimate), the pack's SOC (``BMS_Status.StateOfCharge``) and the EM winding
(``INV_Thermal.WindingTemp``), in seconds from the start of the run.

Times are seconds after the driver's launch request. matplotlib is an optional dependency
(``pip install -e '.[figures]'``): :func:`missing` says whether it is there before a run starts.
"""
from __future__ import annotations

from pathlib import Path
from typing import Iterable, Mapping

import numpy as np

from tcu.control.setpoints import setpoints
from tcu.params import SetpointParams

__all__ = ["missing", "write_figures", "write_cycle_figures", "FIGURES", "HEV_COLOUR", "ICE_COLOUR", "BLACK"]

#: [P19]'s colours: HEV red, ICE blue, set points (and the EM torque) black
HEV_COLOUR, ICE_COLOUR, BLACK = "#d62828", "#1d4ed8", "#111111"
COLOURS = {"hev": HEV_COLOUR, "ice": ICE_COLOUR}
#: the paper's figure numbers per scenario: speeds, torques, temperature
FIGURES = {"paper-1": (4, 5, 6), "paper-2": (7, 8, 9)}
_KINDS = ("speeds", "torques", "temperature")
#: the span after the launch request that is drawn, s
T_SPAN = (-0.1, 3.5)


def missing() -> str | None:
    """None when matplotlib can be imported, else what to install."""
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return "--figures needs matplotlib: pip install -e '.[figures]' (or pip install matplotlib)"
    return None


def _series(frames, message: str, signal: str, t0: float) -> tuple[np.ndarray, np.ndarray]:
    pts = [(t - t0, v[signal]) for t, name, v in frames if name == message]
    if not pts:
        return np.zeros(0), np.zeros(0)
    t, x = zip(*pts)
    return np.asarray(t), np.asarray(x)


def _launch_time(frames) -> float:
    for t, name, v in frames:
        if name == "DRV_Request" and v["LaunchRequest"] >= 0.5:
            return t
    return 0.0


def _names(scenario: str) -> list[str]:
    nums = FIGURES.get(scenario)
    return [f"fig{n}-{scenario}-{k}.png" for n, k in zip(nums, _KINDS)] if nums else \
        [f"{scenario}-{k}.png" for k in _KINDS]


def write_figures(runs: Mapping[tuple[str, str], Iterable], out_dir: str | Path, setpoint_params: SetpointParams,
                  r2_over_r1: float) -> list[Path]:
    """Write three PNGs per scenario into ``out_dir`` (created if missing); return their paths.

    :param runs: ``{(scenario, mode): frames}``, the frames ``(t, message, signals)`` a bus logger saw
        (:attr:`hil_bench.launch.LaunchRun.frames`); modes ``'ice'`` and/or ``'hev'``.
    :param setpoint_params: the set points the TCU used (its parameter file).
    :param r2_over_r1: r₂/r₁ of the vehicle: the EM torque reduced to the engine shaft.
    :raises ImportError: matplotlib is missing (check :func:`missing` first).
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for scenario in dict.fromkeys(s for s, _ in runs):
        modes = [m for m in ("ice", "hev") if (scenario, m) in runs]
        data = {}
        for m in modes:
            fr = runs[(scenario, m)]
            t0 = _launch_time(fr)
            data[m] = {k: _series(fr, *sig, t0) for k, sig in {
                "we": ("HIL_EngineShaft", "CrankSpeed"), "wc": ("VEH_Speeds", "ClutchSpeed"),
                "Te": ("ECM_Status", "EngineTorqueActual"), "Tfc": ("HIL_ClutchTorque", "ClutchTorqueTrue"),
                "Tm": ("INV_Status", "MotorTorqueActual"), "th": ("HIL_ClutchThermal", "ClutchMaterialTemp"),
                "th_hat": ("TCU_Status", "ClutchTempEstimate")}.items()}
        names = _names(scenario)
        nums = FIGURES.get(scenario)
        title = (lambda i: f"{scenario}: Fig. {nums[i]} of [P19] reproduced") if nums else (lambda i: scenario)
        ts = np.linspace(T_SPAN[0], T_SPAN[1], 721)
        we_ref, wc_ref = setpoints(ts, setpoint_params)
        # each figure: its lines as (t, x, colour, line style, width, label)
        speeds = [(ts, we_ref, BLACK, "--", 1.0, "ω_e set point"), (ts, wc_ref, BLACK, ":", 1.0, "ω_c set point")]
        torques, temps = [], []
        for m in modes:
            d, c, M = data[m], COLOURS[m], m.upper()
            speeds += [(*d["we"], c, "-", 1.6, f"ω_e {M}"), (*d["wc"], c, "-.", 1.6, f"ω_c {M}")]
            torques += [(*d["Te"], c, "-", 1.6, f"T_e {M}"), (*d["Tfc"], c, "-.", 1.6, f"T_fc {M}")]
            temps += [(*d["th"], c, "-", 1.6, f"θ_cm {M} (truth)"), (*d["th_hat"], c, "--", 1.2, f"θ_cm {M} (TCU estimate)")]
        if "hev" in data:
            t, tm = data["hev"]["Tm"]
            torques.append((t, tm * r2_over_r1, BLACK, "-", 1.6, "T_m r₂/r₁ (HEV)"))
        temps.append((np.array(T_SPAN), np.array([200.0, 200.0]), BLACK, ":", 0.8, "θ_on = 200 °C"))
        for i, (lines, ylabel, what) in enumerate((
                (speeds, "angular speed [rad/s]", "engine and clutch speeds"),
                (torques, "torque at the engine shaft [N·m]", "engine, clutch and EM torques"),
                (temps, "clutch material temperature [°C]", "clutch material temperature"))):
            written.append(_figure(plt, out / names[i], lines, ylabel, f"{title(i)}: {what}"))
    return written


def _figure(plt, path: Path, lines, ylabel: str, title: str) -> Path:
    """One figure of ``lines`` ``(t, x, colour, line style, width, label)`` written to ``path``."""
    fig, ax = plt.subplots(figsize=(7.0, 4.2), dpi=110)
    for t, x, colour, style, width, label in lines:
        ax.plot(t, x, color=colour, ls=style, lw=width, label=label)
    ax.set_xlim(*T_SPAN)
    ax.set_xlabel("time after the launch request [s]")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(True, lw=0.4, alpha=0.5)
    ax.legend(fontsize=7, loc="best", ncol=2)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def write_cycle_figures(runs: Mapping[tuple[str, str], Iterable], out_dir: str | Path) -> list[Path]:
    """One PNG per stop-and-go scenario, ``<scenario>-cycle.png`` in ``out_dir`` (created if missing): θ_cm, SOC and
    the winding over the cycle, ICE and HEV overlaid; return the paths.

    :param runs: ``{(scenario, mode): frames}`` of cycles (:attr:`hil_bench.launch.LaunchRun.frames`).
    :raises ImportError: matplotlib is missing (check :func:`missing` first).
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    panels = ((("HIL_ClutchThermal", "ClutchMaterialTemp", "-", "truth"),
               ("TCU_Status", "ClutchTempEstimate", "--", "TCU estimate")), "θ_cm [°C]"), \
        ((("BMS_Status", "StateOfCharge", "-", ""),), "SOC [%]"), \
        ((("INV_Thermal", "WindingTemp", "-", ""),), "EM winding [°C]")
    for scenario in dict.fromkeys(s for s, _ in runs):
        fig, axes = plt.subplots(3, 1, figsize=(8.0, 7.5), dpi=110, sharex=True)
        for ax, (signals, ylabel) in zip(axes, panels):
            for m in ("ice", "hev"):
                if (scenario, m) not in runs:
                    continue
                for message, signal, style, what in signals:
                    t, x = _series(runs[(scenario, m)], message, signal, 0.0)
                    ax.plot(t, x, color=COLOURS[m], ls=style, lw=1.0 if style == "-" else 0.8,
                            label=f"{m.upper()} {what}".strip())
            ax.set_ylabel(ylabel)
            ax.grid(True, lw=0.4, alpha=0.5)
            ax.legend(fontsize=7, loc="best", ncol=2)
        axes[0].axhline(200.0, color=BLACK, ls=":", lw=0.8)
        axes[-1].set_xlabel("time from the start of the cycle [s]")
        axes[0].set_title(f"{scenario}: clutch, battery and EM over the cycle", fontsize=10)
        fig.tight_layout()
        path = out / f"{scenario}-cycle.png"
        fig.savefig(path)
        plt.close(fig)
        written.append(path)
    return written
