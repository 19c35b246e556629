"""The actuator with its output free, linearised at one stiffness: the cascade loop rendering a
virtual impedance (impedance mode, τ_d = −K_v·q − B_v·q̇) with the person's arm on the handle,
in discrete time as it runs. Its poles say which (K_v, B_v) the actuator renders stably with
that arm: the Z-width map `run impedance_range` measures, predicted.

Plant: J·θ̈ + b·θ̇ + K·(θ − q) = n·k_m·i and J_h·q̈ = K·(θ − q) + τ_hand, the torque of the arm
(k_a, b_a) holding the handle through the grip's compliance k_h (sim_backend/human.py's
SeriesHandle; none: a rigid grip), the person's intended motion at rest. The current is held over a tick and
acts the drive's delay of whole ticks later. The controller is control/cascade.py's, term for
term: the backward-Euler differentiators of θ and q, the outer and inner PI with integrators
that use the previous ticks' sum. Friction, backlash, the spring's nonlinearity and the current
limit are left out; the simulator has them (friction bounds a weakly unstable point's ringing).

The closed loop's transition matrix is built by running that one tick on each unit state: the
tick is linear, so its columns are the matrix, with no hand-derived algebra to get wrong.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import expm

from rrsea_bench.control.filters import differentiator_coefficients
from rrsea_bench.model.params import ActuatorParams, CascadeGains
from rrsea_bench.model.simulated import simulated_person


@dataclass(frozen=True)
class Arm:
    """What holds the handle: the handle's inertia, the arm's stiffness and damping, and the
    grip's compliance in series with them (0: rigid)."""

    handle_inertia_kg_m2: float
    stiffness_nm_per_rad: float
    damping_nms_per_rad: float
    grip_stiffness_nm_per_rad: float = 0.0

    @classmethod
    def from_params(cls, params: ActuatorParams) -> Arm:
        """The simulated person of a parameter file's [sim.fixtures]."""
        return cls(*simulated_person(params))


def loop_gains(params: ActuatorParams, stiffness_nm_per_rad: float) -> CascadeGains:
    """The gains the file's controller runs at this stiffness (the scheduled one's at rest)."""
    c = params.controller
    return c.scheduled.gains_at(stiffness_nm_per_rad) if c.kind == "scheduled" else c


class PortModel:
    """The rendering loop of one actuator, its controller and the arm at its handle."""

    def __init__(self, params: ActuatorParams, arm: Arm | None = None) -> None:
        d = params.drive
        self.params = params
        self.arm = arm or Arm.from_params(params)
        self.dt_s = 1.0 / params.controller.loop_rate_hz
        self.delay_ticks = d.loop_delay_ticks
        self.inertia = d.reflected_inertia_kg_m2
        self.damping = params.friction.viscous_nms_per_rad + d.belt_ratio**2 * d.motor_damping_nms_per_rad

    def _plant(self, k: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The plant over one tick with the plate torque held, x' = A·x + B·u;
        x = (θ, θ̇, q, q̇[, y]), y the hand's side of the grip."""
        j, b, arm = self.inertia, self.damping, self.arm
        jh, ka, ba, kh = arm.handle_inertia_kg_m2, arm.stiffness_nm_per_rad, arm.damping_nms_per_rad, \
            arm.grip_stiffness_nm_per_rad
        if kh > 0.0 and ba > 0.0:
            # The massless hand between grip and arm: b_a·ẏ = k_h·(q − y) − k_a·y.
            a = np.array([[0, 1, 0, 0, 0],
                          [-k / j, -b / j, k / j, 0, 0],
                          [0, 0, 0, 1, 0],
                          [k / jh, 0, -(k + kh) / jh, 0, kh / jh],
                          [0, 0, kh / ba, 0, -(kh + ka) / ba]])
        else:
            if kh > 0.0:  # no arm damping: the hand is where both springs balance
                ka = ka * kh / (ka + kh)
            a = np.array([[0, 1, 0, 0], [-k / j, -b / j, k / j, 0], [0, 0, 0, 1],
                          [k / jh, 0, -(k + ka) / jh, -ba / jh]])
        n = a.shape[0]
        bu = np.zeros(n)
        bu[1] = 1.0 / j
        m = expm(np.block([[a, bu[:, None]], [np.zeros((1, n + 1))]]) * self.dt_s)
        return m[:n, :n], m[:n, n]

    def _controller(self, k: float, stiffness_nm_per_rad: float, damping_nms_per_rad: float
                    ) -> Callable[[float, float, NDArray[np.float64]], tuple[float, NDArray[np.float64]]]:
        """control/cascade.py's tick in impedance mode at spring stiffness k: from θ and q read
        and the memory (θ and q of the previous tick, their filtered rates, the outer and inner
        integrators, then the plate torques still in the drive's delay, oldest first), the plate
        torque acting over this tick and the memory after it."""
        g = loop_gains(self.params, k)
        a_f, b_f = differentiator_coefficients(g.velocity_filter_hz, self.dt_s)
        t, kv, bv, delay = self.dt_s, stiffness_nm_per_rad, damping_nms_per_rad, self.delay_ticks

        def control(theta: float, q: float, memory: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
            theta_prev, v_theta, q_prev, v_q, i_t, i_v = memory[:6]
            queued = memory[6:]
            v_theta = a_f * v_theta + b_f * (theta - theta_prev)
            v_q = a_f * v_q + b_f * (q - q_prev)
            e_tau = (-kv * q - bv * v_q) - k * (theta - q)
            e_vel = g.kpt * e_tau + i_t - v_theta
            u = g.kpv * e_vel + i_v
            acting, queued = (queued[0], np.append(queued[1:], u)) if delay else (u, queued)
            kept = [theta, v_theta, q, v_q, i_t + g.kit * e_tau * t, i_v + g.kiv * e_vel * t]
            return acting, np.concatenate([kept, queued])

        return control

    def transition(self, k: float, stiffness_nm_per_rad: float, damping_nms_per_rad: float
                   ) -> NDArray[np.float64]:
        """The closed loop's one-tick transition matrix at spring stiffness k (N·m/rad),
        rendering K_v = stiffness_nm_per_rad and B_v = damping_nms_per_rad."""
        a_p, b_p = self._plant(k)
        control = self._controller(k, stiffness_nm_per_rad, damping_nms_per_rad)
        n_p = a_p.shape[0]

        def tick(x: NDArray[np.float64]) -> NDArray[np.float64]:
            # x = the plant, then the controller's memory (see _controller).
            acting, memory = control(x[0], x[2], x[n_p:])
            return np.concatenate([a_p @ x[:n_p] + b_p * acting, memory])

        return np.column_stack([tick(e) for e in np.eye(n_p + 6 + self.delay_ticks)])

    def output_impedance(self, k: float, f_hz: ArrayLike, stiffness_nm_per_rad: float = 0.0,
                         damping_nms_per_rad: float = 0.0) -> NDArray[np.complex128]:
        """Z(e^{jωT}) at f_hz (N·m·s/rad): the torque the environment applies to the output per
        rad/s of its motion, the output moved as it is told and the arm left out: the actuator
        alone at its port, rendering K_v, B_v (0, 0: transparent).

        The output's angle moves on between the ticks (a straight line from one sample to the
        next, not held): through a stiff element the torque is k·(θ − q), a small difference of
        two large angles, and a held q would misplace it by k·ωT/2 (18 % at 12 Hz on `low`)."""
        j, b, dt = self.inertia, self.damping, self.dt_s
        a = np.array([[0.0, 1.0], [-k / j, -b / j]])
        inputs = np.array([[0.0, 0.0], [1.0 / j, k / j]])   # the plate torque and q
        m = expm(np.block([[a, inputs], [np.zeros((2, 4))]]) * dt)
        a_p, b_p = m[:2, :2], m[:2, 2:]
        # q's rise within the tick, ∫ e^{A(T−τ)}·B_q·τ/T dτ, times (q_{k+1} − q_k).
        lift = np.zeros((4, 4))
        lift[:2, :2], lift[:2, 2], lift[2, 3] = a, inputs[:, 1], 1.0 / dt
        ramp = expm(lift * dt)[:2, 3]
        control = self._controller(k, stiffness_nm_per_rad, damping_nms_per_rad)

        def tick(x: NDArray[np.float64], q: float) -> NDArray[np.float64]:
            # x = θ, θ̇, then the controller's memory; q an input.
            acting, memory = control(x[0], q, x[2:])
            return np.concatenate([a_p @ x[:2] + b_p @ np.array([acting, q]), memory])

        n = 8 + self.delay_ticks
        a_cl = np.column_stack([tick(e, 0.0) for e in np.eye(n)])
        b_cl = tick(np.zeros(n), 1.0)
        b_ramp = np.zeros(n)
        b_ramp[:2] = ramp
        c = np.zeros(n)
        c[0] = k   # the spring torque on the output, k·(θ − q): C·x + D·q
        f = np.asarray(f_hz, dtype=float)
        z = np.exp(2j * np.pi * f * dt)
        h = np.array([c @ np.linalg.solve(zi * np.eye(n) - a_cl, b_cl + (zi - 1.0) * b_ramp) - k for zi in z])
        return -h / (2j * np.pi * f)

    def spectral_radius(self, k: float, stiffness_nm_per_rad: float, damping_nms_per_rad: float) -> float:
        """The largest |pole|: below 1 the rendering is stable with this arm; how far above, how
        fast an oscillation grows (per tick)."""
        return float(np.max(np.abs(np.linalg.eigvals(self.transition(k, stiffness_nm_per_rad,
                                                                       damping_nms_per_rad)))))

    def stable(self, k: float, stiffness_nm_per_rad: float, damping_nms_per_rad: float) -> bool:
        return self.spectral_radius(k, stiffness_nm_per_rad, damping_nms_per_rad) < 1.0

    def largest_stable_stiffness(self, k: float, damping_nms_per_rad: float, hi: float = 1e4) -> float:
        """The largest K_v rendered stably at this B_v, up from K_v = 0 (bisected to 0.1 %): NaN
        if even K_v = 0 is not, inf if `hi` still is."""
        def ok(kv: float) -> bool:
            return self.stable(k, kv, damping_nms_per_rad)

        if not ok(0.0):
            return math.nan
        if ok(hi):
            return math.inf
        lo = 0.0
        while hi - lo > 1e-3 * hi:
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if ok(mid) else (lo, mid)
        return lo
