"""docs/mutation.md's promise: `benchmarks/mutation.py --guards MODULE` names the tests that call a
module's functions, from the committed map alone (no mutmut, no state folder), and they run."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
MAP = ROOT / "benchmarks" / "test_map.json"


def guards(module: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, str(ROOT / "benchmarks" / "mutation.py"), "--guards", module],
                          capture_output=True, text=True, cwd=ROOT, timeout=60)


def test_the_map_names_modules_and_tests_that_exist() -> None:
    doc = json.loads(MAP.read_text())
    assert doc["modules"], "an empty map"
    for module, tests in doc["modules"].items():
        assert (ROOT / module).is_file() and module.startswith(("rrsea_bench/", "sim_backend/")), module
        assert tests and all(t.startswith("tests/") and "::" in t for t in tests), module
    # The modules a change to the trusted core would touch are in it, each with tests of its own.
    for module in ("rrsea_bench/backend/safety.py", "rrsea_bench/analysis/metrics.py",
                   "rrsea_bench/model/spring.py", "rrsea_bench/control/cascade.py"):
        assert module in doc["modules"], module


def test_guards_prints_tests_pytest_collects_and_refuses_an_unknown_module_in_one_line() -> None:
    done = guards("rrsea_bench/analysis/metrics.py")
    assert done.returncode == 0, done.stderr
    tests = done.stdout.split()
    assert len(tests) >= 5 and all(t.startswith("tests/analysis/") or "::" in t for t in tests)
    collected = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", "-n", "0",
                                "-p", "no:cacheprovider", *tests[:5]],
                               capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert collected.returncode == 0, collected.stdout[-2000:]
    unknown = guards("rrsea_bench/nothing_here.py")
    assert unknown.returncode == 1
    assert unknown.stderr.count("\n") == 1 and "rrsea_bench/nothing_here.py" in unknown.stderr
