"""The `hw` backend: a real bench, as its bench file describes it.

Each tick: requests to the encoders, then every answer collected until the bench's reply
wait runs out (the drive was asked right after the last command, so its answer is usually
in; with `encoders.ask_ahead` so were the encoders); a device not heard from within its
timeout is a watchdog fault.
configure runs the start-up checks with the drive off; deactivate ramps the current to zero
(at once after a fault), then the drive is disabled and powered off.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import time
from collections.abc import Callable
from typing import Any

from rrsea_bench.backend.base import Backend, BackendOptions
from rrsea_bench.backend.safety import FollowingWatchdog, PassivityWatchdog, SafetyLimits, WindingWatchdog
from rrsea_bench.errors import BackendConfigError, BackendError, DeviceOperationError, StartUpCheckError
from rrsea_bench.hw.bench import Bench, load_bench
from rrsea_bench.hw.encoders import AksimEncoder, align_turns
from rrsea_bench.hw.innfos_motor import InnfosDriver
from rrsea_bench.hw.mit_motor import MitDriver
from rrsea_bench.hw.motors import MotorDriver
from rrsea_bench.hw.netft import NetFtSensor
from rrsea_bench.hw.plugin import OPTIONS
from rrsea_bench.hw.realtime import apply as apply_realtime
from rrsea_bench.model.spring import SpringModel
from rrsea_bench.types import ZERO_CURRENT, Command, DriveMode, Fault, State

logger = logging.getLogger(__name__)

DRIVERS: dict[str, type[MotorDriver]] = {"innfos": InnfosDriver, "mit": MitDriver}

_AT_REST_RAD_S = 0.5   # start-up: the motor must be (nearly) still before the sensor is biased


class HardwareBackend(Backend):
    name = "hw"
    realtime = True
    OPTIONS = OPTIONS

    def __init__(self, options: BackendOptions) -> None:
        super().__init__(options)
        bench_path = self.option_values["bench_path"]
        if bench_path is None:
            raise BackendConfigError("--backend hw needs --bench FILE (`rrsea-bench twin --write-bench FILE` "
                               "writes one that reaches the device twins)")
        self.bench: Bench = load_bench(bench_path)
        p = options.params
        b = self.bench
        self.dt_s = 1.0 / p.controller.loop_rate_hz
        self.belt_ratio = p.drive.belt_ratio
        self.model = SpringModel.from_params(p.spring)
        self.safety_model = self.model
        self.safety = SafetyLimits.from_settings(self.model, b.limits, p.drive.current_limit_a)
        self.following = FollowingWatchdog.from_settings(b.limits)
        self.winding = WindingWatchdog.from_settings(p.thermal, b.limits)
        self.passivity = PassivityWatchdog.from_settings(self.model, b.limits)
        wait_s = b.reply_wait_ms * 1e-3
        self.motor: MotorDriver = DRIVERS[b.motor.protocol](b.motor, p.drive.torque_constant_nm_per_a)
        self.inner = AksimEncoder("inner", b.encoders.inner, wait_s)
        self.outer = AksimEncoder("outer", b.encoders.outer, wait_s)
        self.sensor = NetFtSensor(b.torque_sensor) if b.torque_sensor is not None else None
        self.reply_wait_s = wait_s
        self.ask_ahead = b.encoders.ask_ahead
        self._stop_failed = False
        self._undo_realtime: Callable[[], None] | None = None
        # Position mode's spring feed-forward (`_spring_feed_forward_nm`): the latest state, the
        # motor-to-inner-plate relation fixed when position mode begins, the bench's current
        # limit as torque at the drive.
        self._state: State | None = None
        self._motor_minus_belt_inner_rad = math.nan
        self._feed_forward_limit_nm = self.safety.current_a * p.drive.torque_constant_nm_per_a

    # -- lifecycle -------------------------------------------------------------------------

    def _on_configure(self) -> None:
        try:
            # The calling thread is the loop's: scheduled as the bench asks before any device is
            # touched, so that a system that refuses stops the run with the drive never enabled.
            if self.bench.realtime.requested:
                self._undo_realtime = apply_realtime(self.bench.realtime, f"{self.bench.source}: realtime")
            self.motor.open()
            self.inner.open()
            self.outer.open()
            if self.sensor is not None:
                self.sensor.open()
            self._start_up_checks()
        except BaseException:
            self._on_close()
            raise

    def _on_activate(self) -> None:
        self.motor.enable()
        # Fresh replies from every device, so that the watchdogs start from now.
        timeout = self.bench.start_timeout_s
        if self.sensor is not None:
            self.sensor.wait_for_records(1, timeout)
        self.inner.wait_for_reading(timeout)
        self.outer.wait_for_reading(timeout)
        self.motor.wait_for_state(timeout)
        if self.ask_ahead:  # the first tick's readings
            self.inner.request()
            self.outer.request()

    def _read(self) -> State:
        motor, inner, outer, sensor = self.motor, self.inner, self.outer, self.sensor
        now = time.perf_counter()
        motor.request()  # unless the one sent after the last command is still out
        if not self.ask_ahead:
            inner.request()
            outer.request()
        deadline = now + self.reply_wait_s
        motor.collect(deadline)
        inner.collect(deadline)
        outer.collect(deadline)
        if sensor is not None:
            sensor.poll()
        state = State(
            t_s=now,
            motor_angle_rad=motor.position_rad,
            motor_velocity_rad_s=motor.velocity_rad_s,
            motor_current_a=motor.current_a,
            inner_angle_rad=inner.angle_rad,
            outer_angle_rad=outer.angle_rad,
            sensor_torque_nm=sensor.torque_nm if sensor is not None else math.nan,
            drive_temperature_c=motor.temperature_c,
        )
        state.faults = self._check(state, time.perf_counter())
        self._state = state
        return state

    def settings(self) -> dict[str, Any]:
        return {"bench": dataclasses.asdict(self.bench), "station": self.bench.name,
                "timing_limits": dataclasses.asdict(self.bench.timing)}

    def _write(self, command: Command) -> None:
        if command.mode == DriveMode.POSITION:
            self.motor.command(command, self._spring_feed_forward_nm(command.position_rad))
        else:
            self.motor.command(command)
        self.motor.request()  # the answer travels while the loop sleeps
        if self.ask_ahead:
            self.inner.request()
            self.outer.request()

    def _spring_feed_forward_nm(self, motor_target_rad: float) -> float:
        """The torque at the drive's output that holding `motor_target_rad` takes by the model:
        τ_e at the deflection the target implies, through the belt, within the bench's current
        limit; 0 while a reading it needs is missing. Called once a tick in position mode."""
        state = self._state
        if state is None:
            return 0.0
        n = self.belt_ratio
        last = self.last_command
        if last is None or last.mode != DriveMode.POSITION or self._motor_minus_belt_inner_rad != \
                self._motor_minus_belt_inner_rad:
            # motor.angle_offset_rad aligns the drive with the inner plate only to within
            # motor.angle_tolerance_deg, and a degree of deflection is up to 2 N·m: the relation
            # is fixed from the readings when position mode begins, as the commander fixes its
            # own (control/cascade.py), so that the deflection below is its β_d to rounding.
            self._motor_minus_belt_inner_rad = state.motor_angle_rad - n * state.inner_angle_rad
        # The model knows the deflection only from the commanded angle and the outer encoder:
        # the inner plate where the target puts it (a rigid belt) minus the outer plate where it
        # is now. What the spring really carries there (its hysteresis, a unit off its drawing)
        # and the drive's friction are the PD's to hold.
        beta = (motor_target_rad - self._motor_minus_belt_inner_rad) / n - state.outer_angle_rad
        torque = self.model.torque_at(beta) / n
        limit = self._feed_forward_limit_nm
        if torque > limit:
            return limit
        if torque < -limit:
            return -limit
        return torque if torque == torque else 0.0   # NaN: a reading missing this tick

    def _safe_stop(self) -> None:
        """Ramp the current to zero over the bench's ramp time (at once after a fault); the
        last current sent is zero. If it cannot be sent, say so: the log must not claim it.
        A drive never enabled (an activation that failed) gets no current command: for an INNFOS
        drive that would power it on; it is only powered off."""
        if self.motor.mode == DriveMode.OFF:
            return
        try:
            try:
                if not self.faulted:
                    self._ramp_down()
            finally:
                self.motor.command(ZERO_CURRENT)
        except BackendError as e:
            self._stop_failed = True
            after = f" (after {self.fault_detail})" if self.fault_detail else ""
            raise DeviceOperationError(f"could not command zero current: {e}{after}") from e

    def _on_deactivate(self) -> None:
        try:
            self.motor.disable()
        except BackendError as e:
            if not self._stop_failed:  # else that error, already on its way, says it first
                raise DeviceOperationError(f"could not power the drive off: {e}") from e

    def _on_close(self) -> None:
        for close in (self.motor.close, self.inner.close, self.outer.close,
                      self.sensor.close if self.sensor is not None else None):
            if close is not None:
                # Closing goes on through every device; a port that will not close has nothing
                # left to tell the run.
                with contextlib.suppress(Exception):
                    close()
        if self._undo_realtime is not None:
            self._undo_realtime()
            self._undo_realtime = None

    # -- checks -----------------------------------------------------------------------------

    def _narrow_to_drive(self) -> None:
        """The current clamp becomes the strictest of the bench file's limits.current_a, the
        parameter file's drive.current_limit_a and the drive's own range (INNFOS Current_Max,
        MIT t_max / k_t): a command beyond that range would be clipped by the drive, so the
        controller's limit and the current checks would judge a current never sent."""
        drive_a, safety = self.motor.current_range_a, self.safety
        assert safety is not None  # set in __init__
        if drive_a < safety.current_a:
            logger.info("%s: its range is %.4g A, below the bench's current limit %.4g A: commands "
                        "are clamped to %.4g A", self.motor.label, drive_a, safety.current_a, drive_a)
            self.safety = dataclasses.replace(safety, current_a=drive_a)
            self._feed_forward_limit_nm = drive_a * self.motor.k_m

    def _start_up_checks(self) -> None:
        """Every device answers, nothing is loaded, motor and inner plate agree, the torque
        sensor reads zero after its bias. One line naming the device if not; the drive stays off."""
        b = self.bench
        motor, inner, outer, sensor = self.motor, self.inner, self.outer, self.sensor
        motor.start(b.start_timeout_s)
        self._narrow_to_drive()
        if motor.error:
            raise StartUpCheckError(f"{motor.label}: {motor.describe_error()} at start-up; "
                                    "the drive stays off")
        inner.wait_for_reading(b.start_timeout_s)
        outer.wait_for_reading(b.start_timeout_s)
        align_turns(inner, outer)
        beta = inner.angle_rad - outer.angle_rad
        if abs(beta) > math.radians(b.limits.rest_deflection_deg):
            raise StartUpCheckError(f"encoders: deflection {math.degrees(beta):.2f}° with the drive off "
                               f"(limits.rest_deflection_deg = {b.limits.rest_deflection_deg:g}): "
                               "something loads the actuator, or the encoder offsets are wrong")
        if abs(motor.velocity_rad_s) > _AT_REST_RAD_S:
            raise StartUpCheckError(f"{motor.label}: moving at {motor.velocity_rad_s:.2f} rad/s at start-up")
        plate_from_motor = motor.position_rad / self.belt_ratio
        # Within a plate's turn: a multi-turn drive counts the turns a free output made.
        mismatch = math.degrees(math.remainder(plate_from_motor - inner.angle_rad, 2.0 * math.pi))
        if abs(mismatch) > b.motor.angle_tolerance_deg:
            raise StartUpCheckError(
                f"{motor.label}: angle / belt ratio {math.degrees(plate_from_motor):.2f}° disagrees with "
                f"{inner.label} {math.degrees(inner.angle_rad):.2f}° by {mismatch:.2f}° (tolerance "
                f"motor.angle_tolerance_deg = {b.motor.angle_tolerance_deg:g}°; check the belt and "
                "motor.angle_offset_rad)")
        if sensor is not None:
            ts = b.torque_sensor
            assert ts is not None
            sensor.start_streaming()
            sensor.wait_for_records(5, b.start_timeout_s)
            sensor.bias()
            time.sleep(0.02)
            sensor.poll()
            sensor.wait_for_records(20, b.start_timeout_s)
            if sensor.status:
                raise StartUpCheckError(f"{sensor.label}: status {sensor.status:#010x} at start-up")
            if not abs(sensor.torque_nm) <= ts.bias_tolerance_nm:
                raise StartUpCheckError(f"{sensor.label}: reads {sensor.torque_nm:.3f} N·m after the bias "
                                        "at rest (torque_sensor.bias_tolerance_nm = "
                                        f"{ts.bias_tolerance_nm:g})")

    def _check(self, state: State, now_s: float) -> int:
        """Fault flags for this tick; the first problem found goes into fault_detail."""
        faults = 0
        problems: list[str] = []
        m = self.motor
        silent = m.watchdog.silent_for_s(now_s)
        if silent > m.settings.timeout_ms * 1e-3:
            faults |= Fault.TIMEOUT
            problems.append(f"{m.label}: no reply for {silent * 1e3:.1f} ms ({m.late_replies} late, "
                            f"{m.garbled_frames} garbled)")
        if m.error:
            faults |= Fault.DRIVE
            problems.append(f"{m.label}: {m.describe_error()}")
        for enc in (self.inner, self.outer):
            if enc.error:
                faults |= Fault.ENCODER
                problems.append(f"{enc.label}: {enc.problem}")
            elif (silent := enc.watchdog.silent_for_s(now_s)) > enc.settings.timeout_ms * 1e-3:
                faults |= Fault.ENCODER if enc.bad_replies else Fault.TIMEOUT
                problems.append(f"{enc.label}: no valid reply for {silent * 1e3:.1f} ms "
                                f"(last: {enc.problem})")
        s = self.sensor
        if s is not None:
            if s.status:
                faults |= Fault.TORQUE_SENSOR
                problems.append(f"{s.label}: status {s.status:#010x}")
            elif now_s - s.last_record_s > s.settings.timeout_ms * 1e-3:
                faults |= Fault.TIMEOUT
                problems.append(f"{s.label}: no record for {(now_s - s.last_record_s) * 1e3:.1f} ms "
                                f"({s.lost_records} lost)")
        if faults:  # the safety limits are the base's to check, on a state without faults
            self.note_fault(now_s, problems[0])
        return faults

    def _ramp_down(self) -> None:
        last = self.last_command
        if last is None:
            return
        start = last.current_a if last.mode == DriveMode.CURRENT else self.motor.current_a
        if not math.isfinite(start) or start == 0.0:
            return
        steps = max(1, round(self.bench.motor.ramp_s / self.dt_s))
        t = time.perf_counter()
        for i in range(1, steps):
            self.motor.command(Command(DriveMode.CURRENT, current_a=start * (1.0 - i / steps)))
            self.motor.drain()
            t += self.dt_s
            time.sleep(max(0.0, t - time.perf_counter()))

