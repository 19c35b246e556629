"""Oracles for the fits and the tracking metric, from the physics and the statistics alone.

Each test was checked against a bug planted by hand (named in its docstring): it fails with the
plant and passes without it. The data are blind: made here from the equations of a locked-output
series elastic actuator and the paper's spring (tests/helpers/spec_spring.py), never from the code under
test, and with known parameters and noise, so that the answers are known in closed form.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from numpy.typing import NDArray
from scipy import optimize, stats

from rrsea_bench.analysis.analyses import analyze
from rrsea_bench.calibration.dynamics import DYNAMICS, DynamicsFit, dynamics_params, fit_dynamics
from rrsea_bench.config import to_toml
from rrsea_bench.log.reader import RunLog
from rrsea_bench.model.params import ActuatorParams, file_table, load_params
from rrsea_bench.protocol import Chirp, Protocol, load_protocol
from tests.helpers.spec_spring import spec_stiffness_nm_per_rad, spec_torque_nm

# A short open-loop chirp: periods of 4 s (0.25 Hz resolution), the first of three dropped.
SHORT_CHIRP = """
name = "chirp_open_loop_short"
fixture = "locked"
mode = "current"
settle_s = 0.5
analysis = "frequency_response"
[excitation]
kind = "chirp"
f0_hz = 0.5
f1_hz = 120.0
period_s = 4.0
periods = 3
amplitude = 0.6
biases = [1.5, 6.0]
lead_s = 0.2
"""
# The blind unit's drive, at the inner plate: every value off the nominal file's
# (J 1.247e-3, b 0.015, F_c 0.12, k_m 0.44, one 1 ms tick of delay).
TRUTH = {"inertia_kg_m2": 1.35e-3, "viscous_nms_per_rad": 0.03, "coulomb_nm": 0.08,
         "torque_constant_nm_per_a": 0.46, "delay_s": 1.3e-3}
SIGMA_LOG = 0.02          # noise on ln H: 2 % in magnitude, 0.02 rad in phase
SEEDS = range(40)


@pytest.fixture(scope="module")
def chirp(tmp_path_factory: pytest.TempPathFactory) -> Protocol:
    path = tmp_path_factory.mktemp("chirp") / "chirp_short.toml"
    path.write_text(SHORT_CHIRP)
    return load_protocol(path)


def spec_deflection_rad(params: ActuatorParams, torque_nm: float) -> float:
    """The deflection at which the paper's spring (eq. 4) carries torque_nm."""
    return float(optimize.brentq(lambda b: spec_torque_nm(params.spring, b) - torque_nm, -0.6, 0.6,
                                 xtol=1e-14))


def locked_sea_response(f_hz: NDArray[np.floating], epsilon: NDArray[np.complex128], stiffness: float,
                        plate_nm_per_a: float, amplitude_a: float, truth: dict[str, float]
                        ) -> NDArray[np.complex128]:
    """τ_sensor / i of the locked-output SEA, times e^ε (the measurement's noise on ln H).

    The inner plate: J·θ̈ + b·θ̇ + F_c·sgn θ̇ + K·θ = N·k_m·i(t - T), the output locked, τ = K·θ.
    Coulomb friction by its describing function for a sine of amplitude X: an equivalent damping
    4·F_c / (π·ω·X), X = A·|H| / K the plate's amplitude from the measured |H| (how a bench
    knows it). So |H| appears on both sides: H = G(|H|)·e^ε, solved by fixed-point iteration
    (a contraction here: the friction term shifts |H| by a few % at most).
    """
    w = 2.0 * np.pi * np.maximum(f_hz, 1e-9)
    magnitude = np.full(f_hz.size, plate_nm_per_a)
    for _ in range(500):
        x = amplitude_a * magnitude / stiffness
        damping = truth["viscous_nms_per_rad"] + 4.0 * truth["coulomb_nm"] / (math.pi * w * x)
        h = (plate_nm_per_a * stiffness / (stiffness - truth["inertia_kg_m2"] * w**2 + 1j * w * damping)
             * np.exp(-1j * w * truth["delay_s"]) * np.exp(epsilon))
        if np.max(np.abs(np.abs(h) - magnitude) / magnitude) < 1e-13:
            return h
        magnitude = np.abs(h)
    raise AssertionError("the describing-function response did not converge")


def blind_chirp_log(protocol: Protocol, params: ActuatorParams, truth: dict[str, float], seed: int,
                    sigma: float = SIGMA_LOG) -> RunLog:
    """A chirp run of the unit `truth` describes, with the drive ratio of `params`.

    The command is the protocol's own periodic chirp; the sensor torque is its exact periodic
    steady state through H (one period's FFT times H, tiled), so the H1 estimate of every
    frequency is H itself: the fit's residuals, ln(model / H), are then the noise ε, i.i.d.
    normal with σ in magnitude and phase — exactly the statistical model the fit's intervals
    assume. Each level's stiffness is the paper's spring's K_eq at the bias torque's deflection.
    """
    rng = np.random.default_rng(seed)
    exc = protocol.excitation
    assert isinstance(exc, Chirp)
    fs = params.controller.loop_rate_hz
    period, lead = round(exc.period_s * fs), round(exc.lead_s * fs)
    length = lead + exc.periods * period
    plate_nm_per_a = params.drive.belt_ratio * truth["torque_constant_nm_per_a"]
    frames, start = [], protocol.spec.settle_s
    for i, bias in enumerate(exc.biases):
        t = np.arange(length) / fs
        u = bias + exc.amplitude * np.where(t >= exc.lead_s, exc.unit_chirp(np.maximum(t - exc.lead_s, 0.0)),
                                            0.0)
        tau0 = plate_nm_per_a * bias
        beta0 = spec_deflection_rad(params, tau0)
        stiffness = spec_stiffness_nm_per_rad(params.spring, beta0)
        one = u[lead:lead + period]
        f = np.fft.rfftfreq(period, 1.0 / fs)
        noise = rng.standard_normal(f.size) + 1j * rng.standard_normal(f.size)
        epsilon = (sigma * noise).astype(np.complex128)
        h = locked_sea_response(f, epsilon, stiffness, plate_nm_per_a, exc.amplitude, truth)
        h[0] = 0.0   # the bias is carried by tau0
        y = np.fft.irfft(h * np.fft.rfft(one - one.mean()), n=period)
        tau = np.concatenate([np.full(lead, tau0), np.tile(y, exc.periods) + tau0])
        frames.append(pd.DataFrame({"t_s": start + t, "phase": i + 1, "setpoint": u, "tau_sensor_nm": tau,
                                    "deflection_rad": beta0 + (tau - tau0) / stiffness}))
        start += length / fs
    config = {"protocol": dataclasses.asdict(protocol.spec), "excitation": exc.describe(),
              "params": params.to_dict()}
    return RunLog(Path(f"blind-chirp-{seed}.mcap"), pd.concat(frames, ignore_index=True),
                  [{"kind": "end", "reason": "completed"}], config, {}, {})


# -- (a) the dynamics fit's intervals ------------------------------------------------------------


def test_dynamics_intervals_cover_the_truth_95_percent_and_50_percent_of_the_time(chirp: Protocol) -> None:
    """40 blind chirps of one unit, noise of known σ: the reported 95 % intervals must cover the
    truth about 95 % of the time, each parameter — and, since an interval right at 95 % is right
    at every level, the same interval shrunk to 50 % (by z₀.₇₅ / t₀.₉₇₅) must cover about half.
    The second check is what tells a too-wide interval: one that ignores the residual variance
    (σ² = 1 where it is 4e-4) covers 40 of 40 at 95 % too, but also 40 of 40 at 50 %.

    Bounds: per parameter, ≥ 33 of 40 at 95 % (Binomial(40, 0.95): P(≤ 32) = 0.07 %); over the
    5 × 40 = 200 parameter-runs at 50 %, 60..140 (±5.7 binomial σ, P(outside) = 6e-9, room for
    the parameters' correlation within a run). Clean code: 38 of 40 each, 108 of 200.

    Plant caught (rrsea_bench/calibration/dynamics.py, fit_dynamics): the covariance not scaled by the
    residual variance,
        cov = float(np.sum(sol.fun**2)) / (n - k) * np.linalg.pinv(sol.jac.T @ sol.jac)
     →  cov = np.linalg.pinv(sol.jac.T @ sol.jac)
    fails: 40 of 40 each at 95 %, and 200 of 200 at 50 %.
    """
    params = load_params("high")
    covered = dict.fromkeys(DYNAMICS, 0)
    covered_50 = 0
    for seed in SEEDS:
        result = fit_dynamics(blind_chirp_log(chirp, params, TRUTH, seed), params)
        shrink = stats.norm.ppf(0.75) / stats.t.ppf(0.975, result.points - len(DYNAMICS))
        for name, true in TRUTH.items():
            miss = abs(result.values[name] - true)
            covered[name] += miss <= result.ci95[name]
            covered_50 += miss <= shrink * result.ci95[name]
    assert all(count >= 33 for count in covered.values()), covered
    assert 60 <= covered_50 <= 140, (covered_50, covered)


# -- (b) the inertia referred through the belt ratio -----------------------------------------------


def drive_file(tmp_path: Path, belt_ratio: float, motor_inertia_kg_m2: float) -> ActuatorParams:
    """The high configuration's parameter file with another belt ratio and motor inertia,
    written and loaded as a bench's file would be."""
    base = load_params("high")
    drive = dataclasses.replace(base.drive, belt_ratio=belt_ratio, motor_inertia_kg_m2=motor_inertia_kg_m2)
    path = tmp_path / f"belt_{belt_ratio:g}.toml"
    path.write_text(to_toml(file_table(dataclasses.replace(base, drive=drive), path.stem, "belt ratio test")))
    return load_params(path)


@pytest.mark.parametrize(("belt_ratio", "nominal_jm", "true_jm"), [
    (2.0, 3.06e-4, 3.30e-4),     # the prototype's 2:1 belt and Table I's J_m, the unit 8 % heavier
    (6.0, 3.40e-5, 3.67e-5),     # a 6:1 drive: N² = 36 and N = 6 are far apart
])
def test_fitted_motor_inertia_is_the_plate_inertia_over_the_square_of_the_belt_ratio(
        tmp_path: Path, chirp: Protocol, belt_ratio: float, nominal_jm: float, true_jm: float) -> None:
    """Kinetic energy ½·J_m·θ̇_m² with θ̇_m = N·θ̇ is ½·(N²·J_m)·θ̇²: the plate sees J_s + N²·J_m
    (paper Table I's J_s, J_m and the 2:1 belt). A chirp of a unit with a known J_m at the motor
    is fitted; the fit's plate inertia must be J_s + N²·J_m, the file it writes must carry J_m
    back at the motor, (J_fit - J_s) / N², and that file must read back the plate inertia fitted.

    Plant caught (rrsea_bench/calibration/dynamics.py, dynamics_params):
        motor_inertia_kg_m2=max(0.0, (v["inertia_kg_m2"] - d.structure_inertia_kg_m2) / d.belt_ratio**2)
     →  ... / d.belt_ratio)
    fails at both ratios (J_m written N times too large). Also caught: the same slip in
    rrsea_bench/model/params.py, DriveParams.reflected_inertia_kg_m2 (self.belt_ratio**2 → self.belt_ratio).
    """
    params = drive_file(tmp_path, belt_ratio, nominal_jm)
    j_s = params.drive.structure_inertia_kg_m2
    assert params.drive.belt_ratio == belt_ratio
    assert params.drive.reflected_inertia_kg_m2 == pytest.approx(j_s + belt_ratio**2 * nominal_jm, rel=1e-12)
    j_plate = j_s + belt_ratio**2 * true_jm
    truth = {**TRUTH, "inertia_kg_m2": j_plate}
    result = fit_dynamics(blind_chirp_log(chirp, params, truth, seed=7), params)
    assert result.values["inertia_kg_m2"] == pytest.approx(j_plate, rel=0.01)
    assert abs(result.values["inertia_kg_m2"] - j_plate) <= result.ci95["inertia_kg_m2"]
    written = dynamics_params(result, params, "blind chirp", "dyn")["drive"]["motor_inertia_kg_m2"]
    assert abs(written - true_jm) <= 0.01 * j_plate / belt_ratio**2   # J_fit's 1 %, referred
    assert written == pytest.approx((result.values["inertia_kg_m2"] - j_s) / belt_ratio**2, rel=1e-12)
    path = tmp_path / "dyn.toml"
    path.write_text(to_toml(dynamics_params(result, params, "blind chirp", "dyn")))
    assert load_params(path).drive.reflected_inertia_kg_m2 == pytest.approx(result.values["inertia_kg_m2"],
                                                                            rel=1e-9)


def test_the_nominal_plate_inertia_is_n_squared_times_the_motors() -> None:
    """The same closed form on the shipped file and a 6:1 variant, without a fit: J_s + N²·J_m.

    Plant caught (rrsea_bench/model/params.py, DriveParams.reflected_inertia_kg_m2):
        self.belt_ratio**2 * self.motor_inertia_kg_m2  →  self.belt_ratio * self.motor_inertia_kg_m2
    """
    drive = load_params("high").drive
    assert drive.reflected_inertia_kg_m2 == pytest.approx(2.33e-5 + 2.0**2 * 3.06e-4, rel=1e-12)
    six = dataclasses.replace(drive, belt_ratio=6.0)
    assert six.reflected_inertia_kg_m2 == pytest.approx(2.33e-5 + 36.0 * 3.06e-4, rel=1e-12)
    fit = DynamicsFit({**TRUTH, "inertia_kg_m2": 2.33e-5 + 36.0 * 3.0e-4}, dict.fromkeys(TRUTH, 0.0),
                      TRUTH, 0.01, 100)
    base = dataclasses.replace(load_params("high"), drive=six)
    assert dynamics_params(fit, base, "x", "dyn")["drive"]["motor_inertia_kg_m2"] == pytest.approx(3.0e-4)


# -- (c) the tracking error over the analysis window ------------------------------------------------


def test_sine_tracking_error_is_the_rms_over_whole_periods_after_the_first_only() -> None:
    """The shipped sine_tracking protocol: settle_s, then `cycles` periods of 1/frequency_hz; the
    protocol's analysis is the error over the whole periods after the first. A crafted run whose
    spring-estimate error is a constant c in periods 2..cycles, and large everywhere else (a
    3 N·m lag in the settle phase, 1.5 N·m + 2 N·m ripple through the first period), has the
    closed-form metrics RMS = max = c, c·100/A % of the amplitude, gain 1 and phase 0 (a constant
    offset has no component at the frequency) — and the sensor, offset by c_s, RMS c_s. Taken
    over the whole run (or the excitation with its first period) the RMS is several times c.
    The window is computed here from the protocol's figures, not from the code: periods 2..5
    carry the same c, so the answer holds whether the last period counts or not.

    Plant caught (rrsea_bench/analysis/metrics.py, tracking): the RMS over every sample handed in,
        e = y - d  moved above  t, d, y = t[keep], d[keep], y[keep]
    fails (0.92 N·m for c = 0.04). Also caught: rrsea_bench/analysis/analyses.py, _tracking taking
    s = log.samples, the settle phase included (0.116 N·m), and tracking's
    whole_periods(t, frequency_hz, skip=0), the first period kept (1.03 N·m).
    """
    protocol = load_protocol("sine_tracking")
    params = load_params("high")
    exc = protocol.spec.excitation
    amplitude, f_hz, cycles = exc["amplitude"], exc["frequency_hz"], exc["cycles"]
    settle, period = protocol.spec.settle_s, 1.0 / f_hz
    fs = params.controller.loop_rate_hz
    t = np.arange(round((settle + cycles * period) * fs)) / fs   # ticks up to the end, as a run logs
    phase = (t >= settle).astype(np.int64)
    local = t - settle
    desired = np.where(phase == 1, amplitude * np.sin(2 * np.pi * f_hz * local), 0.0)
    window = (local >= period) & (local < cycles * period)        # periods 2..cycles
    first = (local >= 0.0) & (local < period)
    c, c_sensor = 0.04, -0.07
    outside = np.where(first, 1.5 + 2.0 * np.sin(2 * np.pi * 3 * f_hz * local), 3.0)
    model = desired + np.where(window, c, outside)
    sensor = desired + np.where(window, c_sensor, -outside)
    samples = pd.DataFrame({"t_s": t, "phase": phase, "tau_desired_nm": desired, "tau_model_nm": model,
                            "tau_sensor_nm": sensor})
    config = {"protocol": dataclasses.asdict(protocol.spec), "excitation": protocol.excitation.describe(),
              "params": params.to_dict(), "realtime": False}
    log = RunLog(Path("crafted-sine.mcap"), samples, [{"kind": "end", "reason": "completed"}], config, {}, {})
    m = analyze(log).metrics
    assert m["rms_error_nm"] == pytest.approx(c, rel=1e-9)
    assert m["max_abs_error_nm"] == pytest.approx(c, rel=1e-9)
    assert m["rms_error_pct_amplitude"] == pytest.approx(100.0 * c / amplitude, rel=1e-9)
    assert m["gain"] == pytest.approx(1.0, abs=1e-9)
    assert m["phase_deg"] == pytest.approx(0.0, abs=1e-7)
    assert m["sensor_rms_error_nm"] == pytest.approx(abs(c_sensor), rel=1e-9)
    assert m["sensor_max_abs_error_nm"] == pytest.approx(abs(c_sensor), rel=1e-9)


def test_spring_fit_intervals_cover_the_truth_of_40_blind_units_with_correlated_noise(tmp_path: Path) -> None:
    """The spring fit's 95 % intervals, over 40 blind units made from the paper's equations
    (tests/helpers/spec_spring.py) whose sensor noise is correlated sample to sample (AR(1),
    0.99 at 200 Hz: about a second): neighbouring deflection bins then share their error, and an
    interval that counted each bin as independent would be a third as wide as it ought to be.
    Each parameter's interval holds its truth in at least 33 of the 40 (35–39 measured; p = 0.95
    gives fewer than 33 about once in 2000). Planted: calibration/spring.py,
    `cov = scale2 * pinv(J'J)` without the autocorrelation inflation: 11–12 of 40 for the encoder
    zero, the sensor bias and the hysteresis."""
    from tests.calibration.test_calibration_symmetry import TRUTH, blind_csv, covers, fitted

    truth = {**TRUTH, "offset_deg": 1.5, "pretension_m": 0.0005}
    held = dict.fromkeys(truth, 0)
    for seed in range(40):
        result = fitted(blind_csv(tmp_path / f"unit{seed}.csv", 1.5, seed=seed, noise_correlation=0.99))
        for name, true in truth.items():
            held[name] += covers(result, name, true)
    assert all(n >= 33 for n in held.values()), held
