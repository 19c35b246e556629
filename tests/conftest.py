"""Shared fixtures: one real quasi-static run on the simulator, reused by read-only tests, and the
README's `run all`; the markers every test gets from what it uses. Helpers the tests import are in
tests/helpers/."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rrsea_bench.model.params import load_params
from rrsea_bench.protocol import load_protocol
from rrsea_bench.result import RunResult
from rrsea_bench.runner import run_protocol
from tests.helpers.markers import PROCESS_WORDS, TWIN_WORDS, runs_any
from tests.helpers.suite import RUN_ALL_ARGV, SuiteRun

# What a test needs beyond this process, as markers to select by (`pytest -m "not twin"`): read
# from the code the test itself runs (tests/helpers/markers.py) or its module's name, so that a
# new test is marked without anyone remembering to. The markers are registered in pyproject.toml.
SLOW_MODULES = {"test_suite.py", "test_sweep.py", "test_fit_bench.py", "test_readme.py"}


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        path = Path(str(item.fspath))
        fixtures = set(getattr(item, "fixturenames", ()))
        function = getattr(item, "originalname", None) or item.name
        if runs_any(path, function, fixtures, TWIN_WORDS):
            item.add_marker(pytest.mark.twin)       # device twins: slcan over a pty, UDP, a virtual bus
        if "postgres" in fixtures:
            item.add_marker(pytest.mark.postgres)   # a PostgreSQL server started for the test
        if runs_any(path, function, fixtures, PROCESS_WORDS):
            item.add_marker(pytest.mark.processes)  # the installed command, a writer of its own
        if path.name in SLOW_MODULES or any(m.name == "xdist_group" for m in item.iter_markers()):
            item.add_marker(pytest.mark.slow)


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
    return run_protocol(load_protocol("quasi_static"), load_params("high"), "sim", out, settings={"seed": 1})


@pytest.fixture
def short_protocol(tmp_path: Path) -> Path:
    return write_protocol(tmp_path / "qs_short.toml", SHORT_QUASI_STATIC.format(period=4.0))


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
