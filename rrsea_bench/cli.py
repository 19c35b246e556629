"""The `rrsea-bench` command line."""

from __future__ import annotations

import importlib
import json
import math
import sys
from pathlib import Path
from typing import Annotated, Any

import rerun as rr
import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

try:  # typer ≥ 0.22 carries its own copy of click
    from typer._click import exceptions as click_errors
except ImportError:  # pragma: no cover - older typer on click
    from click import exceptions as click_errors  # type: ignore[no-redef]

from rrsea_bench import __version__, tuning
from rrsea_bench.analysis import analyze as analyze_log
from rrsea_bench.analysis import params_from_log
from rrsea_bench.calibration import (
    data_from_csv,
    data_from_log,
    fit,
    fit_dynamics,
    write_calibration,
    write_dynamics,
)
from rrsea_bench.dashboard import Dashboard, Viewer, open_viewer
from rrsea_bench.errors import BackendError, BenchError, RunAborted
from rrsea_bench.hal import available_backends, create_backend
from rrsea_bench.model import SpringModel
from rrsea_bench.params import builtin_configurations, load_params, with_controller
from rrsea_bench.plots import plot_run
from rrsea_bench.protocol import builtin_protocols, load_protocol
from rrsea_bench.recording import STATE_FIELD_NAMES, Recorder
from rrsea_bench.runlog import load_run, summarize
from rrsea_bench.runner import (
    Terminated,
    backend_options,
    default_out_dir,
    finish_dashboard,
    run_protocol,
)
from rrsea_bench.suite import run_all

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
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
    controller: Annotated[str | None, typer.Option(help="pi | scheduled (default: the file's)")] = None,
    rerun: Annotated[str | None, typer.Option(help="live dashboard: spawn | serve | save")] = None,
    rerun_file: Annotated[Path | None, typer.Option(help="with --rerun save (default RUN/run.rrd)")] = None,
    serve_seconds: Annotated[float | None, typer.Option(help="with --rerun serve: keep serving this "
                                                        "long after the run (default: until Ctrl-C)")] = None,
) -> None:
    """Run one protocol (or `all`) and write run.mcap, metrics.json and plots to the run folder."""
    if protocol == "all":
        _run_all(backend, out, seed, quiet)
        return
    viewer = None
    try:
        proto = load_protocol(protocol)
        params = with_controller(load_params(config), controller)
        drive = create_backend(backend, backend_options(proto, params, seed, bench))
        out_dir = out or default_out_dir(proto.name)
        dashboard = None
        if rerun is not None:
            dashboard, viewer = _dashboard(rerun, rerun_file or out_dir / "run.rrd", proto.spec.analysis,
                                           SpringModel.from_params(params.spring))
        with Progress(TextColumn("[bold]{task.description}"), BarColumn(),
                      TextColumn("{task.percentage:>3.0f}%"), TimeRemainingColumn(),
                      console=err_console, disable=quiet, transient=True) as bar:
            task = bar.add_task(f"{proto.name} · {params.configuration_name or params.name} · {backend}",
                                total=1.0)
            result = run_protocol(proto, params, drive, out_dir, dashboard=dashboard,
                                  progress=lambda k, n: bar.update(task, completed=k / n))
    except (KeyboardInterrupt, Terminated, BenchError) as e:
        if viewer:  # a served web viewer is a process of its own: never leave it behind
            viewer.close()
        if isinstance(e, RunAborted):
            raise _fail(f"run aborted: {e}; log in {out_dir}/run.mcap", EXIT_ABORTED) from None
        if isinstance(e, BenchError):
            raise _fail(str(e)) from None
        raise _fail(f"interrupted; the drive was set to zero current and the log closed in "
                    f"{out_dir}/run.mcap", EXIT_ABORTED) from None
    _print_metrics(result.analysis.to_dict())
    timing = result.analysis.timing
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
    console.print(f"[bold]{result.analysis.outcome}[/]  {result.out_dir}  ({took})", highlight=False)
    if viewer:
        _keep_serving(viewer, serve_seconds)
    if result.analysis.outcome != "PASS":
        raise typer.Exit(EXIT_FAIL)


def _dashboard(mode: str, rrd: Path, analysis: str,
               model: SpringModel) -> tuple[Dashboard | None, Viewer | None]:
    """The dashboard for --rerun MODE; without a display, spawn says so and the run goes on."""
    rec = rr.RecordingStream("rrsea_bench")
    try:
        viewer = open_viewer(rec, mode, rrd)
    except BackendError as e:
        if mode != "spawn":
            raise
        err_console.print(f"[yellow]warning:[/] {e}; running without a dashboard", highlight=False,
                          soft_wrap=True)
        return None, None
    if mode == "serve":
        err_console.print(f"dashboard: {viewer.address}", highlight=False, soft_wrap=True)
    return Dashboard(rec, analysis, model), viewer


def _keep_serving(viewer: Viewer, seconds: float | None) -> None:
    if viewer.mode == "save":
        console.print(f"dashboard saved: {viewer.address}", highlight=False)
        return
    if viewer.mode == "serve":
        how = f"for {seconds:g} s" if seconds is not None else "until Ctrl-C"
        try:  # a Ctrl-C at any moment must not leave the web viewer's process behind
            err_console.print(f"serving the dashboard at {viewer.address} {how}", highlight=False,
                              soft_wrap=True)
            viewer.wait(seconds)
        finally:
            viewer.close()


@app.command()
def view(
    log: Annotated[Path, typer.Argument(help="a run.mcap file")],
    serve: Annotated[bool, typer.Option("--serve", help="serve a web viewer on 127.0.0.1")] = False,
    save: Annotated[Path | None, typer.Option(help="write the dashboard to this .rrd file")] = None,
    serve_seconds: Annotated[float | None, typer.Option(help="with --serve: how long (default: "
                                                        "until Ctrl-C)")] = None,
) -> None:
    """The run's dashboard from its log; the layout follows the protocol it recorded."""
    mode = "serve" if serve else "save" if save else "spawn"
    try:
        run_log = load_run(log)
        analysis = analyze_log(run_log)
        params = params_from_log(run_log)
        rec = rr.RecordingStream("rrsea_bench")
        viewer = open_viewer(rec, mode, save)
        if mode == "serve":
            err_console.print(f"dashboard: {viewer.address}", highlight=False, soft_wrap=True)
        dashboard = Dashboard(rec, analysis.analysis, SpringModel.from_params(params.spring))
        columns = [run_log.samples[name].to_numpy() for name in STATE_FIELD_NAMES]
        rows = list(zip(*columns, strict=True))
        for start in range(0, len(rows), Recorder.BATCH):
            dashboard.add(rows[start:start + Recorder.BATCH])
        finish_dashboard(dashboard, run_log, analysis)
    except BenchError as e:
        raise _fail(str(e)) from None
    _keep_serving(viewer, serve_seconds)


def _run_all(backend: str, out: Path | None, seed: int, quiet: bool) -> None:
    out_dir = out or default_out_dir("all")
    try:
        with Progress(TextColumn("[bold]{task.description}"), BarColumn(),
                      TextColumn("{task.completed}/{task.total}"), TimeRemainingColumn(),
                      console=err_console, disable=quiet, transient=True) as bar:
            task = bar.add_task("suite", total=1)

            def progress(label: str, done: int, total: int) -> None:
                bar.update(task, description=label, completed=done, total=total)

            suite = run_all(out_dir, backend=backend, seed=seed, progress=progress)
    except (KeyboardInterrupt, Terminated):
        raise _fail(f"interrupted; finished runs are in {out_dir}", EXIT_ABORTED) from None
    except RunAborted as e:
        raise _fail(f"run aborted: {e}; logs in {out_dir}", EXIT_ABORTED) from None
    except BenchError as e:
        raise _fail(str(e)) from None
    table = Table("paper's figure", "config", "paper", "ours", "ratio", box=None)
    for row in suite.comparison:
        ratio = f"{row['ratio']:.2f}" + (" [yellow]>2x[/]" if row["beyond_factor_2"] else "")
        table.add_row(f"{row['protocol']}: {row['what']}", row["config"],
                      f"{row['paper']:g} {row['unit']}", f"{row['ours']:.3g} {row['unit']}", ratio)
    console.print(table)
    for t in suite.trends:
        mark = "[green]holds[/]" if t["holds"] else "[red]does not hold[/]"
        console.print(f"{mark}: {t['claim']} ({t['evidence']})", highlight=False)
    verdict = "PASS" if suite.all_passed else "FAIL"
    console.print(f"[bold]{verdict}[/]  {out_dir}/summary.md  ({suite.sim_s:.0f} s simulated)",
                  highlight=False)
    if not suite.all_passed:
        raise typer.Exit(EXIT_FAIL)


@app.command()
def analyze(log: Annotated[Path, typer.Argument(help="a run.mcap file")],
            out: Annotated[Path | None, typer.Option(help="where to write metrics.json "
                                                     "(default: beside the log)")] = None,
            plots: Annotated[bool, typer.Option(help="redraw the run's plots too")] = True) -> None:
    """Recompute metrics.json (and the plots) of a run from its log alone."""
    try:
        run_log = load_run(log)
        analysis = analyze_log(run_log)
    except BenchError as e:
        raise _fail(str(e)) from None
    out_dir = out or log.parent
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "metrics.json").write_text(json.dumps(analysis.to_dict(), indent=2) + "\n")
    if plots:
        plot_run(run_log, analysis, out_dir)
    _print_metrics(analysis.to_dict())
    console.print(f"[bold]{analysis.outcome}[/]  {out_dir / 'metrics.json'}", highlight=False)
    if analysis.outcome != "PASS":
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
    try:
        summary = summarize(log)
        end = load_run(log).event("end")
    except BenchError as e:
        raise _fail(str(e)) from None
    console.print(f"[bold]{log}[/]  {summary.messages} messages over {summary.duration_s:.3f} s, "
                  f"{summary.chunks} chunks", highlight=False)
    table = Table("topic", "encoding", "schema", "messages", box=None)
    for topic, encoding, schema, count in summary.channels:
        table.add_row(topic, encoding, schema, str(count))
    console.print(table)
    for name, data in summary.metadata.items():
        shown = ", ".join(f"{k}={v}" for k, v in list(data.items())[:12])
        console.print(f"[bold]metadata {name}[/]: {shown}" + (" …" if len(data) > 12 else ""),
                      highlight=False)
    for name, size in summary.attachments:
        console.print(f"attachment {name} ({size} bytes)", highlight=False)
    if end:
        console.print(f"ended: {end.get('reason')} after {end.get('samples')} samples "
                      f"({end.get('dropped_samples', 0)} dropped)", highlight=False)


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


calib_app = typer.Typer(no_args_is_help=True, help="Fit the actuator model to measured data.")
app.add_typer(calib_app, name="calib")


@calib_app.command("fit")
def calib_fit(
    data: Annotated[Path, typer.Argument(help="a quasi-static run.mcap, or a CSV file with --format csv")],
    output: Annotated[Path, typer.Option("-o", "--output", help="parameter file to write")],
    fmt: Annotated[str, typer.Option("--format", help="mcap | csv")] = "mcap",
    config: Annotated[str, typer.Option(help="CSV: nominal parameters, high | medium | low | FILE")] = "high",
    time_column: Annotated[str, typer.Option(help="CSV: time column (s)")] = "t_s",
    inner_column: Annotated[str, typer.Option(help="CSV: inner plate angle column")] = "inner",
    outer_column: Annotated[str, typer.Option(help="CSV: outer plate angle column")] = "outer",
    torque_column: Annotated[str, typer.Option(help="CSV: torque column (N·m)")] = "torque_nm",
    counts_per_rev: Annotated[int | None, typer.Option(min=2, help="CSV: angles are encoder counts")] = None,
) -> None:
    """Fit the spring model (stiffness, pre-tension, offset, encoder zero, sensor bias, hysteresis)."""
    try:
        if fmt == "mcap":
            log = load_run(data)
            measured = data_from_log(log)
            base = params_from_log(log)
        elif fmt == "csv":
            base = load_params(config)
            measured = data_from_csv(data, time=time_column, inner=inner_column, outer=outer_column,
                                     torque=torque_column, counts_per_rev=counts_per_rev)
        else:
            raise _fail(f"--format: '{fmt}' is not one of: mcap, csv")
        result = fit(measured, base.spring)
        written = write_calibration(result, base, measured, output)
    except BenchError as e:
        raise _fail(str(e)) from None
    table = Table("parameter", "nominal", "fitted", "± 95 %", "", box=None)
    for name, value in result.values.items():
        held = "held" if name in result.held else ""
        table.add_row(name, f"{result.nominal[name]:.6g}", f"{value:.6g}", f"{result.ci95[name]:.3g}", held)
    console.print(table)
    for warning in result.warnings:
        err_console.print(f"[yellow]warning:[/] {warning}", highlight=False)
    report = result.report()
    console.print(f"RMS error {result.rms_before_nm:.3f} → {result.rms_after_nm:.3f} N·m "
                  f"({report['rms_before_pct_peak']:.2f} → {report['rms_after_pct_peak']:.2f} % of peak), "
                  f"condition number {result.condition_number:.3g}; wrote "
                  + ", ".join(str(p) for p in written), highlight=False)


@calib_app.command("fit-dynamics")
def calib_fit_dynamics(
    log: Annotated[Path, typer.Argument(help="an open-loop chirp run.mcap (chirp_open_loop)")],
    output: Annotated[Path, typer.Option("-o", "--output", help="parameter file to write")],
    config: Annotated[str | None, typer.Option(help="parameters whose spring to use (default: the log's); "
                                                    "a calib fit file is best")] = None,
) -> None:
    """Fit inertia, viscous and Coulomb friction, torque constant and delay to an open-loop chirp."""
    try:
        run_log = load_run(log)
        base = load_params(config) if config else params_from_log(run_log)
        result = fit_dynamics(run_log, base)
        written = write_dynamics(result, base, str(log), output)
    except BenchError as e:
        raise _fail(str(e)) from None
    table = Table("parameter", "nominal", "fitted", "± 95 %", box=None)
    for name, value in result.values.items():
        table.add_row(name, f"{result.nominal[name]:.5g}", f"{value:.5g}", f"{result.ci95[name]:.2g}")
    console.print(table)
    console.print(f"RMS log error {result.rms_log_error:.3f} over {result.points} points; wrote {written}",
                  highlight=False)


@app.command()
def twin(
    write_bench: Annotated[Path, typer.Option(help="write the bench file that reaches the twins here")],
    motor: Annotated[str, typer.Option(help="innfos | mit")] = "innfos",
    config: Annotated[str, typer.Option(help="high | medium | low | a parameter .toml file")] = "high",
    protocol: Annotated[str | None, typer.Option(help="take the fixture from this protocol "
                                                      "(default: locked output)")] = None,
    seed: Annotated[int, typer.Option(min=0, help="simulator seed")] = 0,
    fault: Annotated[str, typer.Option(help="inject a fault (can-drop, can-late, drive-fault, motor-silent, "
                                            "encoder-error, serial-garbage, udp-loss, ...)")] = "none",
    fault_after: Annotated[float, typer.Option(help="seconds after the drive is first enabled")] = 1.0,
    torque_sensor: Annotated[bool, typer.Option(help="serve a Net F/T sensor")] = True,
) -> None:
    """Run the simulated actuator behind device twins (CAN over slcan on a pseudo-terminal,
    AksIM-2 encoders on pseudo-terminals, Net F/T on 127.0.0.1) until Ctrl-C."""
    try:
        twins = importlib.import_module("sim_backend.twin")
    except ImportError as e:
        raise _fail(f"twin: the sim_backend package is not installed ({e})") from None
    if motor not in ("innfos", "mit"):
        raise _fail(f"--motor: unknown motor '{motor}' (innfos, mit)")
    try:
        params = load_params(config)
        fixture, options = "locked", {}
        if protocol is not None:
            spec = load_protocol(protocol).spec
            fixture, options = spec.fixture, dict(spec.fixture_options)

        def ready(bench: Any) -> None:
            m = bench.motor
            console.print(f"twin up: {m.protocol} drive on {m.interface} {m.channel}, encoders "
                          f"{bench.encoders.inner.port} {bench.encoders.outer.port}"
                          + (f", Net F/T 127.0.0.1:{bench.torque_sensor.port}" if bench.torque_sensor else "")
                          + f"; bench file {write_bench}. Ctrl-C stops it.", highlight=False, soft_wrap=True)

        twins.serve(params, write_bench, motor=motor, fixture=fixture, fixture_options=options, seed=seed,
                    faults=twins.faults_from(fault, fault_after), torque_sensor=torque_sensor, on_ready=ready)
    except BenchError as e:
        raise _fail(str(e)) from None


@app.command()
def tune(
    config: Annotated[str, typer.Option(help="high | medium | low | a parameter .toml file")] = "high",
    controller: Annotated[str, typer.Option(help="scheduled (outer gains per stiffness) | pi (one set)")
                          ] = "scheduled",
    target_bandwidth: Annotated[float, typer.Option(help="Hz, closed loop, at every operating stiffness")
                                ] = 18.0,
    gain_margin: Annotated[float, typer.Option(help="dB, every gain at once, at the motor input")] = 6.0,
    phase_margin: Annotated[float, typer.Option(help="degrees, worst crossing, at the motor input")] = 40.0,
    max_peak: Annotated[float, typer.Option(help="dB, resonant peak of the closed loop")] = 3.0,
    max_friction_gain: Annotated[float, typer.Option(help="N·m of torque error per N·m of friction at "
                                                          "1 Hz (the paper's gains: 0.07)")] = 0.05,
    max_overshoot: Annotated[float, typer.Option(help="%, step response")] = 25.0,
    torque: Annotated[float, typer.Option(help="N·m: tune for the stiffness anywhere within ±torque")] = 10.0,
    stiffness: Annotated[tuple[float, float] | None, typer.Option(
        help="N·m/°: tune over this stiffness range instead (e.g. to cover several configurations)")] = None,
    output: Annotated[Path | None, typer.Option("-o", "--output", help="parameter file to write "
                                                "(default runs/tune/<config>-<controller>.toml)")] = None,
    check: Annotated[bool, typer.Option(help="run chirp_closed_loop and step on the simulator with them")
                     ] = True,
    force: Annotated[bool, typer.Option(help="write the file even if the requirement is not met")] = False,
) -> None:
    """Find torque-controller gains on the linearised loop for a target closed-loop bandwidth
    with stated margins, check them on the simulator, and write them into a parameter file."""
    if controller not in ("pi", "scheduled"):
        raise _fail(f"--controller: '{controller}' is not one of: pi, scheduled")
    try:
        params = load_params(config)
        req = tuning.Requirement(target_bandwidth, gain_margin, phase_margin, max_peak, max_friction_gain,
                                 max_overshoot)
        k = (tuning.stiffness_points(stiffness[0] / tuning.DEG, stiffness[1] / tuning.DEG) if stiffness
             else tuning.operating_stiffness(params, torque))
        with console.status(f"tuning {controller} gains at {len(k)} stiffnesses"):
            result = tuning.tune(params, controller, req, k)
    except BenchError as e:
        raise _fail(str(e)) from None
    table = Table("K_eq N·m/°", "kpt", "kit", "bandwidth Hz", "GM dB", "PM °", "peak dB", "friction",
                  "overshoot %", box=None, title=f"{controller}: kpv {result.inner.kpv:.3g}, kiv "
                  f"{result.inner.kiv:.3g}, ω_c {result.inner.velocity_filter_hz:.0f} Hz (linearised loop)")
    for f, kpt, kit in zip(result.figures, result.kpt, result.kit, strict=True):
        table.add_row(f"{f.stiffness_nm_per_rad * tuning.DEG:.3f}", f"{kpt:.4g}", f"{kit:.4g}",
                      f"{f.bandwidth_hz:.1f}", f"{f.gain_margin_db:.1f}", f"{f.phase_margin_deg:.0f}",
                      f"{f.peak_db:.1f}", f"{f.friction_gain:.3f}", f"{f.overshoot_pct:.0f}")
    console.print(table)
    name = Path(config).stem if config.endswith(".toml") else config
    output = output or Path("runs") / "tune" / f"{name}-{controller}.toml"
    if not result.met:
        failures = result.failures()
        more = f" (and {len(failures) - 4} more)" if len(failures) > 4 else ""
        then = "writing anyway (--force)" if force else "nothing written (--force writes it)"
        err_console.print(f"[bold red]not met:[/] {'; '.join(failures[:4])}{more}; {then}",
                          highlight=False, soft_wrap=True)
        if not force:
            raise typer.Exit(EXIT_FAIL)
    tuned = tuning.tuned_params(params, result)
    if check:
        with console.status("checking on the simulator: chirp_closed_loop, step"):
            checks = tuning.check_on_sim(tuned, output.with_suffix(""))
        for c in checks:
            console.print(f"simulator: {c.name} {c.measured:.3g} measured, {c.predicted:.3g} predicted "
                          f"(at K_eq {c.stiffness_nm_per_deg:.3f} N·m/°)", highlight=False)
        tuned = tuning.with_check(tuned, controller, checks)
    console.print(f"wrote {tuning.write_tuned(tuned, output)} (run it: rrsea-bench run PROTOCOL "
                  f"--config {output})", highlight=False)
    if not result.met:
        raise typer.Exit(EXIT_FAIL)


@app.command()
def version() -> None:
    """Print the version."""
    console.print(__version__)


def main() -> None:
    """Entry point: every usage or input error is one line on stderr and exit code 2."""
    try:
        code = app(standalone_mode=False)
    except click_errors.NoArgsIsHelpError as e:
        err_console.print(e.ctx.get_help() if e.ctx else str(e))
        sys.exit(EXIT_USAGE)
    except click_errors.UsageError as e:
        hint = f" (see '{e.ctx.command_path} --help')" if e.ctx else ""
        err_console.print(f"[bold red]error:[/] {e.format_message()}{hint}", highlight=False,
                          soft_wrap=True)
        sys.exit(EXIT_USAGE)
    except typer.Abort:
        sys.exit(EXIT_ABORTED)
    except BenchError as e:  # anything a command did not catch itself
        err_console.print(f"[bold red]error:[/] {e}", highlight=False, soft_wrap=True)
        sys.exit(EXIT_USAGE)
    sys.exit(code if isinstance(code, int) else 0)


if __name__ == "__main__":
    main()
