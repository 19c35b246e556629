"""Safety limits checked every tick on a real bench: current, torque, deflection, velocity."""

from __future__ import annotations

import math
from dataclasses import dataclass

from rrsea_bench.hal import State
from rrsea_bench.model import SpringModel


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

    def clamp_current(self, current_a: float) -> float:
        limit = self.current_a
        return limit if current_a > limit else -limit if current_a < -limit else current_a

    def violation(self, state: State, tau_model_nm: float) -> str:
        """What limit the state exceeds, '' if none."""
        beta = state.deflection_rad
        if not self.deflection_min_rad <= beta <= self.deflection_max_rad:
            lo, hi = math.degrees(self.deflection_min_rad), math.degrees(self.deflection_max_rad)
            return f"deflection {math.degrees(beta):.2f}° outside [{lo:.2f}°, {hi:.2f}°]"
        if abs(tau_model_nm) > self.torque_nm:
            return f"spring torque {tau_model_nm:.2f} N·m beyond ±{self.torque_nm:g} N·m"
        if abs(state.motor_current_a) > self.current_a * 1.1:  # measured: allow the drive's ripple
            return f"motor current {state.motor_current_a:.2f} A beyond ±{self.current_a:g} A"
        if abs(state.motor_velocity_rad_s) > self.velocity_rad_s:
            return (f"motor velocity {state.motor_velocity_rad_s:.2f} rad/s "
                    f"beyond ±{self.velocity_rad_s:g} rad/s")
        return ""
