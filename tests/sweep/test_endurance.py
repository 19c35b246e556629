"""Endurance (sweep/endurance.py, `rrsea-bench endurance`): on the simulator with its wear model on,
the figures drift as the wear's closed form says, the drift rule stops the run at the first
measurement past it, and a run stopped by Ctrl-C goes on with the remaining cycles only."""

from __future__ import annotations

import dataclasses
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rrsea_bench.config import to_toml
from rrsea_bench.errors import ConfigError
from rrsea_bench.log.reader import load_run
from rrsea_bench.model.params import ActuatorParams, file_table, load_params
from rrsea_bench.model.simulated import aged, same_unit, simulated_spring
from rrsea_bench.records.catalog import Catalog
from rrsea_bench.result import RunRecord
from rrsea_bench.sweep.endurance import load_endurance, run_endurance
from rrsea_bench.sweep.plan import load_plan
from tests.helpers import forked_cli

DATA = Path(__file__).resolve().parents[1] / "data"
SHORT = DATA / "endurance_short.toml"   # 200 cycles, measured every 40, a 5 % stiffness rule
CLI = str(Path(sys.executable).with_name("rrsea-bench"))
STIFFNESS, HYSTERESIS = 0.35, 2.0       # per 1000 cycles: −1.4 % and +8 % a block of 40
FIGURE = "tiny_quasi_static.mean_stiffness_nm_per_deg"


def wearing(stiffness: float = STIFFNESS, hysteresis: float = HYSTERESIS) -> ActuatorParams:
    p = load_params("medium")
    plant = dataclasses.replace(p.sim.plant, stiffness_wear_per_kcycle=stiffness,
                                hysteresis_wear_per_kcycle=hysteresis)
    return dataclasses.replace(p, sim=dataclasses.replace(p.sim, plant=plant))


def test_the_wear_model_is_off_by_default_and_linear_in_cycles() -> None:
    p = load_params("medium")
    assert simulated_spring(aged(p, 5000)) == simulated_spring(p)   # no wear unless asked for
    worn = simulated_spring(aged(wearing(), 1000))
    assert worn.stiffness_n_per_m == pytest.approx(simulated_spring(p).stiffness_n_per_m * (1 - STIFFNESS))
    assert worn.hysteresis_nm == pytest.approx(p.spring.hysteresis_nm * (1 + HYSTERESIS))
    # A calibration of the worn unit (same_unit: the fitted spring believed) is the unit as it is
    # now: its simulated spring stays the worn one, not worn again by the cycles it had done.
    believed = dataclasses.replace(p.spring, stiffness_n_per_m=0.9 * p.spring.stiffness_n_per_m)
    recalibrated = same_unit(aged(wearing(), 1000), believed)
    assert simulated_spring(recalibrated).stiffness_n_per_m == pytest.approx(worn.stiffness_n_per_m)


def test_the_drift_rule_stops_at_the_first_measurement_past_it(tmp_path: Path) -> None:
    """The spring softens 0.035 % a cycle: measured −1.4 % a block of 40 (within 0.3 points of
    the closed form), its hysteresis +8 % a block (within 2 points); the 5 % rule stops it at
    160 cycles, −5.6 %, of the 200."""
    result = run_endurance(load_endurance(SHORT), wearing(), "sim", tmp_path / "e",
                           record=RunRecord("SN-9"))
    assert result.outcome == "FAIL" and result.cycles_done == 160 and FIGURE in result.stopped
    cycles = [b.cycles for b in result.blocks]
    assert cycles == [0, 40, 80, 120, 160]
    for c, drift in zip(cycles, result.drift_pct(FIGURE), strict=True):
        assert drift == pytest.approx(-100 * STIFFNESS * c / 1000, abs=0.3), (c, drift)
    for c, drift in zip(cycles, result.drift_pct("tiny_quasi_static.hysteresis_nm"), strict=True):
        assert drift == pytest.approx(100 * HYSTERESIS * c / 1000, abs=2.0), (c, drift)
    state = json.loads((tmp_path / "e" / "endurance.json").read_text())
    assert state["cycles_done"] == 160 and state["outcome"] == "FAIL" and len(state["blocks"]) == 5
    assert (tmp_path / "e" / "endurance.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ConfigError, match="has ended"):
        run_endurance(load_endurance(SHORT), wearing(), "sim", tmp_path / "e", record=RunRecord("SN-9"))


def _load_cycles(out: Path, folder: str) -> int:
    log = load_run(out / folder / "run.mcap")
    assert log.end_reason == "completed", (folder, log.end_reason)
    return int(log.config["excitation"]["cycles"])


def test_after_ctrl_c_the_same_command_runs_only_the_remaining_cycles(tmp_path: Path) -> None:
    params = tmp_path / "worn.toml"
    params.write_text(to_toml(file_table(wearing(), "worn", "medium, wearing")))
    out = tmp_path / "e"
    argv = ["endurance", str(SHORT), "--unit", "SN-9", "--config", str(params), "--out", str(out), "-q"]
    first = subprocess.Popen([CLI, *argv], cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True)
    deadline = time.monotonic() + 300
    state = out / "endurance.json"
    while time.monotonic() < deadline and first.poll() is None:
        if state.exists() and len(json.loads(state.read_text())["blocks"]) >= 2:
            break
        time.sleep(0.05)
    first.send_signal(signal.SIGINT)   # a person's Ctrl-C, somewhere in the third block or later
    _, err = first.communicate(timeout=120)
    assert first.returncode == 3 and "remaining cycles" in err, err
    before = {b["cycles"]: b for b in json.loads(state.read_text())["blocks"]}
    kept = {f: (out / f / "metrics.json").read_bytes()
            for b in before.values() for f in b["folders"].values()}
    again = forked_cli.run(argv, tmp_path, timeout=300)
    assert again.returncode == 1, again.stderr
    assert f"{len(before)} measurement(s) taken from the earlier attempt" in again.stdout
    blocks = json.loads(state.read_text())["blocks"]
    assert [b["cycles"] for b in blocks] == [0, 40, 80, 120, 160]
    for b in blocks:
        if b["cycles"] in before:
            assert b == before[b["cycles"]]   # what the first attempt measured, as it was
    assert all((out / f / "metrics.json").read_bytes() == data for f, data in kept.items())
    # The loads that ran to their end: 160 cycles in all, none twice.
    assert sum(_load_cycles(out, b["folders"]["load"]) for b in blocks if "load" in b["folders"]) == 160
    # Every measurement is a run of the unit in the catalogue beside the folder: its trend is there.
    catalog = Catalog(tmp_path / "catalog.sqlite", create=False)
    try:
        entries = catalog.find(unit=["SN-9"], protocol=["tiny_quasi_static"])
        measured = {Path(e.path).parent.name for e in entries}
    finally:
        catalog.close()
    assert {b["folders"]["tiny_quasi_static"] for b in blocks} <= measured
    trend = forked_cli.run(["runs", "trend", "mean_stiffness_nm_per_deg", "--unit", "SN-9", "--catalog",
                            str(tmp_path / "catalog.sqlite"), "-o", str(tmp_path / "trend.png")], tmp_path)
    assert trend.returncode == 0, trend.stderr
    assert (tmp_path / "trend.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_bad_endurance_file_is_one_line_naming_the_file_and_key(tmp_path: Path) -> None:
    here = SHORT.read_text()
    for name in ("endurance_load_short.toml", "tiny_quasi_static.toml"):   # beside this file no more
        here = here.replace(f'"{name}"', f'"{DATA / name}"')

    def written(name: str, old: str, new: str) -> Path:
        assert old in here
        (tmp_path / name).write_text(here.replace(old, new))
        return tmp_path / name

    triangle = written("triangle.toml", f'load = "{DATA / "endurance_load_short.toml"}"',
                       f'load = "{DATA / "tiny_quasi_static.toml"}"')
    assert load_endurance(triangle).load.excitation.cycles == 40   # a triangle is a load profile too
    constant = written("constant.toml", f'load = "{DATA / "endurance_load_short.toml"}"',
                       'load = "phri_transparent"')
    with pytest.raises(ConfigError, match=r"constant\.toml: 'endurance.load' = 'phri_transparent' is a "
                                          "constant"):
        load_endurance(constant)
    unmeasured = written("unmeasured.toml", '"tiny_quasi_static.mean', '"quasi_static.mean')
    with pytest.raises(ConfigError, match="names no measure protocol"):
        load_endurance(unmeasured)
    typo = written("typo.toml", "mean_stiffness_nm_per_deg", "mean_stifness_nm_per_deg")
    with pytest.raises(ConfigError, match=r"reports no 'mean_stifness_nm_per_deg' \(did you mean "
                                          "'mean_stiffness"):
        load_endurance(typo)
    with pytest.raises(ConfigError, match="an endurance file, not a plan: `rrsea-bench endurance endurance`"):
        load_plan("endurance")
    assert load_endurance("endurance").blocks == 5
