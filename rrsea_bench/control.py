"""Torque control: the paper's cascade PI (§III.B) in discrete time, and setpoint → command.

Outer loop:  θ̇_d = (K_pt + K_it/s)(τ_d - τ_e),  τ_e = spring model at the measured β.
Inner loop:  n·k_m·i = (K_pv + K_iv/s)(θ̇_d - θ̇), θ̇ from ω_c·s/(s + ω_c) on θ.
Current saturates at the drive's limit; both integrators stop while it pushes further in.
"""

from __future__ import annotations

import enum
import math

import numpy as np

from rrsea_bench.hal import Command, DriveMode, State
from rrsea_bench.model import SpringModel
from rrsea_bench.params import ControllerParams, DriveParams


class SetpointMode(enum.IntEnum):
    """What a protocol's reference means."""

    OFF = 0         # drive disabled
    TORQUE = 1      # τ_d in N·m, through the cascade PI
    DEFLECTION = 2  # β_d in rad, through the driver's position loop
    CURRENT = 3     # motor current in A, open loop


class Differentiator:
    """ω_c·s/(s + ω_c), backward Euler: a derivative that rolls off above ω_c."""

    def __init__(self, cutoff_hz: float, dt_s: float) -> None:
        wc_dt = 2.0 * math.pi * cutoff_hz * dt_s
        self._a = 1.0 / (1.0 + wc_dt)
        self._b = wc_dt / (1.0 + wc_dt) / dt_s
        self._x = math.nan
        self.value = 0.0

    def restart(self, x: float, value: float) -> None:
        """Forget the history: after a gap of unknown length, x - x_prev means nothing."""
        self._x, self.value = x, value

    def update(self, x: float) -> float:
        if self._x != self._x:  # first sample: no history, no derivative
            self._x = x
        self.value = self._a * self.value + self._b * (x - self._x)
        self._x = x
        return self.value


class CascadePI:
    """The paper's cascade PI torque controller with current limit and anti-windup.

    `gain_scale` multiplies the outer loop's error before both its P and I terms, so a
    scheduled scale changes the gains without a bump (the integrator state is not rescaled).
    """

    def __init__(self, gains: ControllerParams, drive: DriveParams, model: SpringModel) -> None:
        self.gains = gains
        self.model = model
        self.dt_s = 1.0 / gains.loop_rate_hz
        self.torque_per_amp = drive.plate_torque_per_amp
        self.current_limit_a = drive.current_limit_a
        self.velocity = Differentiator(gains.velocity_filter_hz, self.dt_s)
        self.torque_integral = 0.0    # rad/s
        self.velocity_integral = 0.0  # N·m at the inner plate
        self.tau_model_nm = 0.0
        self.saturated = False
        self.gain_scale = 1.0

    def schedule(self, tau_desired_nm: float) -> float:
        """The outer-loop gain scale for this demand: 1 for constant gains."""
        return 1.0

    def update(self, tau_desired_nm: float, state: State) -> float:
        """One tick: the motor current command in A."""
        g = self.gains
        self.tau_model_nm = self.model.torque_at(state.deflection_rad)
        theta_dot = self.velocity.update(state.inner_angle_rad)
        self.gain_scale = self.schedule(tau_desired_nm)
        e_tau = self.gain_scale * (tau_desired_nm - self.tau_model_nm)
        theta_dot_d = g.kpt * e_tau + self.torque_integral
        e_vel = theta_dot_d - theta_dot
        plate_torque = g.kpv * e_vel + self.velocity_integral
        current = plate_torque / self.torque_per_amp
        limit = self.current_limit_a
        self.saturated = abs(current) > limit
        if self.saturated:
            current = math.copysign(limit, current)
        # Clamping anti-windup: integrate only when that does not push deeper into saturation.
        if not self.saturated or (e_vel * current) < 0.0:
            self.velocity_integral += g.kiv * e_vel * self.dt_s
        if not self.saturated or (e_tau * current) < 0.0:
            self.torque_integral += g.kit * e_tau * self.dt_s
        return current


class ScheduledCascadePI(CascadePI):
    """Outer-loop gains scaled by K_ref / K_eq(g⁻¹(τ_d)), so its crossover (∝ K_eq·K_pt) stays
    put across the element's 24-fold stiffness range; clamped and rate-limited."""

    _TABLE_POINTS = 2001

    def __init__(self, gains: ControllerParams, drive: DriveParams, model: SpringModel) -> None:
        super().__init__(gains, drive, model)
        lo, hi = model.torque_limits_nm()
        self._tau = np.linspace(lo, hi, self._TABLE_POINTS)
        k_ref = gains.reference_stiffness_nm_per_deg * 180.0 / math.pi
        k = model.stiffness_nm_per_rad(model.deflection_rad(self._tau))
        scale = np.clip(k_ref / k, gains.min_gain_scale, gains.max_gain_scale)
        self._scale = scale.tolist()
        self._tau_lo, self._step = float(lo), float((hi - lo) / (self._TABLE_POINTS - 1))
        self._max_change = gains.gain_scale_rate_per_s * self.dt_s
        self.gain_scale = float(np.interp(0.0, self._tau, scale))

    def schedule(self, tau_desired_nm: float) -> float:
        x = (tau_desired_nm - self._tau_lo) / self._step
        i = min(max(int(x), 0), self._TABLE_POINTS - 2)
        frac = min(max(x - i, 0.0), 1.0)
        target = self._scale[i] + frac * (self._scale[i + 1] - self._scale[i])
        change = target - self.gain_scale
        limit = self._max_change
        return self.gain_scale + (limit if change > limit else -limit if change < -limit else change)


CONTROLLERS: dict[str, type[CascadePI]] = {"pi": CascadePI, "scheduled": ScheduledCascadePI}


def make_controller(gains: ControllerParams, drive: DriveParams, model: SpringModel) -> CascadePI:
    return CONTROLLERS[gains.kind](gains, drive, model)


class Commander:
    """Turns a protocol's setpoint into the drive command for this tick."""

    def __init__(self, controller: CascadePI, belt_ratio: float) -> None:
        self.controller = controller
        self.belt_ratio = belt_ratio
        self._motor_offset_rad = math.nan

    def resync(self, state: State) -> None:
        """After ticks were skipped: restart the velocity estimate from the drive's own."""
        v = state.motor_velocity_rad_s / self.belt_ratio
        self.controller.velocity.restart(state.inner_angle_rad, v if v == v else 0.0)

    def command(self, mode: int, value: float, state: State) -> Command:
        if mode == SetpointMode.TORQUE:
            return Command(DriveMode.CURRENT, current_a=self.controller.update(value, state))
        # Keep the torque estimate and the velocity filter current in every mode.
        self.controller.tau_model_nm = self.controller.model.torque_at(state.deflection_rad)
        self.controller.velocity.update(state.inner_angle_rad)
        if mode == SetpointMode.DEFLECTION:
            if self._motor_offset_rad != self._motor_offset_rad:
                # Motor and plate encoders have unrelated zeros; fix the relation once.
                self._motor_offset_rad = (state.motor_angle_rad
                                          - self.belt_ratio * state.inner_angle_rad)
            target = self.belt_ratio * (state.outer_angle_rad + value) + self._motor_offset_rad
            return Command(DriveMode.POSITION, position_rad=target)
        if mode == SetpointMode.CURRENT:
            return Command(DriveMode.CURRENT, current_a=value)
        return Command(DriveMode.OFF)
