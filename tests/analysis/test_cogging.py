"""`cogging`: the dominant harmonic and its amplitude recovered on blind simulated units (the
paper profile: a QDD with its rotor, current loop and belt) within the interval, the same over the
hardware path on both twin drives, and the fit itself against data whose answer is known."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from rrsea_bench.analysis.cogging import Pass, fit_cogging
from rrsea_bench.errors import DataError
from rrsea_bench.model.params import ActuatorParams, load_params
from rrsea_bench.protocol import load_protocol
from rrsea_bench.runner import run_protocol
from tests.helpers.twins import run_until_judged

DATA = Path(__file__).parents[1] / "data"


def unit(config: str, amplitude_nm: float, cycles_per_rev: float, coulomb_nm: float) -> ActuatorParams:
    """A simulated unit with this cogging at its motor's output and this friction."""
    p = load_params(config)
    drive = dataclasses.replace(p.drive, cogging_nm=amplitude_nm, cogging_cycles_per_rev=cycles_per_rev)
    friction = dataclasses.replace(p.friction, coulomb_nm=coulomb_nm)
    return dataclasses.replace(p, drive=drive, friction=friction)


def synthetic_pass(rng: np.random.Generator, velocity: float, amplitude: float, m: float) -> Pass:
    """A pass at a steady speed whose current is friction and cogging, with noise; no inertia."""
    t = np.arange(4000) * 1e-3
    angle = 1.0 + velocity * t
    torque = 0.1 * np.sign(velocity) + amplitude * np.sin(m * angle + 0.7) + rng.normal(0.0, 0.01, t.size)
    return Pass(angle, torque, np.zeros(t.size), velocity, np.full(t.size, velocity), 1e-3)


def test_the_fit_finds_the_harmonic_amplitude_and_phase_of_known_cogging() -> None:
    """Oracle: four passes, two each way, of a 0.05 N·m, 756-per-turn cogging in noise, 200 times:
    the harmonic to a twentieth, the phase that of the sine, the profile's std that of the sine,
    the amplitude within its interval 90-99 % of the time (at 95 %, outside that 1 time in 200)."""
    rng = np.random.default_rng(2)
    hits = 0
    for _ in range(200):
        fit = fit_cogging([synthetic_pass(rng, v, 0.05, 756.0) for v in (0.5, -0.5, 0.5, -0.5)])
        assert fit.cycles_per_rev == pytest.approx(756.0, abs=0.05)
        assert math.remainder(fit.phase_rad - 0.7, 2 * math.pi) == pytest.approx(0.0, abs=0.02)
        assert fit.std_nm == pytest.approx(0.05 / math.sqrt(2), rel=0.1)
        hits += abs(fit.amplitude_nm - 0.05) <= fit.amplitude_ci95_nm
    assert 0.90 <= hits / 200 <= 0.99


def test_the_fit_needs_two_passes_over_which_the_motor_turns() -> None:
    rng = np.random.default_rng(3)
    with pytest.raises(DataError, match="at least two passes"):
        fit_cogging([synthetic_pass(rng, 0.5, 0.05, 756.0)])
    stuck = Pass(np.full(20, 1.0), np.zeros(20), np.zeros(20), 0.5, np.zeros(20), 1e-3)
    with pytest.raises(DataError, match="does not advance"):
        fit_cogging([stuck, stuck])


def test_blind_simulated_units_give_their_own_cogging_within_its_interval(tmp_path: Path) -> None:
    """Nine units drawn here on the paper profile (0.02-0.1 N·m at 504-1512 per turn, Coulomb
    friction 0.15-0.35 N·m, each spring): the harmonic found to a tenth, the amplitude within its
    95 % interval for at least eight (at a true 95 %, fewer happens 7 times in 100), none beyond two."""
    rng = np.random.default_rng(41)
    protocol = load_protocol("cogging")
    covered = 0
    for n in range(9):
        config = ("paper-high", "paper-medium", "paper-low")[n % 3]
        amplitude, m = rng.uniform(0.02, 0.1), float(rng.choice([504.0, 756.0, 1008.0, 1260.0, 1512.0]))
        params = unit(config, amplitude, m, rng.uniform(0.15, 0.35))
        result = run_protocol(protocol, params, "sim", tmp_path / f"u{n}", settings={"seed": n + 1},
                              plots=False, log_in_process=True)
        metrics = result.metrics
        assert metrics["cogging_cycles_per_rev"] == pytest.approx(m, abs=0.1)
        error = abs(metrics["cogging_amplitude_nm"] - amplitude) / metrics["cogging_amplitude_ci95_nm"]
        covered += error <= 1.0
        assert error <= 2.0, (n, amplitude, metrics["cogging_amplitude_nm"])
        assert metrics["motor_turns"] >= 3.9   # four passes of a whole turn each
    assert covered >= 8


@pytest.mark.parametrize("motor", ["innfos", "mit"])
def test_on_the_twins_the_measured_cogging_is_the_units(tmp_path: Path, motor: str) -> None:
    """The paper profile's cogging (0.066 N·m at 1512 per turn) over the hardware path: the
    harmonic, and the amplitude within twice its interval (one real-time run is one draw)."""
    params = load_params("paper-high")
    m = run_until_judged(
        tmp_path, DATA / "hw_cogging.toml", motor, params,
        judged=lambda a: a.within("cogging_amplitude_nm", "cogging_amplitude_ci95_nm", 0.066)
        and abs(a.metrics["cogging_cycles_per_rev"] - 1512.0) <= 0.5).metrics
    assert m["cogging_cycles_per_rev"] == pytest.approx(1512.0, abs=0.5)
    assert abs(m["cogging_amplitude_nm"] - 0.066) <= 2 * m["cogging_amplitude_ci95_nm"]
