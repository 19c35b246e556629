"""The simulated actuator (paper eq. 9-10) with its own "true" parameters.

Inner plate: J·θ̈ = n·k_m·i - τ_s - b·θ̇ - F(θ̇)·sgn(θ̇) (stick-slip),  J = J_s + n²·J_m,
F(v) = F_c + F_s·exp(−(v/v_s)²) (Coulomb, and Stribeck where a parameter file sets F_s),
τ_s = τ_e,true(θ - q) + τ_h, with τ_h a Dahl hysteresis of the spring's hitch friction.
The motor driver's own position and velocity loops run at the plant rate.
Integration is semi-implicit Euler, fixed step. What Table I leaves out (current-loop lag,
transport delay, the rotor's inertia, belt compliance and backlash, cogging, ripple:
sim_backend/effects.py) runs in a loop of its own when a parameter file turns any of it on.
"""

from __future__ import annotations

import math
from collections import Counter

from rrsea_bench.model.params import ActuatorParams, SpringParams
from rrsea_bench.model.simulated import simulated_spring
from rrsea_bench.model.spring import SpringModel
from rrsea_bench.model.thermal import WindingTemperature
from rrsea_bench.types import DriveMode
from sim_backend.effects import DriveEffects, FirstOrderLag, TransportDelay, periodic_torque
from sim_backend.fixtures import Fixture

_OFF, _CURRENT, _POSITION = int(DriveMode.OFF), int(DriveMode.CURRENT), int(DriveMode.POSITION)


def true_spring(params: ActuatorParams) -> SpringParams:
    """The plant's spring: the drawing's, moved by the unit's deviation."""
    return simulated_spring(params)


class Plant:
    """Motor, belt, spring element and the fixture on the output."""

    def __init__(self, params: ActuatorParams, fixture: Fixture) -> None:
        d, friction = params.drive, params.friction
        self.spring = SpringModel.from_params(true_spring(params))
        self.fixture = fixture
        self.n = d.belt_ratio
        self.inertia = d.reflected_inertia_kg_m2
        # The unit's own torque per ampere: the drive is commanded in amperes, the unit makes torque.
        self.torque_per_amp = d.plate_torque_per_amp * params.sim.plant.torque_constant_scale
        self.current_limit_a = d.current_limit_a
        self.damping = self.n**2 * d.motor_damping_nms_per_rad + friction.viscous_nms_per_rad
        self.coulomb = friction.coulomb_nm
        self.unpowered_friction = friction.unpowered_nm
        self.stribeck = friction.stribeck_nm
        self.stribeck_inv_v2 = 1.0 / friction.stribeck_velocity_rad_s**2
        self.h_max = simulated_spring(params).hysteresis_nm   # worn, where [sim.plant] wears it
        self.h_sigma = params.spring.hysteresis_stiffness_nm_per_rad
        self.loops = d.loops
        self.motor_torque_constant = d.torque_constant_nm_per_a
        self.t_s = 0.0
        self.theta = 0.0      # inner plate, rad
        self.theta_dot = 0.0
        self.tau_h = 0.0      # hysteresis torque, N·m
        self.current_a = 0.0  # actual motor current
        self._vel_integral = 0.0
        self.spring_torque_nm = self.spring.torque_at(0.0)  # τ_s at the present state, kept current
        sp = self.spring
        r1, r2 = sp.inner_radius_m, sp.outer_radius_m
        groups = tuple(Counter(sp.offsets_rad).items())
        self._spring_constants = (sp.zero_offset_rad, groups, sp.rest_length_m, r1 * r1 + r2 * r2,
                                  2.0 * r1 * r2, sp.stiffness_n_per_m * r1 * r2)
        # The drive-chain effects Table I leaves out (sim_backend/effects.py): None keeps the loop
        # below as it was.
        self.effects = DriveEffects.from_params(params)
        self.theta_a = 0.0    # the belt's motor end, referred to the inner plate (= θ with a rigid belt)
        self._lag: FirstOrderLag | None = None
        self._delay: TransportDelay[tuple[float, float, float]] | None = None
        self._effects_dt = 0.0
        self._effects_spring = self.spring.torque_function()   # the belt's solve calls it ~8 times a step
        # The winding and case ([thermal] of the unit), heated by the true current.
        self.winding = WindingTemperature(params.thermal)

    def step(self, dt: float, mode: DriveMode, current_a: float, velocity_rad_s: float,
             position_rad: float) -> None:
        """Advance dt seconds under one drive command (motor-side units)."""
        self.run(1, dt, mode, current_a, velocity_rad_s, position_rad)

    def run(self, steps: int, dt: float, mode: int, current_a: float, velocity_rad_s: float,
            position_rad: float) -> None:
        """Advance `steps` steps of dt under one drive command: `step` that many times, with the
        state in local variables meanwhile (the simulated bench spends most of its time here)."""
        if steps <= 0:
            return
        if self.effects is not None:
            self._run_effects(steps, dt, mode, current_a, velocity_rad_s, position_rad)
            self.winding.step(self.current_a, steps * dt)
            return
        n, limit, loops = self.n, self.current_limit_a, self.loops
        fixture = self.fixture
        moves = fixture.moves
        q = fixture.q_rad
        theta, theta_dot, tau_h, tau_s = self.theta, self.theta_dot, self.tau_h, self.spring_torque_nm
        vel_integral, t_s = self._vel_integral, self.t_s
        coulomb = self.coulomb
        if mode == _OFF:
            current_a = 0.0
            coulomb = self.coulomb + self.unpowered_friction
        inertia, torque_per_amp = self.inertia, self.torque_per_amp
        j_eff = self.inertia + self.damping * dt
        dv_coulomb = coulomb * dt / j_eff
        dv_stribeck, inv_v2, exp = self.stribeck * dt / j_eff, self.stribeck_inv_v2, math.exp
        h_max, h_sigma = self.h_max, self.h_sigma
        kp_pos, vmax = loops.position_kp_per_s, loops.max_velocity_rad_s
        kp_vel, ki_vel = loops.velocity_kp_a_s_per_rad, loops.velocity_ki_a_per_rad
        zero, groups, l0, c, d, k = self._spring_constants
        driven, position = mode != _CURRENT and mode != _OFF, mode == _POSITION
        sqrt, cos, sin, copysign = math.sqrt, math.cos, math.sin, math.copysign
        current, velocity = current_a, velocity_rad_s
        for _ in range(steps):
            if not driven:
                vel_integral = 0.0
            else:
                if position:
                    velocity = kp_pos * (position_rad - n * theta)
                    velocity = -vmax if velocity < -vmax else (velocity if velocity < vmax else vmax)
                e = velocity - n * theta_dot
                current = kp_vel * e + vel_integral
                if -limit < current < limit:
                    vel_integral += ki_vel * e * dt
            current = -limit if current < -limit else (current if current < limit else limit)

            beta_old = theta - q
            # Friction implicitly: viscous by a backward step, Coulomb as stick-slip, so that
            # neither chatters at zero velocity however large it is next to the inertia.
            v_free = (inertia * theta_dot + (torque_per_amp * current - tau_s) * dt) / j_eff
            dv = dv_coulomb
            if dv_stribeck:
                dv += dv_stribeck * exp(-theta_dot * theta_dot * inv_v2)
            if abs(v_free) <= dv:
                theta_dot = 0.0
            else:
                theta_dot = v_free - copysign(dv, v_free)
            theta += theta_dot * dt
            if moves:
                fixture.step(t_s, dt, tau_s)
                q = fixture.q_rad
            beta = theta - q
            if h_max > 0.0:
                # Dahl: dτ_h = σ·dβ·(1 - sgn(dβ)·τ_h/τ_max), bounded by τ_max.
                d_beta = beta - beta_old
                signed = tau_h if d_beta > 0.0 else -tau_h
                tau_h = tau_h + h_sigma * d_beta * (1.0 - signed / h_max)
                tau_h = -h_max if tau_h < -h_max else (tau_h if tau_h < h_max else h_max)
            # τ_e,true(β): SpringModel.torque_at, operation for operation (tests/log/test_perf_paths.py).
            b = beta - zero
            total = 0.0
            for phi, count in groups:
                a = b + phi
                total += count * (1.0 - l0 / sqrt(c - d * cos(a))) * sin(a)
            tau_s = k * total + tau_h
            t_s += dt
        self.current_a = current
        self.theta, self.theta_dot, self.tau_h, self.spring_torque_nm = theta, theta_dot, tau_h, tau_s
        self.theta_a = theta  # a rigid belt: the motor end is the inner plate
        self._vel_integral, self.t_s = vel_integral, t_s
        # The winding heated by the steps' current (time constants of seconds: its last value).
        self.winding.step(current, steps * dt)

    def _run_effects(self, steps: int, dt: float, mode: int, current_a: float, velocity_rad_s: float,
                     position_rad: float) -> None:
        """`run` with the drive-chain effects: the command delayed, the current lagging, cogging and
        ripple in the motor angle, the rotor's inertia, the belt's compliance and backlash."""
        fx = self.effects
        assert fx is not None
        if self._effects_dt != dt:  # the backend's plant step is fixed: build these once
            self._effects_dt = dt
            self._lag = FirstOrderLag(fx.current_loop_hz, dt) if fx.current_loop_hz else None
            self._delay = TransportDelay(fx.transport_delay_s, dt, (0.0, 0.0, 0.0))
        lag, delay, belt, spring = self._lag, self._delay, fx.belt, self._effects_spring
        assert delay is not None
        n, limit, loops, fixture = self.n, self.current_limit_a, self.loops, self.fixture
        coulomb = self.coulomb + (self.unpowered_friction if mode == _OFF else 0.0)
        j_eff = fx.inertia_kg_m2 + self.damping * dt
        dv_coulomb = coulomb * dt / j_eff
        dv_stribeck = self.stribeck * dt / j_eff
        driven, position = mode != _CURRENT and mode != _OFF, mode == _POSITION
        # The parameters as locals: the loop runs once a plant step, and reads each of them there.
        j_drive, torque_per_amp, inv_v2 = fx.inertia_kg_m2, self.torque_per_amp, self.stribeck_inv_v2
        ripple, ripple_cycles = fx.ripple_fraction, fx.ripple_cycles_per_rev
        cogging, cogging_cycles = fx.cogging_nm, fx.cogging_cycles_per_rev
        h_max, h_sigma, moves = self.h_max, self.h_sigma, fixture.moves
        theta, theta_a, omega, tau_h, tau_s = self.theta, self.theta_a, self.theta_dot, self.tau_h, \
            self.spring_torque_nm
        vel_integral, t_s = self._vel_integral, self.t_s
        q = fixture.q_rad
        current = self.current_a
        for _ in range(steps):
            i_cmd, velocity, target = delay.step((current_a, velocity_rad_s, position_rad))
            if mode == _OFF:
                ref, vel_integral = 0.0, 0.0
            elif driven:
                if position:
                    vmax = loops.max_velocity_rad_s
                    velocity = max(-vmax, min(vmax, loops.position_kp_per_s * (target - n * theta_a)))
                e = velocity - n * omega
                ref = loops.velocity_kp_a_s_per_rad * e + vel_integral
                if -limit < ref < limit:
                    vel_integral += loops.velocity_ki_a_per_rad * e * dt
            else:
                ref, vel_integral = i_cmd, 0.0
            ref = max(-limit, min(limit, ref))
            current = lag.step(ref) if lag is not None else ref
            if mode == _OFF and lag is not None:
                lag.y = current = 0.0  # a disabled drive's bridge is open: no current to decay
            angle_m = n * theta_a  # the motor output's angle
            torque = torque_per_amp * current
            if ripple:
                torque *= 1.0 + ripple * math.sin(ripple_cycles * angle_m)
            if cogging:  # acts powered or not: the magnets pull on the stator teeth
                torque += n * periodic_torque(angle_m, cogging, cogging_cycles)
            # The motor end: friction as in `run` (viscous implicitly, Coulomb as stick-slip).
            v_free = (j_drive * omega + (torque - tau_s) * dt) / j_eff
            dv = dv_coulomb
            if dv_stribeck:
                dv += dv_stribeck * math.exp(-omega * omega * inv_v2)
            omega = 0.0 if abs(v_free) <= dv else v_free - math.copysign(dv, v_free)
            theta_a += omega * dt
            beta_old = theta - q
            if moves:
                fixture.step(t_s, dt, tau_s)
                q = fixture.q_rad
            if belt is None:
                theta = theta_a
            else:
                theta = q + belt.deflection(theta_a - q, spring, tau_h, beta_old)
            beta = theta - q
            if h_max > 0.0:  # Dahl, as in `run`
                d_beta = beta - beta_old
                signed = tau_h if d_beta > 0.0 else -tau_h
                tau_h = tau_h + h_sigma * d_beta * (1.0 - signed / h_max)
                tau_h = max(-h_max, min(h_max, tau_h))
            tau_s = spring(beta) + tau_h
            t_s += dt
        self._vel_integral, self.t_s = vel_integral, t_s
        self.current_a = current
        self.theta, self.theta_a, self.theta_dot, self.tau_h, self.spring_torque_nm = \
            theta, theta_a, omega, tau_h, tau_s
