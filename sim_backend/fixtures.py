"""What the actuator's output is attached to on the simulated bench."""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Any

from rrsea_bench.errors import ConfigError


class Fixture(ABC):
    """The load side: moves the outer plate (q) under the spring torque acting on it."""

    q_rad: float = 0.0
    q_dot_rad_s: float = 0.0

    @abstractmethod
    def step(self, t_s: float, dt_s: float, spring_torque_nm: float) -> None:
        """Advance by dt_s; `spring_torque_nm` is what the spring applies to the outer plate."""

    def sensor_torque_nm(self, spring_torque_nm: float) -> float:
        """What a torque sensor between output and fixture reads; NaN where there is none."""
        return math.nan


class LockedOutput(Fixture):
    """Output plate bolted to a six-axis F/T sensor on the frame: q = 0, the sensor holds τ."""

    def __init__(self, **options: Any) -> None:
        if options:
            raise ConfigError(f"fixture 'locked' takes no options (got {', '.join(options)})")

    def step(self, t_s: float, dt_s: float, spring_torque_nm: float) -> None:
        pass

    def sensor_torque_nm(self, spring_torque_nm: float) -> float:
        return spring_torque_nm


FIXTURES: dict[str, type[Fixture]] = {"locked": LockedOutput}


def make_fixture(name: str, options: dict[str, Any]) -> Fixture:
    if name not in FIXTURES:
        raise ConfigError(f"fixture: unknown fixture '{name}' (known: {', '.join(FIXTURES)})")
    return FIXTURES[name](**options)
