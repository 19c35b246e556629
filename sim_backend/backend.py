"""The `sim` backend: the plant behind sensors as the bench has them.

17-bit plate encoders (with the unit's zero offset), a torque sensor with noise, bias and
1/160 N·m resolution, a noisy current reading, and a transport delay of whole ticks
between a command and its effect. Runs on simulated time: the clock's sleep steps the plant.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np

from rrsea_bench.backend.base import Backend, BackendOptions
from rrsea_bench.backend.clock import Clock
from rrsea_bench.backend.safety import FollowingWatchdog, PassivityWatchdog, SafetyLimits, WindingWatchdog
from rrsea_bench.errors import ConfigError
from rrsea_bench.model.params import ActuatorParams
from rrsea_bench.model.spring import SpringModel
from rrsea_bench.types import ZERO_CURRENT, Command, DriveMode, State
from sim_backend.fixtures import make_fixture
from sim_backend.plant import Plant
from sim_backend.plugin import OPTIONS

_NOISE_BLOCK = 4096
# Semi-implicit Euler is stable to ω·dt = 2; well below that it is also accurate (0.5: the
# stiffest spring mode's frequency within 1 %).
_MAX_OMEGA_DT = 0.5


class SimClock(Clock):
    """Simulated time: sleeping until t integrates the plant up to t."""

    def __init__(self, backend: SimBackend) -> None:
        self._backend = backend

    def now(self) -> float:
        b = self._backend
        return b._steps * b.dt_s  # time_s, without the property: twice a tick

    def sleep_until(self, t_s: float) -> None:
        self._backend.advance_to(t_s)


class SimBackend(Backend):
    """Simulated RRSEAns on the bench; deterministic for a given seed."""

    name = "sim"
    realtime = False
    OPTIONS = OPTIONS

    def __init__(self, options: BackendOptions) -> None:
        super().__init__(options)
        p = options.params
        self.sim = p.sim
        self.tick_s = 1.0 / p.controller.loop_rate_hz
        self.dt_s = self.tick_s / p.sim.substeps
        self.encoder_step_rad = 2.0 * math.pi / 2**p.sensors.encoder_bits
        self.encoder_zero_rad = math.radians(p.sim.plant.encoder_zero_offset_deg)
        self.rng = np.random.default_rng(self.option_values["seed"])
        self._gauss = GaussianStream(self.rng)
        # Its own stream: the other signals' noise stays what it was for a seed.
        self._temperature_noise = GaussianStream(np.random.default_rng([self.option_values["seed"], 22]))
        self._sensor_bias_nm = p.sim.plant.torque_sensor_bias_nm
        self._sensor_resolution_nm = p.sensors.torque_sensor_resolution_nm
        fixture = make_fixture(options.fixture, dict(options.fixture_options), p.sim.fixtures)
        self.plant = Plant(p, fixture)
        _check_plant_step(p, self.plant, self.dt_s)
        # The safety limits of the parameter file, judged by the model the controller believes.
        self.safety_model = SpringModel.from_params(p.spring)
        self.safety = SafetyLimits.from_settings(self.safety_model, p.safety, p.drive.current_limit_a)
        self.following = FollowingWatchdog.from_settings(p.safety)
        self.winding = WindingWatchdog.from_settings(p.thermal, p.safety)
        self.passivity = PassivityWatchdog.from_settings(self.safety_model, p.safety)
        # (plant step from which it acts, command): counted in whole steps, nothing to round.
        self._pending: deque[tuple[int, Command]] = deque()
        self.delay_steps = p.drive.loop_delay_ticks * p.sim.substeps
        self._active_command = ZERO_CURRENT
        self._steps = 0

    def clock(self) -> Clock:
        return SimClock(self)

    def advance_to(self, t_s: float) -> None:
        """Integrate the plant to t_s; a command acts from `drive.loop_delay_ticks` ticks after
        it was written."""
        plant, pending, dt = self.plant, self._pending, self.dt_s
        steps = self._steps
        end = steps + round((t_s - steps * dt) / dt)
        while steps < end:
            while pending and pending[0][0] <= steps:
                self._active_command = pending.popleft()[1]
            # Run the plant in one go up to the step at which the next command takes effect.
            stop = end if not pending else min(end, pending[0][0])
            c = self._active_command
            plant.run(stop - steps, dt, c.mode, c.current_a, c.velocity_rad_s, c.position_rad)
            steps = self._steps = stop

    @property
    def time_s(self) -> float:
        """Simulated time, counted in whole plant steps so that it never drifts."""
        return self._steps * self.dt_s

    def _on_configure(self) -> None:
        self._pending.clear()
        self._active_command = Command(DriveMode.OFF)

    def _on_activate(self) -> None:
        self._active_command = ZERO_CURRENT

    def _read(self) -> State:
        plant, sim = self.plant, self.sim
        q = plant.fixture.q_rad
        sensor = plant.fixture.sensor_torque_nm(plant.spring_torque_nm)
        if sensor == sensor:  # a sensor is fitted: bias, noise, then its resolution
            sensor += self._sensor_bias_nm + self._gauss() * sim.torque_sensor_noise_nm
            res = self._sensor_resolution_nm
            if res > 0.0:
                sensor = round(sensor / res) * res
        n, step = plant.n, self.encoder_step_rad
        inner = round((plant.theta + self.encoder_zero_rad) / step) * step
        # Positional, in State's field order: the motor's encoder at the belt's motor end (it
        # sees the belt's stretch and backlash, where there are any), the plates' rounded.
        return State(self._steps * self.dt_s, n * plant.theta_a, n * plant.theta_dot,
                     plant.current_a + self._gauss() * sim.current_noise_a, inner, round(q / step) * step,
                     sensor, plant.winding.winding_c + self._temperature_noise() * sim.temperature_noise_c)

    def _write(self, command: Command) -> None:
        self._pending.append((self._steps + self.delay_steps, command))

    def _on_deactivate(self) -> None:
        # Deactivation is immediate, not delayed: the drive's enable line drops now.
        self._pending.clear()
        self._active_command = Command(DriveMode.OFF)

    def settings(self) -> dict[str, Any]:
        return {"fixture": self.options.fixture, "seed": self.option_values["seed"]}


class GaussianStream:
    """Standard normal draws one at a time, made in blocks: a float from a list costs less than a
    draw a tick."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self._block: list[float] = []
        self._i = 0

    def __call__(self) -> float:
        if self._i >= len(self._block):
            self._block = self.rng.standard_normal(_NOISE_BLOCK).tolist()  # floats index faster
            self._i = 0
        self._i += 1
        return self._block[self._i - 1]


def _check_plant_step(params: ActuatorParams, plant: Plant, dt_s: float) -> None:
    """The plant's step must resolve the stiffest spring mode: one line naming the keys if not."""
    lo, hi = plant.spring.deflection_limits_rad()
    k_max = float(np.max(plant.spring.stiffness_nm_per_rad(np.linspace(lo, hi, 201))))
    omega_dt = math.sqrt(k_max / plant.inertia) * dt_s
    if omega_dt > _MAX_OMEGA_DT:
        need = math.ceil(params.sim.substeps * omega_dt / _MAX_OMEGA_DT)
        raise ConfigError(
            f"{params.source or params.name}: plant step {dt_s * 1e3:.3g} ms (controller.loop_rate_hz = "
            f"{params.controller.loop_rate_hz:g}, sim.substeps = {params.sim.substeps}) is too long for the "
            f"spring's stiffest mode (ω·dt = {omega_dt:.2f} > {_MAX_OMEGA_DT:g}); set sim.substeps ≥ {need}")
