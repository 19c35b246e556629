"""The README's promises, kept by tests (issue 25, part 7).

1. Every command of the README's "Use" block, and of docs/workflow.md's "A lab's day, end to
   end" and run catalogue's block ("is indexed in a catalogue"), is read from those files and
   run unchanged, in order, in one temporary folder, as the `rrsea-bench` script of the venv
   the tests run in runs it (HOME and TMPDIR in that folder too; each a process of its own,
   forked from one that has imported the package, tests/helpers/forked_cli.py: the script's own
   start is what tests/cli/test_startup.py runs): each must end with its exit code.
   What a command needs that the README leaves to the user is made beforehand (`_before`),
   from real runs of the commands before it wherever there is one. How the commands are read
   from README.md and run: tests/helpers/readme.py.
2. Each claim of the form "X goes into Y" that a user relies on, and that no other test
   keeps, has a test here named after it (test_readme_*), on the folders those commands left.

Exceptions, each with its reason (EXCEPTIONS below):
- `run all --out runs/suite` (a minute or two of both cores) is run once a session by
  conftest.py's `suite_run`, the same command by the same script, for this test and for
  test_suite.py; its folder is copied here for the commands that read its runs.
- `run sine_tracking --rerun serve` serves its web viewer "until Ctrl-C" (README, --help): it is
  run unchanged and, a second after it says "serving the dashboard at" (a person's Ctrl-C, not
  a program's: see SERVE_CTRL_C_AFTER_S in tests/helpers/readme.py), sent SIGINT; it must then
  exit 0 (its run passed).
- `tune --config calib/unit7.toml --target-bandwidth 18 -o calib/unit7_tuned.toml` (the
  scheduled controller over the whole inner-loop grid, then checked on the simulator) costs
  100-190 CPU-seconds, 1.5-8 minutes on the suite's 2 busy cores: too slow for the suite, so it
  runs only with RRSEA_README_SLOW=1.
  Its design is tested in-process by tests/design/test_tuning.py (scheduled, one inner loop).
- `tune --config low --controller pi --target-bandwidth 14` (25 CPU-seconds) is run as the
  installed command, unchanged but for `-o` into its temporary folder, by
  test_tuning.py::test_tune_command_writes_a_file_that_runs_and_says_what_the_simulator_measured:
  here too only with RRSEA_README_SLOW=1, not to run it twice.
- `calib fit-bench …` (54-72 s of simulated identification), `sweep …` (28-67 s of simulated
  runs), `run impedance_range …` (180 simulated runs, 15 s on two quiet cores) and `endurance …`
  (10 000 simulated load cycles): only with RRSEA_README_SLOW=1; the same commands on short logs
  and smaller files are run by test_fit_bench.py, test_sweep.py, test_zwidth.py and
  test_endurance.py.

Claims of the README kept by other tests (not repeated here), claim -> test:

- `run quasi_static` leaves `runs/quasi_static-<time>/` holding run.mcap, metrics.json and
  torque_deflection.png -> test_cli.py::test_run_writes_log_metrics_and_plot_under_runs_by_default
  (the metrics it names: here)
- the verdict goes into `run.mcap` as a `verdict` metadata record, and metrics.json as an attachment
  -> test_records.py::test_the_log_ends_with_its_verdict_and_metrics_json_computed_from_its_samples
- `inspect` / `analyze` of a copied log alone tells everything
  -> test_records.py::test_a_copy_of_the_log_alone_tells_the_outcome_unit_and_metrics
- metrics.json is strict JSON, `units` beside `metrics`, `failures`, `not_finite`
  -> test_records.py::test_metrics_json_is_strict_json_with_units_and_integers,
     test_records.py::test_a_metric_the_data_cannot_define_is_null_with_its_reason
- `runs import` rebuilds the catalogue from logs alone; `runs list/compare/trend/export`, `--junit`
  -> test_catalog.py::test_lab_workflow_on_sqlite (units.parquet: here)
- `--rerun save`: the dashboard saved to RUN/run.rrd; `view --save`: the same dashboard from any log
  -> test_dashboard.py::test_live_dashboard_holds_every_sample_the_log_holds,
     test_dashboard.py::test_view_of_the_log_matches_the_live_dashboard
- `calib fit` writes a `[calibration]` table and `<name>_fit.png` beside it
  -> test_calibration.py::test_fit_then_run_lowers_the_sensor_error_of_sine_tracking,
     test_calibration.py::test_calibrated_file_round_trips_through_the_loader
- `design --write found.toml` writes a parameter file that `run quasi_static --config found.toml`
  confirms -> test_design.py::test_found_design_is_a_parameter_file_that_the_simulator_confirms
- `tune` writes `[controller.tuning]`; a requirement not met: says where, writes nothing
  -> test_tuning.py::test_tune_command_writes_a_file_that_runs_and_says_what_the_simulator_measured,
     test_tuning.py::test_tune_command_writes_nothing_when_the_requirement_cannot_be_met
- sweep: DIR/results.parquet, DIR/summary.md, figures, `--keep`
  -> test_sweep.py::test_local_sweep_writes_results_summary_figures_and_kept_runs
- `run all` writes summary.md / summary.json and figures, lists every run that did not PASS
  -> test_suite.py::test_summary_files_are_in_the_out_dir,
     test_suite.py::test_every_protocol_runs_and_passes_on_every_configuration

Claims kept here: the record (`--unit/--operator/--station/--note`) goes into the log's `record`
metadata, metrics.json, the catalogue and the JUnit XML; on `hw` the station defaults to the
bench file's name; `calib fit` writes the log's unit into `[calibration]`, and a run on another
unit's calibration says so; every run goes into the catalogue beside its folder, `--catalog none`
keeps one out; `run quasi_static`'s metrics.json holds the model's RMS error, the stiffness range
and the peak torque; `runs export --parquet` writes runs, metrics, calibrations and units;
`run all` passes and its summary.md says so.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import signal
import subprocess
import time
import tomllib
import xml.etree.ElementTree as ET
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from rrsea_bench.model.params import ActuatorParams, load_params
from tests.helpers import forked_cli
from tests.helpers.readme import (
    CLI,
    TIMEOUT_S,
    Command,
    Ran,
    Session,
    readme_commands,
    run_command,
    served_then_interrupted,
    user_env,
)
from tests.helpers.suite import RUN_ALL_ARGV, SuiteRun

# With the suite spread over workers (pytest -n), the tests of the one `run all` run on one.
pytestmark = pytest.mark.xdist_group("run_all")

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
WORKFLOW = ROOT / "docs" / "workflow.md"   # the lab's day and the catalogue's commands, linked from it
SLOW = os.environ.get("RRSEA_README_SLOW") == "1"


# -- the README's commands (read by tests/helpers/readme.py) --------------------------------------

try:
    COMMANDS = readme_commands(README.read_text(), WORKFLOW.read_text())
    PARSE_ERROR = ""
except (AssertionError, OSError, ValueError) as e:   # reported by the first test, not at collection
    COMMANDS, PARSE_ERROR = [], str(e)


def test_readme_blocks_are_found_and_hold_commands() -> None:
    """So that the command test can never pass by testing nothing."""
    assert not PARSE_ERROR, PARSE_ERROR
    by_block = {b: [c for c in COMMANDS if c.block == b] for b in ("use", "lab", "catalogue")}
    assert len(by_block["use"]) >= 20 and len(by_block["lab"]) >= 6 and len(by_block["catalogue"]) >= 8
    for c in COMMANDS:
        assert c.argv[0] in ("rrsea-bench", "python"), f"{c.id}: not a command this test knows how to run"
        assert "&" not in c.argv and "|" not in c.argv, f"{c.id}: needs an exception of its own"
    # The parsing itself: a continuation is joined, a comment (and a comment-only line) dropped.
    fit_csv = next(c for c in by_block["use"] if "bench.csv" in c.argv)
    assert fit_csv.argv[-2:] == ("--counts-per-rev", "131072")
    assert not any("#" in a for c in COMMANDS for a in c.argv)
    note = next(c for c in by_block["use"] if "--note" in c.argv)
    assert note.argv[note.argv.index("--note") + 1] == "after re-tension" and note.argv[-1] == "step.xml"


# -- running them (tests/helpers/readme.py runs a command; what is special about some, here) -----

def _shared_run_all(c: Command, s: Session) -> Ran:
    """`run all --out runs/suite`, run once a session for this test and test_suite.py alike
    (conftest.py's suite_run: the same command by the same installed script, in a folder of its
    own); its folder is copied here, where the commands after it read its runs."""
    assert c.argv == s.suite.argv, (c.argv, s.suite.argv)
    if s.suite.out_dir.is_dir():
        shutil.copytree(s.suite.out_dir, s.root / "runs" / "suite")
    return Ran(c, s.suite.code, s.suite.seconds, s.suite.stdout, s.suite.stderr)


def _slow(why: str) -> Callable[[Command, Session], Ran]:
    def run(c: Command, s: Session) -> Ran:
        return run_command(c, s) if SLOW else Ran(c, None, 0.0, skipped=f"{why}; RRSEA_README_SLOW=1 runs it")
    return run


def _is_serve(c: Command) -> bool:
    return c.argv[:2] == ("rrsea-bench", "run") and "--rerun" in c.argv and \
        c.argv[c.argv.index("--rerun") + 1] == "serve"


def _is_scheduled_tune(c: Command) -> bool:
    return c.argv[:2] == ("rrsea-bench", "tune") and "--controller" not in c.argv  # scheduled: the default


def _is_pi_tune(c: Command) -> bool:
    return c.argv == ("rrsea-bench", "tune", "--config", "low", "--controller", "pi",
                      "--target-bandwidth", "14")


EXCEPTIONS: list[tuple[Callable[[Command], bool], Callable[[Command, Session], Ran], str]] = [
    (lambda c: c.argv == RUN_ALL_ARGV, _shared_run_all, "run once a session, shared with test_suite.py"),
    (_is_serve, served_then_interrupted, "serves a web viewer until Ctrl-C: SIGINT once it serves"),
    (_is_scheduled_tune, _slow("the scheduled tune over the whole inner-loop grid takes 100-190 CPU-s "
                               "(1.5-8 min on the suite's 2 cores); its design: test_tuning.py"),
     "too slow for the suite"),
    (lambda c: "fit-bench" in c.argv,
     _slow("54-72 s of simulated identification; the command and its options: test_fit_bench.py"),
     "the same command is run by test_fit_bench on short logs"),
    (lambda c: c.argv[:2] == ("rrsea-bench", "sweep"),
     _slow("28-67 s of simulated runs; the sweep command on smaller files: test_sweep.py"),
     "the same command is run by test_sweep on smaller files"),
    (lambda c: c.argv[:2] == ("rrsea-bench", "endurance"),
     _slow("10 000 simulated load cycles (three hours of simulated time); the same command on 200 cycles, "
           "stopped by Ctrl-C and resumed: test_endurance.py"),
     "the same command is run by test_endurance on a short file"),
    (lambda c: c.argv[:3] == ("rrsea-bench", "run", "impedance_range"),
     _slow("180 simulated runs (15 s on two quiet cores); the same command on a 15-point grid, and the "
           "README's claims of it: test_zwidth.py"),
     "the same command is run by test_zwidth on a smaller grid"),
    (_is_pi_tune, _slow("run as the installed command by test_tuning.py::test_tune_command_writes_a_file_"
                        "that_runs_and_says_what_the_simulator_measured (25 CPU-s)"),
     "the same command is run by test_tuning"),
]


# What a command needs that the README leaves to its user, made just before it.

def _copy_suite_run(s: Session, name: str, to: str) -> None:
    """A run the README's `run all --out runs/suite` made, where a later command expects one of
    its own (medium: the configuration calib/unit7.toml is fitted on)."""
    source = s.root / "runs" / "suite" / name
    if source.is_dir() and not (s.root / to).exists():
        shutil.copytree(source, s.root / to)


def _my_protocol(s: Session) -> None:
    """A user's own protocol file and parameter file: a shipped protocol (collision, not run on
    its own elsewhere in the README) under the user's name, the nominal prototype's file."""
    text = (ROOT / "protocols" / "collision.toml").read_text()
    (s.root / "my_protocol.toml").write_text(text.replace('name = "collision"', 'name = "my_protocol"', 1))
    (s.root / "calib").mkdir(exist_ok=True)
    shutil.copy(ROOT / "calib" / "rrseans_prototype.toml", s.root / "calib" / "my_unit.toml")


def _bench_csv(s: Session) -> None:
    """A bench's CSV export of a quasi-static sweep: the README's log runs/qs-medium/run.mcap as
    time (s), the plates' angles in encoder counts (2^17 a turn) and the sensor's torque (N·m)."""
    import numpy as np
    import pandas as pd

    from rrsea_bench.log.reader import load_run

    samples = load_run(s.root / "runs" / "qs-medium" / "run.mcap").samples
    counts = 131072 / (2 * np.pi)
    pd.DataFrame({"t": samples.t_s, "theta": np.round(samples.inner_angle_rad * counts).astype(int),
                  "q": np.round(samples.outer_angle_rad * counts).astype(int),
                  "tau": samples.tau_sensor_nm}).to_csv(s.root / "bench.csv", index=False)


def _sweep_file(s: Session) -> None:
    (s.root / "tests" / "data").mkdir(parents=True, exist_ok=True)
    shutil.copy(ROOT / "tests" / "data" / "sweep_offset_tolerance.toml", s.root / "tests" / "data")


def _catalogued(s: Session) -> set[str]:
    from rrsea_bench.records.catalog import Catalog

    path = s.root / "runs" / "catalog.sqlite"
    if not path.exists():
        return set()
    catalog = Catalog(path, create=False)
    try:
        return {str(Path(e.path).resolve()) for e in catalog.find()}
    finally:
        catalog.close()


def _a_labs_catalogue(s: Session) -> None:
    """The lab day compares runs 17 and 23: a lab's catalogue holds months of runs. Here: every
    log under runs/ (the suite's too) indexed by the README's own `runs import runs/`."""
    s.catalogued["lab"] = _catalogued(s)
    argv = ("rrsea-bench", "runs", "import", "runs/")
    s.setup.append(run_command(Command("setup", shlex.join(argv), argv), s))


def _before(c: Command, s: Session) -> None:
    if "my_protocol.toml" in c.argv or "calib/my_unit.toml" in c.argv:
        _my_protocol(s)
    if "runs/ol/run.mcap" in c.argv:
        _copy_suite_run(s, "chirp_open_loop-medium", "runs/ol")
    if "fit-bench" in c.argv:
        _copy_suite_run(s, "step-medium", "runs/step")
        _copy_suite_run(s, "phri_transparent-medium", "runs/pt")
    if "bench.csv" in c.argv:
        _bench_csv(s)
    if "tests/data/sweep_offset_tolerance.toml" in c.argv:
        _sweep_file(s)
    previous = s.ran[-1].command.block if s.ran else None
    if c.block != previous and c.block == "lab":
        _a_labs_catalogue(s)
    if c.block != previous and c.block == "catalogue":
        s.catalogued["catalogue"] = _catalogued(s)


@pytest.fixture(scope="module")
def readme(tmp_path_factory: pytest.TempPathFactory, suite_run: SuiteRun) -> Iterator[Session]:
    """Every README command, in order, in one folder; each one's exit code, output and time."""
    assert COMMANDS, PARSE_ERROR or "README.md: no commands found"
    root = tmp_path_factory.mktemp("readme")
    s = Session(root, user_env(root), suite_run)
    for c in COMMANDS:
        _before(c, s)
        how = next((run for matches, run, _ in EXCEPTIONS if matches(c)), run_command)
        s.ran.append(how(c, s))
    s.catalogued["end"] = _catalogued(s)
    summary = [{"command": r.command.text, "block": r.command.block, "exit": r.code,
                "seconds": round(r.seconds, 1), "skipped": r.skipped} for r in [*s.setup, *s.ran]]
    (root / "readme_commands.json").write_text(json.dumps(summary, indent=2) + "\n")
    yield s


def _expected_code(c: Command) -> int:
    """0 for every command: each is shown as working. (`run all` is promised to PASS, issue 25;
    the README's "so `run all` exits 1 until its gains are retuned" is the bug it reports.)"""
    return 0


@pytest.mark.parametrize("index", range(len(COMMANDS)), ids=[c.id[:90] for c in COMMANDS])
def test_readme_command(readme: Session, index: int) -> None:
    for setup in readme.setup:
        assert setup.code == 0, f"setup failed:\n{setup.report()}"
    ran = readme.ran[index]
    if ran.skipped:
        pytest.skip(ran.skipped)
    assert ran.code == _expected_code(ran.command), ran.report()
    assert not ran.left_behind, ran.report()


# -- the claims -----------------------------------------------------------------------------------

def _is_run(c: Command, protocol: str, *flags: str) -> bool:
    return c.argv[:3] == ("rrsea-bench", "run", protocol) and all(f in c.argv for f in flags)


RECORDS = {   # (block, protocol): the record its README command gives
    ("use", "step"): {"unit": "SN-0042", "operator": "ann", "station": "bench-2", "note": "after re-tension"},
    ("lab", "quasi_static"): {"unit": "SN-0042", "operator": "ann", "station": "bench-2", "note": ""},
    ("lab", "step"): {"unit": "SN-0043", "operator": "bob", "station": "bench-1", "note": ""},
}


def test_readme_record_goes_into_the_log_metrics_json_and_the_catalogue(readme: Session) -> None:
    """"--unit SERIAL --operator NAME --station NAME --note TEXT … go into the log's `record`
    metadata, `metrics.json` and the catalogue" (README, the lab's workflow)."""
    from rrsea_bench.log.reader import load_run
    from rrsea_bench.records.catalog import Catalog

    catalog = Catalog(readme.root / "runs" / "catalog.sqlite", create=False)
    try:
        entries = {str(Path(e.path).resolve()): e for e in catalog.find()}
    finally:
        catalog.close()
    for (block, protocol), record in RECORDS.items():
        folder = readme.folder(lambda c, b=block, p=protocol: c.block == b and _is_run(c, p, "--unit"))
        assert load_run(folder / "run.mcap").metadata["record"] == record, folder
        written = json.loads((folder / "metrics.json").read_text())
        assert written.get("record") == record, f"{folder}/metrics.json holds no record {record}"
        entry = entries.get(str((folder / "run.mcap").resolve()))
        assert entry is not None, f"{folder} is not in the catalogue"
        held = (entry.unit_serial, entry.operator, entry.station, entry.note)
        assert tuple(v or "" for v in held) == tuple(record.values()), folder   # an empty note: NULL


def test_readme_junit_xml_holds_the_verdict_and_who_what_where(readme: Session) -> None:
    """`run step --unit … --junit step.xml   # who, what, where; JUnit XML for CI`."""
    folder = readme.folder(lambda c: c.block == "use" and _is_run(c, "step", "--junit"))
    root = ET.parse(readme.root / "step.xml").getroot()
    (suite,) = root.iter("testsuite")
    properties = {p.get("name"): p.get("value") for p in suite.iter("property")}
    assert {k: properties.get(k) for k in RECORDS[("use", "step")]} == RECORDS[("use", "step")]
    outcome = json.loads((folder / "metrics.json").read_text())["outcome"]
    assert (int(root.get("failures", "0")) + int(root.get("errors", "0")) == 0) == (outcome == "PASS")


def test_readme_every_run_goes_into_the_catalogue_beside_its_folder(readme: Session) -> None:
    """"Every run is indexed in a catalogue: by default an SQLite file beside the run folder
    (`runs/catalog.sqlite` for the default folders)": each `run PROTOCOL` of the Use block and
    of the lab day is in runs/catalog.sqlite before any `runs import` could have put it there."""
    for block in ("use", "lab"):
        seen = readme.catalogued["lab" if block == "use" else "catalogue"]
        for ran in readme.ran:
            c = ran.command
            one_run = c.argv[:2] == ("rrsea-bench", "run") and c.argv[2] != "all"
            if c.block != block or not one_run or ran.code is None:
                continue
            folder = ran.run_folder()
            assert folder is not None, ran.report()
            assert (readme.root / folder).parent == readme.root / "runs", c.text   # so: runs/catalog.sqlite
            log = str((readme.root / folder / "run.mcap").resolve())
            assert log in seen, f"{c.text}: not in the catalogue"


def test_readme_quasi_static_metrics_json_holds_the_rms_error_the_stiffness_range_and_the_peak_torque(
        readme: Session) -> None:
    """`runs/quasi_static-<time>/` holding `run.mcap`, `metrics.json` (the model's RMS error
    against the torque sensor, the stiffness range, the peak torque) and `torque_deflection.png`:
    the lab day's `run quasi_static`, in its default folder."""
    folder = readme.folder(lambda c: c.block == "lab" and _is_run(c, "quasi_static"))
    assert re.fullmatch(r"quasi_static-\d{8}-\d{6}", folder.name) and folder.parent.name == "runs"
    assert {"run.mcap", "metrics.json", "torque_deflection.png"} <= {p.name for p in folder.iterdir()}
    written = json.loads((folder / "metrics.json").read_text())
    metrics, units = written["metrics"], written["units"]
    for name, unit in (("rms_error_nm", "N·m"), ("stiffness_min_nm_per_deg", "N·m/°"),
                       ("stiffness_max_nm_per_deg", "N·m/°"), ("peak_torque_nm", "N·m")):
        assert isinstance(metrics.get(name), float), name
        assert units[name] == unit, name
    assert 0 < metrics["stiffness_min_nm_per_deg"] < metrics["stiffness_max_nm_per_deg"]


def test_readme_runs_export_writes_runs_metrics_calibrations_and_units(readme: Session) -> None:
    """`runs export --parquet export/   # runs, metrics, calibrations, units for pandas/DuckDB`."""
    import pandas as pd

    ran = readme.result(lambda c: c.block == "catalogue" and "export" in c.argv)
    assert ran.code == 0, ran.report()
    folder = readme.root / "export"
    tables = {name: pd.read_parquet(folder / f"{name}.parquet")
              for name in ("runs", "metrics", "calibrations", "units")}
    assert len(tables["runs"]) >= 23 and len(tables["metrics"]) > len(tables["runs"])
    assert {"SN-0042", "SN-0043"} <= set(tables["units"]["serial"])


def test_readme_plan_datasheet_writes_every_figure_and_a_calibration_that_loads(readme: Session) -> None:
    """`plan datasheet --unit SN-1 --config paper-high --out runs/sn1`: every step PASSes (the
    bench check does not apply on the simulator: no folder, the verdict still PASS),
    datasheet.json holds each run's metrics with units and intervals as its metrics.json says
    them, and calibration.toml is a parameter file of the unit: the measured k_t, friction, belt,
    cogging and thermal network where the model reads them, the simulated unit the same (k_t ×
    its scale unchanged). Run again, it is refused and writes nothing."""
    ran = readme.result(lambda c: c.argv[:3] == ("rrsea-bench", "plan", "datasheet"))
    assert ran.code == 0, ran.report()
    out = readme.root / ran.command.argv[ran.command.argv.index("--out") + 1]
    sheet = json.loads((out / "datasheet.json").read_text())
    assert sheet["unit"] == "SN-1" and sheet["outcome"] == "PASS"
    first, *runs = sheet["steps"]
    assert (first["protocol"], first["folder"], first["outcome"]) == ("check", "", "n/a")
    assert [s["folder"] for s in runs] == ["02-torque_constant", "03-drag", "04-backlash", "05-cogging",
                                           "06-quasi_static", "07-chirp_open_loop", "08-thermal"]
    drag = json.loads((out / "03-drag" / "metrics.json").read_text())
    figure = sheet["figures"]["drag.coulomb_nm"]
    assert figure["value"] == drag["metrics"]["coulomb_nm"]
    assert figure["ci95"] == drag["metrics"]["coulomb_ci95_nm"]
    assert figure["unit"] == "N·m" and figure["run"] == "03-drag"
    calibrated = load_params(out / "calibration.toml")
    nominal = load_params("paper-high")
    figures = {k: v["value"] for k, v in sheet["figures"].items()}
    assert calibrated.drive.torque_constant_nm_per_a == figures["torque_constant.torque_constant_nm_per_a"]

    def per_amp(p: ActuatorParams) -> float:
        return p.drive.torque_constant_nm_per_a * p.sim.plant.torque_constant_scale

    assert per_amp(calibrated) == pytest.approx(per_amp(nominal))
    assert calibrated.friction.coulomb_nm == figures["drag.coulomb_nm"]
    assert calibrated.belt.backlash_deg == figures["backlash.backlash_deg"]
    assert calibrated.drive.cogging_cycles_per_rev == figures["cogging.cogging_cycles_per_rev"]
    for name in ("winding_to_case_k_per_w", "case_to_ambient_k_per_w", "winding_capacity_j_per_k",
                 "case_capacity_j_per_k"):   # 15 minutes determine the whole network
        assert getattr(calibrated.thermal, name) == figures[f"thermal.{name}"], name
    assert calibrated.calibration["unit"] == "SN-1"
    again = forked_cli.run([*ran.command.argv[1:], "-q"], readme.root, readme.env, timeout=600)
    assert again.returncode == 2 and "the plan finished before" in again.stderr, again.stderr
    assert json.loads((out / "datasheet.json").read_text()) == sheet   # nothing written over


def test_readme_run_all_passes_and_its_summary_says_so(readme: Session) -> None:
    """`run all --out runs/suite   # every protocol × high/medium/low`: "`run all` and `sweep`
    PASS only when every run does, and list every run that did not" (issue 25: it must PASS)."""
    ran = readme.result(lambda c: c.argv[:3] == ("rrsea-bench", "run", "all"))
    summary = (readme.root / "runs" / "suite" / "summary.md").read_text()
    verdict = re.search(r"^Verdict: (\w+)(.*)$", summary, re.M)
    assert verdict is not None, summary[-2000:]
    assert (ran.code == 0) == (verdict.group(1) == "PASS"), ran.report()
    assert verdict.group(1) == "PASS", f"summary.md: {verdict.group(0)}"


# Claims that need a command of their own: short, on the README's own logs, in a folder apart.

@pytest.fixture(scope="module")
def fitted_on_sn0042(readme: Session) -> tuple[Path, subprocess.CompletedProcess[str]]:
    """`calib fit` of the lab day's quasi-static log of SN-0042 (its unit from the log)."""
    log = readme.folder(lambda c: c.block == "lab" and _is_run(c, "quasi_static")) / "run.mcap"
    out = readme.root / "claims" / "calib" / "sn0042.toml"
    out.parent.mkdir(parents=True)
    done = forked_cli.run(["calib", "fit", str(log), "-o", str(out)], readme.root, readme.env,
                          timeout=TIMEOUT_S)
    return out, done


def test_readme_calib_fit_writes_the_logs_unit_into_the_calibration_table(
        fitted_on_sn0042: tuple[Path, subprocess.CompletedProcess[str]]) -> None:
    """"`calib fit --unit` (default: the log's unit) writes the serial into the calibration's
    `[calibration]` table"."""
    out, done = fitted_on_sn0042
    assert done.returncode == 0, done.stderr
    assert tomllib.loads(out.read_text())["calibration"]["unit"] == "SN-0042"


@pytest.fixture(scope="module")
def run_on_another_units_calibration(readme: Session, fitted_on_sn0042: tuple[Path, Any]
                                     ) -> tuple[Path, subprocess.CompletedProcess[str]]:
    """Unit SN-0043 run on SN-0042's calibration, kept out of the catalogue (`--catalog none`)."""
    calibration, fitted = fitted_on_sn0042
    assert fitted.returncode == 0, fitted.stderr
    protocol = readme.root / "claims" / "tiny.toml"
    shutil.copy(ROOT / "tests" / "data" / "tiny_quasi_static.toml", protocol)
    out = readme.root / "claims" / "runs" / "sn0043"
    done = forked_cli.run(["run", str(protocol), "--config", str(calibration), "--unit", "SN-0043",
                           "--out", str(out), "--catalog", "none", "-q"], readme.root, readme.env,
                          timeout=TIMEOUT_S)
    return out, done


def test_readme_a_run_on_a_calibration_fitted_on_another_unit_says_so(
        run_on_another_units_calibration: tuple[Path, subprocess.CompletedProcess[str]]) -> None:
    """"… and a run whose calibration was fitted on another unit says so"."""
    _, done = run_on_another_units_calibration
    assert done.returncode == 0, done.stderr
    said = [line for line in done.stderr.splitlines() if "fitted on unit SN-0042" in line]
    assert len(said) == 1 and "SN-0043" in said[0], done.stderr


def test_readme_catalog_none_keeps_a_run_out_of_the_catalogue(
        readme: Session, run_on_another_units_calibration: tuple[Path, subprocess.CompletedProcess[str]]
        ) -> None:
    """"`--catalog none` keeps a run out of it": no catalogue beside its folder, nor in runs/."""
    out, done = run_on_another_units_calibration
    assert done.returncode == 0, done.stderr
    assert (out / "run.mcap").is_file()
    assert not (out.parent / "catalog.sqlite").exists()
    assert str((out / "run.mcap").resolve()) not in _catalogued(readme)


@pytest.mark.twin   # `rrsea-bench twin` as a process: no Twin in this code to mark it by
def test_readme_on_hw_the_station_defaults_to_the_bench_files_name(tmp_path: Path) -> None:
    """"(on `hw` the station defaults to the bench file's `name`)": a run against the twins
    (`rrsea-bench twin --write-bench twin.toml &`, as the README starts them) with no --station."""
    env = user_env(tmp_path)
    bench = tmp_path / "twin.toml"
    twin = subprocess.Popen([CLI, "twin", "--write-bench", str(bench)], cwd=tmp_path, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not bench.exists() and twin.poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
        assert bench.exists(), f"the twin wrote no bench file: {twin.poll()}"
        name = tomllib.loads(bench.read_text())["name"]
        out = tmp_path / "run"
        argv = [CLI, "run", str(ROOT / "tests" / "data" / "hw_short.toml"), "--backend", "hw", "--bench",
                str(bench), "--unit", "SN-0042", "--out", str(out), "--catalog", "none", "-q"]
        done = subprocess.run(argv, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=TIMEOUT_S)
    finally:
        twin.send_signal(signal.SIGINT)
        try:
            twin.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            twin.kill()
            twin.communicate()
    # A busy machine may hold the loop off past [timing] (FAIL, 1) or a watchdog (ABORTED, 3):
    # the record is written either way, and it is what this test is about.
    assert done.returncode in (0, 1, 3), done.stderr
    from rrsea_bench.log.reader import load_run

    assert load_run(out / "run.mcap").metadata["record"]["station"] == name
    assert json.loads((out / "metrics.json").read_text()).get("record", {}).get("station") == name
