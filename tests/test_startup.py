"""The command line starts without what only some commands need (issue 16 goes further)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

HEAVY = ("rerun", "sqlalchemy", "scipy.optimize", "rrsea_bench.tuning", "rrsea_bench.calibration",
         "rrsea_bench.dashboard")
# What `--help`, `version`, `protocols` and a bad argument must not wait for (issue 16): the
# analysis, the plots and reading logs are imported by the commands that use them.
SLOW = ("pandas", "matplotlib", "scipy", "rerun", "pyarrow", "rrsea_bench.runner", "rrsea_bench.analysis",
        "rrsea_bench.plots", "rrsea_bench.runlog", "rrsea_bench.suite")


def _loaded_by(code: str, names: tuple[str, ...]) -> list[str]:
    """Which of `names` a fresh interpreter has imported after running `code`."""
    probe = f"{code}\nimport json, sys\nprint(json.dumps([m for m in {names!r} if m in sys.modules]))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True).stdout
    return json.loads(out.splitlines()[-1])


def _command(argv: list[str], exit_code: int) -> str:
    """Code that runs the CLI's entry point on argv, as the installed script does, and checks its exit."""
    return (f"import sys\nsys.argv = ['rrsea-bench', *{argv!r}]\nfrom rrsea_bench.cli import main\n"
            f"try:\n    main()\nexcept SystemExit as e:\n    assert e.code == {exit_code}, e.code\n"
            f"else:\n    raise AssertionError('no exit')")


def test_importing_the_cli_loads_no_dashboard_database_tuner_or_optimiser() -> None:
    assert _loaded_by("import rrsea_bench.cli", HEAVY) == []


def test_importing_the_cli_loads_no_pandas_matplotlib_scipy_or_rerun() -> None:
    assert _loaded_by("import rrsea_bench.cli", SLOW) == []


@pytest.mark.parametrize(("argv", "exit_code"), [
    (["--help"], 0), (["version"], 0), (["protocols"], 0), (["run", "no_such_protocol"], 2),
    (["run", "step", "--config", "no_such_config"], 2), (["run"], 2)])
def test_help_version_protocols_and_bad_input_load_none_of_them(argv: list[str], exit_code: int) -> None:
    """The commands themselves, run to their exit as the entry point runs them."""
    assert _loaded_by(_command(argv, exit_code), SLOW) == []


def test_a_command_that_needs_them_still_gets_them(tmp_path: Path) -> None:
    """`analyze` on a log that is not there: a usage error, after importing what reads logs."""
    assert "rrsea_bench.runlog" in _loaded_by(_command(["analyze", str(tmp_path / "none.mcap")], 2), SLOW)
