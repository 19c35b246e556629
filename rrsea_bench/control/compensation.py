"""Feed-forward of what the datasheet measured (`plan datasheet`'s calibration.toml, its
[compensation] table): the friction and the cogging, added to the torque loop's current command
so that its PI does not have to find them each time (`run --compensation`).

    i_ff = [f·(F_c + F_s·exp(−(θ̇/v_s)²))·s + b·θ̇] / (n·k_t)  +  A·sin(m·φ̂ + ψ) / k_t

s = tanh(θ̇/v_ε), a sign that does not chatter about rest; θ̇ the drive's speed through the belt
(friction is in the drive chain, where the belt's backlash may let the plate lag); f the share of
the Coulomb and Stribeck friction fed forward ([compensation] coulomb_fraction, 0 by default);
φ̂ the motor's angle a loop delay ahead (the current acts that much later); A, m, ψ the torque
the drive must make against cogging at the motor, as `cogging` fits it.
"""

from __future__ import annotations

import math

from rrsea_bench.model.compensation import CompensationParams


class FeedForward:
    """i_ff of the module's docstring, one call a tick."""

    def __init__(self, p: CompensationParams, plate_torque_per_amp: float, motor_torque_per_amp: float,
                 lead_s: float) -> None:
        self.p = p
        self.plate_per_amp = plate_torque_per_amp
        self.motor_per_amp = motor_torque_per_amp
        self.lead_s = lead_s
        self.inv_v_s2 = 1.0 / p.stribeck_velocity_rad_s**2

    def current_a(self, plate_velocity_rad_s: float, motor_angle_rad: float,
                  motor_velocity_rad_s: float) -> float:
        """The feed-forward current, A, at this plate velocity and motor angle and speed."""
        p, v = self.p, plate_velocity_rad_s
        s = math.tanh(v / p.sign_width_rad_s)
        stribeck = p.stribeck_nm * math.exp(-v * v * self.inv_v_s2)
        friction = p.coulomb_fraction * (p.coulomb_nm + stribeck) * s + p.viscous_nms_per_rad * v
        current = friction / self.plate_per_amp
        if p.cogging_nm:
            speed = motor_velocity_rad_s if motor_velocity_rad_s == motor_velocity_rad_s else 0.0
            angle = p.cogging_cycles_per_rev * (motor_angle_rad + speed * self.lead_s) + p.cogging_phase_rad
            current += p.cogging_nm * math.sin(angle) / self.motor_per_amp
        return current
