"""The simulated actuator (paper eq. 9-10) with its own "true" parameters.

Inner plate: J·θ̈ = n·k_m·i - τ_s - b·θ̇ - F_c·sgn(θ̇) (stick-slip),  J = J_s + n²·J_m,
τ_s = τ_e,true(θ - q) + τ_h, with τ_h a Dahl hysteresis of the spring's hitch friction.
The motor driver's own position and velocity loops run at the plant rate.
Integration is semi-implicit Euler, fixed step.
"""

from __future__ import annotations

import math

from rrsea_bench.hal import DriveMode
from rrsea_bench.model import SpringModel
from rrsea_bench.params import ActuatorParams, SpringParams, simulated_spring
from sim_backend.fixtures import Fixture


def true_spring(params: ActuatorParams) -> SpringParams:
    """The plant's spring: the drawing's, moved by the unit's deviation."""
    return simulated_spring(params)


class Plant:
    """Motor, belt, spring element and the fixture on the output."""

    def __init__(self, params: ActuatorParams, fixture: Fixture) -> None:
        d, sim = params.drive, params.sim
        self.spring = SpringModel.from_params(true_spring(params))
        self.fixture = fixture
        self.n = d.belt_ratio
        self.inertia = d.reflected_inertia_kg_m2
        self.torque_per_amp = d.plate_torque_per_amp
        self.current_limit_a = d.current_limit_a
        self.damping = self.n**2 * d.motor_damping_nms_per_rad + sim.viscous_friction_nms_per_rad
        self.coulomb = sim.coulomb_friction_nm
        self.unpowered_friction = sim.unpowered_friction_nm
        self.h_max = sim.hysteresis_nm
        self.h_sigma = sim.hysteresis_stiffness_nm_per_rad
        self.loops = sim.drive
        self.motor_torque_constant = d.torque_constant_nm_per_a
        self.t_s = 0.0
        self.theta = 0.0      # inner plate, rad
        self.theta_dot = 0.0
        self.tau_h = 0.0      # hysteresis torque, N·m
        self.current_a = 0.0  # actual motor current
        self._vel_integral = 0.0
        self.spring_torque_nm = self.spring.torque_at(0.0)  # τ_s at the present state, kept current

    def step(self, dt: float, mode: DriveMode, current_a: float, velocity_rad_s: float,
             position_rad: float) -> None:
        """Advance dt seconds under one drive command (motor-side units)."""
        n = self.n
        theta, theta_dot = self.theta, self.theta_dot
        coulomb = self.coulomb
        if mode == DriveMode.CURRENT:
            self._vel_integral = 0.0
        elif mode == DriveMode.OFF:
            self._vel_integral = 0.0
            current_a = 0.0
            coulomb = self.coulomb + self.unpowered_friction
        else:
            loops = self.loops
            if mode == DriveMode.POSITION:
                vmax = loops.max_velocity_rad_s
                velocity_rad_s = loops.position_kp_per_s * (position_rad - n * theta)
                velocity_rad_s = -vmax if velocity_rad_s < -vmax else min(vmax, velocity_rad_s)
            e = velocity_rad_s - n * theta_dot
            current_a = loops.velocity_kp_a_s_per_rad * e + self._vel_integral
            if -self.current_limit_a < current_a < self.current_limit_a:
                self._vel_integral += loops.velocity_ki_a_per_rad * e * dt
        limit = self.current_limit_a
        current_a = -limit if current_a < -limit else min(limit, current_a)
        self.current_a = current_a

        beta_old = theta - self.fixture.q_rad
        tau_s = self.spring_torque_nm
        # Friction implicitly: viscous by a backward step, Coulomb as stick-slip, so that
        # neither chatters at zero velocity however large it is next to the inertia.
        j_eff = self.inertia + self.damping * dt
        v_free = (self.inertia * theta_dot + (self.torque_per_amp * current_a - tau_s) * dt) / j_eff
        dv_coulomb = coulomb * dt / j_eff
        if abs(v_free) <= dv_coulomb:
            theta_dot = 0.0
        else:
            theta_dot = v_free - math.copysign(dv_coulomb, v_free)
        theta += theta_dot * dt
        self.theta, self.theta_dot = theta, theta_dot
        self.fixture.step(self.t_s, dt, tau_s)
        beta = theta - self.fixture.q_rad
        if self.h_max > 0.0:
            self._update_hysteresis(beta - beta_old)
        self.spring_torque_nm = self.spring.torque_at(beta) + self.tau_h
        self.t_s += dt

    def _update_hysteresis(self, d_beta: float) -> None:
        # Dahl: dτ_h = σ·dβ·(1 - sgn(dβ)·τ_h/τ_max), bounded by τ_max.
        h_max = self.h_max
        signed = self.tau_h if d_beta > 0.0 else -self.tau_h
        tau_h = self.tau_h + self.h_sigma * d_beta * (1.0 - signed / h_max)
        self.tau_h = -h_max if tau_h < -h_max else min(h_max, tau_h)
