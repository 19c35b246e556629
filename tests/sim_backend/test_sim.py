"""The simulated bench: sensors as the bench has them, delay, determinism, stability."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest

from rrsea_bench.backend.base import BackendOptions, create_backend
from rrsea_bench.log.reader import load_run
from rrsea_bench.model.params import load_params
from rrsea_bench.model.spring import SpringModel
from rrsea_bench.result import RunResult
from rrsea_bench.types import Command, DriveMode
from sim_backend.backend import SimBackend
from sim_backend.fixtures import LockedOutput
from sim_backend.plant import Plant, true_spring
from tests.helpers.simloop import drive, torque_loop, with_sim


def test_same_seed_same_run_other_seed_other_noise() -> None:
    p = load_params("high")
    cmds = [Command(DriveMode.CURRENT, current_a=3.0)] * 300
    a, b, c = drive(p, cmds, seed=4), drive(p, cmds, seed=4), drive(p, cmds, seed=5)
    assert a == b
    assert [s.sensor_torque_nm for s in a] != [s.sensor_torque_nm for s in c]


def test_encoders_are_17_bit_and_torque_sensor_has_its_resolution() -> None:
    states = drive(load_params("high"), [Command(DriveMode.CURRENT, current_a=4.0)] * 300)
    step = 2 * math.pi / 2**17
    angles = np.array([s.inner_angle_rad for s in states])
    np.testing.assert_allclose(angles / step, np.round(angles / step), atol=1e-6)
    torques = np.array([s.sensor_torque_nm for s in states])
    np.testing.assert_allclose(torques * 160.0, np.round(torques * 160.0), atol=1e-6)
    assert len(set(np.round(angles / step))) > 50  # it moved, through many counts


def test_a_command_acts_one_tick_after_it_is_written() -> None:
    p = with_sim(load_params("high"), current_noise_a=0.0)
    cmds: list[Command | None] = [None] * 30
    cmds[10] = Command(DriveMode.CURRENT, current_a=10.0)
    states = drive(p, cmds)
    current = [s.motor_current_a for s in states]
    assert current[11] == 0.0  # the command had not acted yet over (t10, t11]
    assert current[12] == pytest.approx(10.0)
    assert current[29] == pytest.approx(10.0)  # and it holds without being written again


def test_no_delay_when_configured_without() -> None:
    p = with_sim(load_params("high"), current_noise_a=0.0)
    p = dataclasses.replace(p, drive=dataclasses.replace(p.drive, loop_delay_ticks=0))
    cmds: list[Command | None] = [None] * 15
    cmds[10] = Command(DriveMode.CURRENT, current_a=10.0)
    assert drive(p, cmds)[11].motor_current_a == pytest.approx(10.0)


def test_position_mode_holds_a_deflection_against_the_spring() -> None:
    p = load_params("low")
    target = 2.0 * math.radians(8.0)  # motor angle for 8 deg at the inner plate
    states = drive(p, [Command(DriveMode.POSITION, position_rad=target)] * 1500)
    assert states[-1].deflection_rad == pytest.approx(math.radians(8.0), abs=math.radians(0.1))
    true = SpringModel.from_params(true_spring(p))
    assert states[-1].sensor_torque_nm == pytest.approx(
        true.torque_at(states[-1].deflection_rad - math.radians(p.sim.plant.encoder_zero_offset_deg)),
        abs=0.15)


def test_stable_at_the_stiffest_point_of_the_working_space() -> None:
    # Configuration 1 (= "high") near 31 deg is the stiffest the element gets: 2.17 N·m/deg.
    p = load_params("high")
    reference = np.full(3000, 28.0)
    sensor, model = torque_loop(p, reference)
    tail = model[-1000:]
    assert np.all(np.isfinite(sensor))
    assert tail.mean() == pytest.approx(28.0, abs=0.05)
    assert tail.std() < 0.05  # settled, no limit cycle
    assert SpringModel.from_params(p.spring).stiffness_nm_per_rad(
        SpringModel.from_params(p.spring).deflection_rad(28.0)) * math.pi / 180 > 2.0


def test_quasi_static_model_error_lands_near_the_papers(quasi_static_run: RunResult) -> None:
    # Paper: 0.21-0.28 N·m on hardware; the plant deviates from nominal as a unit would.
    m = quasi_static_run.analysis.metrics
    assert 0.21 / 1.5 < m["rms_error_nm"] < 0.28 * 1.5   # the paper's range, within 1.5×
    assert 1.5 < m["rms_error_pct_peak"] < 3.6
    assert m["hysteresis_nm"] == pytest.approx(load_params("high").spring.hysteresis_nm, rel=0.05)


def test_quasi_static_model_error_is_what_the_plant_deviation_predicts(quasi_static_run: RunResult) -> None:
    """The error the analysis reports, predicted from the plant's own parameters and the recorded
    deflections: the true spring (stiffness, pre-tension, offset, encoder zero) plus the sensor
    bias minus the nominal model, with the ±h hysteresis band on top (√(dev² + h²)). Measured
    2 % apart: the hysteresis is a Dahl element (corners rounded at 40 N·m/rad) and the sensor
    adds 0.004 N·m noise and 0.006 N·m steps; tolerance 5 %."""
    p = load_params("high")
    samples = load_run(quasi_static_run.mcap_path).samples
    beta = samples["deflection_rad"].to_numpy()
    true, nominal = SpringModel.from_params(true_spring(p)), SpringModel.from_params(p.spring)
    zero = math.radians(p.sim.plant.encoder_zero_offset_deg)
    deviation = true.torque_nm(beta - zero) + p.sim.plant.torque_sensor_bias_nm - nominal.torque_nm(beta)
    predicted = math.sqrt(float(np.mean(deviation**2)) + p.spring.hysteresis_nm**2)
    assert quasi_static_run.analysis.metrics["rms_error_nm"] == pytest.approx(predicted, rel=0.05)
    assert quasi_static_run.analysis.metrics["mean_error_nm"] == pytest.approx(float(np.mean(deviation)),
                                                                              abs=0.01)


def test_the_plant_is_not_the_nominal_model() -> None:
    p = load_params("medium")
    nominal, true = SpringModel.from_params(p.spring), SpringModel.from_params(true_spring(p))
    assert true.torque_at(0.2) != pytest.approx(nominal.torque_at(0.2), rel=0.01)
    assert isinstance(create_backend("sim", BackendOptions(params=p)), SimBackend)


@pytest.mark.parametrize("loop", ["plain", "effects"])
def test_the_simulated_drives_velocity_loop_does_not_wind_up_at_its_current_limit(loop: str) -> None:
    """A drive's velocity PI integrates only while its current is inside the limit (conditional
    integration, the usual anti-windup of a servo drive). Demanding 30 rad/s of the motor against
    the locked output, the spring stalls the plate with the current at its limit for most of a
    second; then the demand reverses to -30 rad/s. With the integral held while saturated, it
    holds less than the limit, so the current is kp·(-30 - n·θ̇) + I <= limit - 13.5 A at once
    (kp = 0.45 A·s/rad): within a millisecond (the 1 kHz lag of "effects" included) it is at
    least kp·30/2 below the limit. Wound up, the integral (about ki·30·0.9 s = 800 A) held the
    current at +35 A, pushing on against the reversed demand, for most of a second more.

    Planted: sim_backend/plant.py, Plant.run, the `if -limit < current < limit:` guard of
    `vel_integral += ki_vel * e * dt` dropped (the drive's integrator winds up) passed the suite
    before this test."""
    p = load_params("high")
    if loop == "effects":   # only the paper profile's current-loop lag: Plant._run_effects
        p = dataclasses.replace(p, drive=dataclasses.replace(p.drive, current_loop_bandwidth_hz=1000.0))
    plant = Plant(p, LockedOutput())
    assert (plant.effects is not None) == (loop == "effects")
    dt = 1.0 / p.controller.loop_rate_hz / p.sim.substeps
    limit, kp = p.drive.current_limit_a, p.drive.loops.velocity_kp_a_s_per_rad
    assert kp == 0.45
    saturated = 0
    for _ in range(round(1.0 / dt)):
        plant.step(dt, DriveMode.VELOCITY, 0.0, 30.0, 0.0)
        saturated += plant.current_a >= limit - 1e-6
    assert saturated * dt > 0.5 and plant.current_a == pytest.approx(limit, abs=1e-6)  # stalled at the limit
    assert abs(plant.theta_dot) < 1e-3
    plant.run(round(1e-3 / dt), dt, DriveMode.VELOCITY, 0.0, -30.0, 0.0)
    assert plant.current_a <= limit - kp * 30.0 / 2


def test_the_twins_person_waits_for_the_drive_to_be_switched_on() -> None:
    """On the twins the person moving the handle starts when the drive is first switched on, as
    an operator waits for the run: the start-up checks read the encoders at rest however late a
    loaded machine lets them run (they refused a run, "deflection -3.14° with the drive off",
    when the person had started a second early). Planted: twin_plant.py never holds the
    fixture's clock (`plant.t_s = 0.0` left out): the handle moves before the drive is on."""
    from sim_backend.twin_plant import TwinPlant

    person = {"motion_amplitude_deg": 15.0, "motion_frequency_hz": 0.2}
    twin = TwinPlant(load_params("high"), "handle", person)
    start = time.perf_counter()
    while time.perf_counter() - start < 1.5:    # past the motion's 1 s fade-in, were it running
        assert abs(math.degrees(twin.read().outer_rad)) < 0.2
        time.sleep(0.01)
    twin.set_command(Command(DriveMode.CURRENT, current_a=0.0))
    moved = 0.0
    while twin.plant.t_s < 1.5:                 # the fixture's own time: a held-off thread waits longer
        moved = max(moved, abs(math.degrees(twin.read().outer_rad)))
        time.sleep(0.01)
    assert moved > 5.0   # the 15° sine, faded in over its first second
