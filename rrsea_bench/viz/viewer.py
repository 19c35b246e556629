"""Where a dashboard goes: a Rerun file, a served web viewer (127.0.0.1 only), or a native
viewer; the viewer's process, and waiting for it."""

from __future__ import annotations

import contextlib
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

from rrsea_bench.errors import ViewerError

MODES = ("save", "serve", "spawn")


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
            raise ViewerError("--rerun spawn: no display here; use --rerun serve (a web viewer on "
                               "127.0.0.1) or --rerun save")
        return Viewer(mode, "native viewer")
    if mode == "serve":
        exe = shutil.which("rerun", path=str(Path(sys.executable).parent)) or shutil.which("rerun")
        if exe is None:
            raise ViewerError("--rerun serve: the `rerun` command of rerun-sdk is not installed")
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
    raise ViewerError(f"--rerun: '{mode}' is not one of: {', '.join(MODES)}")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait_listening(port: int, process: subprocess.Popen[bytes], timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise ViewerError(f"--rerun serve: the rerun server exited (code {process.returncode})")
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.1)
    raise ViewerError(f"--rerun serve: the rerun server did not listen on 127.0.0.1:{port}")
