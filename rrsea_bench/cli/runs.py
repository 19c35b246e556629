"""The `runs` commands: the catalogue of every run, to find, show, compare, trend and export.

A Typer app of its own; rrsea_bench.cli.app mounts it as `rrsea-bench runs`. Every error is one line
naming the file or option, exit 2 (as the other commands).
"""

from __future__ import annotations

import io
import json
import math
import re
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from rrsea_bench.cli.output import EXIT_USAGE, console, err_console, fail, shown
from rrsea_bench.errors import BenchError, ConfigError, DataError
from rrsea_bench.log.folder import check_writable_file, folder_path, output_path, refuse_inputs, write_atomic
from rrsea_bench.types import Outcome

if TYPE_CHECKING:  # the catalogue (SQLAlchemy), JUnit XML, tables: imported when a `runs` command runs
    from rrsea_bench.records.catalog import Catalog
    from rrsea_bench.records.schema import Metric, RunEntry
    from rrsea_bench.result import Output, RunResult


app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="The catalogue of every run: find, show, compare, trend, export, site.")

CatalogOption = Annotated[str | None, typer.Option(
    "--catalog", help="an SQLite file or postgresql://user@host/db (default runs/catalog.sqlite)")]
JsonOption = Annotated[bool, typer.Option("--json", help="print JSON instead of a table")]
JunitOption = Annotated[Path | None, typer.Option("--junit", help="also write these runs as JUnit XML here")]


def _open(given: str | None, create: bool = False) -> Catalog:
    from rrsea_bench.records.catalog import Catalog

    return Catalog(given, create=create)


def print_json(payload: object) -> None:
    """Strict JSON on stdout (a non-finite number is null): for scripts and other tools."""
    text = json.dumps(_finite(payload), indent=2, ensure_ascii=False, allow_nan=False)
    # C1 controls (U+0080-U+009F: U+009B is ESC [) appear only inside strings: \u escapes there.
    typer.echo(re.sub("[\x7f-\x9f]", lambda m: f"\\u{ord(m.group()):04x}", text))


def _finite(value: object) -> object:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


@app.command("import")
def import_(
    folder: Annotated[Path, typer.Argument(help="a folder of runs: every MCAP log and calibration under it")],
    catalog: CatalogOption = None,
    as_json: JsonOption = False,
) -> None:
    """Rebuild the catalogue from the MCAP logs under a folder (the logs are the truth)."""
    try:
        with _open(catalog, create=True) as cat:
            report = cat.import_tree(folder)
            name = cat.name
    except BenchError as e:
        raise fail(str(e)) from e
    if as_json:
        print_json({"catalog": name, "runs": report.runs, "calibrations": report.calibrations,
                     "skipped": report.skipped, "unjudged": report.warnings, "pruned": report.pruned})
    else:
        for line in report.skipped:
            err_console.print(f"[yellow]skipped:[/] {shown(line)}", highlight=False, soft_wrap=True)
        for line in report.warnings:
            err_console.print(f"[yellow]warning:[/] {shown(line)}", highlight=False, soft_wrap=True)
        pruned = f", {report.pruned} whose log is gone forgotten" if report.pruned else ""
        console.print(f"indexed {len(report.runs)} runs and {len(report.calibrations)} calibrations from "
                      f"{shown(str(folder))} into {shown(name)}{pruned}", highlight=False)
    if report.skipped:   # the others are indexed; what was not is bad input, said above
        raise typer.Exit(EXIT_USAGE)


@app.command("list")
def list_(
    unit: Annotated[list[str] | None, typer.Option("--unit", help="the unit's serial (repeatable)")] = None,
    protocol: Annotated[list[str] | None, typer.Option("--protocol", help="protocol name (repeatable)")]
    = None,
    outcome: Annotated[list[str] | None, typer.Option(
        "--outcome", help="PASS, FAIL, ABORTED, ERROR or unjudged (repeatable)")] = None,
    since: Annotated[str | None, typer.Option("--since", help="started on or after: YYYY-MM-DD or ISO time")]
    = None,
    limit: Annotated[int | None, typer.Option("--limit", min=1, max=2**62, help="the newest this many")]
    = None,
    catalog: CatalogOption = None,
    as_json: JsonOption = False,
    junit: JunitOption = None,
) -> None:
    """Runs in the catalogue, newest first, filtered by unit, protocol, outcome and date."""
    from rich.table import Table

    from rrsea_bench.records.junit import write_junit

    try:
        junit_path = _junit_output(junit, catalog, as_json)
        from rrsea_bench.records.schema import parse_since

        when = parse_since(since) if since is not None else None
        with _open(catalog) as cat:
            found = cat.find(unit=unit or (), protocol=protocol or (), outcome=outcome or (), since=when,
                             limit=limit, with_metrics=as_json or junit_path is not None)
            name = cat.name
        if junit_path is not None:
            write_junit([result_of(e) for e in found], junit_path)
    except BenchError as e:
        raise fail(str(e)) from e
    if as_json:
        print_json([e.to_dict() for e in found])
        return
    table = Table("id", "started (UTC)", "protocol", "unit", "operator", "station", "outcome", "note",
                  title=f"{len(found)} runs in {name}")
    for run in found:
        table.add_row(str(run.id), _when(run), shown(run.protocol or ""), shown(run.unit_serial or ""),
                      shown(run.operator or ""), shown(run.station or ""), _outcome(run.outcome),
                      shown(run.note or ""))
    console.print(table)


@app.command("show")
def show(
    run_id: Annotated[int, typer.Argument(metavar="ID", min=1, max=2**63 - 1,
                                          help="the run's id (runs list)")],
    catalog: CatalogOption = None,
    as_json: JsonOption = False,
    junit: JunitOption = None,
) -> None:
    """One run: where, when, on which unit, by whom; its metrics with units and limits."""
    from rich.table import Table

    from rrsea_bench.records.junit import write_junit

    try:
        junit_path = _junit_output(junit, catalog, as_json)
        with _open(catalog) as cat:
            entry = cat.get(run_id)
        if junit_path is not None:
            write_junit([result_of(entry)], junit_path)
    except BenchError as e:
        raise fail(str(e)) from e
    if as_json:
        print_json(entry.to_dict())
        return
    about = Table.grid(padding=(0, 2))
    for key, value in entry.to_dict().items():
        if key != "metrics" and value not in (None, ""):
            about.add_row(f"[bold]{key}[/]", _outcome(value) if key == "outcome" else shown(str(value)))
    console.print(about)
    metrics = Table("metric", "value", "unit", "limits", "verdict", title=f"run {entry.id}: metrics")
    for m in entry.metrics.values():
        metrics.add_row(shown(m.name), _value(m.value), shown(m.unit), _limits(m), _verdict(m.passed))
    console.print(metrics)


@app.command("compare")
def compare(
    run_ids: Annotated[list[int], typer.Argument(metavar="ID...", min=1, max=2**63 - 1,
                                                 help="two or more run ids")],
    out: Annotated[Path | None, typer.Option("-o", "--out", help="also overlay their traces in this figure "
                                             "(.png, .svg, .pdf)")] = None,
    catalog: CatalogOption = None,
    as_json: JsonOption = False,
) -> None:
    """Runs' metrics side by side, and their traces overlaid in one figure."""
    from rich.table import Table

    try:
        if len(run_ids) < 2:
            raise ConfigError("compare: give two or more run ids")
        figure = _output(out, "-o", catalog)
        with _open(catalog) as cat:
            entries = [cat.get(i) for i in dict.fromkeys(run_ids)]
        if figure is not None:
            refuse_inputs(figure, [Path(e.path) for e in entries], "-o")
            _save(plot_compare(entries), figure)
    except BenchError as e:
        raise fail(str(e)) from e
    if as_json:
        print_json([e.to_dict() for e in entries])
        return
    names = list(dict.fromkeys(name for e in entries for name in e.metrics))
    heads = (f"#{e.id} {shown(e.protocol or '')}\n{shown(e.unit_serial or '—')}" for e in entries)
    table = Table("metric", "unit", *heads, title="metrics side by side")
    for name in names:
        unit = next((e.metrics[name].unit for e in entries if name in e.metrics), "")
        cells = []
        for entry in entries:
            m = entry.metrics.get(name)
            cell = "" if m is None else _value(m.value)
            cells.append(f"[red]{cell}[/]" if m is not None and m.passed is False else cell)
        table.add_row(shown(name), shown(unit), *cells)
    table.add_row("outcome", "", *(_outcome(e.outcome) for e in entries))
    console.print(table)
    if figure is not None:
        console.print(f"wrote {shown(str(figure))}", highlight=False)


@app.command("trend")
def trend(
    metric: Annotated[str, typer.Argument(help="a metric's name, e.g. stiffness_max_nm_per_deg")],
    out: Annotated[Path, typer.Option("-o", "--out", help="the figure (.png, .svg, .pdf)")],
    unit: Annotated[list[str] | None, typer.Option("--unit", help="only this unit (repeatable)")] = None,
    config: Annotated[list[str] | None, typer.Option(
        "--config", help="only this spring configuration, e.g. high (repeatable)")] = None,
    catalog: CatalogOption = None,
    as_json: JsonOption = False,
) -> None:
    """A metric across units and time: how stiffness, tracking error or a Z-width map drifts."""
    try:
        figure = _output(out, "-o", catalog)
        assert figure is not None
        with _open(catalog) as cat:
            points = cat.trend(metric, unit or (), config or ())
        _save(plot_trend(metric, points), figure)
    except BenchError as e:
        raise fail(str(e)) from e
    if as_json:
        print_json([{"id": e.id, "started_utc": e.to_dict()["started_utc"], "unit_serial": e.unit_serial,
                      "configuration": e.configuration, "protocol": e.protocol, "value": m.value,
                      "unit": m.unit, "passed": m.passed} for e, m in points])
        return
    serials = ", ".join(sorted({e.unit_serial or "(no unit)" for e, _ in points}))
    console.print(f"wrote {shown(str(figure))}: {shown(metric)} in {len(points)} runs of {shown(serials)}",
                  highlight=False)


@app.command("site")
def site(
    out: Annotated[str, typer.Option("--out", help="the site's folder (new, or a site made before)")],
    serve: Annotated[bool, typer.Option("--serve", help="then serve it on 127.0.0.1 until Ctrl-C")] = False,
    port: Annotated[int, typer.Option("--port", min=0, max=65535, help="with --serve (0: any free port)")]
    = 8000,
    catalog: CatalogOption = None,
) -> None:
    """The catalogue as a static web site: runs filtered by unit, protocol, outcome and date; a
    page a unit with its runs and trends; two runs compared. Each run links to its report.html."""
    from rrsea_bench.records.site import serving, write_site

    try:
        # A str, not a Path: typer's Path makes "" the working folder, said here as empty.
        folder = folder_path(out, "--out")
        assert folder is not None
        if (own := catalog_file(catalog)) is not None:
            refuse_inputs(folder / "index.html", [own], "--out")
        with _open(catalog) as cat:
            written = write_site(cat, folder)
        console.print(f"wrote {shown(str(folder / 'index.html'))} ({len(written)} pages)", highlight=False)
        if not serve:
            return
        with serving(folder, port) as (url, run_server):
            console.print(f"serving {url} (127.0.0.1 only; Ctrl-C stops)", highlight=False)
            try:
                run_server()
            except KeyboardInterrupt:
                console.print("stopped", highlight=False)
    except BenchError as e:
        raise fail(str(e)) from e


@app.command("export")
def export(
    parquet: Annotated[Path, typer.Option("--parquet", help="folder for runs/metrics/calibrations/units"
                                          ".parquet")],
    catalog: CatalogOption = None,
) -> None:
    """The catalogue's tables as Parquet files (for pandas, DuckDB, Polars, a spreadsheet)."""
    try:
        folder_path(parquet, "--parquet")
        if (own := catalog_file(catalog)) is not None:
            for name in PARQUET_TABLES:
                refuse_inputs(parquet / f"{name}.parquet", [own], "--parquet")
        from rrsea_bench.records.export import to_parquet

        with _open(catalog) as cat:
            written = to_parquet(cat, parquet)
    except BenchError as e:
        raise fail(str(e)) from e
    for path in written:
        console.print(f"wrote {shown(str(path))}", highlight=False)


# -- JUnit -----------------------------------------------------------------------------------------

def result_of(entry: RunEntry) -> RunResult:
    """A catalogued run as a run's result: its outcome, why, and each metric that had a limit."""
    from rrsea_bench.result import RunRecord, RunResult

    checks = {m.name: {"value": m.value, "min": m.limit_min, "max": m.limit_max, "pass": bool(m.passed)}
              for m in entry.metrics.values() if m.passed is not None}
    failed = [c.describe() for c in RunResult.from_metrics({"checks": checks}).checks if not c.passed]
    outcome = entry.outcome or Outcome.ERROR
    reason = ("" if outcome == Outcome.PASS else
              "; ".join(failed) if outcome == Outcome.FAIL and failed else
              f"ended: {entry.end_reason}" if entry.end_reason not in (None, "completed") else
              "never judged (no metrics.json)" if entry.outcome is None else outcome)
    log = Path(entry.path)
    record = RunRecord(entry.unit_serial or "", entry.operator or "", entry.station or "", entry.note or "")
    result = RunResult.from_metrics(
        {"protocol": entry.protocol or "run", "outcome": outcome, "reason": reason, "checks": checks,
         "units": {m.name: m.unit for m in entry.metrics.values()}},
        log.parent, record=record, wall_s=entry.wall_s or entry.sim_s or 0.0, started_utc=entry.started_utc,
        name=" ".join(part for part in (f"#{entry.id}", entry.protocol or "run", entry.unit_serial) if part))
    result.mcap_name, result.catalogue_id = log.name, entry.id
    return result


# -- figures ---------------------------------------------------------------------------------------

def plot_compare(entries: Sequence[RunEntry]) -> Any:
    """Torque and deflection against time, every run overlaid (matplotlib Figure, no pyplot)."""
    from matplotlib.figure import Figure

    from rrsea_bench.log.reader import load_run  # here: only a figure needs the samples
    from rrsea_bench.records.ingest import MAP_ANALYSIS

    fig = Figure(figsize=(9, 6.5), layout="constrained")
    ax_tau, ax_beta = fig.subplots(2, 1, sharex=True)
    for e in entries:
        log_path = Path(e.path)
        if e.analysis == MAP_ANALYSIS:
            raise DataError(f"run {e.id}: a Z-width map ({log_path.name}), no trace to overlay; "
                            "compare its figures without -o")
        if not log_path.is_file():
            raise DataError(f"run {e.id}: its log {log_path} is gone (moved? `runs import` its folder again)")
        s = load_run(log_path, recover=True).samples
        label = f"#{e.id} {e.protocol or ''} {e.unit_serial or ''}".strip()
        # The sensor where the bench had one; else the spring model at the measured deflection.
        tau = s["tau_sensor_nm"] if s["tau_sensor_nm"].notna().any() else s["tau_model_nm"]
        ax_tau.plot(s["t_s"], tau, lw=0.8, label=label)
        ax_beta.plot(s["t_s"], s["deflection_rad"] * 180.0 / math.pi, lw=0.8, label=label)
    ax_tau.set_ylabel("torque (N·m)")
    ax_beta.set_ylabel("deflection (°)")
    ax_beta.set_xlabel("time since the run started (s)")
    for ax in (ax_tau, ax_beta):
        ax.grid(alpha=0.3)
    ax_tau.legend(fontsize=8)
    fig.suptitle("runs compared: " + ", ".join(f"#{e.id}" for e in entries))
    return fig


def plot_trend(metric: str, points: Sequence[tuple[RunEntry, Metric]]) -> Any:
    """One series per unit (and configuration, where a unit's runs span several) against the
    run's start time; failed checks crossed, limits drawn."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 4.8), layout="constrained")
    ax = fig.subplots()
    by_unit: dict[str, list[tuple[Any, float, bool | None]]] = {}
    # A reconfigurable unit's figure differs by spring: one line through high and low is no trend.
    configurations: dict[str | None, set[str | None]] = {}
    for e, _ in points:
        configurations.setdefault(e.unit_serial, set()).add(e.configuration)
    several = any(len(c) > 1 for c in configurations.values())
    for e, m in points:
        if m.value is not None:
            serial = e.unit_serial or "(no unit)"
            key = f"{serial} · {e.configuration or '?'}" if several else serial
            by_unit.setdefault(key, []).append((e.started_utc, m.value, m.passed))
    for serial, series in sorted(by_unit.items()):
        ax.plot([t for t, _, _ in series], [v for _, v, _ in series], "o-", ms=4, lw=1, label=serial)
        bad = [(t, v) for t, v, passed in series if passed is False]
        if bad:
            ax.plot([t for t, _ in bad], [v for _, v in bad], "x", color="red", ms=9, mew=2)
    last = points[-1][1]
    for bound, name in ((last.limit_min, "min"), (last.limit_max, "max")):
        if bound is not None:
            ax.axhline(bound, color="red", ls="--", lw=0.8, label=f"limit {name} {bound:g}")
    unit = next((m.unit for _, m in points if m.unit), "")
    ax.set_ylabel(f"{metric} ({unit})" if unit else metric)
    ax.set_xlabel("run started (UTC)")
    ax.grid(alpha=0.3)
    if by_unit:
        ax.legend(fontsize=8, title="unit · configuration" if several else "unit")
    else:
        ax.text(0.5, 0.5, "no finite value", ha="center", transform=ax.transAxes)
    fig.autofmt_xdate()
    ax.set_title(f"{metric}: {len(points)} runs, {len(by_unit)} units")
    return fig


FIGURE_FORMATS = ("png", "svg", "pdf")


def _save(fig: Any, path: Path) -> None:
    buffer = io.BytesIO()
    fig.savefig(buffer, format=path.suffix.lower().lstrip("."), dpi=120)
    write_atomic(path, buffer.getvalue(), "-o")


PARQUET_TABLES = ("runs", "metrics", "calibrations", "units")   # what `runs export` writes, each .parquet


def _junit_output(junit: Path | None, catalog: str | None, as_json: bool) -> Path | None:
    """--junit checked as every output is; `-` not beside --json (standard output holds one
    document, for the tool that reads it)."""
    path = _output(junit, "--junit", catalog)
    if as_json and path is not None and str(path) == "-":
        raise ConfigError("--junit -: --json already writes to standard output; give --junit a file")
    return path


def catalog_file(given: str | None, default: Path = Path("runs") / "catalog.sqlite") -> Path | None:
    """The file a `--catalog` value names (an SQLite catalogue), else None (a server, or none):
    an input, which no output of the same command may be (without importing SQLAlchemy)."""
    if given is None:
        return default
    text = str(given).strip()
    if text == "none" or (("://" in text) and not text.startswith("sqlite:")):
        return None
    return Path(text.split("sqlite:///", 1)[-1]) if text.startswith("sqlite:") else Path(text).expanduser()


def catalog_outputs(catalog: str | None, out_dir: Path) -> tuple[Output, ...]:
    """The catalogue output of a command of many runs (`plan`, `endurance`) into out_dir: the
    `--catalog` given, catalog.sqlite beside the folder by default, none for 'none'."""
    from rrsea_bench.records.outputs import to_catalog

    if catalog == "none":
        return ()
    return (to_catalog(catalog if catalog is not None else out_dir.parent / "catalog.sqlite"),)


def _output(given: Path | None, option: str, catalog: str | None) -> Path | None:
    """An output file checked before anything runs: writable, a known figure format for -o,
    never the catalogue it is made from."""
    path = output_path(given, option)
    if path is not None:
        if option == "-o" and path.suffix.lower().lstrip(".") not in FIGURE_FORMATS:
            raise ConfigError(f"-o: {path}: a figure is .png, .svg or .pdf")
        refuse_inputs(path, [catalog_file(catalog)], option)
        check_writable_file(path, option, stream_ok=option == "--junit")
    return path


# -- cells -----------------------------------------------------------------------------------------

def _when(e: RunEntry) -> str:
    return e.started_utc.strftime("%Y-%m-%d %H:%M:%S") if e.started_utc else ""


def _value(x: float | None) -> str:
    if x is None:
        return "—"
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e15 else f"{x:.6g}"


def _limits(m: Metric) -> str:
    parts = [f"≥ {m.limit_min:g}" if m.limit_min is not None else "",
             f"≤ {m.limit_max:g}" if m.limit_max is not None else ""]
    return " and ".join(p for p in parts if p)


def _verdict(passed: bool | None) -> str:
    return "" if passed is None else "[green]pass[/]" if passed else "[bold red]FAIL[/]"


def _outcome(outcome: str | None) -> str:
    if outcome not in tuple(Outcome):
        return "unjudged"
    return f"[{'green' if outcome == Outcome.PASS else 'bold red'}]{outcome}[/]"
