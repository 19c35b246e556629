"""The README's commands, read from README.md itself (its "Use" block, "A lab's day, end to end" and
the run catalogue's block), and how tests/product/test_readme.py runs each as its user would: in one
folder (HOME and TMPDIR in it too), as the installed `rrsea-bench` script runs it (forked from a
process that has imported the package: tests/helpers/forked_cli.py), with its exit code, output
and time; one that serves until Ctrl-C, by the script itself, is sent SIGINT once it says it serves."""

from __future__ import annotations

import contextlib
import os
import queue
import re
import shlex
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from tests.helpers import forked_cli
from tests.helpers.processes import processes_with
from tests.helpers.suite import SuiteRun

CLI = str(Path(sys.executable).with_name("rrsea-bench"))
TIMEOUT_S = 300.0          # a command; the heavy ones below get more
# Ctrl-C a moment after "serving the dashboard at … until Ctrl-C", as a person would: a SIGINT
# within milliseconds of that line exits 130 (about 1 in 4 tries), the bug reported with this test.
SERVE_CTRL_C_AFTER_S = 1.0
HEAVY_TIMEOUT_S = 900.0    # run all, sweep, calib fit-bench, tune on 2 busy cores


@dataclass(frozen=True)
class Command:
    block: str             # "use", "lab", "catalogue"
    text: str              # as the README writes it: continuations joined, comment stripped
    argv: tuple[str, ...]

    @property
    def id(self) -> str:
        return f"{self.block}: {self.text}"


def _fenced_block(text: str, heading: str) -> list[str]:
    """The lines of the first ```bash block of the section `heading` (a `## ` line)."""
    start = text.find(f"\n{heading}\n")
    assert start >= 0, f"README.md: no section {heading!r}"
    end = text.find("\n## ", start + 1)
    section = text[start:end if end >= 0 else len(text)]
    block = re.search(r"^```bash\n(.*?)^```", section, re.S | re.M)
    assert block is not None, f"README.md: no ```bash block in {heading!r}"
    return block.group(1).splitlines()


def _indented_block(text: str, marker: str, name: str = "README.md") -> list[str]:
    """The indented (4-space) code block that follows the paragraph holding `marker`."""
    start = text.find(marker)
    assert start >= 0, f"{name}: no {marker!r}"
    lines = text[start:].splitlines()
    i = next((k for k, line in enumerate(lines) if line.startswith("    ") and line.strip()), None)
    assert i is not None, f"{name}: no indented block after {marker!r}"
    assert all(not line.strip() or not line.startswith("    ") for line in lines[:i]), marker
    block = []
    for line in lines[i:]:
        if line.strip() and not line.startswith("    "):
            break
        block.append(line[4:])
    return block


def _commands(block: str, lines: list[str]) -> list[Command]:
    """Each command: backslash continuations joined, a trailing `# comment` stripped (shlex, as
    the shell does: a # inside a word or quotes stays); comment-only lines dropped."""
    joined: list[str] = []
    pending = ""
    for line in lines:
        if line.rstrip().endswith("\\"):
            pending += line.rstrip()[:-1] + " "
            continue
        joined.append(pending + line)
        pending = ""
    assert not pending, f"README.md: the {block} block ends in a continuation"
    commands = []
    for line in joined:
        argv = shlex.split(line, comments=True)
        if argv:
            commands.append(Command(block, shlex.join(argv), tuple(argv)))
    return commands


def readme_commands(readme: str, workflow: str) -> list[Command]:
    """The README's "Use" block, then docs/workflow.md's lab's day and catalogue blocks (the
    README links to it: a user follows it there), in the order a user meets them."""
    blocks = {
        "use": _fenced_block(readme, "## Use"),
        "lab": _indented_block(workflow, "A lab's day, end to end", "docs/workflow.md"),
        "catalogue": _indented_block(workflow, "is indexed in a catalogue", "docs/workflow.md"),
    }
    commands = [c for name, lines in blocks.items() for c in _commands(name, lines)]
    for name in blocks:
        assert any(c.block == name for c in commands), f"the {name} block holds no command"
    return commands


@dataclass
class Ran:
    command: Command
    code: int | None       # None: not run (an exception's reason in `skipped`)
    seconds: float
    stdout: str = ""
    stderr: str = ""
    skipped: str = ""
    left_behind: str = ""  # processes the command left running (a served web viewer)

    def report(self) -> str:
        return (f"$ {self.command.text}\nexit {self.code} after {self.seconds:.1f} s\n{self.left_behind}"
                f"--- stdout (end) ---\n{self.stdout[-3000:]}\n--- stderr ---\n{self.stderr[-6000:]}")

    def run_folder(self) -> Path | None:
        """The folder a `run` reports on its last line: `PASS  runs/step-…  (…)`."""
        found = re.findall(r"^(?:PASS|FAIL|ABORTED|ERROR)\s+(\S+)\s+\(", self.stdout, re.M)
        return Path(found[-1]) if found else None


@dataclass
class Session:
    root: Path
    env: dict[str, str]
    suite: SuiteRun
    ran: list[Ran] = field(default_factory=list)
    setup: list[Ran] = field(default_factory=list)
    catalogued: dict[str, set[str]] = field(default_factory=dict)   # before a block: run paths

    def result(self, predicate: Callable[[Command], bool]) -> Ran:
        found = [r for r in self.ran if predicate(r.command)]
        assert found, "the README no longer holds the command this test reads"
        return found[0]

    def folder(self, predicate: Callable[[Command], bool]) -> Path:
        ran = self.result(predicate)
        assert ran.code == 0, ran.report()
        folder = ran.run_folder()
        assert folder is not None, ran.report()
        return self.root / folder


def user_env(root: Path) -> dict[str, str]:
    home, tmp = root / "home", root / "tmp"
    home.mkdir()
    tmp.mkdir()
    env = {k: v for k, v in os.environ.items() if not k.startswith("RRSEA")}
    env.update(HOME=str(home), TMPDIR=str(tmp), MPLBACKEND="Agg", COLUMNS="200")
    env.pop("DISPLAY", None)
    env.pop("WAYLAND_DISPLAY", None)
    return env


def _argv(c: Command) -> list[str]:
    head = [CLI] if c.argv[0] == "rrsea-bench" else [sys.executable]
    return [*head, *c.argv[1:]]


def _timeout(c: Command) -> float:
    heavy = ("all" in c.argv and c.argv[:2] == ("rrsea-bench", "run")) or c.argv[1] in ("sweep", "tune") \
        or "fit-bench" in c.argv
    return HEAVY_TIMEOUT_S if heavy else TIMEOUT_S


def run_command(c: Command, s: Session) -> Ran:
    """`rrsea-bench …` as a process of its own forked from one that has imported what every
    command imports (tests/helpers/forked_cli.py: the script's process but for the interpreter's
    start, which tests/cli/test_startup.py times on the script itself); `python …` as it is."""
    start = time.monotonic()
    try:
        if c.argv[0] == "rrsea-bench":
            done = forked_cli.run(list(c.argv[1:]), s.root, s.env, timeout=_timeout(c))
        else:
            done = subprocess.run(_argv(c), cwd=s.root, env=s.env, capture_output=True, text=True,
                                  timeout=_timeout(c))
    except subprocess.TimeoutExpired as e:
        return Ran(c, None, time.monotonic() - start, _text(e.stdout),
                   _text(e.stderr) + f"\nTIMEOUT {e.timeout} s")
    return Ran(c, done.returncode, time.monotonic() - start, done.stdout, done.stderr)


def _text(b: bytes | str | None) -> str:
    return b.decode(errors="replace") if isinstance(b, bytes) else b or ""


def served_then_interrupted(c: Command, s: Session) -> Ran:
    """A command that serves until Ctrl-C: SIGINT once it says it serves; it must then end."""
    start = time.monotonic()
    proc = subprocess.Popen(_argv(c), cwd=s.root, env=s.env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    lines: queue.Queue[str | None] = queue.Queue()
    err: list[str] = []

    def read() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            err.append(line)
            lines.put(line)
        lines.put(None)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    deadline, serving = start + TIMEOUT_S, False
    while not serving and (left := deadline - time.monotonic()) > 0:
        try:
            line = lines.get(timeout=left)
        except queue.Empty:
            break
        if line is None:
            break
        serving = line.startswith("serving the dashboard at")
    if serving:
        time.sleep(SERVE_CTRL_C_AFTER_S)
        proc.send_signal(signal.SIGINT)   # Ctrl-C, as the README's user stops it
    try:
        out, _ = proc.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    reader.join(timeout=10)
    note = "" if serving else "\nNEVER SAID 'serving the dashboard at'"
    ran = Ran(c, proc.returncode if serving else None, time.monotonic() - start, out, "".join(err) + note)
    port = re.search(r"dashboard: http://127\.0\.0\.1:(\d+)/", ran.stderr)
    if port and (pids := _stop_processes_with(f"--web-viewer-port {port.group(1)}")):
        ran.left_behind = f"the web viewer outlived the command (pids {pids}, stopped by the test)\n"
    return ran


def _stop_processes_with(fragment: str) -> list[int]:
    """Stop (SIGTERM, then SIGKILL) the processes whose command line holds `fragment` (Linux /proc):
    what a command started and left behind; their pids."""
    found = processes_with(fragment)
    if not found:
        return found
    for sig in (signal.SIGTERM, signal.SIGKILL):
        for pid in found:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, sig)
        time.sleep(1.0)
    return found
