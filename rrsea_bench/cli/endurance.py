"""`endurance`: a load profile cycled on one unit, its figures re-measured every so many cycles,
stopped by a drift rule, resumable."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from rrsea_bench.cli.options import BACKEND_SETTINGS, DEFAULT_BACKEND, one_unit_inputs
from rrsea_bench.cli.output import EXIT_ABORTED, EXIT_FAIL, console, err_console, fail, no_bar, shown
from rrsea_bench.cli.runs import catalog_outputs
from rrsea_bench.cli.signals import stopped
from rrsea_bench.errors import BenchError
from rrsea_bench.log.folder import folder_path
from rrsea_bench.types import Outcome


def endurance(
    ctx: typer.Context,
    endurance_file: Annotated[str, typer.Argument(
        metavar="ENDURANCE", help="a built-in endurance file (endurance) or a .toml file")],
    unit: Annotated[str, typer.Option(help="serial number of the unit under test (required)")] = "",
    out: Annotated[str | None, typer.Option(help="its folder (default runs/<name>-<unit>); run again "
                                                 "with the same --out to resume")] = None,
    backend: Annotated[str, typer.Option(help="sim | hw | an installed plug-in")] = DEFAULT_BACKEND,
    config: Annotated[str | None, typer.Option(help="high | medium | low | a parameter .toml file "
                                                    "(default high)")] = None,
    operator: Annotated[str, typer.Option(help="who runs the test")] = "",
    station: Annotated[str, typer.Option(help="the bench")] = "",
    note: Annotated[str, typer.Option(help="a note kept with every run")] = "",
    catalog: Annotated[str | None, typer.Option(help="run catalogue: a file or postgresql://… URL "
                                                     "(default catalog.sqlite beside its folder; "
                                                     "'none': none)")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="no progress bar")] = False,
) -> None:
    """Cycle a load profile on one unit, re-measuring its figures every so many cycles, until the
    cycles are done or a figure drifts past its rule (exit 1); endurance.json and endurance.png.

    Ctrl-C stops it (exit 3), and the same command goes on with the remaining cycles."""
    from rich.progress import BarColumn, Progress, TextColumn

    from rrsea_bench.model.params import load_params
    from rrsea_bench.result import RunRecord
    from rrsea_bench.sweep.endurance import STATE_FILE, load_endurance, run_endurance

    settings = {k: v for k, v in ctx.meta.get(BACKEND_SETTINGS, {}).items() if v is not None}
    try:
        one_unit_inputs(unit, "an endurance run ages", endurance_file, "ENDURANCE", config, backend, settings)
        spec = load_endurance(endurance_file)
        params = load_params(config or "high")
        out_dir = folder_path(out, "--out") or Path("runs") / f"{spec.name}-{unit}"
        record = RunRecord(unit, operator, station, note)
        outputs = catalog_outputs(catalog, out_dir)
    except BenchError as e:
        raise fail(str(e)) from e
    try:
        with Progress(TextColumn("[bold]{task.description}"), BarColumn(),
                      TextColumn("{task.completed}/{task.total}"), console=err_console, disable=no_bar(quiet),
                      transient=True) as bar:
            task = bar.add_task(spec.name, total=spec.blocks + 1)

            def progress(label: str, done: int, total: int) -> None:
                bar.update(task, description=shown(f"{spec.name}: {label}"), completed=done, total=total)

            result = run_endurance(spec, params, backend, out_dir, record=record, settings=settings,
                                   outputs=outputs, progress=progress)
    except stopped() as e:
        raise fail(f"interrupted; the record of the finished blocks is in {out_dir}/{STATE_FILE}: the same "
                   "command goes on with the remaining cycles", EXIT_ABORTED) from e
    except BenchError as e:
        raise fail(str(e)) from e
    for figure in spec.table.stop:
        drift = result.drift_pct(figure)
        console.print(f"{shown(figure)}: " + ", ".join(f"{b.cycles}: {d:+.2f} %"
                                                       for b, d in zip(result.blocks, drift, strict=True)),
                      highlight=False, soft_wrap=True)
    if result.resumed:
        console.print(f"{result.resumed} measurement(s) taken from the earlier attempt", highlight=False)
    if result.stopped:
        err_console.print(f"[red]stopped:[/] {shown(result.stopped)}", highlight=False, soft_wrap=True)
    console.print(f"[bold]{result.outcome}[/]  {shown(str(out_dir))}/{STATE_FILE}, endurance.png  "
                  f"({result.cycles_done} of {spec.table.cycles} cycles)", highlight=False, soft_wrap=True)
    if result.outcome == Outcome.ABORTED:
        raise typer.Exit(EXIT_ABORTED)
    if result.outcome != Outcome.PASS:
        raise typer.Exit(EXIT_FAIL)
