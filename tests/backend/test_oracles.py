"""Independent oracles for what the product would otherwise check against itself: the safety
limits (by hand and on the twins with limits below the drive's), the achieved deflection in
deflection mode, and run logs whose tick counts are no multiple of the recorder's batch."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from rrsea_bench.backend.base import BackendOptions, create_backend
from rrsea_bench.backend.safety import SafetyLimits
from rrsea_bench.control.cascade import Commander, make_controller
from rrsea_bench.errors import RunAborted
from rrsea_bench.log.reader import load_run
from rrsea_bench.log.recorder import Recorder
from rrsea_bench.log.schema import STATE_FIELD_NAMES
from rrsea_bench.log.sink import McapSink
from rrsea_bench.model.params import load_params
from rrsea_bench.model.spring import SpringModel
from rrsea_bench.types import Fault, SetpointMode, State
from tests.helpers.twins import HW_SHORT, current_setpoints, run_on_twin

PARAMS = load_params("high")
DEG = math.pi / 180.0

# -- SafetyLimits by hand ------------------------------------------------------------------------

LIMITS = SafetyLimits(current_a=5.0, torque_nm=10.0, deflection_min_rad=-0.1875, deflection_max_rad=0.3125,
                      velocity_rad_s=20.0)


def state(*, deflection_rad: float = 0.0, current_a: float = 0.0, velocity_rad_s: float = 0.0) -> State:
    """β = θ - q with q = 0.25 rad, so that a limit checked on θ alone would be off by 0.25 rad
    (binary-exact values: θ - q is then exactly β at the bounds)."""
    return State(t_s=0.0, motor_angle_rad=0.0, motor_velocity_rad_s=velocity_rad_s, motor_current_a=current_a,
                 inner_angle_rad=0.25 + deflection_rad, outer_angle_rad=0.25)


@pytest.mark.parametrize(("asked", "sent"), [
    (0.0, 0.0), (4.999, 4.999), (5.0, 5.0), (5.001, 5.0), (80.0, 5.0),
    (-4.999, -4.999), (-5.0, -5.0), (-5.001, -5.0), (-80.0, -5.0)])
def test_limit_clamp_of_the_current_command(asked: float, sent: float) -> None:
    assert LIMITS.clamp_current(asked) == sent


@pytest.mark.parametrize(("s", "tau_nm", "names"), [
    (state(), 0.0, None),
    # every limit exactly at its bound is inside (deflection) or not beyond (the others)
    (state(deflection_rad=0.3125, current_a=5.5, velocity_rad_s=20.0), 10.0, None),
    (state(deflection_rad=-0.1875, current_a=-5.5, velocity_rad_s=-20.0), -10.0, None),
    (state(deflection_rad=0.3135), 0.0, "deflection 17.96° outside [-10.74°, 17.90°]"),
    (state(deflection_rad=-0.1885), 0.0, "deflection -10.80° outside [-10.74°, 17.90°]"),
    (state(), 10.01, "spring torque 10.01 N·m beyond ±10 N·m"),
    (state(), -10.01, "spring torque -10.01 N·m beyond ±10 N·m"),
    # measured current: 10 % over the clamp is ripple, more is a fault
    (state(current_a=5.51), 0.0, "motor current 5.51 A beyond ±5 A"),
    (state(current_a=-5.51), 0.0, "motor current -5.51 A beyond ±5 A"),
    (state(velocity_rad_s=20.01), 0.0, "motor velocity 20.01 rad/s beyond ±20 rad/s"),
    (state(velocity_rad_s=-20.01), 0.0, "motor velocity -20.01 rad/s beyond ±20 rad/s"),
])
def test_limit_violation_names_each_limit_with_its_value(s: State, tau_nm: float, names: str | None) -> None:
    assert LIMITS.violation(s, tau_nm) == (names or "")


def test_limit_violation_reports_the_deflection_first() -> None:
    """All four exceeded at once: the deflection (the spring's own safety) is named."""
    s = state(deflection_rad=0.5, current_a=9.0, velocity_rad_s=99.0)
    assert LIMITS.violation(s, 50.0).startswith("deflection 28.65°")
    assert LIMITS.violation(state(current_a=9.0, velocity_rad_s=99.0), 50.0).startswith("spring torque")
    assert LIMITS.violation(state(current_a=9.0, velocity_rad_s=99.0), 0.0).startswith("motor current")


@pytest.mark.parametrize("s", [state(deflection_rad=math.nan), state(current_a=math.nan),
                               state(velocity_rad_s=math.nan)], ids=["deflection", "current", "velocity"])
def test_limit_a_reading_that_is_not_a_number_exceeds_the_limits(s: State) -> None:
    """A silent sensor reads NaN: that is a safe stop, never 'within the limits'."""
    assert LIMITS.violation(s, 0.0) != ""
    assert LIMITS.violation(state(), math.nan).startswith("spring torque nan N·m")


def test_limit_current_from_settings_is_never_above_the_drives() -> None:
    from types import SimpleNamespace

    model = SpringModel.from_params(PARAMS.spring)
    settings = SimpleNamespace(current_a=50.0, torque_nm=7.0, deflection_fraction=0.5, velocity_rad_s=9.0,
                               following_error_deg=5.0, following_time_ms=300.0)
    assert SafetyLimits.from_settings(model, settings, 35.0).current_a == 35.0
    lo, hi = model.deflection_limits_rad()
    expected = SafetyLimits(50.0, 7.0, 0.5 * lo, 0.5 * hi, 9.0)
    assert SafetyLimits.from_settings(model, settings, 80.0) == expected


def test_limit_deflection_bounds_are_a_fraction_of_the_working_space() -> None:
    model = SpringModel.from_params(PARAMS.spring)
    lo, hi = model.deflection_limits_rad()
    limits = SafetyLimits.from_model(model, current_a=3.0, torque_nm=7.0, deflection_fraction=0.8,
                                     velocity_rad_s=11.0)
    assert limits == SafetyLimits(3.0, 7.0, 0.8 * lo, 0.8 * hi, 11.0)
    assert lo < 0.0 < hi


# -- the limits on the twins: a bench whose limits are below the drive's --------------------------

BENCH_CURRENT_A = 2.0   # the drive's limit is 35 A; hw_short's 4 N·m wants ~4.5 A at the plate
# These tests are about the limits: the twins share this process's interpreter lock, and on a busy
# machine (or under the mutation tool) a 50 ms watchdog trips first. The watchdogs have their own tests.
PATIENT = {f"{device}.timeout_ms": 1000.0
           for device in ("motor", "encoders.inner", "encoders.outer", "torque_sensor")}


def test_limit_on_the_current_clamps_what_the_drive_is_sent(tmp_path: Path) -> None:
    """The clamp alone: the sine's half-periods at the clamp swing the plate at up to ~120 rad/s
    at the motor, the bench's default velocity limit (a loaded machine's late ticks once went 0.1
    over it), so that limit is set well clear of it here; it has tests of its own."""
    assert PARAMS.drive.current_limit_a > BENCH_CURRENT_A
    run = run_on_twin(tmp_path, **PATIENT,
                      **{"limits.current_a": BENCH_CURRENT_A, "limits.velocity_rad_s": 500.0})
    assert run.error is None, run.error
    sent = current_setpoints(run.twin.drive.received)
    # INNFOS current setpoints are 24-bit fractions of 33 A: a quantum is 2e-6 A.
    assert max(abs(c) for c in sent) <= BENCH_CURRENT_A + 1e-5
    assert sum(abs(c) >= BENCH_CURRENT_A - 1e-5 for c in sent) > 100, "the clamp never acted"
    log = load_run(run.mcap)
    commanded = log.samples["current_command_a"].to_numpy()   # the log says what was sent
    assert np.nanmax(np.abs(commanded)) <= BENCH_CURRENT_A
    assert np.count_nonzero(np.abs(commanded) == BENCH_CURRENT_A) > 100
    measured = log.samples["motor_current_a"].to_numpy()
    assert np.nanmax(np.abs(measured)) <= 1.1 * BENCH_CURRENT_A   # so no current fault either


@pytest.mark.parametrize(("changes", "message"), [
    # hw_short's 4 N·m sine deflects the "high" element by 13°; 15 % of its ±31.4° is ±4.71°.
    ({"limits.deflection_fraction": 0.15},
     r"safety limit: deflection -?\d+\.\d\d° outside \[-4\.71°, 4\.71°\]"),
    ({"limits.torque_nm": 2.0}, r"safety limit: spring torque -?\d+\.\d\d N·m beyond ±2 N·m"),
    ({"limits.velocity_rad_s": 0.5}, r"safety limit: motor velocity -?\d+\.\d\d rad/s beyond ±0\.5 rad/s"),
    # In deflection mode the drive's own position loop sets the current, so no clamp holds it:
    # holding the spring at 8 N·m takes ~9 A, the bench allows 0.5 A (+10 % ripple).
    ({"limits.current_a": 0.5}, r"safety limit: motor current -?\d+\.\d\d A beyond ±0\.5 A"),
])
def test_limit_reached_on_the_twins_is_a_safe_stop_naming_it(
        tmp_path: Path, short_protocol: Path, changes: dict[str, float], message: str) -> None:
    protocol = short_protocol if "limits.current_a" in changes else HW_SHORT
    run = run_on_twin(tmp_path, protocol=protocol, **PATIENT, **changes)
    assert isinstance(run.error, RunAborted), run.error
    assert Fault.LIMIT.name in str(run.error)
    assert re.search(message, str(run.error)), str(run.error)
    assert current_setpoints(run.twin.drive.received)[-1] == 0.0
    end = load_run(run.mcap).event("end")
    assert end is not None and re.search(message, end["reason"])


# -- deflection mode: the achieved deflection follows the reference ------------------------------


def test_deflection_mode_reaches_the_reference_with_its_sign() -> None:
    """The sim's position loop holds β_d: +3°, then -5°, then +8° (each 0.6 s). Tolerance:
    0.05° steady-state, the encoders' 17-bit resolution (0.003°) and the position loop's droop
    against the spring."""
    targets_deg = (3.0, -5.0, 8.0)
    hold = 600
    reference = np.repeat(np.radians(targets_deg), hold)
    backend = create_backend("sim", BackendOptions(params=PARAMS))
    commander = Commander(make_controller(PARAMS), PARAMS.drive.belt_ratio)
    clock = backend.clock()
    beta = np.empty(reference.size)
    with backend:
        for k, beta_d in enumerate(reference):
            clock.sleep_until(k * 1e-3)
            s = backend.read()
            beta[k] = s.deflection_rad
            backend.write(commander.command(SetpointMode.DEFLECTION, float(beta_d), s))
    for i, target in enumerate(targets_deg):
        settled = np.degrees(beta[(i + 1) * hold - 100:(i + 1) * hold])
        assert settled.mean() == pytest.approx(target, abs=0.05), (target, settled.mean())
        assert settled.std() < 0.05


# -- the recorder: tick counts that are no multiple of its 100-sample batch ----------------------

INTS = {"tick", "phase", "setpoint_mode", "command_mode", "faults"}


def row(k: int, dt_s: float = 1e-3) -> tuple[object, ...]:
    return tuple(k if n == "tick" else k * dt_s if n == "t_s" else 0 if n in INTS else 0.25 * k
                 for n in STATE_FIELD_NAMES)


def read_plain(path: Path) -> tuple[list[object], list[dict[str, object]]]:
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        states = [d for _, _, _, d in reader.iter_decoded_messages(topics=["/sea/state"])]
        f.seek(0)
        events = [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=["/sea/events"])]
    return states, events


@pytest.mark.parametrize("ticks", [1, 99, 101, 257])
def test_recorder_keeps_every_tick_of_a_partial_last_batch(tmp_path: Path, ticks: int) -> None:
    assert ticks % Recorder.BATCH != 0
    rec = Recorder(tmp_path / "r.mcap", metadata={}, attachments={}, config={}, drop_when_full=False)
    for k in range(ticks):
        rec.state(row(k))
    rec.close("completed")
    states, events = read_plain(tmp_path / "r.mcap")
    assert [s.tick for s in states] == list(range(ticks))
    assert states[-1].t_s == pytest.approx((ticks - 1) * 1e-3)
    assert states[-1].deflection_rad == 0.25 * (ticks - 1)
    assert events[-1]["kind"] == "end" and events[-1]["samples"] == ticks


def test_recorder_keeps_the_partial_batches_around_an_event(tmp_path: Path) -> None:
    """An event flushes the batch it interrupts: 150 ticks, an event, 57 more."""
    rec = Recorder(tmp_path / "r.mcap", metadata={}, attachments={}, config={}, drop_when_full=False)
    for k in range(150):
        rec.state(row(k))
    rec.event(0.15, "phase", index=1, name="run")
    for k in range(150, 207):
        rec.state(row(k))
    rec.close("completed", t_s=0.207)
    states, events = read_plain(tmp_path / "r.mcap")
    assert [s.tick for s in states] == list(range(207))
    assert [e["kind"] for e in events] == ["phase", "end"] and events[-1]["samples"] == 207


def test_recorder_sink_in_process_writes_what_the_plain_reader_reads(tmp_path: Path) -> None:
    """The writer process's sink, run here: batches of 37 (no multiple of anything), one handed
    over twice, events between, metadata and an attachment; log_time = start + t."""
    start_ns = 1_700_000_000_000_000_000
    sink = McapSink(tmp_path / "s.mcap", metadata={"run": {"protocol": "x"}},
                    attachments={"params.toml": ("application/toml", b"a = 1\n")},
                    config={"params": {"k": 2}}, start_ns=start_ns)
    rows = [row(k) for k in range(260)]
    for i in range(0, 260, 37):
        sink.rows(rows[i:i + 37])
        if i == 74:
            sink.rows(rows[i:i + 37])            # handed over twice: written once
            sink.event({"kind": "phase", "t_s": 0.111, "index": 1})
    sink.event({"kind": "end", "t_s": 0.26, "reason": "completed"})
    sink.finish()
    with open(tmp_path / "s.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        states = [(m.sequence, m.log_time, d.tick, d.deflection_rad)
                  for _, _, m, d in reader.iter_decoded_messages(topics=["/sea/state"])]
        config = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/sea/config"])]
        events = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/sea/events"])]
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        attachments = {a.name: (a.media_type, a.data, a.log_time) for a in reader.iter_attachments()}
    assert [s[0] for s in states] == list(range(260)) and [s[2] for s in states] == list(range(260))
    assert [s[1] for s in states] == [start_ns + k * 1_000_000 for k in range(260)]
    assert states[259][3] == 0.25 * 259
    assert config == [{"params": {"k": 2}}]
    assert [(e["kind"], e.get("samples")) for e in events] == [("phase", None), ("end", 260)]
    assert metadata == {"run": {"protocol": "x"}}
    assert attachments == {"params.toml": ("application/toml", b"a = 1\n", start_ns)}


def test_recorder_sink_flushes_whole_chunks_to_disk_while_it_runs(tmp_path: Path) -> None:
    """Every flush_every_s of sample time the chunk in progress goes to disk: a crash then loses
    at most that much. Read back unfinished, with the mcap stream reader. Samples 1 s apart and
    a 30 s period, so that the sink's wall-clock flush (same period) cannot act in the test."""
    from mcap.exceptions import McapError
    from mcap.records import Message
    from mcap.stream_reader import StreamReader

    sink = McapSink(tmp_path / "s.mcap", metadata={}, attachments={}, config={}, start_ns=0,
                    flush_every_s=30.0)

    def on_disk() -> int:
        with open(tmp_path / "s.mcap", "rb") as f:
            count = 0
            try:
                for record in StreamReader(f, skip_magic=False).records:
                    count += isinstance(record, Message)
            except (McapError, EOFError, ValueError):
                pass   # the file ends mid-way: it is not finished
        return count

    assert on_disk() == 1         # the config, flushed at the start
    sink.rows([row(k, 1.0) for k in range(30)])      # up to 29 s of samples: not yet
    assert on_disk() == 1
    sink.rows([row(k, 1.0) for k in range(30, 61)])  # reaches 60 s: flushed
    assert on_disk() == 61 + 1    # every sample so far, and the config message
    sink.rows([row(k, 1.0) for k in range(61, 70)])
    assert on_disk() == 62        # 69 s: within flush_every_s of the last flush at 60 s
    sink.finish()
    assert on_disk() == 71


def test_limit_following_watchdog_from_settings_and_its_edges() -> None:
    """following_error_deg 5 and following_time_ms 400 from a settings table; an error of exactly
    5° is still following; 0.999 s off is reported as 999 ms."""
    from types import SimpleNamespace

    from rrsea_bench.backend.safety import FollowingWatchdog
    from rrsea_bench.types import Command, DriveMode

    settings = SimpleNamespace(current_a=1.0, torque_nm=1.0, deflection_fraction=0.5, velocity_rad_s=1.0,
                               following_error_deg=5.0, following_time_ms=400.0)
    dog = FollowingWatchdog.from_settings(settings)
    assert (dog.error_rad, dog.time_s) == (math.radians(5.0), 0.4)
    edge = Command(DriveMode.POSITION, position_rad=math.radians(5.0))
    at = [State(t_s=t, motor_angle_rad=0.0, motor_velocity_rad_s=0.0, motor_current_a=0.0,
                inner_angle_rad=0.0, outer_angle_rad=0.0) for t in (0.0, 0.4, 0.401, 0.999)]
    assert [dog.check(edge, s) for s in at] == ["", "", "", ""]
    off = Command(DriveMode.POSITION, position_rad=math.radians(5.01))
    assert [dog.check(off, s) for s in at[:2]] == ["", ""]      # off since 0, for 0.4 s: not yet
    assert dog.check(off, at[2]).startswith("drive not following: commanded 5.0°, measured 0.0° for 401 ms")
    assert "for 999 ms (following_error_deg 5, following_time_ms 400)" in dog.check(off, at[3])
