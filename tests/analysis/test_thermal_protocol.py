"""`thermal`: the winding's two-node network recovered from the temperature the drive reports, on
data the model integrates step by step (its intervals' coverage), on blind simulated units, and
over the hardware path on both twin drives (INNFOS read in IQ8, the MIT DLC-8 reply in whole °C)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from rrsea_bench.analysis.thermal import analyse, fit_thermal
from rrsea_bench.errors import DataError
from rrsea_bench.log.reader import load_run
from rrsea_bench.model.params import ActuatorParams, load_params
from rrsea_bench.model.thermal import ThermalParams, WindingTemperature, time_constants_s
from rrsea_bench.protocol import load_protocol
from rrsea_bench.runner import run_protocol
from tests.helpers.twins import run_until_judged

DATA = Path(__file__).parents[1] / "data"
NETWORK = ("winding_to_case_k_per_w", "case_to_ambient_k_per_w", "winding_capacity_j_per_k",
           "case_capacity_j_per_k")
CI = {"winding_to_case_k_per_w": "winding_to_case_ci95_k_per_w",
      "case_to_ambient_k_per_w": "case_to_ambient_ci95_k_per_w",
      "winding_capacity_j_per_k": "winding_capacity_ci95_j_per_k",
      "case_capacity_j_per_k": "case_capacity_ci95_j_per_k",
      "continuous_current_a": "continuous_current_ci95_a",
      "tau_winding_s": "tau_winding_ci95_s", "tau_case_s": "tau_case_ci95_s"}


def fast_unit(config: str, rng: np.random.Generator, capacity_scale: float = 1.0) -> ActuatorParams:
    """A unit whose winding and case heat in seconds (capacities a hundredth of a motor's, times
    `capacity_scale`), so that a run of a minute sees both time constants; resistances drawn."""
    p = load_params(config)
    thermal = dataclasses.replace(p.thermal, winding_to_case_k_per_w=rng.uniform(0.5, 1.2),
                                  case_to_ambient_k_per_w=rng.uniform(1.0, 2.5),
                                  winding_capacity_j_per_k=capacity_scale * rng.uniform(0.3, 0.8),
                                  case_capacity_j_per_k=capacity_scale * rng.uniform(3.0, 8.0),
                                  ambient_c=rng.uniform(15.0, 35.0))
    return dataclasses.replace(p, thermal=thermal)


def heated(p: ThermalParams, rng: np.random.Generator, noise_c: float) -> tuple[np.ndarray, ...]:
    """600 s at 10 A then 300 s at none, the model stepped at 0.1 s (model/thermal.py's exact
    step, as the simulator and the watchdog take it): time, measured current, reported temperature."""
    dt = 0.1
    t = np.arange(0.0, 900.0, dt)
    current = np.where(t < 600.0, 10.0, 0.0)
    model = WindingTemperature(p)
    temperature = np.array([model.step(i, dt) for i in current])
    return t, current, temperature + noise_c * rng.standard_normal(t.size)


def test_the_fit_recovers_a_known_network_and_its_intervals_cover_95_percent() -> None:
    """Oracle: the model module's own stepping (its matrix exponential; not the fit's modal filters), 40
    draws of network and noise, the fit started from the file's defaults: each figure's interval
    holds the truth in 34-40 of 40 (a true 95 % falls below 34 one time in twenty), and the time
    constants are the network's eigenvalues'."""
    rng = np.random.default_rng(7)
    nominal = ThermalParams()
    covered = dict.fromkeys((*NETWORK, "continuous_current_a"), 0)
    for _ in range(40):
        truth = ThermalParams(winding_to_case_k_per_w=rng.uniform(0.5, 1.2),
                              case_to_ambient_k_per_w=rng.uniform(1.0, 2.5),
                              winding_capacity_j_per_k=rng.uniform(25.0, 60.0),
                              case_capacity_j_per_k=rng.uniform(250.0, 600.0),
                              ambient_c=rng.uniform(15.0, 35.0))
        fit = fit_thermal(*heated(truth, rng, 0.2), truth.winding_resistance_ohm, 120.0, nominal)
        expected = {name: getattr(truth, name) for name in NETWORK}
        expected["continuous_current_a"] = truth.continuous_current_a(120.0)
        for name, value in expected.items():
            covered[name] += abs(getattr(fit, name) - value) <= fit.ci95[name]
        fast, slow = time_constants_s(*(getattr(truth, name) for name in NETWORK))
        assert fit.tau_winding_s == pytest.approx(fast, rel=0.05)
        assert fit.tau_case_s == pytest.approx(slow, rel=0.05)
        assert fit.ambient_c == pytest.approx(truth.ambient_c, abs=0.2)
    assert all(34 <= n <= 40 for n in covered.values()), covered


def test_the_time_constants_are_the_networks_eigenvalues() -> None:
    """Against the closed form of a network without coupling: R_wc → 0 puts both capacities on
    R_ca (one time constant (C_w + C_c)·R_ca); a case without capacity leaves C_w·(R_wc + R_ca)."""
    fast, slow = time_constants_s(1e-6, 2.0, 40.0, 400.0)
    assert slow == pytest.approx(440.0 * 2.0, rel=1e-4)
    fast, slow = time_constants_s(0.8, 1.6, 40.0, 1e-6)
    assert slow == pytest.approx(40.0 * 2.4, rel=1e-4)
    assert fast < 1e-3


def test_a_winding_that_did_not_warm_or_was_not_read_is_one_line() -> None:
    t = np.linspace(0.0, 100.0, 5000)
    with pytest.raises(DataError, match="warmed 0 °C: no heating"):
        fit_thermal(t, np.zeros_like(t), np.full_like(t, 25.0), 0.2, 120.0, ThermalParams(), "run.mcap")
    with pytest.raises(DataError, match="the log holds 0 readings"):
        fit_thermal(t, np.zeros_like(t), np.full_like(t, math.nan), 0.2, 120.0, ThermalParams(), "run.mcap")


def test_blind_simulated_units_give_their_own_network_within_its_interval(tmp_path: Path) -> None:
    """Three units drawn here (each spring; resistances, capacities and ambient not the file's),
    the short protocol (40 s at 8 A, 20 s cooling), the fit started from the file's network (a
    hundred times slower than theirs): every figure within twice its 95 % interval, two thirds of
    them within it (the intervals' coverage itself is the test above's, over 40 networks); the
    runs PASS; the log holds the drive's temperature at every tick, rising while the current is
    held."""
    rng = np.random.default_rng(5)
    protocol = load_protocol(DATA / "thermal_short.toml")
    errors = []
    for n, config in enumerate(("high", "medium", "low")):
        unit = fast_unit(config, rng)
        file = dataclasses.replace(unit, thermal=load_params(config).thermal)   # what the lab believes
        result = run_protocol(protocol, unit, "sim", tmp_path / f"u{n}", settings={"seed": n + 1},
                              plots=n == 0, log_in_process=True)
        m = analyse(load_run(result.mcap_path), file)
        truth = {name: getattr(unit.thermal, name) for name in NETWORK}
        truth["continuous_current_a"] = unit.thermal.continuous_current_a(unit.safety.winding_limit_c)
        truth["tau_winding_s"], truth["tau_case_s"] = time_constants_s(*(truth[name] for name in NETWORK))
        errors += [abs(m[name] - value) / m[CI[name]] for name, value in truth.items()]
        assert m["continuous_torque_nm"] == pytest.approx(
            m["continuous_current_a"] * unit.drive.plate_torque_per_amp)
        assert result.outcome == "PASS", result.analysis.failures()
    assert max(errors) <= 2.0 and np.mean(np.array(errors) <= 1.0) >= 2 / 3, np.round(errors, 2)
    s = load_run(tmp_path / "u0" / "run.mcap").samples
    assert np.isfinite(s.drive_temperature_c).all()
    assert s.drive_temperature_c.iloc[-1] > s.drive_temperature_c.iloc[0] + 5.0
    assert (tmp_path / "u0" / "thermal.png").is_file()


@pytest.mark.parametrize("motor", ["innfos", "mit"])
def test_on_the_twins_the_measured_network_is_the_units(tmp_path: Path, motor: str) -> None:
    """The same over the hardware path: the INNFOS twin answers the motor-temperature read (0x5F,
    IQ8) the driver polls, the MIT twin replies in 8 bytes with whole degrees (CubeMars). The
    continuous current within twice its interval on INNFOS; on MIT, whose whole degrees are an
    error the interval does not see, within 5 %."""
    unit = fast_unit("high", np.random.default_rng(11), capacity_scale=0.25)
    truth = unit.thermal.continuous_current_a(unit.safety.winding_limit_c)

    def found(m: dict[str, float]) -> bool:
        within = 2.0 * m[CI["continuous_current_a"]] if motor == "innfos" else 0.05 * truth
        return abs(m["continuous_current_a"] - truth) <= within

    attempt = run_until_judged(tmp_path, DATA / "hw_thermal.toml", motor, unit, plots=False,
                               twin_options={"mit_reply_dlc": 8} if motor == "mit" else None,
                               judged=lambda a: a.result is not None and found(a.metrics))
    m = attempt.metrics
    assert found(m), (m["continuous_current_a"], m[CI["continuous_current_a"]], truth)
    assert abs(m["winding_to_case_k_per_w"] + m["case_to_ambient_k_per_w"]
               - unit.thermal.winding_to_case_k_per_w - unit.thermal.case_to_ambient_k_per_w) <= 0.1 * 2.0
    s = load_run(attempt.mcap).samples
    reported = s.drive_temperature_c.to_numpy()
    assert np.isfinite(reported[len(reported) // 10:]).all()
    if motor == "mit":
        assert np.array_equal(reported, np.round(reported))   # whole degrees
