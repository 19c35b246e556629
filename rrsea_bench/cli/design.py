"""The `design` and `sweep` commands: plain functions with typer annotations, and a Typer app of
their own (rrsea_bench.cli.app registers the functions beside its other commands)."""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from rrsea_bench.cli.output import EXIT_ABORTED, EXIT_FAIL, console, err_console, fail, no_bar, shown
from rrsea_bench.errors import BenchError, ConfigError
from rrsea_bench.types import Outcome

if TYPE_CHECKING:  # the design grid (numpy) is imported when `design` runs, not at start-up
    from rrsea_bench.design import space as ds


app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="Design space and sweeps of the simulated bench.")


MAX_GRID = 50_000   # offset × pre-tension points: the default is 6 100 (0.2 GB); 100 000 took 1.8 GB

# design.RANKINGS's keys, told here without importing the grid (tests/test_startup.py holds them equal).
RANK_HELP = ("k0: softest at rest first | torque: largest peak torque first | "
             "springs: fewest springs first | fit: closest to the --stiffness-at targets first")


def design(
    config: Annotated[str, typer.Option(help="base parameter file or high | medium | low: its springs, "
                                        "drive and controller; the design sets configuration, pairs, φ, Δl")]
    = "high",
    k0_max: Annotated[float | None, typer.Option(help="K_eq at rest at most (N·m/°)")] = None,
    k0_min: Annotated[float | None, typer.Option(help="K_eq at rest at least (N·m/°)")] = None,
    torque_min: Annotated[float | None, typer.Option(help="peak torque of the element at least (N·m); "
                                                     "the drive must reach it too")] = None,
    working_space_min: Annotated[float | None, typer.Option(help="working space at least ±this (°)")] = None,
    stiffness_at: Annotated[list[str] | None, typer.Option(help="DEG:NM_PER_DEG, K_eq at a deflection "
                                                           "(repeatable)")] = None,
    stiffness_tolerance: Annotated[float, typer.Option(min=0.0, help="relative, for --stiffness-at")] = 0.10,
    pairs_max: Annotated[int | None, typer.Option(min=1, max=6, help="at most this many pairs")] = None,
    rank: Annotated[str, typer.Option(help=RANK_HELP)] = "k0",
    offset_max: Annotated[float, typer.Option(min=0.0, max=60.0, help="largest φ of the grid (°)")] = 30.0,
    offset_steps: Annotated[int, typer.Option(min=1, help="φ values of the grid")] = 61,
    pretension_steps: Annotated[int, typer.Option(min=1, help="Δl values of the grid")] = 100,
    top: Annotated[int, typer.Option(min=1, help="designs to list")] = 10,
    write: Annotated[Path | None, typer.Option(help="write the best design as a parameter file here")] = None,
    figures: Annotated[Path | None, typer.Option(help="folder for the design-space figures")] = None,
) -> None:
    """The spring element's design space (paper Fig. 4) and the designs that meet a specification."""
    from rich.table import Table

    from rrsea_bench.design import space as ds
    from rrsea_bench.log.folder import check_writable_file, folder_path, output_path, refuse_inputs
    from rrsea_bench.model.params import load_params

    try:
        folder_path(figures, "--figures")
        for option, value in (("--k0-max", k0_max), ("--k0-min", k0_min), ("--torque-min", torque_min),
                              ("--working-space-min", working_space_min),
                              ("--stiffness-tolerance", stiffness_tolerance)):
            if value is not None and not math.isfinite(value):
                raise ConfigError(f"{option}: {value} is not a number")
        if offset_steps * pretension_steps > MAX_GRID:
            raise ConfigError(f"--offset-steps × --pretension-steps: {offset_steps * pretension_steps} "
                              f"points per pair count, more than {MAX_GRID} (the grid would not fit "
                              f"in memory)")
        if figures is not None and (figures.is_symlink() or figures.exists()) and not figures.is_dir():
            raise ConfigError(f"--figures: {figures} is a file, not a folder")
        base = load_params(config)
        out = output_path(write, "--write")
        if out is not None:
            refuse_inputs(out, [Path(base.source) if base.source else None], "--write")
            check_writable_file(out, "--write")
        spring = base.spring
        spec = ds.Spec(k0_max, k0_min, torque_min, working_space_min,
                       tuple(ds.parse_stiffness_at(s) for s in stiffness_at or ()), stiffness_tolerance,
                       pairs_max, base.drive.current_limit_a * base.drive.plate_torque_per_amp)
        t0 = time.perf_counter()
        designs = ds.grid(spring, offset_deg=(0.0, offset_max, offset_steps),
                          pretension_mm=(ds.MIN_PRETENSION_M * 1e3, 0.98 * spring.max_extension_m * 1e3,
                                         pretension_steps))
        table = ds.evaluate(spring, designs)
        found = ds.find(spring, table, spec, rank)
        took = time.perf_counter() - t0
    except BenchError as e:
        raise fail(str(e)) from e
    console.print(f"{len(designs)} designs evaluated in {took:.2f} s on {shown(base.source)} "
                  f"(k_s {spring.stiffness_n_per_m:g} N/m, l0 {spring.rest_length_m * 1e3:g} mm, "
                  f"extension ≤ {spring.max_extension_m * 1e3:g} mm)", highlight=False)
    reach = Table("configuration", "designs", "working space max (°)", "peak torque max (N·m)",
                  "K_eq(0) min (N·m/°)", "K_eq max (N·m/°)", title="what each configuration reaches")
    for r in ds.summarize(table):
        reach.add_row(str(r.configuration), str(r.designs), f"{r.working_space_max_deg:.1f}",
                      f"{r.peak_torque_max_nm:.1f}", f"{r.stiffness_rest_min_nm_per_deg:.4f}",
                      f"{r.stiffness_max_nm_per_deg:.2f}")
    console.print(reach)
    if figures is not None:
        paths = [ds.families_figure(spring, figures / "design_families.png"),
                 ds.space_figure(table, figures / "design_space.png", found, spec)]
        console.print("figures: " + ", ".join(str(p) for p in paths), highlight=False)
    if spec.describe() == "no constraint":
        if write is not None:
            raise fail("--write: no spec given (--k0-max, --torque-min, …): no design to pick")
        return
    console.print(f"spec: {spec.describe()}; ranked {ds.RANKINGS[rank]}", highlight=False)
    if not found.order.size:
        raise fail(f"no design of the grid meets the spec ({spec.describe()})", EXIT_FAIL)
    best = Table("#", "conf", "pairs", "φ (°)", "Δl (mm)", "working space (°)", "peak torque (N·m)",
                 "K_eq(0) (N·m/°)", *(f"K_eq({d:g}°)" for d, _ in spec.stiffness_at),
                 title=f"{found.order.size} designs meet the spec; the first {min(top, found.order.size)}")
    for n, i in enumerate(found.order[:top], 1):
        at = [ds.stiffness_at(spring, designs.take([i]), _row(table, i), d)[0] * ds.DEG
              for d, _ in spec.stiffness_at]
        best.add_row(str(n), str(designs.configuration[i]), str(designs.pairs[i]),
                     f"{designs.offset_rad[i] / ds.DEG:.1f}", f"{designs.pretension_m[i] * 1e3:.3f}",
                     f"{table.working_space_rad[i] / ds.DEG:.1f}", f"{table.peak_torque_nm[i]:.2f}",
                     f"{table.stiffness_rest_nm_per_rad[i] * ds.DEG:.4f}", *(f"{k:.3f}" for k in at))
    console.print(best)
    if write is not None:
        try:
            ds.write_design(write, base, designs, int(found.order[0]),
                            f"design for {spec.describe()}; ranked {ds.RANKINGS[rank]}")
        except BenchError as e:
            raise fail(str(e)) from e
        console.print(f"wrote {write}: rrsea-bench run quasi_static --config {write}", highlight=False)


def _row(table: ds.DesignTable, i: int) -> ds.DesignTable:
    from rrsea_bench.design import space as ds

    return ds.DesignTable(table.grid.take([i]), table.valid[[i]], table.working_space_rad[[i]],
                          table.peak_torque_nm[[i]], table.stiffness_rest_nm_per_rad[[i]],
                          table.stiffness_max_nm_per_rad[[i]])


def sweep(
    sweep_file: Annotated[Path | None, typer.Argument(help="the sweep file (TOML); none with --resume")]
    = None,
    out: Annotated[Path | None, typer.Option(help="the sweep's folder (must be new or empty)")] = None,
    resume: Annotated[Path | None, typer.Option(help="go on with the sweep in this folder: "
                                                "the points already done are skipped")] = None,
    keep: Annotated[str, typer.Option(help="which runs keep their folder (log, plots): all | failed | none")]
    = "failed",
    engine: Annotated[str, typer.Option(help="local (this machine's cores) | dask (a cluster)")] = "local",
    address: Annotated[str | None, typer.Option(help="with --engine dask: the scheduler, tcp://HOST:PORT")]
    = None,
    workers: Annotated[int | None, typer.Option(min=1, help="local engine: processes (default: cores)")]
    = None,
    max_runs: Annotated[int, typer.Option(min=1, help="refuse a sweep of more runs than this")] = 10_000,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="no progress bar")] = False,
) -> None:
    """Many simulated runs over parameter-file fields: DIR/results.parquet, summary.md, figures."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    from rrsea_bench.log.folder import folder_path
    from rrsea_bench.sweep import engine as sw
    from rrsea_bench.sweep import spec as sweep_spec

    if resume is not None and out is not None and resume != out:
        raise fail("--out and --resume name different folders; --resume DIR alone goes on in DIR")
    folder = resume or out
    if folder is None:
        raise fail("sweep: --out DIR for a new sweep, or --resume DIR")
    try:
        folder_path(folder, "--resume" if resume is not None else "--out")
        if keep not in sweep_spec.KEEP:
            raise BenchError(f"--keep: '{keep}' is not one of: {', '.join(sweep_spec.KEEP)}")
        checked = sw.open_sweep(folder, sweep_file, resume is not None, create=False)
        if (runs := sweep_spec.size(checked)) > max_runs:   # said before a single point is listed
            raise BenchError(f"{checked.source}: {runs} runs, more than --max-runs {max_runs} "
                             f"(--max-runs {runs} runs it)")
        runner = sw.make_engine(engine, address, workers)  # a cluster out of reach: no folder made
        spec = sw.open_sweep(folder, sweep_file, resume is not None)
    except BenchError as e:
        raise fail(str(e)) from e
    total = len(spec.protocols) * len(sweep_spec.point_values(spec))
    already = len(sw.read_journal(folder))
    console.print(f"sweep {shown(spec.name)}: {total} runs on {engine} ({runner.workers} workers)"
                  + (f", {already} already done" if already else ""), highlight=False)
    failed = 0
    try:
        with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                      TimeElapsedColumn(), TimeRemainingColumn(), console=err_console,
                      disable=no_bar(quiet)) as bar:
            task = bar.add_task(shown(spec.name), total=total, completed=already)

            def progress(done: int, total_: int, row: dict) -> None:
                nonlocal failed
                failed += row["outcome"] != Outcome.PASS
                said = f"{spec.name} · {row['point']} {row['protocol']} {row['outcome']}"
                bar.update(task, completed=done, description=shown(said))

            result = sw.run_sweep(spec, folder, runner, keep=keep, progress=progress)
    except KeyboardInterrupt as cause:
        raise fail(f"interrupted: every finished run is in {folder}/results.parquet; "
                   f"--resume {folder} runs the rest", EXIT_ABORTED) from cause
    except BenchError as e:
        raise fail(str(e)) from e
    passed = sum(r["outcome"] == Outcome.PASS for r in result.rows)
    console.print(f"{passed} of {len(result.rows)} runs PASS ({result.ran} run now, {result.wall_s:.0f} s); "
                  f"{folder}/results.parquet, {folder}/summary.md", highlight=False)
    if not result.all_passed:
        raise typer.Exit(EXIT_FAIL)


app.command()(design)
app.command()(sweep)
