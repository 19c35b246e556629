"""The everyday bench operations on a bench file: check, monitor, zero, stop, dump and restore
the drive's settings (jog, the one that enables the drive, is hw/jog.py). The same drivers and
checks as `run`; each opens the devices itself and leaves the drive disabled (`stop` powers it off).
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import logging
import math
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import tomlkit

from rrsea_bench import __version__
from rrsea_bench.backend.base import BackendOptions
from rrsea_bench.config import read_toml
from rrsea_bench.devices import innfos, netft
from rrsea_bench.errors import BackendError, ConfigError, DeviceOperationError, StartUpCheckError
from rrsea_bench.hw.backend import HardwareBackend
from rrsea_bench.hw.bench import LimitsBench, load_bench
from rrsea_bench.hw.encoders import AksimEncoder
from rrsea_bench.hw.motors import InnfosDriver, MitDriver
from rrsea_bench.log.folder import write_atomic
from rrsea_bench.log.schema import STATE_FIELD_NAMES
from rrsea_bench.log.writer import Recorder
from rrsea_bench.model.params import ActuatorParams
from rrsea_bench.model.spring import SpringModel
from rrsea_bench.types import DriveMode, Outcome, SetpointMode, State

AT_REST_RAD_S = 0.5          # motor velocity at rest, as the start-up check (hw/backend.py)
REST_SPREAD_DEG = 0.1        # zero: a plate moving more than this over the window is not at rest

log = logging.getLogger(__name__)


def open_bench(bench_path: Path, params: ActuatorParams) -> HardwareBackend:
    """The bench's devices as `run` builds them (a bad bench file is one line naming it);
    nothing is opened yet."""
    return HardwareBackend(BackendOptions(params=params, bench_path=bench_path))


def _median_p99_ms(values: list[float]) -> tuple[float, float]:
    if not values:
        return math.nan, math.nan
    median, p99 = np.percentile(values, [50, 99])
    return float(median) * 1e3, float(p99) * 1e3


# -- check --------------------------------------------------------------------------------


@dataclass
class CheckRow:
    """One line of the check: a device or a check at rest, PASS or FAIL and why."""

    name: str
    passed: bool
    detail: str
    round_trip_median_ms: float = math.nan
    round_trip_p99_ms: float = math.nan


@dataclass
class CheckReport:
    rows: list[CheckRow]
    identity: dict[str, dict[str, Any]] = field(default_factory=dict)
    at_rest: dict[str, float] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)   # one line each; none fails the check

    @property
    def passed(self) -> bool:
        return all(r.passed for r in self.rows)

    def first_failure(self) -> str:
        """The first failed row as one line, '' if every row passed."""
        bad = next((r for r in self.rows if not r.passed), None)
        return f"{bad.name}: {bad.detail}" if bad else ""

    def to_dict(self) -> dict[str, Any]:
        def finite(x: Any) -> Any:
            return None if isinstance(x, float) and not math.isfinite(x) else x

        return {"outcome": Outcome.PASS if self.passed else Outcome.FAIL,
                "devices": [{k: finite(v) for k, v in dataclasses.asdict(r).items()} for r in self.rows],
                "identity": {d: {k: finite(v) for k, v in i.items()} for d, i in self.identity.items()},
                "at_rest": {k: finite(v) for k, v in self.at_rest.items()},
                "warnings": list(self.warnings)}


def check(bench_path: Path, params: ActuatorParams, window_s: float = 1.0) -> CheckReport:
    """The start-up checks without enabling the drive, every device in turn (one that fails
    does not stop the others): identity, error words, readings at rest, round trips over
    `window_s`. The torque sensor is not biased: its reading is what it says unbiased. Gains
    that cannot hold the spring (`position_gain_warning`) are a warning, logged and in the report.
    Raises ConfigError for a bad bench file."""
    hw = open_bench(bench_path, params)
    report = CheckReport(rows=[])
    if warning := position_gain_warning(hw):
        log.warning("%s", warning)
        report.warnings.append(warning)
    rows = report.rows
    try:
        motor_ok = _check_motor(hw, window_s, report)
        encoders_ok = all([_check_encoder(enc, window_s, report) for enc in (hw.inner, hw.outer)])
        if hw.sensor is not None:
            _check_sensor(hw, window_s, report)
        if motor_ok and encoders_ok:
            _check_at_rest(hw, report)
        elif not encoders_ok:
            rows.append(CheckRow("at rest", False, "not checked: an encoder does not answer"))
        else:
            rows.append(CheckRow("at rest", False, "not checked: the motor does not answer"))
    finally:
        hw.close()
    return report


def peak_spring_torque_nm(model: SpringModel, limits: LimitsBench) -> float:
    """The largest spring torque (N·m, at the inner plate) a run can reach before the bench's
    limits stop it: the deflection limit's torque (K_eq > 0 across the working space, so the
    ends carry the most), or limits.torque_nm if that is lower."""
    lo, hi = model.deflection_limits_rad()
    ends = model.torque_nm([limits.deflection_fraction * lo, limits.deflection_fraction * hi])
    return min(float(np.max(np.abs(ends))), limits.torque_nm)


def position_gain_warning(hw: HardwareBackend) -> str:
    """One line if the MIT drive's position kp cannot hold the spring's peak torque within
    limits.following_error_deg by its position error alone; '' if it can, and for an INNFOS
    drive (its position loop integrates: no steady error under load, no gain in the bench file).
    The spring feed-forward means the PD carries only what the model misses; a kp short of this
    leaves position mode resting on the model alone, and a model that is off stops the run."""
    b = hw.bench
    if b.motor.protocol != "mit":
        return ""
    kp = b.motor.mit.position_kp_nm_per_rad
    allowed_rad = math.radians(b.limits.following_error_deg)
    plate_nm = peak_spring_torque_nm(hw.model, b.limits)
    drive_nm = plate_nm / hw.belt_ratio
    if kp * allowed_rad >= drive_nm:
        return ""
    off = f"{math.degrees(drive_nm / kp):.0f}°" if kp > 0.0 else "any angle"
    return (f"{b.source}: motor.mit.position_kp_nm_per_rad = {kp:g} cannot hold the spring's peak torque "
            f"within limits.following_error_deg = {b.limits.following_error_deg:g}: {plate_nm:.1f} N·m at "
            f"the plate ({drive_nm:.2f} N·m at the drive) takes {off} of position error; position mode then "
            f"follows only as well as the model's feed-forward (at least {drive_nm / allowed_rad:.0f} "
            "N·m/rad holds it)")


def _check_motor(hw: HardwareBackend, window_s: float, report: CheckReport) -> bool:
    motor, b = hw.motor, hw.bench
    try:
        motor.open()
        motor.start(b.start_timeout_s)
        identity = motor.read_identity(b.start_timeout_s)  # type: ignore[attr-defined]
        trips, lost = _motor_round_trips(hw, window_s)
    except BackendError as e:
        report.rows.append(CheckRow(motor.label, False, str(e).removeprefix(f"{motor.label}: ")))
        return False
    identity.update(angle_deg=math.degrees(motor.position_rad), velocity_rad_s=motor.velocity_rad_s,
                    current_a=motor.current_a, unanswered=lost, late=motor.late_replies)
    report.identity["motor"] = identity
    said = ", ".join(f"{k} {v}" for k, v in identity.items()
                     if k in ("serial", "current_max_a", "bus_voltage_v", "powered", "reply_id", "reply_dlc"))
    if motor.error:
        detail, ok = f"{motor.describe_error()}; the drive stays off", False
    elif identity.get("powered"):
        detail, ok = "powered on (enabled) by another program: `rrsea-bench bench stop` turns it off", False
    elif lost > max(2, len(trips) // 10):
        detail, ok = f"{lost} of {lost + len(trips)} requests unanswered", False
    else:
        detail, ok = said, True
    report.rows.append(CheckRow(motor.label, ok, detail, *_median_p99_ms(trips)))
    return True


def _motor_round_trips(hw: HardwareBackend, window_s: float) -> tuple[list[float], int]:
    """Request and collect the drive's state for window_s: each answer's round trip (s), and
    how many went unanswered within the drive's timeout."""
    motor = hw.motor
    timeout_s = motor.settings.timeout_ms * 1e-3
    trips: list[float] = []
    lost = 0
    end = time.perf_counter() + window_s
    while time.perf_counter() < end:
        t0 = time.perf_counter()
        motor.pending = False   # a fresh request each time: a late answer is counted, not timed
        motor.request()
        if motor.collect(t0 + timeout_s):
            trips.append(time.perf_counter() - t0)
        else:
            lost += 1
        time.sleep(0.001)
    return trips, lost


def _encoder_reading(enc: AksimEncoder, timeout_s: float) -> float | None:
    """One request and its reply's round trip (s), None if none was valid; the port waits up
    to timeout_s, not the loop's short reply wait."""
    assert enc.port is not None
    enc.port.timeout = timeout_s
    t0 = time.perf_counter()
    enc.request()
    ok = enc.collect(t0 + timeout_s)   # collect's own default is the loop's sub-ms reply wait
    return time.perf_counter() - t0 if ok else None


def _check_encoder(enc: AksimEncoder, window_s: float, report: CheckReport) -> bool:
    start_timeout = 2.0
    try:
        enc.open()
        enc.wait_for_reading(start_timeout)
    except BackendError as e:
        report.rows.append(CheckRow(enc.label, False, str(e).removeprefix(f"{enc.label}: ")))
        return False
    trips: list[float] = []
    misses = 0
    end = time.perf_counter() + window_s
    while time.perf_counter() < end:
        trip = _encoder_reading(enc, enc.settings.timeout_ms * 1e-3)
        if trip is None:
            misses += 1
            if enc.error:
                break
        else:
            trips.append(trip)
        time.sleep(0.001)
    report.identity[enc.name] = {"angle_deg": math.degrees(enc.angle_rad), "warnings": enc.warnings,
                                 "bad_replies": enc.bad_replies, "unanswered": misses}
    if enc.error:
        ok, detail = False, enc.problem
    elif misses > max(2, len(trips) // 10):
        ok = False
        detail = f"{misses} of {misses + len(trips)} requests without a valid reply ({enc.problem})"
    else:
        ok = True
        warned = f", {enc.warnings} warnings" if enc.warnings else ""
        detail = f"angle {math.degrees(enc.angle_rad):.3f}°{warned}"
    report.rows.append(CheckRow(enc.label, ok, detail, *_median_p99_ms(trips)))
    return ok


def _check_sensor(hw: HardwareBackend, window_s: float, report: CheckReport) -> None:
    sensor = hw.sensor
    assert sensor is not None
    timeout = hw.bench.start_timeout_s
    try:
        sensor.open()
        assert sensor.sock is not None
        # Round trips: one record asked for at a time (an RDT request with a count of 1).
        trips: list[float] = []
        for _ in range(20):
            t0 = time.perf_counter()
            before = sensor.records
            sensor.sock.send(netft.encode_request(netft.RdtCommand.STREAM, 1))
            while sensor.records == before and time.perf_counter() - t0 < sensor.settings.timeout_ms * 1e-3:
                sensor.poll()
            if sensor.records > before:
                trips.append(time.perf_counter() - t0)
        sensor.start_streaming()
        sensor.wait_for_records(5, timeout)
        first, lost, t0 = sensor.records, sensor.lost_records, time.perf_counter()
        while time.perf_counter() - t0 < window_s:
            sensor.poll()
            time.sleep(0.002)
        # Records lost on the way were sampled too: the sensor's rate, not the network's.
        rate_hz = (sensor.records - first + sensor.lost_records - lost) / (time.perf_counter() - t0)
    except BackendError as e:
        report.rows.append(CheckRow(sensor.label, False, str(e).removeprefix(f"{sensor.label}: ")))
        return
    report.identity["torque_sensor"] = {"sampling_rate_hz": rate_hz, "torque_unbiased_nm": sensor.torque_nm,
                                        "status": sensor.status, "lost_records": sensor.lost_records}
    if sensor.status:
        ok, detail = False, f"status {sensor.status:#010x}"
    elif not trips:
        ok, detail = False, "no record for a request of one (RDT sample count 1)"
    else:
        ok, detail = True, f"{rate_hz:.0f} records/s, reads {sensor.torque_nm:.3f} N·m unbiased"
    report.rows.append(CheckRow(sensor.label, ok, detail, *_median_p99_ms(trips)))


def _check_at_rest(hw: HardwareBackend, report: CheckReport) -> None:
    """The checks `run` makes at start-up with the drive off, each its own row."""
    b, motor, inner, outer = hw.bench, hw.motor, hw.inner, hw.outer
    beta = inner.angle_rad - outer.angle_rad
    plate_from_motor = motor.position_rad / hw.belt_ratio
    mismatch_deg = math.degrees(plate_from_motor - inner.angle_rad)
    report.at_rest = {"inner_deg": math.degrees(inner.angle_rad), "outer_deg": math.degrees(outer.angle_rad),
                      "deflection_deg": math.degrees(beta),
                      "spring_torque_model_nm": hw.model.torque_at(beta),
                      "motor_velocity_rad_s": motor.velocity_rad_s, "motor_vs_inner_deg": mismatch_deg}
    rows = report.rows
    limit = b.limits.rest_deflection_deg
    rows.append(CheckRow("deflection at rest", abs(math.degrees(beta)) <= limit,
                         f"{math.degrees(beta):.3f}° (limits.rest_deflection_deg = {limit:g}; model "
                         f"{hw.model.torque_at(beta):.3f} N·m)"))
    rows.append(CheckRow("motor at rest", abs(motor.velocity_rad_s) <= AT_REST_RAD_S,
                         f"{motor.velocity_rad_s:.3f} rad/s (at most {AT_REST_RAD_S:g})"))
    tol = b.motor.angle_tolerance_deg
    rows.append(CheckRow("motor / belt ratio vs inner plate", abs(mismatch_deg) <= tol,
                         f"{mismatch_deg:+.3f}° (motor.angle_tolerance_deg = {tol:g}; `bench zero` "
                         "sets motor.angle_offset_rad)"))


# -- devices opened without the drive: monitor and zero ---------------------------------------


@dataclass
class Reading:
    """One sample of the bench with the drive disabled."""

    t_s: float
    state: State
    tau_model_nm: float
    drive: str          # the drive's own word on its health


class Readings:
    """Every device of the bench open, the drive left disabled; `read()` one sample."""

    def __init__(self, bench_path: Path, params: ActuatorParams, bias: bool = True) -> None:
        self.hw = open_bench(bench_path, params)
        self.bias = bias
        self.t0 = time.perf_counter()

    def __enter__(self) -> Readings:
        hw = self.hw
        timeout = hw.bench.start_timeout_s
        try:
            hw.motor.open()
            hw.inner.open()
            hw.outer.open()
            hw.motor.start(timeout)
            hw.inner.wait_for_reading(timeout)
            hw.outer.wait_for_reading(timeout)
            if hw.sensor is not None:
                hw.sensor.open()
                hw.sensor.start_streaming()
                hw.sensor.wait_for_records(5, timeout)
                if self.bias:
                    hw.sensor.bias()
                    time.sleep(0.02)
                    hw.sensor.wait_for_records(5, timeout)
        except BaseException:
            hw.close()
            raise
        self.t0 = time.perf_counter()
        return self

    def __exit__(self, *exc: object) -> None:
        self.hw.close()

    def read(self) -> Reading:
        hw = self.hw
        motor, inner, outer, sensor = hw.motor, hw.inner, hw.outer, hw.sensor
        now = time.perf_counter()
        motor.request()
        inner.request()
        outer.request()
        motor.collect(now + motor.settings.timeout_ms * 1e-3)
        for enc in (inner, outer):
            assert enc.port is not None
            enc.port.timeout = enc.settings.timeout_ms * 1e-3
            enc.collect()
        if sensor is not None:
            sensor.poll()
        state = State(t_s=now - self.t0, motor_angle_rad=motor.position_rad,
                      motor_velocity_rad_s=motor.velocity_rad_s, motor_current_a=motor.current_a,
                      inner_angle_rad=inner.angle_rad, outer_angle_rad=outer.angle_rad,
                      sensor_torque_nm=sensor.torque_nm if sensor is not None else math.nan)
        # The backend's own per-tick checks: watchdogs, error words and bits, sensor status.
        state.faults = hw._check(state, time.perf_counter())
        drive = motor.describe_error() if motor.error else "off, healthy"
        if state.faults:
            drive = hw.fault_detail
            hw.faulted, hw.fault_detail = False, ""   # a monitor goes on: each sample says its own
        return Reading(state.t_s, state, hw.model.torque_at(state.deflection_rad), drive)


def monitor(bench_path: Path, params: ActuatorParams, on_reading: Callable[[Reading], None], *,
            seconds: float | None = None, rate_hz: float = 100.0, record: Path | None = None,
            bias: bool = True, on_rows: Callable[[list[tuple[Any, ...]]], None] | None = None) -> int:
    """Read the bench at rate_hz with the drive disabled until `seconds` pass (or Ctrl-C),
    handing every reading to on_reading, given `record` to an MCAP log, and given `on_rows` (a
    dashboard) in blocks of log rows; returns the count."""
    block: list[tuple[Any, ...]] = []
    recorder = bench_recorder(record, params, "monitor", {"rate_hz": rate_hz}) if record is not None else None
    reason = "completed"
    n = 0
    t = 0.0
    try:
        if recorder is not None:
            recorder.wait_ready()
        with Readings(bench_path, params, bias) as bench:
            record_bench(recorder, bench.hw)
            period = 1.0 / rate_hz
            start = time.perf_counter()
            while seconds is None or time.perf_counter() - start < seconds:
                reading = bench.read()
                t = reading.t_s
                on_reading(reading)
                row = _row(n, reading)
                if recorder is not None:
                    recorder.state(row)
                if on_rows is not None:
                    block.append(row)
                    if len(block) >= max(1, round(rate_hz / 10)):   # ~10 blocks a second
                        on_rows(block)
                        block = []
                n += 1
                time.sleep(max(0.0, start + n * period - time.perf_counter()))
    except KeyboardInterrupt:
        reason = "stopped (Ctrl-C)"
    except BaseException as e:
        reason = f"{type(e).__name__}: {e}"
        raise
    finally:
        if recorder is not None:
            recorder.close(reason, t_s=t, ticks=n)
    if on_rows is not None and block:
        on_rows(block)
    return n


def record_bench(recorder: Recorder | None, hw: HardwareBackend) -> None:
    if recorder is not None:
        recorder.event(0.0, "bench", station=hw.bench.name, bench_file=hw.bench.source)


def _row(n: int, r: Reading) -> tuple[Any, ...]:
    """A reading as a run log's row (STATE_FIELD_NAMES order): no setpoint, the drive off."""
    s = r.state
    values = {"tick": n, "t_s": r.t_s, "setpoint_mode": int(SetpointMode.OFF), "setpoint": math.nan,
              "tau_desired_nm": math.nan, "tau_model_nm": r.tau_model_nm, "tau_sensor_nm": s.sensor_torque_nm,
              "deflection_rad": s.deflection_rad, "inner_angle_rad": s.inner_angle_rad,
              "outer_angle_rad": s.outer_angle_rad, "motor_angle_rad": s.motor_angle_rad,
              "motor_velocity_rad_s": s.motor_velocity_rad_s, "velocity_estimate_rad_s": math.nan,
              "motor_current_a": s.motor_current_a, "command_mode": int(DriveMode.OFF), "faults": s.faults}
    return tuple(values.get(name, 0) for name in STATE_FIELD_NAMES)


def bench_recorder(path: Path, params: ActuatorParams, what: str, settings: dict[str, Any]) -> Recorder:
    run = {"protocol": what, "backend": "hw", "version": __version__,
           "started_utc": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
           "configuration": params.configuration_name or params.name, "parameters_file": params.source}
    return Recorder(path, metadata={"run": run}, attachments={},
                    config={"bench_tool": what, "settings": settings, "params": params.to_dict(),
                            "backend": "hw", "realtime": True, "version": __version__})


# -- zero -------------------------------------------------------------------------------------


@dataclass
class ZeroResult:
    path: Path
    backup: Path
    changes: dict[str, tuple[float, float]]   # dotted key → (old, new)
    sensor_offset_nm: float                   # what the torque sensor read at rest before its bias


def zero(bench_path: Path, params: ActuatorParams, window_s: float = 0.5) -> ZeroResult:
    """Take the plates' zeros, the motor's offset and the torque sensor's bias at rest and
    write them into the bench file: comments kept, each old value in a comment beside its new
    one, and the file as it was copied aside. Refused (nothing written) when anything moves."""
    with Readings(bench_path, params, bias=False) as bench:
        hw = bench.hw
        samples = []
        end = time.perf_counter() + window_s
        while time.perf_counter() < end:
            r = bench.read()
            if r.state.faults:
                raise StartUpCheckError(f"bench zero: {r.drive}; nothing written")
            samples.append(r.state)
            time.sleep(0.005)
        # Unwrapped: a plate resting at ±180° reads on both sides of the wrap.
        inner = np.degrees(np.unwrap([s.inner_angle_rad for s in samples]))
        outer = np.degrees(np.unwrap([s.outer_angle_rad for s in samples]))
        velocity = max(abs(s.motor_velocity_rad_s) for s in samples)
        torque = np.array([s.sensor_torque_nm for s in samples])
        moving = []
        for name, angles in (("inner plate", inner), ("outer plate", outer)):
            if np.ptp(angles) > REST_SPREAD_DEG:
                moving.append(f"{name} moved {np.ptp(angles):.3f}° in {window_s:g} s")
        if velocity > AT_REST_RAD_S:
            moving.append(f"motor at {velocity:.2f} rad/s")
        ts = hw.bench.torque_sensor
        # Its noise spans a few hundredths of a N·m: a drift between the window's halves, not
        # its spread, says that the load changes.
        half = len(torque) // 2
        drift = abs(float(torque[:half].mean() - torque[half:].mean())) if half else 0.0
        if ts is not None and drift > ts.bias_tolerance_nm:
            moving.append(f"torque sensor drifted {drift:.3f} N·m")
        if moving:
            raise StartUpCheckError(f"bench zero: not at rest ({'; '.join(moving)}); nothing written")
        sensor_offset = float(torque.mean()) if ts is not None else math.nan
        if hw.sensor is not None:
            hw.sensor.bias()   # the sensor holds it until its power is cut; `run` biases again
        b = hw.bench
        motor_mean = float(np.mean([s.motor_angle_rad for s in samples]))
        changes = {
            "encoders.inner.offset_deg": (b.encoders.inner.offset_deg,
                                          _wrap_deg(b.encoders.inner.offset_deg + float(inner.mean()))),
            "encoders.outer.offset_deg": (b.encoders.outer.offset_deg,
                                          _wrap_deg(b.encoders.outer.offset_deg + float(outer.mean()))),
            # The motor reads its angle with the old offset removed, relative to the inner plate's
            # new zero (where the plate now reads 0).
            "motor.angle_offset_rad": (b.motor.angle_offset_rad, b.motor.angle_offset_rad + motor_mean),
        }
    return _write_zero(bench_path, changes, sensor_offset)


def _wrap_deg(angle_deg: float) -> float:
    return math.remainder(angle_deg, 360.0)


def _write_zero(path: Path, changes: dict[str, tuple[float, float]], sensor_offset_nm: float) -> ZeroResult:
    stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    text = path.read_text()
    doc = tomlkit.parse(text)
    for key, (old, new) in changes.items():
        *tables, name = key.split(".")
        table: Any = doc
        for t in tables:
            if t not in table:
                table[t] = tomlkit.table()
            table = table[t]
        item = tomlkit.item(round(new, 9))
        # The key's own comment stays; an earlier zero's note gives way (its file was kept aside).
        before = table.get(name)
        said = before.trivia.comment.lstrip("# ") if hasattr(before, "trivia") else ""
        said = said.split("bench zero ")[0].rstrip(" ;")
        note = f"bench zero {stamp}; was {old!r}"
        item.comment(f"{said}; {note}" if said else note)
        table[name] = item
    if math.isfinite(sensor_offset_nm) and "torque_sensor" in doc:
        ts: Any = doc["torque_sensor"]
        ts.add(tomlkit.comment(f"bench zero {stamp}: read {sensor_offset_nm:+.4f} N·m at rest before its "
                               "bias (biased then; `run` biases it at every start-up)"))
    backup = path.with_name(f"{path.name}.before-zero-{stamp}")
    n = 1
    while backup.exists():
        backup = path.with_name(f"{path.name}.before-zero-{stamp}-{n}")
        n += 1
    try:
        shutil.copy2(path, backup)
    except OSError as e:   # a read-only folder: the old file kept nowhere, so nothing is written
        raise ConfigError(f"--bench: cannot keep {path} as {backup.name} ({e.strerror}); nothing "
                          "written") from e
    write_atomic(path, tomlkit.dumps(doc), "--bench")
    try:
        load_bench(path)
    except ConfigError as e:   # never leave a bench file that does not load: put the old one back
        shutil.copy2(backup, path)
        raise ConfigError(f"bench zero: the new values do not make a valid bench file ({e}); "
                          f"{path} is as it was") from e
    return ZeroResult(path, backup, changes, sensor_offset_nm)


# -- stop -------------------------------------------------------------------------------------


def stop(bench_path: Path, params: ActuatorParams) -> str:
    """Zero current and drive off, whatever state the last program left the drive in; what
    was done, in a few words. Only the drive is opened."""
    hw = open_bench(bench_path, params)
    motor = hw.motor
    timeout = hw.bench.start_timeout_s
    try:
        motor.open()
        done = motor.force_off(timeout)  # type: ignore[attr-defined]
        error = f"; it reports {motor.describe_error()}" if motor.error else ""
        return f"{motor.label}: {done}; now zero current and off{error}"
    finally:
        hw.close()


# -- drive parameters -----------------------------------------------------------------------


def _parameter_driver(bench_path: Path, params: ActuatorParams) -> tuple[HardwareBackend, InnfosDriver]:
    hw = open_bench(bench_path, params)
    motor = hw.motor
    if isinstance(motor, MitDriver) or not isinstance(motor, InnfosDriver):
        raise DeviceOperationError(f"{motor.label}: the MIT protocol has no parameter access over CAN "
                                   "(limits and gains are set in the drive's serial setup menu); nothing "
                                   "to dump or restore")
    return hw, motor


def dump_config(bench_path: Path, params: ActuatorParams, out: Path) -> dict[str, float]:
    """Read the drive's parameters and write them as TOML to `out`; returns them."""
    hw, motor = _parameter_driver(bench_path, params)
    timeout = hw.bench.start_timeout_s
    try:
        motor.open()
        motor.start(timeout)
        identity = motor.read_identity(timeout)
        values = motor.read_parameters(timeout)
    finally:
        hw.close()
    doc = tomlkit.document()
    stamp = dt.datetime.now(dt.UTC).isoformat(timespec="seconds")
    doc.add(tomlkit.comment(f"INNFOS drive parameters read by `rrsea-bench bench dump-config` from "
                            f"{motor.label}"))
    doc.add(tomlkit.comment(f"at {stamp} (rrsea-bench {__version__}). Vendor units: A, rpm, revolutions, "
                            "°C."))
    doc.add(tomlkit.comment("Write them back with `rrsea-bench bench restore-config FILE --bench BENCH`."))
    drive = tomlkit.table()
    drive.add("protocol", "innfos")
    drive.add("id", motor.settings.id)
    drive.add("serial", str(identity["serial"]))
    current_max = tomlkit.item(motor.current_max_a)
    current_max.comment("read-only: restore refuses a drive whose Current_Max differs")
    drive.add("current_max_a", current_max)
    doc.add("drive", drive)
    table = tomlkit.table()
    for name, value in values.items():
        # 7 significant digits, a float32's (the SDK's arithmetic): within the encoding's step.
        table.add(name, float(f"{value:.7g}"))
    doc.add("parameters", table)
    write_atomic(out, tomlkit.dumps(doc), "-o")
    return values


@dataclass
class RestoreResult:
    written: dict[str, tuple[float, float]]   # name → (drive's old value, restored value)
    unchanged: int
    saved: bool


def restore_config(bench_path: Path, params: ActuatorParams, file: Path, *, save: bool = False,
                   any_drive: bool = False) -> RestoreResult:
    """Write the parameters of a dump-config file into the drive, read each back to check it;
    only those that differ are written. The drive must be off; another drive (serial) is
    refused unless `any_drive`."""
    table = read_toml(file)
    unknown = set(table) - {"drive", "parameters"}
    if unknown:
        raise ConfigError(f"{file}: unknown table '{sorted(unknown)[0]}' (known: drive, parameters)")
    drive = table.get("drive", {})
    wanted = table.get("parameters")
    if not isinstance(drive, dict) or drive.get("protocol") != "innfos" or not isinstance(wanted, dict):
        raise ConfigError(f"{file}: not a dump-config file of an INNFOS drive ([drive] protocol = \"innfos\" "
                          "and a [parameters] table)")
    for name, value in wanted.items():
        if name not in innfos.PARAMS:
            raise ConfigError(f"{file}: unknown key 'parameters.{name}' (known: {', '.join(innfos.PARAMS)})")
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise ConfigError(f"{file}: 'parameters.{name}' must be a finite number, got {value!r}")
    hw, motor = _parameter_driver(bench_path, params)
    timeout = hw.bench.start_timeout_s
    written: dict[str, tuple[float, float]] = {}
    try:
        motor.open()
        motor.start(timeout)
        identity = motor.read_identity(timeout)
        if identity["powered"]:
            raise StartUpCheckError(f"{motor.label}: powered on; settings are restored with the drive off "
                               "(`rrsea-bench bench stop`)")
        if not any_drive and str(drive.get("serial", "")) not in ("", identity["serial"]):
            raise ConfigError(f"{file}: read from drive serial {drive['serial']}, this is "
                              f"{identity['serial']} (--any-drive restores it anyway)")
        if "current_max_a" in drive and abs(float(drive["current_max_a"]) - motor.current_max_a) > 1 / 256:
            raise ConfigError(f"{file}: Current_Max {drive['current_max_a']} A, this drive's is "
                              f"{motor.current_max_a:g} A: its current values would mean other currents")
        now = motor.read_parameters(timeout)
        limits = hw.bench.limits
        # What the drive may be told beside what its encoding carries: never a limit above the
        # drive's own Current_Max or the bench file's [limits], nor a negative one.
        safe = {"current_limit_a": (0.0, min(motor.current_max_a, limits.current_a),
                                    f"the drive's Current_Max {motor.current_max_a:g} A and the bench "
                                    f"file's limits.current_a {limits.current_a:g} A"),
                "velocity_limit_rpm": (0.0, limits.velocity_rad_s * 60.0 / (2.0 * math.pi),
                                       f"the bench file's limits.velocity_rad_s {limits.velocity_rad_s:g} "
                                       "rad/s, motor side")}
        # What would be written: a value the drive already holds is not sent, nor judged.
        quantum = {name: innfos.quantum(innfos.PARAMS[name], motor.current_max_a) for name in wanted}
        changing = {name for name, value in wanted.items() if abs(now[name] - float(value)) > quantum[name]}
        for name, value in wanted.items():  # every value checked before anything is written
            lo, hi = innfos.value_range(innfos.PARAMS[name], motor.current_max_a)
            if not lo <= float(value) <= hi:
                raise ConfigError(f"{file}: 'parameters.{name}' = {value:g} is beyond what the drive's "
                                  f"encoding carries ({lo:g} to {hi:g}); nothing was written")
            if name in safe and name in changing and not safe[name][0] <= float(value) <= safe[name][1]:
                lo, hi, why = safe[name]
                raise ConfigError(f"{file}: 'parameters.{name}' = {value:g} is outside {lo:g} to {hi:.4g} "
                                  f"({why}); nothing was written")
        _check_drive_settings(file, {**now, **{k: float(v) for k, v in wanted.items()}}, changing)
        for name, value in wanted.items():
            if name not in changing:
                continue
            motor.write_parameter(name, float(value), timeout)
            written[name] = (now[name], float(value))
        if written:
            after = motor.read_parameters(timeout)
            for name, (_, value) in written.items():
                if abs(after[name] - value) > innfos.quantum(innfos.PARAMS[name], motor.current_max_a):
                    raise DeviceOperationError(f"{motor.label}: {name} reads {after[name]:g} after "
                                               f"writing {value:g}")
            if save:
                motor.save_parameters(timeout)
    finally:
        hw.close()
    return RestoreResult(written, len(wanted) - len(written), save and bool(written))


# Settings that only make sense together: a band's low end below its high end, a protection's
# recovery below its trip, gains and filters of the right sign.
_BANDS = (("position_limit_low_rev", "position_limit_high_rev"),
          ("velocity_loop_output_low", "velocity_loop_output_high"),
          ("position_loop_output_low", "position_loop_output_high"),
          ("motor_recover_temperature_c", "motor_protect_temperature_c"),
          ("inverter_recover_temperature_c", "inverter_protect_temperature_c"))
_NOT_NEGATIVE = ("current_loop_p", "current_loop_i", "velocity_loop_p", "velocity_loop_i",
                 "position_loop_p", "position_loop_i")
_POSITIVE = ("current_filter_bandwidth", "velocity_filter_bandwidth", "position_filter_bandwidth")


def _check_drive_settings(file: Path, values: dict[str, float], changing: set[str]) -> None:
    """The drive's settings as they would be after the restore, where one of them changes:
    a band the wrong way round, a negative gain or a filter of no bandwidth is refused (the
    drive would take it, and misbehave). Raises ConfigError naming the file and key."""
    for low, high in _BANDS:
        if {low, high} & changing and low in values and high in values and not values[low] < values[high]:
            raise ConfigError(f"{file}: 'parameters.{low}' = {values[low]:g} is not below "
                              f"'parameters.{high}' = {values[high]:g}; nothing was written")
    for name in changing:
        if (name in _NOT_NEGATIVE and values[name] < 0.0) or (name in _POSITIVE and values[name] <= 0.0):
            sign = "negative" if name in _NOT_NEGATIVE else "not positive"
            raise ConfigError(f"{file}: 'parameters.{name}' = {values[name]:g} is {sign}; "
                              "nothing was written")
