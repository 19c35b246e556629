"""One run, end to end: protocol → controller → backend → recorder, then metrics and plots."""

from __future__ import annotations

import contextlib
import dataclasses
import datetime as dt
import json
import signal
import subprocess
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np

from rrsea_bench import __version__
from rrsea_bench.analysis import ANALYSES, Analysis, analyze, params_from_log, trusted_responses
from rrsea_bench.control import Commander, SetpointMode, make_controller
from rrsea_bench.dashboard import Dashboard
from rrsea_bench.errors import ConfigError
from rrsea_bench.hal import Backend, BackendOptions, create_backend
from rrsea_bench.loop import ControlLoop, ProgressCallback
from rrsea_bench.model import SpringModel
from rrsea_bench.params import ActuatorParams
from rrsea_bench.plots import plot_run
from rrsea_bench.protocol import Protocol, Signal
from rrsea_bench.recording import Recorder
from rrsea_bench.runlog import RunLog, load_run


class Terminated(BaseException):
    """SIGTERM arrived during a run. A BaseException, as KeyboardInterrupt is: raised inside a
    library's `except Exception` (python-can wraps errors in its own), it must not be turned
    into a device error."""


@dataclass
class RunResult:
    out_dir: Path
    mcap_path: Path
    analysis: Analysis
    plots: list[Path]
    wall_s: float
    sim_s: float

    @property
    def real_time_factor(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else float("inf")


def default_out_dir(protocol: str, root: Path = Path("runs")) -> Path:
    stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    return root / f"{protocol}-{stamp}"


def reference_signal(protocol: Protocol, params: ActuatorParams) -> Signal:
    """The protocol's reference on the tick grid, deflection targets resolved by the model."""
    signal_ = protocol.signal(1.0 / params.controller.loop_rate_hz)
    if protocol.mode != SetpointMode.DEFLECTION:
        return signal_
    model = SpringModel.from_params(params.spring)
    lo, hi = (protocol.spec.working_space_fraction * b for b in model.deflection_limits_rad())
    tau_lo, tau_hi = model.torque_nm([lo, hi])
    beta = model.deflection_rad(np.clip(signal_.value, tau_lo, tau_hi))
    return dataclasses.replace(signal_, value=beta)


def run_protocol(protocol: Protocol, params: ActuatorParams, backend: str | Backend, out_dir: Path,
                 *, seed: int = 0, bench_path: Path | None = None,
                 progress: ProgressCallback | None = None,
                 dashboard: Dashboard | None = None) -> RunResult:
    """Run `protocol` on a backend (a registered name, or an instance made with
    `backend_options`); write run.mcap, metrics.json and plots into out_dir.

    Whatever ends the run, the drive is deactivated (zero current) and the log is finished
    with the reason before the exception goes on.
    """
    spec = protocol.spec
    if spec.analysis not in ANALYSES:
        raise ConfigError(f"{protocol.path}: 'analysis' = {spec.analysis!r} is not one of: "
                          f"{', '.join(ANALYSES)}")
    reference = reference_signal(protocol, params)
    if isinstance(backend, str):
        backend = create_backend(backend, backend_options(protocol, params, seed, bench_path))
    backend_name = backend.name
    out_dir.mkdir(parents=True, exist_ok=True)
    mcap_path = out_dir / "run.mcap"
    recorder = Recorder(
        mcap_path,
        metadata=_metadata(protocol, params, backend_name, seed),
        attachments=_attachments(protocol, params),
        config={"protocol": dataclasses.asdict(spec), "excitation": protocol.excitation.describe(),
                "params": params.to_dict(),
                "backend": backend_name, "realtime": backend.realtime, "seed": seed,
                "version": __version__},
        drop_when_full=backend.realtime,
        tap=dashboard.add if dashboard else None,
    )
    dt_s = 1.0 / params.controller.loop_rate_hz
    controller = make_controller(params)
    reason = "completed"
    loop: ControlLoop | None = None
    wall0 = time.perf_counter()
    try:
        if backend.realtime:
            recorder.wait_ready()
        with _sigterm_raises(), backend:
            loop = ControlLoop(backend, backend.clock(), Commander(controller, params.drive.belt_ratio),
                               reference, protocol.mode, recorder, dt_s, progress)
            loop.run()
    except KeyboardInterrupt:
        reason = "interrupted (Ctrl-C)"
        raise
    except BaseException as e:
        reason = f"{type(e).__name__}: {e}"
        raise
    finally:
        last = backend.last_command
        recorder.close(reason, t_s=loop.t_s if loop else 0.0, ticks=loop.tick if loop else 0,
                       skipped_ticks=loop.skipped if loop else 0,
                       last_command=dataclasses.asdict(last) if last else None)
    wall_s = time.perf_counter() - wall0
    log = load_run(mcap_path)
    analysis = analyze(log)
    (out_dir / "metrics.json").write_text(json.dumps(analysis.to_dict(), indent=2) + "\n")
    plots = plot_run(log, analysis, out_dir)
    if dashboard is not None:
        finish_dashboard(dashboard, log, analysis)
    return RunResult(out_dir, mcap_path, analysis, plots, wall_s, loop.tick * dt_s)


def finish_dashboard(dashboard: Dashboard, log: RunLog, analysis: Analysis) -> None:
    """The analysis on the dashboard: metrics, and for a chirp its frequency responses."""
    responses = []
    if analysis.analysis == "frequency_response":
        responses = trusted_responses(log, params_from_log(log))
    dashboard.finish(analysis.metrics, analysis.outcome, responses)


def backend_options(protocol: Protocol, params: ActuatorParams, seed: int = 0,
                    bench_path: Path | None = None) -> BackendOptions:
    """What a backend needs to run `protocol`: parameters, fixture, seed, bench file."""
    return BackendOptions(params=params, fixture=protocol.spec.fixture,
                          fixture_options=dict(protocol.spec.fixture_options), seed=seed,
                          bench_path=bench_path)


@contextlib.contextmanager
def _sigterm_raises() -> Iterator[None]:
    """Turn SIGTERM into an exception so the run ends through the same safe path as Ctrl-C."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: FrameType | None) -> None:
        raise Terminated("SIGTERM")

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _metadata(protocol: Protocol, params: ActuatorParams, backend: str,
              seed: int) -> dict[str, dict[str, str]]:
    run = {
        "protocol": protocol.name,
        "protocol_file": str(protocol.path),
        "configuration": params.configuration_name or params.name,
        "parameters_file": params.source,
        "backend": backend,
        "seed": str(seed),
        "version": __version__,
        "git_commit": _git_commit(),
        "started_utc": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
    }
    flat = {k: str(v) for k, v in _flatten(params.to_dict()).items()}
    return {"run": run, "parameters": flat}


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


def _git_commit() -> str:
    try:
        here = Path(__file__).resolve().parent
        out = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=2, check=False)
        return out.stdout.strip() if out.returncode == 0 else "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"
