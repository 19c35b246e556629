"""The mutation runs' hang guard (benchmarks/mutation.py `hang_guard`): a test still running
after its seconds ends the process, as a hung mutant must; 0 arms no guard, as the every-module
stats run needs (unmutated code, tests of minutes under its per-call recording)."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

_spec = importlib.util.spec_from_file_location(
    "mutation_script", Path(__file__).resolve().parents[2] / "benchmarks" / "mutation.py")
assert _spec is not None and _spec.loader is not None
mutation = sys.modules.setdefault("mutation_script", importlib.util.module_from_spec(_spec))
_spec.loader.exec_module(mutation)   # (its dataclasses look their module up in sys.modules)

SLOW_TEST = """
import time

def test_slow():
    time.sleep(3.0)
"""


@pytest.mark.parametrize(("seconds", "ends"), [("1", True), ("0", False)])
def test_the_guard_ends_a_long_test_unless_it_is_off(tmp_path: Path, seconds: str, ends: bool) -> None:
    (tmp_path / "guard_plugin.py").write_text(mutation.hang_guard(60))
    (tmp_path / "test_slow.py").write_text(SLOW_TEST)
    env = {**os.environ, "RRSEA_MUTATION_HANG_S": seconds, "PYTHONPATH": str(tmp_path)}
    argv = [sys.executable, "-m", "pytest", "-q", "-p", "guard_plugin", "-p", "no:cacheprovider",
            "-p", "no:xdist", "test_slow.py"]
    done = subprocess.run(argv, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    if ends:
        # faulthandler's exit: the process ends mid-test (its traceback goes to the fd pytest captures)
        assert done.returncode == 1 and "passed" not in done.stdout, (done.returncode, done.stdout[-500:])
    else:
        assert done.returncode == 0 and "1 passed" in done.stdout, (done.stdout[-500:], done.stderr[-500:])
