"""Impedance mode: τ_d = −K_v·(q − q_0) − B_v·q̇ rendered through the cascade PI, by hand tick by
tick and in a simulated run read back from its log; the analysis of what the person felt on
synthetic signals whose stiffness, damping and ringing are known; the protocol file's rules."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from rrsea_bench.analysis.impedance import oscillation_rms, rendered_impedance
from rrsea_bench.control.cascade import CascadePI, Commander
from rrsea_bench.errors import ConfigError
from rrsea_bench.log.reader import load_run
from rrsea_bench.model.params import load_params, with_controller
from rrsea_bench.model.spring import SpringModel
from rrsea_bench.protocol import RenderedImpedance, load_protocol
from rrsea_bench.runner import run_protocol
from rrsea_bench.types import DriveMode, SetpointMode, State

P = load_params("high")
DT = 1e-3
DATA = Path(__file__).resolve().parents[1] / "data"


def cascade() -> CascadePI:
    return CascadePI(P.controller, 1.0 / DT, P.drive, SpringModel.from_params(P.spring))


def test_the_demand_is_the_virtual_spring_and_damper_on_the_output_by_hand() -> None:
    """The output turning at 0.5 rad/s: once the rate filter has settled (backward Euler of a
    ramp settles on its slope exactly), τ_d = −K_v·(q − q_0) − B_v·0.5; the current is what a
    torque-mode controller makes of that demand from the same readings."""
    k_v, b_v, rest = 30.0, 0.4, math.radians(2.0)
    commander = Commander(cascade(), P.drive.belt_ratio,
                          RenderedImpedance(stiffness_nm_per_rad=k_v, damping_nms_per_rad=b_v))
    twin = cascade()
    for k in range(300):
        q = 0.5 * k * DT
        state = State(t_s=k * DT, motor_angle_rad=0.0, motor_velocity_rad_s=0.0, motor_current_a=0.0,
                      inner_angle_rad=q + 0.01, outer_angle_rad=q)
        cmd = commander.command(SetpointMode.IMPEDANCE, rest, state)
        if k >= 50:
            demand = -k_v * (q - rest) - b_v * 0.5
            assert commander.tau_desired_nm == pytest.approx(demand, abs=1e-9)
            assert cmd.mode == DriveMode.CURRENT
            assert cmd.current_a == pytest.approx(twin.update(commander.tau_desired_nm, state), abs=1e-12)
        else:
            twin.update(commander.tau_desired_nm, state)
    # Another mode makes no demand of its own: the log's tau_desired is NaN there.
    other = Commander(cascade(), P.drive.belt_ratio)
    other.command(SetpointMode.CURRENT, 1.0, state)
    assert math.isnan(other.tau_desired_nm)


def test_a_simulated_run_logs_the_demand_it_rendered_and_the_person_feels_the_stiffness(
        tmp_path: Path) -> None:
    """The log alone: its tau_desired is −K_v·(q − q_0) − B_v·q̇ of its own outer angle through
    the controller's filter, sample by sample; the stiffness the analysis measures is K_v within
    the 7 % a soft, stiffening element leaves (simulated: 2-7 % over the stable grid)."""
    protocol = load_protocol(DATA / "impedance_grid_small.toml").at(
        RenderedImpedance(stiffness_nm_per_rad=60.0, damping_nms_per_rad=0.5))
    params = with_controller(load_params("medium"), "scheduled")
    result = run_protocol(protocol, params, "sim", tmp_path / "run", plots=False, log_in_process=True)
    assert result.outcome == "PASS", result.failures
    s = load_run(result.mcap_path).samples
    q = s.outer_angle_rad.to_numpy()
    a = 1.0 / (1.0 + 2 * math.pi * params.controller.scheduled.velocity_filter_hz * DT)
    rate = np.zeros(q.size)
    for k in range(1, q.size):
        rate[k] = a * rate[k - 1] + (1.0 - a) / DT * (q[k] - q[k - 1])
    assert np.allclose(s.tau_desired_nm.to_numpy(), -60.0 * q - 0.5 * rate, atol=1e-9)
    assert set(s.setpoint_mode) == {int(SetpointMode.IMPEDANCE)}
    m = result.metrics
    assert m["rendered_stiffness_nm_per_rad"] == pytest.approx(60.0, rel=0.07)
    assert m["oscillation_rms_nm"] < 0.005 and m["motion_amplitude_deg"] > 0.1
    # The rendering error is what the spring gave against what was asked: small beside the demand
    # (mutant survivor: `rms(tau + desired)`, the sum, twice the demand).
    moving = s[s.phase >= 1].tau_desired_nm.to_numpy()
    demand = float(np.sqrt(np.mean(moving**2)))
    assert 0.0 < m["rms_rendering_error_nm"] < 0.3 * demand


def test_the_rest_angle_is_the_excitation_in_degrees(tmp_path: Path) -> None:
    text = (DATA / "impedance_grid_small.toml").read_text().replace("value = 0.0", "value = 3.0")
    (tmp_path / "p.toml").write_text(text)
    protocol = load_protocol(tmp_path / "p.toml").at(
        RenderedImpedance(stiffness_nm_per_rad=20.0, damping_nms_per_rad=0.0))
    short = dataclasses.replace(protocol, excitation=dataclasses.replace(protocol.excitation, hold_s=0.2))
    from rrsea_bench.runner import reference_signal

    assert reference_signal(short, P).value == pytest.approx(np.full(200, math.radians(3.0)))


def test_the_rendered_impedance_is_read_at_the_motions_frequency_alone() -> None:
    """τ = −K·q − B·q̇ of a 1 Hz motion, with the spring's third harmonic, a 20 Hz ring and noise
    on it: K and B are what they were; the ring's RMS above 5 Hz is its amplitude over √2."""
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 4.0, DT)
    w = 2 * math.pi
    q, q_dot = 0.01 * np.sin(w * t), 0.01 * w * np.cos(w * t)
    ring = 0.05 * np.sin(2 * math.pi * 20.0 * t)
    tau = -80.0 * q - 0.3 * q_dot + 0.02 * np.sin(3 * w * t) + ring + rng.normal(0.0, 0.002, t.size)
    stiffness, damping = rendered_impedance(t, tau, q, 1.0)
    assert stiffness == pytest.approx(80.0, rel=2e-3) and damping == pytest.approx(0.3, abs=0.01)
    assert oscillation_rms(ring, DT, 5.0) == pytest.approx(0.05 / math.sqrt(2), rel=1e-3)
    assert oscillation_rms(0.02 * np.sin(3 * w * t), DT, 5.0) < 1e-6   # the motion's harmonics: below


def _protocol(tmp_path: Path, old: str, new: str) -> Path:
    text = (DATA / "impedance_grid_small.toml").read_text()
    assert old in text
    path = tmp_path / "bad.toml"
    path.write_text(text.replace(old, new))
    return path


@pytest.mark.parametrize(("old", "new", "says"), [
    ('mode = "impedance"', 'mode = "torque"', "only with 'mode' = \"impedance\""),
    ("[impedance]\nstiffness_nm_per_rad = [20.0, 60.0, 110.0, 160.0, 240.0]\n"
     "damping_nms_per_rad = [-0.2, 0.0, 0.5]", "", "the file has none"),
    ("damping_nms_per_rad = [-0.2, 0.0, 0.5]", "damping = 0.5", "unknown key 'impedance.damping'"),
    ("damping_nms_per_rad = [-0.2, 0.0, 0.5]", "damping_nms_per_rad = []", "at least 1 item"),
    ("damping_nms_per_rad = [-0.2, 0.0, 0.5]", 'damping_nms_per_rad = "high"', "must be a number"),
    ("stiffness_nm_per_rad = [20.0, 60.0, 110.0, 160.0, 240.0]", "stiffness_nm_per_rad = 1e9",
     "out of range"),
    ("damping_nms_per_rad = [-0.2, 0.0, 0.5]", "damping_nms_per_rad = [0.5, 0.0, 0.5]", "holds 0.5 twice"),
    ("damping_nms_per_rad = [-0.2, 0.0, 0.5]", "damping_nms_per_rad = nan", "must be a finite number"),
])
def test_a_bad_impedance_table_is_one_line_naming_the_file_and_key(tmp_path: Path, old: str, new: str,
                                                                   says: str) -> None:
    path = _protocol(tmp_path, old, new)
    with pytest.raises(ConfigError) as e:
        load_protocol(path)
    assert str(path) in str(e.value) and says in str(e.value) and "\n" not in str(e.value)


def test_a_grid_is_no_single_run(tmp_path: Path) -> None:
    grid = load_protocol(DATA / "impedance_grid_small.toml")
    assert grid.is_grid and len(grid.impedance_grid().points()) == 15
    with pytest.raises(ConfigError, match="is a grid, one run a point"):
        run_protocol(grid, P, "sim", tmp_path / "run")
    assert not (tmp_path / "run").exists()
    one = grid.at(RenderedImpedance(stiffness_nm_per_rad=20.0, damping_nms_per_rad=0.0))
    assert not one.is_grid and one.impedance == RenderedImpedance(stiffness_nm_per_rad=20.0,
                                                                  damping_nms_per_rad=0.0)
