"""Shared fixtures: one real quasi-static run on the simulator, reused by read-only tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from rrsea_bench.params import load_params
from rrsea_bench.protocol import load_protocol
from rrsea_bench.runner import RunResult, run_protocol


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
