"""One run, end to end: protocol → controller → backend → recorder, then metrics and plots."""

from __future__ import annotations

import contextlib
import dataclasses
import datetime as dt
import json
import logging
import signal
import subprocess
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

import numpy as np

from rrsea_bench import __version__
from rrsea_bench.backend.base import Backend, BackendOptions, create_backend
from rrsea_bench.control.cascade import Commander, make_controller
from rrsea_bench.control.loop import ControlLoop, ProgressCallback
from rrsea_bench.errors import (
    STOP_SIGNALS,
    AnalysisError,
    BenchError,
    ConfigError,
    DataError,
    OutputError,
    RunAborted,
    Terminated,
)
from rrsea_bench.log.folder import RunFolder, safe_name, write_atomic
from rrsea_bench.log.recorder import InProcessRecorder, Recorder, RunRecorder
from rrsea_bench.log.schema import METRICS_ATTACHMENT, VERDICT_METADATA
from rrsea_bench.measurements import ANALYSIS_NAMES
from rrsea_bench.model.params import ActuatorParams
from rrsea_bench.model.spring import SpringModel
from rrsea_bench.protocol import Protocol, Signal
from rrsea_bench.result import Output, RunRecord, RunResult
from rrsea_bench.types import Outcome, SetpointMode

if TYPE_CHECKING:  # the dashboard brings rerun: imported only by who makes one
    from rrsea_bench.analysis.analyses import Analysis
    from rrsea_bench.log.reader import RunLog
    from rrsea_bench.viz.dashboard import Dashboard
    from rrsea_bench.viz.live import LiveSpec

logger = logging.getLogger(__name__)


def default_out_dir(protocol: str, root: Path = Path("runs")) -> Path:
    stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    return root / f"{safe_name(protocol)}-{stamp}"


def reference_signal(protocol: Protocol, params: ActuatorParams) -> Signal:
    """The protocol's reference on the tick grid, deflection targets resolved by the model."""
    signal_ = protocol.signal(1.0 / params.controller.loop_rate_hz)
    if protocol.mode == SetpointMode.IMPEDANCE:   # the rest angle, in degrees in the file
        return dataclasses.replace(signal_, value=np.radians(signal_.value))
    if protocol.mode != SetpointMode.DEFLECTION:
        return signal_
    model = SpringModel.from_params(params.spring)
    lo, hi = (protocol.spec.working_space_fraction * b for b in model.deflection_limits_rad())
    tau_lo, tau_hi = model.torque_nm([lo, hi])
    beta = model.deflection_rad(np.clip(signal_.value, tau_lo, tau_hi))
    return dataclasses.replace(signal_, value=beta)


def run_protocol(protocol: Protocol, params: ActuatorParams, backend: str | Backend, out_dir: Path,
                 *, settings: Mapping[str, Any] | None = None, plots: bool = True,
                 progress: ProgressCallback | None = None,
                 dashboard: LiveSpec | None = None, overwrite: bool = False,
                 folder: RunFolder | None = None, record: RunRecord | None = None,
                 outputs: Sequence[Output] = (), log_in_process: bool = False) -> RunResult:
    """Run `protocol` on a backend (a registered name, or an instance made with
    `backend_options`); write run.mcap, metrics.json and plots into out_dir.

    `settings`: the named backend's own options (the simulator's `seed`, the hardware's
    `bench_path`), given to it as they are; None values are not given. `plots=False` leaves the
    figures out, for a run whose folder is thrown away (a sweep's point, a tuning search's step).

    Whatever ends the run, the drive is deactivated (zero current) and the log is finished
    with the reason before the exception goes on. A device or recorder error after the drive
    was activated comes out as RunAborted, with an ABORTED metrics.json beside the log.
    `folder`, if given, is an opened RunFolder for out_dir (the caller locks it); otherwise
    one is opened here (see runfolder: an existing run is refused unless `overwrite`).
    `log_in_process` writes the log in this process, not a writer process: for simulated runs
    side by side on an engine that gives each one core (a sweep, `run all`).
    Each of `outputs` is called with the result of a run that started, whatever its outcome
    (an ABORTED or ERROR run's before its exception goes on); one that raises BenchError is a
    warning of the run.

    Raises ConfigError (protocol, parameters, options), BackendError and its kinds (the bench
    could not be configured or activated: nothing ran), RunAborted (a run that started and did
    not finish), AnalysisError (it finished and cannot be analysed), OutputError (metrics.json
    not written), KeyboardInterrupt and Terminated (a stop signal, after the safe stop).
    """
    spec = protocol.spec
    if spec.analysis not in ANALYSIS_NAMES:
        raise ConfigError(f"{protocol.path}: 'analysis' = {spec.analysis!r} is not one of: "
                          f"{', '.join(ANALYSIS_NAMES)}")
    if protocol.is_grid:   # its points are runs of their own
        raise ConfigError(f"{protocol.path}: [impedance] is a grid, one run a point (`rrsea-bench run "
                          f"{protocol.name}` runs them); a single run renders one")
    reference = reference_signal(protocol, params)
    if isinstance(backend, str):
        backend = create_backend(backend, backend_options(protocol, params, **(settings or {})))
    if log_in_process and backend.realtime:
        raise ConfigError(f"{backend.name}: a real-time backend's log is written by a process of its own")
    if folder is not None:
        return _run(protocol, params, backend, folder, reference, plots, progress, dashboard, record,
                    outputs, log_in_process)
    with RunFolder(out_dir, overwrite=overwrite) as own:
        return _run(protocol, params, backend, own, reference, plots, progress, dashboard, record,
                    outputs, log_in_process)


def _run(protocol: Protocol, params: ActuatorParams, backend: Backend, folder: RunFolder,
         reference: Signal, plots: bool, progress: ProgressCallback | None,
         dashboard: LiveSpec | None, record: RunRecord | None, outputs: Sequence[Output],
         log_in_process: bool) -> RunResult:
    out_dir = folder.path
    backend_name = backend.name
    settings = backend.settings()
    own_seed = settings.get("seed")  # the simulator's; a bench has none to record
    seed = own_seed if isinstance(own_seed, int) else 0
    mcap_path = out_dir / "run.mcap"
    record = record or RunRecord()
    log_args: dict[str, Any] = {
        "metadata": _metadata(protocol, params, backend_name, seed, record),
        "attachments": _attachments(protocol, params),
        "config": {"protocol": dataclasses.asdict(protocol.spec),
                   "excitation": protocol.excitation.describe(), "params": params.to_dict(),
                   "backend": backend_name, "realtime": backend.realtime, "seed": seed,
                   "backend_settings": settings, "version": __version__},
        "follower": dashboard.follower() if dashboard else None,  # streamed by the writer process
    }
    recorder = (InProcessRecorder(mcap_path, **log_args) if log_in_process
                else Recorder(mcap_path, drop_when_full=backend.realtime, **log_args))
    logger.info("%s on %s: recording %s (writer process %d)", protocol.name, backend_name, mcap_path,
                recorder.pid)
    dt_s = 1.0 / params.controller.loop_rate_hz
    controller = make_controller(params)
    reason = "completed"
    loop: ControlLoop | None = None
    wall0 = time.perf_counter()
    started_utc = dt.datetime.now(dt.UTC)

    def kept(result: RunResult) -> RunResult:
        result.name, result.started_utc = protocol.name, started_utc
        _keep(result, outputs)
        return result

    def aborted(payload: dict[str, Any] | None) -> RunResult | None:
        if payload is None:
            return None
        result = RunResult(out_dir, payload["outcome"], payload, record, time.perf_counter() - wall0,
                           loop.tick * dt_s if loop else 0.0)
        if plots:   # what the log holds up to the abort, and why, on the page as well
            _write_report(out_dir, None, payload, (), result.warnings)
        return kept(result)

    with StopSignals() as stop:
        try:
            try:
                if backend.realtime or dashboard is not None:
                    # Not to share the CPU with the writer's start-up (and its Rerun import).
                    recorder.wait_ready()
                    wall0 = time.perf_counter()
                backend.configure()
                try:
                    backend.activate()
                    folder.start()
                    commander = Commander(controller, params.drive.belt_ratio, protocol.impedance)
                    loop = ControlLoop(backend, backend.clock(), commander, reference, protocol.mode,
                                       recorder, dt_s, progress, stops=stop)
                    loop.run()
                finally:
                    stop.hold()  # from here on a signal must not cut the safe stop short
                    try:
                        backend.deactivate()
                    finally:
                        backend.close()
            except KeyboardInterrupt:
                reason = "interrupted (Ctrl-C)"
                raise
            except BaseException as e:
                reason = f"{type(e).__name__}: {e}"
                raise
            finally:
                stop.hold()
                close_log(recorder, reason, loop, backend)
        except BenchError as e:
            result = aborted(_write_aborted(out_dir, reason, recorder, record, folder.started))
            if isinstance(e, RunAborted):
                e.result = result
            if not folder.started or isinstance(e, RunAborted):
                raise
            raise RunAborted(str(e), result) from e
        except BaseException:
            aborted(_write_aborted(out_dir, reason, recorder, record, folder.started))
            raise
        # The run is over and its drive safe: from here to its verdict and plots, a signal
        # (held since the safe stop) changes nothing; the outcome is the data's.
        wall_s = time.perf_counter() - wall0
        warnings = []
        # Imported here, once the loop is over: importing the runner (jog, a sweep's client) loads
        # neither pandas nor matplotlib, and the loop starts without waiting for them.
        from rrsea_bench.analysis.analyses import analyze
        from rrsea_bench.log.reader import load_run

        try:
            # Every sample and the end event are on disk; the verdict is computed from them, as
            # `analyze` would from a copy of the log, then appended as the log's last records.
            log = load_run(mcap_path)
            try:
                analysis = analyze(log)
            except DataError as e:  # the run happened: its log is kept, and the reason in and beside it
                payload = {"outcome": Outcome.ERROR, "reason": str(e), "log": mcap_path.name,
                           "record": dataclasses.asdict(record)}
                with contextlib.suppress(BenchError):
                    recorder.finish(*verdict_records(payload, record))
                with contextlib.suppress(BenchError):
                    _write_metrics(out_dir, payload)
                raise AnalysisError(f"{mcap_path}: the run completed but its analysis cannot run: "
                                    f"{e}", aborted(payload)) from e
            payload = analysis.to_dict()
            if dashboard is not None:
                # The dashboard's failure is a warning, never the run's.
                with contextlib.suppress(BenchError):
                    recorder.follow_up(dashboard_payload(log, analysis))
            try:
                appended = verdict_records(payload, record)
                recorder.finish(*appended)
                log = _finished(log, *appended)
                logger.info("%s: %s, analysed from %d samples; verdict and metrics.json appended", mcap_path,
                            analysis.outcome, len(log.samples))
            except DataError as e:  # a full disk, say: every sample is on disk all the same
                warnings.append(f"{e}; the verdict is only in metrics.json (rrsea-bench recover "
                                f"finishes the log)")
        finally:
            with contextlib.suppress(BenchError):
                recorder.finish()  # whatever stopped the analysis, the log is finished
        try:
            _write_metrics(out_dir, payload)
        except OutputError as e:
            raise RunAborted(f"{e}; the log is whole in {mcap_path}") from e
        figures: list[Path] = []
        if plots:
            from rrsea_bench.analysis.plots import plot_run

            try:
                figures = plot_run(log, analysis, out_dir)
            except OSError as e:  # the log and the metrics are safe; a figure is not worth failing for
                warnings.append(f"plots not written in {out_dir} ({e.strerror or e})")
            _write_report(out_dir, log, payload, figures, warnings)
        return kept(RunResult(out_dir, analysis.outcome, payload, record, wall_s,
                              loop.tick * dt_s if loop else 0.0, analysis, figures, warnings, log))


def _write_report(out_dir: Path, log: RunLog | None, payload: dict[str, Any] | None, figures: Sequence[Path],
                  warnings: list[str]) -> None:
    """report.html beside the log; one that cannot be written is a warning (`rrsea-bench report`
    makes it again from the log)."""
    from rrsea_bench.log.reader import load_run
    from rrsea_bench.report.run_page import write_run_report

    try:
        log = log or load_run(out_dir / "run.mcap", recover=True)
        write_run_report(out_dir, log, payload or {}, figures)
    except (BenchError, OSError) as e:
        warnings.append(f"report.html not written in {out_dir} ({e}); `rrsea-bench report {out_dir}` "
                        "makes it")


def close_log(recorder: RunRecorder, reason: str, loop: ControlLoop | None, backend: Backend,
              finish: bool = False) -> None:
    """End the log with the end event, every sample on disk (the verdict comes after, or with
    `finish` the file is finished at once). A recorder that already failed (a full disk) has
    left its chunks on disk: that failure is what the run reports, unless another came first."""
    last = backend.last_command
    try:
        recorder.end(reason, t_s=loop.t_s if loop else 0.0, ticks=loop.tick if loop else 0,
                     skipped_ticks=loop.skipped if loop else 0,
                     last_command=dataclasses.asdict(last) if last else None)
        if finish:
            recorder.finish()
    except DataError:
        recorder.abandon()
        if reason == "completed":
            raise


def metrics_text(payload: dict[str, Any]) -> str:
    """metrics.json's text, the same in the run folder and attached to the log."""
    return json.dumps(payload, indent=2, default=str) + "\n"


def _write_metrics(out_dir: Path, payload: dict[str, Any]) -> None:
    write_atomic(out_dir / "metrics.json", metrics_text(payload))


def verdict_records(payload: dict[str, Any], record: RunRecord
                    ) -> tuple[dict[str, dict[str, str]], dict[str, tuple[str, bytes]]]:
    """The log's end-of-run records: the "verdict" metadata (outcome, why, who, which unit,
    where) and metrics.json as an attachment, so a copy of the log alone says everything."""
    failures = payload.get("failures") or ([payload["reason"]] if payload.get("reason") else [])
    verdict = {"outcome": str(payload.get("outcome", "")),
               "failures": "; ".join(str(f) for f in failures),
               "end_reason": str(payload.get("end_reason") or payload.get("reason") or ""),
               "protocol": str(payload.get("protocol", "")), "analysis": str(payload.get("analysis", "")),
               "metrics_schema": str(payload.get("schema", "")),
               **dataclasses.asdict(record),
               "finished_utc": dt.datetime.now(dt.UTC).isoformat(timespec="seconds")}
    return ({VERDICT_METADATA: verdict},
            {METRICS_ATTACHMENT: ("application/json", metrics_text(payload).encode())})


def _finished(log: RunLog, metadata: dict[str, dict[str, str]],
              attachments: dict[str, tuple[str, bytes]]) -> RunLog:
    """The log as read before its verdict was appended, now that the file is finished with these
    records: what reading it again would give. An unfinished file that ended on a whole record
    was the open file, not damage."""
    damage = log.damage
    if damage is not None and not damage.corrupt and damage.cut_at_byte is None:
        damage = None
    return dataclasses.replace(log, damage=damage, metadata={**log.metadata, **metadata},
                               attachments={**log.attachments,
                                            **{name: data for name, (_, data) in attachments.items()}})


def _keep(result: RunResult, outputs: Sequence[Output]) -> None:
    """Each output in turn; one that cannot keep the run is a warning (the log holds it all)."""
    for output in outputs:
        try:
            output(result)
        except BenchError as e:
            result.warnings.append(str(e))


def _write_aborted(out_dir: Path, reason: str, recorder: RunRecorder, record: RunRecord,
                   started: bool) -> dict[str, Any] | None:
    """For a run that did not finish, once the drive was activated: metrics.json and the log's
    verdict say what ended it and how much the log holds. The log is finished in every case.
    A disk too full for them leaves the reason in the end event (or nowhere, if it is that full)."""
    payload = {"outcome": Outcome.ABORTED, "reason": reason, "samples": recorder.samples,
               "dropped_samples": recorder.dropped, "log": "run.mcap", "record": dataclasses.asdict(record)}
    with contextlib.suppress(BenchError):
        recorder.finish(*(verdict_records(payload, record) if started else ()))
    if not started:
        return None
    with contextlib.suppress(BenchError):
        _write_metrics(out_dir, payload)
    return payload


def finish_dashboard(dashboard: Dashboard, log: RunLog, analysis: Analysis) -> None:
    """The analysis on the dashboard: metrics, and for a chirp its frequency responses."""
    dashboard.finish(*dashboard_payload(log, analysis))


def dashboard_payload(log: RunLog, analysis: Analysis) -> tuple[dict[str, float], str, list[Any]]:
    """What a dashboard shows of a finished run: metrics, outcome, a chirp's responses."""
    responses = []
    if analysis.analysis == "frequency_response":
        responses = analysis.responses_of(log)
    return analysis.metrics, analysis.outcome, responses


def backend_options(protocol: Protocol, params: ActuatorParams, **settings: Any) -> BackendOptions:
    """What a backend needs to run `protocol`: parameters, fixture, and its own `settings` by
    name (`seed=3` for the simulator, `bench_path=` for a bench); a None setting is not given."""
    return BackendOptions(params=params, fixture=protocol.spec.fixture,
                          fixture_options=dict(protocol.spec.fixture_options),
                          settings={k: v for k, v in settings.items() if v is not None})


class StopSignals:
    """Each stop signal (SIGINT, SIGTERM, SIGHUP, SIGQUIT) stops a run once. The first raises
    where the loop is (KeyboardInterrupt, Terminated), or, while the loop is `deferring` (a command
    sent, its tick not yet logged), once the loop checks; any later one, and any arriving once
    `hold()` was called (the safe stop, the log's close, the verdict), is counted and ignored,
    so those always run to their end."""

    SIGNALS = STOP_SIGNALS

    def __init__(self) -> None:
        self.stopping = False
        self.deferring = False
        self.caught: int | None = None   # the signal that stopped the run
        self.ignored: list[int] = []
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            self._previous = {sig: signal.signal(sig, self._handler) for sig in self.SIGNALS}
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, previous in self._previous.items():
            signal.signal(sig, previous)

    def hold(self) -> None:
        self.stopping = True

    def check(self) -> None:
        """Raise the stop again if a signal came and the run goes on: its handler's exception was
        lost where Python ignores one (a finalizer the collector ran at that moment)."""
        if self.caught is not None:
            self._raise(self.caught)

    def _handler(self, signum: int, frame: FrameType | None) -> None:
        if self.stopping:
            self.ignored.append(signum)
            return
        self.stopping = True
        self.caught = signum
        if not self.deferring:
            self._raise(signum)

    @staticmethod
    def _raise(signum: int) -> None:
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        raise Terminated(signal.Signals(signum).name)


def _metadata(protocol: Protocol, params: ActuatorParams, backend: str,
              seed: int, record: RunRecord) -> dict[str, dict[str, str]]:
    run = {
        "protocol": protocol.name,
        "protocol_file": str(protocol.path),
        "configuration": params.configuration_name or params.name,
        "parameters_file": params.source,
        "backend": backend,
        "seed": str(seed),
        "version": __version__,
        "git_commit": git_commit(),
        "started_utc": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
    }
    flat = {k: str(v) for k, v in _flatten(params.to_dict()).items()}
    return {"run": run, "record": dataclasses.asdict(record), "parameters": flat}


def _attachments(protocol: Protocol, params: ActuatorParams) -> dict[str, tuple[str, bytes]]:
    files = {f"protocol/{protocol.path.name}": protocol.path}
    if params.source:
        files[f"calib/{Path(params.source).name}"] = Path(params.source)
    return {name: ("application/toml", path.read_bytes()) for name, path in files.items()
            if path.is_file()}


def _flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def git_commit() -> str:
    """The commit this package was run from ("unknown" outside a git checkout)."""
    try:
        here = Path(__file__).resolve().parent
        out = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=2, check=False)
        return out.stdout.strip() if out.returncode == 0 else "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"
