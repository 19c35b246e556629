"""The `rrsea-bench` command line."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated

import typer

import rrsea_bench  # its __version__ is read on use: importlib.metadata is not for every start
from rrsea_bench.backend.base import (
    COMMAND_GROUP,
    BackendOptions,
    available_backends,
    backend_plugins,
    create_backend,
)
from rrsea_bench.cli import bench as cli_bench
from rrsea_bench.cli import calib as cli_calib
from rrsea_bench.cli import design as cli_design
from rrsea_bench.cli import endurance as cli_endurance
from rrsea_bench.cli import logs as cli_logs
from rrsea_bench.cli import plan as cli_plan
from rrsea_bench.cli import runs as cli_runs
from rrsea_bench.cli import view as cli_view
from rrsea_bench.cli.options import (
    BACKEND_SETTINGS,
    DEFAULT_BACKEND,
    BackendOptionsCommand,
    backend_files,
    text_input,
)
from rrsea_bench.cli.output import (
    EXIT_ABORTED,
    EXIT_FAIL,
    EXIT_OK,
    _print_metrics,
    console,
    err_console,
    fail,
    finite,
    no_bar,
    shown,
    verdict_given,
    warn,
)
from rrsea_bench.cli.signals import ignore_stop_signals, stopped
from rrsea_bench.cli.suite import run_grid, run_suite
from rrsea_bench.cli.view import keep_serving, start_dashboard
from rrsea_bench.errors import AnalysisError, BenchError, ConfigError, RunAborted
from rrsea_bench.log.folder import (
    RunFolder,
    check_writable_file,
    folder_path,
    output_path,
    refuse_inputs,
    same_file,
)

# What only some commands need (pandas, matplotlib, scipy, rerun come with it) is imported in
# those commands: `--help`, `version`, `protocols` and a bad argument answer at once.
VIEWER_MODES = ("save", "serve", "spawn")  # viz/viewer.py's MODES, without its imports at start-up

app = typer.Typer(add_completion=True, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="Bench tests and data acquisition for rotary series elastic actuators.")


# Where an unexpected error's traceback goes: the run folder once there is one.
_crash_dir: Path | None = None


def _show_version(value: bool) -> None:
    if value:
        console.print(rrsea_bench.__version__, highlight=False)
        raise typer.Exit()


class _OneLineHandler(logging.Handler):
    """Log records as the CLI's own warnings: one line each on stderr, never wrapped."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            level = record.levelno
            colour = "red" if level >= logging.ERROR else "yellow" if level >= logging.WARNING else "dim"
            where = f"{record.name}: " if level < logging.INFO else ""
            message = " ".join(self.format(record).split("\n"))
            text = shown(where + message)
            err_console.print(f"[{colour}]{record.levelname.lower()}:[/] {text}", highlight=False,
                              soft_wrap=True)
        except Exception:
            self.handleError(record)


def configure_logging(verbose: int) -> None:
    """Warnings always; -v what rrsea-bench does (info); -vv debug, from every library too."""
    root = logging.getLogger()
    for handler in [h for h in root.handlers if isinstance(h, _OneLineHandler)]:
        root.removeHandler(handler)
    root.addHandler(_OneLineHandler())
    root.setLevel(logging.DEBUG if verbose >= 2 else logging.WARNING)
    logging.getLogger("rrsea_bench").setLevel(logging.DEBUG if verbose >= 2 else
                                              logging.INFO if verbose == 1 else logging.WARNING)


@app.callback()
def _root(
    version: Annotated[bool, typer.Option("--version", is_eager=True, callback=_show_version,
                                          help="Print the version and exit.")] = False,
    verbose: Annotated[int, typer.Option("-v", "--verbose", count=True,
                                         help="Say more on stderr: -v what it does, -vv debug.")] = 0,
) -> None:
    """Bench tests and data acquisition for rotary series elastic actuators."""
    configure_logging(verbose)


@app.command(cls=BackendOptionsCommand)
def run(
    ctx: typer.Context,
    protocol: Annotated[str, typer.Argument(help="protocol name (see `protocols`) or a .toml file")],
    backend: Annotated[str, typer.Option(help="sim | hw | an installed plug-in (`rrsea-bench backends`); "
                                              "each brings its own options")] = DEFAULT_BACKEND,
    config: Annotated[str | None, typer.Option(help="high | medium | low | a parameter .toml file "
                                                    "(default high)")] = None,
    out: Annotated[str | None, typer.Option(help="run folder (default runs/<protocol>-<time>)")] = None,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="an existing run in --out is moved aside "
                                                                "to OUT.old-<time>")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="no progress bar")] = False,
    controller: Annotated[str | None, typer.Option(help="pi | scheduled (default: the file's)")] = None,
    rerun: Annotated[str | None, typer.Option(help="live dashboard: spawn | serve | save")] = None,
    rerun_file: Annotated[str | None, typer.Option(help="with --rerun save (default RUN/run.rrd)")] = None,
    serve_seconds: Annotated[float | None, typer.Option(min=0.0, callback=finite, help=(
        "with --rerun serve: keep serving this long after the run (default: until Ctrl-C)"))] = None,
    unit: Annotated[str, typer.Option(help="serial number of the unit under test")] = "",
    operator: Annotated[str, typer.Option(help="who runs the test")] = "",
    station: Annotated[str, typer.Option(help="the bench (default: the bench file's name)")] = "",
    note: Annotated[str, typer.Option(help="a note kept with the run")] = "",
    catalog: Annotated[str | None, typer.Option(help="run catalogue: a file or postgresql://… URL "
                                                     "(default catalog.sqlite beside the run folder; "
                                                     "'none': none)")] = None,
    junit: Annotated[Path | None, typer.Option(help="also write the verdict as JUnit XML here")] = None,
    profile: Annotated[str | None, typer.Option(
        help="with `all`: every protocol on the profile's configurations too (paper)")] = None,
    compensation: Annotated[bool, typer.Option(
        "--compensation", help="feed forward the friction and cogging the file's [compensation] "
                               "measured (`plan datasheet` writes one)")] = False,
) -> None:
    """Run one protocol (or `all`) and write run.mcap, metrics.json and plots to the run folder."""
    global _crash_dir
    settings = {k: v for k, v in ctx.meta.get(BACKEND_SETTINGS, {}).items() if v is not None}
    files = backend_files(backend, settings)
    # The suite's and a grid's runs are of no unit, kept in their own folder: what only one run
    # can carry is refused rather than dropped without a word.
    one_run_only = {"--unit": unit, "--operator": operator, "--station": station, "--note": note,
                    "--compensation": compensation or None,
                    "--catalog": None if catalog == "none" else catalog, "--junit": junit, "--rerun": rerun,
                    "--rerun-file": rerun_file, "--serve-seconds": serve_seconds}
    refused = [option for option, value in one_run_only.items() if value not in (None, "")]
    if protocol == "all":
        if refused:
            raise fail(f"run all: {refused[0]} does not apply (the suite's runs are the paper's protocols "
                       "on the simulated configurations, in its own folder; `runs import DIR` indexes them)")
        run_suite(backend, out, settings, quiet, overwrite, config, controller, profile)
        return
    if profile is not None:
        raise fail(f"--profile: for `run all`; one protocol takes --config {profile}-high "
                   "(or -medium, -low)")
    viewer = None
    folder: RunFolder | None = None
    record: RunRecord | None = None
    try:
        from rrsea_bench.model.params import load_params, with_compensation, with_controller
        from rrsea_bench.protocol import load_protocol

        out_given = folder_path(out, "--out")
        rrd_given = output_path(rerun_file, "--rerun-file")
        text_input(protocol, "protocol", named=True)
        for given, option in ((config, "--config"), *files):
            text_input(given, option)
        proto = load_protocol(protocol)
        if proto.is_grid:   # impedance_range: a run a point, in its own folder; its maps catalogued
            grid_only = [o for o in refused if o not in ("--unit", "--operator", "--station", "--note",
                                                          "--catalog")]
            if grid_only:
                raise ConfigError(f"run {proto.name}: {grid_only[0]} does not apply (a grid's runs, one a "
                                  "point, are kept in its own folder)")
            from rrsea_bench.result import RunRecord

            run_grid(proto, backend, out, settings, quiet, overwrite, config, controller,
                     RunRecord(unit, operator, station, note), catalog)
            return
        params = with_controller(load_params(config or "high"), controller)
        if compensation:
            params = with_compensation(params)
        # Here, once the protocol and parameters are read: a bad one is an answer at once.
        from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

        from rrsea_bench.records.outputs import to_catalog, to_junit
        from rrsea_bench.result import RunRecord
        from rrsea_bench.runner import default_out_dir, run_protocol

        out_dir = out_given or default_out_dir(proto.name)
        # The catalogue is an input too: the run is added to it, never written over it.
        inputs = [proto.path, Path(params.source) if params.source else None, *(path for path, _ in files),
                  cli_runs.catalog_file(catalog, out_dir.parent / "catalog.sqlite")]
        for name in ("run.mcap", "metrics.json"):
            refuse_inputs(out_dir / name, inputs, "--out", run_log_ok=True)
        rrd = rrd_given or out_dir / "run.rrd"
        if rerun is not None and rerun not in VIEWER_MODES:
            raise ConfigError(f"--rerun: '{rerun}' is not one of: {', '.join(VIEWER_MODES)}")
        # An option that would do nothing is refused, not dropped without a word.
        if rerun_file is not None and rerun != "save":
            raise ConfigError("--rerun-file: only with --rerun save (the file a saved dashboard goes to)")
        if serve_seconds is not None and rerun != "serve":
            raise ConfigError("--serve-seconds: only with --rerun serve (how long the web viewer stays up)")
        if rerun is not None:
            refuse_inputs(rrd, inputs, "--rerun-file")
            if any(same_file(rrd, out_dir / name) for name in ("run.mcap", "metrics.json")):
                raise ConfigError(f"--rerun-file: {rrd} is where the run writes its log or metrics")
            if rrd_given is not None:
                check_writable_file(rrd, "--rerun-file")
        if junit is not None:
            refuse_inputs(junit, [*inputs, out_dir / "run.mcap"], "--junit")
            check_writable_file(junit, "--junit", stream_ok=True)
        drive = create_backend(backend, BackendOptions(params, proto.spec.fixture, proto.spec.fixture_options,
                                                       settings))
        record = RunRecord(unit, operator, station or drive.settings().get("station", ""), note)
        if mismatch := record.mismatch(params):
            warn(mismatch)
        # The catalogue and JUnit take every run that started, an ABORTED or ERROR one too.
        outputs = [] if catalog == "none" else [to_catalog(catalog)]
        if junit is not None:
            outputs.append(to_junit(junit))
        folder = RunFolder(out_dir, overwrite=overwrite).open()
        _crash_dir = out_dir
        dashboard = None
        if rerun is not None:
            dashboard, viewer = start_dashboard(rerun, rrd, proto.spec.analysis, params.spring)
        with Progress(TextColumn("[bold]{task.description}"), BarColumn(),
                      TextColumn("{task.percentage:>3.0f}%"), TimeRemainingColumn(),
                      console=err_console, disable=no_bar(quiet), transient=True) as bar:
            label = f"{proto.name} · {params.configuration_name or params.name} · {backend}"
            task = bar.add_task(shown(label), total=1.0)
            result = run_protocol(proto, params, drive, out_dir, dashboard=dashboard, folder=folder,
                                  progress=lambda k, n: bar.update(task, completed=k / n), record=record,
                                  outputs=outputs)
            # The verdict is given: a signal now must neither change nor hide it (until the
            # command ends; in the CLI's process main() then ignores them to the exit).
            ctx.call_on_close(ignore_stop_signals())
    except stopped(BenchError) as e:
        # The run has ended: a late Ctrl-C or SIGTERM must not cut the report short.
        ctx.call_on_close(ignore_stop_signals())
        if viewer:  # a served web viewer is a process of its own: never leave it behind
            viewer.close()
        started = folder is not None and folder.started
        if folder is not None:
            folder.close()
        if isinstance(e, AnalysisError):
            raise fail(str(e), EXIT_ABORTED) from e
        if isinstance(e, RunAborted):
            raise fail(f"run aborted: {e}; log in {out_dir}/run.mcap", EXIT_ABORTED) from e
        if isinstance(e, BenchError):
            raise fail(str(e) + ("" if folder is None or started else
                                  f" (nothing ran; the start-up log is in {out_dir}/run.mcap)")) from e
        if not started:
            raise fail("interrupted before the run started; nothing ran", EXIT_ABORTED) from e
        raise fail(f"interrupted; the drive was set to zero current and the log closed in "
                   f"{out_dir}/run.mcap", EXIT_ABORTED) from e
    except BaseException:
        if viewer:
            viewer.close()
        if folder is not None:
            folder.close()
        raise
    folder.close()
    if folder.moved_aside is not None:
        console.print(shown(f"the run that was in {out_dir} is now in {folder.moved_aside}"),
                      highlight=False, soft_wrap=True)
    for warning in result.warnings:
        warn(warning)
    verdict_given(EXIT_OK if result.passed else EXIT_FAIL)
    _print_metrics(result.metrics_json)
    for failure in result.failures:
        err_console.print(f"[red]not met:[/] {shown(failure)}", highlight=False, soft_wrap=True)
    timing = result.analysis.timing if result.analysis else {}
    if timing:
        console.print(f"loop: lateness median {timing['lateness_median_us']:.0f} µs, p99 "
                      f"{timing['lateness_p99_us']:.0f} µs, max {timing['lateness_max_us']:.0f} µs; "
                      f"{timing['overruns']} overruns, {timing['skipped_ticks']} ticks skipped; "
                      f"{timing['dropped_samples']} samples dropped",
                      highlight=False)
        took = f"{result.sim_s:.1f} s on the bench"
    else:
        took = (f"{result.sim_s:.1f} s simulated in {result.wall_s:.1f} s, "
                f"{result.real_time_factor:.0f}x")
    console.print(f"[bold]{result.outcome}[/]  {shown(str(result.out_dir))}  ({took})",
                  highlight=False)
    if viewer:
        keep_serving(viewer, serve_seconds)
    if not result.passed:
        raise typer.Exit(EXIT_FAIL)


def protocols() -> None:
    """List the built-in protocols."""
    from rich.table import Table

    from rrsea_bench.model.params import builtin_configurations
    from rrsea_bench.protocol import builtin_protocols, load_protocol

    table = Table("protocol", "fixture", "mode", "duration", "description", box=None)
    for name in builtin_protocols():
        p = load_protocol(name)
        grid = p.impedance_grid() if p.is_grid else None
        duration = f"{p.duration_s():.0f} s" + (f" × {len(grid.points())} points" if grid else "")
        table.add_row(name, p.spec.fixture, p.spec.mode, duration, shown(p.spec.description))
    console.print(table)
    console.print(f"configurations: {', '.join(builtin_configurations())}; "
                  f"backends: {', '.join(available_backends())}", highlight=False)


def backends() -> None:
    """List the installed backends and the options each brings to `run`."""
    from rich.table import Table

    table = Table("backend", "option", "type", "default", "", box=None)
    for name, plugin in backend_plugins().items():  # one that does not load: a warning line
        table.add_row(f"[bold]{shown(name)}[/]", "", "", "", shown(plugin.description))
        for o in plugin.options:
            table.add_row("", o.cli_flag, o.type.__name__, "" if o.default is None else str(o.default),
                          shown(o.help))
    console.print(table)


def version() -> None:
    """Print the version."""
    console.print(rrsea_bench.__version__)


# The commands in the order `--help` lists them (`run` is registered where it is defined), then
# the groups.
app.command(cls=BackendOptionsCommand)(cli_plan.plan)
app.command(cls=BackendOptionsCommand)(cli_endurance.endurance)
app.command()(cli_view.view)
app.command()(cli_logs.analyze)
app.command()(cli_logs.report)
app.command()(protocols)
app.command()(backends)
app.command()(cli_logs.inspect)
app.command("recover")(cli_logs.recover_cmd)
app.command()(cli_design.design)
app.command()(cli_design.sweep)
app.command()(cli_design.tune)
app.command()(version)
app.add_typer(cli_calib.calib_app, name="calib")
app.add_typer(cli_runs.app, name="runs")
app.add_typer(cli_bench.app, name="bench")


def _command_names(target: typer.Typer) -> set[str]:
    """The names a Typer app answers to (typer names a command after its function, _ as -)."""
    names = {info.name or getattr(info.callback, "__name__", "") for info in target.registered_commands}
    names |= {group.name for group in target.registered_groups if group.name}
    return {name.lower().replace("_", "-") for name in names}


def core_command(argv: Sequence[str]) -> bool:
    """Whether argv names one of the core's own commands (so no plug-in command is looked for)."""
    first = next((a for a in argv if not a.startswith("-")), None)
    return first is not None and first in _command_names(app)


def add_plugin_commands(target: typer.Typer | None = None) -> None:
    """The commands of installed plug-ins (entry-point group rrsea_bench.commands: a function
    with typer annotations, or a Typer app); one that does not load is a warning line."""
    from importlib.metadata import entry_points

    target = target or app
    have = _command_names(target)
    for ep in sorted(entry_points(group=COMMAND_GROUP), key=lambda ep: ep.name):
        if ep.name in have:
            continue
        try:
            command = ep.load()
        except Exception as e:  # any error of a plug-in's import: the other commands still work
            warn(f"command plug-in '{ep.name}' ({ep.value}) does not load: {type(e).__name__}: "
                 f"{e}".splitlines()[0])
            continue
        if isinstance(command, typer.Typer):
            target.add_typer(command, name=ep.name)
        else:
            target.command(ep.name)(command)
