"""The command line as a user types it: the installed `rrsea-bench` script in a subprocess."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from rrsea_bench.result import RunResult

CLI = str(Path(sys.executable).with_name("rrsea-bench"))


def cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([CLI, *args], capture_output=True, text=True, cwd=cwd, timeout=300)


def test_run_writes_log_metrics_and_plot_under_runs_by_default(tmp_path: Path) -> None:
    result = cli("run", "quasi_static", "--backend", "sim", "--seed", "3", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    (folder,) = (tmp_path / "runs").glob("quasi_static-*")
    assert {p.name for p in folder.iterdir()} == {"run.mcap", "metrics.json", "torque_deflection.png",
                                                 "report.html"}
    metrics = json.loads((folder / "metrics.json").read_text())
    assert metrics["outcome"] == "PASS"
    assert "rms_error_nm" in result.stdout and "PASS" in result.stdout
    assert (folder / "torque_deflection.png").read_bytes()[:4] == b"\x89PNG"


def test_protocols_lists_the_builtin_ones_with_configurations_and_backends() -> None:
    result = cli("protocols")
    assert result.returncode == 0
    assert "quasi_static" in result.stdout
    assert "high, low, medium" in result.stdout and "sim" in result.stdout


def test_inspect_says_what_a_log_holds(quasi_static_run: RunResult) -> None:
    result = cli("inspect", str(quasi_static_run.mcap_path))
    assert result.returncode == 0, result.stderr
    assert "/sea/state" in result.stdout and "40500" in result.stdout
    assert "protocol=quasi_static" in result.stdout
    assert "ended: completed after 40500 samples" in result.stdout


BAD_PROTOCOL = """
name = "broken"
mode = "deflection"
analysis = "quasi_static"
[excitation]
kind = "triangle"
amplitude = 8.0
periode_s = 10.0
"""


@pytest.mark.parametrize(("args", "message"), [
    (["run", "nope"], "unknown protocol 'nope'"),
    (["run", "quasi_static", "--seed", "-1"], "Invalid value for '--seed'"),
    (["run", "quasi_static", "--backend", "warp"], "unknown backend 'warp'"),
    (["run", "quasi_static", "--config", "stiff"], "unknown configuration 'stiff'"),
    (["run", "quasi_static", "--config", "{tmp}/bad.toml"], "bad.toml: not valid TOML"),
    (["run", "{tmp}/broken.toml"], "broken.toml: unknown key 'excitation.periode_s'"),
    (["inspect", "{tmp}/bad.toml"], "bad.toml: not a readable MCAP run log"),
    (["inspect", "{tmp}/none.mcap"], "none.mcap: no such file"),
    (["frobnicate"], "No such command 'frobnicate'"),
    (["run", "step", "--controller", "fuzzy"], "--controller: 'fuzzy' is not one of: pi, scheduled"),
    (["run", "step", "--rerun", "telepathy"], "--rerun: 'telepathy' is not one of: save, serve, spawn"),
])
def test_bad_input_is_one_line_and_exit_code_2(tmp_path: Path, args: list[str], message: str) -> None:
    (tmp_path / "bad.toml").write_text("[spring\n")
    (tmp_path / "broken.toml").write_text(BAD_PROTOCOL)
    result = cli(*(a.format(tmp=tmp_path) for a in args), cwd=tmp_path)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert message in lines[0]
    assert "Traceback" not in result.stderr + result.stdout
    assert not (tmp_path / "runs").exists()  # nothing ran


def test_a_ctrl_c_python_wrapped_into_another_error_is_an_interruption() -> None:
    """A Ctrl-C landing in `__set_name__` while a module imports (typer imports pydantic while it
    parses options) comes out of Python as a RuntimeError caused by the KeyboardInterrupt: the
    CLI says "interrupted", exit 3, not "a bug" (found by the Ctrl-C test of test_crafted_logs)."""
    from rrsea_bench.cli.main import _interrupted_inside

    class Interrupting:
        def __set_name__(self, owner: type, name: str) -> None:
            raise KeyboardInterrupt

    try:
        type("Imported", (), {"value": Interrupting()})
    except RuntimeError as e:
        wrapped: BaseException = e
    assert isinstance(wrapped, RuntimeError) and _interrupted_inside(wrapped)
    assert not _interrupted_inside(RuntimeError("a bug")) and not _interrupted_inside(ValueError())
