"""The passivity controller (Hannaford & Ryu, 2002) at the output port, `[controller]
passivity_damping_nms_per_rad`: while the passivity observer says the actuator has given out
more energy than its spring stored, a damping on the output's speed is taken off the torque
demand, so that the person's motion pays the excess back; none while the port is passive.

    τ_d ← τ_d − b·q̇   while  −E − E_s > 0,   E = −Σ τ·Δq (backend/safety.py), E_s the spring's

q̇ is the output angle's derivative below 30 Hz: the person's motion and the loop's ringing,
not the encoder's counts.
"""

from __future__ import annotations

from rrsea_bench.backend.safety import PassivityWatchdog
from rrsea_bench.control.filters import Differentiator
from rrsea_bench.model.spring import SpringModel
from rrsea_bench.types import State

VELOCITY_FILTER_HZ = 30.0


class PassivityController:
    """The damping torque to take off the demand this tick."""

    def __init__(self, model: SpringModel, damping_nms_per_rad: float, dt_s: float) -> None:
        self.observer = PassivityWatchdog(model, margin_j=0.0)
        self.damping_nms_per_rad = damping_nms_per_rad
        self.velocity = Differentiator(VELOCITY_FILTER_HZ, dt_s)
        self.active = False

    def torque_nm(self, state: State, tau_nm: float) -> float:
        """b·q̇ while the observer sees energy given out beyond the spring's, else 0 (N·m)."""
        q_dot = self.velocity.update(state.outer_angle_rad)
        self.active = self.observer.observe(state, tau_nm) > 0.0
        return self.damping_nms_per_rad * q_dot if self.active else 0.0
