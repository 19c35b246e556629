"""`run impedance_range`: the Z-width map (Colgate & Brown 1994), the virtual stiffness and damping
an actuator renders stably with a person at the handle, measured point by point on each
configuration and set beside what its linearised loop predicts (design/port.py).

Each (K_v, B_v) of the protocol's [impedance] grid is a run of its own (OUT/<config>-k<K>-b<B>/),
rendering τ_d = −K_v·q − B_v·q̇ while the person moves the handle. A point is stable when its run
PASSes: it completed, and the oscillation the motion does not explain stayed within the protocol's
limits. One a safety limit stopped (it rang up to a deflection or speed limit) is not, and its
reason is kept. A row's boundary is the largest K_v rendered stably with every softer K_v of the
row stable too. OUT/zwidth.json, zwidth.png (the maps overlaid) and summary.md hold the result;
OUT/zwidth-<config>.json each map alone, with the unit it measured: the catalogue's entry for the
map (records/ingest.py read_map), so `runs trend` follows a map's figures across units.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rrsea_bench.design.port import PortModel
from rrsea_bench.errors import ConfigError
from rrsea_bench.log.folder import RunFolder, holds_suite, write_atomic
from rrsea_bench.measurements import ZWIDTH_MAP, ZWIDTH_MAP_KIND
from rrsea_bench.model.params import ActuatorParams
from rrsea_bench.model.spring import SpringModel
from rrsea_bench.protocol import Protocol, RenderedImpedance
from rrsea_bench.report.summary_page import write_summary_page
from rrsea_bench.result import RunRecord, RunResult
from rrsea_bench.sweep.engine import RunJob, run_jobs
from rrsea_bench.types import Outcome

GridProgress = Callable[[str, int, int], None]
PREDICTION_POINTS = 41   # damping values the predicted boundary is drawn through


@dataclass(frozen=True)
class ZWidthPoint:
    """One grid point's run and verdict."""

    stiffness_nm_per_rad: float
    damping_nms_per_rad: float
    outcome: str
    reason: str                       # why it is not stable; "" when it is
    folder: str                       # the run's folder, in the grid's
    metrics: dict[str, float]
    predicted_spectral_radius: float  # the linearised loop's largest |pole|: < 1 predicts stable

    @property
    def stable(self) -> bool:
        return self.outcome == Outcome.PASS

    @property
    def predicted_stable(self) -> bool:
        return self.predicted_spectral_radius < 1.0


@dataclass
class ZWidthMap:
    """One configuration's grid: every point, and the boundary measured and predicted."""

    configuration: str
    controller: str
    spring_stiffness_nm_per_rad: float   # at rest, where the prediction linearises the spring
    points: list[ZWidthPoint]
    wall_s: float = 0.0   # its runs' loops, summed
    sim_s: float = 0.0
    predicted: dict[float, float] = field(default_factory=dict)   # B_v → predicted largest K_v
    predicted_curve: dict[float, float] = field(default_factory=dict)   # the same, finely in B_v

    def dampings(self) -> list[float]:
        return sorted({p.damping_nms_per_rad for p in self.points})

    def row(self, damping: float) -> list[ZWidthPoint]:
        """The points of one B_v, softest first."""
        return sorted((p for p in self.points if p.damping_nms_per_rad == damping),
                      key=lambda p: p.stiffness_nm_per_rad)

    def boundary(self) -> dict[float, float]:
        """B_v → the largest K_v of its row rendered stably with every softer one stable too
        (NaN: not even the softest)."""
        edges = {}
        for b in self.dampings():
            largest = math.nan
            for p in self.row(b):
                if not p.stable:
                    break
                largest = p.stiffness_nm_per_rad
            edges[b] = largest
        return edges

    def at_zero_damping(self, edges: dict[float, float]) -> float:
        """The figure at B_v = 0, or at the row nearest it."""
        return edges[min(edges, key=abs)] if edges else math.nan

    def stable_area(self) -> float:
        """∫ K_v,max(B_v) dB_v over the grid's dampings (trapezoids; an empty row counts 0):
        the stable region's area in the K_v–B_v plane, N·m/rad × N·m·s/rad."""
        edges = self.boundary()
        b = np.array(list(edges))
        k = np.nan_to_num(np.array(list(edges.values())), nan=0.0)
        return float(np.sum(0.5 * (k[1:] + k[:-1]) * np.diff(b))) if b.size > 1 else 0.0

    def summary(self) -> dict[str, Any]:
        edges = self.boundary()
        return {
            "configuration": self.configuration, "controller": self.controller,
            "spring_stiffness_nm_per_rad": self.spring_stiffness_nm_per_rad,
            "largest_stable_stiffness_nm_per_rad": self.at_zero_damping(edges),
            "predicted_largest_stable_stiffness_nm_per_rad": self.at_zero_damping(
                {b: self.predicted.get(b, math.nan) for b in edges}),
            "stable_area_nm2_s_per_rad2": self.stable_area(),
            "stable_points": sum(p.stable for p in self.points), "points": len(self.points),
            "agreeing_with_prediction": sum(p.stable == p.predicted_stable for p in self.points),
            "boundary": [{"damping_nms_per_rad": b, "stiffness_nm_per_rad": k,
                          "predicted_stiffness_nm_per_rad": self.predicted.get(b, math.nan)}
                         for b, k in edges.items()],
            "grid": [{"stiffness_nm_per_rad": p.stiffness_nm_per_rad,
                      "damping_nms_per_rad": p.damping_nms_per_rad, "stable": p.stable,
                      "outcome": p.outcome, "reason": p.reason, "folder": p.folder,
                      "predicted_spectral_radius": p.predicted_spectral_radius, "metrics": p.metrics}
                     for p in self.points],
        }


@dataclass
class ZWidthResult:
    out_dir: Path
    protocol: str
    maps: list[ZWidthMap]
    figure: Path | None = None


def point_folder(configuration: str, point: RenderedImpedance) -> str:
    return f"{configuration}-k{point.stiffness_nm_per_rad:g}-b{point.damping_nms_per_rad:g}"


def map_file(configuration: str) -> str:
    return f"zwidth-{configuration}.json"   # records/ingest.py MAP_FILES


def run_impedance_range(protocol: Protocol, configurations: Sequence[tuple[str, ActuatorParams]],
                        out_dir: Path, *, backend: str = "sim", settings: dict[str, Any] | None = None,
                        progress: GridProgress | None = None, overwrite: bool = False,
                        workers: int | None = None, record: RunRecord | None = None) -> ZWidthResult:
    """Every point of the protocol's [impedance] grid on every (name, parameters) configuration,
    into out_dir, then zwidth.json, zwidth.png, summary.md and each map's zwidth-<config>.json
    there. `record` (the unit measured, by whom, where) goes into every run's log and each map.

    out_dir is a RunFolder: a grid already there is refused unless `overwrite` (moved aside).
    A point's run stopped by a limit or a fault is a result: not stable, its reason kept. Raises
    ConfigError (the protocol renders no impedance, an option), KeyboardInterrupt and Terminated
    (a stop signal: the runs that finished are kept), OutputError."""
    grid = protocol.impedance_grid()
    if grid is None:
        raise ConfigError(f"{protocol.path}: 'mode' = {protocol.spec.mode!r}; an impedance range renders "
                          "the [impedance] grid of mode = \"impedance\"")
    plan = [(name, params, point) for name, params in configurations for point in grid.points()]
    record = record or RunRecord()
    started = dt.datetime.now(dt.UTC)
    with RunFolder(out_dir, overwrite=overwrite, holds=holds_suite) as folder:
        jobs = [RunJob(str(protocol.path), params, folder.path / point_folder(name, point), backend,
                       dict(settings or {}), impedance=point, record=record) for name, params, point in plan]
        try:
            results = run_jobs(jobs, workers=workers, progress=progress)
        finally:
            if any((j.out_dir / "run.mcap").exists() for j in jobs):   # a run happened: keep the folder
                folder.start()
        maps = [zwidth_map(name, params, [(point, result) for (n, _, point), result
                                          in zip(plan, results, strict=True) if n == name])
                for name, params in configurations]
        result = ZWidthResult(folder.path, protocol.name, maps)
        result.figure = zwidth_figure(result)
        write_atomic(folder.path / "zwidth.json", json.dumps(_strict({
            "protocol": protocol.name, "figure": result.figure.name,
            "maps": {m.configuration: m.summary() for m in maps}}), indent=2) + "\n")
        for m in maps:
            write_atomic(folder.path / map_file(m.configuration),
                         json.dumps(_strict(map_record(m, protocol.name, backend, started, record)),
                                    indent=2) + "\n")
        markdown = summary_markdown(result)
        write_atomic(folder.path / "summary.md", markdown)
        write_summary_page(markdown, folder.path)
        return result


def map_record(m: ZWidthMap, protocol: str, backend: str, started: dt.datetime,
               record: RunRecord) -> dict[str, Any]:
    """One map as the catalogue reads it: what measured it, on which unit, and its figures."""
    from rrsea_bench import __version__
    from rrsea_bench.runner import git_commit

    summary = m.summary()
    return {"kind": ZWIDTH_MAP_KIND, "protocol": protocol, "configuration": m.configuration,
            "controller": m.controller, "backend": backend,
            "started_utc": started.isoformat(timespec="seconds"), "version": __version__,
            "git_commit": git_commit(), "record": dataclasses.asdict(record),
            "wall_s": m.wall_s, "sim_s": m.sim_s,
            "metrics": {m.name: summary[m.name] for m in ZWIDTH_MAP},
            "units": {m.name: m.unit for m in ZWIDTH_MAP}, "map": summary}


def zwidth_map(name: str, params: ActuatorParams, runs: Sequence[tuple[RenderedImpedance, RunResult]]
               ) -> ZWidthMap:
    """One configuration's map from its points' runs, each beside the linearised loop's poles at
    the spring's stiffness at rest (where the person holding still leaves it)."""
    k = float(SpringModel.from_params(params.spring).stiffness_nm_per_rad(0.0))
    model = PortModel(params)
    points = [ZWidthPoint(point.stiffness_nm_per_rad, point.damping_nms_per_rad, str(result.outcome),
                          "" if result.passed else result.reason, result.out_dir.name,
                          {m: v for m, v in result.metrics.items() if not m.startswith("timing.")},
                          model.spectral_radius(k, point.stiffness_nm_per_rad, point.damping_nms_per_rad))
              for point, result in runs]
    m = ZWidthMap(name, params.controller.kind, k, points, wall_s=sum(r.wall_s for _, r in runs),
                  sim_s=sum(r.sim_s for _, r in runs))
    dampings = m.dampings()
    m.predicted = predicted_boundary(model, k, dampings)
    fine = np.linspace(min(dampings), max(dampings), PREDICTION_POINTS) if len(dampings) > 1 else dampings
    m.predicted_curve = predicted_boundary(model, k, [float(b) for b in fine])
    return m


def predicted_boundary(model: PortModel, k: float, dampings: Sequence[float]) -> dict[float, float]:
    """B_v → the largest K_v the linearised loop renders stably, at each damping given."""
    return {b: model.largest_stable_stiffness(k, b) for b in dampings}


def _strict(value: Any) -> Any:
    """NaN and infinity as null: metrics.json's rule, strict JSON."""
    if isinstance(value, dict):
        return {k: _strict(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_strict(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def summary_markdown(result: ZWidthResult) -> str:
    lines = [f"# {result.protocol}: the impedances rendered stably (Z-width)", "",
             "Each point one run; **S** stable (it completed without an oscillation beyond the limit), "
             "**×** not (the reason in zwidth.json and its folder); (p) where the linearised loop "
             "(design/port.py) predicts otherwise.", "",
             "| configuration | controller | spring at rest | largest stable K_v at B_v ≈ 0 | predicted | "
             "stable area |", "|---|---|---|---|---|---|"]
    for m in result.maps:
        s = m.summary()
        lines.append(f"| {m.configuration} | {m.controller} | {m.spring_stiffness_nm_per_rad:.1f} N·m/rad | "
                     f"{_number(s['largest_stable_stiffness_nm_per_rad'])} N·m/rad | "
                     f"{_number(s['predicted_largest_stable_stiffness_nm_per_rad'])} N·m/rad | "
                     f"{s['stable_area_nm2_s_per_rad2']:.3g} |")
    for m in result.maps:
        dampings = m.dampings()
        lines += ["", f"## {m.configuration}", "",
                  "| K_v (N·m/rad) \\ B_v (N·m·s/rad) | " + " | ".join(f"{b:g}" for b in dampings) + " |",
                  "|---|" + "---|" * len(dampings)]
        by_point = {(p.stiffness_nm_per_rad, p.damping_nms_per_rad): p for p in m.points}
        for kv in sorted({p.stiffness_nm_per_rad for p in m.points}, reverse=True):
            cells = []
            for b in dampings:
                p = by_point.get((kv, b))
                cells.append("" if p is None else ("S" if p.stable else "×")
                             + ("" if p.stable == p.predicted_stable else " (p)"))
            lines.append(f"| {kv:g} | " + " | ".join(cells) + " |")
        lines += ["", "| point | outcome | why |", "|---|---|---|"] + [
            f"| [K_v {p.stiffness_nm_per_rad:g}, B_v {p.damping_nms_per_rad:g}]({p.folder}/metrics.json) | "
            f"{p.outcome} | {p.reason.replace('|', '/')} |" for p in m.points]
    if result.figure is not None:
        lines += ["", "## The maps overlaid", "", f"![Z-width maps]({result.figure.name})"]
    return "\n".join(lines) + "\n"


def _number(x: float | None) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{x:.3g}"


COLOURS = {"high": "tab:red", "medium": "tab:green", "low": "tab:blue"}


def zwidth_figure(result: ZWidthResult) -> Path:
    """The maps overlaid in the K_v–B_v plane: each point stable (●) or not (×), the measured
    boundary (solid) and the predicted one (dashed), one colour a configuration."""
    from matplotlib.figure import Figure

    from rrsea_bench.analysis.plots import save_figure

    fig = Figure(figsize=(7.5, 6.5))
    ax = fig.subplots()
    others = iter(("tab:purple", "tab:orange", "tab:brown", "tab:gray"))
    dampings = sorted({p.damping_nms_per_rad for m in result.maps for p in m.points})
    # The maps share their grid: each configuration's markers a little aside, so none hides another.
    step = min(np.diff(dampings)) if len(dampings) > 1 else 1.0
    for n, m in enumerate(result.maps):
        colour = COLOURS.get(m.configuration) or next(others, "black")
        aside = (n - (len(result.maps) - 1) / 2) * 0.12 * step
        for stable, marker in ((True, "o"), (False, "x")):
            chosen = [p for p in m.points if p.stable == stable]
            ax.scatter([p.damping_nms_per_rad + aside for p in chosen],
                       [p.stiffness_nm_per_rad for p in chosen], marker=marker, color=colour, s=22,
                       alpha=1.0 if stable else 0.55, zorder=3)
        edges = m.boundary()
        ax.plot(list(edges), list(edges.values()), color=colour, lw=1.8,
                label=f"{m.configuration}: {m.controller}, "
                      f"spring {m.spring_stiffness_nm_per_rad:.0f} N·m/rad at rest")
        ax.plot(list(m.predicted_curve), list(m.predicted_curve.values()), color=colour, lw=1.2, ls="--")
    stiffnesses = [p.stiffness_nm_per_rad for m in result.maps for p in m.points]
    if stiffnesses and min(stiffnesses) > 0:
        ax.set_yscale("log")
    ax.plot([], [], "ko", ms=5, label="stable (● ; × not)")
    ax.plot([], [], "k-", lw=1.8, label="measured boundary")
    ax.plot([], [], "k--", lw=1.2, label="predicted (linearised loop, no friction)")
    ax.set_xlabel("virtual damping B_v (N·m·s/rad)")
    ax.set_ylabel("virtual stiffness K_v (N·m/rad)")
    ax.set_title("Impedances rendered stably with a person at the handle (Z-width)")
    ax.grid(True, which="both", alpha=0.3)
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=7.5, loc="lower center", ncol=2, frameon=False)
    fig.tight_layout(rect=(0.0, 0.12, 1.0, 1.0))
    return save_figure(fig, result.out_dir / "zwidth.png", layout=False)
