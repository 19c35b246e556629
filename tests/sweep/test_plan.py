"""`plan`: a test plan's steps in order on one unit, what one measures fed to the next, one
verdict, resumed after Ctrl-C with only what is left, and the unit's datasheet and calibration."""

from __future__ import annotations

import dataclasses
import json
import signal
import subprocess
import time
from pathlib import Path

import pytest

from rrsea_bench.errors import ConfigError
from rrsea_bench.model.params import ActuatorParams, load_params
from rrsea_bench.records.datasheet import measured_params, write_datasheet
from rrsea_bench.result import RunRecord
from rrsea_bench.sweep.plan import load_plan, run_plan
from tests.helpers.readme import CLI

DATA = Path(__file__).parents[1] / "data"


def scaled_unit(scale: float) -> ActuatorParams:
    """A simulated unit making `scale` × its file's torque per ampere."""
    p = load_params("medium")
    plant = dataclasses.replace(p.sim.plant, torque_constant_scale=scale)
    return dataclasses.replace(p, sim=dataclasses.replace(p.sim, plant=plant))


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([CLI, *args], cwd=cwd, capture_output=True, text=True, timeout=600)


def test_a_thermal_network_is_taken_whole_and_only_where_the_run_determined_it() -> None:
    """calibration.toml's [thermal]: the four figures of one fit, each known to better than ±100 %;
    one that is not (a run short against the case's time constant) keeps the file's network."""
    params = load_params("high")
    figs = {f"thermal.{name}": {"value": value, "ci95": 0.1 * value, "run": "07-thermal"}
            for name, value in (("winding_to_case_k_per_w", 0.7), ("case_to_ambient_k_per_w", 1.9),
                                ("winding_capacity_j_per_k", 35.0), ("case_capacity_j_per_k", 500.0))}
    taken, used = measured_params(params, figs)
    assert (taken.thermal.winding_to_case_k_per_w, taken.thermal.case_capacity_j_per_k) == (0.7, 500.0)
    assert taken.thermal.winding_resistance_ohm == params.thermal.winding_resistance_ohm
    assert {k for k in used if k.startswith("thermal.")} == set(figs)
    figs["thermal.case_to_ambient_k_per_w"]["ci95"] = 3.0
    kept, used = measured_params(params, figs)
    assert kept.thermal == params.thermal and not any(k.startswith("thermal.") for k in used)


def test_the_measured_k_t_is_the_torque_per_ampere_of_the_steps_after_it(tmp_path: Path) -> None:
    """A unit making 0.8 × its file's torque per ampere: drag alone reads its friction 1/0.8 too
    high (torque = the file's k_t × current); in the plan, after the torque constant, it reads
    the unit's."""
    from rrsea_bench.protocol import load_protocol
    from rrsea_bench.runner import run_protocol

    unit = scaled_unit(0.8)
    alone = run_protocol(load_protocol(DATA / "hw_drag.toml"), unit, "sim", tmp_path / "alone", plots=False)
    result = run_plan(load_plan(DATA / "plan_short.toml"), unit, "sim", tmp_path / "plan",
                      record=RunRecord("SN-8"))
    assert result.outcome == "PASS"
    in_plan = json.loads((tmp_path / "plan" / "02-hw_drag" / "metrics.json").read_text())["metrics"]
    truth = unit.friction.coulomb_nm
    assert alone.metrics["coulomb_nm"] == pytest.approx(truth / 0.8, rel=0.03)
    assert in_plan["coulomb_nm"] == pytest.approx(truth, rel=0.03)


def test_a_step_that_fails_stops_the_plan_when_it_says_so(tmp_path: Path) -> None:
    result = run_plan(load_plan(DATA / "plan_failing.toml"), load_params("medium"), "sim", tmp_path / "p",
                      record=RunRecord("SN-2"))
    assert [s.outcome for s in result.steps] == ["FAIL", "not run"] and result.outcome == "FAIL"
    assert "torque_constant_ratio" in result.steps[0].reason
    assert not (tmp_path / "p" / "02-hw_drag").exists()
    written = write_datasheet(result, load_params("medium"))
    assert [p.name for p in written] == ["datasheet.json", "calibration.toml", "report.html"]
    # The datasheet's page: its verdict, each figure as datasheet.json holds it, the run linked.
    page = (tmp_path / "p" / "report.html").read_text()
    sheet = json.loads((tmp_path / "p" / "datasheet.json").read_text())
    assert 'id="verdict">FAIL<' in page and "not run" in page
    for name, figure in sheet["figures"].items():
        assert f"<td>{name}</td>" in page
        assert f"{figure['value']:.4g}" in page
    folder = result.steps[0].folder
    assert f'href="{folder}/report.html"' in page and (tmp_path / "p" / folder / "report.html").is_file()


def test_an_interrupted_plan_resumes_with_what_is_left(tmp_path: Path) -> None:
    """Ctrl-C during the second step: exit 3, the record says where it stopped, the aborted run's
    folder stays as it is; the same command then runs only what is left (the second step in a
    folder of its own) and the first step's run is not run again."""
    argv = [CLI, "plan", str(DATA / "plan_short.toml"), "--unit", "SN-3", "--out", "p", "-q",
            "--catalog", "none"]
    proc = subprocess.Popen(argv, cwd=tmp_path, text=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    give_up = time.monotonic() + 300
    while not (tmp_path / "p" / "02-hw_drag" / "run.mcap").exists():
        assert proc.poll() is None and time.monotonic() < give_up, proc.communicate()
        time.sleep(0.01)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    if proc.returncode == 0:
        pytest.skip("the plan finished before the signal landed")
    assert proc.returncode == 3 and "the same command resumes it" in err, err
    state = json.loads((tmp_path / "p" / "plan.json").read_text())
    assert [s["outcome"] for s in state["steps"]] == ["PASS", "ABORTED"]
    first = (tmp_path / "p" / "01-hw_torque_constant" / "run.mcap").stat().st_mtime_ns
    again = subprocess.run(argv, cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr
    assert "1 step(s) taken from the earlier attempt" in again.stdout
    state = json.loads((tmp_path / "p" / "plan.json").read_text())
    assert [(s["folder"], s["outcome"]) for s in state["steps"]] == [("01-hw_torque_constant", "PASS"),
                                                                     ("02-hw_drag.2", "PASS")]
    assert (tmp_path / "p" / "01-hw_torque_constant" / "run.mcap").stat().st_mtime_ns == first
    assert (tmp_path / "p" / "02-hw_drag" / "run.mcap").exists()   # the aborted run's log is kept


@pytest.mark.parametrize(("argv", "said"), [
    (["plan", "datasheet", "--out", "x"], "--unit: a plan measures one unit"),
    (["plan", "nosuch", "--unit", "A"], "unknown plan 'nosuch'"),
    (["plan", "bad.toml", "--unit", "A"], "step[1].protocol: unknown protocol 'nosuch'"),
    (["plan", "empty.toml", "--unit", "A"], "it has none"),
    (["plan", "datasheet", "--unit", "A", "--out", "full"], "is not empty and holds no plan's record"),
    (["plan", "datasheet", "--unit", "A", "--out", "full/notes.txt"], "is a file, not a folder"),
])
def test_bad_plan_input_is_one_line_and_exit_2(tmp_path: Path, argv: list[str], said: str) -> None:
    (tmp_path / "bad.toml").write_text('[[step]]\nprotocol = "nosuch"\n')
    (tmp_path / "empty.toml").write_text('name = "empty"\n')
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "notes.txt").write_text("mine\n")
    done = _cli(*argv, cwd=tmp_path)
    assert done.returncode == 2 and said in done.stderr and done.stderr.count("\n") == 1, done.stderr
    assert (tmp_path / "full" / "notes.txt").read_text() == "mine\n"


def test_a_plan_folder_resumes_only_its_own_plan_and_unit(tmp_path: Path) -> None:
    run_plan(load_plan(DATA / "plan_failing.toml"), load_params("medium"), "sim", tmp_path / "p",
             record=RunRecord("SN-4"))
    with pytest.raises(ConfigError, match="holds the record of plan 'failing' on unit 'SN-4'"):
        run_plan(load_plan(DATA / "plan_failing.toml"), load_params("medium"), "sim", tmp_path / "p",
                 record=RunRecord("SN-5"))
