"""The hardware backend against device twins: bench files, start-up checks, faults, safe stops.

The twins run in this process over python-can's `virtual` interface; one test reaches a twin
over `slcan` on a pseudo-terminal, the way a separate process does.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import serial

from rrsea_bench.backend.base import create_backend
from rrsea_bench.devices import innfos, mit
from rrsea_bench.errors import (
    BackendConfigError,
    BackendError,
    BenchError,
    ConfigError,
    DeviceOpenError,
    DeviceOperationError,
    DeviceTimeout,
    RunAborted,
    StartUpCheckError,
)
from rrsea_bench.hw.backend import HardwareBackend
from rrsea_bench.hw.bench import load_bench
from rrsea_bench.log.reader import load_run
from rrsea_bench.model.params import ActuatorParams, load_params, with_controller
from rrsea_bench.protocol import load_protocol
from rrsea_bench.runner import backend_options, run_protocol
from rrsea_bench.types import Fault
from sim_backend.devices import FaultKind, Faults
from sim_backend.twin import Twin
from tests.helpers.twins import (
    HW_SHORT,
    LENIENT_TIMING,
    PEER_QUASI_STATIC,
    TwinRun,
    assert_every_tick_recorded,
    current_setpoints,
    held_off,
    run_on_twin,
    run_until_judged,
)

DATA = Path(__file__).resolve().parents[1] / "data"
PEER_SINE_TRACKING = DATA / "peer_sine_tracking.toml"  # sine_tracking's 10 N·m for 6 s
PARAMS = load_params("high")


# -- the bench file ------------------------------------------------------------------------------


def test_twin_bench_file_round_trips(tmp_path: Path) -> None:
    with Twin(PARAMS) as twin:
        written = twin.write_bench(tmp_path / "bench.toml")
    path = tmp_path / "bench.toml"
    assert load_bench(path) == dataclasses.replace(written, source=str(path))


@pytest.mark.parametrize(("edit", "message"), [
    (('protocol = "innfos"', 'protocol = "canopen"'), r"'motor.protocol' = 'canopen' is not one of: innfos"),
    (('ramp_s = 0.1', 'ramp_s = "slow"'), r"'motor.ramp_s' must be a number"),
    (("[limits]", "[limits]\nbrake = true"), r"unknown key 'limits.brake'"),
    (("baudrate = 1000000", "baudrate = 12"), r"'encoders.inner.baudrate' = 12 is out of range"),
    # A range of zero width divided by zero in every MIT frame (exit 4); a negative one swapped signs.
    (("t_max_nm = 18.0", "t_max_nm = 0.0"), r"'motor.mit.limits.t_max_nm' = 0.0 is out of range"),
    (("v_max_rad_s = 50.0", "v_max_rad_s = -50.0"),
     r"'motor.mit.limits.v_max_rad_s' = -50.0 is out of range"),
    # A gain beyond the drive's range was sent as the range's end.
    (("kp_max = 500.0", "kp_max = 100.0"),
     r"'motor.mit.position_kp_nm_per_rad' = 200 is beyond the drive's 'motor.mit.limits.kp_max' = 100"),
])
def test_bench_file_errors_name_the_file_and_field(tmp_path: Path, edit: tuple[str, str],
                                                   message: str) -> None:
    with Twin(PARAMS) as twin:
        path = tmp_path / "bench.toml"
        twin.write_bench(path)
    path.write_text(path.read_text().replace(*edit, 1))
    with pytest.raises(ConfigError, match=message) as e:
        load_bench(path)
    assert str(path) in str(e.value) and "\n" not in str(e.value)


def test_hw_backend_without_a_bench_file_says_how_to_get_one() -> None:
    with pytest.raises(BackendError, match="--bench FILE"):
        create_backend("hw", backend_options(load_protocol(HW_SHORT), PARAMS))


# -- start-up checks: one line naming the device, the drive never enabled -------------------------


def _never_powered(twin: Twin) -> bool:
    return innfos.set_power(True) not in twin.drive.received


@pytest.mark.parametrize(("bench_changes", "faults", "message", "kind"), [
    ({"motor.id": 7}, None, r"motor 'innfos' id 7 .*: no answer", DeviceTimeout),
    ({"motor.angle_offset_rad": 0.0}, None, r"motor 'innfos' id 1 .*disagrees with encoder 'inner'",
     StartUpCheckError),
    ({"encoders.outer.port": "/dev/rrsea-x"}, None, r"encoder 'outer' \(/dev/rrsea-x\): cannot open",
     DeviceOpenError),
    ({}, Faults(FaultKind.ENCODER_ERROR, after_s=0.0), r"encoder 'outer' .*error bit set",
     DeviceOperationError),
    ({}, Faults(FaultKind.DRIVE_FAULT, after_s=0.0), r"0x0004 .*LOCKED_ROTOR.* at start-up; the drive stays",
     StartUpCheckError),
    ({}, Faults(FaultKind.UDP_LOSS, after_s=0.0), r"torque sensor '127.0.0.1:\d+': no RDT records",
     DeviceTimeout),
    ({"realtime.cpus": (4095,)}, None, r"bench.toml: realtime.cpus = \[4095\]: refused", BackendConfigError),
])
def test_a_failed_start_up_check_is_one_line_and_the_drive_stays_off(
        tmp_path: Path, bench_changes: dict[str, Any], faults: Faults | None, message: str,
        kind: type[BackendError]) -> None:
    """One line each, of the phase it came from (errors.py); a device's own error is its cause."""
    run = run_on_twin(tmp_path, faults=faults, start_timeout_s=0.3, **bench_changes)
    assert isinstance(run.error, kind) and not isinstance(run.error, RunAborted), repr(run.error)
    assert re.search(message, str(run.error)) and "\n" not in str(run.error)
    if kind is DeviceOpenError:
        assert isinstance(run.error.__cause__, serial.SerialException)
    assert _never_powered(run.twin)
    log = load_run(run.mcap)  # the log is finished, with the reason
    assert log.end_reason is not None and re.search(message, log.end_reason)
    assert len(log.samples) == 0


# -- faults mid-run: safe stop within a few ticks, zero current last, the log whole -------------

FAULT_AFTER_S = 0.8
def run_until_steady(tmp_path: Path, expected: str, **kwargs: Any) -> TwinRun:
    """run_on_twin, tried up to three times while a run ends for any other reason than
    `expected` and its log shows the machine held the loop off (or, held off at start-up, the
    twin did not answer in time and there is no log), or ends as expected before the injected
    fault ever acted (the machine held the twin's thread off past a watchdog); skipped, saying
    so, if that never stops."""
    busy_seen = ""
    for attempt in range(3):
        (folder := tmp_path / f"try{attempt}").mkdir()
        # Each try gets its own copy of the faults: they remember when the drive was enabled.
        injected = dataclasses.replace(kwargs["faults"]) if kwargs.get("faults") else None
        run = run_on_twin(folder, **{**kwargs, "faults": injected})
        ended = str(run.error) if run.error is not None else "completed"
        busy = held_off(run.mcap) if run.mcap.exists() else ""
        if expected in ended and injected is not None and math.isnan(injected.hit_at_s):
            busy = busy or "the twin was held off before its fault acted"
        elif expected in ended or not (busy or "no answer" in ended):
            return run
        busy_seen = busy_seen or busy
    if not busy_seen:
        return run  # never once held off: what it ended with is the result
    pytest.skip(f"the machine held the loop off in three tries ({busy_seen}); the last ended: {ended}")


TIMEOUT_MS = 50.0       # the twins' watchdogs (Twin.bench says why)
POLL_MS = 5.0           # the INNFOS error word is read every 5 ticks


@pytest.mark.parametrize(("motor", "kind", "flag", "device", "within_ms"), [
    ("innfos", FaultKind.CAN_DROP, Fault.TIMEOUT, "motor 'innfos'", TIMEOUT_MS),
    ("innfos", FaultKind.CAN_LATE, Fault.TIMEOUT, "motor 'innfos'", TIMEOUT_MS),
    ("innfos", FaultKind.MOTOR_SILENT, Fault.TIMEOUT, "motor 'innfos'", TIMEOUT_MS),
    ("innfos", FaultKind.DRIVE_FAULT, Fault.DRIVE, "error word 0x0004", POLL_MS),
    ("innfos", FaultKind.ENCODER_ERROR, Fault.ENCODER, "encoder 'outer'", 0.0),
    ("innfos", FaultKind.SERIAL_GARBAGE, Fault.ENCODER, "encoder 'outer'", TIMEOUT_MS),
    ("innfos", FaultKind.UDP_LOSS, Fault.TIMEOUT, "torque sensor", 2 * TIMEOUT_MS),
    ("innfos", FaultKind.SENSOR_STATUS, Fault.TORQUE_SENSOR, "torque sensor", 0.0),
    ("mit", FaultKind.CAN_DROP, Fault.TIMEOUT, "motor 'mit'", TIMEOUT_MS),
    ("mit", FaultKind.DRIVE_FAULT, Fault.DRIVE, "motor 'mit' id 1 (virtual", 0.0),
])
def test_every_injected_fault_ends_in_a_safe_stop(tmp_path: Path, motor: str, kind: FaultKind, flag: Fault,
                                                  device: str, within_ms: float) -> None:
    # An MIT drive reports an error code only in CubeMars' 8-byte reply.
    options = {"mit_reply_dlc": 8} if motor == "mit" else {}
    run = run_until_steady(tmp_path, device, motor=motor, faults=Faults(kind, after_s=FAULT_AFTER_S),
                           twin_options=options)
    assert isinstance(run.error, RunAborted), run.error
    message = str(run.error)
    assert flag.name in message and device in message and "\n" not in message
    # Detected within the device's timeout (or poll period) plus a few ticks, plus however long
    # the machine held the loop off (the longest gap between two recorded ticks) and up to 50 ms
    # that it may have held the twin's own thread off: a broken watchdog misses by far more.
    log = load_run(run.mcap)
    held_off_ms = max(0.0, float(np.diff(log.samples["t_s"].to_numpy()).max()) * 1e3 - 1.0)
    latency_ms = (run.backend.fault_at_s - run.twin.faults.hit_at_s) * 1e3
    assert 0.0 <= latency_ms <= within_ms + 5.0 + held_off_ms + 50.0, (latency_ms, held_off_ms)

    end = log.event("end")
    assert end is not None and device in end["reason"] and flag.name in end["reason"]
    assert_every_tick_recorded(log)
    # Everything before the fault is there (assert_every_tick_recorded: no gap but skipped ticks).
    assert log.samples["tick"].iloc[-1] >= (FAULT_AFTER_S - 0.1) * 1000
    assert end["last_command"] == {"mode": 1, "current_a": 0.0, "velocity_rad_s": 0.0, "position_rad": 0.0}

    received = run.twin.drive.received
    if motor == "innfos":
        assert current_setpoints(received)[-1] == 0.0 and received[-1] == innfos.set_power(False)
    else:
        commands = [f for f in received if f not in (mit.ENTER_MOTOR_MODE, mit.EXIT_MOTOR_MODE)]
        torque = mit.decode_command(commands[-1])[4]
        assert abs(torque) <= 2 * 18.0 / 4095 and received[-1] == mit.EXIT_MOTOR_MODE


@pytest.mark.parametrize("kind", [FaultKind.CAN_DROP_ONE])
def test_one_lost_reply_is_ridden_out(tmp_path: Path, kind: FaultKind) -> None:
    run = run_until_steady(tmp_path, "completed", faults=Faults(kind, after_s=FAULT_AFTER_S))
    assert run.error is None and run.result is not None
    assert run.result.analysis.outcome == "PASS"
    assert not math.isnan(run.twin.faults.hit_at_s)   # the reply really was dropped


# -- the same protocol on the twin and on the simulator ------------------------------------------


def _sine_mismatch(run: TwinRun, sim: dict[str, float]) -> str:
    """What of the twin run differs from the simulator's, '' if nothing. Tolerance: tracking
    RMS within 15 % (+ 0.005 N·m), gain within 0.02, phase within 1°."""
    if run.error is not None or run.result is None:
        return f"the run ended: {run.error}"
    hw = run.result.analysis.metrics
    wrong = [f"{k} {hw[k]:.4g} vs {sim[k]:.4g}" for k in ("rms_error_nm", "sensor_rms_error_nm")
             if hw[k] != pytest.approx(sim[k], rel=0.15, abs=0.005)]
    if hw["gain"] != pytest.approx(sim["gain"], abs=0.02):
        wrong.append(f"gain {hw['gain']:.4g} vs {sim['gain']:.4g}")
    if hw["phase_deg"] != pytest.approx(sim["phase_deg"], abs=1.0):
        wrong.append(f"phase {hw['phase_deg']:.3g}° vs {sim['phase_deg']:.3g}°")
    return ", ".join(wrong)


def _fifo_permitted() -> bool:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except OSError:
        return False
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return True


def test_lock_memory_locks_the_process_pages_until_undone() -> None:
    """mlockall as the bench file's realtime.lock_memory asks, in a process of its own."""
    script = (
        "from rrsea_bench.errors import BackendError\n"
        "from rrsea_bench.hw.realtime import RealtimeBench, apply\n"
        "def locked_kb():\n"
        "    line = next(x for x in open('/proc/self/status') if x.startswith('VmLck'))\n"
        "    return int(line.split()[1])\n"
        "try:\n"
        "    undo = apply(RealtimeBench(lock_memory=True), 'bench.toml: realtime')\n"
        "except BackendError as e:\n"
        "    print('refused', e)\n"
        "else:\n"
        "    during = locked_kb()\n"
        "    undo()\n"
        "    print(during, locked_kb())\n")
    said = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True).stdout
    if said.startswith("refused"):
        assert "realtime.lock_memory = true: mlockall refused" in said
        pytest.skip(said.strip())
    during_kb, after_kb = map(int, said.split())
    assert during_kb > 10_000 and after_kb == 0


REALTIME_BENCH = {"encoders.ask_ahead": True, "realtime.priority": 10,
                  "realtime.cpus": tuple(sorted(os.sched_getaffinity(0)))}


@pytest.mark.parametrize("bench_changes", [{}, REALTIME_BENCH], ids=["default", "realtime-ask-ahead"])
def test_sine_tracking_on_the_in_process_twin_matches_the_simulator(tmp_path: Path,
                                                                     bench_changes: dict[str, Any]) -> None:
    """The twin run tracks as the simulator does, also with the encoders asked a tick ahead and
    the loop's process SCHED_FIFO. A run that does not, while its own log shows
    the machine held the loop off (a loop skipping ticks tracks worse, or is stopped by a safety
    limit), is tried once more, then skipped saying so; one that does not on a steady loop fails."""
    if "realtime.priority" in bench_changes and not _fifo_permitted():
        pytest.skip("SCHED_FIFO is not permitted here (needs root or CAP_SYS_NICE)")
    scheduled = os.sched_getscheduler(0), os.sched_getaffinity(0)
    sim = run_protocol(load_protocol(PEER_SINE_TRACKING), PARAMS, "sim", tmp_path / "sim").analysis.metrics
    for attempt in range(2):
        (folder := tmp_path / f"try{attempt}").mkdir()
        run = run_on_twin(folder, protocol=PEER_SINE_TRACKING, **bench_changes)
        assert (os.sched_getscheduler(0), os.sched_getaffinity(0)) == scheduled  # undone at close
        wrong = _sine_mismatch(run, sim)
        busy = held_off(run.mcap) if wrong else ""
        if not wrong or not busy:
            break
    else:
        pytest.skip(f"the machine held the loop off in both tries ({busy}); {wrong}")
    assert not wrong, wrong
    assert run.result is not None and set(run.result.analysis.timing) >= {
        "lateness_p99_us", "overruns", "dropped_samples"}


# -- over slcan: a twin in another process, the CLI as a user types it --------------------------

CLI = str(Path(sys.executable).with_name("rrsea-bench"))


def _wait_for(path: Path, process: subprocess.Popen[str], timeout_s: float = 30.0) -> None:
    give_up = time.monotonic() + timeout_s
    while not path.exists():
        assert process.poll() is None, process.communicate()
        assert time.monotonic() < give_up, "the twin did not write its bench file"
        time.sleep(0.05)


def _quasi_static_over_slcan(folder: Path) -> subprocess.CompletedProcess[str]:
    """`rrsea-bench twin` in a process of its own, and `rrsea-bench run quasi_static` against it."""
    folder.mkdir()
    bench = folder / "bench.toml"
    twin = subprocess.Popen([CLI, "twin", "--write-bench", str(bench), "--config", "high"], text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        _wait_for(bench, twin)
        assert "slcan" in bench.read_text()
        # Three processes on a shared 2-core machine: the twin has been seen held off its core
        # for 200 ms. This test is about the metrics; the watchdogs have tests of their own.
        text = bench.read_text().replace("timeout_ms = 50.0", "timeout_ms = 1000.0")
        text = re.sub(r"\[timing\][^\[]*", "", text.replace("timeout_ms = 100.0", "timeout_ms = 1000.0"))
        lenient = "".join(f"{k} = {v!r}\n" for k, v in dataclasses.asdict(LENIENT_TIMING).items())
        bench.write_text(text + "\n[timing]\n" + lenient)
        result = subprocess.run([CLI, "run", str(PEER_QUASI_STATIC), "--backend", "hw", "--bench", str(bench),
                                 "--config", "high", "--out", str(folder / "run"), "-q"],
                                capture_output=True, text=True, timeout=300)
    finally:
        twin.send_signal(signal.SIGINT)
        twin.wait(timeout=10)
    assert bench.exists()  # changed here, so the twin kept it (its own would have gone: test_output_guard)
    return result


def _quasi_static_mismatch(result: subprocess.CompletedProcess[str], metrics: Path,
                           sim: dict[str, float]) -> str:
    """What of the twin run differs from the simulator's, '' if nothing. Tolerance: RMS model
    error within 15 % (+ 0.01 N·m), the largest stiffness and deflection within 3 %, hysteresis
    within 0.03 N·m (the least stiffness, a slope at the soft end, is too noisy in a 4 s sweep)."""
    if result.returncode != 0:
        return f"exit {result.returncode}: {result.stderr.strip()}"
    hw = json.loads(metrics.read_text())["metrics"]
    wrong = [] if hw["rms_error_nm"] == pytest.approx(sim["rms_error_nm"], rel=0.15, abs=0.01) else [
        f"rms_error_nm {hw['rms_error_nm']:.4g} vs {sim['rms_error_nm']:.4g}"]
    wrong += [f"{k} {hw[k]:.4g} vs {sim[k]:.4g}" for k in
              ("stiffness_max_nm_per_deg", "deflection_max_deg")
              if hw[k] != pytest.approx(sim[k], rel=0.03)]
    if hw["hysteresis_nm"] != pytest.approx(sim["hysteresis_nm"], abs=0.03):
        wrong.append(f"hysteresis_nm {hw['hysteresis_nm']:.3g} vs {sim['hysteresis_nm']:.3g}")
    return ", ".join(wrong)


@pytest.mark.twin   # `rrsea-bench twin` as a process: no Twin in this code to mark it by
def test_quasi_static_over_slcan_against_a_twin_process_matches_the_simulator(tmp_path: Path) -> None:
    """The same (short) sweep, configuration and plant as a sim run; a mismatch while the log
    shows the machine held the loop off is tried again, then skipped, saying so."""
    sim = run_protocol(load_protocol(PEER_QUASI_STATIC), PARAMS, "sim", tmp_path / "sim").analysis.metrics
    for attempt in range(2):
        result = _quasi_static_over_slcan(tmp_path / f"try{attempt}")
        run = tmp_path / f"try{attempt}" / "run"
        wrong = _quasi_static_mismatch(result, run / "metrics.json", sim)
        busy = held_off(run / "run.mcap") if wrong and (run / "run.mcap").exists() else ""
        if not wrong or not busy:
            break
    else:
        pytest.skip(f"the machine held the loop off in both tries ({busy}); {wrong}")
    assert not wrong, wrong
    assert "loop: lateness" in result.stdout and "on the bench" in result.stdout


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT, signal.SIGQUIT],
                         ids=lambda s: signal.Signals(s).name)
def test_a_stop_signal_ramps_the_current_to_zero_then_powers_the_drive_off(tmp_path: Path, sig: int) -> None:
    """Each stop signal mid-run (kill, a closed terminal or ssh session, Ctrl-C, Ctrl-\\): the
    current ramps down over motor.ramp_s, the last current is zero, the drive is powered off (and
    `bench check` then finds it so), exit code 3, and the log holds every sample and the reason."""
    with Twin(PARAMS, transport="slcan") as twin:
        bench = tmp_path / "bench.toml"
        # The devices' watchdogs at their loosest: a loaded machine once held the twin's encoder
        # off 50 ms before the signal, a fault that ended the run first (they have tests of their own).
        twin.write_bench(bench, **{"motor.ramp_s": 0.05, "motor.timeout_ms": 1000.0,
                                   "encoders.inner.timeout_ms": 1000.0, "encoders.outer.timeout_ms": 1000.0,
                                   "torque_sensor.timeout_ms": 1000.0})
        run = subprocess.Popen([CLI, "run", str(HW_SHORT), "--backend", "hw", "--bench", str(bench),
                                "--out", str(tmp_path / "run"), "-q"], text=True,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        time.sleep(0.5)
        while abs(twin.plant.read().motor_current_a) < 1.0 and run.poll() is None:
            time.sleep(0.01)   # SIGTERM while the motor carries current
        run.send_signal(sig)
        _, stderr = run.communicate(timeout=60)
        received = list(twin.drive.received)
        check = subprocess.run([CLI, "bench", "check", "--bench", str(bench), "--json", "--window", "0.2"],
                               capture_output=True, text=True, timeout=120)
    assert run.returncode == 3, stderr
    assert json.loads(check.stdout)["identity"]["motor"]["powered"] is False, check.stdout
    # One line of error; a warning the loaded machine may add (a held-off loop) is a line of its own.
    errors = [line for line in stderr.splitlines() if not line.startswith("warning:")]
    assert len(errors) == 1 and errors[0].startswith("error:") and "interrupted" in errors[0], stderr
    assert received[-1] == innfos.set_power(False)
    currents = current_setpoints(received)
    assert currents[-1] == 0.0
    log = load_run(tmp_path / "run" / "run.mcap")
    # The ramp starts from the last current the loop sent (a loaded machine may notice the signal
    # a few ticks after the motor carried 1 A), steps down over 0.05 s at 1 kHz, and ends at zero.
    last = float(log.samples["current_command_a"].iloc[-1])
    ramp = currents[-50:]
    assert abs(last) > 0.05 and abs(ramp[0]) == pytest.approx(abs(last) * (1 - 1 / 50), rel=0.02, abs=0.01)
    assert all(abs(b) <= abs(a) + 1e-6 for a, b in itertools.pairwise(ramp))
    name = signal.Signals(sig).name
    assert log.end_reason == ("interrupted (Ctrl-C)" if sig == signal.SIGINT else f"Terminated: {name}")
    assert json.loads((tmp_path / "run" / "metrics.json").read_text())["outcome"] == "ABORTED"
    assert_every_tick_recorded(log)
    assert log.samples["tick"].iloc[-1] > 200   # half a second in, at least (skipped ticks aside)


def test_a_garbled_slcan_line_costs_one_frame_not_the_run() -> None:
    """python-can's slcan raises ValueError on a line cut short (as a signal landing mid-read
    leaves one); the driver counts it and reads on, so a safe stop is never cut off by it."""
    import os

    from rrsea_bench.hw.bench import MotorBench
    from rrsea_bench.hw.innfos_motor import InnfosDriver
    from sim_backend.devices import open_pty

    master, slave, path = open_pty()
    driver = InnfosDriver(MotorBench(protocol="innfos", id=1, interface="slcan", channel=path), 0.44)
    driver.open()
    try:
        os.write(master, b"t0018G2\rt00120A0B\r")  # not hex, then a good frame for id 1
        msg = driver._recv(1.0)
        assert msg is not None and bytes(msg.data) == b"\x0a\x0b"
        assert driver.garbled_frames == 1
    finally:
        driver.close()
        os.close(master)
        os.close(slave)


def test_a_safety_limit_stops_the_run(tmp_path: Path) -> None:
    run = run_on_twin(tmp_path, **{"limits.torque_nm": 2.0})   # the protocol asks for 4 N·m
    assert isinstance(run.error, RunAborted)
    assert "LIMIT" in str(run.error) and "safety limit: spring torque" in str(run.error)
    assert current_setpoints(run.twin.drive.received)[-1] == 0.0


def test_the_documented_bench_file_is_a_valid_bench_file(tmp_path: Path) -> None:
    readme = (Path(__file__).parents[2] / "docs" / "bench.md").read_text()
    block = re.search(r"```toml\n(.*?)```", readme, re.S)
    assert block is not None
    path = tmp_path / "bench.toml"
    path.write_text(block.group(1))
    bench = load_bench(path)
    assert bench.motor.protocol == "innfos" and bench.torque_sensor is not None
    assert bench.motor.timeout_ms == 5.0


def _kill_bus(backend: HardwareBackend) -> None:
    if backend.motor.bus is not None:
        backend.motor.bus.shutdown()


def test_a_bus_that_dies_mid_run_is_reported_and_never_logged_as_a_safe_stop(tmp_path: Path) -> None:
    """The CAN bus goes away: the run aborts, the zero-current command cannot be sent, and the
    log says so instead of claiming it."""
    proto = load_protocol(HW_SHORT)
    for attempt in range(3):  # a run the machine held off may stop on a limit before the bus dies
        folder = tmp_path / f"try{attempt}"
        with Twin(PARAMS) as twin:
            bench = tmp_path / "bench.toml"
            twin.write_bench(bench)
            backend = create_backend("hw", backend_options(proto, PARAMS, bench_path=bench))
            assert isinstance(backend, HardwareBackend)
            killer = threading.Timer(0.8, _kill_bus, args=(backend,))
            killer.start()
            with pytest.raises(BenchError) as raised:
                run_protocol(proto, PARAMS, backend, folder / "run")
            killer.join()
        busy = held_off(folder / "run" / "run.mcap")
        if "could not command zero current" in str(raised.value) or not busy:
            break
    else:
        pytest.skip(f"the machine held the loop off in three tries ({busy}); the last: {raised.value}")
    assert "could not command zero current" in str(raised.value), raised.value
    end = load_run(folder / "run" / "run.mcap").event("end")
    assert end is not None and "could not command zero current" in end["reason"]
    assert end["last_command"]["current_a"] != 0.0


@pytest.mark.parametrize(("motor", "changes", "range_a"), [
    ("innfos", {}, 33.0),                                   # the twin's Current_Max, read at start-up
    ("mit", {"motor.mit.limits.t_max_nm": 13.2}, 13.2 / 0.44),  # t_max over the torque constant
    ("mit", {}, 35.0),                                      # 18 / 0.44 = 40.9 A: the bench's 35 A holds
])
def test_the_current_clamp_is_the_drives_own_range_where_that_is_the_least(
        tmp_path: Path, motor: str, changes: dict[str, Any], range_a: float) -> None:
    """The bench's 35 A was the clamp whatever the drive: INNFOS cut a 35 A command to its
    Current_Max of 33 A, MIT's frame to ±t_max, and the controller and the current checks
    judged a current never sent."""
    assert PARAMS.drive.torque_constant_nm_per_a == 0.44 and PARAMS.drive.current_limit_a == 35.0
    proto = load_protocol(HW_SHORT)
    with Twin(PARAMS, motor=motor) as twin:
        bench = tmp_path / "bench.toml"
        twin.write_bench(bench, **changes)
        backend = create_backend("hw", backend_options(proto, PARAMS, bench_path=bench))
        assert isinstance(backend, HardwareBackend) and backend.safety is not None
        assert backend.safety.current_a == 35.0        # before the drive has said its range
        try:
            backend.configure()
            assert backend.safety.current_a == pytest.approx(range_a)
            assert backend.safety.clamp_current(-100.0) == pytest.approx(-range_a)
        finally:
            backend.close()


def test_impedance_mode_over_the_hardware_path_renders_what_it_does_on_the_simulator(tmp_path: Path) -> None:
    """A virtual spring of 40 N·m/rad and damper of 0.5 N·m·s/rad on the INNFOS twin, the person
    moving the handle then holding still: the stiffness felt within 8 % of K_v (on the simulator:
    4.6 %), nothing ringing once still, and the log's demand −K_v·q − B_v·q̇ of its own angles
    (a check that once took the log's times and failed on a loaded machine: held-off ticks)."""
    params = with_controller(load_params("high"), "scheduled")
    attempt = run_until_judged(
        tmp_path, DATA / "hw_impedance.toml", "innfos", params,
        judged=lambda a: a.result is not None and a.result.passed
        and abs(a.metrics["rendered_stiffness_nm_per_rad"] / 40.0 - 1.0) < 0.08)
    assert attempt.result is not None and attempt.result.passed, attempt.aborted or attempt.result.failures
    m = attempt.metrics
    assert abs(m["rendered_stiffness_nm_per_rad"] / 40.0 - 1.0) < 0.08
    assert m["oscillation_rms_nm"] < 0.02 and m["motion_amplitude_deg"] > 0.2
    assert _demand_off_the_logged_angles_nm(attempt.mcap, params) < 1e-9


def _demand_off_the_logged_angles_nm(mcap: Path, params: ActuatorParams) -> float:
    """How far the log's demand is from −K_v·q − B_v·q̇ of the log's own handle angles, q̇ the
    controller's derivative written out here: ω_c·s/(s + ω_c) by backward Euler at the nominal
    period, y_k = (y_{k-1} + ω_c·(q_k − q_{k-1}))/(1 + ω_c·dt), restarted from rest on the tick
    after a gap of skipped ticks (the loop resyncs its estimates there). Exact on any machine:
    a tick the machine held off is in the log as it was computed."""
    s = load_run(mcap).samples
    q, tick = s.outer_angle_rad.to_numpy(), s.tick.to_numpy()
    demand = s.tau_desired_nm.to_numpy()
    assert np.isfinite(demand).all()
    c = params.controller
    cutoff_hz = c.scheduled.velocity_filter_hz if c.kind == "scheduled" else c.velocity_filter_hz
    wc, wc_dt = 2 * math.pi * cutoff_hz, 2 * math.pi * cutoff_hz / c.loop_rate_hz
    rate = np.zeros_like(q)
    for k in range(1, len(q)):
        if tick[k] == tick[k - 1] + 1:
            rate[k] = (rate[k - 1] + wc * (q[k] - q[k - 1])) / (1.0 + wc_dt)
    return float(np.max(np.abs(demand - (-40.0 * q - 0.5 * rate))))
