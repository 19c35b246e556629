"""The discrete cascade PI: differentiator, saturation and anti-windup, closed loop on the sim."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from rrsea_bench.control.cascade import (
    CascadePI,
    Commander,
    Differentiator,
    ScheduledCascadePI,
    make_controller,
)
from rrsea_bench.errors import ConfigError
from rrsea_bench.model.params import load_params
from rrsea_bench.model.spring import SpringModel
from rrsea_bench.types import DriveMode, SetpointMode, State
from tests.helpers.simloop import torque_loop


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
    from rrsea_bench.control.cascade import ScheduledCascadePI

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
    kpts = [c.kpt]   # from the low gains at 8 N·m: the first step back is rate-limited too
    for _ in range(500):  # back to rest: the gains climb, never faster than the rate
        c.update(0.0, at_rest())
        kpts.append(c.kpt)
    steps = np.diff(np.log(kpts))
    assert steps.max() <= s.gain_rate_per_s / p.controller.loop_rate_hz + 1e-12
    assert kpts[-1] == pytest.approx(table_at(0.0)[0], rel=1e-3)


def test_a_schedule_table_that_does_not_line_up_is_refused(tmp_path: Path) -> None:
    import re

    # One value fewer in the scheduled table's kit, whatever the values are.
    text = re.sub(r"^kit = \[[^,\]]+, ", "kit = [", Path(load_params().source).read_text(), count=1,
                  flags=re.MULTILINE)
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
    # demand ends up are weak where the element still is, and the step overshoots. On a table
    # designed for 18 Hz at every stiffness (issue 7's; the shipped one lowers the bandwidth where
    # high's demand-scheduled steps end, issue 25, so that it passes `step` on the demand).
    ref = np.where(np.arange(1500) >= 500, 6.0, 0.0)
    overshoot = {}
    for on in ("demand", "deflection"):
        p = load_params("high")
        schedule = dataclasses.replace(
            p.controller.scheduled, schedule_on=on, kpv=0.2, kiv=4.0, velocity_filter_hz=450.0,
            kpt=(9.86292, 6.8685, 4.71572, 3.20945, 2.1887, 1.47725, 0.93182, 0.49307, 0.13677),
            kit=(469.627, 412.08, 369.99, 338.66, 318.135, 308.776, 306.146, 304.721, 301.605))
        p = dataclasses.replace(p, controller=dataclasses.replace(p.controller, kind="scheduled",
                                                                   scheduled=schedule))
        _, model = torque_loop(p, ref)
        overshoot[on] = (model[500:].max() - 6.0) / 6.0
        assert model[-200:].mean() == pytest.approx(6.0, abs=0.05)
    assert overshoot["deflection"] < 0.8 * overshoot["demand"]


# -- hand-computed ticks: the discrete laws as the module docstring writes them ------------------

P = load_params("high")
DT = 1e-3


def cascade() -> CascadePI:
    return CascadePI(P.controller, 1.0 / DT, P.drive, SpringModel.from_params(P.spring))


def test_differentiator_by_hand() -> None:
    """Backward Euler of ω_c·s/(s + ω_c): y_k = (y_{k-1} + ω_c·(x_k - x_{k-1})) / (1 + ω_c·dt)."""
    wc = 2 * np.pi * 100.0
    d = Differentiator(cutoff_hz=100.0, dt_s=DT)
    assert d.update(5.0) == 0.0   # the first sample has no history
    y1 = wc * 1.0 / (1 + wc * DT)
    assert d.update(6.0) == pytest.approx(y1, rel=1e-12)
    assert d.update(6.0) == pytest.approx(y1 / (1 + wc * DT), rel=1e-12)
    d.restart(10.0, 3.0)   # after a gap: x_prev and the output start over
    assert d.value == 3.0
    assert d.update(10.5) == pytest.approx((3.0 + wc * 0.5) / (1 + wc * DT), rel=1e-12)


def test_cascade_pi_first_two_ticks_by_hand() -> None:
    """θ̇_d = K_pt·e + ∫K_it·e, i = (K_pv·(θ̇_d - θ̇) + ∫K_iv·(θ̇_d - θ̇)) / (n·k_m); θ̇ = 0 at rest."""
    g, tpa = P.controller, P.drive.plate_torque_per_amp
    model = SpringModel.from_params(P.spring)
    c = cascade()
    beta = 0.05
    s = at_rest(beta)
    e = 2.0 - model.torque_at(beta)
    i1 = g.kpv * g.kpt * e / tpa
    assert c.update(2.0, s) == pytest.approx(i1, rel=1e-12)
    assert c.tau_model_nm == pytest.approx(model.torque_at(beta), rel=1e-12)
    assert c.torque_integral == pytest.approx(g.kit * e * DT, rel=1e-12)
    assert c.velocity_integral == pytest.approx(g.kiv * g.kpt * e * DT, rel=1e-12)
    theta_dot_d = g.kpt * e + g.kit * e * DT
    i2 = (g.kpv * theta_dot_d + g.kiv * g.kpt * e * DT) / tpa
    assert c.update(2.0, s) == pytest.approx(i2, rel=1e-12)
    assert not c.saturated


def test_cascade_pi_integrates_out_of_saturation_but_not_into_it() -> None:
    """Clamping anti-windup: saturated one way, an error the other way still integrates."""
    c = cascade()
    c.velocity_integral = 1e3   # far beyond the limit: saturated positive
    c.torque_integral = 50.0
    s = at_rest()
    assert c.update(5.0, s) == P.drive.current_limit_a and c.saturated   # e_τ > 0 pushes further in
    assert (c.velocity_integral, c.torque_integral) == (1e3, 50.0)
    c.update(-5.0, s)   # e_τ < 0: out of saturation, the torque integrator moves
    assert c.torque_integral == pytest.approx(50.0 - 5.0 * P.controller.kit * DT, rel=1e-12)
    c = cascade()
    c.velocity_integral = -1e3
    assert c.update(-5.0, s) == -P.drive.current_limit_a and c.torque_integral == 0.0


def test_commander_modes_by_hand() -> None:
    c = Commander(cascade(), belt_ratio=2.0)
    s = State(t_s=0.0, motor_angle_rad=0.7 + 2.0 * 0.1, motor_velocity_rad_s=0.0, motor_current_a=0.0,
              inner_angle_rad=0.1, outer_angle_rad=0.02)
    assert c.command(SetpointMode.OFF, 3.0, s).mode == DriveMode.OFF
    cmd = c.command(SetpointMode.CURRENT, -1.25, s)
    assert (cmd.mode, cmd.current_a) == (DriveMode.CURRENT, -1.25)
    # Deflection: motor target = n·(q + β_d) + the motor/plate zero offset fixed at the first call.
    cmd = c.command(SetpointMode.DEFLECTION, 0.05, s)
    assert cmd.mode == DriveMode.POSITION and cmd.position_rad == pytest.approx(2.0 * (0.02 + 0.05) + 0.7)
    moved = State(t_s=0.001, motor_angle_rad=5.0, motor_velocity_rad_s=0.0, motor_current_a=0.0,
                  inner_angle_rad=0.3, outer_angle_rad=-0.01)
    assert c.command(SetpointMode.DEFLECTION, -0.04, moved).position_rad == pytest.approx(
        2.0 * (-0.01 - 0.04) + 0.7)   # the offset stays what it was
    # In every mode the spring estimate follows the measured deflection.
    assert c.controller.tau_model_nm == pytest.approx(c.controller.model.torque_at(0.31), rel=1e-12)
    cmd = c.command(SetpointMode.TORQUE, 1.0, moved)
    assert cmd.mode == DriveMode.CURRENT and cmd.current_a != 0.0


def test_commander_resync_restarts_the_velocity_from_the_drive() -> None:
    c = Commander(cascade(), belt_ratio=2.0)
    s = State(t_s=0.0, motor_angle_rad=0.0, motor_velocity_rad_s=3.0, motor_current_a=0.0,
              inner_angle_rad=0.2, outer_angle_rad=0.0)
    c.resync(s)
    assert c.controller.velocity.value == 1.5   # motor side / belt ratio
    c.resync(State(t_s=0.0, motor_angle_rad=0.0, motor_velocity_rad_s=math.nan, motor_current_a=0.0,
                   inner_angle_rad=0.2, outer_angle_rad=0.0))
    assert c.controller.velocity.value == 0.0   # no drive velocity: start from rest


def test_make_controller_builds_the_kind_the_file_names() -> None:
    import dataclasses

    assert type(make_controller(P)) is CascadePI
    scheduled = dataclasses.replace(P, controller=dataclasses.replace(P.controller, kind="scheduled"))
    c = make_controller(scheduled)
    assert isinstance(c, ScheduledCascadePI)
    assert c.model == SpringModel.from_params(P.spring) and c.dt_s == 1.0 / P.controller.loop_rate_hz


def test_scheduled_gains_interpolate_the_table_exactly() -> None:
    """The gains at τ_d are the table's, log-interpolated on its 2001-point torque grid; checked
    against the schedule's own design law at K_eq(β(τ_d)) (tolerance 1e-4: the log-linear
    interpolation over one 0.03 N·m grid step errs by up to 1.1e-5). Each demand is looked up by
    a controller at rest, whose gains are the table's highest (its softest point), so they fall
    and follow at once; the ends of the grid are held."""
    model = SpringModel.from_params(P.spring)
    s = P.controller.scheduled
    c = ScheduledCascadePI(s, 1.0 / DT, P.drive, model)
    expected0 = s.gains_at(float(model.stiffness_at_torque(0.0)))
    assert (c.kpt, c.kit) == (expected0.kpt, expected0.kit)   # before any tick: the gains at rest
    lo, hi = model.torque_limits_nm()
    step = (hi - lo) / 2000
    for tau in (3.3, 7.77, 15.01, hi - 0.5 * step, hi, hi + 1.0):
        kpt, kit = ScheduledCascadePI(s, 1.0 / DT, P.drive, model).outer_gains(tau, 0.0)
        want = s.outer_gains(model.stiffness_at_torque(min(tau, hi)))
        assert (kpt, kit) == pytest.approx((float(want[0]), float(want[1])), rel=1e-4), tau
    for tau in (-3.3, -15.01, lo + 0.5 * step, lo, lo - 1.0):
        kpt, kit = ScheduledCascadePI(s, 1.0 / DT, P.drive, model).outer_gains(tau, 0.0)
        want = s.outer_gains(model.stiffness_at_torque(max(tau, lo)))
        assert (kpt, kit) == pytest.approx((float(want[0]), float(want[1])), rel=1e-4), tau


@pytest.mark.parametrize("config", ["high", "medium", "low"])
def test_scheduled_gains_beyond_the_table_are_its_ends(config: str) -> None:
    """A demand past the element's torque range (a bad setpoint, the model's torque at a limit)
    gets the gains at the table's end, never an extrapolation of its last step: on `low` the end
    is not flat, and 50 N·m past it the unclamped fraction gave K_pt 0.074 for 0.101. Planted:
    the interpolation fraction unclamped passed the suite before this test."""
    params = load_params(config)
    model = SpringModel.from_params(params.spring)
    s = params.controller.scheduled
    lo, hi = model.torque_limits_nm()

    def gains_at(tau_nm: float) -> tuple[float, float]:   # a fresh controller's, at rest
        controller = ScheduledCascadePI(s, params.controller.loop_rate_hz, params.drive, model)
        return controller.outer_gains(tau_nm, 0.0)

    for end, beyond in ((hi, hi + 50.0), (lo, lo - 50.0)):
        assert gains_at(beyond) == gains_at(end), (config, beyond)


def test_cascade_pi_fresh_state_and_anti_windup_on_a_small_push() -> None:
    """Before the first tick: no torque estimate, not saturated. Saturated with a push of only
    0.001 N·m further in (e·i ≪ 1): the integrators still stay frozen."""
    c = cascade()
    assert c.tau_model_nm == 0.0 and c.saturated is False
    c.velocity_integral = 1e3
    c.torque_integral = 0.0
    s = at_rest()
    c.update(0.001, s)
    assert c.saturated and c.velocity_integral == 1e3 and c.torque_integral == 0.0


def test_commander_resync_then_update_continues_from_the_new_angle() -> None:
    c = Commander(cascade(), belt_ratio=2.0)
    s = State(t_s=0.0, motor_angle_rad=0.0, motor_velocity_rad_s=3.0, motor_current_a=0.0,
              inner_angle_rad=0.2, outer_angle_rad=0.0)
    c.resync(s)
    wc = 2 * np.pi * P.controller.velocity_filter_hz
    assert c.controller.velocity.update(0.201) == pytest.approx((1.5 + wc * 0.001) / (1 + wc * DT), rel=1e-12)
