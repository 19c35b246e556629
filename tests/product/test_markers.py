"""The `processes` and `twin` markers go to the tests that start a process or a device twin,
not to their whole module (tests/helpers/markers.py). README: "`processes` and `twin` are read
from what each test runs, so a module with one command-line or twin test keeps its other tests
in `pytest -m "not processes"`"."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.helpers.markers import PROCESS_WORDS, TWIN_WORDS, runs_any

TESTS = Path(__file__).resolve().parents[1]

MODULE = '''
import subprocess
import pytest
from tests.helpers import forked_cli
from tests.helpers.processes import interrupt_while

def _cli(*args):
    return subprocess.run(["rrsea-bench", *args])

def _shape(result: subprocess.CompletedProcess[str]) -> str:
    return result.stdout.strip()

def _via_helper():
    return _cli("protocols")

CASES = {"listed": _via_helper}

@pytest.fixture
def started():
    return _cli("run")

@pytest.fixture
def plain():
    return 1

def test_direct(): subprocess.run(["true"])
def test_through_two_helpers(): _via_helper()
def test_through_a_table(): CASES["listed"]()
def test_forked(): forked_cli.run(["protocols"], None, {})
def test_imported_helper(): interrupt_while(None, None)
def test_only_an_annotation(): assert _shape
def test_none(): assert 1 + 1 == 2
def test_fixture_starts(started): pass
def test_fixture_plain(plain): pass

from sim_backend.twin import Twin
from tests.helpers.twins import run_until_judged

def _on_twin():
    with Twin(None) as twin:
        return twin

def _judge(twin: Twin) -> bool:
    return True

def test_twin_direct(): _on_twin()
def test_twin_helper(tmp_path): run_until_judged(tmp_path, None, "innfos", None, judged=_judge)
def test_twin_annotation_only(): assert _judge(None)
'''


@pytest.mark.parametrize(("test", "fixtures", "marked"), [
    ("test_direct", set(), True), ("test_through_two_helpers", set(), True),
    ("test_through_a_table", set(), True), ("test_forked", set(), True),
    ("test_imported_helper", set(), True), ("test_fixture_starts", {"started"}, True),
    ("test_only_an_annotation", set(), False), ("test_none", {"tmp_path"}, False),
    ("test_fixture_plain", {"plain", "monkeypatch"}, False),
])
def test_a_test_is_marked_by_what_it_runs(tmp_path: Path, test: str, fixtures: set[str],
                                          marked: bool) -> None:
    module = tmp_path / "test_example.py"
    module.write_text(MODULE)
    assert runs_any(module, test, fixtures, PROCESS_WORDS) is marked


@pytest.mark.parametrize(("test", "marked"), [
    ("test_twin_direct", True), ("test_twin_helper", True), ("test_twin_annotation_only", False),
    ("test_direct", False),
])
def test_a_test_is_marked_twin_by_what_it_runs(tmp_path: Path, test: str, marked: bool) -> None:
    module = tmp_path / "test_example.py"
    module.write_text(MODULE)
    assert runs_any(module, test, set(), TWIN_WORDS) is marked


@pytest.mark.parametrize(("path", "test", "fixtures", "marked"), [
    # One `calib fit` command in a module of in-process fits: that test alone.
    ("calibration/test_calibration.py", "test_fit_then_run_lowers_the_sensor_error_of_sine_tracking",
     {"runs", "quasi_static_run", "tmp_path"}, True),
    ("calibration/test_calibration.py", "test_calibrated_file_round_trips_through_the_loader",
     {"runs", "quasi_static_run", "tmp_path"}, False),
    # The README's run all, a conftest fixture that starts the installed command.
    ("report/test_suite_page.py", "test_the_suite_page_marks_the_papers_rows_and_links_every_run",
     {"suite_run"}, True),
])
def test_the_suites_own_tests_are_marked_by_what_they_run(path: str, test: str, fixtures: set[str],
                                                          marked: bool) -> None:
    module = TESTS / path
    assert f"def {test}(" in module.read_text(), f"{path} has no {test}: name another"
    assert runs_any(module, test, fixtures, PROCESS_WORDS) is marked


@pytest.mark.parametrize(("path", "test", "marked"), [
    # The twins' runs of a module of blind-unit fits: those alone.
    ("analysis/test_drag.py", "test_on_the_twins_the_measured_friction_is_the_units", True),
    ("analysis/test_drag.py", "test_blind_simulated_units_give_their_own_friction_within_its_interval",
     False),
    ("hw/test_bench_tools.py", "test_check_of_a_missing_bench_file_is_one_line", False),
])
def test_the_suites_own_tests_are_marked_twin_by_what_they_run(path: str, test: str, marked: bool) -> None:
    module = TESTS / path
    assert f"def {test}(" in module.read_text(), f"{path} has no {test}: name another"
    assert runs_any(module, test, {"tmp_path"}, TWIN_WORDS) is marked
