"""Rerun dashboards: live from the recorder's batches, or from a recorded run.

Samples arrive in blocks (the recorder's 100-tick batches, off the control loop's thread)
and go out with `send_columns`. A blueprint per analysis lays the views out. `serve` runs
Rerun's own server bound to 127.0.0.1 as a child process and streams into it.
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.parse
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from rrsea_bench.errors import BackendError
from rrsea_bench.metrics import DEG
from rrsea_bench.model import SpringModel
from rrsea_bench.recording import STATE_FIELD_NAMES

COLUMN = {name: i for i, name in enumerate(STATE_FIELD_NAMES)}
TIMELINE = "time"
# entity → (field, scale to the unit in its name)
SERIES: dict[str, tuple[str, float]] = {
    "/torque/desired": ("tau_desired_nm", 1.0),
    "/torque/spring_estimate": ("tau_model_nm", 1.0),
    "/torque/sensor": ("tau_sensor_nm", 1.0),
    "/deflection/deg": ("deflection_rad", 1.0 / DEG),
    "/output/angle_deg": ("outer_angle_rad", 1.0 / DEG),
    "/motor/velocity_rad_s": ("motor_velocity_rad_s", 1.0),
    "/motor/current_a": ("motor_current_a", 1.0),
    "/motor/current_command_a": ("current_command_a", 1.0),
    "/protocol/phase": ("phase", 1.0),
}
MODES = ("save", "serve", "spawn")


def blueprint(analysis: str) -> rrb.Blueprint:
    """The layout for one kind of run: time series on the left, the analysis view beside."""
    all_time = rrb.VisibleTimeRange(TIMELINE, start=rrb.TimeRangeBoundary.infinite(),
                                    end=rrb.TimeRangeBoundary.cursor_relative())
    series = rrb.Vertical(
        rrb.TimeSeriesView(origin="/torque", name="torque: desired, spring estimate, sensor (N·m)"),
        rrb.TimeSeriesView(origin="/deflection", name="deflection β (°)"),
        rrb.Horizontal(rrb.TimeSeriesView(origin="/motor", name="motor: velocity, current"),
                       rrb.TimeSeriesView(origin="/protocol", name="protocol phase")),
    )
    side = [rrb.Spatial2DView(origin="/torque_deflection", name="torque (N·m) vs deflection (°)",
                              time_ranges=all_time)]
    if analysis == "frequency_response":
        side.insert(0, rrb.Spatial2DView(origin="/frequency_response",
                                         name="|H|/G0 (dB) vs log10 frequency (Hz)"))
    side.append(rrb.TextDocumentView(origin="/metrics", name="metrics"))
    return rrb.Blueprint(rrb.Horizontal(series, rrb.Vertical(*side), column_shares=[3, 2]),
                         collapse_panels=True)


@dataclass
class Viewer:
    """Where the dashboard goes, and how to reach it."""

    mode: str
    address: str = ""
    process: subprocess.Popen[bytes] | None = None

    def wait(self, seconds: float | None) -> None:
        """Keep serving: `seconds`, or until Ctrl-C."""
        try:
            if seconds is None:
                while self.process is None or self.process.poll() is None:
                    time.sleep(0.5)
            else:
                time.sleep(seconds)
        except KeyboardInterrupt:
            pass

    def close(self) -> None:
        """Stop the server's whole process group: `rerun` on PATH may be a Python wrapper whose
        child is the real server, and terminating the wrapper alone would orphan it."""
        if self.process is None:
            return
        for sig, grace_s in ((signal.SIGTERM, 10.0), (signal.SIGKILL, 5.0)):
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.process.pid, sig)
            try:
                self.process.wait(timeout=grace_s)
                break
            except subprocess.TimeoutExpired:
                continue


def open_viewer(rec: rr.RecordingStream, mode: str, path: Path | None = None) -> Viewer:
    """Attach a recording to a file, a served web viewer on 127.0.0.1, or a native viewer."""
    if mode == "save":
        assert path is not None
        path.parent.mkdir(parents=True, exist_ok=True)
        rec.save(str(path))
        return Viewer(mode, str(path))
    if mode == "spawn":
        if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY")
                                                     or os.environ.get("WAYLAND_DISPLAY")):
            raise BackendError("--rerun spawn: no display here; use --rerun serve (a web viewer on "
                               "127.0.0.1) or --rerun save")
        rec.spawn()
        return Viewer(mode, "native viewer")
    if mode == "serve":
        exe = shutil.which("rerun", path=str(Path(sys.executable).parent)) or shutil.which("rerun")
        if exe is None:
            raise BackendError("--rerun serve: the `rerun` command of rerun-sdk is not installed")
        grpc_port, web_port = _free_port(), _free_port()
        # Rerun's SDK servers bind 0.0.0.0; its CLI takes --bind, so it serves for us.
        process = subprocess.Popen([exe, "--serve-web", "--bind", "127.0.0.1", "--port", str(grpc_port),
                                    "--web-viewer-port", str(web_port)],
                                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                   start_new_session=True)
        _wait_listening(grpc_port, process)
        grpc = f"rerun+http://127.0.0.1:{grpc_port}/proxy"
        rec.connect_grpc(grpc)
        address = f"http://127.0.0.1:{web_port}/?url={urllib.parse.quote(grpc, safe='')}"
        return Viewer(mode, address, process)
    raise BackendError(f"--rerun: '{mode}' is not one of: {', '.join(MODES)}")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait_listening(port: int, process: subprocess.Popen[bytes], timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise BackendError(f"--rerun serve: the rerun server exited (code {process.returncode})")
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.1)
    raise BackendError(f"--rerun serve: the rerun server did not listen on 127.0.0.1:{port}")


class Dashboard:
    """Sends a run to Rerun in blocks; `finish` adds the analysis when the run is over."""

    def __init__(self, rec: rr.RecordingStream, analysis: str, model: SpringModel) -> None:
        self.rec = rec
        self.analysis = analysis
        self.samples = 0
        rec.send_blueprint(blueprint(analysis))
        for entity in SERIES:
            rec.log(entity, rr.SeriesLines(names=entity.rsplit("/", 1)[-1]), static=True)
        lo, hi = model.deflection_limits_rad()
        beta = np.linspace(lo, hi, 300)
        rec.log("/torque_deflection/model", rr.LineStrips2D([np.column_stack(
            [beta / DEG, -model.torque_nm(beta)])], colors=[(40, 40, 40)]), static=True)

    def add(self, rows: list[tuple[Any, ...]]) -> None:
        """One block of samples (tuples in STATE_FIELD_NAMES order)."""
        a = np.asarray(rows, dtype=float)
        index = [rr.TimeColumn(TIMELINE, duration=a[:, COLUMN["t_s"]])]
        for entity, (name, scale) in SERIES.items():
            self.rec.send_columns(entity, indexes=index,
                                  columns=rr.Scalars.columns(scalars=a[:, COLUMN[name]] * scale))
        # Torque points, y flipped: Rerun's 2D views grow downwards.
        points = np.column_stack([a[:, COLUMN["deflection_rad"]] / DEG, -a[:, COLUMN["tau_sensor_nm"]]])
        self.rec.send_columns("/torque_deflection/measured", indexes=index,
                              columns=rr.Points2D.columns(positions=points, radii=np.full(len(a), 0.08)))
        self.samples += len(a)

    def finish(self, metrics: dict[str, float], outcome: str,
               responses: list[tuple[str, np.ndarray, np.ndarray]] | None = None) -> None:
        """The metrics table, and for a chirp the frequency response (|H|/G0 against log f) on
        its coherent, excited frequencies."""
        lines = [f"**{outcome}**", "", "| metric | value |", "|---|---|"]
        lines += [f"| {k} | {v:.4g} |" if isinstance(v, float) and math.isfinite(v) else f"| {k} | {v} |"
                  for k, v in metrics.items()]
        self.rec.log("/metrics", rr.TextDocument("\n".join(lines), media_type="text/markdown"), static=True)
        for name, f, h in responses or []:
            if f.size < 3:
                continue
            db = 20 * np.log10(np.abs(h) / np.mean(np.abs(h[:3])))
            strip = np.column_stack([np.log10(f), -db])
            self.rec.log(f"/frequency_response/{name}", rr.LineStrips2D([strip]), static=True)
        self.rec.flush()
