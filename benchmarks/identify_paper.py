"""Identify what Table I leaves out from a SUBSET of the paper's figures, then predict the others
without refitting (issue 18).

    python benchmarks/identify_paper.py [--iterations 4] [--workers 2] [--write] [--json OUT]

Fitted on: the minimum open- and closed-loop bandwidths (on `high`, the softest at rest, which
gives the minimum in every run we made) and the five transparent-mode figures. Held out and
predicted: quasi-static, sine tracking, collision, passive and assistive. The parameters are
physical quantities within published or makers' ranges (calib/paper.toml, sim_backend/effects.py,
human.py); the optimiser is Levenberg-Marquardt on ln(sim / paper) with forward differences,
each evaluation a handful of simulated runs (a CPU-scarce machine: few, coarse first).
`--write` puts the fitted values into calib/paper.toml (comments kept).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rrsea_bench.paper import PROFILE_FITTED, role_in_profile

ROOT = Path(__file__).resolve().parent.parent
PROFILE = ROOT / "calib" / "paper.toml"


@dataclass(frozen=True)
class Param:
    key: str      # dotted, into ActuatorParams
    unit: str
    lo: float
    hi: float
    log: bool     # searched on a log scale
    why: str


PARAMS = (
    Param("drive.rotor_inertia_kg_m2", "kg·m²", 0.0, 1.5e-4, False,
          "QDD rotor through its 6:1 gear; above 1.5e-4 the paper's gains go unstable in the sim"),
    Param("drive.transport_delay_s", "s", 0.0, 2e-3, False, "CAN frame and drive firmware"),
    Param("friction.coulomb_nm", "N·m", 0.05, 1.0, True, "gear, belt, bearings at the inner plate, powered"),
    Param("belt.backlash_deg", "°", 0.075, 0.5, False, "the QDD's 9 arcmin through 2:1, and belt teeth"),
    Param("sim.fixtures.tremor_deg", "° RMS", 0.005, 0.3, True, "physiological tremor at the handle"),
)
# (protocol, metric, config): the figures fitted; the rest of rrsea_bench.paper.FIGURES is predicted.
FITTED = tuple(sorted(PROFILE_FITTED))
# The minima over all three configurations: a friction that sticks one of them is no fit.
FIT_RUNS = (("chirp_open_loop", "high"), ("chirp_open_loop", "medium"), ("chirp_open_loop", "low"),
            ("chirp_closed_loop", "high"), ("chirp_closed_loop", "low"),
            ("phri_transparent", "high"), ("phri_transparent", "low"))
ABORTED_RESIDUAL = 3.0  # ln of a factor of 20: a run that aborts is far from the paper


def to_value(p: Param, u: float) -> float:
    """u in [0, 1] → the parameter's value."""
    u = min(1.0, max(0.0, u))
    if p.log:
        return math.exp(math.log(p.lo) + u * (math.log(p.hi) - math.log(p.lo)))
    return p.lo + u * (p.hi - p.lo)


def to_unit(p: Param, value: float) -> float:
    if p.log:
        return (math.log(value) - math.log(p.lo)) / (math.log(p.hi) - math.log(p.lo))
    return (value - p.lo) / (p.hi - p.lo)


def with_value(obj: Any, dotted: str, value: float) -> Any:
    """A copy of the nested frozen dataclass `obj` with one dotted field set."""
    head, _, rest = dotted.partition(".")
    if not rest:
        return dataclasses.replace(obj, **{head: value})
    return dataclasses.replace(obj, **{head: with_value(getattr(obj, head), rest, value)})


def run_one(job: tuple[str, str, dict[str, float]]) -> dict[str, float]:
    """One simulated run: (protocol, configuration name, overrides) → its metrics, {} if aborted."""
    from rrsea_bench.errors import BenchError
    from rrsea_bench.params import load_params
    from rrsea_bench.protocol import load_protocol
    from rrsea_bench.runner import run_protocol

    protocol, config, overrides = job
    params = load_params(config)
    for key, value in overrides.items():
        params = with_value(params, key, value)
    with tempfile.TemporaryDirectory() as tmp:
        try:
            result = run_protocol(load_protocol(protocol), params, "sim", Path(tmp) / "run")
            return dict(result.analysis.metrics)
        except BenchError:  # a safety stop: the unit these parameters describe is unstable
            return {}


def figure(metrics: dict[tuple[str, str], dict[str, float]], protocol: str, metric: str,
           config: str) -> float:
    if config == "min":
        values = [m.get(metric, math.nan) for (p, _), m in metrics.items() if p == protocol]
        finite = [v for v in values if math.isfinite(v)]
        return min(finite) if finite and len(finite) == len(values) else math.nan
    return metrics.get((protocol, config), {}).get(metric, math.nan)


def paper_value(protocol: str, metric: str, config: str) -> float:
    from rrsea_bench.paper import FIGURES
    return next(f.value for f in FIGURES if (f.protocol, f.metric, f.config) == (protocol, metric, config))


class Fit:
    """The objective over simulated runs, evaluated in batches on a process pool."""

    def __init__(self, workers: int) -> None:
        self.pool = ProcessPoolExecutor(workers)
        self.evaluations = 0

    def residuals(self, us: list[np.ndarray]) -> list[np.ndarray]:
        """ln(sim / paper) of every fitted figure, for each point in unit coordinates."""
        jobs = []
        for u in us:
            overrides = {p.key: to_value(p, float(x)) for p, x in zip(PARAMS, u, strict=True)}
            jobs += [(protocol, f"paper-{config}", overrides) for protocol, config in FIT_RUNS]
        results = list(self.pool.map(run_one, jobs))
        self.evaluations += len(us)
        out = []
        for i in range(len(us)):
            chunk = results[i * len(FIT_RUNS):(i + 1) * len(FIT_RUNS)]
            metrics = {run: m for run, m in zip(FIT_RUNS, chunk, strict=True)}
            r = [math.log(v / paper_value(*fig)) if math.isfinite(v := figure(metrics, *fig)) and v > 0
                 else ABORTED_RESIDUAL for fig in FITTED]
            out.append(np.array(r))
        return out


def levenberg_marquardt(fit: Fit, u0: np.ndarray, iterations: int, step: float = 0.25
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
    """A few LM iterations in unit coordinates; forward differences toward the interior."""
    u, lam, history = u0.copy(), 0.1, []
    r = fit.residuals([u])[0]
    jac = np.zeros((len(r), len(u)))
    for it in range(iterations):
        h = np.where(u + step <= 1.0, step, -step)
        probes = [u + h[j] * np.eye(len(u))[j] for j in range(len(u))]
        jac = np.column_stack([(rj - r) / h[j] for j, rj in enumerate(fit.residuals(probes))])
        # Two damped steps tried at once (the pool is idle otherwise); the better one is kept.
        trials = []
        for damping in (lam, lam * 10.0):
            a = jac.T @ jac
            delta = np.linalg.solve(a + damping * np.diag(np.diag(a) + 1e-6), -jac.T @ r)
            trials.append(np.clip(u + delta, 0.0, 1.0))
        results = fit.residuals(trials)
        costs = [float(x @ x) for x in results]
        best = int(np.argmin(costs))
        history.append({"iteration": it, "cost": float(r @ r), "trial_costs": costs})
        print(f"  iteration {it}: cost {r @ r:.4f} → {costs}", flush=True)
        if costs[best] < r @ r:
            u, r = trials[best], results[best]
            lam = max(lam / 3.0, 1e-4) if best == 0 else lam * 10.0
        else:
            lam *= 100.0
    return u, r, jac, history


def predictions(fitted: dict[str, float], workers: int) -> dict[str, Any]:
    """Every figure of the paper: nominal sim, paper-profile sim (fitted values), fitted/predicted."""
    from rrsea_bench.paper import FIGURES
    from rrsea_bench.suite import CONFIGS, paper_trends

    runs = sorted({(f.protocol, c) for f in FIGURES for c in (CONFIGS if f.config == "min" else (f.config,))})
    jobs = [(p, c, {}) for p, c in runs] + [(p, f"paper-{c}", fitted) for p, c in runs]
    with ProcessPoolExecutor(workers) as pool:
        results = list(pool.map(run_one, jobs))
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
    from rrsea_bench.params import load_profile

    start = time.time()
    profile = load_profile("paper")
    u0 = np.array([to_unit(p, float(_get(profile, p.key))) for p in PARAMS])
    fit = Fit(args.workers)
    if args.predict_only:
        u, history = u0, []
        r = fit.residuals([u])[0]
        h = np.where(u + 0.25 <= 1.0, 0.25, -0.25)
        jac = np.column_stack([(rj - r) / h[j] for j, rj in enumerate(fit.residuals(
            [u + h[j] * np.eye(len(u))[j] for j in range(len(u))]))])
    else:
        print(f"fitting {len(PARAMS)} parameters to {len(FITTED)} figures", flush=True)
        u, r, jac, history = levenberg_marquardt(fit, u0, args.iterations)
    fit.pool.shutdown()
    values = {p.key: to_value(p, float(x)) for p, x in zip(PARAMS, u, strict=True)}
    params_out = []
    for j, p in enumerate(PARAMS):
        column = jac[:, j] * 0.1  # d ln(figure) for a tenth of the parameter's range
        k = int(np.argmax(np.abs(column)))
        fig = FITTED[k]
        params_out.append({"key": p.key, "unit": p.unit, "lo": p.lo, "hi": p.hi, "value": values[p.key],
                           "why": p.why, "sensitivity": f"{column[k]:+.3f} ({fig[0]} {fig[1]} {fig[2]})",
                           "d_ln_figures_per_tenth": column.tolist()})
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


def _get(obj: Any, dotted: str) -> Any:
    for part in dotted.split("."):
        obj = getattr(obj, part)
    return obj


if __name__ == "__main__":
    main()
