"""The trade-off [P19] closes with (issue 21 item 6): the clutch's thermal relief against the battery's state of
charge and the EM winding's temperature.

[P19]: "more complex HEV model to include also the thermal evolution of the electric motor as well as the battery
status to explore optimal trade-off between the temperatures of such components with the required thermal relief
of dry clutch system". paper-2 in HEV mode (the EM assists from the start) at every combination of a starting
state of charge and a starting winding temperature (the scenario keys ``soc_0_pct`` and ``theta_w_0_C``), and
the ICE launch as the reference; each a lockstep ``hil_bench.launch.LaunchRun`` as ``hil-launch`` runs it, every
figure its JSON summary's (off the bus): the clutch's rise and its reduction against ICE, the energy drawn from
the pack, the SOC drop, the winding's peak, the time the TCU's assist was cut by a battery or EM limit.

Prints one JSON object on stdout; ``--table`` adds the Markdown table of docs/results.md on stderr, ``--figure
FILE`` draws it (matplotlib). The same grid as a campaign: docs/campaigns/tradeoff.toml (hil-sweep). 13 launches
take about 30 s.

    python benchmarks/tradeoff.py --table > tradeoff.json
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import emit, machine  # noqa: E402

from ecu_emulators.params import load_vehicle  # noqa: E402
from ecu_emulators.scenario import get_scenario  # noqa: E402
from hil_bench.launch import LaunchRun  # noqa: E402
from tcu.params import load_tcu_params  # noqa: E402

#: issue 21 item 6's points: the default 70 %, a mid charge, the TCU's reserve floor (and 30 %, half way down its
#: taper); the coolant's 60 degC, the derating's start (150 degC), half way into it (165 degC: 70 N m available)
SOC_PCT = (70.0, 40.0, 30.0, 25.0)
THETA_W_C = (60.0, 150.0, 165.0)
KEYS = ("theta_cm_rise_C", "battery_energy_Wh", "soc_initial_pct", "soc_final_pct", "em_winding_peak_C",
        "em_assist_limited_s", "em_torque_max_Nm", "pack_voltage_min_V", "pack_current_max_A", "lockup_time_s",
        "failure")


def launch(scenario: str, mode: str, controller: str, **keys) -> dict:
    sc = dataclasses.replace(get_scenario(scenario), **keys)
    s = LaunchRun(sc, mode, load_vehicle(), load_tcu_params(), controller=controller).run()
    return {k: s[k] for k in KEYS}


def table(result: dict) -> str:
    ice = result["ice"]["theta_cm_rise_C"]
    out = [f"ICE reference: clutch rise {ice:.1f} K",
           "",
           "| SOC at the start | winding at the start | clutch rise | less than ICE | EM energy (from the pack) | "
           "SOC drop | winding peak | assist limited | EM torque max |",
           "|---|---|---|---|---|---|---|---|---|"]
    for r in result["runs"]:
        drop = r["soc_initial_pct"] - r["soc_final_pct"]
        out.append(f"| {r['soc_0_pct']:.0f} % | {r['theta_w_0_C']:.0f} °C | {r['theta_cm_rise_C']:.1f} K | "
                   f"{100 * (ice - r['theta_cm_rise_C']) / ice:.1f} % | {r['battery_energy_Wh']:.2f} Wh | "
                   f"{drop:.1f} % | {r['em_winding_peak_C']:.1f} °C | {r['em_assist_limited_s']:.2f} s | "
                   f"{r['em_torque_max_Nm']:.0f} N·m |")
    return "\n".join(out)


def figure(result: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6))
    ice = result["ice"]["theta_cm_rise_C"]
    # lines that coincide stay visible: each winding its marker size and dash
    windings = sorted({r["theta_w_0_C"] for r in result["runs"]})
    for theta_w, style, size in zip(windings, ("-", "--", ":", "-."), (9, 6, 4, 3)):
        rows = [r for r in result["runs"] if r["theta_w_0_C"] == theta_w]
        soc = [r["soc_0_pct"] for r in rows]
        for ax, key in zip(axes, ("theta_cm_rise_C", "battery_energy_Wh", "em_assist_limited_s")):
            ax.plot(soc, [r[key] for r in rows], marker="o", ls=style, ms=size, label=f"winding {theta_w:.0f} °C")
    axes[0].axhline(ice, color="tab:blue", ls="--", lw=1, label="ICE")
    for ax, title in zip(axes, ("clutch rise, K", "EM energy from the pack, Wh", "assist cut by a limit, s")):
        ax.set_xlabel("state of charge at the start, %")
        ax.set_title(title)
        ax.invert_xaxis()
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"paper-2 HEV ({result['controller'].upper()}): the clutch's relief against the battery and the EM winding")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="tradeoff", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="paper-2")
    p.add_argument("--controller", default="mpc", choices=("mpc", "pi"))
    p.add_argument("--soc", default=",".join(f"{x:g}" for x in SOC_PCT), metavar="LIST",
                   help="states of charge at the start, %%, comma-separated (default %(default)s)")
    p.add_argument("--theta-w", default=",".join(f"{x:g}" for x in THETA_W_C), metavar="LIST",
                   help="EM winding temperatures at the start, degC, comma-separated (default %(default)s)")
    p.add_argument("--table", action="store_true", help="also print the Markdown table (on stderr)")
    p.add_argument("--figure", metavar="FILE", help="draw the grid into FILE (PNG; needs matplotlib)")
    args = p.parse_args(argv)
    try:
        socs, windings = ([float(x) for x in a.split(",")] for a in (args.soc, args.theta_w))
    except ValueError:
        p.error(f"--soc, --theta-w: expected comma-separated numbers, got {args.soc!r}, {args.theta_w!r}")
    runs = []
    for soc in socs:
        for theta_w in windings:
            print(f"tradeoff: SOC {soc:g} %, winding {theta_w:g} degC ...", file=sys.stderr, flush=True)
            runs.append({"soc_0_pct": soc, "theta_w_0_C": theta_w,
                         **launch(args.scenario, "hev", args.controller, soc_0_pct=soc, theta_w_0_C=theta_w)})
    result = {"scenario": args.scenario, "controller": args.controller,
              "ice": launch(args.scenario, "ice", args.controller), "runs": runs, "machine": machine()}
    if args.figure:
        figure(result, args.figure)
    emit(result, table(result) if args.table else None)
    return 0


if __name__ == "__main__":
    sys.exit(main())
