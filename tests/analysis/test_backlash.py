"""`backlash`: the belt stage's dead band and stiffness recovered on blind simulated units within
their intervals, the same over the hardware path on both twin drives, and the fit itself against
data whose answer is known."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from rrsea_bench.analysis.backlash import Cycle, fit_backlash
from rrsea_bench.errors import DataError
from rrsea_bench.model.params import ActuatorParams, load_params
from rrsea_bench.protocol import load_protocol
from rrsea_bench.runner import run_protocol
from tests.helpers.twins import run_until_judged

DATA = Path(__file__).parents[1] / "data"
DEG = math.pi / 180.0


def unit(config: str, stiffness_nm_per_rad: float, backlash_deg: float,
         bias_nm: float = 0.0) -> ActuatorParams:
    """A simulated unit with this belt stage and torque-sensor offset."""
    p = load_params(config)
    plant = dataclasses.replace(p.sim.plant, torque_sensor_bias_nm=bias_nm)
    return dataclasses.replace(p, belt=dataclasses.replace(p.belt, stiffness_nm_per_rad=stiffness_nm_per_rad,
                                                           backlash_deg=backlash_deg),
                               sim=dataclasses.replace(p.sim, plant=plant))


def synthetic_cycle(rng: np.random.Generator, backlash_rad: float, compliance: float,
                    zero_nm: float) -> Cycle:
    """One triangle of torque through ±3 N·m and the stretch the law gives, with noise."""
    tau = 3.0 * np.concatenate([np.linspace(0, 1, 100), np.linspace(1, -1, 200), np.linspace(-1, 0, 100)])
    stretch = 0.01 + compliance * tau + 0.5 * backlash_rad * np.sign(tau) + rng.normal(0.0, 2e-5, tau.size)
    return Cycle(stretch, tau + zero_nm, np.zeros(tau.size))


def test_the_fit_recovers_a_known_dead_band_and_its_interval_covers_95_percent() -> None:
    """Oracle: four cycles from the law with noise, 100 times (no resolution floor): the dead band
    and compliance within their intervals 88-98 % of the time (Student's t on three degrees of
    freedom; at 95 %, below 88 % one seed in 200, above 98 % one in 27; this seed: 93 %), whatever
    the sensor's zero. Planted: the scatter not divided by √n (intervals twice as wide: 99-100 %)."""
    rng = np.random.default_rng(8)
    hits = np.zeros(2)
    for _ in range(100):
        zero = rng.uniform(-0.2, 0.2)
        fit = fit_backlash([synthetic_cycle(rng, 0.005, 4e-4, zero) for _ in range(4)], 0.3)
        hits += [abs(fit.backlash_rad - 0.005) <= fit.backlash_ci95_rad,
                 abs(fit.compliance_rad_per_nm - 4e-4) <= fit.compliance_ci95_rad_per_nm]
    assert ((hits / 100 >= 0.88) & (hits / 100 <= 0.98)).all(), hits / 100


def test_the_fit_needs_cycles_that_load_the_belt_both_ways() -> None:
    rng = np.random.default_rng(1)
    one_way = Cycle(np.zeros(400), np.linspace(0.5, 3.0, 400), np.zeros(400))
    with pytest.raises(DataError, match="both ways"):
        fit_backlash([one_way, one_way], 0.3)
    with pytest.raises(DataError, match="at least two cycles"):
        fit_backlash([synthetic_cycle(rng, 0.005, 4e-4, 0.0)], 0.3)


def test_blind_simulated_units_give_their_own_belt_within_its_interval(tmp_path: Path) -> None:
    """Twelve units drawn here (a dead band of 0.05-0.45°, a belt of 500-5000 N·m/rad, a sensor
    offset, each of the three springs): dead band and compliance within their 95 % intervals for
    at least ten, none beyond three, every run a PASS of the 0.5° limit."""
    rng = np.random.default_rng(31)
    protocol = load_protocol("backlash")
    covered = np.zeros(2)
    for n in range(12):
        config = ("high", "medium", "low")[n % 3]
        backlash, stiffness = rng.uniform(0.05, 0.45), rng.uniform(500.0, 5000.0)
        bias = rng.uniform(-0.3, 0.3)
        result = run_protocol(protocol, unit(config, stiffness, backlash, bias), "sim", tmp_path / f"u{n}",
                              settings={"seed": n + 1}, plots=False, log_in_process=True)
        m = result.metrics
        errors = np.array([(m["backlash_deg"] - backlash) / m["backlash_ci95_deg"],
                           (m["belt_compliance_urad_per_nm"] - 1e6 / stiffness)
                           / m["belt_compliance_ci95_urad_per_nm"]])
        covered += np.abs(errors) <= 1.0
        assert (np.abs(errors) <= 3.0).all(), (n, errors)
        assert result.outcome == "PASS"
    assert (covered >= 10).all(), covered


def test_a_rigid_belt_without_backlash_measures_none(tmp_path: Path) -> None:
    """The prototype's file (no belt model): no dead band within its interval, a belt stiffer
    than the plate encoder resolves."""
    m = run_protocol(load_protocol("backlash"), load_params("medium"), "sim", tmp_path / "run", plots=False,
                     log_in_process=True).metrics
    assert abs(m["backlash_deg"]) <= m["backlash_ci95_deg"]
    assert m["belt_stiffness_nm_per_rad"] == math.inf


@pytest.mark.parametrize("motor", ["innfos", "mit"])
def test_on_the_twins_the_measured_dead_band_is_the_units(tmp_path: Path, motor: str) -> None:
    """The same protocol over the hardware path, the drive's own angle against the plate
    encoder's: the unit's 0.3° and 2000 N·m/rad within twice their intervals."""
    nominal = load_params("high")
    m = run_until_judged(
        tmp_path, DATA / "hw_backlash.toml", motor, unit("high", 2000.0, 0.3), nominal=nominal,
        judged=lambda a: a.within("backlash_deg", "backlash_ci95_deg", 0.3)
        and a.within("belt_compliance_urad_per_nm", "belt_compliance_ci95_urad_per_nm", 500.0)).metrics
    assert abs(m["backlash_deg"] - 0.3) <= 2 * m["backlash_ci95_deg"]
    assert abs(m["belt_compliance_urad_per_nm"] - 500.0) <= 2 * m["belt_compliance_ci95_urad_per_nm"]
