"""Metric functions on synthetic signals whose answers are known in closed form, and a step
run's verdict on its settling time. The coarse cases computed by hand, sample by sample:
tests/analysis/test_metrics_by_hand.py."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from numpy.typing import NDArray
from scipy import signal

from rrsea_bench.analysis.analyses import analyze
from rrsea_bench.analysis.metrics import (
    DEG,
    bandwidth_hz,
    binned_mean,
    collision_recovery,
    energy_flow,
    frequency_response,
    interaction,
    log_crossing,
    loop_timing,
    octave_smoothed,
    quasi_static,
    rms,
    sine_fit,
    step_response,
    tracking,
    trusted,
    whole_periods,
)
from rrsea_bench.errors import DataError
from rrsea_bench.log.reader import load_run
from rrsea_bench.model.params import load_params
from rrsea_bench.model.spring import SpringModel
from rrsea_bench.protocol import Chirp, load_protocol
from rrsea_bench.runner import run_protocol
from rrsea_bench.types import Limit
from tests.helpers.spec_spring import spec_stiffness_nm_per_rad, spec_torque_nm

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


def test_rms_is_the_root_mean_square_not_the_spread() -> None:
    """3 + 4·sin over whole periods: RMS √(9 + 8) = √17, while its standard deviation is √8."""
    t = np.arange(0, 5.0, 1 / FS)
    x = 3.0 + 4.0 * np.sin(2 * np.pi * 2.0 * t)
    assert rms(x) == pytest.approx(math.sqrt(17.0), rel=1e-9)
    assert rms([2.0, 2.0, 2.0]) == 2.0
    assert rms([-1.0, 3.0]) == pytest.approx(math.sqrt(5.0))
    assert math.isnan(rms([]))


def test_tracking_error_with_an_offset_counts_the_offset() -> None:
    """An offset of 0.3 N·m and a 0.2 N·m ripple: RMS √(0.3² + 0.2²/2), max 0.5, gain still 1."""
    t = np.arange(0, 10 / 0.3, 1 / FS)
    desired = 10 * np.sin(2 * np.pi * 0.3 * t)
    measured = desired + 0.3 + 0.2 * np.sin(2 * np.pi * 0.9 * t)
    m = tracking(t, desired, measured, 0.3, 10.0)
    assert m["rms_error_nm"] == pytest.approx(math.sqrt(0.09 + 0.02), rel=1e-3)
    assert m["rms_error_pct_amplitude"] == pytest.approx(10 * math.sqrt(0.11), rel=1e-3)
    assert m["max_abs_error_nm"] == pytest.approx(0.5, rel=1e-3)
    assert m["gain"] == pytest.approx(1.0, abs=1e-6) and m["phase_deg"] == pytest.approx(0.0, abs=1e-4)
    with pytest.raises(DataError, match="two whole periods"):
        tracking(t[:4000], desired[:4000], measured[:4000], 0.3, 10.0)


def test_a_run_logged_to_its_last_tick_keeps_its_last_period() -> None:
    """Five periods of 0.3 Hz at 1 kHz are 16 667 ticks, the last at 16.666 s: five whole periods
    (the last tick covers the period's last millisecond); the first dropped, four kept."""
    t = np.arange(round(5 / 0.3 * 1000)) / 1000.0
    keep = whole_periods(t, 0.3)
    assert keep.sum() == round(4 / 0.3 * 1000) and t[keep][-1] == t[-1]


def test_whole_periods_drop_the_first_and_the_unfinished_one() -> None:
    t = np.arange(0, 3.5, 0.25)   # 2 Hz... at 1 Hz: periods [0,1), [1,2), [2,3), then half of one
    keep = whole_periods(t, 1.0)
    assert t[keep].tolist() == [1.0, 1.25, 1.5, 1.75, 2.0, 2.25, 2.5, 2.75]
    assert t[whole_periods(t, 1.0, skip=0)].tolist() == t[t < 3.0].tolist()


def test_sine_fit_phasor_of_a_shifted_sine_with_an_offset() -> None:
    t = np.arange(0, 2.0, 1 / FS)
    z = sine_fit(t, 5.0 + 2.0 * np.sin(2 * np.pi * 3.0 * t + 0.4), 3.0)
    assert abs(z) == pytest.approx(2.0, rel=1e-9) and np.angle(z) == pytest.approx(0.4, abs=1e-9)


def test_interaction_errors_with_a_mean_offset() -> None:
    """Torque 0.2 N·m above the demand with a 0.1 N·m ripple: RMS √(0.04 + 0.005)."""
    t = np.arange(0, 10, 1 / FS)
    torque = 5.2 + 0.1 * np.sin(2 * np.pi * 0.2 * t)
    beta = 0.2 - math.radians(1.0) + math.radians(0.5) * np.sin(2 * np.pi * 0.2 * t)
    m = interaction(torque, beta, 5.0, 0.2)
    assert m["rms_torque_error_nm"] == pytest.approx(math.sqrt(0.045), rel=1e-3)
    assert m["max_abs_torque_error_nm"] == pytest.approx(0.3, rel=1e-3)
    assert m["rms_deflection_error_deg"] == pytest.approx(math.sqrt(1.0 + 0.125), rel=1e-3)
    assert m["max_abs_deflection_error_deg"] == pytest.approx(1.5, rel=1e-3)


def test_step_response_of_a_first_order_system_stepping_down_from_an_offset() -> None:
    """From 2 to -4 N·m through 1/(τs + 1), τ = 20 ms: rise 10-90 % = τ·ln 9, no overshoot,
    2 % settling = τ·ln 50. Tolerance: one 0.1 ms sample."""
    tau_s, start, level = 0.02, 2.0, -4.0
    t = 5.0 + np.arange(0, 0.5, 1e-4)   # the window need not start at t = 0
    y = start + (level - start) * (1 - np.exp(-(t - t[0]) / tau_s))
    m = step_response(t, y, level, start=start)
    assert m["rise_time_s"] == pytest.approx(tau_s * math.log(9.0), abs=1e-4)
    assert m["overshoot_pct"] == pytest.approx(0.0, abs=1e-6)   # the tail's mean sits e^-25 short
    assert m["settling_time_s"] == pytest.approx(tau_s * math.log(50.0), abs=1e-4)
    assert m["final_nm"] == pytest.approx(level, abs=1e-6)
    assert m["steady_state_error_nm"] == pytest.approx(0.0, abs=1e-6)


def test_step_response_overshoot_and_offset_final_value_of_a_downward_second_order_step() -> None:
    """ζ = 0.3 from 1 to -5 N·m, settling on -4.9 (a 0.1 N·m steady-state error): overshoot
    exp(-πζ/√(1-ζ²)) of the step, measured against the final value."""
    zeta, wn = 0.3, 2 * np.pi * 8
    t = np.arange(0, 2.0, 1e-4)
    _, s = signal.step(signal.TransferFunction([wn**2], [1, 2 * zeta * wn, wn**2]), T=t)
    start, level, final = 1.0, -5.0, -4.9
    m = step_response(t, start + (final - start) * s, level, start=start)
    expected = 100 * math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2)) * (final - start) / (level - start)
    assert m["overshoot_pct"] == pytest.approx(expected, abs=0.05)
    assert m["final_nm"] == pytest.approx(final, abs=1e-3)
    assert m["steady_state_error_nm"] == pytest.approx(0.1, abs=1e-3)


def test_step_response_settling_of_a_response_that_never_leaves_the_band() -> None:
    t = np.arange(0, 1.0, 1e-3)
    m = step_response(t, np.full_like(t, 6.0), 6.0)
    assert m["settling_time_s"] == 0.0 and m["overshoot_pct"] == 0.0 and m["rise_time_s"] == 0.0
    assert math.isnan(step_response(t, np.zeros_like(t), 6.0)["rise_time_s"])  # never rises


def test_limit_bounds_are_inclusive_and_nan_never_passes() -> None:
    band = Limit(min=1.0, max=2.0)
    assert [band.passes(v) for v in (0.999, 1.0, 1.5, 2.0, 2.001)] == [False, True, True, True, False]
    assert not band.passes(math.nan) and not Limit().passes(math.inf)
    assert Limit(max=2.0).passes(-1e9) and Limit(min=1.0).passes(1e9) and Limit().passes(0.0)


def test_binned_mean_by_hand() -> None:
    x = np.array([0.0, 0.1, 0.2, 0.9, 1.0, 1.9, 2.0, 2.1, 2.9, 3.0])
    y = 10.0 * x
    bx, by = binned_mean(x, y, bins=3, min_count=2)   # edges 0, 1, 2, 3; the top edge in the last bin
    assert bx.tolist() == pytest.approx([0.3, 1.45, 2.5])
    assert by.tolist() == pytest.approx([3.0, 14.5, 25.0])
    bx, _ = binned_mean(x, y, bins=3, min_count=3)   # the middle bin holds only 2
    assert bx.tolist() == pytest.approx([0.3, 2.5])


def test_loop_timing_by_hand() -> None:
    late = np.array([10, 20, 30, 40, 900]) * 1e-6
    busy = np.array([100, 200, 300, 400, 500]) * 1e-6
    m = loop_timing(late, busy, 1e-3)
    assert m["lateness_median_us"] == pytest.approx(30.0) and m["lateness_max_us"] == pytest.approx(900.0)
    assert m["busy_median_us"] == pytest.approx(300.0)
    assert m["lateness_p99_us"] == pytest.approx(40 + 0.96 * 860)   # numpy's linear percentile
    assert m["busy_p99_us"] == pytest.approx(400 + 0.96 * 100)
    assert m["overruns"] == 1   # only 900 + 500 µs passes the 1000 µs deadline
    assert loop_timing([], [], 1e-3) == {}


def test_log_crossing_interpolates_on_log_frequency() -> None:
    f = np.array([1.0, 10.0, 100.0])
    assert log_crossing(f, np.array([0.0, -2.0, -4.0]), -3.0) == pytest.approx(10.0 ** 1.5)
    assert math.isnan(log_crossing(f, np.array([0.0, -1.0, -2.0]), -3.0))   # never below
    assert math.isnan(log_crossing(f, np.array([-5.0, -6.0, -7.0]), -3.0))  # below from the start


def test_trusted_needs_coherence_and_the_excited_band() -> None:
    f = np.array([0.5, 1.0, 2.0, 4.0, 8.0])
    h = np.array([1, 1, np.nan, 1, 1], dtype=complex)
    coh = np.array([1.0, 0.95, 1.0, 0.89, 1.0])
    assert trusted(f, h, coh, 1.0, 4.0).tolist() == [False, True, False, False, False]
    assert trusted(f, h, coh, 0.5, 8.0, min_coherence=0.5).tolist() == [True, True, False, True, True]


def triangle_sweep(amplitude_rad: float, n: int = 40_000, period: int = 20_000) -> NDArray[np.float64]:
    """0 → +A → -A → 0, twice, sampled uniformly."""
    ph = (np.arange(n) % period) / period
    return amplitude_rad * np.where(ph < 0.25, 4 * ph, np.where(ph < 0.75, 2 - 4 * ph, 4 * ph - 4))


@pytest.mark.parametrize("config", ["high", "medium", "low"])
def test_quasi_static_figures_of_a_synthetic_sweep(config: str) -> None:
    """τ = τ_e(β) + 0.05 N·m bias ± 0.03 N·m hysteresis (+ loading, - unloading), spring from the
    SPEC equations written out (tests/helpers/spec_spring.py). The stiffness figures are slopes of a
    60-bin averaged curve: at an inner bin a secant over two bins, at the end bin over one, so the
    analytic K_eq they estimate is that secant of τ_e (tolerance 0.2 %: the bins' mean β sits within
    a sample of the bin centre). Scaling either stiffness by 1.1 fails by 50×."""
    p = load_params(config).spring
    model = SpringModel.from_params(p)
    a = 0.6 * model.deflection_limits_rad()[1]
    beta = triangle_sweep(a)
    rising = np.gradient(beta) > 0
    spring = spec_torque_nm(p, beta)
    tau = spring + 0.05 + np.where(rising, 0.03, -0.03)
    m = quasi_static(beta, tau, model)
    imbalance = (np.count_nonzero(rising) - np.count_nonzero(~rising)) / beta.size  # the turning points
    assert m["mean_error_nm"] == pytest.approx(0.05 + 0.03 * imbalance, abs=1e-12)
    assert m["rms_error_nm"] == pytest.approx(math.sqrt(0.05**2 + 0.03**2 + 2 * 0.05 * 0.03 * imbalance),
                                              rel=1e-9)
    assert m["max_abs_error_nm"] == pytest.approx(0.08, rel=1e-9)
    assert m["hysteresis_nm"] == pytest.approx(0.03, rel=1e-3)
    peak = float(np.max(np.abs(tau)))
    assert m["peak_torque_nm"] == peak
    assert m["rms_error_pct_peak"] == pytest.approx(100 * m["rms_error_nm"] / peak)
    assert (m["deflection_min_deg"], m["deflection_max_deg"]) == pytest.approx((-a / DEG, a / DEG), rel=1e-9)
    assert m["samples"] == beta.size
    # The secants the binned slope measures, from the independent torque: bins Δ wide on [-A, A].
    d = 2 * a / 60
    secant = [(spec_torque_nm(p, c + d) - spec_torque_nm(p, c - d)) / (2 * d)
              for c in np.linspace(-a + 1.5 * d, a - 1.5 * d, 58)]
    end = (spec_torque_nm(p, a - 0.5 * d) - spec_torque_nm(p, a - 1.5 * d)) / d
    slopes = np.array([*secant, end]) * DEG
    assert m["stiffness_min_nm_per_deg"] == pytest.approx(slopes.min(), rel=2e-3)
    assert m["stiffness_max_nm_per_deg"] == pytest.approx(slopes.max(), rel=2e-3)
    k = np.array([spec_stiffness_nm_per_rad(p, float(b)) for b in np.linspace(-a, a, 201)]) * DEG
    assert m["model_stiffness_min_nm_per_deg"] == pytest.approx(k.min(), rel=1e-6)
    assert m["model_stiffness_max_nm_per_deg"] == pytest.approx(k.max(), rel=1e-6)


def test_quasi_static_drops_non_finite_samples_and_refuses_too_few() -> None:
    model = SpringModel.from_params(load_params("high").spring)
    beta = triangle_sweep(0.2, n=1000, period=1000)
    tau = model.torque_nm(beta)
    beta[::10] = np.nan
    with pytest.raises(DataError, match="900 usable samples, need 910"):
        quasi_static(beta, tau, model, bins=91)
    m = quasi_static(beta, tau, model, bins=60)
    assert m["samples"] == 900 and m["rms_error_nm"] == pytest.approx(0.0, abs=1e-12)


def test_quasi_static_hysteresis_of_a_sweep_that_only_rises_is_nan() -> None:
    model = SpringModel.from_params(load_params("high").spring)
    beta = np.linspace(-0.2, 0.2, 2000)
    assert math.isnan(quasi_static(beta, model.torque_nm(beta), model)["hysteresis_nm"])


def test_quasi_static_sample_and_span_guards() -> None:
    model = SpringModel.from_params(load_params("high").spring)
    beta = triangle_sweep(0.2, n=600, period=600)
    m = quasi_static(beta, model.torque_nm(beta), model, bins=60)   # exactly 10 a bin: enough
    assert m["samples"] == 600
    still = triangle_sweep(math.radians(0.005), n=600, period=600)   # 0.01° span: 60 bins need 0.06°
    with pytest.raises(DataError, match=r"^quasi-static analysis: the deflection spans 0\.0100° only "
                                        r"\(a drive that did not follow, or encoders that do not count\)$"):
        quasi_static(still, model.torque_nm(still), model, bins=60)


def test_a_step_run_that_never_settles_fails_on_its_settling_time(tmp_path: Path) -> None:
    """A real sim step run, its 6 N·m hold made to ring to the end: the verdict is FAIL on the
    settling time, saying it is not a number, and metrics.json names it in `not_finite`."""
    log = load_run(run_protocol(load_protocol("step"), load_params("high"), "sim", tmp_path).mcap_path)
    clean = analyze(log)
    assert clean.outcome == "PASS", clean.failures()
    assert 0.0 < clean.metrics["settling_time_s_6nm"] <= 0.5
    s = log.samples
    hold = s.phase == 2
    t = s.t_s[hold].to_numpy()
    ringing = 6.0 + 1.0 * np.sin(2 * np.pi * 5.0 * (t - t[0]))   # ±17 % of the step, to the end
    log.samples = s.assign(tau_model_nm=s.tau_model_nm.where(~hold, pd.Series(ringing, index=s.index[hold])))
    ringed = analyze(log)
    assert math.isnan(ringed.metrics["settling_time_s_6nm"])
    assert ringed.outcome == "FAIL"
    assert [f for f in ringed.failures() if f.startswith("settling_time_s_6nm")] == \
        ["settling_time_s_6nm = nan, not ≤ 0.5"]
    out = ringed.to_dict()
    assert out["checks"]["settling_time_s_6nm"] == {"value": None, "min": None, "max": 0.5, "pass": False}
    assert out["not_finite"]["settling_time_s_6nm"] == "nan (the data did not define it)"
    # the 2 N·m step was left alone: it still settles, and its figures did not change
    assert ringed.metrics["settling_time_s_2nm"] == clean.metrics["settling_time_s_2nm"]


def test_tracking_a_demand_with_no_sine_defines_no_gain_and_raises_nothing() -> None:
    """A log whose demand was never recorded (zeros): the RMS error is the response's, the gain,
    phase and error in % of a zero amplitude are NaN (metrics.json's null with its reason)."""
    t = np.arange(0.0, 3.0, 1e-3)
    y = 0.5 * np.sin(2 * np.pi * t)
    m = tracking(t, np.zeros_like(t), y, 1.0, 0.0)
    assert m["rms_error_nm"] == pytest.approx(0.5 / np.sqrt(2), rel=1e-3)
    assert all(np.isnan(m[k]) for k in ("gain", "phase_deg", "rms_error_pct_amplitude"))
