"""Shared fixtures: one real quasi-static run on the simulator, reused by read-only tests."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from rrsea_bench.params import load_params
from rrsea_bench.protocol import load_protocol
from rrsea_bench.runner import RunResult, run_protocol
from rrsea_bench.suite import SuiteResult

RUN_ALL_ARGV = ("rrsea-bench", "run", "all", "--out", "runs/suite")   # as the README writes it


def write_protocol(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


SHORT_QUASI_STATIC = """
name = "quasi_static_short"
fixture = "locked"
mode = "deflection"
settle_s = 0.2
analysis = "quasi_static"
[excitation]
kind = "triangle"
amplitude = 8.0
period_s = {period}
cycles = 1
[limits]
rms_error_pct_peak = {{ max = 5.0 }}
"""


@pytest.fixture(scope="session")
def quasi_static_run(tmp_path_factory: pytest.TempPathFactory) -> RunResult:
    out = tmp_path_factory.mktemp("qs-high")
    return run_protocol(load_protocol("quasi_static"), load_params("high"), "sim", out, seed=1)


@pytest.fixture
def short_protocol(tmp_path: Path) -> Path:
    return write_protocol(tmp_path / "qs_short.toml", SHORT_QUASI_STATIC.format(period=4.0))


@dataclass(frozen=True)
class SuiteRun:
    """The README's `rrsea-bench run all --out runs/suite`, run once a session by the installed
    command in a folder of its own (the whole suite: a minute or two of both cores), for the
    README's command test and the suite's own tests alike."""

    argv: tuple[str, ...]
    root: Path                 # the command's working folder
    code: int
    seconds: float
    stdout: str
    stderr: str

    @property
    def out_dir(self) -> Path:
        return self.root / "runs" / "suite"

    def result(self) -> SuiteResult:
        """The suite as its summary.json holds it (what `run all` computed from every run)."""
        summary = json.loads((self.out_dir / "summary.json").read_text())
        return SuiteResult(self.out_dir, summary["metrics"], summary["outcomes"],
                           comparison=summary["comparison"], trends=summary["trends"],
                           figures=[self.out_dir / f for f in summary["figures"]],
                           scheduled=summary["scheduled"], sim_s=summary["sim_s"], wall_s=summary["wall_s"])


@pytest.fixture(scope="session")
def suite_run(tmp_path_factory: pytest.TempPathFactory) -> SuiteRun:
    root = tmp_path_factory.mktemp("run-all")
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env.update(HOME=str(root), MPLBACKEND="Agg", COLUMNS="200")
    cli = str(Path(sys.executable).with_name("rrsea-bench"))
    start = time.monotonic()
    done = subprocess.run([cli, *RUN_ALL_ARGV[1:]], cwd=root, env=env, capture_output=True, text=True,
                          timeout=1800)
    return SuiteRun(RUN_ALL_ARGV, root, done.returncode, time.monotonic() - start, done.stdout, done.stderr)
