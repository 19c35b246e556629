"""Safety limits checked every tick on every backend: current, torque, deflection, velocity,
a drive that does not follow its position or velocity setpoint, a winding too hot, and an
output that gives out energy of its own (the passivity observer)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from rrsea_bench.model.spring import SpringModel
from rrsea_bench.model.thermal import ThermalParams, WindingTemperature
from rrsea_bench.types import Command, DriveMode, State


class LimitSettings(Protocol):
    """What a parameter file's [safety] table and a bench file's [limits] table both give
    (read-only: both are frozen dataclasses)."""

    @property
    def current_a(self) -> float: ...
    @property
    def torque_nm(self) -> float: ...
    @property
    def deflection_fraction(self) -> float: ...
    @property
    def velocity_rad_s(self) -> float: ...
    @property
    def following_error_deg(self) -> float: ...
    @property
    def following_time_ms(self) -> float: ...
    @property
    def winding_limit_c(self) -> float: ...
    @property
    def passivity_margin_j(self) -> float | None: ...


@dataclass(frozen=True)
class SafetyLimits:
    """Exceeding any of these is a safe stop; the commanded current is clamped to current_a."""

    current_a: float
    torque_nm: float
    deflection_min_rad: float
    deflection_max_rad: float
    velocity_rad_s: float

    @classmethod
    def from_model(cls, model: SpringModel, *, current_a: float, torque_nm: float,
                   deflection_fraction: float, velocity_rad_s: float) -> SafetyLimits:
        """Deflection limits a fraction of the spring's working space (short of its extension limit)."""
        lo, hi = model.deflection_limits_rad()
        return cls(current_a, torque_nm, deflection_fraction * lo, deflection_fraction * hi, velocity_rad_s)

    @classmethod
    def from_settings(cls, model: SpringModel, settings: LimitSettings,
                      drive_current_limit_a: float) -> SafetyLimits:
        """A [safety] or [limits] table; the current never above what the drive itself allows."""
        return cls.from_model(model, current_a=min(settings.current_a, drive_current_limit_a),
                              torque_nm=settings.torque_nm, deflection_fraction=settings.deflection_fraction,
                              velocity_rad_s=settings.velocity_rad_s)

    def clamp_current(self, current_a: float) -> float:
        limit = self.current_a
        return limit if current_a > limit else -limit if current_a < -limit else current_a

    def violation(self, state: State, tau_model_nm: float) -> str:
        """What limit the state exceeds, '' if none. A non-finite reading exceeds every limit."""
        beta = state.deflection_rad
        if not self.deflection_min_rad <= beta <= self.deflection_max_rad:
            lo, hi = math.degrees(self.deflection_min_rad), math.degrees(self.deflection_max_rad)
            return f"deflection {math.degrees(beta):.2f}° outside [{lo:.2f}°, {hi:.2f}°]"
        if not abs(tau_model_nm) <= self.torque_nm:
            return f"spring torque {tau_model_nm:.2f} N·m beyond ±{self.torque_nm:g} N·m"
        if not abs(state.motor_current_a) <= self.current_a * 1.1:  # measured: allow the drive's ripple
            return f"motor current {state.motor_current_a:.2f} A beyond ±{self.current_a:g} A"
        if not abs(state.motor_velocity_rad_s) <= self.velocity_rad_s:
            return (f"motor velocity {state.motor_velocity_rad_s:.2f} rad/s "
                    f"beyond ±{self.velocity_rad_s:g} rad/s")
        return ""


class FollowingWatchdog:
    """A drive told to hold a position whose measured angle stays more than `error_rad` off the
    setpoint for longer than `time_s` is not following: a stuck or disabled drive, a slipping belt,
    a wrong mode. Told to hold a speed, its angle is judged against the integral of the speed it
    was told: a drive that sticks and slips at a slow speed (friction at a standstill) keeps up,
    one that stalls or runs at its own speed falls behind."""

    def __init__(self, error_rad: float, time_s: float) -> None:
        self.error_rad = error_rad
        self.time_s = time_s
        self._off_since_s = math.nan
        self._expected_rad = math.nan   # where the commanded speeds so far have taken the motor
        self._expected_at_s = math.nan

    @classmethod
    def from_settings(cls, settings: LimitSettings) -> FollowingWatchdog:
        return cls(math.radians(settings.following_error_deg), settings.following_time_ms * 1e-3)

    def check(self, command: Command | None, state: State) -> str:
        """'' while the drive follows; else what it was told and what it did, in degrees."""
        if command is None or command.mode not in (DriveMode.POSITION, DriveMode.VELOCITY):
            self._off_since_s = self._expected_rad = math.nan
            return ""
        if command.mode == DriveMode.POSITION:
            self._expected_rad = math.nan
            wanted, got = command.position_rad, state.motor_angle_rad
            told = f"commanded {math.degrees(wanted):.1f}°, measured {math.degrees(got):.1f}°"
        else:
            if self._expected_rad != self._expected_rad:
                self._expected_rad = state.motor_angle_rad
            else:
                self._expected_rad += command.velocity_rad_s * (state.t_s - self._expected_at_s)
            self._expected_at_s = state.t_s
            wanted, got = self._expected_rad, state.motor_angle_rad
            told = (f"commanded {math.degrees(command.velocity_rad_s):.1f}°/s, measured "
                    f"{math.degrees(state.motor_velocity_rad_s):.1f}°/s, "
                    f"{math.degrees(wanted - got):.1f}° off the commanded motion")
        if abs(wanted - got) <= self.error_rad:  # NaN is never within: a silent encoder is off
            self._off_since_s = math.nan
            return ""
        if self._off_since_s != self._off_since_s:
            self._off_since_s = state.t_s
        off_for_s = state.t_s - self._off_since_s
        if off_for_s <= self.time_s:
            return ""
        return (f"drive not following: {told} for {off_for_s * 1e3:.0f} ms "
                f"(following_error_deg {math.degrees(self.error_rad):g}, following_time_ms "
                f"{self.time_s * 1e3:g})")


class WindingWatchdog:
    """The winding's temperature modelled from the measured current ([thermal]), a run stopped
    where it reaches `limit_c`: an I²t limit with the winding's and the case's heat capacity,
    so that a short peak passes and a long one does not. Starts cold (at the ambient)."""

    def __init__(self, thermal: ThermalParams, limit_c: float) -> None:
        self.model = WindingTemperature(thermal)
        self.limit_c = limit_c
        self._t_s = math.nan

    @classmethod
    def from_settings(cls, thermal: ThermalParams, settings: LimitSettings) -> WindingWatchdog:
        return cls(thermal, settings.winding_limit_c)

    @property
    def winding_c(self) -> float:
        return self.model.winding_c

    def check(self, state: State) -> str:
        """'' while the winding is below its limit; else what it reached and why."""
        dt = state.t_s - self._t_s
        self._t_s = state.t_s
        current = state.motor_current_a
        if dt > 0.0 and current == current:   # the first sample, or a silent current sensor: no step
            self.model.step(current, dt)
        if self.model.winding_c < self.limit_c:
            return ""
        p = self.model.p
        return (f"safety limit: winding {self.model.winding_c:.0f} °C (modelled from the current by "
                f"[thermal]) reached winding_limit_c {self.limit_c:g} °C (the winding takes "
                f"{p.continuous_current_a(self.limit_c):.1f} A continuously at that limit)")


class PassivityWatchdog:
    """Hannaford & Ryu's passivity observer at the output port, every tick:
    E = −Σ ½(τ_k + τ_{k−1})·(q_k − q_{k−1}), the energy the person or the load has put into the
    actuator (τ the spring's torque at the measured deflection, q the output angle: the sum the
    analysis reports as `energy_in_j`, from the same samples). A passive actuator gives back no
    more than its spring stores; one whose E falls below −(the spring's energy at the largest
    deflection reached + `margin_j`) is driving the person with energy of its own: a safe stop."""

    def __init__(self, model: SpringModel, margin_j: float) -> None:
        self.model = model
        self.margin_j = margin_j
        self.energy_j = 0.0
        self.stored_max_j = 0.0
        self._tau = math.nan
        self._q = math.nan

    @classmethod
    def from_settings(cls, model: SpringModel, settings: LimitSettings) -> PassivityWatchdog | None:
        """The watchdog `passivity_margin_j` asks for; None where it is not set."""
        margin = settings.passivity_margin_j
        return None if margin is None else cls(model, margin)

    def observe(self, state: State, tau_nm: float) -> float:
        """Take this tick's sample; returns the energy given out beyond what the spring stored
        (J, ≤ 0 while passive)."""
        q = state.outer_angle_rad
        if self._q == self._q:
            self.energy_j -= 0.5 * (tau_nm + self._tau) * (q - self._q)
        self._tau, self._q = tau_nm, q
        self.stored_max_j = max(self.stored_max_j, self.model.energy_at(state.deflection_rad))
        return -(self.energy_j + self.stored_max_j)

    def check(self, state: State, tau_nm: float) -> str:
        """'' while the port is passive within the margin; else the energy it gave out."""
        if not self.observe(state, tau_nm) > self.margin_j:   # NaN: the limits above stop it
            return ""
        return (f"passivity: the output gave out {-self.energy_j:.3f} J more than it took in, beyond "
                f"the {self.stored_max_j:.3f} J its spring stored and passivity_margin_j "
                f"{self.margin_j:g} J (the passivity observer)")
