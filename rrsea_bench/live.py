"""Where a dashboard goes (a file, a served web viewer, a native one), and a run's live
dashboard, streamed by the recorder's writer process.

The writer gets every batch of samples anyway; streaming from there keeps Rerun (its import,
its encoding, its threads) out of the control loop's process (issue 16: `--rerun save` cost
the loop half its speed when it shared the loop's interpreter). Rerun is imported on the
writer before it says it is ready, so a run does not share the CPU with that import.
"""

from __future__ import annotations

import contextlib
import logging
import os
import queue
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.parse
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rrsea_bench.errors import BackendError
from rrsea_bench.model import SpringModel
from rrsea_bench.params import SpringParams

MODES = ("save", "serve", "spawn")

# What has come in is sent at most this often: Rerun's cost is per call (a block of 100 samples
# costs about as much as one of 4000), and a person sees no difference at 20 Hz.
LIVE_PERIOD_S = 0.05

log = logging.getLogger(__name__)


@dataclass
class Viewer:
    """Where the dashboard goes, and how to reach it."""

    mode: str
    address: str = ""
    process: subprocess.Popen[bytes] | None = None
    target: str = ""  # what a recording stream attaches to: the .rrd path, or the server's gRPC URL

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


def start_viewer(mode: str, path: Path | None = None) -> Viewer:
    """Make ready what a recording will go to: a file's folder, a display, or a server."""
    if mode == "save":
        assert path is not None
        path.parent.mkdir(parents=True, exist_ok=True)
        return Viewer(mode, str(path), target=str(path))
    if mode == "spawn":
        if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY")
                                                     or os.environ.get("WAYLAND_DISPLAY")):
            raise BackendError("--rerun spawn: no display here; use --rerun serve (a web viewer on "
                               "127.0.0.1) or --rerun save")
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
        address = f"http://127.0.0.1:{web_port}/?url={urllib.parse.quote(grpc, safe='')}"
        return Viewer(mode, address, process, target=grpc)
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


@dataclass(frozen=True)
class LiveSpec:
    """What the recorder's writer process needs to stream a run's dashboard (picklable)."""

    mode: str
    target: str    # Viewer.target
    analysis: str
    spring: SpringParams

    @classmethod
    def of(cls, viewer: Viewer, analysis: str, spring: SpringParams) -> LiveSpec:
        return cls(viewer.mode, viewer.target, analysis, spring)

    def follower(self) -> tuple[str, LiveSpec]:
        """The recorder's `follower` argument: this module's LiveStream, made from this spec."""
        return f"{__name__}:LiveStream", self


class LiveStream:
    """A run's dashboard in the recorder's writer process: made (Rerun imported, the stream
    opened) before the writer says it is ready; then `add` only queues a batch, and a thread
    of its own sends whatever has come in, every LIVE_PERIOD_S at most."""

    def __init__(self, spec: LiveSpec) -> None:
        import rerun as rr

        from rrsea_bench.dashboard import Dashboard, attach

        self._rec = rr.RecordingStream("rrsea_bench")
        attach(self._rec, spec.mode, spec.target)
        self._dashboard = Dashboard(self._rec, spec.analysis, SpringModel.from_params(spec.spring))
        self._queue: queue.SimpleQueue[tuple[str, Any] | None] = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._stream, name="rrsea-dashboard", daemon=True)
        self._thread.start()

    def add(self, rows: list[tuple[Any, ...]]) -> None:
        self._queue.put(("rows", rows))

    def finish(self, payload: tuple[dict[str, float], str, list[tuple[str, Any, Any]]]) -> None:
        """The analysis of the finished run: metrics, outcome, frequency responses."""
        self._queue.put(("finish", payload))

    def close(self, timeout_s: float = 30.0) -> None:
        """Send what is left and close the stream (the .rrd file is complete after this)."""
        self._queue.put(None)
        self._thread.join(timeout_s)
        with contextlib.suppress(Exception):
            self._rec.flush()
            self._rec.disconnect()

    def _stream(self) -> None:
        # A failing dashboard must never stop the log: it says so once and stops taking samples.
        try:
            done = False
            while not done:
                items = [self._queue.get()]
                while True:  # everything that came in meanwhile, as one block
                    try:
                        items.append(self._queue.get_nowait())
                    except queue.Empty:
                        break
                rows = [row for item in items if item is not None and item[0] == "rows" for row in item[1]]
                if rows:
                    self._dashboard.add(rows)
                for item in items:
                    if item is not None and item[0] == "finish":
                        self._dashboard.finish(*item[1])
                done = None in items
                if not done:
                    time.sleep(LIVE_PERIOD_S)
        except Exception as e:
            log.warning("dashboard stopped (%s: %s); the log goes on", type(e).__name__, e)
            while self._queue.get() is not None:  # let close() return
                pass
