"""Hardware abstraction: typed state and command, the backend lifecycle, the backend registry.

Lifecycle (after ros2_control): configure (devices open, read allowed) → activate (drive
enabled) → read/write every tick → deactivate (zero current, drive disabled) → close.
`with backend:` configures and activates, and always deactivates and closes.
"""

from __future__ import annotations

import enum
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from pathlib import Path
from types import TracebackType
from typing import Any

from rrsea_bench.clock import Clock, RealTimeClock
from rrsea_bench.errors import BackendError
from rrsea_bench.params import ActuatorParams

ENTRY_POINT_GROUP = "rrsea_bench.backends"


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


@dataclass
class BackendOptions:
    """What the core tells a backend when creating it."""

    params: ActuatorParams
    fixture: str = "locked"
    fixture_options: dict[str, Any] = field(default_factory=dict)
    seed: int = 0
    bench_path: Path | None = None


class Lifecycle(enum.Enum):
    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    CLOSED = "closed"


class Backend(ABC):
    """A bench: something that reads an actuator's sensors and drives its motor."""

    name: str = "?"
    realtime: bool = True  # False where the backend runs on simulated time

    def __init__(self, options: BackendOptions) -> None:
        self.options = options
        self.lifecycle = Lifecycle.UNCONFIGURED
        self.last_command: Command | None = None
        self.fault_detail = ""  # what the latest fault flags mean, named by device

    # -- lifecycle, enforced here; backends implement the _on_* hooks ---------------------

    def configure(self) -> None:
        self._require(Lifecycle.UNCONFIGURED, "configure")
        self._on_configure()
        self.lifecycle = Lifecycle.INACTIVE

    def activate(self) -> None:
        self._require(Lifecycle.INACTIVE, "activate")
        self._on_activate()
        self.lifecycle = Lifecycle.ACTIVE

    def read(self) -> State:
        if self.lifecycle not in (Lifecycle.INACTIVE, Lifecycle.ACTIVE):
            raise BackendError(f"{self.name}: read while {self.lifecycle.value}")
        return self._read()

    def write(self, command: Command) -> None:
        if self.lifecycle is not Lifecycle.ACTIVE:
            raise BackendError(f"{self.name}: command refused while {self.lifecycle.value}")
        self._write(command)
        self.last_command = command

    def deactivate(self) -> None:
        """Zero current, drive disabled. Safe to call in any state."""
        if self.lifecycle is Lifecycle.ACTIVE:
            try:
                self._safe_stop()
                self.last_command = ZERO_CURRENT
            finally:
                self._on_deactivate()
                self.lifecycle = Lifecycle.INACTIVE

    def close(self) -> None:
        if self.lifecycle is Lifecycle.CLOSED:
            return
        self.deactivate()
        self._on_close()
        self.lifecycle = Lifecycle.CLOSED

    def clock(self) -> Clock:
        """The clock the loop runs on; a simulator overrides it with simulated time."""
        return RealTimeClock()

    def __enter__(self) -> Backend:
        self.configure()
        self.activate()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        try:
            self.deactivate()
        finally:
            self.close()

    def _require(self, state: Lifecycle, action: str) -> None:
        if self.lifecycle is not state:
            raise BackendError(f"{self.name}: cannot {action} while {self.lifecycle.value}")

    @abstractmethod
    def _on_configure(self) -> None: ...

    def _on_activate(self) -> None:  # noqa: B027 - optional hook
        pass

    @abstractmethod
    def _read(self) -> State: ...

    @abstractmethod
    def _write(self, command: Command) -> None: ...

    def _safe_stop(self) -> None:
        """Bring the current to zero; a real drive may ramp, but must end on zero current."""
        self._write(ZERO_CURRENT)

    def _on_deactivate(self) -> None:  # noqa: B027 - optional hook
        pass

    def _on_close(self) -> None:  # noqa: B027 - optional hook
        pass


def available_backends() -> list[str]:
    return sorted(ep.name for ep in entry_points(group=ENTRY_POINT_GROUP))


def create_backend(name: str, options: BackendOptions) -> Backend:
    """Find backend `name` in the entry-point group and create it."""
    matches = [ep for ep in entry_points(group=ENTRY_POINT_GROUP) if ep.name == name]
    if not matches:
        known = ", ".join(available_backends()) or "none installed"
        raise BackendError(f"--backend: unknown backend '{name}' (available: {known})")
    cls = matches[0].load()
    if not (isinstance(cls, type) and issubclass(cls, Backend)):
        raise BackendError(f"--backend: entry point '{name}' is not a Backend subclass")
    backend = cls(options)
    backend.name = name
    return backend
