"""A campaign's summary from its rows: distributions per scenario and mode, the paired HEV-vs-ICE
reduction, failures; as a dict (JSON), as Markdown and as PNG distribution plots.

Groups are a scenario, a controller (the TCU's Slipping-phase law) and a point of the grid.
Statistics: mean, σ (sample standard deviation, n - 1), the 5th, 50th and 95th percentiles (linear
interpolation between order statistics), min and max. The reduction is paired by sample: the ICE
and the HEV run of one sample (same draws, same grid point, same controller) give
``100 (rise_ICE - rise_HEV) / rise_ICE``, for every sample where both launched. A group of stop-and-go cycles
(issue 22) also gets the cycle's figures and the HEV's advantage, ICE - HEV of the same sample (:func:`hev_advantage`).
"""
from __future__ import annotations

import math
from collections import Counter
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

__all__ = ["stats", "paired", "paired_reductions", "hev_advantage", "campaign_summary", "CYCLE_FIGURES",
           "CYCLE_ADVANTAGE", "markdown", "plot", "FIGURES", "envelope_summary",
           "envelope_markdown", "envelope_plot"]

#: the distributions reported per group and mode: (row column, label, unit)
FIGURES = (("theta_cm_rise_C", "rise", "K"), ("lockup_time_s", "lock-up", "s"),
           ("observer_error_max_K", "observer error max", "K"))
#: a stop-and-go cycle's figures (issue 22, :func:`dbc.summary.cycle_summary`), per group and mode: (row column,
#: label, unit); a group of cycles reports them and the HEV's advantage of :data:`CYCLE_ADVANTAGE`
CYCLE_FIGURES = (("theta_cm_last_peak_C", "last peak", "°C"), ("theta_cm_peak_C", "max peak", "°C"),
                 ("theta_cm_rise_mean_C", "mean rise", "K"), ("launches_warned", "launches warned", "-"),
                 ("overheat_warning_launch", "first warned", "-"), ("soc_final_pct", "SOC end", "%"),
                 ("regen_energy_Wh", "regen", "Wh"), ("assist_energy_Wh", "assist", "Wh"),
                 ("em_winding_peak_C", "winding peak", "°C"), ("duration_s", "duration", "s"))
#: the cycle figures whose ICE - HEV difference (:func:`hev_advantage`) a group of cycles reports, K
CYCLE_ADVANTAGE = ("theta_cm_last_peak_C", "theta_cm_peak_C", "theta_cm_rise_mean_C")


def stats(values: Iterable[float | None]) -> dict[str, float | int | None]:
    """n, mean, std, p5, p50, p95, min, max of the values that are not None."""
    a = np.asarray([v for v in values if v is not None], float)
    if a.size == 0:
        return {"n": 0}
    p5, p50, p95 = np.percentile(a, [5, 50, 95])
    r = lambda x: round(float(x), 4)
    return {"n": int(a.size), "mean": r(a.mean()), "std": r(a.std(ddof=1)) if a.size > 1 else None,
            "p5": r(p5), "p50": r(p50), "p95": r(p95), "min": r(a.min()), "max": r(a.max())}


def _launched(row: dict) -> bool:
    return row["status"] not in ("error", "worker_lost")


def paired(rows: Iterable[dict], column: str) -> list[tuple[float, float]]:
    """(ICE, HEV) of ``column`` for every sample among ``rows`` (one group: the same point of the grid and
    controller) where both modes launched and have it, in sample order."""
    by_sample: dict = {}
    for r in rows:
        if _launched(r) and r.get(column) is not None:
            by_sample.setdefault(r["sample"], {})[r["mode"]] = r[column]
    return [(m["ice"], m["hev"]) for m in by_sample.values() if "ice" in m and "hev" in m]


def paired_reductions(rows: Iterable[dict]) -> list[float]:
    """The HEV-vs-ICE reduction of the rise, %, of every sample among ``rows`` (one group) where both
    modes launched, in sample order."""
    return [100.0 * (ice - hev) / ice for ice, hev in paired(rows, "theta_cm_rise_C") if ice > 0]


def hev_advantage(rows: Iterable[dict], column: str) -> list[float]:
    """What the HEV saves of ``column``, ICE minus HEV of the same sample, for every sample among ``rows``
    (one group) where both modes launched (K for a temperature: how much cooler the HEV's clutch is)."""
    return [round(ice - hev, 4) for ice, hev in paired(rows, column)]


def _group(row: dict, grid: Sequence[str]) -> tuple:
    return (row["scenario"], row.get("controller"), *(row.get(f"param.{g}") for g in grid))


def campaign_summary(rows: Sequence[dict], grid: Sequence[str] = ()) -> list[dict]:
    """One entry per scenario, controller and grid point: per mode the figures' statistics and the failures by
    status, and the paired HEV-vs-ICE reduction of the rise (``rise_reduction_pct``). A group of stop-and-go
    cycles adds per mode ``cycle`` (the statistics of :data:`CYCLE_FIGURES`) and ``hev_advantage_K`` (of each of
    :data:`CYCLE_ADVANTAGE`, ICE - HEV paired by sample)."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault(_group(r, grid), []).append(r)
    out = []
    for g, members in groups.items():
        entry: dict = {"scenario": g[0], "controller": g[1], "grid": dict(zip(grid, g[2:])), "modes": {}}
        # stop-and-go cycles (a file of several scenarios gives every row every column: None where not a cycle)
        cycles = any(r.get("launches_finished") is not None for r in members)
        for mode in dict.fromkeys(r["mode"] for r in members):
            mine = [r for r in members if r["mode"] == mode]
            ran = [r for r in mine if _launched(r)]
            statuses = dict(sorted(Counter(r["status"] for r in mine).items()))
            entry["modes"][mode] = {"runs": len(mine), "statuses": statuses,
                                    **{col: stats(r.get(col) for r in ran) for col, _, _ in FIGURES}}
            if cycles:
                entry["modes"][mode]["cycle"] = {col: stats(r.get(col) for r in ran) for col, _, _ in CYCLE_FIGURES}
        if "ice" in entry["modes"] and "hev" in entry["modes"]:
            entry["rise_reduction_pct"] = stats(paired_reductions(members))
            if cycles:
                entry["hev_advantage_K"] = {col: stats(hev_advantage(members, col)) for col in CYCLE_ADVANTAGE}
        out.append(entry)
    return out


def _f(x, spec: str = ".2f") -> str:
    return "-" if x is None else format(x, spec)


def _name(entry: dict) -> str:
    grid = ", ".join(f"{k} = {v:g}" for k, v in entry["grid"].items())
    return f"{entry['scenario']} {entry['controller']}" + (f" ({grid})" if grid else "")


def markdown(summary: Sequence[dict], title: str = "Campaign summary") -> str:
    """The summary as Markdown tables (what ``hil-sweep`` prints and writes beside the Parquet file)."""
    out = [f"## {title}", "", "Temperature rise of the clutch material (plant truth), lock-up time after the "
           "launch request, and the largest |TCU estimate - truth| of the thermal observer, over the runs that "
           "launched (not those with status error or worker_lost).", "",
           "| scenario, controller | mode | runs | statuses | rise mean K | σ | p5 | p50 | p95 "
           "| lock-up mean s | σ | p95 "
           "| observer err max mean K | p95 |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for e in summary:
        for mode, m in e["modes"].items():
            rise, lock, obs = (m[c] for c, _, _ in FIGURES)
            statuses = ", ".join(f"{k} {v}" for k, v in m["statuses"].items())
            out.append(f"| {_name(e)} | {mode} | {m['runs']} | {statuses} | {_f(rise.get('mean'))} | "
                       f"{_f(rise.get('std'))} | {_f(rise.get('p5'))} | {_f(rise.get('p50'))} | "
                       f"{_f(rise.get('p95'))} | "
                       f"{_f(lock.get('mean'), '.3f')} | {_f(lock.get('std'), '.3f')} | {_f(lock.get('p95'), '.3f')} | "
                       f"{_f(obs.get('mean'))} | {_f(obs.get('p95'))} |")
    paired = [e for e in summary if "rise_reduction_pct" in e]
    if paired:
        out += ["", "HEV-vs-ICE reduction of the rise, paired by sample: 100 (rise ICE - rise HEV) / rise ICE, %.", "",
                "| scenario, controller | pairs | mean % | σ | p5 | p50 | p95 | min | max |",
                "|---|---|---|---|---|---|---|---|---|"]
        for e in paired:
            s = e["rise_reduction_pct"]
            out.append(f"| {_name(e)} | {s['n']} | {_f(s.get('mean'))} | {_f(s.get('std'))} | {_f(s.get('p5'))} | "
                       f"{_f(s.get('p50'))} | {_f(s.get('p95'))} | {_f(s.get('min'))} | {_f(s.get('max'))} |")
    cycles = [e for e in summary if any("cycle" in m for m in e["modes"].values())]
    if cycles:
        out += ["", cycle_markdown(cycles)]
    return "\n".join(out) + "\n"


def cycle_markdown(summary: Sequence[dict]) -> str:
    """The stop-and-go cycles of a campaign (issue 22) as one Markdown table, a row per group: each figure of
    :data:`CYCLE_FIGURES` ICE / HEV (the mean over the group's samples) and after each of :data:`CYCLE_ADVANTAGE`
    the HEV's advantage, ICE - HEV paired by sample."""
    def cell(e: dict, col: str, spec: str) -> str:
        means = [e["modes"].get(m, {}).get("cycle", {}).get(col, {}).get("mean") for m in ("ice", "hev")]
        never = col == "overheat_warning_launch"  # None: no launch warned
        return " / ".join(("never" if never else "-") if x is None else format(x, spec) for x in means)

    spec = {"launches_warned": ".0f", "overheat_warning_launch": ".0f"}
    head = ["scenario, controller", "runs", "statuses"]
    for col, label, unit in CYCLE_FIGURES:
        head.append(f"{label} ICE / HEV{'' if unit == '-' else ' ' + unit}")
        if col in CYCLE_ADVANTAGE:
            head.append("ICE - HEV K")
    out = ["Stop-and-go cycles: each run's figures (cycle_summary), ICE / HEV, the mean over the group's samples; "
           "ICE - HEV: the HEV's advantage, paired by sample (mean).", "",
           "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for e in summary:
        runs = " / ".join(str(e["modes"].get(m, {}).get("runs", 0)) for m in ("ice", "hev"))
        statuses = "; ".join(f"{m} " + ", ".join(f"{k} {v}" for k, v in mm["statuses"].items())
                             for m, mm in e["modes"].items())
        cells = [_name(e), runs, statuses]
        for col, _, _ in CYCLE_FIGURES:
            cells.append(cell(e, col, spec.get(col, ".1f" if col != "regen_energy_Wh" else ".2f")))
            if col in CYCLE_ADVANTAGE:
                adv = e.get("hev_advantage_K", {}).get(col, {}).get("mean")
                cells.append(_f(None if adv is None else round(adv, 1) + 0.0, ".1f"))  # no "-0.0"
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def plot(rows: Sequence[dict], summary: Sequence[dict], path: str | Path, grid: Sequence[str] = ()) -> None:
    """Distribution plots, one column per group: the rise per mode (top), the paired reduction (bottom).

    :raises ImportError: when matplotlib is missing.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dbc.blueprint import MODE_COLOURS

    n = len(summary)
    paired = any("rise_reduction_pct" in e for e in summary)
    fig, axes = plt.subplots(2 if paired else 1, n, figsize=(4.2 * n, 6.4 if paired else 3.4), squeeze=False)
    for j, e in enumerate(summary):
        members = [r for r in rows if _group(r, grid) == (e["scenario"], e["controller"], *e["grid"].values())]
        ax = axes[0][j]
        for mode in e["modes"]:
            rise = [r["theta_cm_rise_C"] for r in members if r["mode"] == mode and r.get("theta_cm_rise_C") is not None]
            if rise:
                ax.hist(rise, bins=max(5, min(40, int(math.sqrt(len(rise))) * 2)), alpha=0.6,
                        color=[c / 255 for c in MODE_COLOURS.get(mode, (90, 90, 90))],
                        label=f"{mode.upper()} (n={len(rise)})")
        ax.set_title(_name(e), fontsize=10)
        ax.set_xlabel("clutch material temperature rise, K")
        ax.set_ylabel("runs")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
        if paired:
            ax = axes[1][j]
            s = e.get("rise_reduction_pct", {"n": 0})
            if s["n"]:
                red = paired_reductions(members)
                ax.hist(red, bins=max(5, min(40, int(math.sqrt(len(red))) * 2)), color="0.35")
                for q, style in (("p5", ":"), ("p50", "-"), ("p95", ":")):
                    ax.axvline(s[q], color="k", linestyle=style, linewidth=1)
                ax.set_title(f"HEV vs ICE: {s['mean']:.1f} % ± {_f(s.get('std'), '.1f')} (p5 {s['p5']:.1f}, "
                             f"p95 {s['p95']:.1f})", fontsize=9)
            ax.set_xlabel("rise reduction HEV vs ICE, paired by sample, %")
            ax.set_ylabel("samples")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# --- the envelope campaign (issue 20) ------------------------------------------------------------------

#: the regions of the HEV saving's table: (label, low, high) of the clutch's temperature at the launch and
#: of the slope; the bounds split the envelope's ranges (20-240 degC, 0-15 deg) in three
THETA_BANDS = (("20-100 degC", -math.inf, 100.0), ("100-170 degC", 100.0, 170.0), ("170-240 degC", 170.0, math.inf))
SLOPE_BANDS = (("0-5 deg", -math.inf, 5.0), ("5-10 deg", 5.0, 10.0), ("10-15 deg", 10.0, math.inf))
#: the comfort limits of issue 20 item 4
JERK_MAX_M_S3, LURCH_MAX_M_S2 = 10.0, 0.1
OMEGA_E_MIN_RAD_S = 80.0


def envelope_summary(rows: Sequence[dict]) -> dict:
    """What the envelope campaign must show, per controller and mode: false SafeStates (a healthy car: no fault
    was injected, so every SafeState is false), launches without lock-up, stalls (ω_e below the no-kill 80 rad/s),
    runs with a constraint violated, the comfort at lock-up and the observer's error before adaptation (the
    first launch, ``first.*``) and after (the last); and the HEV saving by region (θ_0 × slope)."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r.get("controller"), r["mode"]), []).append(r)
    out: dict = {"groups": [], "saving_by_region": []}
    for (ctl, mode), mine in groups.items():
        ran = [r for r in mine if _launched(r)]
        first = lambda r, k: r.get(f"first.{k}", r.get(k))  # noqa: E731 - a one-launch campaign has no first.*
        out["groups"].append({
            "controller": ctl, "mode": mode, "runs": len(mine), "launched": len(ran),
            "false_safe_states": sum(1 for r in ran if r.get("safe_state_cause") or first(r, "safe_state_cause")),
            "no_lockup": sum(1 for r in ran if r.get("lockup_time_s") is None or first(r, "lockup_time_s") is None),
            "stalls": sum(1 for r in ran if min(r["omega_e_min_rad_s"], first(r, "omega_e_min_rad_s"))
                          < OMEGA_E_MIN_RAD_S),
            "constraint_violated": sum(1 for r in ran if r["constraint_violations"]
                                       or first(r, "constraint_violations")),
            "lockup_s": stats(x for r in ran for x in (r.get("lockup_time_s"), first(r, "lockup_time_s"))),
            "jerk_m_s3": stats(x for r in ran for x in (r.get("lockup_jerk_m_s3"), first(r, "lockup_jerk_m_s3"))),
            "lurch_m_s2": stats(x for r in ran for x in (r.get("lurch_m_s2"), first(r, "lurch_m_s2"))),
            # steps whose QP was not solved (iteration limit or failure), both launches; None: rows without it
            "mpc_not_solved": (sum(int(r.get("mpc_not_solved") or 0) + int(first(r, "mpc_not_solved") or 0)
                                   for r in ran) if any("mpc_not_solved" in r for r in ran) else None),
            "observer_error_before_K": stats(first(r, "observer_error_max_K") for r in ran),
            "observer_error_after_K": stats(r.get("observer_error_max_K") for r in ran),
        })
    for ctl in dict.fromkeys(r.get("controller") for r in rows):
        mine = [r for r in rows if r.get("controller") == ctl]
        for tl, t0, t1 in THETA_BANDS:
            for sl, s0, s1 in SLOPE_BANDS:
                region = [r for r in mine if t0 <= r["param.theta_0_C"] < t1 and s0 <= r["param.slope_deg"] < s1]
                out["saving_by_region"].append({"controller": ctl, "theta_0": tl, "slope": sl,
                                                "reduction_pct": stats(paired_reductions(region))})
    return out


def envelope_markdown(env: dict) -> str:
    """The envelope summary as Markdown: the failures and comfort table, the saving by region."""
    out = ["", "### Over the envelope", "",
           "Every car is healthy (no fault injected): a SafeState is a false one. Counts over the runs that launched, "
           "each launch of a run counted (before and after adaptation); jerk within ±0.1 s of lock-up, lurch the "
           "slip deceleration of the last 50 ms; the observer's largest |estimate - truth| before adaptation (the "
           "first launch) and after (the last).", "",
           "| controller | mode | runs | false SafeStates | no lock-up | ω_e < 80 rad/s | constraint violated "
           "| QP steps not solved | lock-up p50 / p95 / max s | jerk p50 / p95 / max m/s³ | lurch p50 / p95 / max m/s² "
           "| observer error before p50 / p95 / max K | after p50 / p95 / max K |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    three = lambda s: f"{_f(s.get('p50'))} / {_f(s.get('p95'))} / {_f(s.get('max'))}"  # noqa: E731
    for g in env["groups"]:
        out.append(f"| {g['controller']} | {g['mode']} | {g['runs']} | {g['false_safe_states']} | {g['no_lockup']} | "
                   f"{g['stalls']} | {g['constraint_violated']} | {_f(g['mpc_not_solved'], 'd')} | "
                   f"{three(g['lockup_s'])} | {three(g['jerk_m_s3'])} | "
                   f"{_f(g['lurch_m_s2'].get('p50'), '.3f')} / {_f(g['lurch_m_s2'].get('p95'), '.3f')} / "
                   f"{_f(g['lurch_m_s2'].get('max'), '.3f')} | {three(g['observer_error_before_K'])} | "
                   f"{three(g['observer_error_after_K'])} |")
    ctls = list(dict.fromkeys(e["controller"] for e in env["saving_by_region"]))
    out += ["", "HEV-vs-ICE reduction of the rise by region (clutch temperature at the launch × slope), paired by "
            "car: mean % (pairs).", "",
            "| controller | θ_0 | " + " | ".join(s for s, _, _ in SLOPE_BANDS) + " |",
            "|---|---|" + "---|" * len(SLOPE_BANDS)]
    for ctl in ctls:
        for tl, _, _ in THETA_BANDS:
            cells = [e["reduction_pct"] for e in env["saving_by_region"] if e["controller"] == ctl and e["theta_0"] == tl]
            out.append(f"| {ctl} | {tl} | " + " | ".join(f"{_f(c.get('mean'), '.1f')} ({c['n']})" for c in cells) + " |")
    return "\n".join(out) + "\n"


def envelope_plot(rows: Sequence[dict], path: str | Path) -> None:
    """The envelope campaign's figure: the HEV saving against the clutch's temperature at the launch (colour:
    the slope), and the lurch and jerk at lock-up against their limits, per controller.

    :raises ImportError: when matplotlib is missing.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ctls = list(dict.fromkeys(r.get("controller") for r in rows))
    fig, axes = plt.subplots(len(ctls), 3, figsize=(13.5, 3.6 * len(ctls)), squeeze=False)
    for i, ctl in enumerate(ctls):
        mine = [r for r in rows if r.get("controller") == ctl and _launched(r)]
        by: dict = {}
        for r in mine:
            by.setdefault(r["sample"], {})[r["mode"]] = r
        pairs = [(p["ice"], p["hev"]) for p in by.values() if "ice" in p and "hev" in p
                 and (p["ice"].get("theta_cm_rise_C") or 0) > 0 and p["hev"].get("theta_cm_rise_C") is not None]
        ax = axes[i][0]
        sc = ax.scatter([a["param.theta_0_C"] for a, _ in pairs],
                        [100 * (a["theta_cm_rise_C"] - b["theta_cm_rise_C"]) / a["theta_cm_rise_C"] for a, b in pairs],
                        c=[a["param.slope_deg"] for a, _ in pairs], cmap="viridis", s=10)
        fig.colorbar(sc, ax=ax, label="slope, deg")
        ax.axvline(200.0, color="0.5", linestyle=":", linewidth=1)
        ax.set_xlabel("clutch temperature at the launch, degC")
        ax.set_ylabel("HEV saving of the rise, %")
        ax.set_title(f"{ctl}: HEV vs ICE, paired by car", fontsize=10)
        for ax, col, lim, label in ((axes[i][1], "lurch_m_s2", LURCH_MAX_M_S2, "lurch at lock-up, m/s²"),
                                    (axes[i][2], "lockup_jerk_m_s3", JERK_MAX_M_S3, "jerk at lock-up, m/s³")):
            vals = [r[col] for r in mine if r.get(col) is not None]
            if vals:
                ax.hist(vals, bins=30, color="0.35")
            ax.axvline(lim, color="r", linewidth=1, label=f"limit {lim:g}")
            ax.set_xlabel(label)
            ax.set_ylabel("runs")
            ax.legend(fontsize=8)
            ax.set_title(f"{ctl}, ICE and HEV", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
