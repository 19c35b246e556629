"""A sweep's results: DIR/results.parquet, DIR/summary.md and the figures beside them."""

from __future__ import annotations

import io
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from rrsea_bench.log.folder import safe_name, save_figure, write_atomic
from rrsea_bench.protocol import load_protocol
from rrsea_bench.report.summary_page import write_summary_page
from rrsea_bench.types import Limit, Outcome

if TYPE_CHECKING:
    from rrsea_bench.sweep.spec import SweepSpec

MAX_METRICS = 4  # metrics drawn per protocol against the swept fields


@dataclass
class SweepResult:
    out_dir: Path
    spec: SweepSpec
    rows: list[dict[str, Any]]
    total: int
    ran: int            # runs done by this call (the rest came from --resume)
    wall_s: float
    figures: list[Path] = field(default_factory=list)

    @property
    def complete(self) -> bool:
        return len(self.rows) == self.total

    @property
    def all_passed(self) -> bool:
        return self.complete and all(r["outcome"] == Outcome.PASS for r in self.rows)


def results_frame(rows: list[dict[str, Any]]) -> Any:
    """One row per point and protocol: swept values, every metric (metric.*), outcome, seed."""
    import pandas as pd

    return pd.DataFrame(rows)


def write_parquet(rows: list[dict[str, Any]], path: Path) -> None:
    """results.parquet, whole or not at all. Raises OutputError."""
    buf = io.BytesIO()
    results_frame(rows).to_parquet(buf, index=False)
    write_atomic(path, buf.getvalue(), "--out")


def write_report(result: SweepResult) -> None:
    out = result.out_dir
    write_parquet(result.rows, out / "results.parquet")
    frame = pd.DataFrame(result.rows)
    figures: list[Path] = []
    if not frame.empty and result.complete:  # an interrupted sweep: its table now, figures at the end
        limits = protocol_limits(result.spec)
        figures += metric_figures(frame, result.spec, limits, out)
        figures.append(yield_figure(frame, result.spec, out / "yield.png"))
        pareto = pareto_figure(frame, result.spec, limits, out / "pareto.png")
        if pareto:
            figures.append(pareto)
    result.figures = figures
    markdown = summary_markdown(result, frame)
    write_atomic(out / "summary.md", markdown, "--out")
    outcome = (Outcome.PASS if result.all_passed else Outcome.FAIL) if result.complete else "unjudged"
    write_summary_page(markdown, out, verdict=outcome, why=(
        "every point PASSed" if outcome == Outcome.PASS else "points outside their limits: the yield below"
        if outcome == Outcome.FAIL else "interrupted: the points that finished"))


def protocol_limits(spec: SweepSpec) -> dict[str, dict[str, Limit]]:
    out = {}
    for p in spec.protocols:
        proto = load_protocol(p)
        out[proto.name] = dict(proto.spec.limits)
    return out


def _metrics_of(frame: pd.DataFrame, protocol: str, limits: dict[str, Limit]) -> list[str]:
    """The metrics with limits first (what decides PASS), then the others, of one protocol."""
    rows = frame[frame.protocol == protocol]
    present = [c.removeprefix("metric.") for c in rows.columns
               if c.startswith("metric.") and rows[c].notna().any()]
    limited = [m for m in limits if m in present]
    return limited + [m for m in present if m not in limited]


def yield_table(frame: pd.DataFrame, spec: SweepSpec) -> pd.DataFrame:
    """Share of PASS per grid point and protocol, and of points where every protocol passed."""
    keys = [*spec.grid] or ["grid_index"]
    frame = frame.assign(passed=frame.outcome == Outcome.PASS)
    by = frame.pivot_table(index=keys, columns="protocol", values="passed", aggfunc="mean")
    every = frame.groupby([*keys, "point"]).passed.all().groupby(keys).mean()
    by["all protocols"] = every
    return by


def summary_markdown(result: SweepResult, frame: pd.DataFrame) -> str:
    spec = result.spec
    lines = [f"# Sweep `{spec.name}`", ""]
    if spec.description:
        lines += [spec.description, ""]
    status = "complete" if result.complete else f"**incomplete**: {len(result.rows)} of {result.total} runs"
    points = result.total // max(len(spec.protocols), 1)
    controller = f", controller `{spec.controller}`" if spec.controller else ""
    grid = ", ".join(f"`{k}` ∈ {list(v)}" for k, v in spec.grid.items()) or "no grid"
    draws = (", ".join(f"`{k}` ~ {d.kind}({d.a:g}, {d.b:g})" for k, d in spec.random.items())
             or "no random draws")
    lines += [f"{result.total} runs: {len(spec.protocols)} protocols × {points} points ({_points(spec)}); "
              f"{status}. This call ran {result.ran} in {result.wall_s:.0f} s.",
              f"Configuration `{spec.config}`{controller}; seed {spec.seed}: sample s is the same unit "
              "(draws and simulator noise) at every grid point.", "", f"Swept: {grid}; {draws}", ""]
    if frame.empty:
        return "\n".join(lines) + "\n"
    counts = frame.groupby(["protocol", "outcome"]).size().unstack(fill_value=0)
    lines += ["## Outcomes", "", "| protocol | " + " | ".join(counts.columns) + " | yield |",
              "|---|" + "---|" * (len(counts.columns) + 1)]
    for proto, row in counts.iterrows():
        passed = row.get(Outcome.PASS, 0)
        lines.append(f"| {proto} | " + " | ".join(str(int(v)) for v in row)
                     + f" | {100 * passed / row.sum():.0f} % |")
    y = yield_table(frame, spec)
    lines += ["", "## Yield per grid point (share of samples that PASS)", "",
              "| " + " | ".join(map(str, [*(y.index.names), *y.columns])) + " |",
              "|" + "---|" * (len(y.index.names) + len(y.columns))]
    for idx, row in y.iterrows():
        idx = idx if isinstance(idx, tuple) else (idx,)
        lines.append("| " + " | ".join(f"{v:g}" if isinstance(v, float) else str(v) for v in idx) + " | "
                     + " | ".join("–" if math.isnan(v) else f"{100 * v:.0f} %" for v in row) + " |")
    limits = protocol_limits(spec)
    lines += ["", "## Metrics per grid point (mean ± sd over the samples)", ""]
    keys = [*spec.grid] or ["grid_index"]
    for proto in frame.protocol.unique():
        shown = _metrics_of(frame, proto, limits.get(proto, {}))[:MAX_METRICS]
        rows = frame[frame.protocol == proto]
        lines += [f"### {proto}", "", "| " + " | ".join([*keys, *shown]) + " |",
                  "|" + "---|" * (len(keys) + len(shown))]
        for idx, g in rows.groupby(keys):
            idx = idx if isinstance(idx, tuple) else (idx,)
            cells = []
            for m in shown:
                v = g[f"metric.{m}"].to_numpy(dtype=float)
                cells.append(f"{np.nanmean(v):.4g} ± {np.nanstd(v):.2g}" if np.isfinite(v).any() else "–")
            lines.append("| " + " | ".join(f"{v:g}" if isinstance(v, float) else str(v) for v in idx)
                         + " | " + " | ".join(cells) + " |")
        lines.append("")
    bad = frame[frame.outcome != Outcome.PASS]
    if len(bad):
        lines += ["## Runs that did not PASS", ""]
        for _, r in bad.head(30).iterrows():
            where = f" ([log]({r['run_dir']}))" if isinstance(r.get("run_dir"), str) else ""
            lines.append(f"- {r['point']} {r['protocol']}: {r['outcome']}: {r['failures']}{where}")
        if len(bad) > 30:
            lines.append(f"- … and {len(bad) - 30} more (results.parquet)")
        lines.append("")
    lines += ["## Figures", ""] + [f"![{p.stem}]({p.name})" for p in result.figures]
    return "\n".join(lines) + "\n"


def _points(spec: SweepSpec) -> str:
    sizes = [str(len(v)) for v in spec.grid.values()]
    return " × ".join(sizes or ["1"]) + f" grid × {spec.samples} samples"


def _figure(rows: int, cols: int, w: float = 4.0, h: float = 3.0) -> tuple[Any, Any]:
    from matplotlib.figure import Figure  # Agg canvas: no global backend

    fig = Figure(figsize=(w * cols, h * rows))
    axes = np.atleast_2d(fig.subplots(rows, cols, squeeze=False))
    return fig, axes


def _save(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    return save_figure(fig, path, "--out", 100)


def metric_figures(frame: pd.DataFrame, spec: SweepSpec, limits: dict[str, dict[str, Limit]],
                   out: Path) -> list[Path]:
    """Per protocol: each limited metric against each swept field, PASS/other coloured, limits dashed."""
    fields = list(spec.swept) or ["grid_index"]
    paths = []
    for proto in frame.protocol.unique():
        rows = frame[frame.protocol == proto]
        metrics = _metrics_of(frame, proto, limits.get(proto, {}))[:MAX_METRICS]
        if not metrics:
            continue
        fig, axes = _figure(len(metrics), len(fields))
        ok = (rows.outcome == Outcome.PASS).to_numpy()
        for r, m in enumerate(metrics):
            y = rows[f"metric.{m}"].to_numpy(dtype=float)
            for c, f in enumerate(fields):
                ax = axes[r, c]
                x = rows[f].to_numpy(dtype=float)
                ax.plot(x[ok], y[ok], "o", ms=4, color="tab:green", alpha=0.7, label=Outcome.PASS)
                ax.plot(x[~ok], y[~ok], "x", ms=5, color="tab:red", label="not PASS")
                limit = limits.get(proto, {}).get(m)
                for bound in (limit.min, limit.max) if limit else ():
                    if bound is not None:
                        ax.axhline(bound, color="k", ls="--", lw=0.8)
                if f in spec.grid:  # the mean over samples, per grid value
                    means = rows.groupby(f)[f"metric.{m}"].mean()
                    ax.plot(means.index.to_numpy(dtype=float), means.to_numpy(), "-", color="0.3", lw=1)
                ax.set_xlabel(f, fontsize=8)
                ax.set_ylabel(m, fontsize=8)
                ax.grid(alpha=0.3)
        axes[0, 0].legend(fontsize=7)
        fig.suptitle(f"{spec.name}: {proto}", fontsize=10)
        paths.append(_save(fig, out / f"metrics_{safe_name(proto)}.png"))
    return paths


def yield_figure(frame: pd.DataFrame, spec: SweepSpec, path: Path) -> Path:
    """Yield (share of samples that PASS) against each grid field, per protocol and overall."""
    fields = list(spec.grid) or ["grid_index"]
    fig, axes = _figure(1, len(fields))
    frame = frame.assign(passed=frame.outcome == Outcome.PASS)
    for c, f in enumerate(fields):
        ax = axes[0, c]
        for proto, rows in frame.groupby("protocol"):
            y = rows.groupby(f).passed.mean()
            ax.plot(y.index.to_numpy(dtype=float), 100 * y.to_numpy(), "o-", label=str(proto))
        every = frame.groupby([f, "point"]).passed.all().groupby(f).mean()
        ax.plot(every.index.to_numpy(dtype=float), 100 * every.to_numpy(), "k--", lw=1.5,
                label="all protocols")
        ax.set_ylim(-5, 105)
        ax.set_xlabel(f, fontsize=8)
        ax.set_ylabel("yield (% of samples that PASS)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"{spec.name}: yield", fontsize=10)
    return _save(fig, path)


def pareto_metrics(frame: pd.DataFrame, spec: SweepSpec, limits: dict[str, dict[str, Limit]]
                   ) -> tuple[str, str] | None:
    """The sweep's `pareto` pair, else the first metric of the first two protocols (or the first
    two of a single protocol)."""
    if spec.pareto:
        return spec.pareto
    protos = list(frame.protocol.unique())
    first = [[f"{p}.{m}" for m in _metrics_of(frame, p, limits.get(p, {}))] for p in protos]
    if len(protos) >= 2 and first[0] and first[1]:
        return first[0][0], first[1][0]
    if first and len(first[0]) >= 2:
        return first[0][0], first[0][1]
    return None


def pareto_front(x: np.ndarray, y: np.ndarray, sx: float = 1.0, sy: float = 1.0) -> np.ndarray:
    """Indices of the points no other point beats in both (sx, sy = +1 to minimise, −1 to maximise)."""
    a, b = sx * x, sy * y
    ok = np.isfinite(a) & np.isfinite(b)
    front = []
    for i in np.flatnonzero(ok):
        dominated = (a[ok] <= a[i]) & (b[ok] <= b[i]) & ((a[ok] < a[i]) | (b[ok] < b[i]))
        if not dominated.any():
            front.append(i)
    return np.array(front, dtype=int)


def better_sense(limits: dict[str, dict[str, Limit]], name: str) -> float:
    """+1 where less of `protocol.metric` is better, −1 where more is: a metric only bounded from
    below (a bandwidth, a margin) is to be raised; an error, or one without limits, lowered."""
    proto, metric = name.split(".", 1)
    limit = limits.get(proto, {}).get(metric)
    return -1.0 if limit is not None and limit.min is not None and limit.max is None else 1.0


def pareto_figure(frame: pd.DataFrame, spec: SweepSpec, limits: dict[str, dict[str, Limit]],
                  path: Path) -> Path | None:
    """One dot per point: two metrics that trade off, the non-dominated points joined."""
    pair = pareto_metrics(frame, spec, limits)
    if pair is None:
        return None
    cols = []
    for name in pair:
        proto, metric = name.split(".", 1)
        rows = frame[frame.protocol == proto].set_index("point")
        if f"metric.{metric}" not in rows:
            return None
        cols.append(rows[f"metric.{metric}"].rename(name))
    both = pd.concat(cols, axis=1).dropna()
    if both.empty:
        return None
    x, y = both[pair[0]].to_numpy(dtype=float), both[pair[1]].to_numpy(dtype=float)
    front = pareto_front(x, y, better_sense(limits, pair[0]), better_sense(limits, pair[1]))
    fig, axes = _figure(1, 1, 6.0, 4.5)
    ax = axes[0, 0]
    colour_by = next(iter(spec.grid), None)
    if colour_by:
        first = frame.drop_duplicates("point").set_index("point")[colour_by].reindex(both.index)
        sc = ax.scatter(x, y, c=first.to_numpy(dtype=float), s=18, cmap="viridis")
        fig.colorbar(sc, ax=ax, label=colour_by)
    else:
        ax.scatter(x, y, s=18)
    order = front[np.argsort(x[front])]
    ax.plot(x[order], y[order], "r-o", ms=6, mfc="none", label="Pareto front")
    ax.set_xlabel(pair[0])
    ax.set_ylabel(pair[1])
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"{spec.name}: {len(front)} of {len(x)} points not beaten on both", fontsize=10)
    return _save(fig, path)
