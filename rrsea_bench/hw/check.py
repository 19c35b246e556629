"""`bench check`: the start-up checks without enabling the drive, every device in turn (identity,
error words, readings at rest, round trips), and whether the drive's gains can hold the spring."""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rrsea_bench.devices import netft
from rrsea_bench.errors import BackendError
from rrsea_bench.hw.backend import HardwareBackend
from rrsea_bench.hw.bench import LimitsBench
from rrsea_bench.hw.encoders import AksimEncoder, align_turns
from rrsea_bench.hw.tools import open_bench
from rrsea_bench.model.params import ActuatorParams
from rrsea_bench.model.spring import SpringModel
from rrsea_bench.types import Outcome

AT_REST_RAD_S = 0.5          # motor velocity at rest, as the start-up check (hw/backend.py)

log = logging.getLogger(__name__)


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
    align_turns(inner, outer)
    beta = inner.angle_rad - outer.angle_rad
    plate_from_motor = motor.position_rad / hw.belt_ratio
    mismatch_deg = math.degrees(math.remainder(plate_from_motor - inner.angle_rad, 2.0 * math.pi))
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


def _median_p99_ms(values: list[float]) -> tuple[float, float]:
    if not values:
        return math.nan, math.nan
    median, p99 = np.percentile(values, [50, 99])
    return float(median) * 1e3, float(p99) * 1e3
