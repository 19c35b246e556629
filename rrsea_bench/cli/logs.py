"""The commands on a run's log: `analyze` (metrics.json and the plots again), `report` (its
report.html again), `inspect` (what it holds) and `recover` (a finished copy of a damaged one);
plain functions with typer annotations that rrsea_bench.cli.app registers."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from rrsea_bench.cli import runs as cli_runs
from rrsea_bench.cli.output import (
    EXIT_FAIL,
    EXIT_OK,
    _print_metrics,
    console,
    fail,
    shown,
    verdict_given,
    warn,
)
from rrsea_bench.errors import BenchError, ConfigError, DataError
from rrsea_bench.log.folder import check_writable_file, folder_path, output_path, refuse_inputs, write_atomic
from rrsea_bench.types import Outcome

if TYPE_CHECKING:  # the log reader (pandas) and the analyses are imported by the commands that use them
    from rrsea_bench.log.reader import RunLog


def read_run_log(path: Path, recover: bool) -> RunLog:
    """A log read back, with one warning line where it was not whole."""
    from rrsea_bench.log.reader import load_run

    log = load_run(path, recover=recover)
    if (warning := log.warning()) is not None:
        warn(warning)
    return log


def analysis_of(log: RunLog) -> Any:
    """The log's analysis; one that cannot run on this log is a one-line DataError."""
    from rrsea_bench.analysis.analyses import analyze as analyze_log

    if len(log.samples) == 0:
        raise DataError(f"{log.path}: holds no samples (the run ended before its first tick: "
                        f"{log.end_reason or 'no end recorded'})")
    try:
        return analyze_log(log)
    except BenchError:
        raise
    except (ValueError, IndexError, KeyError, ZeroDivisionError, TypeError) as e:
        why = f"ended: {log.end_reason}; " if log.end_reason not in (None, "completed") else ""
        raise DataError(f"{log.path}: the analysis cannot run on this log ({why}{type(e).__name__}: {e})"
                        ) from e


def analyze(log: Annotated[Path, typer.Argument(help="a run.mcap file")],
            out: Annotated[str | None, typer.Option(help="where to write metrics.json "
                                                    "(default: beside the log)")] = None,
            plots: Annotated[bool, typer.Option(help="redraw the run's plots too")] = True,
            recover: Annotated[bool, typer.Option("--recover", help="skip corrupt chunks")] = False,
            as_json: Annotated[bool, typer.Option("--json", help="print metrics.json, not a table")] = False,
            ) -> None:
    """Recompute metrics.json (and the plots) of a run from its log alone."""
    from rrsea_bench.analysis.plots import plot_run

    try:
        out_dir = folder_path(out, "--out") or log.parent
        if out_dir.exists() and not out_dir.is_dir():
            raise ConfigError(f"--out: {out_dir} is a file, not a folder")
        # Its purpose is to (re)write its own log's metrics.json: a folder's run.mcap owns the
        # folder's metrics.json; any other log beside them does not, nor any other run's.
        own = log.parent / "metrics.json" if log.name == "run.mcap" else None
        refuse_inputs(out_dir / "metrics.json", [log], "--out", rewrites=own)
        run_log = read_run_log(log, recover)
        analysis = analysis_of(run_log)
        if (recorded := run_log.verdict) is not None and recorded.get("outcome") != analysis.outcome:
            warn(f"{log}: the run recorded {recorded.get('outcome')} at its end; recomputed from its "
                 f"samples: {analysis.outcome} (has the analysis changed since?)")
        try:
            out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise ConfigError(f"--out: cannot create {out_dir} ({e.strerror})") from e
        write_atomic(out_dir / "metrics.json", json.dumps(analysis.to_dict(), indent=2) + "\n", "--out")
    except BenchError as e:
        raise fail(str(e)) from e
    verdict_given(EXIT_OK if analysis.outcome == Outcome.PASS else EXIT_FAIL)
    if plots:
        from rrsea_bench.report.run_page import REPORT_NAME, write_run_report

        try:
            figures = plot_run(run_log, analysis, out_dir)
            write_run_report(out_dir, run_log, analysis.to_dict(), figures, out_dir / REPORT_NAME)
        except OSError as e:
            warn(f"plots or report.html not written in {out_dir} ({e.strerror or e})")
    if as_json:
        cli_runs.print_json(analysis.to_dict())
    else:
        _print_metrics(analysis.to_dict())
        written = shown(str(out_dir / "metrics.json"))
        console.print(f"[bold]{analysis.outcome}[/]  {written}", highlight=False)
    if analysis.outcome != Outcome.PASS:
        raise typer.Exit(EXIT_FAIL)


def report(run: Annotated[Path, typer.Argument(metavar="RUN|LOG", help="a run folder or a run's .mcap log")],
           out: Annotated[str | None, typer.Option("-o", "--out", help="the page to write (default: "
                                                   "report.html in the run folder, LOG.html beside a log)")]
           = None,
           recover: Annotated[bool, typer.Option("--recover", help="skip corrupt chunks")] = False,
           ) -> None:
    """Make a run's report.html from its log alone: verdict, record, metrics, timing, traces."""
    from rrsea_bench.report.run_page import REPORT_NAME, payload_of, write_run_report

    try:
        log = run / "run.mcap" if run.is_dir() else run
        if run.is_dir() and not log.is_file():
            raise ConfigError(f"{run}: no run.mcap in this folder")
        own = log.parent / REPORT_NAME if log.name == "run.mcap" else log.with_suffix(".html")
        target = output_path(out, "-o") or own
        refuse_inputs(target, [log], "-o", rewrites=own)
        if target.suffix.lower() not in (".html", ".htm"):
            raise ConfigError(f"-o: {target} is not .html; a report is a web page")
        check_writable_file(target, "-o")
        run_log = read_run_log(log, recover)
        payload = payload_of(run_log)
        if payload is None:   # a log cut short, or a copy without its verdict: the verdict from its samples
            payload = analysis_of(run_log).to_dict()
        figures = sorted(log.parent.glob("*.png")) if log.name == "run.mcap" else []
        write_run_report(log.parent, run_log, payload, figures, target)
    except BenchError as e:
        raise fail(str(e)) from e
    console.print(f"wrote {shown(str(target))}: {shown(str(payload.get('outcome', 'unjudged')))}",
                  highlight=False)


def inspect(log: Annotated[Path, typer.Argument(help="a run.mcap file")],
            recover: Annotated[bool, typer.Option("--recover", help="skip corrupt chunks")] = False,
            as_json: Annotated[bool, typer.Option("--json", help="print JSON instead of a table")] = False,
            ) -> None:
    """Say what a run log holds."""
    from rich.table import Table

    from rrsea_bench.log.reader import read_log

    try:
        run_log, summary = read_log(log, recover=recover)
    except BenchError as e:
        raise fail(str(e)) from e
    if (warning := run_log.warning()) is not None:
        warn(warning)
    end = run_log.event("end")
    if as_json:
        cli_runs.print_json({
            "path": str(log), "messages": summary.messages, "chunks": summary.chunks,
            "duration_s": summary.duration_s,
            "channels": [{"topic": t, "encoding": e, "schema": sch, "messages": n}
                         for t, e, sch, n in summary.channels],
            "metadata": summary.metadata,
            "attachments": [{"name": name, "bytes": size} for name, size in summary.attachments],
            "end": end, "verdict": run_log.verdict, "damage": run_log.warning()})
        return
    console.print(f"[bold]{shown(str(log))}[/]  {summary.messages} messages over "
                  f"{summary.duration_s:.3f} s, {summary.chunks} chunks", highlight=False)
    table = Table("topic", "encoding", "schema", "messages", box=None)
    for topic, encoding, schema, count in summary.channels:
        table.add_row(shown(topic), shown(encoding), shown(schema), str(count))
    console.print(table)
    for name, data in summary.metadata.items():
        pairs = ", ".join(f"{k}={v}" for k, v in list(data.items())[:12])
        console.print(f"[bold]metadata {shown(name)}[/]: {shown(pairs)}" + (" …" if len(data) > 12 else ""),
                      highlight=False)
    for name, size in summary.attachments:
        console.print(f"attachment {shown(name)} ({size} bytes)", highlight=False)
    if end:
        console.print(shown(f"ended: {end.get('reason')} after {end.get('samples')} samples "
                             f"({end.get('dropped_samples', 0)} dropped)"), highlight=False)
    elif run_log.damage is not None:
        console.print("ended: no end recorded (the log was cut short)", highlight=False)


def recover_cmd(log: Annotated[Path, typer.Argument(help="a damaged or unfinished run.mcap")],
                output: Annotated[str, typer.Option("-o", "--output", help="the repaired copy to write")],
                ) -> None:
    """Write a finished, indexed copy of a log cut short or with corrupt chunks."""
    from rrsea_bench.log.recovery import recover_log

    try:
        out = output_path(output, "-o")
        assert out is not None
        if out.exists():
            raise ConfigError(f"-o: {out} exists; recover writes a new file and overwrites none")
        refuse_inputs(out, [log], "-o")
        check_writable_file(out, "-o")
        _, samples, note = recover_log(log, out)
    except BenchError as e:
        raise fail(str(e)) from e
    console.print(f"wrote {shown(str(out))}: {samples} samples; {shown(note)}", highlight=False)
