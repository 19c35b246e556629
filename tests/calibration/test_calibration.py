"""Calibration: the fit recovers the simulated unit, and the fitted file improves control."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from rrsea_bench.calibration.spring import PARAMETERS, FitResult, fit
from rrsea_bench.calibration.spring_data import check_data, data_from_csv, data_from_log
from rrsea_bench.errors import DataError
from rrsea_bench.log.reader import load_run
from rrsea_bench.model.params import ActuatorParams, load_params
from rrsea_bench.model.simulated import simulated_spring
from rrsea_bench.protocol import load_protocol
from rrsea_bench.result import RunResult
from rrsea_bench.runner import run_protocol

CLI = str(Path(sys.executable).with_name("rrsea-bench"))


def truth(params: ActuatorParams) -> dict[str, float]:
    """The simulated unit's true values of the fitted parameters."""
    spring = simulated_spring(params)
    return {"stiffness_n_per_m": spring.stiffness_n_per_m, "pretension_m": spring.pretension_m,
            "offset_deg": spring.offset_deg, "zero_offset_deg": params.sim.plant.encoder_zero_offset_deg,
            "sensor_bias_nm": params.sim.plant.torque_sensor_bias_nm,
            "hysteresis_nm": params.spring.hysteresis_nm}


@pytest.fixture(scope="module")
def runs(quasi_static_run: RunResult, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    out = {"high": quasi_static_run.mcap_path}
    for config in ("medium", "low"):
        folder = tmp_path_factory.mktemp(f"qs-{config}")
        out[config] = run_protocol(load_protocol("quasi_static"), load_params(config), "sim", folder,
                                   settings={"seed": 2}).mcap_path
    return out


def fitted(path: Path) -> tuple[FitResult, ActuatorParams]:
    log = load_run(path)
    params = load_params(log.config["params"]["configuration_name"])
    return fit(data_from_log(log), params.spring), params


@pytest.mark.parametrize("config", ["high", "medium"])
def test_fit_recovers_the_true_parameters_inside_their_intervals(runs: dict[str, Path], config: str) -> None:
    result, params = fitted(runs[config])
    # At φ = 0 (high) the element is symmetric: the data tells |φ| only, to second order.
    assert set(result.held) <= ({"offset_deg"} if config == "high" else set())
    for name in result.held:
        assert any(w.startswith(f"{name}:") for w in result.warnings)
    for name, true in truth(params).items():
        if name in result.held:
            continue
        value = result.values[name]   # φ comes out as |φ|, the paper's φ ≥ 0 (test_calibration_symmetry)
        assert abs(value - true) <= result.ci95[name], (name, value, true, result.ci95[name])
        if name == "offset_deg" and config == "high":
            continue   # φ enters only to second order at φ = 0: its interval (0° to 2.5°) says so
        # A fit that returned the nominal values (0.4 kN/m, 0.05 mm, 0.2°, ... off) would pass
        # the interval check above; it must be 4× closer to the truth than the nominal was
        # (measured: 5.5× for the pre-tension at high, 20× to 4000× for the others).
        nominal_error = abs(result.nominal[name] - true)
        assert nominal_error > 0.0, name   # the simulated unit differs from the nominal here
        assert abs(value - true) <= nominal_error / 4.0, (name, value, true, result.nominal[name])
    assert result.rms_after_nm < result.rms_before_nm
    assert result.rms_after_nm <= 0.02 * result.peak_nm
    assert math.isfinite(result.condition_number) and result.condition_number > 1
    assert set(result.correlation) == set(result.values)


def test_intervals_of_the_free_parameters_cover_the_truth_when_a_partner_is_held(
        runs: dict[str, Path]) -> None:
    """At low, stiffness and sensor bias are held at nominals 2 % and 0.02 N·m off; their partners
    absorb that error (pre-tension 0.74 mm, true 0.55; zero offset 0.025°, true 0.04°). The old
    intervals, conditional on the held values, were ±0.17 mm and ±0.001°: they missed."""
    result, params = fitted(runs["low"])
    assert set(result.held) == {"stiffness_n_per_m", "sensor_bias_nm"}
    for name, true in truth(params).items():
        if name in result.held:   # held: nominal ± the tolerance the fit assumed for it
            assert result.ci95[name] == PARAMETERS[name][2]
        assert abs(result.values[name] - true) <= result.ci95[name], (name, result.values[name], true)
        # still narrower than "not identifiable": the widening is not an unbounded interval
        assert result.ci95[name] <= PARAMETERS[name][2], name


def test_the_widening_is_what_the_held_value_moves_its_partner_by(runs: dict[str, Path]) -> None:
    """Hold the stiffness at its true value instead: the pre-tension moves by the held parameter's
    share of its interval scaled by the held error (400 of 2000 N/m), within 20 % (linearised
    propagation; the held bias adds a little to the interval), and lands on the truth."""
    data = data_from_log(load_run(runs["low"]))
    params = load_params("low")
    true = truth(params)
    nominal = fit(data, params.spring)
    informed = fit(data, dataclasses.replace(params.spring, stiffness_n_per_m=true["stiffness_n_per_m"]))
    assert "stiffness_n_per_m" in informed.held
    moved = nominal.values["pretension_m"] - informed.values["pretension_m"]
    held_error = abs(true["stiffness_n_per_m"] - params.spring.stiffness_n_per_m)
    predicted = nominal.ci95["pretension_m"] * held_error / PARAMETERS["stiffness_n_per_m"][2]
    assert 0.8 * predicted <= abs(moved) <= predicted, (moved, predicted)
    assert abs(informed.values["pretension_m"] - true["pretension_m"]) < 0.05 * abs(moved)


def test_what_the_data_cannot_identify_is_named_and_held(runs: dict[str, Path]) -> None:
    # φ = 20°: nearly linear, so stiffness and pre-tension cannot both be told apart.
    result, _ = fitted(runs["low"])
    pair = {"stiffness_n_per_m", "pretension_m"}
    (held,) = pair & set(result.held)
    (other,) = pair - {held}
    assert result.values[held] == result.nominal[held]
    assert any(w.startswith(f"{held}:") and f"collinear with {other}" in w for w in result.warnings)
    assert result.rms_after_nm < 0.1 * result.rms_before_nm


def test_csv_in_radians_or_counts_gives_the_same_fit(runs: dict[str, Path], tmp_path: Path) -> None:
    s = load_run(runs["medium"]).samples
    s = s[s.phase >= 1]
    counts = 2**17
    pd.DataFrame({"time": s.t_s, "theta": s.inner_angle_rad, "q": s.outer_angle_rad,
                  "tau": s.tau_sensor_nm}).to_csv(tmp_path / "rad.csv", index=False)
    pd.DataFrame({"time": s.t_s, "theta": np.round(s.inner_angle_rad * counts / (2 * np.pi)),
                  "q": np.round(s.outer_angle_rad * counts / (2 * np.pi)),
                  "tau": s.tau_sensor_nm}).to_csv(tmp_path / "counts.csv", index=False)
    spring = load_params("medium").spring
    names = {"time": "time", "inner": "theta", "outer": "q", "torque": "tau"}
    # A count is 2π/2^17 rad exactly (planted: 2π/(2^17 − 1), 8 ppm off, passed the fits' 1e-3).
    from_counts = data_from_csv(tmp_path / "counts.csv", **names, counts_per_rev=counts)
    written = pd.read_csv(tmp_path / "counts.csv")
    per_count = 2 * np.pi / counts
    assert np.array_equal(from_counts.deflection_rad, (written.theta - written.q).to_numpy() * per_count)
    a = fit(data_from_csv(tmp_path / "rad.csv", **names), spring)
    b = fit(from_counts, spring)
    c, _ = fitted(runs["medium"])
    for name in a.values:
        assert a.values[name] == pytest.approx(c.values[name], rel=1e-6, abs=1e-9)
        assert b.values[name] == pytest.approx(c.values[name], rel=1e-3, abs=1e-6)


@pytest.mark.parametrize(("mutate", "message"), [
    (lambda t, b, q: (t, np.where(np.arange(b.size) == 70, np.nan, b), q),
     "deflection is not a number at row 70"),
    (lambda t, b, q: (np.where(np.arange(t.size) == 300, 0.0, t), b, q), "time does not increase at row 300"),
    (lambda t, b, q: (t[:50], b[:50], q[:50]), "50 samples, a fit needs at least"),
    (lambda t, b, q: (t, b * 0.01, q), "a fit needs at least 2.0°"),
])
def test_bad_data_is_one_line_saying_what_and_where(runs: dict[str, Path], mutate: object,
                                                    message: str) -> None:
    s = load_run(runs["high"]).samples
    t, b, q = mutate(s.t_s.to_numpy(), s.deflection_rad.to_numpy(), s.tau_sensor_nm.to_numpy())  # type: ignore[operator]
    with pytest.raises(DataError, match=message):
        check_data(t, b, q, "bench.csv")


def test_a_run_of_the_wrong_protocol_is_refused(tmp_path: Path) -> None:
    step = run_protocol(load_protocol("step"), load_params("high"), "sim", tmp_path)
    with pytest.raises(DataError, match="a 'step' run; a spring fit needs a quasi-static sweep"):
        data_from_log(load_run(step.mcap_path))


def test_fit_then_run_lowers_the_sensor_error_of_sine_tracking(runs: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "calib" / "unit_medium.toml"
    result = subprocess.run([CLI, "calib", "fit", str(runs["medium"]), "-o", str(out)],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "calib" / "unit_medium_fit.png").exists()
    calibrated = load_params(out)
    assert calibrated.calibration["rms_after_nm"] < calibrated.calibration["rms_before_nm"]
    assert len(calibrated.calibration["data_sha256"]) == 64
    # The simulated unit is the same one: only what the controller believes has changed.
    nominal = load_params("medium")
    for field in ("stiffness_n_per_m", "pretension_m", "offset_deg"):
        assert getattr(simulated_spring(calibrated), field) == pytest.approx(
            getattr(simulated_spring(nominal), field), rel=1e-12)
    errors = {}
    for name, params in (("nominal", nominal), ("fitted", calibrated)):
        run = run_protocol(load_protocol("sine_tracking"), params, "sim", tmp_path / name)
        errors[name] = run.analysis.metrics["sensor_rms_error_nm"]
    assert errors["fitted"] < 0.5 * errors["nominal"]


def test_calibrated_file_round_trips_through_the_loader(runs: dict[str, Path], tmp_path: Path) -> None:
    from rrsea_bench.calibration.spring_report import write_calibration

    result, params = fitted(runs["high"])
    data = data_from_log(load_run(runs["high"]))
    path, _ = write_calibration(result, params, data, tmp_path / "unit.toml")
    loaded = load_params(path)
    assert loaded.spring == dataclasses.replace(result.spring(params.spring))
    assert loaded.calibration["ci95"]["stiffness_n_per_m"] == pytest.approx(result.ci95["stiffness_n_per_m"])


def test_dynamics_fit_recovers_inertia_and_torque_constant(runs: dict[str, Path], tmp_path: Path) -> None:
    from rrsea_bench.calibration.dynamics import fit_dynamics, write_dynamics
    from rrsea_bench.calibration.spring_report import write_calibration

    nominal = load_params("low")
    result, _ = fitted(runs["low"])
    spring_file, _ = write_calibration(result, nominal, data_from_log(load_run(runs["low"])),
                                       tmp_path / "unit.toml")
    calibrated = load_params(spring_file)
    # The fitted low-configuration model ends its working space at 10.5°, which the shipped 9 A
    # level reaches at resonance (a safety stop, as on the bench); 8 A stays inside it.
    shipped = load_protocol("chirp_open_loop").path.read_text()
    (tmp_path / "chirp.toml").write_text(shipped.replace("biases = [1.2, 9.0]", "biases = [1.2, 8.0]"))
    chirp = run_protocol(load_protocol(tmp_path / "chirp.toml"), calibrated, "sim", tmp_path / "chirp")
    dynamics = fit_dynamics(load_run(chirp.mcap_path), calibrated)
    drive = nominal.drive
    assert dynamics.values["inertia_kg_m2"] == pytest.approx(drive.reflected_inertia_kg_m2, rel=0.05)
    # The spring's hysteresis and the stick-slip read partly as damping: k_m comes out a few % high.
    k_m = dynamics.values["torque_constant_nm_per_a"]
    assert k_m == pytest.approx(drive.torque_constant_nm_per_a, rel=0.12)
    assert 0.0 < dynamics.values["coulomb_nm"] < 0.5
    out = write_dynamics(dynamics, calibrated, str(chirp.mcap_path), tmp_path / "unit_dyn.toml")
    written = load_params(out)
    assert written.drive.torque_constant_nm_per_a == pytest.approx(k_m)
    assert written.spring == calibrated.spring  # the spring fit is kept
    assert "dynamics" in written.calibration and "rms_after_nm" in written.calibration


def test_dynamics_fit_refuses_a_closed_loop_run(tmp_path: Path) -> None:
    from rrsea_bench.calibration.dynamics import fit_dynamics

    step = run_protocol(load_protocol("step"), load_params("high"), "sim", tmp_path)
    with pytest.raises(DataError, match="needs an open-loop current chirp"):
        fit_dynamics(load_run(step.mcap_path), load_params("high"))


def test_a_calibration_that_cannot_land_takes_its_figure_with_it(runs: dict[str, Path],
                                                                 tmp_path: Path) -> None:
    """The figure used to be written after the calibration: a fit stopped between the two left a
    .toml without its plot; now a calibration that does not land leaves no figure either, so
    a retry under the same name is not refused for an orphan plot."""
    from rrsea_bench.calibration.spring_report import fit_plot_path, write_calibration
    from rrsea_bench.errors import BenchError

    result, params = fitted(runs["high"])
    data = data_from_log(load_run(runs["high"]))
    out = tmp_path / "unit.toml"
    fit_plot_path(out).mkdir()  # what no file can replace: the figure's write fails
    with pytest.raises(BenchError, match=r"unit_fit\.png"):
        write_calibration(result, params, data, out)
    assert not out.exists()
    fit_plot_path(out).rmdir()
    out.mkdir()  # the calibration's write fails after the figure's
    with pytest.raises(BenchError, match=r"unit\.toml"):
        write_calibration(result, params, data, out)
    assert not fit_plot_path(out).exists()
    out.rmdir()
    written = write_calibration(result, params, data, out)
    assert written == [out, fit_plot_path(out)] and all(p.is_file() for p in written)
