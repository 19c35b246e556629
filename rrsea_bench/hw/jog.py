"""`bench jog`: a short, limited move through the run's own loop, controller, recorder and
safety: the backend's start-up checks first (a drive that fails them is never enabled), its
safety limits and watchdogs every tick, ramped in and out, the safe stop at the end.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rrsea_bench.control.cascade import Commander, make_controller
from rrsea_bench.control.loop import ControlLoop
from rrsea_bench.errors import BenchError, ConfigError, RunAborted
from rrsea_bench.hw.backend import HardwareBackend
from rrsea_bench.hw.tools import bench_recorder, open_bench, record_bench
from rrsea_bench.model.params import ActuatorParams
from rrsea_bench.protocol import Signal
from rrsea_bench.runner import StopSignals, close_log
from rrsea_bench.types import Command, DriveMode, SetpointMode, State

MAX_JOG_DEG = 30.0           # a jog is a short move; a longer one is a protocol
MAX_JOG_S = 30.0
DEFAULT_SPEED_DEG_S = 10.0   # plate side


@dataclass(frozen=True)
class JogRequest:
    """One of: to_deg / by_deg (the inner plate, in the bench's frame) or torque_nm for for_s."""

    to_deg: float | None = None
    by_deg: float | None = None
    torque_nm: float | None = None
    for_s: float = 1.0
    speed_deg_s: float = DEFAULT_SPEED_DEG_S
    hold_s: float = 0.5
    ramp_s: float = 0.2
    stay: bool = False   # a position jog goes back to where it started unless told to stay

    def validate(self) -> None:
        given = [x is not None for x in (self.to_deg, self.by_deg, self.torque_nm)]
        if sum(given) != 1:
            raise ConfigError("bench jog: give exactly one of --to DEG, --by DEG, --torque NM")
        options = {"to_deg": "--to", "by_deg": "--by", "torque_nm": "--torque", "for_s": "--for",
                   "speed_deg_s": "--speed", "hold_s": "--hold", "ramp_s": "--ramp"}
        for name, option in options.items():
            value = getattr(self, name)
            if value is not None and not math.isfinite(value):
                raise ConfigError(f"bench jog: {option} {value} is not a finite number")
        if not 0.0 < self.speed_deg_s <= 90.0:
            raise ConfigError(f"bench jog: --speed {self.speed_deg_s:g} °/s is out of range (0, 90]")
        for name, value in (("--for", self.for_s), ("--hold", self.hold_s), ("--ramp", self.ramp_s)):
            if not 0.0 <= value <= MAX_JOG_S:
                raise ConfigError(f"bench jog: {name} {value:g} s is out of range [0, {MAX_JOG_S:g}]")


class _MotorPositionCommander(Commander):
    """The jog's position move: the setpoint is the motor angle to hold (rad, at the drive's
    output, the bench's frame), sent to the drive's own position loop."""

    def command(self, mode: int, value: float, state: State) -> Command:
        super().command(SetpointMode.OFF, value, state)   # keeps the torque estimate current
        return Command(DriveMode.POSITION, position_rad=value)


@dataclass
class JogResult:
    mcap: Path
    reason: str
    ticks: int
    start_inner_deg: float
    target_inner_deg: float
    end_deflection_deg: float = math.nan   # β when the jog ended (the drive's friction may hold it)


def _smooth_move(start: float, end: float, duration_s: float, dt_s: float) -> np.ndarray:
    """From start to end with zero velocity at both ends (a half cosine)."""
    n = max(1, round(duration_s / dt_s))
    s = 0.5 - 0.5 * np.cos(np.pi * np.arange(1, n + 1) / n)
    return start + (end - start) * s


def jog(bench_path: Path, params: ActuatorParams, request: JogRequest, mcap: Path) -> JogResult:
    """A short, limited move through the run's loop: the backend's start-up checks first (a
    drive that fails them is never enabled), its safety limits and watchdogs on every tick,
    ramped in and out, recorded to `mcap`. A fault after enabling raises RunAborted (the
    drive brought to zero current and powered off, the log finished with the reason)."""
    request.validate()
    backend = open_bench(bench_path, params)
    b = backend.bench
    dt_s = 1.0 / params.controller.loop_rate_hz
    if request.torque_nm is not None and abs(request.torque_nm) > b.limits.torque_nm:
        raise ConfigError(f"bench jog: --torque {request.torque_nm:g} N·m is beyond the bench's "
                          f"limits.torque_nm = {b.limits.torque_nm:g}")
    recorder = bench_recorder(mcap, params, "jog", dataclasses.asdict(request))
    reason = "completed"
    loop: ControlLoop | None = None
    enabled = False
    start_deg = target_deg = end_deflection_deg = math.nan
    with StopSignals() as stop_signals:
        try:
            try:
                recorder.wait_ready()
                record_bench(recorder, backend)
                backend.configure()   # the start-up checks of `run`; the drive stays off if one fails
                try:
                    start_deg = math.degrees(backend.inner.angle_rad)
                    signal, mode, commander, target_deg = _jog_signal(backend, params, request, dt_s,
                                                                      start_deg)
                    recorder.event(0.0, "jog", mode=mode.name.lower(), start_inner_deg=start_deg,
                                   target_inner_deg=target_deg,
                                   setpoint=("motor angle, rad (position mode)" if mode == SetpointMode.OFF
                                             else "spring torque, N·m"))
                    backend.activate()
                    enabled = True
                    loop = ControlLoop(backend, backend.clock(), commander, signal, mode, recorder, dt_s)
                    loop.run()
                    end_deflection_deg = math.degrees(backend.inner.angle_rad - backend.outer.angle_rad)
                finally:
                    stop_signals.hold()
                    try:
                        backend.deactivate()
                    finally:
                        backend.close()
            except KeyboardInterrupt:
                reason = "interrupted (Ctrl-C)"
                raise
            except BaseException as e:
                reason = f"{type(e).__name__}: {e}"
                raise
            finally:
                stop_signals.hold()
                close_log(recorder, reason, loop, backend, finish=True)
        except BenchError as e:
            if not enabled or isinstance(e, RunAborted):
                raise
            raise RunAborted(str(e)) from e
    return JogResult(mcap, reason, loop.tick if loop else 0, start_deg, target_deg, end_deflection_deg)


def _jog_signal(backend: HardwareBackend, params: ActuatorParams, request: JogRequest, dt_s: float,
                start_deg: float) -> tuple[Signal, SetpointMode, Commander, float]:
    """The jog's reference on the tick grid, its mode and commander, and the plate's target."""
    belt = params.drive.belt_ratio
    if request.torque_nm is not None:
        tau = request.torque_nm
        # Held on a locked output, the spring's torque is the drive's through the belt: a
        # torque the clamped current cannot make would never be reached, only pushed against.
        needed_a = abs(tau) / (belt * params.drive.torque_constant_nm_per_a)
        clamp_a = backend.safety.current_a if backend.safety is not None else math.inf
        if needed_a > clamp_a:
            raise ConfigError(f"bench jog: --torque {tau:g} N·m needs {needed_a:.3g} A at the drive, beyond "
                              f"its {clamp_a:.3g} A (the least of the bench's "
                              "limits.current_a, the parameter file's drive.current_limit_a and the "
                              "drive's own range)")
        ramp = max(1, round(request.ramp_s / dt_s))
        hold = max(1, round(request.for_s / dt_s))
        rest = max(1, round(0.1 / dt_s))
        values = np.concatenate([tau * np.arange(1, ramp + 1) / ramp, np.full(hold, tau),
                                 tau * (1.0 - np.arange(1, ramp + 1) / ramp), np.zeros(rest)])
        phase = np.repeat(np.arange(4, dtype=np.int32), [ramp, hold, ramp, rest])
        signal = Signal(value=values, phase=phase, phase_names=("ramp in", "hold", "ramp out", "rest"))
        return signal, SetpointMode.TORQUE, Commander(make_controller(params), belt), math.nan
    target_deg = request.to_deg if request.to_deg is not None else start_deg + (request.by_deg or 0.0)
    move_deg = target_deg - start_deg
    if abs(move_deg) > MAX_JOG_DEG:
        raise ConfigError(f"bench jog: a move of {move_deg:+.4g}° at the plate is more than a jog "
                          f"(at most {MAX_JOG_DEG:g}°); use a protocol")
    motor_start = backend.motor.position_rad
    motor_end = motor_start + belt * math.radians(move_deg)
    # A half cosine peaks at π/2 times its mean speed: --speed bounds the peak.
    duration = max(0.2, abs(move_deg) / request.speed_deg_s * math.pi / 2)
    move = _smooth_move(motor_start, motor_end, duration, dt_s)
    held = np.full(max(1, round(request.hold_s / dt_s)), motor_end)
    # Back to the start unless told to stay: a locked output held deflected by the motor's
    # friction would fail the next start-up check.
    back = (np.empty(0) if request.stay else
            np.concatenate([_smooth_move(motor_end, motor_start, duration, dt_s),
                            np.full(max(1, round(0.2 / dt_s)), motor_start)]))
    values = np.concatenate([move, held, back])
    phase = np.repeat(np.arange(3, dtype=np.int32), [move.size, held.size, back.size])
    signal = Signal(value=values, phase=phase, phase_names=("move", "hold", "back"))
    return signal, SetpointMode.OFF, _MotorPositionCommander(make_controller(params), belt), target_deg
