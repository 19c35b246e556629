"""`rrsea-bench ARGS` as subprocess.run would run the installed script, a process of its own with
its exit code, stdout and stderr, but forked from tests/helpers/cli_server.py, which has imported
what every command imports: the bad-input, output-guard and crafted-log tests run some two
hundred commands, and their interpreter's start and imports were a third of their time.

Not for what the start itself does (tests/cli/test_startup.py, the README's commands, the
signal tests): those run the script.
"""

from __future__ import annotations

import atexit
import os
import select
import signal
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

CLI = str(Path(sys.executable).with_name("rrsea-bench"))
_SERVER = Path(__file__).with_name("cli_server.py")


class _Server:
    def __init__(self) -> None:
        self.process = subprocess.Popen([sys.executable, str(_SERVER)], stdin=subprocess.PIPE,
                                        stdout=subprocess.PIPE, text=True, bufsize=1)
        self.files = Path(tempfile.mkdtemp(prefix="rrsea-forked-cli-"))
        self.lock = threading.Lock()

    def close(self) -> None:
        assert self.process.stdin is not None
        self.process.stdin.close()
        self.process.wait(timeout=30)
        for f in self.files.iterdir():
            f.unlink()
        self.files.rmdir()

    def _line(self, deadline_s: float | None) -> str:
        assert self.process.stdout is not None
        if deadline_s is not None:
            ready, _, _ = select.select([self.process.stdout], [], [], deadline_s)
            if not ready:
                raise TimeoutError
        line = self.process.stdout.readline()
        if not line:
            raise RuntimeError(f"the forking server ended (exit {self.process.poll()})")
        return line

    def run(self, argv: list[str], cwd: Path, env: dict[str, str], timeout: float) -> tuple[int, str, str]:
        import json

        out, err = self.files / "stdout", self.files / "stderr"
        out.write_bytes(b"")
        err.write_bytes(b"")
        assert self.process.stdin is not None
        request = {"argv": [CLI, *argv], "cwd": str(cwd), "env": env, "stdout": str(out), "stderr": str(err)}
        self.process.stdin.write(json.dumps(request) + "\n")
        self.process.stdin.flush()
        pid = int(self._line(None))
        try:
            code = int(self._line(timeout))
        except TimeoutError:
            os.kill(pid, signal.SIGKILL)
            self._line(None)
            raise subprocess.TimeoutExpired([CLI, *argv], timeout, out.read_text(errors="replace"),
                                            err.read_text(errors="replace")) from None
        return code, out.read_text(errors="replace"), err.read_text(errors="replace")


_server: _Server | None = None


def run(argv: list[str], cwd: Path, env: dict[str, str] | None = None,
        timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    """`rrsea-bench *argv` in `cwd` with `env` (this process's by default), as subprocess.run with
    capture_output and text would run it. Raises subprocess.TimeoutExpired (the command killed)."""
    global _server
    if _server is None:
        _server = _Server()
        atexit.register(_server.close)
    with _server.lock:
        code, out, err = _server.run([str(a) for a in argv], Path(cwd).absolute(),
                                     dict(os.environ if env is None else env), timeout)
    return subprocess.CompletedProcess([CLI, *argv], code, out, err)
