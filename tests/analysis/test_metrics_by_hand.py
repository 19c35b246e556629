"""Metric functions on coarse, hand-computed cases: every sample, index and boundary decides the
answer (step response, whole periods, tracking, coherence, bandwidth, octave smoothing,
collision recovery, loop timing, energy, binned means)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.typing import NDArray

from rrsea_bench.analysis.metrics import (
    bandwidth_hz,
    binned_mean,
    collision_recovery,
    energy_flow,
    frequency_response,
    loop_timing,
    octave_smoothed,
    step_response,
    tracking,
    trusted,
    whole_periods,
)
from rrsea_bench.errors import DataError
from rrsea_bench.model.params import load_params
from rrsea_bench.model.spring import SpringModel
from rrsea_bench.types import Limit
from tests.helpers.spec_spring import spec_energy_j

FS = 1000.0


def test_step_response_on_coarse_uneven_samples_by_hand() -> None:
    """Normalised samples 0, .05, .3, .6, .95, 1, 1, ... at uneven times: 10 % is crossed at
    1 + 2·(.05/.25) = 1.4 s, 90 % at 4 + 3·(.3/.35) s; the last sample outside ±2 % is at 7 s,
    so it has settled from the next, at 8 s."""
    t = 10.0 + np.array([0.0, 1.0, 3.0, 4.0, 7.0, 8.0, 9.0, 10.0, 11.0, 12.0])
    x = np.array([0.0, 0.05, 0.3, 0.6, 0.95, 1.0, 1.0, 1.0, 1.0, 1.0])
    m = step_response(t, 1.0 + 4.0 * x, 5.0, start=1.0)
    assert m["rise_time_s"] == pytest.approx(4.0 + 3.0 * 0.3 / 0.35 - 1.4, rel=1e-12)
    assert m["settling_time_s"] == 8.0
    assert m["final_nm"] == 5.0 and m["overshoot_pct"] == 0.0


def test_step_response_band_edge_is_inside() -> None:
    """A sample exactly band·step from the final value is settled (binary-exact values)."""
    t = np.arange(10, dtype=float)
    y = np.array([0.0, 0.5, 0.75, 1.25, 0.75, 1.0, 1.0, 1.0, 1.0, 1.0])   # 0.75, 1.25: ±25 %
    assert step_response(t, y, 1.0, band=0.25)["settling_time_s"] == 2.0
    assert step_response(t, y, 1.0, band=0.2)["settling_time_s"] == 5.0


def test_step_response_that_never_settles_has_no_settling_time() -> None:
    """Ringing ±50 % to the end of the window: no settling time (NaN), so no max limit passes.
    The old code reported 0.0 here, "settled at once", which passed any settling-time limit."""
    t = np.arange(0, 2.0, 1e-3)
    y = 1.0 + 0.5 * np.sin(2 * np.pi * 5.0 * t + 0.3)   # rings ±50 % to the end of the window
    m = step_response(t, y, 1.0)
    assert math.isnan(m["settling_time_s"])
    assert not Limit(max=1.0).passes(m["settling_time_s"])


def test_step_response_settling_at_the_last_sample_or_never() -> None:
    """Only the last sample decides between "settled at the last sample" and "never settled".
    ±25 % band; final = mean of the last 4 of 20 samples: 1.15 (≤ 1.15 ± .25 holds 1.0, not 1.6),
    then 1.3 (both 1.0 and 1.6 outside)."""
    t = np.arange(20, dtype=float)
    y = np.ones(20)
    y[0], y[18] = 0.0, 1.6                                          # out at 18 s, back in at 19 s
    assert step_response(t, y, 1.0, band=0.25)["settling_time_s"] == 19.0
    y[19] = 1.6                                                     # still out at the end
    assert math.isnan(step_response(t, y, 1.0, band=0.25)["settling_time_s"])


def test_whole_periods_of_a_window_that_does_not_start_at_zero() -> None:
    t = 5.0 + np.arange(13) * 0.25   # 5.0 … 8.0: exactly 3 periods of 1 Hz, the last sample on the edge
    assert (t[whole_periods(t, 1.0)] - 5.0).tolist() == [1.0, 1.25, 1.5, 1.75, 2.0, 2.25, 2.5, 2.75]


def test_tracking_needs_ten_samples_and_says_so() -> None:
    t = np.arange(20) * 0.1   # 1 Hz, 20 ticks of 0.1 s: two whole periods, the second of 10 samples
    d = np.sin(2 * np.pi * t)
    assert tracking(t, d, d, 1.0, 1.0)["rms_error_nm"] == 0.0
    with pytest.raises(DataError, match=r"^tracking analysis: less than two whole periods recorded$"):
        tracking(t[:19], d[:19], d[:19], 1.0, 1.0)


def test_trusted_keeps_coherence_exactly_at_the_threshold() -> None:
    f = np.array([1.0, 2.0])
    h = np.ones(2, dtype=complex)
    assert trusted(f, h, np.array([0.9, 0.8999]), 0.0, 10.0).tolist() == [True, False]


def test_bandwidth_gain_crossings_and_peak_by_hand() -> None:
    """Octave-spaced bins (the 1/6-octave smoothing then sees each bin alone): |H| = 2, 2, 2, 1,
    0.2, 2.4: G0 = 2 (first three), -3 dB between 4 and 8 Hz at 3/6.02 of the log step, peak
    +1.58 dB at 32 Hz. Phase -80°, -190°, …: -90° crossed at 1/11 of the first log step."""
    f = 2.0 ** np.arange(6)
    mag = np.array([2.0, 2.0, 2.0, 1.0, 0.2, 2.4])
    phase_deg = np.array([-80.0, -190.0, -200.0, -210.0, -220.0, -230.0])
    h = mag * np.exp(1j * np.radians(phase_deg))
    coherence = np.full(6, 0.6)
    m = bandwidth_hz(f, h, coherence, 0.5, 64.0, min_coherence=0.5)
    db = 20 * np.log10(mag / 2.0)
    assert m["low_frequency_gain"] == pytest.approx(2.0, rel=1e-12)
    assert m["bandwidth_hz"] == pytest.approx(4.0 * 2.0 ** (-3.0 / db[3]), rel=1e-9)
    assert m["phase_90_hz"] == pytest.approx(2.0 ** (10.0 / 110.0), rel=1e-9)
    assert m["peak_db"] == pytest.approx(20 * np.log10(1.2), rel=1e-9)
    assert m["max_coherent_hz"] == 32.0
    assert bandwidth_hz(f[:5], h[:5], coherence[:5], 0.5, 64.0, min_coherence=0.5)["max_coherent_hz"] == 16.0
    with pytest.raises(DataError, match=r"^frequency response: only 4 frequencies with coherence ≥ 0.5$"):
        bandwidth_hz(f[:4], h[:4], coherence[:4], 0.5, 64.0, min_coherence=0.5)
    # G0 is the mean of the first three, not the first alone: |H| = 1.8, 2, 2.2 there gives 2.
    # Planted: G0 = the first bin passed the suite before this line.
    sloped = np.array([1.8, 2.0, 2.2, 1.0, 0.2, 2.4]) * np.exp(1j * np.radians(phase_deg))
    assert bandwidth_hz(f, sloped, coherence, 0.5, 64.0, min_coherence=0.5)["low_frequency_gain"] == \
        pytest.approx(2.0, rel=1e-12)


def test_octave_smoothing_window_by_hand() -> None:
    """On octave-spaced bins a 2-octave window holds a bin and its two neighbours."""
    f = 2.0 ** np.arange(-3, 4)
    m = np.arange(1.0, 8.0)
    expected = [math.sqrt((m[max(i - 1, 0):i + 2] ** 2).mean()) for i in range(7)]
    assert octave_smoothed(f, m, 2.0) == pytest.approx(expected, rel=1e-12)
    assert octave_smoothed(f, m, 1.0) == pytest.approx(m, rel=1e-12)   # half an octave: itself alone


def test_frequency_response_removes_the_mean() -> None:
    """Offsets on u and y change nothing, not even the 0 Hz bin: the means are removed first."""
    rng = np.random.default_rng(3)
    u = rng.standard_normal(4000)
    y = np.roll(u, 2)
    f, h, _ = frequency_response(u + 5.0, y - 3.0, FS, 1000)
    _, h0, _ = frequency_response(u, y, FS, 1000)
    assert f[0] == 0.0
    np.testing.assert_allclose(h, h0, rtol=1e-9)


def collision_signal() -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Noise ±3 N·m in [0, 1) s, ±0.2 N·m in [1, 2) s (the second before the release at 2 s:
    threshold 5σ = 1 N·m), then 0.8 N·m at the release (not an impact), 1.2 N·m at 2.2 s (the
    impact), a dip into the band for 50 ms, out again, and in to stay from 2.5 s."""
    t = np.arange(4000) * 1e-3
    e = np.where(np.arange(4000) % 2 == 0, 1.0, -1.0) * np.where(t < 1.0, 3.0, 0.2)
    e[t >= 2.0 - 1e-9] = 0.0
    e[2000] = 0.8
    e[2200:2300] = 1.2
    e[2300:2350] = 0.05
    e[2350:2500] = 0.6
    return t, e


def test_collision_recovery_threshold_window_and_hold_by_hand() -> None:
    t, e = collision_signal()
    m = collision_recovery(t, e, t_release=2.0, desired=5.0)   # band max(0.1, 5 % of 5) = 0.25
    assert m["impact_time_s"] == pytest.approx(2.2, abs=1e-9)
    assert m["recovery_time_s"] == pytest.approx(0.3, abs=1e-9)   # the 50 ms dip is shorter than hold_s
    assert m["peak_error_nm"] == 1.2
    assert m["integral_abs_error_nm_s"] == pytest.approx((100 * 1.2 + 50 * 0.05 + 150 * 0.6) * 1e-3)
    assert m["band_exits_after_recovery"] == 0
    short = collision_recovery(t, e, t_release=2.0, desired=5.0, hold_s=0.04)
    assert short["recovery_time_s"] == pytest.approx(0.1, abs=1e-9)   # now the dip counts
    assert short["band_exits_after_recovery"] == 1
    one = collision_recovery(t, e, t_release=2.0, desired=5.0, hold_s=1e-3)   # a single sample
    assert one["recovery_time_s"] == pytest.approx(0.1, abs=1e-9)


def test_collision_recovery_counts_a_last_exit_that_never_comes_back() -> None:
    """Recovered at 1.5 s, out of the band at 2.0-2.1 s and back, then out again from 2.5 s to
    the end: two exits (and one return). Planted: entries counted for exits (the same number
    whenever the error ends inside the band)."""
    t = np.arange(3000) * 1e-3
    e = np.zeros_like(t)
    e[1000:1500] = 2.0
    e[2000:2100] = 0.3
    e[2500:] = 0.3
    m = collision_recovery(t, e, t_release=1.0, desired=5.0)   # band 0.25, hold 0.1 s
    assert m["recovery_time_s"] == pytest.approx(0.5, abs=1e-9)
    assert m["band_exits_after_recovery"] == 2


def test_collision_recovery_edges() -> None:
    t = np.arange(3000) * 1e-3
    e = np.zeros_like(t)
    e[1000:] = 2.0   # an impact exactly at the release, that never recovers
    m = collision_recovery(t, e, t_release=1.0, desired=5.0)
    assert m["impact_time_s"] == 1.0 and math.isnan(m["recovery_time_s"])
    assert m["band_exits_after_recovery"] == 0
    e[1500:] = 0.25   # exactly on the band's edge: inside
    assert collision_recovery(t, e, 1.0, 5.0)["recovery_time_s"] == pytest.approx(0.5, abs=1e-9)
    with pytest.raises(DataError, match=r"^collision analysis: no impact in the error after the release$"):
        collision_recovery(t, np.zeros_like(t), 1.0, 5.0)


def test_loop_timing_deadline_edges() -> None:
    """late + busy exactly at the deadline is on time; half a nanosecond past it is an overrun."""
    m = loop_timing([0.0, 0.5e-9], [1e-3, 1e-3], 1e-3)
    assert m["overruns"] == 1
    assert m["busy_median_us"] == pytest.approx(1000.0, rel=1e-12)


def test_energy_observer_passive_with_a_little_energy_given_back() -> None:
    """A port that gives back less than the spring stored (5° deflected) is passive."""
    model = SpringModel.from_params(load_params("high").spring)
    t = np.linspace(0.0, 1.0, 2001)
    q = 0.01 * np.sin(2 * np.pi * t)
    m = energy_flow(1e-3 * np.ones_like(t), q, np.full_like(t, np.radians(5.0)), model)
    assert -m["spring_energy_max_j"] < m["energy_in_min_j"] < 0.0 and m["passive"] == 1.0
    # The stored energy is U(5°) - U(0) of SPEC's springs (tests/helpers/spec_spring.py), to the
    # trapezoid rule's 201-point error (~1e-5 relative).
    p = load_params("high").spring
    u = spec_energy_j(p, np.radians(5.0)) - spec_energy_j(p, 0.0)
    assert m["spring_energy_max_j"] == pytest.approx(u, rel=1e-4)


def test_step_response_crossings_at_the_first_samples() -> None:
    """Already past 10 % at the first sample: the rise starts there. 90 % between samples 1 and 2."""
    t = np.array([3.0, 4.0, 6.0, 7.0, 8.0, 9.0, 10.0, 11.0, 12.0, 13.0])
    y = np.array([2.0, 5.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0])
    assert step_response(t, y, 10.0)["rise_time_s"] == pytest.approx(1.0 + 2.0 * (9.0 - 5.0) / 5.0)
    y = np.array([0.0, 5.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0])   # 10 % at 0.2 s
    assert step_response(t, y, 10.0)["rise_time_s"] == pytest.approx(1.0 + 1.6 - 0.2)


def test_step_response_settles_after_a_late_excursion() -> None:
    """One sample off late in the window (±5 % band): settled from the sample after it."""
    t = np.arange(20) * 0.5
    y = np.ones(20)
    y[0], y[18] = 0.0, 1.1
    assert step_response(t, y, 1.0, band=0.05)["settling_time_s"] == 9.5


def test_binned_mean_drops_bins_of_fewer_than_five_by_default() -> None:
    x = np.array([0.0, 0.1, 0.2, 0.3, 0.4, 1.1, 1.2, 1.3, 1.4, 2.0])   # bins [0,1), [1,2]: 5 and 5
    bx, _ = binned_mean(x, x, bins=2)
    assert bx.tolist() == pytest.approx([0.2, 1.4])
    bx, _ = binned_mean(x[:-1], x[:-1], bins=2)   # the top bin keeps only 4
    assert bx.tolist() == pytest.approx([0.2])


def test_collision_recovery_with_no_samples_before_the_release() -> None:
    """Nothing recorded before the release: the threshold is 0.5 N·m, and exactly 0.5 is no impact."""
    t = np.arange(1000) * 1e-3
    e = np.zeros_like(t)
    e[100:200] = 0.5
    e[300:400] = 1.0
    assert collision_recovery(t, e, t_release=0.0, desired=5.0)["impact_time_s"] == pytest.approx(0.3)


def test_collision_recovery_a_one_sample_hold_and_the_window_edge() -> None:
    """hold_s = 1 ms: a single sample back in the band is a recovery. The pre-release window
    includes its first sample (t_release - 1 s): a 5 N·m sample there lifts the threshold to
    5σ = 1.27 N·m, so 1.1 N·m at 2.2 s is no impact but 1.5 N·m at 2.5 s is."""
    t = np.arange(3000) * 1e-3
    e = np.zeros_like(t)
    e[1000:1100] = 2.0
    e[1100] = 0.0
    e[1101:1200] = 2.0
    assert collision_recovery(t, e, 1.0, 5.0, hold_s=1e-3)["recovery_time_s"] == pytest.approx(0.1)
    e = np.where(np.arange(3000) % 2 == 0, 0.2, -0.2)
    e[1000] = 5.0
    e[2000:] = 0.0
    e[2200] = 1.1
    e[2500] = 1.5
    assert collision_recovery(t, e, 2.0, 5.0)["impact_time_s"] == pytest.approx(2.5)


def test_the_plotted_phase_runs_on_past_minus_180_degrees() -> None:
    """The Bode plots' phase (analysis/plots.py phase_deg) lies in (−270°, 90°]: a loop's phase
    past −180° at its resonance stays below it (−200°, not +160°), and +90° stays +90°.
    Planted: the plain angle of h, (−180°, 180°], passed the suite before this test."""
    from rrsea_bench.analysis.plots import phase_deg

    given = np.array([90.0, 45.0, 0.0, -90.0, -179.0, -181.0, -200.0, -269.0])
    h = 2.0 * np.exp(1j * np.radians(given))
    assert phase_deg(h) == pytest.approx(given, abs=1e-9)
    assert phase_deg(np.exp(1j * np.radians(np.array([-271.0, 100.0])))) == pytest.approx([89.0, -260.0])
