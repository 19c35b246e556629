"""Torque control: the paper's cascade PI (§III.B) in discrete time, and setpoint → command.

Outer loop:  θ̇_d = (K_pt + K_it/s)(τ_d - τ_e),  τ_e = spring model at the measured β.
Inner loop:  n·k_m·i = (K_pv + K_iv/s)(θ̇_d - θ̇), θ̇ from ω_c·s/(s + ω_c) on θ.
Current saturates at the drive's limit; both integrators stop while it pushes further in.
"""

from __future__ import annotations

import math

import numpy as np

from rrsea_bench.control.compensation import FeedForward
from rrsea_bench.control.filters import Differentiator
from rrsea_bench.control.passivity import PassivityController
from rrsea_bench.model.params import ActuatorParams, CascadeGains, DriveParams, ScheduleParams
from rrsea_bench.model.spring import SpringModel
from rrsea_bench.protocol import RenderedImpedance
from rrsea_bench.types import (
    Command,
    DriveMode,
    SetpointMode,
    State,
)

# Plain ints and members looked up once: the commander compares and builds with them each tick.
_TORQUE, _DEFLECTION, _CURRENT, _VELOCITY, _IMPEDANCE = (
    int(SetpointMode.TORQUE), int(SetpointMode.DEFLECTION), int(SetpointMode.CURRENT),
    int(SetpointMode.VELOCITY), int(SetpointMode.IMPEDANCE))
_CURRENT_MODE, _VELOCITY_MODE, _POSITION_MODE = DriveMode.CURRENT, DriveMode.VELOCITY, DriveMode.POSITION


class CascadePI:
    """The paper's cascade PI torque controller with current limit and anti-windup.

    The outer gains come from `outer_gains()` each tick; the integrator sums kit·e·dt, so a
    gain that changes does not bump the output (its state is never rescaled).
    """

    def __init__(self, gains: CascadeGains, loop_rate_hz: float, drive: DriveParams,
                 model: SpringModel) -> None:
        self.gains = gains
        self.model = model
        self.dt_s = 1.0 / loop_rate_hz
        self.torque_per_amp = drive.plate_torque_per_amp
        self.belt_ratio = drive.belt_ratio
        self.current_limit_a = drive.current_limit_a
        self.velocity = Differentiator(gains.velocity_filter_hz, self.dt_s)
        self.torque_integral = 0.0    # rad/s
        self.velocity_integral = 0.0  # N·m at the inner plate
        self.tau_model_nm = 0.0
        self.saturated = False
        self.kpt, self.kit = gains.kpt, gains.kit
        self.feed_forward: FeedForward | None = None   # `run --compensation`: the datasheet's
        self.passivity: PassivityController | None = None   # [controller] passivity_damping_nms_per_rad

    def outer_gains(self, tau_desired_nm: float, tau_model_nm: float) -> tuple[float, float]:
        """(kpt, kit) for this demand and the torque the element carries now: constant here."""
        return self.gains.kpt, self.gains.kit

    def update(self, tau_desired_nm: float, state: State) -> float:
        """One tick: the motor current command in A."""
        g = self.gains
        self.tau_model_nm = self.model.torque_at(state.deflection_rad)
        theta_dot = self.velocity.update(state.inner_angle_rad)
        if self.passivity is not None:
            tau_desired_nm -= self.passivity.torque_nm(state, self.tau_model_nm)
        self.kpt, self.kit = self.outer_gains(tau_desired_nm, self.tau_model_nm)
        e_tau = tau_desired_nm - self.tau_model_nm
        theta_dot_d = self.kpt * e_tau + self.torque_integral
        e_vel = theta_dot_d - theta_dot
        plate_torque = g.kpv * e_vel + self.velocity_integral
        current = plate_torque / self.torque_per_amp
        if self.feed_forward is not None:
            current += self.feed_forward.current_a(state.motor_velocity_rad_s / self.belt_ratio,
                                                   state.motor_angle_rad, state.motor_velocity_rad_s)
        limit = self.current_limit_a
        self.saturated = abs(current) > limit
        if self.saturated:
            current = math.copysign(limit, current)
        # Clamping anti-windup: integrate only when that does not push deeper into saturation.
        if not self.saturated or (e_vel * current) < 0.0:
            self.velocity_integral += g.kiv * e_vel * self.dt_s
        if not self.saturated or (e_tau * current) < 0.0:
            self.torque_integral += self.kit * e_tau * self.dt_s
        return current


class ScheduledCascadePI(CascadePI):
    """The outer PI's gains looked up in a table designed stiffness by stiffness, at K_eq(g⁻¹(τ_d))
    (or at the measured deflection: `schedule_on`); held at the table's ends; a rise
    rate-limited (in log), so that it never jumps."""

    _TABLE_POINTS = 2001

    def __init__(self, schedule: ScheduleParams, loop_rate_hz: float, drive: DriveParams,
                 model: SpringModel) -> None:
        lo, hi = model.torque_limits_nm()
        tau = np.linspace(lo, hi, self._TABLE_POINTS)
        kpt, kit = schedule.outer_gains(model.stiffness_at_torque(tau))
        super().__init__(schedule.gains_at(float(model.stiffness_at_torque(0.0))), loop_rate_hz, drive, model)
        self._log_kpt, self._log_kit = np.log(kpt).tolist(), np.log(kit).tolist()
        self._tau_lo, self._step = float(lo), float((hi - lo) / (self._TABLE_POINTS - 1))
        self._max_change = schedule.gain_rate_per_s * self.dt_s
        self._now = [math.log(self.kpt), math.log(self.kit)]
        self._on_deflection = schedule.schedule_on == "deflection"

    def outer_gains(self, tau_desired_nm: float, tau_model_nm: float) -> tuple[float, float]:
        tau = tau_model_nm if self._on_deflection else tau_desired_nm  # the same K_eq(β) table
        x = (tau - self._tau_lo) / self._step
        i = min(max(int(x), 0), self._TABLE_POINTS - 2)
        frac = min(max(x - i, 0.0), 1.0)
        # Falling gains follow at once: a stiffer element wants them lower, and soft-end gains
        # at the stiff end ring (a 0 → 6 N·m step overshot 89 %). Rising ones are rate-limited.
        for j, table in enumerate((self._log_kpt, self._log_kit)):
            target = table[i] + frac * (table[i + 1] - table[i])
            self._now[j] = min(target, self._now[j] + self._max_change)
        return math.exp(self._now[0]), math.exp(self._now[1])


def make_controller(params: ActuatorParams) -> CascadePI:
    """The torque controller `params.controller.kind` names, on the believed spring."""
    c, model = params.controller, SpringModel.from_params(params.spring)
    controller: CascadePI
    if c.kind == "scheduled":
        controller = ScheduledCascadePI(c.scheduled, c.loop_rate_hz, params.drive, model)
    else:
        controller = CascadePI(c, c.loop_rate_hz, params.drive, model)
    if c.passivity_damping_nms_per_rad:
        controller.passivity = PassivityController(model, c.passivity_damping_nms_per_rad,
                                                   1.0 / c.loop_rate_hz)
    if params.compensation.enabled:
        d = params.drive
        # The current acts the loop's delay later, and holds over a tick: aim at its middle.
        lead_s = (d.loop_delay_ticks + 0.5) / c.loop_rate_hz
        controller.feed_forward = FeedForward(params.compensation, d.plate_torque_per_amp,
                                              d.torque_constant_nm_per_a, lead_s)
    return controller


class Commander:
    """Turns a protocol's setpoint into the drive command for this tick.

    In impedance mode the setpoint is the output's rest angle q_0 (rad) and the torque demand
    τ_d = −K_v·(q − q_0) − B_v·q̇ of `impedance` (a RenderedImpedance), q̇ through a filter like
    the inner plate's; `tau_desired_nm` is the demand this tick made (NaN in the modes that make none
    but torque, whose demand is the setpoint itself)."""

    def __init__(self, controller: CascadePI, belt_ratio: float, impedance: RenderedImpedance | None = None
                 ) -> None:
        self.controller = controller
        self.belt_ratio = belt_ratio
        self._motor_offset_rad = math.nan
        self.tau_desired_nm = math.nan
        self._k_v = self._b_v = 0.0
        if impedance is not None:
            self._k_v, self._b_v = impedance.stiffness_nm_per_rad, impedance.damping_nms_per_rad
        self.output_velocity = Differentiator(controller.gains.velocity_filter_hz, controller.dt_s)

    def resync(self, state: State) -> None:
        """After ticks were skipped: restart the velocity estimates, the inner plate's from the
        drive's own, the output's from rest (no encoder there reports a speed)."""
        v = state.motor_velocity_rad_s / self.belt_ratio
        self.controller.velocity.restart(state.inner_angle_rad, v if v == v else 0.0)
        self.output_velocity.restart(state.outer_angle_rad, 0.0)

    def command(self, mode: int, value: float, state: State) -> Command:
        # Commands positionally (mode, current_a, velocity_rad_s, position_rad): once a tick.
        controller = self.controller
        if mode == _TORQUE:
            return Command(_CURRENT_MODE, controller.update(value, state))
        if mode == _IMPEDANCE:
            q = state.outer_angle_rad
            tau = -self._k_v * (q - value) - self._b_v * self.output_velocity.update(q)
            self.tau_desired_nm = tau
            return Command(_CURRENT_MODE, controller.update(tau, state))
        # Keep the torque estimate and the velocity filter current in every mode.
        inner = state.inner_angle_rad
        controller.tau_model_nm = controller.model.torque_at(inner - state.outer_angle_rad)
        controller.velocity.update(inner)
        if mode == _DEFLECTION:
            if self._motor_offset_rad != self._motor_offset_rad:
                # Motor and plate encoders have unrelated zeros; fix the relation once.
                self._motor_offset_rad = (state.motor_angle_rad
                                          - self.belt_ratio * state.inner_angle_rad)
            target = self.belt_ratio * (state.outer_angle_rad + value) + self._motor_offset_rad
            return Command(_POSITION_MODE, 0.0, 0.0, target)
        if mode == _CURRENT:
            return Command(_CURRENT_MODE, value)
        if mode == _VELOCITY:  # the plate's speed, at the motor through the belt
            return Command(_VELOCITY_MODE, 0.0, self.belt_ratio * value)
        return Command(DriveMode.OFF)
