"""Nothing unsafe reaches a drive: input files refuse non-finite or impossible values, every
backend refuses a non-finite command, the simulator has the bench's safety limits, a drive that
does not follow is a fault, and the loop's timing is part of the verdict."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from rrsea_bench.analysis.analyses import analyze
from rrsea_bench.analysis.metrics import TimingLimits
from rrsea_bench.backend.base import BackendOptions, create_backend
from rrsea_bench.backend.safety import FollowingWatchdog, SafetyLimits
from rrsea_bench.errors import ConfigError, DataError, RunAborted
from rrsea_bench.log.reader import RunLog, load_run
from rrsea_bench.log.schema import STATE_FIELD_NAMES
from rrsea_bench.model.params import ActuatorParams, load_params
from rrsea_bench.model.spring import SpringModel
from rrsea_bench.protocol import Protocol, Steps, builtin_protocols, load_protocol
from rrsea_bench.runner import run_protocol
from rrsea_bench.types import Command, DriveMode, State
from sim_backend.twin import Twin

PARAMS = load_params("high")
LIMITS = SafetyLimits.from_settings(SpringModel.from_params(PARAMS.spring), PARAMS.safety,
                                    PARAMS.drive.current_limit_a)
STEP = """
name = "step_case"
fixture = "locked"
mode = "torque"
settle_s = 0.1
analysis = "steps"
[excitation]
kind = "steps"
levels = {levels}
hold_s = 0.3
"""
CHIRP = """
name = "chirp_case"
mode = "torque"
analysis = "frequency_response"
[excitation]
kind = "chirp"
f0_hz = {f0}
f1_hz = {f1}
period_s = {period}
amplitude = 0.5
biases = {biases}
"""


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


# -- input files ------------------------------------------------------------------------------


@pytest.mark.parametrize(("text", "message"), [
    (STEP.format(levels="[nan]"), "'excitation.levels[0]' = nan must be a finite number"),
    (STEP.format(levels="[2.0, inf]"), "'excitation.levels[1]' = inf must be a finite number"),
    (STEP.format(levels="[-inf]"), "'excitation.levels[0]' = -inf must be a finite number"),
    (STEP.format(levels="[]"), "'excitation.levels' must hold at least 1 item, got 0"),
    (STEP.format(levels="[1.0]").replace("hold_s = 0.3", "hold_s = nan"), "'excitation.hold_s' = nan"),
    (CHIRP.format(f0=2.0, f1=2.0, period=5.0, biases="[1.0]"),
     "'excitation.f1_hz' = 2 must be above 'excitation.f0_hz' = 2"),
    (CHIRP.format(f0=20.0, f1=2.0, period=5.0, biases="[1.0]"), "must be above 'excitation.f0_hz'"),
    (CHIRP.format(f0=0.05, f1=2.0, period=5.0, biases="[1.0]"), "does not hold one cycle"),
    (CHIRP.format(f0=1.0, f1=20.0, period=5.0, biases="[]"), "'excitation.biases' must hold at least 1"),
    (STEP.format(levels="[1.0]") + "[limits]\nx = { min = nan }\n", "'limits.x.min' = nan"),
    (STEP.format(levels="[1.0]") + "[limits]\nx = { min = 2.0, max = 1.0 }\n",
     "'limits.x': min = 2 is above max = 1"),
])
def test_a_protocol_file_refuses_non_finite_and_impossible_values(tmp_path: Path, text: str,
                                                                  message: str) -> None:
    path = write(tmp_path / "case.toml", text)
    with pytest.raises(ConfigError) as e:
        load_protocol(path)
    assert str(e.value).startswith(f"{path}: ") and message in str(e.value)
    assert "\n" not in str(e.value)


def _params_file(tmp_path: Path, old: str, new: str) -> Path:
    text = Path(PARAMS.source).read_text()
    assert text.count(old) == 1, old
    return write(tmp_path / "params.toml", text.replace(old, new))


@pytest.mark.parametrize(("old", "new", "message"), [
    ("structure_inertia_kg_m2 = 2.33e-5", "structure_inertia_kg_m2 = 0.0", None),
    ("velocity_filter_hz = 150.0", "velocity_filter_hz = 600.0",
     "'controller.velocity_filter_hz' = 600 Hz is not below the loop's Nyquist frequency (500 Hz"),
    ("stiffness_n_per_m = 20000.0", "stiffness_n_per_m = nan", "'spring.stiffness_n_per_m' = nan"),
])
def test_a_parameter_file_refuses_physically_impossible_values(tmp_path: Path, old: str, new: str,
                                                               message: str | None) -> None:
    if message is None:  # zero inertia: both inertias zero
        path = _params_file(tmp_path, old, new)
        text = path.read_text().replace("motor_inertia_kg_m2 = 3.06e-4", "motor_inertia_kg_m2 = 0.0")
        path.write_text(text)
        message = "an actuator has inertia"
    else:
        path = _params_file(tmp_path, old, new)
    with pytest.raises(ConfigError) as e:
        load_params(path)
    assert str(e.value).startswith(str(path)) and message in str(e.value)


def test_a_plant_step_too_long_for_the_spring_is_refused_before_anything_runs(tmp_path: Path) -> None:
    path = _params_file(tmp_path, "loop_rate_hz = 1000.0", "loop_rate_hz = 200.0")
    path.write_text(path.read_text().replace("velocity_filter_hz = 150.0", "velocity_filter_hz = 60.0")
                    .replace("velocity_filter_hz = 450.0", "velocity_filter_hz = 60.0"))
    too_long = r"plant step 2\.5 ms .* \(ω·dt = 0\.8\d > 0\.5\); set sim\.substeps ≥ 4"
    with pytest.raises(ConfigError, match=too_long):
        create_backend("sim", BackendOptions(params=load_params(path)))


# -- non-finite commands --------------------------------------------------------------------------


@pytest.mark.parametrize("command", [
    Command(DriveMode.CURRENT, current_a=math.nan),
    Command(DriveMode.CURRENT, current_a=math.inf),
    Command(DriveMode.POSITION, position_rad=-math.inf),
    Command(DriveMode.VELOCITY, velocity_rad_s=math.nan),
])
def test_the_sim_backend_refuses_a_non_finite_command_and_keeps_the_last_safe_one(command: Command) -> None:
    backend = create_backend("sim", BackendOptions(params=PARAMS))
    with backend:
        backend.write(Command(DriveMode.CURRENT, current_a=1.0))
        with pytest.raises(RunAborted, match=r"command with .* refused; the drive was set to zero current"):
            backend.write(command)
        assert backend.last_command == Command(DriveMode.CURRENT, current_a=1.0)
        assert backend.faulted
    assert backend.last_command == Command(DriveMode.CURRENT, current_a=0.0)


def test_a_nan_step_built_in_code_aborts_the_run_with_zero_current_and_a_finished_log(tmp_path: Path) -> None:
    """A protocol built in Python skips the file checks: the backend's own refusal still holds."""
    good = load_protocol(write(tmp_path / "step.toml", STEP.format(levels="[2.0]")))
    protocol = Protocol(good.spec, Steps(levels=[math.nan], hold_s=0.3), good.path)
    with pytest.raises(RunAborted, match="current command with current_a = nan refused"):
        run_protocol(protocol, PARAMS, "sim", tmp_path / "run")
    log = load_run(tmp_path / "run" / "run.mcap")
    end = log.event("end")
    assert end is not None and "current_a = nan refused" in end["reason"]
    assert end["last_command"]["current_a"] == 0.0
    assert np.isfinite(log.samples["current_command_a"].to_numpy()).all()
    assert len(log.samples) >= 100  # the settle phase, before the step asked for NaN


def test_the_hw_backend_sends_nothing_for_a_non_finite_command(tmp_path: Path) -> None:
    with Twin(PARAMS, motor="innfos") as twin:
        bench = tmp_path / "bench.toml"
        twin.write_bench(bench)
        backend = create_backend("hw", BackendOptions(params=PARAMS, bench_path=bench))
        with backend:
            backend.read()
            sent_before = len(twin.drive.received)
            with pytest.raises(RunAborted, match="current_a = nan refused"):
                backend.write(Command(DriveMode.CURRENT, current_a=math.nan))
            assert len(twin.drive.received) == sent_before
        assert backend.last_command == Command(DriveMode.CURRENT, current_a=0.0)


# -- the simulator's safety limits ------------------------------------------------------------


def test_a_torque_no_bench_could_take_aborts_on_sim_as_it_would_on_hardware(tmp_path: Path) -> None:
    protocol = load_protocol(write(tmp_path / "big.toml", STEP.format(levels="[500.0]")))
    with pytest.raises(RunAborted, match=r"device fault at t = [\d.]+ s: LIMIT: safety limit: ") as e:
        run_protocol(protocol, PARAMS, "sim", tmp_path / "run")
    assert "\n" not in str(e.value)
    log = load_run(tmp_path / "run" / "run.mcap")
    end = log.event("end")
    assert end is not None and "safety limit" in end["reason"]
    assert end["last_command"] == {"mode": 1, "current_a": 0.0, "velocity_rad_s": 0.0, "position_rad": 0.0}
    # Stopped on the way: never past the working space the limits keep it in.
    assert np.abs(log.samples["deflection_rad"]).max() < 1.05 * LIMITS.deflection_max_rad


def test_the_commanded_current_is_clamped_to_the_parameter_files_limit(tmp_path: Path) -> None:
    """Asked for 8 A with a 5 A limit, the log holds what was sent: 5 A, never more."""
    params = dataclasses.replace(PARAMS, safety=dataclasses.replace(PARAMS.safety, current_a=5.0))
    protocol = load_protocol(write(tmp_path / "current.toml", STEP.format(levels="[8.0]")
                                   .replace('mode = "torque"', 'mode = "current"')))
    run_protocol(protocol, params, "sim", tmp_path / "run")
    s = load_run(tmp_path / "run" / "run.mcap").samples
    sent = s["current_command_a"].to_numpy()
    assert sent.max() == pytest.approx(5.0) and (s["setpoint"] == 8.0).any()
    assert np.abs(sent).max() <= 5.0


@pytest.mark.parametrize(("state", "problem"), [
    (State(0.0, 0.0, 0.0, 0.0, 0.6, 0.0), "deflection 34.38° outside"),
    (State(0.0, 0.0, 0.0, 0.0, -0.6, 0.0), "deflection -34.38° outside"),
    (State(0.0, 0.0, 0.0, 38.6, 0.0, 0.0), "motor current 38.60 A beyond ±35 A"),
    (State(0.0, 0.0, -121.0, 0.0, 0.0, 0.0), "motor velocity -121.00 rad/s beyond ±120 rad/s"),
    (State(0.0, 0.0, math.nan, 0.0, 0.0, 0.0), "motor velocity nan rad/s"),
    (State(0.0, 0.0, 0.0, 0.0, math.nan, 0.0), "deflection nan° outside"),
])
def test_every_limit_of_the_parameter_file_is_enforced(state: State, problem: str) -> None:
    assert problem in LIMITS.violation(state, 0.0)
    assert LIMITS.violation(State(0.0, 0.0, 0.0, 38.4, 0.0, 0.0), 0.0) == ""  # within the 10 % ripple
    at_rest = State(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert "spring torque 32.50 N·m beyond ±32 N·m" in LIMITS.violation(at_rest, 32.5)


# -- a drive that does not follow -------------------------------------------------------------------


def test_the_following_watchdog_trips_only_after_its_time() -> None:
    dog = FollowingWatchdog(math.radians(5.0), 0.2)
    hold = Command(DriveMode.POSITION, position_rad=math.radians(12.4))
    at = [State(t, 0.0, 0.0, 0.0, 0.0, 0.0) for t in (0.0, 0.1, 0.2, 0.25)]
    assert [dog.check(hold, s) for s in at[:3]] == ["", "", ""]
    assert dog.check(hold, at[3]) == ("drive not following: commanded 12.4°, measured 0.0° for 250 ms "
                                      "(following_error_deg 5, following_time_ms 200)")
    # Back on its setpoint, or told to hold current, the count starts again.
    assert dog.check(hold, State(0.3, math.radians(10.0), 0.0, 0.0, 0.0, 0.0)) == ""
    assert dog.check(hold, State(0.6, 0.0, 0.0, 0.0, 0.0, 0.0)) == ""
    assert dog.check(Command(DriveMode.CURRENT, current_a=1.0), State(0.9, 0.0, 0.0, 0.0, 0.0, 0.0)) == ""
    # Told a speed, the drive is judged by how far behind the commanded motion its angle falls: a
    # motor that sticks and slips keeps up, one that does not turn is 5° behind after 87 ms.
    speed = Command(DriveMode.VELOCITY, velocity_rad_s=1.0)
    assert [dog.check(speed, State(1.0 + 0.1 * k, 0.1 * k - 0.05 * (k % 2), 0.0, 0.0, 0.0, 0.0))
            for k in range(8)] == [""] * 8
    stalled = [dog.check(speed, State(1.75 + 0.05 * k, 0.7, 0.0, 0.0, 0.0, 0.0)) for k in range(7)]
    assert stalled[:6] == [""] * 6 and stalled[6].startswith(
        "drive not following: commanded 57.3°/s, measured 0.0°/s, 20.1° off the commanded motion for 250 ms")


def _stuck_drive(params: ActuatorParams) -> ActuatorParams:
    """A drive whose position loop does nothing: it never moves to its setpoint."""
    loops = dataclasses.replace(params.drive.loops, position_kp_per_s=0.0)
    return dataclasses.replace(params, drive=dataclasses.replace(params.drive, loops=loops))


def test_a_drive_that_ignores_position_setpoints_aborts_the_run_on_sim(tmp_path: Path) -> None:
    with pytest.raises(RunAborted, match=r"drive not following: commanded -?\d+\.\d°, measured"):
        run_protocol(load_protocol("quasi_static"), _stuck_drive(PARAMS), "sim", tmp_path / "run")
    log = load_run(tmp_path / "run" / "run.mcap")
    # Caught within the watchdog's time of leaving the tolerance, long before the 40 s sweep ends.
    assert log.samples["t_s"].iloc[-1] < 5.0


def test_a_drive_that_ignores_position_setpoints_aborts_the_run_on_hw(tmp_path: Path) -> None:
    protocol = load_protocol("quasi_static")
    with Twin(_stuck_drive(PARAMS), motor="innfos", fixture="locked") as twin:
        bench = tmp_path / "bench.toml"
        twin.write_bench(bench, **{"limits.following_time_ms": 200.0})
        backend = create_backend("hw", BackendOptions(params=PARAMS, bench_path=bench))
        with pytest.raises(RunAborted, match=r"LIMIT.*drive not following: commanded .* for \d+ ms"):
            run_protocol(protocol, PARAMS, backend, tmp_path / "run")
    end = load_run(tmp_path / "run" / "run.mcap").event("end")
    assert end is not None and "drive not following" in end["reason"]
    assert end["last_command"]["mode"] == DriveMode.CURRENT and end["last_command"]["current_a"] == 0.0


# -- timing in the verdict --------------------------------------------------------------------------


IDLE = """
name = "idle"
fixture = "locked"
mode = "off"
settle_s = 0.2
analysis = { kind = "interaction", motion_frequency_hz = 1.0 }
[excitation]
kind = "constant"
value = 0.0
hold_s = 3.0
[limits]
rms_torque_error_nm = { max = 1.0 }
"timing.lateness_p99_us" = { max = -1.0 }
"""


def test_timing_decides_the_verdict(tmp_path: Path) -> None:
    """A bench whose timing bound no loop can meet FAILs the run and says why; a protocol's own
    timing limit takes precedence over the bench's; the bounds are in the log. The drive stays
    off, so that however the machine holds the loop off, the run itself completes. Both unmet
    bounds are unmeetable by construction, on a fast quiet machine as on a loaded one: the
    longest gap between ticks of a 1 kHz loop is at least their mean, 1 ms (the bench asks
    0.1 ms), and a tick's lateness is never negative (the clock spins until its deadline; the
    protocol asks a p99 of -1 µs where the bench would allow 10 s)."""
    protocol = load_protocol(write(tmp_path / "idle.toml", IDLE))
    strict = TimingLimits(max_lateness_p99_us=1e7, max_overrun_fraction=1.0, max_skipped_fraction=1.0,
                          max_gap_ms=0.1)
    with Twin(PARAMS, motor="innfos") as twin:
        bench = tmp_path / "bench.toml"
        twin.write_bench(bench, timing=strict, **{"motor.timeout_ms": 1000.0,
                                                  "encoders.inner.timeout_ms": 1000.0,
                                                  "encoders.outer.timeout_ms": 1000.0,
                                                  "torque_sensor.timeout_ms": 1000.0})
        backend = create_backend("hw", BackendOptions(params=PARAMS, bench_path=bench))
        result = run_protocol(protocol, PARAMS, backend, tmp_path / "run")
    analysis = result.analysis
    assert analysis.outcome == "FAIL"
    failures = analysis.failures()
    assert any(f.startswith("timing.lateness_p99_us = ") and f.endswith("not ≤ -1") for f in failures)
    assert any(f.startswith("timing.gap_max_ms = ") and f.endswith("not ≤ 0.1") for f in failures)
    assert len(failures) == 2, failures
    checks = analysis.checks
    assert checks["rms_torque_error_nm"]["pass"] and checks["timing.overrun_fraction"]["pass"]
    recorded = load_run(result.mcap_path).config["backend_settings"]["timing_limits"]
    assert recorded == dataclasses.asdict(strict)


def test_default_timing_bounds_fail_a_loop_the_machine_held_off() -> None:
    """The loaded-machine run of issue 12: 4383 overruns and 3145 skipped of 40 500 ticks, a 50 ms gap."""
    figures = {"timing.overrun_fraction": 4383 / 40500, "timing.skipped_fraction": 3145 / 40500,
               "timing.lateness_p99_us": 900.0, "timing.gap_max_ms": 50.0}
    bands = TimingLimits().bands()
    assert [name for name, value in figures.items() if not bands[name].passes(value)] == [
        "timing.overrun_fraction", "timing.skipped_fraction", "timing.gap_max_ms"]



def test_a_torque_loop_too_slow_for_its_gains_is_stopped_by_the_limits_not_passed(tmp_path: Path) -> None:
    """The paper's gains at 333 Hz go unstable in torque mode: a safe stop, not 500° and a PASS."""
    path = _params_file(tmp_path, "loop_rate_hz = 1000.0", "loop_rate_hz = 333.0")
    path.write_text(path.read_text().replace("velocity_filter_hz = 450.0", "velocity_filter_hz = 150.0"))
    protocol = load_protocol(write(tmp_path / "step.toml", STEP.format(levels="[2.0]")))
    with pytest.raises(RunAborted, match="safety limit: "):
        run_protocol(protocol, load_params(path), "sim", tmp_path / "run")
    beta = load_run(tmp_path / "run" / "run.mcap").samples["deflection_rad"].to_numpy()
    assert np.abs(beta).max() < 1.05 * LIMITS.deflection_max_rad


def _log_of(protocol_name: str, samples: int, fill: float) -> RunLog:
    """A run's log as the runner records it, with `samples` ticks all reading `fill`."""
    protocol = load_protocol(protocol_name)
    columns = {name: np.full(samples, fill) for name in STATE_FIELD_NAMES}
    columns["tick"] = np.arange(samples)
    columns["t_s"] = np.arange(samples) * 1e-3
    columns["phase"] = np.minimum(np.arange(samples) // max(1, samples // 3), 2)
    config = {"protocol": dataclasses.asdict(protocol.spec), "excitation": protocol.excitation.describe(),
              "params": PARAMS.to_dict(), "realtime": False}
    frame = pd.DataFrame(columns).set_index("tick", drop=False)
    end = [{"kind": "end", "reason": "completed"}]
    return RunLog(Path(f"{protocol_name}.mcap"), frame, end, config, {}, {})


@pytest.mark.parametrize("protocol", builtin_protocols())
@pytest.mark.parametrize(("samples", "fill"), [(0, 0.0), (1, 0.0), (5, math.nan), (3000, 0.0)])
def test_an_analysis_of_a_log_it_cannot_analyse_says_why_in_one_line(protocol: str, samples: int,
                                                                     fill: float) -> None:
    """Empty, cut short, frozen (a drive that never moved) or all-NaN: a DataError naming the
    log, or metrics that FAIL their limits; never another exception."""
    log = _log_of(protocol, samples, fill)
    try:
        analysis = analyze(log)
    except DataError as e:
        assert "\n" not in str(e)
        return
    assert analysis.outcome == "FAIL" or not analysis.checks
