"""Metric functions on synthetic signals whose answers are known in closed form."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from rrsea_bench.errors import DataError
from rrsea_bench.metrics import (
    bandwidth_hz,
    collision_recovery,
    energy_flow,
    frequency_response,
    interaction,
    octave_smoothed,
    step_response,
    tracking,
)
from rrsea_bench.model import SpringModel
from rrsea_bench.params import load_params
from rrsea_bench.protocol import Chirp

FS = 1000.0


def test_tracking_of_a_known_error_and_a_known_lag() -> None:
    t = np.arange(0, 10 / 0.3, 1 / FS)
    desired = 10 * np.sin(2 * np.pi * 0.3 * t)
    measured = desired + 0.2 * np.sin(2 * np.pi * 0.9 * t)
    m = tracking(t, desired, measured, 0.3, 10.0)
    assert m["rms_error_nm"] == pytest.approx(0.2 / math.sqrt(2), rel=1e-3)
    assert m["rms_error_pct_amplitude"] == pytest.approx(100 * 0.2 / math.sqrt(2) / 10, rel=1e-3)
    assert m["max_abs_error_nm"] == pytest.approx(0.2, rel=1e-3)
    assert m["gain"] == pytest.approx(1.0, abs=1e-6)
    lagged = 0.9 * 10 * np.sin(2 * np.pi * 0.3 * t - math.radians(5))
    m = tracking(t, desired, lagged, 0.3, 10.0)
    assert m["gain"] == pytest.approx(0.9, rel=1e-6)
    assert m["phase_deg"] == pytest.approx(-5.0, abs=1e-4)


def test_step_response_of_a_second_order_system() -> None:
    zeta, wn = 0.5, 2 * np.pi * 5
    t = np.arange(0, 1.5, 1e-4)
    _, y = signal.step(signal.TransferFunction([wn**2], [1, 2 * zeta * wn, wn**2]), T=t)
    m = step_response(t, 6.0 * y, 6.0)
    assert m["overshoot_pct"] == pytest.approx(100 * math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2)),
                                               abs=0.05)
    wd = wn * math.sqrt(1 - zeta**2)
    analytic = lambda tt: 1 - np.exp(-zeta * wn * tt) * (np.cos(wd * tt) + zeta / math.sqrt(1 - zeta**2)  # noqa: E731
                                                         * np.sin(wd * tt))
    fine = np.arange(0, 0.2, 1e-7)
    rise = fine[np.argmax(analytic(fine) >= 0.9)] - fine[np.argmax(analytic(fine) >= 0.1)]
    assert m["rise_time_s"] == pytest.approx(rise, abs=2e-4)
    envelope_settle = -math.log(0.02 * math.sqrt(1 - zeta**2)) / (zeta * wn)
    assert 0.7 * envelope_settle < m["settling_time_s"] <= envelope_settle + 1e-3
    assert m["final_nm"] == pytest.approx(6.0, abs=1e-3)
    assert m["steady_state_error_nm"] == pytest.approx(0.0, abs=1e-3)


@pytest.mark.parametrize(("zeta", "fn"), [(0.7, 5.0), (0.3, 12.0)])
def test_bandwidth_of_a_second_order_system_driven_by_the_periodic_chirp(zeta: float, fn: float) -> None:
    chirp = Chirp(f0_hz=0.5, f1_hz=60.0, period_s=10.0, periods=4, amplitude=1.0)
    t = np.arange(0, chirp.periods * chirp.period_s, 1 / FS)
    u = chirp.unit_chirp(t)
    wn = 2 * np.pi * fn
    _, y, _ = signal.lsim(signal.TransferFunction([wn**2], [1, 2 * zeta * wn, wn**2]), u, t)
    period = int(chirp.period_s * FS)
    f, h, coh = frequency_response(u[period:], y[period:], FS, period)
    m = bandwidth_hz(f, h, coh, chirp.exact_f0_hz(), 60.0)
    z2 = zeta**2
    expected = fn * math.sqrt(1 - 2 * z2 + math.sqrt(4 * z2**2 - 4 * z2 + 2))
    assert m["bandwidth_hz"] == pytest.approx(expected, rel=0.02)
    assert m["phase_90_hz"] == pytest.approx(fn, rel=0.02)
    assert m["low_frequency_gain"] == pytest.approx(1.0, abs=0.01)


def test_one_dipping_bin_does_not_decide_the_bandwidth() -> None:
    # A flat response to 20 Hz with one bin knocked 4 dB down at 7.3 Hz, as a nonlinear
    # plant's harmonics do to a chirp's H1: smoothed over 1/6 octave, the dip is not the edge.
    f = np.arange(0.5, 40.0, 0.1)
    h = (1.0 / (1.0 + 1j * f / 20.0)).astype(complex)
    h[np.argmin(np.abs(f - 7.3))] *= 10 ** (-4.0 / 20.0)
    m = bandwidth_hz(f, h, np.ones_like(f), 0.5, 40.0)
    assert m["bandwidth_hz"] == pytest.approx(20.0, rel=0.05)
    assert octave_smoothed(f, np.ones_like(f), 1.0 / 6.0) == pytest.approx(1.0)


def test_bandwidth_ignores_incoherent_frequencies() -> None:
    rng = np.random.default_rng(0)
    u = rng.standard_normal(20000)
    y = rng.standard_normal(20000)  # no relation to u: nothing is coherent
    f, h, coh = frequency_response(u, y, FS, 1000)
    with pytest.raises(DataError, match="coherence"):
        bandwidth_hz(f, h, coh, 1.0, 100.0)


def test_collision_recovery_of_an_exponential_decay() -> None:
    t = np.arange(0, 3, 1 / FS)
    impact, tau_s = 1.0, 0.05
    error = np.where(t >= impact, 3.0 * np.exp(-(t - impact) / tau_s), 0.0)
    m = collision_recovery(t, error, t_release=0.9, desired=5.0)
    assert m["impact_time_s"] == pytest.approx(impact)
    assert m["recovery_time_s"] == pytest.approx(tau_s * math.log(3.0 / 0.25), abs=2e-3)
    assert m["peak_error_nm"] == pytest.approx(3.0)
    assert m["integral_abs_error_nm_s"] == pytest.approx(3.0 * tau_s, rel=0.02)
    assert m["band_exits_after_recovery"] == 0


def test_collision_recovery_counts_chatter() -> None:
    t = np.arange(0, 3, 1 / FS)
    error = np.where(t >= 1.0, 3.0 * np.exp(-(t - 1.0) / 0.05), 0.0)
    error += np.where((t > 1.6) & (t < 1.62), 0.5, 0.0) + np.where((t > 2.0) & (t < 2.01), -0.5, 0.0)
    assert collision_recovery(t, error, 0.9, 5.0)["band_exits_after_recovery"] == 2


def test_interaction_errors_against_the_desired_torque_and_deflection() -> None:
    t = np.arange(0, 10, 1 / FS)
    torque = 5.0 + 0.1 * np.sin(2 * np.pi * 0.2 * t)
    beta = 0.2 + math.radians(0.5) * np.sin(2 * np.pi * 0.2 * t)
    m = interaction(torque, beta, 5.0, 0.2)
    assert m["rms_torque_error_nm"] == pytest.approx(0.1 / math.sqrt(2), rel=1e-3)
    assert m["max_abs_torque_error_nm"] == pytest.approx(0.1, rel=1e-3)
    assert m["rms_deflection_error_deg"] == pytest.approx(0.5 / math.sqrt(2), rel=1e-3)


def test_energy_observer_on_a_damper_a_spring_and_an_active_port() -> None:
    """Closed forms over one period of q = A·sin(ωt): a damper τ = -b·q̇ absorbs π·b·A²·ω,
    a spring τ = -k·q absorbs nothing net, negative damping gives the same energy back out."""
    model = SpringModel.from_params(load_params("high").spring)
    a, w, b, k = 0.2, 2 * np.pi * 1.5, 0.3, 4.0
    t = np.linspace(0.0, 2 * np.pi / w, 20001)
    q, q_dot = a * np.sin(w * t), a * w * np.cos(w * t)
    zeros = np.zeros_like(t)
    damper = energy_flow(-b * q_dot, q, zeros, model)
    assert damper["energy_in_j"] == pytest.approx(np.pi * b * a**2 * w, rel=1e-4)
    assert damper["passive"] == 1.0 and damper["energy_in_min_j"] >= -1e-12
    spring = energy_flow(-k * q, q, zeros, model)
    assert abs(spring["energy_in_j"]) < 1e-9 and spring["energy_in_min_j"] >= -1e-9
    active = energy_flow(b * q_dot, q, zeros, model)
    assert active["energy_in_j"] == pytest.approx(-np.pi * b * a**2 * w, rel=1e-4)
    assert active["passive"] == 0.0
    # A real deflection lets the spring give back what it stored, and no more.
    beta = np.full_like(t, np.radians(5.0))
    stored = energy_flow(zeros, q, beta, model)["spring_energy_max_j"]
    grid = np.linspace(0.0, np.radians(5.0), 20001)
    assert stored == pytest.approx(float(np.sum(np.diff(grid) * model.torque_nm(grid[1:]))), rel=1e-3)
