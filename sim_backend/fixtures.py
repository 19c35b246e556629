"""What the actuator's output is attached to on the simulated bench."""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Any

from rrsea_bench.errors import ConfigError
from rrsea_bench.model.sim_params import FixtureParams
from rrsea_bench.protocol import multisine_tones as multisine_tones_hz
from sim_backend.human import Multisine, SeriesHandle, VoluntaryMotion, envelope


class Fixture(ABC):
    """The load side: moves the outer plate (q) under the spring torque acting on it."""

    q_rad: float = 0.0
    q_dot_rad_s: float = 0.0
    moves = True  # False: q stays 0 and step does nothing, so the plant need not call it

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

    moves = False

    def step(self, t_s: float, dt_s: float, spring_torque_nm: float) -> None:
        pass

    def sensor_torque_nm(self, spring_torque_nm: float) -> float:
        return spring_torque_nm


class FreeOutput(Fixture):
    """Nothing on the output: the outer plate turns on its bearings, pulled by the spring. No
    torque sensor between output and frame: it reads NaN."""

    def __init__(self, params: FixtureParams, **options: Any) -> None:
        if options:
            raise ConfigError(f"fixture 'free' takes no options (got {', '.join(options)})")
        self.inertia = params.free_output_inertia_kg_m2
        self.damping = params.free_output_damping_nms_per_rad

    def step(self, t_s: float, dt_s: float, spring_torque_nm: float) -> None:
        # Viscous by a backward step: a light plate on a small damping does not chatter.
        self.q_dot_rad_s = (self.inertia * self.q_dot_rad_s + spring_torque_nm * dt_s) / (
            self.inertia + self.damping * dt_s)
        self.q_rad += self.q_dot_rad_s * dt_s


class Handle(Fixture):
    """A handle on the output moved by a person: a position source x_p(t) behind the arm's
    impedance. The sensor between handle and hand reads the torque the actuator applies to
    the person."""

    def __init__(self, params: FixtureParams, motion_amplitude_deg: float = 0.0,
                 motion_frequency_hz: float = 0.2, fade_in_s: float = 1.0,
                 still_from_s: float = math.inf, multisine_min_hz: float = 0.0,
                 multisine_max_hz: float = 0.0, multisine_tones: int = 0,
                 multisine_period_s: float = 0.0) -> None:
        self.inertia = params.handle_inertia_kg_m2
        self.k_arm = params.arm_stiffness_nm_per_rad
        self.b_arm = params.arm_damping_nms_per_rad
        self.amplitude_rad = math.radians(motion_amplitude_deg)
        self.omega = 2.0 * math.pi * motion_frequency_hz
        self.fade_in_s = fade_in_s
        self.still_from_s = still_from_s   # the person stops moving (faded out over fade_in_s before)
        self.hand_torque_nm = 0.0
        # The simulated person and handle (sim_backend/human.py); None: the clean sine, a rigid handle.
        self.motion: VoluntaryMotion | Multisine | None = None
        if multisine_tones:   # the output impedance's excitation: tones instead of the one sine
            tones = multisine_tones_hz(multisine_min_hz, multisine_max_hz, multisine_tones,
                                       multisine_period_s)
            self.motion = Multisine(self.amplitude_rad, tones, fade_in_s, still_from_s)
        elif params.motion_variability or params.tremor_deg:
            self.motion = VoluntaryMotion(self.amplitude_rad, motion_frequency_hz, fade_in_s,
                                          params.motion_variability, math.radians(params.tremor_deg),
                                          params.tremor_frequency_hz, params.person_seed, still_from_s)
        self.series: SeriesHandle | None = None
        if params.handle_stiffness_nm_per_rad:
            self.series = SeriesHandle(params.handle_stiffness_nm_per_rad, self.k_arm, self.b_arm)

    def person(self, t_s: float) -> tuple[float, float]:
        """The person's intended angle and velocity: a sine faded in over fade_in_s (and out
        before still_from_s)."""
        if self.amplitude_rad == 0.0:
            return 0.0, 0.0
        ramp, ramp_dot = envelope(t_s, self.fade_in_s, self.still_from_s)
        s, c = math.sin(self.omega * t_s), math.cos(self.omega * t_s)
        a = self.amplitude_rad
        return a * ramp * s, a * (ramp_dot * s + ramp * self.omega * c)

    def step(self, t_s: float, dt_s: float, spring_torque_nm: float) -> None:
        x, x_dot = self.person(t_s) if self.motion is None else self.motion.step(t_s, dt_s)
        if self.series is None:
            self.hand_torque_nm = self.k_arm * (x - self.q_rad) + self.b_arm * (x_dot - self.q_dot_rad_s)
        else:
            self.hand_torque_nm = self.series.torque_nm(dt_s, self.q_rad, x, x_dot)
        self._move(dt_s, spring_torque_nm + self.hand_torque_nm)

    def _move(self, dt_s: float, torque_nm: float) -> None:
        self.q_dot_rad_s += torque_nm / self.inertia * dt_s
        self.q_rad += self.q_dot_rad_s * dt_s

    def sensor_torque_nm(self, spring_torque_nm: float) -> float:
        return -self.hand_torque_nm


class Collision(Handle):
    """The person holds the handle still, lets go at release_s; it swings into a hard stop
    stop_offset_deg further on. The sensor reads the hand, then the stop."""

    def __init__(self, params: FixtureParams, release_s: float) -> None:
        super().__init__(params)
        self.release_s = release_s
        self.stop_offset_rad = math.radians(params.stop_offset_deg)
        self.k_contact = params.contact_stiffness_nm_per_rad
        self.b_contact = params.contact_damping_nms_per_rad
        self.stop_rad = math.inf
        self.direction = 1.0
        self.stop_torque_nm = 0.0

    def step(self, t_s: float, dt_s: float, spring_torque_nm: float) -> None:
        if t_s < self.release_s:
            super().step(t_s, dt_s, spring_torque_nm)
            return
        if self.stop_rad == math.inf:  # let go: the stop lies ahead, where the spring pushes
            self.direction = math.copysign(1.0, spring_torque_nm)
            self.stop_rad = self.q_rad + self.direction * self.stop_offset_rad
            self.hand_torque_nm = 0.0
        d = self.direction
        penetration = d * (self.q_rad - self.stop_rad)
        # Unilateral contact: the stop pushes back, never pulls.
        self.stop_torque_nm = -d * max(0.0, self.k_contact * penetration
                                       + self.b_contact * d * self.q_dot_rad_s) if penetration > 0 else 0.0
        self._move(dt_s, spring_torque_nm + self.stop_torque_nm)

    def sensor_torque_nm(self, spring_torque_nm: float) -> float:
        if self.stop_rad == math.inf:
            return -self.hand_torque_nm
        return -self.stop_torque_nm


FIXTURES: dict[str, type[Fixture]] = {"locked": LockedOutput, "free": FreeOutput, "handle": Handle,
                                      "collision": Collision}


def make_fixture(name: str, options: dict[str, Any], params: FixtureParams) -> Fixture:
    """The fixture `name`, with the protocol's options; one-line errors for bad options."""
    if name not in FIXTURES:
        raise ConfigError(f"fixture: unknown fixture '{name}' (known: {', '.join(FIXTURES)})")
    if name == "locked":
        return LockedOutput(**options)
    try:
        return FIXTURES[name](params, **options)  # type: ignore[call-arg]
    except TypeError as e:
        raise ConfigError(f"fixture_options for '{name}': {e}") from e
