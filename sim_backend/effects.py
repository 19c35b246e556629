"""What Table I leaves out of the drive chain: small models, each off at its default.

- the drive's current loop, a first-order lag: a FOC drive's closed current loop is near
  first order; 0.3-3 kHz on QDD drives (Katz 2018, MIT MSc thesis, the Mini Cheetah drive);
- a transport delay from a command to the drive: CAN frames at 1 Mbit/s and the drive's
  firmware take 0.1-2 ms (INNFOS wiki, CAN_Communication_Protocol: 1 Mbit/s, no reply to 0x08);
- the 2:1 belt stage as a spring with a dead band: synchronous belts are 10²-10⁴ N·m/rad at the
  pulley; the QDD's own gear has 9 arcmin backlash (INNFOS wiki, QDD-NU80-6_v3_3), 0.075 ° at the
  inner plate through 2:1, and belt teeth add 0.05-0.5 °;
- cogging and torque ripple, periodic in the motor angle at its pole and slot count:
  cogging 0.5-3 % and ripple 1-5 % of rated torque are usual for PMSMs (Jahns & Soong 1996).
See docs/model.md, "What Table I leaves out".
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, TypeVar

from rrsea_bench.model.params import ActuatorParams

T = TypeVar("T")


class FirstOrderLag:
    """y' = ω_c·(u − y), exact for an input held over each step: −3 dB at bandwidth_hz."""

    def __init__(self, bandwidth_hz: float, dt_s: float) -> None:
        self.a = math.exp(-2.0 * math.pi * bandwidth_hz * dt_s)
        self.y = 0.0

    def step(self, u: float) -> float:
        self.y = u + self.a * (self.y - u)
        return self.y


class TransportDelay(Generic[T]):
    """A value comes out delay_s after it went in, rounded to whole steps of dt_s."""

    def __init__(self, delay_s: float, dt_s: float, initial: T) -> None:
        self.steps = round(delay_s / dt_s)
        self._line: deque[T] = deque([initial] * self.steps)

    def step(self, value: T) -> T:
        if not self.steps:
            return value
        self._line.append(value)
        return self._line.popleft()


def dead_band(x: float, half_width: float) -> float:
    """How far x lies beyond ±half_width: the stretch of a spring with backlash."""
    if x > half_width:
        return x - half_width
    if x < -half_width:
        return x + half_width
    return 0.0


def periodic_torque(angle_rad: float, amplitude_nm: float, cycles_per_rev: float) -> float:
    """A torque periodic in the angle: cogging (amplitude, cycles per revolution)."""
    return amplitude_nm * math.sin(cycles_per_rev * angle_rad)


class Belt:
    """The belt stage with a massless inner plate (J_s is 2 % of the motor's n²·J_m): the
    plate sits where the belt's pull k·deadband(θ_a − θ) equals the spring's torque T(θ − q)."""

    def __init__(self, stiffness_nm_per_rad: float, backlash_rad: float) -> None:
        self.k = stiffness_nm_per_rad
        self.half_width = 0.5 * backlash_rad

    def deflection(self, s_rad: float, spring: Callable[[float], float], offset_nm: float,
                   guess_rad: float) -> float:
        """β = θ − q for a belt input s = θ_a − q, where the element carries T(β) = spring(β) + offset."""
        hw, k = self.half_width, self.k
        forward, backward = s_rad - hw, s_rad + hw
        if spring(forward) + offset_nm > 0.0:      # the spring pulls back on a belt stretched forward
            return _solve(lambda b: spring(b) + offset_nm - k * (forward - b), k, guess_rad)
        if spring(backward) + offset_nm < 0.0:     # ... or backward
            return _solve(lambda b: spring(b) + offset_nm - k * (backward - b), k, guess_rad)
        # In the dead band the belt carries nothing: the plate goes where the spring is relaxed.
        return min(max(_solve(lambda b: spring(b) + offset_nm, 0.0, guess_rad), forward), backward)


def _solve(f: Callable[[float], float], slope_extra: float, x: float) -> float:
    """Newton on an increasing f, the slope by a finite difference; 1e-12 rad is enough."""
    for _ in range(8):
        y = f(x)
        slope = (f(x + 1e-7) - y) / 1e-7
        if slope <= 0.0:
            slope = slope_extra or 1.0
        step = y / slope
        x -= step
        if abs(step) < 1e-12:
            break
    return x


@dataclass(frozen=True)
class DriveEffects:
    """The drive-chain effects one parameter file turns on; `from_params` is None when none is."""

    inertia_kg_m2: float           # at the inner plate, the QDD's rotor included
    current_loop_hz: float
    transport_delay_s: float
    belt: Belt | None
    cogging_nm: float              # at the motor output
    cogging_cycles_per_rev: float
    ripple_fraction: float
    ripple_cycles_per_rev: float

    @classmethod
    def from_params(cls, params: ActuatorParams) -> DriveEffects | None:
        d, b = params.drive, params.belt
        if not (d.rotor_inertia_kg_m2 or d.current_loop_bandwidth_hz or d.transport_delay_s
                or b.stiffness_nm_per_rad or d.cogging_nm or d.torque_ripple_fraction):
            return None
        belt = Belt(b.stiffness_nm_per_rad, math.radians(b.backlash_deg)) if b.stiffness_nm_per_rad else None
        return cls(d.drive_inertia_kg_m2, d.current_loop_bandwidth_hz,
                   d.transport_delay_s, belt, d.cogging_nm, d.cogging_cycles_per_rev,
                   d.torque_ripple_fraction, d.ripple_cycles_per_rev)
