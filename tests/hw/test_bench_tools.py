"""The bench utilities (`rrsea-bench bench check | monitor | zero | jog | stop | dump-config |
restore-config`) against the device twins: the CLI in this process over python-can's `virtual`
bus (CliRunner), and once as a user types it, in a process of its own over slcan.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import subprocess
import sys
import time
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner, Result

from rrsea_bench.cli.app import app
from rrsea_bench.devices import innfos, mit
from rrsea_bench.hw.bench import MotorBench, load_bench
from rrsea_bench.hw.innfos_motor import InnfosDriver
from rrsea_bench.hw.mit_motor import MitDriver
from rrsea_bench.log.reader import load_run
from rrsea_bench.model.params import load_params
from rrsea_bench.model.spring import SpringModel
from rrsea_bench.types import Command, DriveMode
from sim_backend.devices import FaultKind, Faults
from sim_backend.twin import Twin
from tests.helpers.cli import bench_cli
from tests.helpers.rrd import rrd_contents
from tests.helpers.twins import assert_every_tick_recorded, held_off

PARAMS = load_params("high")
CLI = str(Path(sys.executable).with_name("rrsea-bench"))


def one_error_line(result: Result) -> str:
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    return lines[0]


def never_enabled(twin: Twin) -> bool:
    if twin.motor == "innfos":
        return innfos.set_power(True) not in twin.drive.received
    return mit.ENTER_MOTOR_MODE not in twin.drive.received


def current_setpoints(received: list[bytes]) -> list[float]:
    return [innfos.decode_setpoint(f)[1] * 33.0 for f in received if f[0] == innfos.Cmd.SET_CURRENT]


# -- check ----------------------------------------------------------------------------------

# A device that answers, but late while the machine held the twin's thread off, is not what
# these tests are about: such a check is tried again (then skipped, saying so).
BUSY_WORDS = ("unanswered", "without a valid reply")


def check_on_twin(tmp_path: Path, motor: str = "innfos", faults: Faults | None = None,
                  twin_options: dict[str, Any] | None = None, **bench_changes: Any) -> tuple[Twin, Result]:
    for attempt in range(3):
        injected = dataclasses.replace(faults) if faults else None
        with Twin(PARAMS, motor=motor, faults=injected, **(twin_options or {})) as twin:
            bench = tmp_path / f"bench{attempt}.toml"
            twin.write_bench(bench, **{"start_timeout_s": 0.5, **bench_changes})
            result = bench_cli("check", "--bench", str(bench), "--json", "--window", "0.5")
        try:
            rows = json.loads(result.stdout)["devices"]
        except (json.JSONDecodeError, KeyError):
            return twin, result
        if not any(word in row["detail"] for row in rows for word in BUSY_WORDS if not row["passed"]):
            return twin, result
    pytest.skip(f"the machine held the twins off in three checks: {result.stdout[-300:]}")


@pytest.mark.parametrize("motor", ["innfos", "mit"])
def test_check_passes_a_healthy_bench_and_never_enables_the_drive(tmp_path: Path, motor: str) -> None:
    twin, result = check_on_twin(tmp_path, motor, twin_options={"mit_reply_dlc": 8} if motor == "mit" else {})
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["outcome"] == "PASS"
    devices = {row["name"].split(" (")[0]: row for row in report["devices"]}
    assert {f"motor '{motor}' id 1", "encoder 'inner'", "encoder 'outer'"} <= set(devices)
    sensor = next(r for r in report["devices"] if r["name"].startswith("torque sensor"))
    for row in (*devices.values(), sensor):
        assert row["passed"], row
    for name in (f"motor '{motor}' id 1", "encoder 'inner'", "encoder 'outer'"):
        row = devices[name]
        assert 0.0 < row["round_trip_median_ms"] <= row["round_trip_p99_ms"]
    identity = report["identity"]
    if motor == "innfos":
        assert identity["motor"]["serial"] == twin.drive.serial.hex().upper()
        assert identity["motor"]["current_max_a"] == 33.0 and identity["motor"]["powered"] is False
    else:
        assert identity["motor"]["reply_dlc"] == 8 and identity["motor"]["error_code"] == 0
    # The Net F/T twin streams at 1 kHz, fewer when the machine holds its thread off (it skips
    # rather than bursts, as a sensor's own clock would): a rate, measured, never above 1 kHz.
    assert 50.0 < identity["torque_sensor"]["sampling_rate_hz"] < 1100.0
    assert abs(report["at_rest"]["deflection_deg"]) < 0.1
    assert never_enabled(twin)


@pytest.mark.parametrize(("motor", "faults", "changes", "device", "message"), [
    ("innfos", Faults(FaultKind.DRIVE_FAULT, after_s=0.0), {}, "motor 'innfos' id 1",
     r"0x0004 \(LOCKED_ROTOR\)"),
    ("mit", Faults(FaultKind.DRIVE_FAULT, after_s=0.0), {}, "motor 'mit' id 1", r"error code 1"),
    ("innfos", None, {"motor.id": 7}, "motor 'innfos' id 7", r"no answer"),
    ("innfos", Faults(FaultKind.ENCODER_ERROR, after_s=0.0), {}, "encoder 'outer'", r"error bit set"),
    ("innfos", Faults(FaultKind.UDP_LOSS, after_s=0.0), {}, "torque sensor", r"no RDT records"),
    ("innfos", None, {"encoders.inner.offset_deg": 3.0}, "deflection at rest", r"-2\.96\d°"),
])
def test_check_fails_naming_the_device_and_never_enables_the_drive(
        tmp_path: Path, motor: str, faults: Faults | None, changes: dict[str, Any], device: str,
        message: str) -> None:
    options = {"mit_reply_dlc": 8} if motor == "mit" else {}
    twin, result = check_on_twin(tmp_path, motor, faults, options, **changes)
    assert result.exit_code == 2, result.output
    line = one_error_line(result)
    assert device in line
    assert re.search(message, line), line
    report = json.loads(result.stdout)
    assert report["outcome"] == "FAIL"
    failed = [r["name"] for r in report["devices"] if not r["passed"]]
    assert any(device in name for name in failed), failed
    # The other devices were still checked: one failure does not hide the rest.
    names = " ".join(r["name"] for r in report["devices"])
    assert all(d in names for d in ("motor '", "encoder 'inner'", "encoder 'outer'", "torque sensor"))
    assert never_enabled(twin)


@pytest.mark.parametrize("healthy", [True, False])
def test_a_plans_check_step_is_bench_check_and_a_failed_one_stops_the_plan(tmp_path: Path,
                                                                          healthy: bool) -> None:
    """`plan --backend hw`: a `check` step is `bench check` (every device, the drive never enabled),
    its report in 01-check/check.json, a PASS the plan's (exit 0); a locked-rotor drive fails it,
    which stops the plan before the run after it enables anything (that step: not run, exit 1)."""
    plan = tmp_path / "checked.toml"   # a run after the check in the failing case's plan only
    short = Path(__file__).parents[1] / "data" / "hw_short.toml"
    after = "" if healthy else f'[[step]]\nprotocol = "{short}"\n'
    plan.write_text(f'name = "checked"\n[[step]]\nprotocol = "check"\n\n{after}')
    faults = None if healthy else Faults(FaultKind.DRIVE_FAULT, after_s=0.0)
    with Twin(PARAMS, faults=faults) as twin:
        bench = tmp_path / "bench.toml"
        twin.write_bench(bench, start_timeout_s=0.5)
        result = CliRunner().invoke(app, ["plan", str(plan), "--unit", "SN-9", "--backend", "hw",
                                          "--bench", str(bench), "--out", str(tmp_path / "p"), "-q",
                                          "--catalog", "none"])
        enabled = not never_enabled(twin)
    state = json.loads((tmp_path / "p" / "plan.json").read_text())
    check, *run = state["steps"]
    report = json.loads((tmp_path / "p" / "01-check" / "check.json").read_text())
    if healthy:
        if check["outcome"] != "PASS" and any(word in check["reason"] for word in BUSY_WORDS):
            pytest.skip(f"the machine held the twin off: {check['reason']}")
        assert (check["outcome"], report["outcome"]) == ("PASS", "PASS"), check
        assert result.exit_code == 0 and not enabled, result.output
    else:
        assert result.exit_code == 1, result.output
        assert check["outcome"] == "FAIL" and "LOCKED_ROTOR" in check["reason"], check
        assert report["outcome"] == "FAIL"
        assert [(r["outcome"], r["folder"]) for r in run] == [("not run", "")] and not enabled


def test_check_of_a_missing_bench_file_is_one_line() -> None:
    result = bench_cli("check", "--bench", "/nonexistent/bench.toml")
    assert result.exit_code == 2
    assert "/nonexistent/bench.toml: no such file" in one_error_line(result)


# -- stop -----------------------------------------------------------------------------------


def _leave_enabled(twin: Twin, bench: Path) -> None:
    """What a program that crashed leaves behind: the drive on, holding a velocity."""
    settings: MotorBench = load_bench(bench).motor
    driver = InnfosDriver(settings, 0.44) if twin.motor == "innfos" else MitDriver(settings, 0.44)
    driver.open()
    try:
        driver.start(2.0)
        driver.enable()
        driver.command(Command(DriveMode.VELOCITY, velocity_rad_s=0.5))
        driver.request()
        driver.collect(time.perf_counter() + 2.0)   # answered after the twin took the command
    finally:
        driver.close()   # no disable: the bus simply goes away


@pytest.mark.parametrize("motor", ["innfos", "mit"])
def test_stop_turns_off_a_drive_a_program_left_enabled(tmp_path: Path, motor: str) -> None:
    with Twin(PARAMS, motor=motor) as twin:
        bench = tmp_path / "bench.toml"
        twin.write_bench(bench)
        _leave_enabled(twin, bench)
        if motor == "innfos":
            assert twin.drive.powered and twin.drive.mode == innfos.Mode.VELOCITY
        else:
            assert twin.drive.motor_mode
        before = len(twin.drive.received)
        result = bench_cli("stop", "--bench", str(bench))
        sent = twin.drive.received[before:]
        powered = twin.drive.powered if motor == "innfos" else twin.drive.motor_mode
    assert result.exit_code == 0, result.output
    assert not powered
    if motor == "innfos":
        assert "was powered on" in result.stdout
        # Current mode and zero current first, then power off.
        i_zero = sent.index(innfos.set_current(0.0, 33.0))
        assert sent.index(innfos.set_mode(innfos.Mode.CURRENT)) < i_zero < sent.index(innfos.set_power(False))
    else:
        commands = [f for f in sent if f not in (mit.ENTER_MOTOR_MODE, mit.EXIT_MOTOR_MODE)]
        assert commands and mit.decode_command(commands[-1])[4] == pytest.approx(0.0, abs=2 * 18.0 / 4095)
        assert sent[-1] == mit.EXIT_MOTOR_MODE and mit.ENTER_MOTOR_MODE not in sent


def test_stop_of_a_drive_in_fault_still_powers_it_off_and_says_why(tmp_path: Path) -> None:
    with Twin(PARAMS, faults=Faults(FaultKind.DRIVE_FAULT, after_s=0.0)) as twin:
        bench = tmp_path / "bench.toml"
        twin.write_bench(bench)
        _leave_enabled(twin, bench)
        result = bench_cli("stop", "--bench", str(bench))
        powered = twin.drive.powered
    assert result.exit_code == 0, result.output
    assert not powered and "LOCKED_ROTOR" in result.stdout


@pytest.mark.parametrize("motor", ["innfos", "mit"])
def test_stop_of_a_silent_drive_is_one_line_naming_it(tmp_path: Path, motor: str) -> None:
    with Twin(PARAMS, motor=motor, faults=Faults(FaultKind.MOTOR_SILENT, after_s=0.0)) as twin:
        bench = tmp_path / "bench.toml"
        twin.write_bench(bench, start_timeout_s=0.3)
        result = bench_cli("stop", "--bench", str(bench))
    assert result.exit_code == 2
    line = one_error_line(result)
    assert f"motor '{motor}' id 1" in line and "no answer" in line


# -- jog ------------------------------------------------------------------------------------


@dataclasses.dataclass
class Jog:
    twin: Twin
    result: Result
    mcap: Path
    ended: str


def jog_until_steady(tmp_path: Path, expected: str, *args: str, motor: str = "innfos",
                     faults: Faults | None = None, **bench_changes: Any) -> Jog:
    """`bench jog` on a twin, tried up to three times while it ends otherwise than `expected`
    (or before the injected fault acted) and its log shows the machine held the loop off;
    skipped, saying so, if that never stops."""
    busy_seen = ""
    for attempt in range(3):
        (folder := tmp_path / f"try{attempt}").mkdir(parents=True)
        injected = dataclasses.replace(faults) if faults else None
        with Twin(PARAMS, motor=motor, faults=injected) as twin:
            bench = folder / "bench.toml"
            twin.write_bench(bench, **bench_changes)
            mcap = folder / "jog.mcap"
            result = bench_cli("jog", "--bench", str(bench), "-o", str(mcap), *args)
        ended = (load_run(mcap).end_reason or "") if mcap.exists() else result.stderr
        acted = injected is None or not math.isnan(injected.hit_at_s)
        busy = held_off(mcap) if mcap.exists() else ""
        if (expected in ended and acted) or not busy:
            return Jog(twin, result, mcap, ended)
        busy_seen = busy_seen or busy
    pytest.skip(f"the machine held the loop off in three tries ({busy_seen}); the last ended: {ended}")


@pytest.mark.parametrize("motor", ["innfos", "mit"])
def test_jog_by_degrees_moves_the_plate_there_and_back_recorded(tmp_path: Path, motor: str) -> None:
    jog = jog_until_steady(tmp_path, "completed", "--by", "4", motor=motor)
    assert jog.result.exit_code == 0, jog.result.output
    log = load_run(jog.mcap)
    assert log.end_reason == "completed"
    s = log.samples
    start = math.degrees(s["inner_angle_rad"].iloc[0])
    hold = s[s["phase"] == 1]
    assert hold["tick"].iloc[-1] - hold["tick"].iloc[0] >= 450   # --hold 0.5 s (ticks may be skipped)
    # The drive's own position loop against the locked output's spring: within 0.3°.
    assert math.degrees(hold["inner_angle_rad"].iloc[-1]) == pytest.approx(start + 4.0, abs=0.3)
    assert (s["command_mode"] == int(DriveMode.POSITION)).all()
    # Ramped in: the commanded position starts where the motor was, moving smoothly (no step).
    # Per tick (a loop held off skips ticks, and the setpoint moves on with time): at most the
    # default peak speed of 10 °/s at the plate, with 10 % to spare.
    per_tick = np.abs(np.diff(s["position_command_rad"].to_numpy())) / np.diff(s["tick"].to_numpy())
    assert per_tick.max() < 1.1 * math.radians(10.0) * PARAMS.drive.belt_ratio * 1e-3
    assert s["position_command_rad"].iloc[0] == pytest.approx(s["motor_angle_rad"].iloc[0], abs=1e-4)
    assert math.degrees(s["inner_angle_rad"].iloc[-1]) == pytest.approx(start, abs=0.3)   # and back
    end = log.event("end")
    assert end is not None and end["last_command"]["current_a"] == 0.0
    received = jog.twin.drive.received
    if motor == "innfos":
        assert current_setpoints(received)[-1] == 0.0 and received[-1] == innfos.set_power(False)
    else:
        assert received[-1] == mit.EXIT_MOTOR_MODE


def _torque_mismatch(s: Any) -> str:
    """How the hold phase of a 2 N·m jog misses, '' if it does not: the last 0.3 s of the hold
    within 0.15 N·m, by the sensor and by the model."""
    hold = s[s["phase"] == 1]
    settled = hold[hold["t_s"] > hold["t_s"].iloc[0] + 0.3]
    wrong = [f"{name} {settled[name].mean():.3f} N·m" for name in ("tau_sensor_nm", "tau_model_nm")
             if abs(settled[name].mean() - 2.0) > 0.15]
    return ", ".join(wrong)


@pytest.mark.parametrize("motor", ["innfos", "mit"])
def test_jog_torque_holds_it_then_ramps_out(tmp_path: Path, motor: str) -> None:
    """A loop the machine held off tracks worse: such a jog is tried again, then skipped."""
    for attempt in range(3):
        jog = jog_until_steady(tmp_path / f"attempt{attempt}", "completed", "--torque", "2", "--for", "0.6",
                               motor=motor)
        assert jog.result.exit_code == 0, jog.result.output
        s = load_run(jog.mcap).samples
        wrong = _torque_mismatch(s)
        busy = held_off(jog.mcap) if wrong else ""
        if not busy:
            break
    else:
        pytest.skip(f"the machine held the loop off in three jogs ({busy}): {wrong}")
    assert not wrong, wrong
    # A spring the drive's friction holds deflected past the start-up check's bound is said (the
    # next start-up refused it, saying only that something loads the actuator).
    left = abs(math.degrees(s["deflection_rad"].to_numpy()[-1])) > 1.0
    assert ("the spring is left deflected" in jog.result.output) == left, jog.result.output
    setpoint = s["setpoint"].to_numpy()
    phase = s["phase"].to_numpy()
    ramp_in, ramp_out = setpoint[phase == 0], setpoint[phase == 2]
    assert (np.diff(ramp_in) > 0).all() and 0.0 < ramp_in[0] < ramp_in[-1] <= 2.0
    assert (setpoint[phase == 1] == 2.0).all()
    assert (np.diff(ramp_out) < 0).all() and 0.0 <= ramp_out[-1] < 2.0 and setpoint[-1] == 0.0


@pytest.mark.parametrize("motor", ["innfos", "mit"])
def test_a_fault_mid_jog_is_a_safe_stop_and_exit_3(tmp_path: Path, motor: str) -> None:
    jog = jog_until_steady(tmp_path, f"motor '{motor}'", "--torque", "2", "--for", "2", motor=motor,
                           faults=Faults(FaultKind.CAN_DROP, after_s=0.4))
    assert jog.result.exit_code == 3, jog.result.output
    line = one_error_line(jog.result)
    assert "jog aborted" in line and f"motor '{motor}'" in line and "TIMEOUT" in line
    assert str(jog.mcap) in line
    assert f"motor '{motor}'" in jog.ended
    received = jog.twin.drive.received
    if motor == "innfos":
        assert current_setpoints(received)[-1] == 0.0 and received[-1] == innfos.set_power(False)
    else:
        commands = [f for f in received if f not in (mit.ENTER_MOTOR_MODE, mit.EXIT_MOTOR_MODE)]
        assert abs(mit.decode_command(commands[-1])[4]) <= 2 * 18.0 / 4095
        assert received[-1] == mit.EXIT_MOTOR_MODE
    log = load_run(jog.mcap)
    # What came before the fault is in the log: every tick but those the loop skipped.
    assert_every_tick_recorded(log)
    assert log.samples["tick"].iloc[-1] >= 350


@pytest.mark.parametrize(("args", "faults", "message"), [
    (("--torque", "2"), Faults(FaultKind.DRIVE_FAULT, after_s=0.0), "LOCKED_ROTOR"),
    (("--by", "45"), None, "more than a jog"),
    (("--torque", "900"), None, "beyond the bench's limits.torque_nm"),
    # 30 N·m is inside limits.torque_nm, but needs 34.1 A: beyond the twin's Current_Max of 33 A,
    # which the drive (not our clamp of 35 A) would have cut the command to.
    (("--torque", "30"), None, "needs 34.1 A at the drive, beyond its 33 A"),
    (("--by", "2", "--torque", "1"), None, "exactly one of"),
    (("--by", "nan"), None, "not a finite number"),
])
def test_jog_never_enables_a_drive_that_failed_its_check_or_a_request_out_of_bounds(
        tmp_path: Path, args: tuple[str, ...], faults: Faults | None, message: str) -> None:
    with Twin(PARAMS, faults=faults) as twin:
        bench = tmp_path / "bench.toml"
        twin.write_bench(bench)
        result = bench_cli("jog", "--bench", str(bench), "-o", str(tmp_path / "jog.mcap"), *args)
        assert never_enabled(twin)
    assert result.exit_code == 2, result.output
    assert message in one_error_line(result)


# -- zero -----------------------------------------------------------------------------------


@pytest.mark.parametrize("motor", ["innfos", "mit"])
def test_zero_writes_the_offsets_keeping_comments_and_the_old_values(tmp_path: Path, motor: str) -> None:
    with Twin(PARAMS, motor=motor) as twin:
        bench = tmp_path / "bench.toml"
        # Patient encoder watchdogs: the checks around `zero` count replies later than timeout_ms
        # as missing, and a busy machine (two suites at once seen) holds the twins off for hundreds of ms.
        twin.write_bench(bench, **{"encoders.inner.offset_deg": 1.5, "encoders.outer.offset_deg": -0.7,
                                   "motor.angle_offset_rad": 0.25, "encoders.inner.timeout_ms": 1000.0,
                                   "encoders.outer.timeout_ms": 1000.0})
        bench.write_text(bench.read_text().replace("[limits]", "# our bench, room 2\n[limits]", 1)
                         .replace("offset_deg = 1.5", "offset_deg = 1.5  # set by hand", 1))
        old_text = bench.read_text()
        before = bench_cli("check", "--bench", str(bench))
        result = bench_cli("zero", "--bench", str(bench))
        after = bench_cli("check", "--bench", str(bench), "--json")
    assert before.exit_code == 2 and "deflection at rest" in one_error_line(before)
    assert result.exit_code == 0, result.output
    text = bench.read_text()
    assert "# our bench, room 2" in text and text.startswith("# Bench file for the device twins")
    assert "was 1.5" in text and "was -0.7" in text and "was 0.25" in text
    assert "# set by hand; bench zero" in text   # the key's own comment stays
    (backup,) = tmp_path.glob("bench.toml.before-zero-*")
    assert backup.read_text() == old_text
    new = load_bench(bench)
    # The twin's plates read 0.04° and 0.00° raw at rest; its motor sits at 0.3 rad.
    assert new.encoders.inner.offset_deg == pytest.approx(0.04, abs=0.01)
    assert new.encoders.outer.offset_deg == pytest.approx(0.0, abs=0.01)
    assert new.motor.angle_offset_rad == pytest.approx(0.3, abs=0.002)
    assert after.exit_code == 0, after.output
    at_rest = json.loads(after.stdout)["at_rest"]
    assert abs(at_rest["inner_deg"]) < 0.01 and abs(at_rest["outer_deg"]) < 0.01
    assert abs(at_rest["motor_vs_inner_deg"]) < 0.05
    offset = re.search(r"torque sensor: read ([-+.\d]+) N·m at rest; biased", result.stdout)
    assert offset is not None and float(offset.group(1)) == pytest.approx(0.35, abs=0.01)  # the twin's
    assert "read +0.3" in text   # and the bench file says so beside the sensor


def test_zero_refuses_when_the_actuator_moves_and_writes_nothing(tmp_path: Path) -> None:
    moving = {"motion_amplitude_deg": 10.0, "motion_frequency_hz": 1.0, "fade_in_s": 0.01}
    with Twin(PARAMS, fixture="handle", fixture_options=moving, person_waits=False) as twin:
        bench = tmp_path / "bench.toml"
        twin.write_bench(bench)
        old = bench.read_bytes()
        result = bench_cli("zero", "--bench", str(bench))
        assert never_enabled(twin)
    assert result.exit_code == 2
    assert "not at rest" in one_error_line(result) and "outer plate moved" in result.stderr
    assert bench.read_bytes() == old and not list(tmp_path.glob("*.before-zero-*"))


# -- monitor --------------------------------------------------------------------------------


@pytest.mark.parametrize("motor", ["innfos", "mit"])
def test_monitor_records_the_bench_with_the_drive_disabled(tmp_path: Path, motor: str) -> None:
    moving = {"motion_amplitude_deg": 5.0, "motion_frequency_hz": 2.0, "fade_in_s": 0.01}
    with Twin(PARAMS, motor=motor, fixture="handle", fixture_options=moving, person_waits=False) as twin:
        bench = tmp_path / "bench.toml"
        twin.write_bench(bench)
        mcap = tmp_path / "monitor.mcap"
        result = bench_cli("monitor", "--bench", str(bench), "--seconds", "0.6", "--rate", "100",
                           "--record", str(mcap), "--plain")
        assert never_enabled(twin)
    assert result.exit_code == 0, result.output
    log = load_run(mcap)
    s = log.samples
    assert log.end_reason == "completed" and len(s) >= 5
    assert f"{len(s)} readings" in result.stdout
    assert (s["command_mode"] == 0).all()
    assert np.ptp(np.degrees(s["outer_angle_rad"])) > 0.5   # the person moved the handle
    model = SpringModel.from_params(PARAMS.spring)
    expected = [model.torque_at(b) for b in s["deflection_rad"]]
    assert s["tau_model_nm"].to_numpy() == pytest.approx(expected, abs=1e-9)
    assert result.stdout.count(" N·m ") >= len(s)   # a line per reading
    # Not a protocol's run: said so ("no analysis named None" before).
    analyzed = CliRunner().invoke(app, ["analyze", str(mcap), "--out", str(tmp_path / "A")])
    assert analyzed.exit_code == 2, analyzed.output
    assert "the log of `bench monitor`, not of a protocol's run" in analyzed.output


def test_monitor_waits_for_a_silent_drive_no_longer_than_the_bench_files_timeout(tmp_path: Path) -> None:
    """A drive that stops answering holds each reading up by its watchdog's timeout_ms, and no
    more: the monitor goes on at about one reading per timeout, each saying the drive is silent.
    The bound is a minimum over the readings, which a loaded machine only makes longer, not
    shorter. Planted: hw/monitor.py, `motor.collect(now + timeout_ms * 1e-2)` (milliseconds taken
    for centiseconds): a reading every 200 ms instead of every 20."""
    from rrsea_bench.hw.monitor import monitor

    with Twin(PARAMS) as twin:
        bench = tmp_path / "bench.toml"
        twin.write_bench(bench, **{"motor.timeout_ms": 20.0})
        seen: list[tuple[float, str]] = []

        def on_reading(reading: Any) -> None:
            if not seen:   # silent from the second reading on
                twin.faults.kind, twin.faults.after_s = FaultKind.CAN_DROP, 0.0
            seen.append((time.perf_counter(), reading.drive))

        monitor(bench, PARAMS, on_reading, seconds=1.0, rate_hz=100.0)
    silent = seen[1:]
    assert len(silent) >= 5
    assert min(np.diff([t for t, _ in silent])) < 0.1    # 20 ms a reading, however loaded
    assert all("no reply for" in drive for _, drive in silent[1:]), silent[-1][1]


def test_monitor_feeds_the_rerun_dashboard(tmp_path: Path) -> None:
    with Twin(PARAMS) as twin:
        bench = tmp_path / "bench.toml"
        twin.write_bench(bench)
        rrd = tmp_path / "monitor.rrd"
        result = bench_cli("monitor", "--bench", str(bench), "--seconds", "0.5", "--rerun", "save",
                           "--rerun-file", str(rrd), "--plain")
    assert result.exit_code == 0, result.output
    readings = re.search(r"(\d+) readings", result.stdout)
    assert readings is not None and int(readings.group(1)) >= 5
    timed, _, blueprints = rrd_contents(rrd)
    assert blueprints >= 1 and timed["/deflection/deg"] == int(readings.group(1))   # every reading


def test_monitor_of_a_silent_encoder_is_one_line(tmp_path: Path) -> None:
    with Twin(PARAMS) as twin:
        bench = tmp_path / "bench.toml"
        twin.write_bench(bench, **{"encoders.inner.port": str(tmp_path / "ttyNONE")})
        result = bench_cli("monitor", "--bench", str(bench), "--seconds", "0.2")
    assert result.exit_code == 2
    assert "encoder 'inner'" in one_error_line(result) and "cannot open" in result.stderr


# -- the drive's settings -------------------------------------------------------------------


def test_dump_and_restore_config_round_trip_through_the_drive(tmp_path: Path) -> None:
    with Twin(PARAMS) as twin:
        bench = tmp_path / "bench.toml"
        twin.write_bench(bench)
        dump = tmp_path / "drive.toml"
        result = bench_cli("dump-config", "--bench", str(bench), "-o", str(dump))
        assert result.exit_code == 0, result.output
        table = tomllib.loads(dump.read_text())
        assert table["drive"]["serial"] == "1A2B3C4D" and table["drive"]["current_max_a"] == 33.0
        for name, value in twin.drive.parameters.items():
            quantum = innfos.quantum(innfos.PARAMS[name], 33.0)
            assert table["parameters"][name] == pytest.approx(value, abs=quantum)
        edited = (dump.read_text().replace("current_limit_a = ", "current_limit_a = 20.0 #", 1)
                  .replace("position_loop_p = ", "position_loop_p = 9.5 #", 1))
        dump.write_text(edited)
        restored = bench_cli("restore-config", "--bench", str(bench), str(dump), "--save")
        parameters, saved = dict(twin.drive.parameters), twin.drive.saved
        again = bench_cli("restore-config", "--bench", str(bench), str(dump))
    assert restored.exit_code == 0, restored.output
    assert "2 written" in restored.stdout and "saved in the drive" in restored.stdout
    quantum = innfos.quantum(innfos.PARAMS["current_limit_a"], 33.0)
    assert parameters["current_limit_a"] == pytest.approx(20.0, abs=quantum)
    assert parameters["position_loop_p"] == pytest.approx(9.5, abs=1e-6) and saved
    assert again.exit_code == 0 and "0 written" in again.stdout


@pytest.mark.parametrize(("edit", "message"), [
    (("[parameters]", "[parameters]\nbrake_gain = 3.0"), "unknown key 'parameters.brake_gain'"),
    (('serial = "1A2B3C4D"', 'serial = "00000001"'), "read from drive serial 00000001"),
    (("current_max_a = 33.0", "current_max_a = 40.0"), "Current_Max 40.0 A"),
    (("motor_protect_temperature_c = ", "motor_protect_temperature_c = 200.0 #"),
     "'parameters.motor_protect_temperature_c' = 200 is beyond what the drive's encoding carries"),
    # Within the encoding (±Current_Max·2^7), but not a current the drive or the bench allows.
    (("current_limit_a = ", "current_limit_a = -30.0 #"),
     "'parameters.current_limit_a' = -30 is outside 0 to 33"),
    (("current_limit_a = ", "current_limit_a = 35.0 #"),
     "'parameters.current_limit_a' = 35 is outside 0 to 33"),
    (("velocity_limit_rpm = ", "velocity_limit_rpm = -100.0 #"),
     "'parameters.velocity_limit_rpm' = -100 is outside"),
    # Above the bench's limits.velocity_rad_s (120 rad/s, 1146 rpm at the motor).
    (("velocity_limit_rpm = ", "velocity_limit_rpm = 100000.0 #"),
     "'parameters.velocity_limit_rpm' = 100000 is outside 0 to 1146"),
    # Each within the encoding, but wrong together or of the wrong sign: the drive would take it.
    (("position_limit_low_rev = ", "position_limit_low_rev = 100.0 #"),
     "'parameters.position_limit_low_rev' = 100 is not below 'parameters.position_limit_high_rev' = 64"),
    (("velocity_loop_output_high = ", "velocity_loop_output_high = -50.0 #"),
     "'parameters.velocity_loop_output_low'"),
    (("motor_recover_temperature_c = ", "motor_recover_temperature_c = 120.0 #"),
     "'parameters.motor_recover_temperature_c' = 120 is not below 'parameters.motor_protect_temperature_c'"),
    (("current_filter_bandwidth = ", "current_filter_bandwidth = -1.0 #"),
     "'parameters.current_filter_bandwidth' = -1 is not positive"),
    (("position_loop_i = ", "position_loop_i = -2.0 #"), "'parameters.position_loop_i' = -2 is negative"),
])
def test_restore_config_refuses_a_file_for_another_drive_or_with_unknown_keys(
        tmp_path: Path, edit: tuple[str, str], message: str) -> None:
    with Twin(PARAMS) as twin:
        bench = tmp_path / "bench.toml"
        twin.write_bench(bench)
        dump = tmp_path / "drive.toml"
        assert bench_cli("dump-config", "--bench", str(bench), "-o", str(dump)).exit_code == 0
        # The refused edit, and a change that would be written if the file were taken.
        dump.write_text(dump.read_text().replace(*edit, 1)
                        .replace("position_loop_p = ", "position_loop_p = 1.0 #", 1))
        before = dict(twin.drive.parameters)
        result = bench_cli("restore-config", "--bench", str(bench), str(dump))
        after = dict(twin.drive.parameters)
    assert result.exit_code == 2
    assert message in one_error_line(result) and str(dump) in result.stderr
    assert after == before   # nothing written


def test_restore_config_refuses_a_drive_that_is_on(tmp_path: Path) -> None:
    with Twin(PARAMS) as twin:
        bench = tmp_path / "bench.toml"
        twin.write_bench(bench)
        dump = tmp_path / "drive.toml"
        assert bench_cli("dump-config", "--bench", str(bench), "-o", str(dump)).exit_code == 0
        _leave_enabled(twin, bench)
        result = bench_cli("restore-config", "--bench", str(bench), str(dump))
    assert result.exit_code == 2 and "powered on" in one_error_line(result)


def test_dump_config_of_an_mit_drive_says_there_is_none_over_can(tmp_path: Path) -> None:
    with Twin(PARAMS, motor="mit") as twin:
        bench = tmp_path / "bench.toml"
        twin.write_bench(bench)
        result = bench_cli("dump-config", "--bench", str(bench), "-o", str(tmp_path / "drive.toml"))
        assert twin.drive.received == []   # nothing asked of the drive
    assert result.exit_code == 2
    assert "MIT protocol has no parameter access over CAN" in one_error_line(result)
    assert not (tmp_path / "drive.toml").exists()


def _sdk_write_3(cmd: int, value: float, current_max_a: float = 33.0) -> bytes:
    """SCA_Write_3 as the vendor's C builds it: float32 arithmetic, truncated to int32."""
    x = np.float32(value)
    if cmd == innfos.PARAMS["current_limit_a"].write:
        x = x / np.float32(current_max_a)
    elif cmd == innfos.PARAMS["velocity_limit_rpm"].write:
        x = x / np.float32(6000.0)
    temp = int(np.float32(x * np.float32(16777216.0)))   # C's float → int32 truncates
    return bytes([cmd]) + temp.to_bytes(4, "big", signed=True)


@pytest.mark.parametrize(("name", "value"), [("current_loop_p", 0.35), ("position_limit_low_rev", -12.25),
                                             ("current_limit_a", 20.0), ("velocity_limit_rpm", 2500.0)])
def test_parameter_frames_match_the_vendor_sdk(name: str, value: float) -> None:
    param = innfos.PARAMS[name]
    sdk = _sdk_write_3(param.write, value)
    ours = innfos.encode_param_write(param, value, 33.0)
    assert ours[0] == sdk[0] and len(ours) == len(sdk) == 5
    raw_ours, raw_sdk = (int.from_bytes(f[1:], "big", signed=True) for f in (ours, sdk))
    assert abs(raw_ours - raw_sdk) <= 1   # rounding where the SDK's C truncates
    # What the SDK sends, the twin (and the drive) reads as the value; R3dataProcess reads ours so.
    quantum = innfos.quantum(param, 33.0)
    assert innfos.decode_param_value(param, sdk, 33.0) == pytest.approx(value, abs=2 * quantum)
    with pytest.raises(ValueError, match="not finite"):
        innfos.encode_param_write(param, math.nan, 33.0)


# -- the installed command against a twin in another process's reach (slcan) -----------------


def test_check_and_stop_as_a_user_types_them_over_slcan(tmp_path: Path) -> None:
    with Twin(PARAMS, transport="slcan") as twin:
        bench = tmp_path / "bench.toml"
        twin.write_bench(bench)
        _leave_enabled(twin, bench)
        check = subprocess.run([CLI, "bench", "check", "--bench", str(bench)], capture_output=True, text=True,
                               timeout=120)
        stop = subprocess.run([CLI, "bench", "stop", "--bench", str(bench)], capture_output=True, text=True,
                              timeout=120)
        powered = twin.drive.powered
    # A drive left on fails the check (one line, exit 2), which enables nothing; stop turns it off.
    assert check.returncode == 2 and "bench stop" in check.stderr and check.stderr.count("\n") == 1
    assert "FAIL" in check.stdout and "PASS" in check.stdout   # the other devices' rows
    assert stop.returncode == 0, stop.stderr
    assert not powered and "was powered on" in stop.stdout
