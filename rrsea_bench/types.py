"""The types every stage of the pipeline passes on: what a protocol's reference means, what a
backend reads and is told, the faults it reports, a pass/fail band on one metric, how a run ended.

Without numpy (and with nothing but the config loader of this package), so that reading a
protocol file or starting the command line imports no numerical library.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from rrsea_bench.config import field


class Outcome(enum.StrEnum):
    """How a run ended, as metrics.json, the log's verdict, the catalogue and JUnit say it. A str:
    it is written, compared and stored as its name."""

    PASS = "PASS"        # completed, every metric within its limits
    FAIL = "FAIL"        # completed, a metric outside its limits
    ABORTED = "ABORTED"  # stopped before the protocol's end: a fault, a limit, a signal
    ERROR = "ERROR"      # completed, but the analysis could not run on the log


class SetpointMode(enum.IntEnum):
    """What a protocol's reference means."""

    OFF = 0         # drive disabled
    TORQUE = 1      # τ_d in N·m, through the cascade PI
    DEFLECTION = 2  # β_d in rad, through the driver's position loop
    CURRENT = 3     # motor current in A, open loop
    VELOCITY = 4    # the inner plate's speed in rad/s, through the driver's velocity loop
    IMPEDANCE = 5   # the output's rest angle q_0 in rad: τ_d = −K_v·(q − q_0) − B_v·q̇ through the cascade PI


class DriveMode(enum.IntEnum):
    """What the motor driver is told to hold."""

    OFF = 0        # drive disabled, motor free (back-drivable)
    CURRENT = 1    # current_a
    VELOCITY = 2   # velocity_rad_s, motor side, by the driver's own loop
    POSITION = 3   # position_rad, motor side, by the driver's own loops


class Fault(enum.IntFlag):
    """Fault flags a backend reports in State.faults."""

    NONE = 0
    DRIVE = 1          # the driver reported an error word
    ENCODER = 2        # an encoder reported an error or sent garbage
    TORQUE_SENSOR = 4  # the torque sensor's status is bad or it stopped
    TIMEOUT = 8        # a device did not answer in time
    LIMIT = 16         # a safety limit was exceeded


@dataclass(slots=True)
class State:
    """One sample of the actuator. Angles in rad, velocities in rad/s, torque in N·m."""

    t_s: float
    motor_angle_rad: float
    motor_velocity_rad_s: float
    motor_current_a: float
    inner_angle_rad: float   # θ, inner plate (motor side of the spring)
    outer_angle_rad: float   # q, outer plate (load side)
    sensor_torque_nm: float = math.nan  # torque sensor on the output, NaN where none
    drive_temperature_c: float = math.nan  # the winding's temperature as the drive reports it, NaN where none
    faults: int = 0

    @property
    def deflection_rad(self) -> float:
        """β = θ - q, measured directly by the two plate encoders."""
        return self.inner_angle_rad - self.outer_angle_rad


@dataclass(slots=True)
class Command:
    """What to send the drive; only the field of `mode` is used."""

    mode: DriveMode
    current_a: float = 0.0
    velocity_rad_s: float = 0.0
    position_rad: float = 0.0


ZERO_CURRENT = Command(DriveMode.CURRENT, current_a=0.0)


def non_finite_field(command: Command) -> str:
    """The name of a NaN or infinite field of the command, else '' (one sum a tick)."""
    if math.isfinite(command.current_a + command.velocity_rad_s + command.position_rad):
        return ""
    return next(name for name in ("current_a", "velocity_rad_s", "position_rad")
                if not math.isfinite(getattr(command, name)))


@dataclass(frozen=True, kw_only=True)
class Limit:
    """A pass/fail band on one metric; either bound may be absent."""

    min: float | None = field(None)
    max: float | None = field(None)

    def passes(self, value: float) -> bool:
        if not math.isfinite(value):
            return False
        return (self.min is None or value >= self.min) and (self.max is None or value <= self.max)
