"""Gains for a target closed-loop bandwidth with stated stability margins (`rrsea-bench tune`).

Designed on the linearised loop (linear.py) at stiffnesses spanning the operating range:
the inner loop from a grid, the outer PI's zero (kit / kpt) from a grid, and the outer gain
the least that reaches the target bandwidth. Constant gains must reach it at every stiffness
at once; the scheduled controller gets its own outer pair at each one. Then the simulator,
with the friction and hysteresis the linear model leaves out, says what the gains really do.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import optimize

from rrsea_bench.config import to_toml
from rrsea_bench.errors import ConfigError
from rrsea_bench.linear import LoopFigures, LoopModel
from rrsea_bench.metrics import DEG
from rrsea_bench.model import SpringModel
from rrsea_bench.params import ActuatorParams, CascadeGains, ScheduleParams, file_table
from rrsea_bench.protocol import load_protocol
from rrsea_bench.runner import run_protocol

INNER_KPV = (0.1, 0.15, 0.2, 0.3, 0.45, 0.6)       # N·m per (rad/s)
INNER_KIV_PER_KPV = (1.0, 5.0, 20.0)               # 1/s: where the velocity PI's zero sits
INNER_FILTER_HZ = (150.0, 300.0, 450.0)
OUTER_RATIOS = np.geomspace(20.0, 3000.0, 16)      # kit / kpt, 1/s: the outer PI's zero
SCALE_RANGE = (1e-3, 1e3)                          # the outer gain searched, × (1, ratio)
STIFFNESS_POINTS = 9
MARGIN_WEIGHT = 0.1   # once the bandwidth is met, how much more margin is still worth


@dataclass(frozen=True)
class Requirement:
    """What the tuned loop must do at every operating stiffness."""

    bandwidth_hz: float
    gain_margin_db: float = 6.0
    phase_margin_deg: float = 40.0
    max_peak_db: float = 3.0
    max_friction_gain: float = 0.05  # at 1 Hz; the paper's gains give 0.066-0.069
    max_overshoot_pct: float = 25.0

    def __post_init__(self) -> None:
        for name, flag in (("bandwidth_hz", "--target-bandwidth"), ("gain_margin_db", "--gain-margin"),
                           ("phase_margin_deg", "--phase-margin"), ("max_peak_db", "--max-peak"),
                           ("max_friction_gain", "--max-friction-gain"),
                           ("max_overshoot_pct", "--max-overshoot")):
            if not getattr(self, name) > 0.0:
                raise ConfigError(f"tune: {flag} must be positive, got {getattr(self, name)}")


def operating_stiffness(params: ActuatorParams, torque_nm: float, points: int = STIFFNESS_POINTS
                        ) -> NDArray[np.float64]:
    """K_eq (N·m/rad) at `points` log-spaced values from the softest to the stiffest the
    element is anywhere within ±torque_nm (its working space, if that is smaller)."""
    model = SpringModel.from_params(params.spring)
    lo, hi = model.torque_limits_nm()
    tau = np.linspace(max(lo, -torque_nm), min(hi, torque_nm), 801)
    k = model.stiffness_at_torque(tau)
    return stiffness_points(float(k.min()), float(k.max()), points)


def stiffness_points(k_min: float, k_max: float, points: int = STIFFNESS_POINTS) -> NDArray[np.float64]:
    if not 0.0 < k_min <= k_max:
        raise ConfigError(f"tune: stiffness range {k_min * DEG:.3g}-{k_max * DEG:.3g} N·m/° is not a range")
    return np.geomspace(k_min, k_max, points if k_max > 1.02 * k_min else 1)


def score(figures: list[LoopFigures], req: Requirement) -> float:
    """≥ 0 where every requirement is met at every stiffness, the more margin the higher;
    negative by the relative shortfall of the worst requirement otherwise."""
    bw, margin = 0.0, math.inf
    for f in figures:
        if not f.stable:
            return -10.0
        f_bw = f.bandwidth_hz if f.bandwidth_hz == f.bandwidth_hz else math.inf  # never −3 dB
        bw = min(bw, math.log(f_bw / req.bandwidth_hz))
        margin = min(margin, f.gain_margin_db / req.gain_margin_db - 1.0,
                     f.phase_margin_deg / req.phase_margin_deg - 1.0,
                     (req.max_peak_db - f.peak_db) / req.max_peak_db,
                     req.max_friction_gain / f.friction_gain - 1.0,
                     (req.max_overshoot_pct - f.overshoot_pct) / req.max_overshoot_pct)
    return min(bw + 1e-3, margin) + MARGIN_WEIGHT * margin


@dataclass
class TuneResult:
    kind: str
    inner: CascadeGains          # kpv, kiv, velocity_filter_hz (kpt, kit of the softest point)
    kpt: NDArray[np.float64]     # outer gains at each stiffness (all equal for "pi")
    kit: NDArray[np.float64]
    requirement: Requirement
    figures: list[LoopFigures]

    @property
    def met(self) -> bool:
        return score(self.figures, self.requirement) >= 0.0

    def failures(self) -> list[str]:
        """Each requirement missed, where: one line each."""
        r, out = self.requirement, []
        for f in self.figures:
            where = f"at {f.stiffness_nm_per_rad * DEG:.3f} N·m/°"
            checks = [
                (not f.stable, "unstable"),
                (f.bandwidth_hz < r.bandwidth_hz * 0.999,
                 f"bandwidth {f.bandwidth_hz:.1f} < {r.bandwidth_hz:g} Hz"),
                (f.gain_margin_db < r.gain_margin_db,
                 f"gain margin {f.gain_margin_db:.1f} < {r.gain_margin_db:g} dB"),
                (f.phase_margin_deg < r.phase_margin_deg,
                 f"phase margin {f.phase_margin_deg:.0f} < {r.phase_margin_deg:g}°"),
                (f.peak_db > r.max_peak_db, f"peak {f.peak_db:.1f} > {r.max_peak_db:g} dB"),
                (f.friction_gain > r.max_friction_gain,
                 f"friction gain {f.friction_gain:.3f} > {r.max_friction_gain:g}"),
                (f.overshoot_pct > r.max_overshoot_pct,
                 f"overshoot {f.overshoot_pct:.0f} > {r.max_overshoot_pct:g} %"),
            ]
            out += [f"{what} {where}" for failed, what in checks if failed]
        return out

    def report(self) -> dict[str, Any]:
        r = self.requirement
        return {
            "tuned_utc": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"), "met": self.met,
            "target_bandwidth_hz": r.bandwidth_hz, "required_gain_margin_db": r.gain_margin_db,
            "required_phase_margin_deg": r.phase_margin_deg, "max_peak_db": r.max_peak_db,
            "max_friction_gain": r.max_friction_gain, "max_overshoot_pct": r.max_overshoot_pct,
            "stiffness_nm_per_deg": _rounded([f.stiffness_nm_per_rad * DEG for f in self.figures], 5),
            "predicted_bandwidth_hz": _rounded([f.bandwidth_hz for f in self.figures], 2),
            "predicted_gain_margin_db": _rounded([f.gain_margin_db for f in self.figures], 2),
            "predicted_phase_margin_deg": _rounded([f.phase_margin_deg for f in self.figures], 1),
            "predicted_peak_db": _rounded([f.peak_db for f in self.figures], 2),
            "predicted_friction_gain": _rounded([f.friction_gain for f in self.figures], 4),
            "predicted_overshoot_pct": _rounded([f.overshoot_pct for f in self.figures], 1),
        }


def _rounded(values: list[float], digits: int) -> list[float]:
    return [round(float(v), digits) for v in values]


def inner_grid() -> list[CascadeGains]:
    """The inner loops the search tries (kpt, kit are placeholders)."""
    return [CascadeGains(kpt=1.0, kit=1.0, kpv=kpv, kiv=kpv * ratio, velocity_filter_hz=filter_hz)
            for kpv, ratio, filter_hz in itertools.product(INNER_KPV, INNER_KIV_PER_KPV, INNER_FILTER_HZ)]


def tune(params: ActuatorParams, kind: str, req: Requirement, stiffness: NDArray[np.float64],
         inner: list[CascadeGains] | None = None) -> TuneResult:
    """The gains of controller `kind` ("pi" or "scheduled") that meet `req` at every stiffness
    with the most margin left, over the inner loops `inner` (default: the grid)."""
    design = _scheduled_outer if kind == "scheduled" else _constant_outer
    results = [design(params, g, req, stiffness) for g in (inner or inner_grid())]
    return max(results, key=lambda r: score(r.figures, req))


def _outer(params: ActuatorParams, inner: CascadeGains, req: Requirement, k: float, ratio: float
           ) -> tuple[float, float]:
    """(kpt, kit) with kit / kpt = ratio and the least gain that reaches the bandwidth at k."""
    loop = LoopModel(params, dataclasses.replace(inner, kpt=1.0, kit=ratio))
    scale = loop.bandwidth_scale(k, req.bandwidth_hz, *SCALE_RANGE)
    return scale, scale * ratio


def _figures(params: ActuatorParams, inner: CascadeGains, kpt: float, kit: float, k: float) -> LoopFigures:
    return LoopModel(params, dataclasses.replace(inner, kpt=kpt, kit=kit)).figures(k)


def _best_ratio(evaluate: Callable[[float], float]) -> float:
    """The outer zero kit / kpt with the highest score: the grid's best, refined between its
    neighbours (so that the table comes out smooth)."""
    scores = [evaluate(float(r)) for r in OUTER_RATIOS]
    i = int(np.argmax(scores))
    lo, hi = np.log(OUTER_RATIOS[max(i - 1, 0)]), np.log(OUTER_RATIOS[min(i + 1, len(OUTER_RATIOS) - 1)])
    found = optimize.minimize_scalar(lambda x: -evaluate(math.exp(x)), bounds=(lo, hi), method="bounded",
                                     options={"xatol": 0.01, "maxiter": 12})
    return math.exp(found.x) if -found.fun > scores[i] else float(OUTER_RATIOS[i])


def _scheduled_outer(params: ActuatorParams, inner: CascadeGains, req: Requirement,
                     stiffness: NDArray[np.float64]) -> TuneResult:
    pairs, figures = [], []
    for k in map(float, stiffness):
        def evaluate(ratio: float, k: float = k) -> float:
            return score([_figures(params, inner, *_outer(params, inner, req, k, ratio), k)], req)

        kpt, kit = _outer(params, inner, req, k, _best_ratio(evaluate))
        pairs.append((kpt, kit))
        figures.append(_figures(params, inner, kpt, kit, k))
    kpt_k, kit_k = np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])
    return TuneResult("scheduled", dataclasses.replace(inner, kpt=kpt_k[0], kit=kit_k[0]), kpt_k, kit_k,
                      req, figures)


def _constant_outer(params: ActuatorParams, inner: CascadeGains, req: Requirement,
                    stiffness: NDArray[np.float64]) -> TuneResult:
    def gains(ratio: float) -> tuple[float, float]:
        # One pair for every stiffness: the gain the hardest stiffness needs.
        kpt = max(_outer(params, inner, req, float(k), ratio)[0] for k in stiffness)
        return kpt, kpt * ratio

    def evaluate(ratio: float) -> float:
        return score([_figures(params, inner, *gains(ratio), float(k)) for k in stiffness], req)

    kpt, kit = gains(_best_ratio(evaluate))
    n = len(stiffness)
    return TuneResult("pi", dataclasses.replace(inner, kpt=kpt, kit=kit), np.full(n, kpt), np.full(n, kit),
                      req, [_figures(params, inner, kpt, kit, float(k)) for k in stiffness])


def predicted_at(params: ActuatorParams, k: float) -> LoopFigures:
    """The linearised loop at stiffness k with the gains `params`' controller runs there."""
    c = params.controller
    return LoopModel(params, c.scheduled.gains_at(k) if c.kind == "scheduled" else c).figures(k)


@dataclass(frozen=True)
class SimCheck:
    """One figure of a simulator run beside what the linearised loop predicts for it."""

    name: str                    # the run's metric: bandwidth_low_hz, overshoot_pct_6nm, ...
    stiffness_nm_per_deg: float  # where the prediction is taken
    predicted: float
    measured: float


def check_on_sim(params: ActuatorParams, out_dir: Path, seed: int = 0) -> list[SimCheck]:
    """Run chirp_closed_loop and step on the simulator with `params`; set each level's measured
    bandwidth and overshoot beside the linearised loop's at that level's stiffness (a step from
    rest crosses the stiffness on its way there, so the overshoot may come out higher)."""
    model = SpringModel.from_params(params.spring)
    chirp = run_protocol(load_protocol("chirp_closed_loop"), params, "sim", out_dir,
                         seed=seed).analysis.metrics
    checks = []
    for level in ("low", "high"):
        k_deg = chirp[f"stiffness_{level}_nm_per_deg"]
        checks.append(SimCheck(f"bandwidth_{level}_hz", k_deg, predicted_at(params, k_deg / DEG).bandwidth_hz,
                               chirp[f"bandwidth_{level}_hz"]))
    step = run_protocol(load_protocol("step"), params, "sim", out_dir.with_name(f"{out_dir.name}-step"),
                        seed=seed).analysis.metrics
    for name, measured in step.items():
        if name.startswith("overshoot_pct_") and name.endswith("nm"):
            level_nm = float(name.removeprefix("overshoot_pct_").removesuffix("nm"))
            k = float(model.stiffness_at_torque(level_nm))
            checks.append(SimCheck(name, k * DEG, predicted_at(params, k).overshoot_pct, measured))
    return checks


def with_check(params: ActuatorParams, kind: str, checks: list[SimCheck]) -> ActuatorParams:
    """`params` with the simulator check recorded beside the tuning report."""
    tuning = dict(params.controller.tuning)
    tuning[kind] = {**tuning.get(kind, {}),
                    "checked_on_sim": {c.name: dataclasses.asdict(c) for c in checks}}
    return dataclasses.replace(params, controller=dataclasses.replace(params.controller, tuning=tuning))


def tuned_params(params: ActuatorParams, result: TuneResult) -> ActuatorParams:
    """`params` running the tuned controller, with the gains in place and how they were found."""
    c = params.controller
    tuning = {**c.tuning, result.kind: result.report()}
    inner = result.inner
    if result.kind == "scheduled":
        schedule = ScheduleParams(
            kpv=inner.kpv, kiv=inner.kiv, velocity_filter_hz=inner.velocity_filter_hz,
            stiffness_nm_per_deg=tuple(_rounded([f.stiffness_nm_per_rad * DEG for f in result.figures], 5)),
            kpt=tuple(_rounded(list(result.kpt), 5)), kit=tuple(_rounded(list(result.kit), 3)),
            gain_rate_per_s=c.scheduled.gain_rate_per_s, schedule_on=c.scheduled.schedule_on)
        c = dataclasses.replace(c, scheduled=schedule, kind="scheduled", tuning=tuning)
    else:
        c = dataclasses.replace(c, kpt=inner.kpt, kit=inner.kit, kpv=inner.kpv, kiv=inner.kiv,
                                velocity_filter_hz=inner.velocity_filter_hz, kind="pi", tuning=tuning)
    return dataclasses.replace(params, controller=c)


def write_tuned(params: ActuatorParams, out: Path) -> Path:
    out.parent.mkdir(parents=True, exist_ok=True)
    table = file_table(params, out.stem, f"{params.description}; gains by rrsea-bench tune")
    source = Path(params.source) if params.source else None
    base = source.read_text() if source is not None and source.is_file() else ""  # its comments kept
    out.write_text("# Written by `rrsea-bench tune`; [controller.tuning] says how.\n" + to_toml(table, base))
    return out
