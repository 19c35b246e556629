"""`plan`: a test plan's protocols in order on one unit, resumable, and the unit's datasheet."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from rrsea_bench.cli.options import BACKEND_SETTINGS, DEFAULT_BACKEND, one_unit_inputs
from rrsea_bench.cli.output import EXIT_ABORTED, EXIT_FAIL, console, err_console, fail, no_bar, shown
from rrsea_bench.cli.runs import catalog_outputs
from rrsea_bench.cli.signals import stopped
from rrsea_bench.errors import BenchError
from rrsea_bench.log.folder import folder_path
from rrsea_bench.types import Outcome

if TYPE_CHECKING:
    from rrsea_bench.model.params import ActuatorParams
    from rrsea_bench.sweep.plan import BenchCheck


def plan(
    ctx: typer.Context,
    plan_file: Annotated[str, typer.Argument(metavar="PLAN",
                                             help="a built-in plan (datasheet) or a .toml file")],
    unit: Annotated[str, typer.Option(help="serial number of the unit under test (required)")] = "",
    out: Annotated[str | None, typer.Option(help="the plan's folder (default runs/<plan>-<unit>); "
                                                 "run again with the same --out to resume")] = None,
    backend: Annotated[str, typer.Option(help="sim | hw | an installed plug-in")] = DEFAULT_BACKEND,
    config: Annotated[str | None, typer.Option(help="high | medium | low | a parameter .toml file "
                                                    "(default high)")] = None,
    operator: Annotated[str, typer.Option(help="who runs the test")] = "",
    station: Annotated[str, typer.Option(help="the bench")] = "",
    note: Annotated[str, typer.Option(help="a note kept with every run")] = "",
    catalog: Annotated[str | None, typer.Option(help="run catalogue: a file or postgresql://… URL "
                                                     "(default catalog.sqlite beside the plan's folder; "
                                                     "'none': none)")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="no progress bar")] = False,
) -> None:
    """Run a test plan on one unit and write its datasheet.json and calibration.toml.

    Each protocol is its own run, folder and log; the plan has one verdict. Ctrl-C stops it, and
    the same command resumes it."""
    from rich.progress import BarColumn, Progress, TextColumn

    from rrsea_bench.model.params import load_params
    from rrsea_bench.records.datasheet import CALIBRATION_FILE, DATASHEET_FILE, write_datasheet
    from rrsea_bench.result import RunRecord
    from rrsea_bench.sweep.plan import NOT_APPLICABLE, STATE_FILE, load_plan, run_plan

    settings = {k: v for k, v in ctx.meta.get(BACKEND_SETTINGS, {}).items() if v is not None}
    try:
        one_unit_inputs(unit, "a plan measures", plan_file, "PLAN", config, backend, settings)
        the_plan = load_plan(plan_file)
        params = load_params(config or "high")
        out_dir = folder_path(out, "--out") or Path("runs") / f"{the_plan.name}-{unit}"
        record = RunRecord(unit, operator, station, note)
        outputs = catalog_outputs(catalog, out_dir)
    except BenchError as e:
        raise fail(str(e)) from e
    try:
        with Progress(TextColumn("[bold]{task.description}"), BarColumn(),
                      TextColumn("{task.completed}/{task.total}"), console=err_console, disable=no_bar(quiet),
                      transient=True) as bar:
            task = bar.add_task(the_plan.name, total=len(the_plan.steps))

            def progress(label: str, done: int, total: int) -> None:
                bar.update(task, description=shown(f"{the_plan.name}: {label}"), completed=done,
                           total=total)

            result = run_plan(the_plan, params, backend, out_dir, record=record, settings=settings,
                              outputs=outputs, progress=progress,
                              check=_bench_check(settings, params))
        written = [] if result.outcome == Outcome.ABORTED else write_datasheet(result, params)
    except stopped() as e:
        raise fail(f"interrupted; the plan's record is in {out_dir}/{STATE_FILE}: the same command "
                   "resumes it", EXIT_ABORTED) from e
    except BenchError as e:
        raise fail(str(e)) from e
    for step in result.steps:
        mark = "green" if step.outcome == Outcome.PASS else \
            "yellow" if step.outcome in ("not run", NOT_APPLICABLE) else "red"
        why = f"  {step.reason}" if step.reason and step.outcome != Outcome.PASS else ""
        console.print(f"[{mark}]{step.outcome:8}[/] {shown(Path(step.protocol).stem):18} "
                      f"{shown(step.folder)}{shown(why)}", highlight=False, soft_wrap=True)
    if result.resumed:
        console.print(f"{result.resumed} step(s) taken from the earlier attempt", highlight=False)
    sheet = f"; {DATASHEET_FILE}, {CALIBRATION_FILE}" if written else ""
    console.print(f"[bold]{result.outcome}[/]  {shown(str(out_dir))}{sheet}", highlight=False)
    if result.outcome == Outcome.ABORTED:
        raise typer.Exit(EXIT_ABORTED)
    if result.outcome != Outcome.PASS:
        raise typer.Exit(EXIT_FAIL)


def _bench_check(settings: dict[str, Any], params: ActuatorParams) -> BenchCheck | None:
    """A plan's `check` step on a bench: `bench check` (every device, the drive never enabled)
    into the step's folder as check.json. None where the backend takes no bench file (the
    simulator): the step does not apply there."""
    bench = settings.get("bench_path")
    if bench is None:
        return None

    def check(folder: Path) -> tuple[str, str]:
        from rrsea_bench.hw.check import check as run_check
        from rrsea_bench.log.folder import write_atomic

        try:
            report = run_check(Path(bench), params)
        except BenchError as e:   # a device that does not open fails the check, as one that does not answer
            return Outcome.FAIL, str(e)
        text = json.dumps(report.to_dict(), indent=2, ensure_ascii=False, default=str) + "\n"
        write_atomic(folder / "check.json", text, "--out")
        return (Outcome.PASS, "") if report.passed else (Outcome.FAIL, report.first_failure())

    return check
