"""`bench monitor`: every device of the bench open, the drive left disabled, read at a rate (and,
given a file, logged as a run is)."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rrsea_bench.hw.tools import bench_recorder, open_bench, record_bench
from rrsea_bench.log.schema import STATE_FIELD_NAMES
from rrsea_bench.model.params import ActuatorParams
from rrsea_bench.types import DriveMode, SetpointMode, State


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


def _row(n: int, r: Reading) -> tuple[Any, ...]:
    """A reading as a run log's row (STATE_FIELD_NAMES order): no setpoint, the drive off."""
    s = r.state
    values = {"tick": n, "t_s": r.t_s, "setpoint_mode": int(SetpointMode.OFF), "setpoint": math.nan,
              "tau_desired_nm": math.nan, "tau_model_nm": r.tau_model_nm, "tau_sensor_nm": s.sensor_torque_nm,
              "deflection_rad": s.deflection_rad, "inner_angle_rad": s.inner_angle_rad,
              "outer_angle_rad": s.outer_angle_rad, "motor_angle_rad": s.motor_angle_rad,
              "motor_velocity_rad_s": s.motor_velocity_rad_s, "velocity_estimate_rad_s": math.nan,
              "motor_current_a": s.motor_current_a, "command_mode": int(DriveMode.OFF), "faults": s.faults,
              "drive_temperature_c": s.drive_temperature_c}
    return tuple(values.get(name, 0) for name in STATE_FIELD_NAMES)
