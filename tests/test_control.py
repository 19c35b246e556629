"""The discrete cascade PI: differentiator, saturation and anti-windup, closed loop on the sim."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from simloop import torque_loop

from rrsea_bench.control import CascadePI, Differentiator
from rrsea_bench.errors import ConfigError
from rrsea_bench.hal import State
from rrsea_bench.model import SpringModel
from rrsea_bench.params import load_params


def at_rest(deflection_rad: float = 0.0) -> State:
    return State(t_s=0.0, motor_angle_rad=0.0, motor_velocity_rad_s=0.0, motor_current_a=0.0,
                 inner_angle_rad=deflection_rad, outer_angle_rad=0.0)


def test_differentiator_follows_a_ramp_and_rolls_off_a_step() -> None:
    d = Differentiator(cutoff_hz=100.0, dt_s=1e-3)
    out = [d.update(2.0 * k * 1e-3) for k in range(200)]
    assert out[-1] == pytest.approx(2.0, rel=1e-6)
    d = Differentiator(cutoff_hz=100.0, dt_s=1e-3)
    d.update(0.0)
    # A unit step: a filtered impulse, bounded by ω_c, not 1/dt.
    assert d.update(1.0) < 2 * np.pi * 100.0


def test_current_saturates_and_integrators_do_not_wind_up() -> None:
    p = load_params("high")
    c = CascadePI(p.controller, p.controller.loop_rate_hz, p.drive, SpringModel.from_params(p.spring))
    state = at_rest()
    for _ in range(2000):  # a demand the drive cannot meet, with the plant stuck
        current = c.update(100.0, state)
    assert current == pytest.approx(p.drive.current_limit_a)
    wound = c.torque_integral
    for _ in range(2000):
        c.update(100.0, state)
    assert c.torque_integral == wound  # frozen while saturated
    ticks = next(k for k in range(1000) if abs(c.update(0.0, state)) < p.drive.current_limit_a)
    assert ticks < 50  # leaves saturation promptly once the demand goes


@pytest.mark.parametrize("config", ["high", "medium", "low"])
def test_closed_loop_step_settles_on_the_demand(config: str) -> None:
    ref = np.where(np.arange(2500) >= 500, 6.0, 0.0)
    _, model = torque_loop(load_params(config), ref)
    assert model[-500:].mean() == pytest.approx(6.0, abs=0.02)
    assert model[500:].max() < 6.0 * 1.35  # lively, not unstable


@pytest.mark.parametrize("config", ["high", "medium", "low"])
def test_sine_tracking_error_against_the_spring_estimate_is_in_the_papers_range(config: str) -> None:
    t = np.arange(int(4 / 0.3 * 1000)) * 1e-3
    ref = 10.0 * np.sin(2 * np.pi * 0.3 * t)
    _, model = torque_loop(load_params(config), ref)
    after_first_period = slice(int(1000 / 0.3), None)
    rms = np.sqrt(np.mean((model - ref)[after_first_period] ** 2))
    assert rms < 0.2  # paper: 0.095-0.143 N·m


def test_scheduled_gains_follow_the_table_fall_at_once_and_rise_rate_limited() -> None:
    from rrsea_bench.control import ScheduledCascadePI

    p = load_params("high")
    model = SpringModel.from_params(p.spring)
    s = p.controller.scheduled
    c = ScheduledCascadePI(s, p.controller.loop_rate_hz, p.drive, model)

    def table_at(tau: float) -> tuple[float, float]:
        kpt, kit = s.outer_gains(model.stiffness_nm_per_rad(model.deflection_rad(tau)))
        return float(kpt), float(kit)

    assert (c.kpt, c.kit) == pytest.approx(table_at(0.0), rel=1e-3)  # softest, at rest
    c.update(8.0, at_rest(float(model.deflection_rad(8.0))))  # a stiffer demand: lower gains now
    assert (c.kpt, c.kit) == pytest.approx(table_at(8.0), rel=1e-3)
    kpts = []
    for _ in range(500):  # back to rest: the gains climb, never faster than the rate
        c.update(0.0, at_rest())
        kpts.append(c.kpt)
    steps = np.diff(np.log(kpts))
    assert steps.max() <= s.gain_rate_per_s / p.controller.loop_rate_hz + 1e-12
    assert kpts[-1] == pytest.approx(table_at(0.0)[0], rel=1e-3)


def test_a_schedule_table_that_does_not_line_up_is_refused(tmp_path: Path) -> None:
    text = (Path(load_params().source).read_text()
            .replace("kit = [469.627, 412.08,", "kit = [412.08,"))
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    with pytest.raises(ConfigError, match=r"bad.toml: \[controller.scheduled\]: .* same, non-zero length"):
        load_params(bad)


@pytest.mark.parametrize("config", ["high", "medium", "low"])
def test_scheduled_controller_tracks_a_sine_no_worse_than_the_paper_gains(config: str) -> None:
    import dataclasses

    t = np.arange(int(4 / 0.3 * 1000)) * 1e-3
    ref = 10.0 * np.sin(2 * np.pi * 0.3 * t)
    after_first_period = slice(int(1000 / 0.3), None)
    rms = {}
    for kind in ("pi", "scheduled"):
        p = load_params(config)
        p = dataclasses.replace(p, controller=dataclasses.replace(p.controller, kind=kind))
        _, model = torque_loop(p, ref)
        rms[kind] = np.sqrt(np.mean((model - ref)[after_first_period] ** 2))
    assert rms["scheduled"] <= rms["pi"] * 1.05


def test_scheduling_on_the_measured_deflection_tames_a_step_across_the_stiffening() -> None:
    import dataclasses

    # 0 → 6 N·m in the high configuration sweeps K_eq eight-fold: gains picked for where the
    # demand ends up are weak where the element still is, and the step overshoots.
    ref = np.where(np.arange(1500) >= 500, 6.0, 0.0)
    overshoot = {}
    for on in ("demand", "deflection"):
        p = load_params("high")
        schedule = dataclasses.replace(p.controller.scheduled, schedule_on=on)
        p = dataclasses.replace(p, controller=dataclasses.replace(p.controller, kind="scheduled",
                                                                   scheduled=schedule))
        _, model = torque_loop(p, ref)
        overshoot[on] = (model[500:].max() - 6.0) / 6.0
        assert model[-200:].mean() == pytest.approx(6.0, abs=0.05)
    assert overshoot["deflection"] < 0.8 * overshoot["demand"]
