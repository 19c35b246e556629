"""`run all`: every built-in protocol on every named configuration, and a summary that sets
our figures beside the paper's, with the trends the paper reports checked on the data."""

from __future__ import annotations

import importlib
import json
import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rrsea_bench.backend.base import backend_plugin
from rrsea_bench.errors import ConfigError
from rrsea_bench.log.folder import RunFolder, holds_suite, write_atomic
from rrsea_bench.model.paper import FIGURES, PEERS, role_in_profile
from rrsea_bench.model.paper import PROTOCOLS as PAPER_PROTOCOLS
from rrsea_bench.model.params import PROFILES, load_params, with_controller
from rrsea_bench.protocol import builtin_protocols
from rrsea_bench.report.summary_page import write_summary_page
from rrsea_bench.result import RunResult
from rrsea_bench.sweep.engine import RunJob, run_jobs
from rrsea_bench.types import Outcome

CONFIGS = ("high", "medium", "low")
Table = dict[str, dict[str, dict[str, float]]]  # protocol → config → metric → value
SuiteProgress = Callable[[str, int, int], None]
# Run again with the scheduled controller, for the side-by-side: (protocol, metric, what).
CONTROLLER_ROWS = (
    ("chirp_closed_loop", "bandwidth_low_hz", "closed-loop bandwidth, low torque (Hz)"),
    ("chirp_closed_loop", "bandwidth_high_hz", "closed-loop bandwidth, high torque (Hz)"),
    ("sine_tracking", "rms_error_nm", "sine tracking RMS (N·m)"),
    ("phri_transparent", "rms_torque_error_nm", "transparent RMS torque (N·m)"),
    ("collision", "recovery_time_s", "collision recovery (s)"),
    ("collision", "band_exits_after_recovery", "collision band exits after recovery"),
    ("step", "overshoot_pct_6nm", "step 0 → 6 N·m overshoot (%)"),
)


@dataclass
class SuiteResult:
    out_dir: Path
    metrics: Table  # protocol → config → metrics
    outcomes: dict[str, dict[str, str]]  # protocol → config (and config-scheduled) → outcome
    comparison: list[dict[str, Any]] = field(default_factory=list)
    trends: list[dict[str, Any]] = field(default_factory=list)
    figures: list[Path] = field(default_factory=list)
    scheduled: Table = field(default_factory=dict)  # as metrics
    profile: str = ""   # `--profile`: the same protocols on PROFILE-<config> too (the paper profile)
    profiled: Table = field(default_factory=dict)  # as metrics
    profile_outcomes: dict[str, dict[str, str]] = field(default_factory=dict)
    sim_s: float = 0.0
    wall_s: float = 0.0
    # Wall seconds of the suite's phases: "runs" (in parallel) and "summary" (everything after,
    # here); for the benchmark, not written in the summary.
    phases_s: dict[str, float] = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        return self.all_passed

    @property
    def all_passed(self) -> bool:
        """PASS only when every run is: the scheduled controller's too."""
        return all(o == Outcome.PASS for by_config in self.outcomes.values() for o in by_config.values())

    def not_passed(self) -> list[str]:
        """Every run that did not PASS, as `protocol-config: OUTCOME`."""
        return [f"{protocol}-{config}: {o}" for protocol, by_config in self.outcomes.items()
                for config, o in by_config.items() if o != Outcome.PASS]


def run_all(out_dir: Path, backend: str = "sim", progress: SuiteProgress | None = None, *,
            settings: Mapping[str, Any] | None = None, overwrite: bool = False, workers: int | None = None,
            profile: str = "") -> SuiteResult:
    """Run the suite into out_dir/<protocol>-<config>/ and write the summary into out_dir;
    with a `profile` (params.PROFILES: "paper"), every protocol on <profile>-<config> too, set
    beside the nominal figures and the paper's. `settings`: the backend's own options, given to
    every run (the simulator's seed).

    out_dir is a RunFolder: a suite already there is refused unless `overwrite` (moved aside)."""
    if profile and profile not in PROFILES:
        raise ConfigError(f"--profile: '{profile}' is not one of: {', '.join(PROFILES)}")
    with RunFolder(out_dir, overwrite=overwrite, holds=holds_suite) as folder:
        return _run_all(folder, backend, dict(settings or {}), progress, workers, profile)


def _run_all(folder: RunFolder, backend: str, settings: dict[str, Any], progress: SuiteProgress | None,
             workers: int | None, profile: str = "") -> SuiteResult:
    out_dir = folder.path
    protocols = [name for name in builtin_protocols() if name in PAPER_PROTOCOLS]
    again = sorted({protocol for protocol, _, _ in CONTROLLER_ROWS})
    plan = [(n, c, load_params(c), f"{n}-{c}") for n in protocols for c in CONFIGS]
    plan += [(n, f"{c}-scheduled", with_controller(load_params(c), "scheduled"), f"{n}-{c}-scheduled")
             for n in again for c in CONFIGS]
    if profile:
        plan += [(n, f"{profile}-{c}", load_params(f"{profile}-{c}"), f"{n}-{profile}-{c}")
                 for n in protocols for c in CONFIGS]
    jobs = [RunJob(n, p, out_dir / sub, backend, settings) for n, _, p, sub in plan]
    # run_jobs runs them in processes of their own, but a real-time bench's one after the other.
    in_workers = workers != 1 and not backend_plugin(backend).load().realtime

    def ran(label: str, done: int, total: int) -> None:
        if done == 1 and in_workers:
            # This process only waits for the runs: it loads the summary's figures' code now, not
            # after them. Once the first result is in, the modules unpickling one needs (pandas)
            # are loaded: no other thread imports with this one (concurrent imports can deadlock).
            threading.Thread(target=importlib.import_module, args=("rrsea_bench.sweep.suite_plots",),
                             daemon=True).start()
        if progress:
            progress(label, done, total)

    t0 = time.perf_counter()
    try:  # in parallel on this machine's cores; a bench runs them one after the other
        results = run_jobs(jobs, workers=workers, progress=ran)
    finally:
        if any((j.out_dir / "run.mcap").exists() for j in jobs):  # a run happened: keep the folder
            folder.start()
    t1 = time.perf_counter()
    metrics: Table = {}
    outcomes: dict[str, dict[str, str]] = {}
    scheduled: Table = {}
    profiled: Table = {}
    profile_outcomes: dict[str, dict[str, str]] = {}
    runs: dict[tuple[str, str], RunResult] = {}
    for (name, config, _, _), result in zip(plan, results, strict=True):
        if profile and config.startswith(f"{profile}-"):  # beside the suite, not in its verdict
            profiled.setdefault(name, {})[config.removeprefix(f"{profile}-")] = result.metrics
            profile_outcomes.setdefault(name, {})[config] = result.analysis.outcome
            continue
        runs[(name, config)] = result
        outcomes.setdefault(name, {})[config] = result.analysis.outcome
        if config.endswith("-scheduled"):
            scheduled.setdefault(name, {})[config.removesuffix("-scheduled")] = result.metrics
        else:
            metrics.setdefault(name, {})[config] = result.metrics
    suite = SuiteResult(out_dir, metrics, outcomes, scheduled=scheduled, profile=profile,
                        profiled=profiled, profile_outcomes=profile_outcomes,
                        sim_s=sum(r.sim_s for r in results), wall_s=sum(r.wall_s for r in results))
    suite.comparison = compare_with_paper(metrics, profiled if profile else None)
    suite.trends = paper_trends(metrics)
    from rrsea_bench.sweep.suite_plots import summary_figures

    suite.figures = summary_figures(runs, out_dir)
    write_summary(suite)
    suite.phases_s = {"runs": t1 - t0, "summary": time.perf_counter() - t1}
    return suite


def ours(metrics: Table, protocol: str, metric: str,
         config: str) -> float:
    """Our figure for one paper row; "min" is the smallest over the configurations."""
    by_config = metrics.get(protocol, {})
    if config == "min":
        values = [m[metric] for m in by_config.values() if math.isfinite(m.get(metric, math.nan))]
        return min(values) if values else math.nan
    return by_config.get(config, {}).get(metric, math.nan)


def compare_with_paper(metrics: Table, profiled: Table | None = None) -> list[dict[str, Any]]:
    """Each paper figure beside ours; with a profile's runs, beside theirs too, and whether the
    profile was fitted to that figure or predicts it."""
    rows = []
    for fig in FIGURES:
        value = ours(metrics, fig.protocol, fig.metric, fig.config)
        ratio = value / fig.value if math.isfinite(value) and fig.value else math.nan
        row = {"protocol": fig.protocol, "metric": fig.metric, "config": fig.config,
               "what": fig.what, "unit": fig.unit, "paper": fig.value, "ours": value,
               "ratio": ratio, "beyond_factor_2": not (0.5 <= ratio <= 2.0)}
        if profiled is not None:
            theirs = ours(profiled, fig.protocol, fig.metric, fig.config)
            profile_ratio = theirs / fig.value if math.isfinite(theirs) and fig.value else math.nan
            row |= {"profile": theirs, "profile_ratio": profile_ratio,
                    "profile_beyond_factor_2": not (0.5 <= profile_ratio <= 2.0),
                    "profile_role": role_in_profile(fig.protocol, fig.metric, fig.config)}
        rows.append(row)
    return rows


def paper_trends(metrics: Table) -> list[dict[str, Any]]:
    """The paper's qualitative findings, each checked against our measured figures."""
    def m(protocol: str, config: str, metric: str) -> float:
        return ours(metrics, protocol, metric, config)

    checks = []

    def check(claim: str, holds: bool, evidence: str) -> None:
        checks.append({"claim": claim, "holds": bool(holds), "evidence": evidence})

    points = [(m("chirp_open_loop", c, f"stiffness_{level}_nm_per_deg"),
               m("chirp_open_loop", c, f"bandwidth_{level}_hz"), f"{c}/{level}")
              for c in CONFIGS for level in ("low", "high")]
    finite = [(k, bw, label) for k, bw, label in points if math.isfinite(k) and math.isfinite(bw)]
    r = (float(np.corrcoef([math.sqrt(k) for k, _, _ in finite], [bw for _, bw, _ in finite])[0, 1])
         if len(finite) >= 3 else math.nan)
    check("open-loop bandwidth grows with √K_eq at the operating point (correlation ≥ 0.9)",
          r >= 0.9, f"r = {r:.3f} over " + ", ".join(
              f"{label} {k:.2f} N·m/° → {bw:.1f} Hz" for k, bw, label in points))
    ol = {c: (m("chirp_open_loop", c, "bandwidth_low_hz"), m("chirp_open_loop", c, "bandwidth_high_hz"))
          for c in CONFIGS}
    check("open-loop bandwidth rises with torque in every configuration (paper Fig. 7a/c)",
          all(ol[c][1] > ol[c][0] for c in CONFIGS),
          "; ".join(f"{c}: {lo:.1f} → {hi:.1f} Hz" for c, (lo, hi) in ol.items()))
    low_level = [ol[c][0] for c in CONFIGS]
    check("open-loop bandwidth at low torque rises from high to low nonlinearity (stiffer at rest)",
          low_level[0] < low_level[1] < low_level[2],
          ", ".join(f"{c} {v:.1f} Hz" for c, v in zip(CONFIGS, low_level, strict=True)))
    for mode in ("phri_passive", "phri_transparent"):
        t_hi, t_lo = m(mode, "high", "rms_torque_error_nm"), m(mode, "low", "rms_torque_error_nm")
        d_hi, d_lo = m(mode, "high", "rms_deflection_error_deg"), m(mode, "low", "rms_deflection_error_deg")
        label = mode.removeprefix("phri_")
        check(f"{label}: high nonlinearity gives the lower interaction torque", t_hi < t_lo,
              f"high {t_hi:.3f} vs low {t_lo:.3f} N·m RMS")
        check(f"{label}: high nonlinearity gives the larger deflection", d_hi > d_lo,
              f"high {d_hi:.3f} vs low {d_lo:.3f}° RMS")
    rms = {c: m("sine_tracking", c, "rms_error_nm") for c in CONFIGS}
    check("sine tracking RMS within the paper's range (0.095-0.143 N·m, within a factor 2)",
          all(0.095 / 2 <= v <= 0.143 * 2 for v in rms.values()),
          ", ".join(f"{c} {v:.3f} N·m" for c, v in rms.items()))
    return checks


def controller_comparison(suite: SuiteResult) -> list[dict[str, Any]]:
    """The constant-gain and the scheduled controller on the same runs, figure by figure."""
    rows = []
    for protocol, metric, what in CONTROLLER_ROWS:
        for config in CONFIGS:
            pi = ours(suite.metrics, protocol, metric, config)
            scheduled = ours(suite.scheduled, protocol, metric, config)
            rows.append({"what": what, "config": config, "pi": pi, "scheduled": scheduled})
    def lowest(table: Table) -> float:
        return min(ours(table, "chirp_closed_loop", metric, "min")
                   for metric in ("bandwidth_low_hz", "bandwidth_high_hz"))

    rows.append({"what": "lowest closed-loop bandwidth (Hz)", "config": "all",
                 "pi": lowest(suite.metrics), "scheduled": lowest(suite.scheduled)})
    return rows


def write_summary(suite: SuiteResult) -> None:
    payload = {"metrics": suite.metrics, "outcomes": suite.outcomes,
               "scheduled": suite.scheduled, "controllers": controller_comparison(suite),
               **({"profile": suite.profile, "profiled": suite.profiled,
                   "profile_outcomes": suite.profile_outcomes} if suite.profile else {}),
               "comparison": suite.comparison, "trends": suite.trends,
               "figures": [p.name for p in suite.figures],
               "sim_s": suite.sim_s, "wall_s": suite.wall_s}
    write_atomic(suite.out_dir / "summary.json", json.dumps(payload, indent=2, default=float) + "\n")
    markdown = summary_markdown(suite)
    write_atomic(suite.out_dir / "summary.md", markdown)
    write_summary_page(markdown, suite.out_dir, verdict=Outcome.PASS if suite.all_passed else Outcome.FAIL,
                       why="every run PASSed" if suite.all_passed
                       else "not PASS: " + ", ".join(suite.not_passed()))


def summary_markdown(suite: SuiteResult) -> str:
    lines = ["# rrsea-bench suite: our figures beside the paper's", "",
             f"{len(suite.outcomes)} protocols × {len(CONFIGS)} configurations, "
             f"{suite.sim_s:.0f} s simulated in {suite.wall_s:.0f} s of runs.", "",
             "## The paper's figures (its §IV)", ""]
    if suite.profile:
        lines += [f"Beside the nominal simulator, the `{suite.profile}` profile "
                  f"(calib/{suite.profile}.toml): fitted to the figures marked so, predicting the "
                  "others (docs/model.md).", "",
                  f"| protocol | figure | config | paper | ours | ours / paper | {suite.profile} profile "
                  f"| profile / paper | profile was |", "|---|---|---|---|---|---|---|---|---|"]
    else:
        lines += ["| protocol | figure | config | paper | ours | ours / paper |", "|---|---|---|---|---|---|"]
    for row in suite.comparison:
        flag = " **beyond 2×**" if row["beyond_factor_2"] else ""
        line = (f"| {row['protocol']} | {row['what']} | {row['config']} | "
                f"{row['paper']:g} {row['unit']} | {row['ours']:.3g} {row['unit']} | "
                f"{row['ratio']:.2f}{flag} |")
        if suite.profile:
            flag = " **beyond 2×**" if row["profile_beyond_factor_2"] else ""
            line += (f" {row['profile']:.3g} {row['unit']} | {row['profile_ratio']:.2f}{flag} | "
                     f"{row['profile_role']} |")
        lines.append(line)
    lines += ["", "## The paper's trends, checked on our data", ""]
    for t in suite.trends:
        lines.append(f"- {'holds' if t['holds'] else '**does not hold**'}: {t['claim']} ({t['evidence']})")
    if suite.profile:
        lines += ["", f"With the `{suite.profile}` profile:", ""]
        for t in paper_trends(suite.profiled):
            lines.append(f"- {'holds' if t['holds'] else '**does not hold**'}: {t['claim']} "
                         f"({t['evidence']})")
    lines += ["", "## Constant-gain (the paper's) vs scheduled torque control", "",
              "| figure | config | pi | scheduled | scheduled / pi |", "|---|---|---|---|---|"]
    for row in controller_comparison(suite):
        pi, sch = row.get("pi", math.nan), row.get("scheduled", math.nan)
        ratio = f"{sch / pi:.2f}" if pi and math.isfinite(pi) else "–"
        lines.append(f"| {row['what']} | {row['config']} | {pi:.3g} | {sch:.3g} | {ratio} |")
    columns = [*CONFIGS, *(f"{c}-scheduled" for c in CONFIGS)]
    verdict = Outcome.PASS if suite.all_passed else f"FAIL: {', '.join(suite.not_passed())}"
    lines += ["", "## Every run", "", f"Verdict: {verdict}", "",
              "| protocol | " + " | ".join(columns) + " |", "|---|" + "---|" * len(columns)]
    for protocol, by_config in suite.outcomes.items():
        lines.append(f"| {protocol} | " + " | ".join(
            f"[{by_config[c]}]({protocol}-{c}/metrics.json)" if c in by_config else "–"
            for c in columns) + " |")
    if suite.profile:
        lines += ["", f"The `{suite.profile}` profile's runs (beside the verdict, not in it):", "",
                  "| protocol | " + " | ".join(f"{suite.profile}-{c}" for c in CONFIGS) + " |",
                  "|---|" + "---|" * len(CONFIGS)]
        for protocol, by_config in suite.profile_outcomes.items():
            lines.append(f"| {protocol} | " + " | ".join(
                f"[{by_config[f'{suite.profile}-{c}']}]({protocol}-{suite.profile}-{c}/metrics.json)"
                for c in CONFIGS) + " |")
    lines += ["", "## Peers the paper compares with", ""]
    lines += [f"- {who}: {what}" for who, what in PEERS]
    lines += ["", "## Figures", ""] + [f"![{p.stem}]({p.name})" for p in suite.figures]
    return "\n".join(lines) + "\n"
