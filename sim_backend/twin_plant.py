"""The simulated plant on wall-clock time, shared by the device twins.

Every device request first advances the plant to now (under one lock), so each answer is
the plant's state at the moment it was asked; a background thread keeps it moving between.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass

import numpy as np

from rrsea_bench.model.params import ActuatorParams
from rrsea_bench.types import Command, DriveMode
from sim_backend.fixtures import make_fixture
from sim_backend.plant import Plant

_MAX_CATCH_UP_S = 0.05  # after a stall longer than this the plant skips ahead rather than racing
# The drive's own command watchdog: a torque or current setpoint not renewed for this long falls
# to zero, as the MIT firmware's CAN timeout does; position and velocity setpoints are held.
COMMAND_TIMEOUT_S = 0.01


@dataclass(frozen=True)
class PdCommand:
    """The MIT drive's own law, run at the plant rate: τ = kp·(p - p_m) + kd·(v - v_m) + τ_ff."""

    position_rad: float
    velocity_rad_s: float
    kp: float
    kd: float
    torque_nm: float
    torque_limit_nm: float


@dataclass(frozen=True)
class Reading:
    """What the twin's sensors see, true values (each device adds its own quantisation)."""

    t_s: float
    motor_position_rad: float   # at the drive output, in the drive's own frame
    motor_velocity_rad_s: float
    motor_current_a: float
    inner_rad: float            # plate encoders, with the unit's zero offset
    outer_rad: float
    sensor_torque_nm: float     # NaN where the fixture has no torque sensor
    winding_c: float            # the winding's temperature (each drive adds its sensor's noise)


class TwinPlant:
    """The plant, its drive command, and the noise its sensors add."""

    def __init__(self, params: ActuatorParams, fixture: str = "locked",
                 fixture_options: dict[str, object] | None = None, seed: int = 0,
                 motor_offset_rad: float = 0.0, person_waits: bool = True) -> None:
        self.params = params
        sim = params.sim
        self.plant = Plant(params, make_fixture(fixture, dict(fixture_options or {}), sim.fixtures))
        self.dt_s = 1.0 / params.controller.loop_rate_hz / sim.substeps
        self.k_m = params.drive.torque_constant_nm_per_a
        self.motor_offset_rad = motor_offset_rad
        self.encoder_zero_rad = math.radians(sim.plant.encoder_zero_offset_deg)
        self.rng = np.random.default_rng(seed)
        self.lock = threading.Lock()
        self.command: Command | PdCommand = Command(DriveMode.OFF)
        self._t0 = time.perf_counter()
        self._steps = 0
        self._reading: Reading | None = None
        self._command_expires_step = 0
        self._reading_step = -1
        # The fixture's clock (a person's motion, a collision's release) starts when the drive is
        # first switched on: an operator waits for the run. A person already moving when the
        # start-up checks read the encoders is rightly refused, and on a loaded machine those
        # checks come a second late.
        self._fixture_started = not person_waits

    @property
    def t_s(self) -> float:
        return self._steps * self.dt_s

    def advance(self) -> None:
        """Integrate to now under the current command (call with the lock held)."""
        target = int((time.perf_counter() - self._t0) / self.dt_s)
        behind = target - self._steps
        if behind * self.dt_s > _MAX_CATCH_UP_S:
            skip = behind - int(_MAX_CATCH_UP_S / self.dt_s)
            self._steps += skip
            self.plant.t_s += skip * self.dt_s
        plant, dt, c = self.plant, self.dt_s, self.command
        expires = self._command_expires_step
        while self._steps < target:
            if not self._fixture_started:
                plant.t_s = 0.0   # held at every step: the person starts from stillness, not a twitch
            if self._steps >= expires and (isinstance(c, PdCommand) or c.mode == DriveMode.CURRENT):
                plant.step(dt, DriveMode.CURRENT, 0.0, 0.0, 0.0)
            elif isinstance(c, PdCommand):
                p_m = plant.n * plant.theta_a + self.motor_offset_rad  # the motor end of the belt
                tau = c.kp * (c.position_rad - p_m) + c.kd * (c.velocity_rad_s - plant.n * plant.theta_dot)
                tau = max(-c.torque_limit_nm, min(c.torque_limit_nm, tau + c.torque_nm))
                plant.step(dt, DriveMode.CURRENT, tau / self.k_m, 0.0, 0.0)
            else:
                # The drive's position loop works in its own frame: the offset comes off here.
                plant.step(dt, c.mode, c.current_a, c.velocity_rad_s, c.position_rad - self.motor_offset_rad)
            self._steps += 1

    def set_command(self, command: Command | PdCommand) -> None:
        with self.lock:
            self.advance()
            self.command = command
            self._fixture_started |= isinstance(command, PdCommand) or command.mode != DriveMode.OFF
            self._command_expires_step = self._steps + round(COMMAND_TIMEOUT_S / self.dt_s)
            self._reading = None

    def read(self) -> Reading:
        """The sensors' view now; within one plant step every device sees the same sample."""
        sim = self.params.sim
        with self.lock:
            self.advance()
            if self._reading is not None and self._reading_step == self._steps:
                return self._reading
            p = self.plant
            sensor = p.fixture.sensor_torque_nm(p.spring_torque_nm)
            self._reading_step = self._steps
            self._reading = Reading(
                t_s=self.t_s,
                motor_position_rad=p.n * p.theta_a + self.motor_offset_rad,
                motor_velocity_rad_s=p.n * p.theta_dot,
                motor_current_a=p.current_a + float(self.rng.standard_normal()) * sim.current_noise_a,
                inner_rad=p.theta + self.encoder_zero_rad,
                outer_rad=p.fixture.q_rad,
                sensor_torque_nm=sensor + float(self.rng.standard_normal()) * sim.torque_sensor_noise_nm,
                winding_c=p.winding.winding_c,
            )
            return self._reading
