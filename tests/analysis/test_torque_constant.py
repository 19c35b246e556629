"""`torque_constant`: the unit's k_t recovered on blind simulated units within its interval, the
same on the device twins, and the fit itself against data whose answer is known."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from rrsea_bench.analysis.characterisation import fit_torque_constant, hold_means
from rrsea_bench.errors import DataError
from rrsea_bench.model.paper import PROTOCOLS as PAPER_PROTOCOLS
from rrsea_bench.model.params import ActuatorParams, load_params
from rrsea_bench.protocol import builtin_protocols, load_protocol
from rrsea_bench.runner import run_protocol
from tests.helpers.twins import run_until_judged

DATA = Path(__file__).parents[1] / "data"


def unit(config: str, kt_scale: float, bias_nm: float = 0.0,
         coulomb_nm: float | None = None) -> ActuatorParams:
    """A simulated unit whose k_t, sensor offset and friction are not its file's."""
    p = load_params(config)
    plant = dataclasses.replace(p.sim.plant, torque_constant_scale=kt_scale, torque_sensor_bias_nm=bias_nm)
    friction = p.friction if coulomb_nm is None else dataclasses.replace(p.friction, coulomb_nm=coulomb_nm)
    return dataclasses.replace(p, sim=dataclasses.replace(p.sim, plant=plant), friction=friction)


def test_the_fit_recovers_a_known_line_and_its_intervals_cover_95_percent() -> None:
    """Oracle: holds made from τ = n·k·i − d·F + b with noise, 400 times: each interval holds
    the truth 95 % of the time (Student's t on 11 degrees of freedom; 92-98 % of 400 draws), the
    offset is found, and a drive whose torque falls off at the top says so."""
    rng = np.random.default_rng(4)
    i = np.array([1, 3, 5, 7, 5, 3, 1, -1, -3, -5, -7, -5, -3, -1], dtype=float)
    d = np.sign(np.diff(np.concatenate([[0.0], i])))
    n, k, f, b = 2.0, 0.37, 0.2, -0.05
    hits = np.zeros(2)
    for _ in range(400):
        fit = fit_torque_constant(i, n * k * i - d * f + b + rng.normal(0.0, 0.01, i.size), d, n)
        hits += [abs(fit.torque_constant_nm_per_a - k) <= fit.torque_constant_ci95_nm_per_a,
                 abs(fit.friction_nm - f) <= fit.friction_ci95_nm]
        assert fit.sensor_offset_nm == pytest.approx(b, abs=0.03)
        assert fit.top_over_bottom == pytest.approx(1.0, abs=0.05)
    assert ((hits / 400 >= 0.92) & (hits / 400 <= 0.98)).all(), hits / 400
    made = np.where(np.abs(i) > 4, np.sign(i) * (4 + 0.5 * (np.abs(i) - 4)), i)   # less torque up top
    assert fit_torque_constant(i, n * k * made - d * f, d, n).top_over_bottom < 0.9


def test_the_fit_needs_steps_both_ways_and_a_range() -> None:
    with pytest.raises(DataError, match="steps up and down"):
        fit_torque_constant(np.array([1.0, 2, 3, 4]), np.array([1.0, 2, 3, 4]), np.ones(4), 2.0)
    with pytest.raises(DataError, match="no slope"):
        fit_torque_constant(np.full(4, 2.0), np.ones(4), np.array([1.0, -1, 1, -1]), 2.0)


def test_holds_are_the_settled_half_of_each_level_with_its_direction() -> None:
    phase = np.repeat([0, 1, 2, 3], 10)
    values = np.arange(40, dtype=float)
    means, d = hold_means(phase, {"v": values}, [1.0, 3.0, 2.0])
    assert means["v"].tolist() == [17.0, 27.0, 37.0] and d.tolist() == [1.0, 1.0, -1.0]


def test_the_staircase_creeps_to_each_level_then_holds_it() -> None:
    protocol = load_protocol("torque_constant")
    ex = protocol.excitation
    value, phase = ex.samples(np.array([0.0, 0.125, 0.25, 0.49, 0.5, 0.625]))
    assert value.tolist() == pytest.approx([0.0, 0.5, 1.0, 1.0, 1.0, 1.75])
    assert phase.tolist() == [0, 0, 0, 0, 1, 1]


def test_blind_simulated_units_give_their_own_k_t_within_its_interval(tmp_path: Path) -> None:
    """Twelve units drawn here (k_t 0.6-1.2 × the file's, a sensor offset, friction, each of the
    three springs): the drawn k_t within the stated 95 % interval for at least ten (at a true 95 %
    coverage, fewer than ten of twelve happens 2 % of the time), never beyond three intervals."""
    rng = np.random.default_rng(27)
    protocol = load_protocol("torque_constant")
    covered, misses = 0, []
    for n in range(12):
        config = ("high", "medium", "low")[n % 3]
        scale, bias, coulomb = rng.uniform(0.6, 1.2), rng.uniform(-0.5, 0.5), rng.uniform(0.05, 0.3)
        params = unit(config, scale, bias, coulomb)
        result = run_protocol(protocol, params, "sim", tmp_path / f"u{n}", settings={"seed": n + 1},
                              plots=False, log_in_process=True)
        m = result.metrics
        truth = scale * params.drive.torque_constant_nm_per_a
        error = abs(m["torque_constant_nm_per_a"] - truth)
        covered += error <= m["torque_constant_ci95_nm_per_a"]
        if error > 3 * m["torque_constant_ci95_nm_per_a"]:
            misses.append((n, truth, m["torque_constant_nm_per_a"], m["torque_constant_ci95_nm_per_a"]))
        assert m["torque_constant_ratio"] == pytest.approx(scale, rel=0.02)
        assert m["sensor_offset_nm"] == pytest.approx(bias, abs=0.1)
        assert 0.0 < m["friction_nm"] <= coulomb * 1.05   # the plate rests inside the band
        assert result.outcome == "PASS"
    assert covered >= 10 and misses == [], (covered, misses)


@pytest.mark.parametrize("motor", ["innfos", "mit"])
def test_on_the_twins_the_measured_k_t_is_the_units(tmp_path: Path, motor: str) -> None:
    """The same protocol over the hardware path (the twin drive commanded in amperes, the unit
    making 0.8 × the file's torque per ampere): the unit's k_t, within twice its interval."""
    nominal = load_params("high")
    truth = 0.8 * nominal.drive.torque_constant_nm_per_a
    m = run_until_judged(
        tmp_path, DATA / "hw_torque_constant.toml", motor, unit("high", 0.8), nominal=nominal,
        judged=lambda a: a.within("torque_constant_nm_per_a", "torque_constant_ci95_nm_per_a", truth)).metrics
    # Twice the 95 % half-interval (about four standard errors), or 0.5 %: one real-time run is one
    # draw, and a test judged on the interval itself would fail one run in twenty.
    within = max(2 * m["torque_constant_ci95_nm_per_a"], 0.005 * truth)
    assert abs(m["torque_constant_nm_per_a"] - truth) <= within
    nominal_kt = nominal.drive.torque_constant_nm_per_a   # the file the bench runs on: not the unit's
    assert m["torque_constant_ratio"] == pytest.approx(m["torque_constant_nm_per_a"] / nominal_kt)
    assert math.isfinite(m["friction_nm"])


def test_run_all_runs_the_papers_protocols_and_no_characterisation() -> None:
    assert "torque_constant" in builtin_protocols() and "torque_constant" not in PAPER_PROTOCOLS
    assert set(PAPER_PROTOCOLS) <= set(builtin_protocols())
