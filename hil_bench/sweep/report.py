"""A campaign's summary from its rows: distributions per scenario and mode, the paired HEV-vs-ICE
reduction, failures; as a dict (JSON), as Markdown and as PNG distribution plots.

Groups are a scenario, a controller (the TCU's Slipping-phase law) and a point of the grid.
Statistics: mean, σ (sample standard deviation, n - 1), the 5th, 50th and 95th percentiles (linear
interpolation between order statistics), min and max. The reduction is paired by sample: the ICE
and the HEV run of one sample (same draws, same grid point, same controller) give
``100 (rise_ICE - rise_HEV) / rise_ICE``, for every sample where both launched.
"""
from __future__ import annotations

import math
from collections import Counter
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

__all__ = ["stats", "paired_reductions", "campaign_summary", "markdown", "plot", "FIGURES"]

#: the distributions reported per group and mode: (row column, label, unit)
FIGURES = (("theta_cm_rise_C", "rise", "K"), ("lockup_time_s", "lock-up", "s"),
           ("observer_error_max_K", "observer error max", "K"))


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


def paired_reductions(rows: Iterable[dict]) -> list[float]:
    """The HEV-vs-ICE reduction of the rise, %, of every sample among ``rows`` (one group) where both
    modes launched, in sample order."""
    by_sample: dict = {}
    for r in rows:
        if _launched(r) and r.get("theta_cm_rise_C") is not None:
            by_sample.setdefault(r["sample"], {})[r["mode"]] = r["theta_cm_rise_C"]
    return [100.0 * (m["ice"] - m["hev"]) / m["ice"] for m in by_sample.values()
            if "ice" in m and "hev" in m and m["ice"] > 0]


def _group(row: dict, grid: Sequence[str]) -> tuple:
    return (row["scenario"], row.get("controller"), *(row.get(f"param.{g}") for g in grid))


def campaign_summary(rows: Sequence[dict], grid: Sequence[str] = ()) -> list[dict]:
    """One entry per scenario, controller and grid point: per mode the figures' statistics and the failures by
    status, and the paired HEV-vs-ICE reduction of the rise (``rise_reduction_pct``)."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault(_group(r, grid), []).append(r)
    out = []
    for g, members in groups.items():
        entry: dict = {"scenario": g[0], "controller": g[1], "grid": dict(zip(grid, g[2:])), "modes": {}}
        for mode in dict.fromkeys(r["mode"] for r in members):
            mine = [r for r in members if r["mode"] == mode]
            ran = [r for r in mine if _launched(r)]
            statuses = dict(sorted(Counter(r["status"] for r in mine).items()))
            entry["modes"][mode] = {"runs": len(mine), "statuses": statuses,
                                    **{col: stats(r.get(col) for r in ran) for col, _, _ in FIGURES}}
        if "ice" in entry["modes"] and "hev" in entry["modes"]:
            entry["rise_reduction_pct"] = stats(paired_reductions(members))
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
    return "\n".join(out) + "\n"


def plot(rows: Sequence[dict], summary: Sequence[dict], path: str | Path, grid: Sequence[str] = ()) -> None:
    """Distribution plots, one column per group: the rise per mode (top), the paired reduction (bottom).

    :raises ImportError: when matplotlib is missing.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..blueprint import MODE_COLOURS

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
