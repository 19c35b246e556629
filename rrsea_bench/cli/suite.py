"""`run all`: every protocol on the simulated configurations, and the paper's figures beside
ours."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import typer

from rrsea_bench.backend.base import backend_plugin
from rrsea_bench.cli.options import backend_files, text_input
from rrsea_bench.cli.output import EXIT_ABORTED, EXIT_FAIL, console, err_console, fail, no_bar, shown
from rrsea_bench.errors import BenchError, ConfigError, RunAborted, Terminated
from rrsea_bench.log.folder import folder_path
from rrsea_bench.types import Outcome

if TYPE_CHECKING:
    from rrsea_bench.protocol import Protocol
    from rrsea_bench.result import RunRecord
    from rrsea_bench.sweep.zwidth import ZWidthResult

T = TypeVar("T")
RunsProgress = Callable[[str, int, int], None]
# Where an unexpected error's traceback goes (cli/main.py): the suite's folder once there is one.
_crash_dir: Path | None = None


def _with_bar(label: str, quiet: bool, out_dir: Path, work: Callable[[RunsProgress], T]) -> T:
    """`work(progress)` under a bar of the runs done; a stop signal, an aborted run or another
    bench error as the one line and exit code of a command of many runs."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    try:
        with Progress(TextColumn("[bold]{task.description}"), BarColumn(),
                      TextColumn("{task.completed}/{task.total}"), TimeRemainingColumn(),
                      console=err_console, disable=no_bar(quiet), transient=True) as bar:
            task = bar.add_task(label, total=1)

            def progress(label: str, done: int, total: int) -> None:
                bar.update(task, description=shown(label), completed=done, total=total)

            return work(progress)
    except (KeyboardInterrupt, Terminated) as cause:
        raise fail(f"interrupted; finished runs are in {out_dir}", EXIT_ABORTED) from cause
    except RunAborted as e:
        raise fail(f"run aborted: {e}; logs in {out_dir}", EXIT_ABORTED) from e
    except BenchError as e:
        raise fail(str(e)) from e


def run_suite(backend: str, out: str | None, settings: dict[str, Any], quiet: bool, overwrite: bool,
             config: str | None, controller: str | None, profile: str | None = None) -> None:
    global _crash_dir
    from rich.table import Table

    from rrsea_bench.runner import default_out_dir
    from rrsea_bench.sweep.suite import run_all

    try:
        if config is not None:
            raise ConfigError("run all: --config does not apply (the suite runs high, medium and low)")
        if controller is not None:
            raise ConfigError("run all: --controller does not apply (the suite runs pi and scheduled)")
        # The backend's own options go to every run as they are; a file among them is read.
        for given, option in backend_files(backend, settings):
            text_input(given, option)
        # The suite swaps the spring configuration between its runs: a real bench cannot, and
        # its own spring would be judged against another's model (it drove a twin for 102 s and
        # was then refused at the first change of configuration).
        if backend_plugin(backend).load().realtime:
            raise ConfigError(f"run all: the suite runs every protocol on the simulated high, medium and low "
                              f"springs; a real-time bench ({backend}) has one spring: "
                              f"`run PROTOCOL --backend {backend}` runs each on it")
        from rrsea_bench.model.params import PROFILES

        if profile is not None and profile not in PROFILES:
            raise ConfigError(f"--profile: '{profile}' is not one of: {', '.join(PROFILES)}")
        out_dir = folder_path(out, "--out") or default_out_dir("all")
    except BenchError as e:
        raise fail(str(e)) from e
    _crash_dir = out_dir
    suite = _with_bar("suite", quiet, out_dir, lambda progress: run_all(
        out_dir, backend=backend, progress=progress, settings=settings, overwrite=overwrite,
        profile=profile or ""))
    extra = (f"{profile} profile", "ratio", "profile was") if profile else ()
    table = Table("paper's figure", "config", "paper", "ours", "ratio", *extra, box=None)
    for row in suite.comparison:
        ratio = f"{row['ratio']:.2f}" + (" [yellow]>2x[/]" if row["beyond_factor_2"] else "")
        flag = " [yellow]>2x[/]" if row.get("profile_beyond_factor_2") else ""
        cells = [f"{row['profile']:.3g} {row['unit']}", f"{row['profile_ratio']:.2f}{flag}",
                 row["profile_role"]] if profile else []
        table.add_row(shown(f"{row['protocol']}: {row['what']}"), row["config"],
                      f"{row['paper']:g} {row['unit']}", f"{row['ours']:.3g} {row['unit']}", ratio, *cells)
    console.print(table)
    for t in suite.trends:
        mark = "[green]holds[/]" if t["holds"] else "[red]does not hold[/]"
        console.print(f"{mark}: {shown(t['claim'])} ({shown(t['evidence'])})", highlight=False)
    for run in suite.not_passed():
        err_console.print(f"[red]not PASS:[/] {shown(run)}", highlight=False, soft_wrap=True)
    verdict = Outcome.PASS if suite.all_passed else Outcome.FAIL
    console.print(f"[bold]{verdict}[/]  {shown(str(out_dir))}/summary.md  ({suite.sim_s:.0f} s simulated)",
                  highlight=False)
    if not suite.all_passed:
        raise typer.Exit(EXIT_FAIL)


def run_grid(protocol: Protocol, backend: str, out: str | None, settings: dict[str, Any], quiet: bool,
             overwrite: bool, config: str | None, controller: str | None, record: RunRecord | None = None,
             catalog: str | None = None) -> None:
    """`run impedance_range`: every point of the grid on --config, or on the simulated high,
    medium and low; the Z-width map of each beside its prediction, its runs and maps into the
    catalogue (`catalog`: a file or URL, default catalog.sqlite beside the folder; "none")."""
    global _crash_dir
    from rich.table import Table

    from rrsea_bench.model.params import load_params, with_controller
    from rrsea_bench.runner import default_out_dir
    from rrsea_bench.sweep.suite import CONFIGS
    from rrsea_bench.sweep.zwidth import run_impedance_range

    try:
        for given, option in backend_files(backend, settings):
            text_input(given, option)
        if config is not None:
            text_input(config, "--config")
        # A bench has one spring: its grid runs on the unit's file; the simulator's on all three.
        names = [config] if config is not None else (
            ["high"] if backend_plugin(backend).load().realtime else list(CONFIGS))
        configurations = [(Path(n).stem if n.endswith(".toml") else n,
                           with_controller(load_params(n), controller)) for n in names]
        out_dir = folder_path(out, "--out") or default_out_dir(protocol.name)
    except BenchError as e:
        raise fail(str(e)) from e
    _crash_dir = out_dir
    result = _with_bar(protocol.name, quiet, out_dir, lambda progress: run_impedance_range(
        protocol, configurations, out_dir, backend=backend, settings=settings, progress=progress,
        overwrite=overwrite, record=record))
    if catalog != "none":
        try:
            catalogue_grid(catalog if catalog is not None else out_dir.parent / "catalog.sqlite", result)
        except BenchError as e:   # the grid's files hold it all: said, not fatal
            err_console.print(f"[yellow]warning:[/] {shown(str(e))}", highlight=False, soft_wrap=True)
    table = Table("config", "controller", "stable", "K_v,max at B_v≈0", "predicted", "area", box=None)
    for m in result.maps:
        s = m.summary()

        def number(x: float | None) -> str:
            return "—" if x is None or x != x or x in (float("inf"), float("-inf")) else f"{x:.3g}"

        table.add_row(shown(m.configuration), m.controller, f"{s['stable_points']}/{s['points']}",
                      number(s['largest_stable_stiffness_nm_per_rad']),
                      number(s['predicted_largest_stable_stiffness_nm_per_rad']),
                      f"{s['stable_area_nm2_s_per_rad2']:.3g}")
    console.print(table)
    console.print("K_v in N·m/rad; area ∫ K_v,max dB_v in N·m/rad × N·m·s/rad", highlight=False)
    console.print(f"[bold]DONE[/]  {shown(str(out_dir))}/zwidth.png  ({shown(str(out_dir))}/summary.md)",
                  highlight=False, soft_wrap=True)


def catalogue_grid(catalog: str | Path, result: ZWidthResult) -> None:
    """Every point's run, then each map (its figures: `runs trend largest_stable_stiffness_nm_per_rad`),
    into the catalogue. Raises BenchError, saying `runs import` adds them later, when it cannot."""
    from rrsea_bench.records.catalog import Catalog
    from rrsea_bench.sweep.zwidth import map_file

    try:
        with Catalog(catalog) as cat:
            for m in result.maps:
                for p in m.points:
                    cat.index_run(result.out_dir / p.folder)
                cat.index_map(result.out_dir / map_file(m.configuration))
    except BenchError as e:
        raise BenchError(f"not in the catalogue: {e} (`rrsea-bench runs import {result.out_dir}` "
                         "adds the grid later)") from e
