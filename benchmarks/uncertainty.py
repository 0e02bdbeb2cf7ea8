"""Parameter uncertainty: the HEV-vs-ICE reductions of [P19]'s two scenarios over samples of the
plant's thermal parameters (issue 13, item 5).

Each sample draws every α of eq. (5) that has a ``sigma`` in the vehicle file
(:func:`ecu_emulators.params.load_sigmas`) from a normal distribution around its value (truncated at
10 % of the value: an α stays positive), independently, with a seeded generator. The plant's truth
takes the sample; the TCU keeps its nominal observer (``tcu/data/tcu.toml``). The observer sees only
the speeds and its own torque reference, not the clutch's temperature, so the EM switches on at the
same estimate whatever the truth: the sample moves the true rises, the observer's error (its RMS
against the truth is reported) and, barely, the friction and the cushion spring. Each sample runs both
scenarios in both modes (``hil_bench.launch.LaunchRun``, the defaults of ``hil-launch``), paired:
ICE and HEV see the same sample.

Prints one JSON object on stdout (every sample's figures, and per scenario mean, σ, min and max);
``--table`` adds the table of docs/results.md ("Parameter uncertainty") on stderr. 20 samples take about 30 s.

    python benchmarks/uncertainty.py --table > uncertainty.json
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import emit, format_table, machine  # noqa: E402

from dbc.summary import compare  # noqa: E402
from ecu_emulators.params import load_sigmas, load_vehicle  # noqa: E402
from ecu_emulators.scenario import get_scenario  # noqa: E402
from hil_bench.launch import LaunchRun  # noqa: E402
from tcu.params import load_tcu_params  # noqa: E402

SCENARIOS = ("paper-1", "paper-2")
#: [P19]'s figures and issue 13's bands, for the table
TARGETS = {"paper-1": "20 +- 3 %, peak 7 +- 1.5 K", "paper-2": "45 +- 3 %"}


def draw(rng: np.random.Generator, thermal, sigmas: dict[str, float]):
    """One sample of the thermal parameters: each α with a sigma ~ N(value, sigma), kept >= 10 % of it."""
    changes = {}
    for name, sigma in sigmas.items():
        v = getattr(thermal, name)
        changes[name] = max(0.1 * v, float(rng.normal(v, sigma)))
    return dataclasses.replace(thermal, **changes)


def observer_rms(frames) -> float:
    """RMS of the TCU's estimate (``TCU_Status``) against the truth (``HIL_ClutchThermal``), K."""
    est = [(t, v["ClutchTempEstimate"]) for t, n, v in frames if n == "TCU_Status"]
    tru = [(t, v["ClutchMaterialTemp"]) for t, n, v in frames if n == "HIL_ClutchThermal"]
    te, xe = np.array(est).T
    tt, xt = np.array(tru).T
    return float(np.sqrt(np.mean((np.interp(tt, te, xe) - xt) ** 2)))


def run_sample(vehicle, tcu) -> dict:
    """Both scenarios in both modes: per scenario the ICE and HEV rises and the comparison."""
    out = {}
    for s in SCENARIOS:
        launches = {m: LaunchRun(get_scenario(s), m, vehicle, tcu) for m in ("ice", "hev")}
        runs = {m: r.run() for m, r in launches.items()}
        (cmp,) = compare([runs["ice"], runs["hev"]])
        out[s] = {"rise_ice_K": runs["ice"]["theta_cm_rise_C"], "rise_hev_K": runs["hev"]["theta_cm_rise_C"],
                  "rise_reduction_pct": cmp["rise_reduction_pct"], "peak_reduction_K": cmp["peak_reduction_C"],
                  "em_on_time_s": runs["hev"]["em_on_time_s"],
                  "lurch_max_m_s2": max(r["lurch_m_s2"] for r in runs.values()),
                  "observer_rms_max_K": round(max(observer_rms(r.frames) for r in launches.values()), 2),
                  "violations": sum(r["constraint_violations"] for r in runs.values())}
    return out


def stats(x) -> dict:
    a = np.asarray([v for v in x if v is not None], float)
    r = lambda v: round(float(v), 2)
    return {"mean": r(a.mean()), "std": r(a.std(ddof=1)) if a.size > 1 else 0.0, "min": r(a.min()), "max": r(a.max()),
            "n": int(a.size)}


def _table(result: dict) -> str:
    rows = []
    for s in SCENARIOS:
        st = result["scenarios"][s]
        for key, label in (("rise_ice_K", "ICE rise, K"), ("rise_hev_K", "HEV rise, K"),
                           ("rise_reduction_pct", "HEV vs ICE, % less rise"),
                           ("peak_reduction_K", "HEV vs ICE, peak lower, K"), ("em_on_time_s", "EM on, s"),
                           ("observer_rms_max_K", "observer RMS error, K"), ("lurch_max_m_s2", "lurch, m/s^2")):
            if s == "paper-2" and key == "em_on_time_s":
                continue
            v = st[key]
            rows.append([s, label, v["mean"], v["std"], v["min"], v["max"], result["nominal"][s][key]])
    head = ["scenario", f"figure ({result['samples']} samples)", "mean", "sigma", "min", "max", "nominal"]
    return format_table(head, rows, decimals=[0, 0, 2, 2, 2, 2, 2])


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uncertainty", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--samples", type=int, default=20, help="samples of the thermal parameters (default 20)")
    p.add_argument("--seed", type=int, default=13, help="seed of the generator (default 13)")
    p.add_argument("--table", action="store_true", help="also print the table on stderr")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.samples < 2:
        _parser().error("--samples: at least 2")
    vehicle, tcu = load_vehicle(), load_tcu_params()
    sigmas = load_sigmas()["thermal"]
    rng = np.random.default_rng(args.seed)
    nominal = run_sample(vehicle, tcu)
    samples = []
    for i in range(args.samples):
        thermal = draw(rng, vehicle.plant.thermal, sigmas)
        v = dataclasses.replace(vehicle, plant=dataclasses.replace(vehicle.plant, thermal=thermal))
        res = run_sample(v, tcu)
        samples.append({"alphas": {k: getattr(thermal, k) for k in sigmas}, **res})
        print(f"[{i + 1}/{args.samples}] " + ", ".join(f"{s}: {res[s]['rise_reduction_pct']:.1f} %" for s in SCENARIOS),
              file=sys.stderr, flush=True)
    keys = ("rise_ice_K", "rise_hev_K", "rise_reduction_pct", "peak_reduction_K", "em_on_time_s", "lurch_max_m_s2",
            "observer_rms_max_K")
    result = {
        "samples": args.samples, "seed": args.seed, "sigmas": sigmas,
        "nominal": nominal,
        "scenarios": {s: {k: stats(x[s][k] for x in samples) for k in keys} for s in SCENARIOS},
        "violations": sum(x[s]["violations"] for x in samples for s in SCENARIOS),
        "per_sample": samples, "machine": machine(),
    }
    assert all(math.isfinite(result["scenarios"][s]["rise_reduction_pct"]["mean"]) for s in SCENARIOS)
    emit(result, _table(result) if args.table else None)
    return 0


if __name__ == "__main__":
    sys.exit(main())
