"""Identify what Table I leaves out from a SUBSET of the paper's figures, then predict the others
without refitting (issue 18).

    python benchmarks/identify_paper.py [--iterations 4] [--workers 2] [--write] [--json OUT]

Fitted on: the minimum open- and closed-loop bandwidths (on `high`, the softest at rest, which
gives the minimum in every run we made) and the five transparent-mode figures. Held out and
predicted: quasi-static, sine tracking, collision, passive and assistive. The parameters are
physical quantities within published or makers' ranges (calib/paper.toml, sim_backend/effects.py,
human.py); the optimiser is Levenberg-Marquardt on ln(sim / paper) with forward differences,
each evaluation a handful of simulated runs (a CPU-scarce machine: few, coarse first): the
machinery of rrsea_bench/calibration/identify.py, which `calib fit-bench` uses on a user's own logs.
`--write` puts the fitted values into calib/paper.toml (comments kept).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from rrsea_bench.calibration.identify import (
    PAPER_PARAMS,
    PROBE_STEP,
    LMResult,
    SimJob,
    Simulator,
    forward_jacobian,
    get_value,
    levenberg_marquardt,
    sensitivities,
    to_unit,
    to_value,
)
from rrsea_bench.model.paper import PROFILE_FITTED, role_in_profile

ROOT = Path(__file__).resolve().parent.parent
PROFILE = ROOT / "calib" / "paper.toml"

PARAMS = PAPER_PARAMS  # rrsea_bench/calibration/identify.py: each with its unit, range and why
# (protocol, metric, config): the figures fitted; the rest of rrsea_bench.model.paper.FIGURES is predicted.
FITTED = tuple(sorted(PROFILE_FITTED))
# The minima over all three configurations: a friction that sticks one of them is no fit.
FIT_RUNS = (("chirp_open_loop", "high"), ("chirp_open_loop", "medium"), ("chirp_open_loop", "low"),
            ("chirp_closed_loop", "high"), ("chirp_closed_loop", "low"),
            ("phri_transparent", "high"), ("phri_transparent", "low"))
ABORTED_RESIDUAL = 3.0  # ln of a factor of 20: a run that aborts is far from the paper


def figure(metrics: dict[tuple[str, str], dict[str, float]], protocol: str, metric: str,
           config: str) -> float:
    if config == "min":
        values = [m.get(metric, math.nan) for (p, _), m in metrics.items() if p == protocol]
        finite = [v for v in values if math.isfinite(v)]
        return min(finite) if finite and len(finite) == len(values) else math.nan
    return metrics.get((protocol, config), {}).get(metric, math.nan)


def paper_value(protocol: str, metric: str, config: str) -> float:
    from rrsea_bench.model.paper import FIGURES
    return next(f.value for f in FIGURES if (f.protocol, f.metric, f.config) == (protocol, metric, config))


class Fit:
    """The objective over simulated runs, evaluated in batches
    (rrsea_bench.calibration.identify.Simulator)."""

    def __init__(self, workers: int) -> None:
        self.sim = Simulator(workers)
        self.evaluations = 0

    def residuals(self, us: list[np.ndarray]) -> list[np.ndarray]:
        """ln(sim / paper) of every fitted figure, for each point in unit coordinates."""
        jobs = []
        for u in us:
            overrides = {p.key: to_value(p, float(x)) for p, x in zip(PARAMS, u, strict=True)}
            jobs += [SimJob(protocol, f"paper-{config}", overrides) for protocol, config in FIT_RUNS]
        results = self.sim.run(jobs)
        self.evaluations += len(us)
        out = []
        for i in range(len(us)):
            chunk = results[i * len(FIT_RUNS):(i + 1) * len(FIT_RUNS)]
            metrics = {run: m for run, m in zip(FIT_RUNS, chunk, strict=True)}
            r = [math.log(v / paper_value(*fig)) if math.isfinite(v := figure(metrics, *fig)) and v > 0
                 else ABORTED_RESIDUAL for fig in FITTED]
            out.append(np.array(r))
        return out


def predictions(fitted: dict[str, float], workers: int) -> dict[str, Any]:
    """Every figure of the paper: nominal sim, paper-profile sim (fitted values), fitted/predicted."""
    from rrsea_bench.model.paper import FIGURES
    from rrsea_bench.sweep.suite import CONFIGS, paper_trends

    runs = sorted({(f.protocol, c) for f in FIGURES for c in (CONFIGS if f.config == "min" else (f.config,))})
    jobs = [SimJob(p, c) for p, c in runs] + [SimJob(p, f"paper-{c}", fitted) for p, c in runs]
    with Simulator(workers) as sim:
        results = sim.run(jobs)
    nominal = dict(zip(runs, results[:len(runs)], strict=True))
    profile = dict(zip(runs, results[len(runs):], strict=True))
    rows = []
    for f in FIGURES:
        sim_n = figure(nominal, f.protocol, f.metric, f.config)
        sim_p = figure(profile, f.protocol, f.metric, f.config)
        rows.append({"protocol": f.protocol, "metric": f.metric, "config": f.config, "what": f.what,
                     "unit": f.unit, "paper": f.value, "nominal": sim_n, "profile": sim_p,
                     "ratio": sim_p / f.value, "role": role_in_profile(f.protocol, f.metric, f.config)})

    def nested(table: dict[tuple[str, str], dict[str, float]]) -> dict[str, dict[str, dict[str, float]]]:
        out: dict[str, dict[str, dict[str, float]]] = {}
        for (protocol, config), m in table.items():
            out.setdefault(protocol, {})[config] = m
        return out
    return {"rows": rows, "trends_nominal": paper_trends(nested(nominal)),
            "trends_profile": paper_trends(nested(profile))}


def markdown(result: dict[str, Any]) -> str:
    lines = ["| figure | config | paper | nominal sim | paper-profile sim | profile / paper | role |",
             "|---|---|---|---|---|---|---|"]
    for r in result["rows"]:
        flag = "" if 0.5 <= r["ratio"] <= 2.0 else " **beyond 2×**"
        lines.append(f"| {r['what']} | {r['config']} | {r['paper']:g} {r['unit']} | {r['nominal']:.3g} | "
                     f"{r['profile']:.3g} | {r['ratio']:.2f}{flag} | {r['role']} |")
    lines += ["", "| parameter | unit | range | fitted | d ln(figure)/d(1/10 of range), largest |",
              "|---|---|---|---|---|"]
    for p in result["parameters"]:
        lines.append(f"| `{p['key']}` | {p['unit']} | {p['lo']:g} – {p['hi']:g} | {p['value']:.4g} | "
                     f"{p['sensitivity']} |")
    lines += ["", "Trends, paper profile:"]
    lines += [f"- {'holds' if t['holds'] else '**does not hold**'}: {t['claim']} ({t['evidence']})"
              for t in result["trends_profile"]]
    return "\n".join(lines) + "\n"


def write_profile(values: dict[str, float]) -> None:
    """Put the fitted values into calib/paper.toml, its comments kept."""
    import tomlkit

    doc = tomlkit.parse(PROFILE.read_text())
    for key, value in values.items():
        *tables, leaf = key.split(".")
        table: Any = doc
        for t in tables:
            table = table[t]
        table[leaf] = float(f"{value:.4g}")
    PROFILE.write_text(tomlkit.dumps(doc))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--iterations", type=int, default=4)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--write", action="store_true", help="write the fitted values into calib/paper.toml")
    ap.add_argument("--json", type=Path, help="write the whole result here")
    ap.add_argument("--predict-only", action="store_true",
                    help="no fit: predict with calib/paper.toml as it is")
    args = ap.parse_args()
    from rrsea_bench.model.params import load_profile

    start = time.time()
    profile = load_profile("paper")
    u0 = np.array([to_unit(p, float(get_value(profile, p.key))) for p in PARAMS])
    fit = Fit(args.workers)
    if args.predict_only:
        r = fit.residuals([u0])[0]
        lm = LMResult(u0, r, r, forward_jacobian(fit.residuals, u0, r), [], 1 + len(PARAMS))
    else:
        print(f"fitting {len(PARAMS)} parameters to {len(FITTED)} figures", flush=True)
        lm = levenberg_marquardt(fit.residuals, u0, args.iterations, PROBE_STEP,
                                 lambda line: print(line, flush=True))
    fit.sim.close()
    u, r, history = lm.u, lm.r, lm.history
    values = {p.key: to_value(p, float(x)) for p, x in zip(PARAMS, u, strict=True)}
    params_out = []
    for p, s in zip(PARAMS, sensitivities(lm.jac), strict=True):
        fig = FITTED[s.residual]  # d ln(figure) for a tenth of the parameter's range
        params_out.append({"key": p.key, "unit": p.unit, "lo": p.lo, "hi": p.hi, "value": values[p.key],
                           "why": p.why, "sensitivity": f"{s.largest:+.3f} ({fig[0]} {fig[1]} {fig[2]})",
                           "d_ln_figures_per_tenth": list(s.per_tenth)})
    print("fitted:", {k: f"{v:.4g}" for k, v in values.items()}, f"cost {float(r @ r):.4f}", flush=True)
    if args.write:
        write_profile(values)
    result = predictions(values, args.workers)
    result.update({"parameters": params_out, "fitted_figures": [list(f) for f in FITTED], "history": history,
                   "residuals": r.tolist(), "evaluations": fit.evaluations, "wall_s": time.time() - start})
    text = markdown(result)
    print(text)
    if args.json:
        args.json.write_text(json.dumps(result, indent=2, default=float) + "\n")


if __name__ == "__main__":
    main()
