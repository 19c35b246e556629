"""The `rrsea-bench` command line."""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

from rrsea_bench import __version__
from rrsea_bench.errors import BenchError, RunAborted
from rrsea_bench.hal import available_backends
from rrsea_bench.params import builtin_configurations, load_params
from rrsea_bench.protocol import builtin_protocols, load_protocol
from rrsea_bench.runner import Terminated, default_out_dir, run_protocol

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Bench tests and data acquisition for rotary series elastic actuators.")
console = Console()
err_console = Console(stderr=True)

EXIT_FAIL = 1      # the run completed, a metric is outside its limits
EXIT_USAGE = 2     # bad input: nothing ran
EXIT_ABORTED = 3   # the run stopped early; the log holds what happened


def _fail(message: str, code: int = EXIT_USAGE) -> typer.Exit:
    err_console.print(f"[bold red]error:[/] {message}", highlight=False, soft_wrap=True)
    return typer.Exit(code)


@app.command()
def run(
    protocol: Annotated[str, typer.Argument(help="protocol name (see `protocols`) or a .toml file")],
    backend: Annotated[str, typer.Option(help="backend name: " + ", ".join(available_backends()))] = "sim",
    config: Annotated[str, typer.Option(help="high | medium | low | a parameter .toml file")] = "high",
    out: Annotated[Path | None, typer.Option(help="run folder (default runs/<protocol>-<time>)")] = None,
    seed: Annotated[int, typer.Option(min=0, help="simulator seed")] = 0,
    bench: Annotated[Path | None, typer.Option(help="bench file (hardware backends)")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="no progress bar")] = False,
) -> None:
    """Run one protocol and write run.mcap, metrics.json and plots to the run folder."""
    try:
        proto = load_protocol(protocol)
        params = load_params(config)
        out_dir = out or default_out_dir(proto.name)
        with Progress(TextColumn("[bold]{task.description}"), BarColumn(),
                      TextColumn("{task.percentage:>3.0f}%"), TimeRemainingColumn(),
                      console=err_console, disable=quiet, transient=True) as bar:
            task = bar.add_task(f"{proto.name} · {params.configuration_name or params.name} · {backend}",
                                total=1.0)
            result = run_protocol(proto, params, backend, out_dir, seed=seed, bench_path=bench,
                                  progress=lambda k, n: bar.update(task, completed=k / n))
    except (KeyboardInterrupt, Terminated):
        raise _fail(f"interrupted; the drive was set to zero current and the log closed in "
                    f"{out_dir}/run.mcap", EXIT_ABORTED) from None
    except RunAborted as e:
        raise _fail(f"run aborted: {e}; log in {out_dir}/run.mcap", EXIT_ABORTED) from None
    except BenchError as e:
        raise _fail(str(e)) from None
    _print_metrics(result.analysis.to_dict())
    console.print(f"[bold]{result.analysis.outcome}[/]  {result.out_dir}  "
                  f"({result.sim_s:.1f} s simulated in {result.wall_s:.1f} s, "
                  f"{result.real_time_factor:.0f}x)", highlight=False)
    if result.analysis.outcome != "PASS":
        raise typer.Exit(EXIT_FAIL)


@app.command()
def protocols() -> None:
    """List the built-in protocols."""
    table = Table("protocol", "fixture", "mode", "duration", "description", box=None)
    for name in builtin_protocols():
        p = load_protocol(name)
        table.add_row(name, p.spec.fixture, p.spec.mode, f"{p.duration_s():.0f} s",
                      p.spec.description)
    console.print(table)
    console.print(f"configurations: {', '.join(builtin_configurations())}; "
                  f"backends: {', '.join(available_backends())}", highlight=False)


@app.command()
def inspect(log: Annotated[Path, typer.Argument(help="a run.mcap file")]) -> None:
    """Say what a run log holds."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    try:
        with open(log, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            attachments = [(a.name, len(a.data)) for a in reader.iter_attachments()]
    except FileNotFoundError:
        raise _fail(f"{log}: no such file") from None
    except (McapError, ValueError, EOFError) as e:
        raise _fail(f"{log}: not a readable MCAP file ({e})") from None
    if summary is None or summary.statistics is None:
        raise _fail(f"{log}: MCAP file has no summary (was it finished?)")
    stats = summary.statistics
    duration = (stats.message_end_time - stats.message_start_time) / 1e9
    console.print(f"[bold]{log}[/]  {stats.message_count} messages over {duration:.3f} s, "
                  f"{stats.chunk_count} chunks", highlight=False)
    table = Table("topic", "encoding", "schema", "messages", box=None)
    for cid, channel in sorted(summary.channels.items()):
        schema = summary.schemas.get(channel.schema_id)
        table.add_row(channel.topic, channel.message_encoding, schema.name if schema else "",
                      str(stats.channel_message_counts.get(cid, 0)))
    console.print(table)
    for name, data in metadata.items():
        console.print(f"[bold]metadata {name}[/]: " + ", ".join(
            f"{k}={v}" for k, v in list(data.items())[:12]) + (" …" if len(data) > 12 else ""),
            highlight=False)
    for name, size in attachments:
        console.print(f"attachment {name} ({size} bytes)", highlight=False)
    from rrsea_bench.runlog import load_run

    try:
        end = load_run(log).event("end")
    except BenchError:
        end = None
    if end:
        console.print(f"ended: {end.get('reason')} after {end.get('samples')} samples", highlight=False)


def _print_metrics(result: dict[str, object]) -> None:
    table = Table("metric", "value", "limit", "", box=None)
    checks = result.get("checks", {})
    assert isinstance(checks, dict)
    metrics = result.get("metrics", {})
    assert isinstance(metrics, dict)
    for name, value in metrics.items():
        check = checks.get(name)
        limit, verdict = "", ""
        if check:
            lo, hi = check["min"], check["max"]
            limit = " ".join(s for s in (f"≥ {lo:g}" if lo is not None else "",
                                         f"≤ {hi:g}" if hi is not None else "") if s)
            verdict = "[green]pass[/]" if check["pass"] else "[red]FAIL[/]"
        shown = f"{value:.4g}" if isinstance(value, float) and math.isfinite(value) else str(value)
        table.add_row(name, shown, limit, verdict)
    console.print(table)


@app.command()
def version() -> None:
    """Print the version."""
    console.print(__version__)


def main() -> None:
    try:
        app()
    except BenchError as e:  # anything a command did not catch itself
        err_console.print(f"[bold red]error:[/] {e}", highlight=False)
        sys.exit(EXIT_USAGE)


if __name__ == "__main__":
    main()
