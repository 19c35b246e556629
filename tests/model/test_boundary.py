"""The boundary of issue 14: plant knowledge the hardware also has lives in the actuator's
tables; [sim] holds only what exists in the simulator. Files and logs of the old layout
still load as the same actuator."""

from __future__ import annotations

import ast
import dataclasses
import logging
import math
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from rrsea_bench.analysis.analyses import analyze, params_from_log
from rrsea_bench.calibration.dynamics import DynamicsFit, dynamics_params
from rrsea_bench.calibration.spring import fit
from rrsea_bench.calibration.spring_data import data_from_log
from rrsea_bench.calibration.spring_report import write_calibration
from rrsea_bench.config import to_toml
from rrsea_bench.design.linear import LoopModel
from rrsea_bench.errors import ConfigError
from rrsea_bench.log.reader import load_run
from rrsea_bench.model.params import MOVED_KEYS, ActuatorParams, SimParams, apply_configuration, load_params

DATA = Path(__file__).parents[1] / "data"
OLD_FILE = DATA / "old_layout_params.toml"       # the prototype as it was before issue 14
OLD_LOG = DATA / "old_format_run.mcap"           # a quasi-static run recorded with that layout
PROTOTYPE = Path(load_params().source)
CORE = Path(__file__).parents[2] / "rrsea_bench"


def same_actuator(a: ActuatorParams, b: ActuatorParams) -> bool:
    """Equal in every field but where they were loaded from."""
    return dataclasses.replace(a, source="") == dataclasses.replace(b, source="")


def warnings_of(caplog: pytest.LogCaptureFixture) -> list[logging.LogRecord]:
    return [r for r in caplog.records if r.levelno >= logging.WARNING]


def test_an_old_layout_file_is_the_same_actuator_with_one_warning_naming_the_file_and_keys(
        caplog: pytest.LogCaptureFixture) -> None:
    old_text = tomllib.loads(OLD_FILE.read_text())
    assert set(MOVED_KEYS) == {f"sim.{k}" for k in old_text["sim"]} - {
        f"sim.{k}" for k in ("substeps", "torque_sensor_noise_nm", "current_noise_a", "plant", "fixtures")}
    with caplog.at_level(logging.WARNING):
        old = load_params(OLD_FILE)
    (record,) = warnings_of(caplog)
    message = record.getMessage()
    assert record.name == "rrsea_bench.model.params" and "\n" not in message
    assert message.startswith(str(OLD_FILE))
    for before, after in MOVED_KEYS.items():
        assert f"{before} → {after}" in message
    assert same_actuator(old, load_params())
    # ... and so the same plant for the simulator and the same loop for the tuner.
    assert (old.friction.coulomb_nm, old.drive.loop_delay_ticks, old.sensors.encoder_bits) == (0.12, 1, 17)
    assert LoopModel(old).damping == LoopModel(load_params()).damping


def test_the_shipped_file_is_in_the_new_layout_and_loads_without_a_warning(
        caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING):
        for name in ("high", "medium", "low"):
            load_params(name)
    assert warnings_of(caplog) == []
    sim = tomllib.loads(PROTOTYPE.read_text())["sim"]
    assert not {f"sim.{k}" for k in sim} & set(MOVED_KEYS)


def test_every_moved_key_keeps_its_reason_in_the_shipped_file() -> None:
    """What test_params checks of [sim], for what left it: each value says where it comes from."""
    moved = {tuple(new.split(".")) for new in MOVED_KEYS.values()}
    table, seen = "", set()
    for line in PROTOTYPE.read_text().splitlines():
        if line.startswith("["):
            table = line.strip("[]")
        elif "=" in line and not line.startswith("#"):
            key = line.split("=", 1)[0].strip()
            if (table, key) in moved or table in ("friction", "sensors", "drive.loops"):
                assert "#" in line and len(line.split("#", 1)[1].strip()) > 10, line
                seen.add((table.split(".")[0], "loops") if table == "drive.loops" else (table, key))
    assert moved <= seen


def test_sim_holds_only_what_exists_in_the_simulator() -> None:
    assert [f.name for f in dataclasses.fields(SimParams)] == [
        "substeps", "torque_sensor_noise_nm", "current_noise_a", "temperature_noise_c", "plant", "fixtures"]


@pytest.mark.parametrize(("old_line", "table", "new_key"), [
    ("coulomb_friction_nm = 0.2", "friction", "coulomb_nm"),
    ("loop_delay_samples = 2", "drive", "loop_delay_ticks"),
    ("drive = { position_kp_per_s = 1.0, velocity_kp_a_s_per_rad = 0.1, velocity_ki_a_per_rad = 1.0, "
     "max_velocity_rad_s = 1.0 }", "drive", "loops"),
])
def test_one_value_given_in_both_layouts_is_one_line_naming_the_file_and_both_keys(
        tmp_path: Path, old_line: str, table: str, new_key: str) -> None:
    path = tmp_path / "both.toml"
    path.write_text(PROTOTYPE.read_text().replace("[sim]\n", f"[sim]\n{old_line}\n", 1))
    old_key = f"sim.{old_line.split(' =')[0]}"
    with pytest.raises(ConfigError) as e:
        load_params(path)
    text = str(e.value)
    assert "\n" not in text and text.startswith(str(path))
    assert f"'{old_key}'" in text and f"'{table}.{new_key}'" in text


def test_an_old_log_reads_analyses_and_calibrates_into_a_new_layout_file(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    log = load_run(OLD_LOG)
    assert "loop_delay_samples" in log.config["params"]["sim"]      # it is the old layout
    recorded = params_from_log(log)
    # The same actuator but for the scheduled controller's table, which `tune` has designed
    # again since this log was recorded (a design output, not a layout question).
    high = load_params("high")
    high = dataclasses.replace(high, controller=dataclasses.replace(
        high.controller, scheduled=recorded.controller.scheduled))
    assert same_actuator(recorded, high)
    assert "loop_delay_samples" in log.config["params"]["sim"]      # the record itself untouched
    metrics = analyze(log).metrics
    assert metrics["samples"] == len(log.samples[log.samples.phase >= 1]) == 1000
    assert all(math.isfinite(v) for v in metrics.values())
    data = data_from_log(log)
    path, _ = write_calibration(fit(data, recorded.spring), recorded, data, tmp_path / "unit.toml")
    written = tomllib.loads(path.read_text())
    assert not {f"sim.{k}" for k in written["sim"]} & set(MOVED_KEYS)
    with caplog.at_level(logging.WARNING):
        calibrated = load_params(path)
    assert warnings_of(caplog) == []
    assert calibrated.friction == recorded.friction and calibrated.drive == recorded.drive


def test_a_file_written_from_an_old_layout_file_is_in_the_new_layout(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    base = apply_configuration(load_params(OLD_FILE), "high")   # its comments are the old layout's
    data = data_from_log(load_run(OLD_LOG))
    path, _ = write_calibration(fit(data, base.spring), base, data, tmp_path / "unit.toml")
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        rewritten = load_params(path)
    assert warnings_of(caplog) == []
    assert not {f"sim.{k}" for k in tomllib.loads(path.read_text())["sim"]} & set(MOVED_KEYS)
    for table in ("friction", "sensors", "drive"):
        assert getattr(rewritten, table) == getattr(base, table), table


def test_fit_dynamics_writes_friction_and_delay_into_the_actuators_tables(tmp_path: Path) -> None:
    base = load_params("high")
    values = {"inertia_kg_m2": 1.2e-3, "viscous_nms_per_rad": 0.05, "coulomb_nm": 0.3,
              "torque_constant_nm_per_a": 0.47, "delay_s": 2.2e-3}
    result = DynamicsFit(values, dict.fromkeys(values, 0.0), values, 0.01, 100)
    path = tmp_path / "dyn.toml"
    path.write_text(to_toml(dynamics_params(result, base, "chirp.mcap", "dyn")))
    written = load_params(path)
    assert written.friction.coulomb_nm == 0.3
    assert written.friction.viscous_nms_per_rad == pytest.approx(0.05)   # b_m is 0 in the prototype
    assert written.friction.unpowered_nm == base.friction.unpowered_nm   # not what a chirp shows
    assert written.drive.loop_delay_ticks == 2                           # 2.2 ticks, as the loop runs
    assert written.drive.torque_constant_nm_per_a == 0.47
    assert written.sim == base.sim
    long = DynamicsFit({**values, "delay_s": 0.02}, dict.fromkeys(values, 0.0), values, 0.01, 100)
    assert dynamics_params(long, base, "chirp.mcap", "dyn")["drive"]["loop_delay_ticks"] == 10  # its range


def test_the_core_reads_nothing_of_sim_but_where_it_builds_the_simulated_unit() -> None:
    """Only model/params.py (which reads the file) and model/simulated.py (the simulated unit's
    spring, same_unit, its age) may reach into [sim]."""
    readers = []
    for path in sorted(CORE.rglob("*.py")):
        if path.relative_to(CORE) in (Path("model/params.py"), Path("model/simulated.py")):
            continue
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Attribute) and node.attr == "sim":
                readers.append(f"{path.relative_to(CORE.parent)}:{node.lineno}")
    assert readers == []


def test_the_linear_model_takes_delay_and_friction_from_the_actuators_tables() -> None:
    p = load_params("high")
    slower = dataclasses.replace(p, drive=dataclasses.replace(p.drive, loop_delay_ticks=3),
                                 friction=dataclasses.replace(p.friction, viscous_nms_per_rad=0.5))
    model = LoopModel(slower)
    assert model.delay_ticks == 3
    assert model.damping == pytest.approx(0.5 + p.drive.belt_ratio**2 * p.drive.motor_damping_nms_per_rad)
    k = 1.0 / math.radians(1.0)   # 1 N·m/deg
    assert not math.isclose(LoopModel(p).poles(k)[0].real, model.poles(k)[0].real)


def test_the_calibration_plot_leaves_the_process_matplotlib_backend_alone(tmp_path: Path) -> None:
    """A library draws on its own canvas: whoever imported it keeps the backend they chose."""
    script = f"""
import matplotlib
from rrsea_bench.analysis.analyses import params_from_log
from rrsea_bench.calibration.spring import fit
from rrsea_bench.calibration.spring_data import data_from_log
from rrsea_bench.calibration.spring_report import plot_fit
from rrsea_bench.log.reader import load_run
log = load_run({str(OLD_LOG)!r})
data = data_from_log(log)
spring = params_from_log(log).spring
plot_fit(fit(data, spring), spring, data, __import__("pathlib").Path({str(tmp_path / "fit.png")!r}))
print(matplotlib.get_backend())
"""
    ran = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120,
                         env={**os.environ, "MPLBACKEND": "svg"})
    assert ran.returncode == 0, ran.stderr
    assert ran.stdout.strip() == "svg"
    assert (tmp_path / "fit.png").read_bytes().startswith(b"\x89PNG")
