"""Calibration states only what the data can decide (issue 25, part 6): in configurations 2 and 3
the springs sit in mirror pairs at ±φ, so +φ and -φ are one torque curve; the fit reports |φ| (the
paper's convention φ ≥ 0), says so, and its 95 % interval covers the truth on blind data made from
the paper's equations (tests/helpers/spec_spring.py, not rrsea_bench.model.spring)."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from rrsea_bench.calibration.spring import SPRING_RANGES, FitResult, fit, offset_enters, sign_unidentifiable
from rrsea_bench.calibration.spring_data import data_from_csv
from rrsea_bench.model.params import SpringParams, load_params
from rrsea_bench.model.spring import SpringModel
from tests.helpers.spec_spring import spec_torque_nm

CLI = str(Path(sys.executable).with_name("rrsea-bench"))
COUNTS = 2**17
COLUMNS = {"time": "t", "inner": "theta", "outer": "q", "torque": "tau"}
# The blind unit: stiffness, encoder zero, sensor bias and hysteresis all off the nominal
TRUTH = {"stiffness_n_per_m": 19500.0, "zero_offset_deg": 0.05, "sensor_bias_nm": 0.03, "hysteresis_nm": 0.1}


def blind_csv(path: Path, offset_deg: float, *, seed: int = 4, pretension_m: float = 0.0005,
              configuration: int = 2, noise_correlation: float = 0.0) -> Path:
    """Two slow ±25° sweeps of a unit built from the paper's equations: its torque plus sensor
    bias, hysteresis (± by direction) and 0.02 N·m noise, quantised to the Mini58's 1/160 N·m;
    17-bit encoder counts whose zero is 0.05° off. `noise_correlation`: the noise's AR(1)
    coefficient sample to sample (0: white), as a filtered sensor's or a drifting bias's."""
    from scipy.signal import lfilter

    rng = np.random.default_rng(seed)
    spring = dataclasses.replace(load_params("medium").spring, configuration=configuration,
                                 offset_deg=offset_deg, pretension_m=pretension_m,
                                 stiffness_n_per_m=TRUTH["stiffness_n_per_m"])
    t = np.arange(0.0, 40.0, 0.005)
    beta = math.radians(25.0) * np.sin(2 * np.pi * t / 20.0)
    direction = np.sign(np.gradient(beta))
    tau = (spec_torque_nm(spring, beta) + TRUTH["sensor_bias_nm"] + TRUTH["hysteresis_nm"] * direction
           + 0.02 * lfilter([math.sqrt(1.0 - noise_correlation**2)], [1.0, -noise_correlation],
                            rng.standard_normal(t.size)))
    q = 0.001 * np.sin(2 * np.pi * t / 7.0)   # the output held, not perfectly
    theta = q + beta + math.radians(TRUTH["zero_offset_deg"])
    pd.DataFrame({"t": t, "theta": np.round(theta * COUNTS / (2 * np.pi)),
                  "q": np.round(q * COUNTS / (2 * np.pi)),
                  "tau": np.round(tau * 160.0) / 160.0}).to_csv(path, index=False)
    return path


def fitted(path: Path, config: str = "medium") -> FitResult:
    return fit(data_from_csv(path, **COLUMNS, counts_per_rev=COUNTS), load_params(config).spring)


def covers(result: FitResult, name: str, true: float) -> bool:
    return abs(result.values[name] - true) <= result.ci95[name]


def with_offset(spring: SpringParams, offset_deg: float, **changes: object) -> SpringParams:
    return dataclasses.replace(spring, offset_deg=offset_deg, **changes)  # type: ignore[arg-type]


def test_plus_and_minus_phi_are_one_torque_curve_in_configurations_2_and_3() -> None:
    """The paper's eq. 4 with φ1 = -φ2 = ±φ: the same curve to rounding, so no data can tell the
    sign. Configuration 3 as modelled (both springs of a pair at +φ, the pairs alternating, the
    paper's 1.5× ratio to configuration 2) is the same; configuration 1 has no φ at all."""
    base = load_params("medium").spring
    beta = np.radians(np.linspace(-20.0, 20.0, 401))
    for phi in (1.5, 10.0):
        plus, minus = with_offset(base, phi), with_offset(base, -phi)
        gap = np.max(np.abs(spec_torque_nm(plus, beta) - spec_torque_nm(minus, beta)))
        assert gap < 1e-12 * np.max(np.abs(spec_torque_nm(plus, beta)))
        three = [SpringModel.from_params(with_offset(base, s * phi, configuration=3, pairs=4))
                 for s in (1, -1)]
        assert np.array_equal(three[0].torque_nm(beta), three[1].torque_nm(beta))
    assert sign_unidentifiable(base) and sign_unidentifiable(dataclasses.replace(base, configuration=3))
    one = dataclasses.replace(base, configuration=1)
    assert not offset_enters(one) and not sign_unidentifiable(one)


@pytest.mark.parametrize("offset_deg", [1.5, -1.5])
def test_a_blind_csv_at_phi_1_5_is_fitted_as_plus_1_5_with_an_interval_covering_it(
        tmp_path: Path, offset_deg: float) -> None:
    """The issue's case. Before: this data (seed 4) came out as φ = -1.11 ± 0.79°, an interval
    that excludes the truth, on a parameter whose sign the data cannot decide."""
    result = fitted(blind_csv(tmp_path / "bench.csv", offset_deg))
    assert result.values["offset_deg"] >= 0.0
    assert covers(result, "offset_deg", abs(offset_deg)), (result.values["offset_deg"], result.ci95)
    low, high = result.interval95["offset_deg"]
    assert 0.0 <= low <= abs(offset_deg) <= high
    assert "offset_deg" not in result.held
    note = result.conventions["offset_deg"]
    assert "no data can tell the sign" in note and "φ ≥ 0" in note
    assert any(w.startswith("offset_deg:") and "φ ≥ 0" in w for w in result.warnings)
    assert result.report()["conventions"] == result.conventions
    for name, true in TRUTH.items():
        assert covers(result, name, true), (name, result.values[name], true, result.ci95[name])


def test_the_sign_of_the_data_changes_nothing_but_rounding(tmp_path: Path) -> None:
    plus = fitted(blind_csv(tmp_path / "plus.csv", 1.5))
    minus = fitted(blind_csv(tmp_path / "minus.csv", -1.5))
    for name, value in plus.values.items():
        assert minus.values[name] == pytest.approx(value, rel=1e-3, abs=1e-9), name


@pytest.mark.parametrize("config", ["high", "low"])
def test_the_nominal_phi_the_fit_starts_from_does_not_pick_the_answer(tmp_path: Path, config: str) -> None:
    """From high's φ = 0 (a stationary point of every mirrored curve, where a solver in φ does not
    move) and from low's 20°, the fit lands where it does from medium's 10°."""
    path = blind_csv(tmp_path / "bench.csv", 1.5)
    result, reference = fitted(path, config), fitted(path)
    assert result.values["offset_deg"] == pytest.approx(reference.values["offset_deg"], rel=1e-3)
    assert covers(result, "offset_deg", 1.5)


@pytest.mark.parametrize(("offset_deg", "seed", "pretension_m"), [
    (0.5, 0, 0.0005),   # before: the fit stepped to a slack spring (Δl ≤ 0) and stopped with an error
    (0.5, 2, 0.001),
    (1.5, 0, 0.001),
    (3.0, 3, 0.0005),
])
def test_intervals_cover_the_truth_of_other_blind_units(tmp_path: Path, offset_deg: float, seed: int,
                                                        pretension_m: float) -> None:
    """Swept over seeds, φ 0.5/1.5/3° and Δl 0.5/1 mm, the φ interval covered the truth 30 of 30
    times (before: 17 of 30, and 5 of the 30 fits stopped with an error); these are four of them."""
    result = fitted(blind_csv(tmp_path / "bench.csv", offset_deg, seed=seed, pretension_m=pretension_m))
    assert not result.held
    truth = {**TRUTH, "offset_deg": offset_deg, "pretension_m": pretension_m}
    for name, true in truth.items():
        assert covers(result, name, true), (name, result.values[name], true, result.ci95[name])


def test_a_unit_at_the_edge_of_a_range_is_fitted_inside_it_and_said_so(tmp_path: Path) -> None:
    """Δl = 0.01 mm, the least a parameter file accepts: noise pulls the best fit below it, where the
    model is a slack element and refuses (before: the fit stopped with "r2 - r1 must exceed l0")."""
    lowest = SPRING_RANGES["pretension_m"][0]
    for seed in range(3):
        result = fitted(blind_csv(tmp_path / "bench.csv", 10.0, seed=seed, pretension_m=lowest))
        value = result.values["pretension_m"]
        assert value >= lowest and covers(result, "pretension_m", lowest)
        at_edge = [w for w in result.warnings if w.startswith("pretension_m: the fit ended on the edge")]
        assert bool(at_edge) == (value <= lowest * (1 + 1e-6)), (seed, value, at_edge)


def test_configuration_1_holds_phi_because_it_is_not_in_the_model(tmp_path: Path) -> None:
    """No configuration here makes φ's sign identifiable: 2 and 3 mirror it, 1 has none. In 1, the
    fit says φ is not in the model rather than that the data cannot identify it."""
    path = blind_csv(tmp_path / "bench.csv", 0.0, configuration=1, pretension_m=0.001)
    nominal = dataclasses.replace(load_params("medium").spring, configuration=1, offset_deg=0.0)
    result = fit(data_from_csv(path, **COLUMNS, counts_per_rev=COUNTS), nominal)
    assert set(result.held) == {"offset_deg"}
    assert "does not enter the model" in result.held["offset_deg"]
    assert result.conventions == {}
    assert covers(result, "pretension_m", 0.001)
    assert covers(result, "stiffness_n_per_m", TRUTH["stiffness_n_per_m"])


def test_calib_fit_says_the_convention_on_screen_and_in_the_file(tmp_path: Path) -> None:
    """The command of the issue: `calib fit bench.csv --format csv --config medium ...`."""
    csv = blind_csv(tmp_path / "bench.csv", 1.5)
    out = tmp_path / "unit.toml"
    run = subprocess.run([CLI, "calib", "fit", str(csv), "--format", "csv", "--config", "medium",
                          "-o", str(out), "--time-column", "t", "--inner-column", "theta",
                          "--outer-column", "q", "--torque-column", "tau", "--counts-per-rev", str(COUNTS)],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    said = " ".join((run.stdout + run.stderr).split())
    assert "no data can tell the sign" in said and "reported as |φ|" in said
    text = out.read_text()
    assert "# offset_deg: configuration 2 hitches the springs in mirror pairs" in text.splitlines()[1]
    table = tomllib.loads(text)
    assert 0.0 <= table["spring"]["offset_deg"] <= 1.5 + table["calibration"]["ci95"]["offset_deg"]
    assert "φ ≥ 0" in table["calibration"]["conventions"]["offset_deg"]
    low, high = table["calibration"]["interval95"]["offset_deg"]
    assert low <= 1.5 <= high
    # The file loads as a parameter file and runs: the simulated unit (medium's, φ ≈ 10°) is
    # re-expressed against the fitted spring (φ ≈ 1.1°), 9° away.
    assert load_params(str(out)).spring.offset_deg == pytest.approx(table["spring"]["offset_deg"])
