"""Metrics as pure functions of recorded signals (numpy arrays in SI units)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rrsea_bench.config import field
from rrsea_bench.errors import DataError
from rrsea_bench.model.spring import SpringModel
from rrsea_bench.types import Limit

DEG = math.pi / 180.0


def rms(x: ArrayLike) -> float:
    a = np.asarray(x, dtype=float)
    return float(np.sqrt(np.mean(a * a))) if a.size else math.nan


def binned_mean(x: NDArray[np.float64], y: NDArray[np.float64], bins: int,
                min_count: int = 5) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Mean of y in equal-width bins of x; bins holding fewer than min_count points dropped."""
    edges = np.linspace(x.min(), x.max(), bins + 1)
    idx = np.clip(np.digitize(x, edges) - 1, 0, bins - 1)
    count = np.bincount(idx, minlength=bins)
    keep = count >= min_count
    sx = np.bincount(idx, weights=x, minlength=bins)[keep] / count[keep]
    sy = np.bincount(idx, weights=y, minlength=bins)[keep] / count[keep]
    return sx, sy


def quasi_static(deflection_rad: ArrayLike, sensor_torque_nm: ArrayLike,
                 model: SpringModel, bins: int = 60) -> dict[str, float]:
    """Model error and stiffness from a slow deflection sweep with a torque sensor.

    The error is torque sensor minus the model at the measured deflection; the measured
    stiffness is the slope of the bin-averaged curve (loading and unloading averaged).
    """
    beta = np.asarray(deflection_rad, dtype=float)
    tau = np.asarray(sensor_torque_nm, dtype=float)
    ok = np.isfinite(beta) & np.isfinite(tau)
    beta, tau = beta[ok], tau[ok]
    if beta.size < 10 * bins:
        raise DataError(f"quasi-static analysis: {beta.size} usable samples, need {10 * bins}")
    if np.ptp(beta) < 1e-3 * DEG * bins:  # fewer than one encoder count a bin
        raise DataError(f"quasi-static analysis: the deflection spans {np.ptp(beta) / DEG:.4f}° only "
                        "(a drive that did not follow, or encoders that do not count)")
    error = tau - model.torque_nm(beta)
    peak = float(np.max(np.abs(tau)))
    b_mid, t_mid = binned_mean(beta, tau, bins)
    slope = np.gradient(t_mid, b_mid)
    model_k = model.stiffness_nm_per_rad(np.linspace(beta.min(), beta.max(), 201))
    rising = np.gradient(beta) > 0
    hysteresis = _branch_gap(beta, tau, rising, bins)
    return {
        "rms_error_nm": rms(error),
        "rms_error_pct_peak": 100.0 * rms(error) / peak,
        "max_abs_error_nm": float(np.max(np.abs(error))),
        "mean_error_nm": float(np.mean(error)),
        "peak_torque_nm": peak,
        "deflection_min_deg": float(beta.min() / DEG),
        "deflection_max_deg": float(beta.max() / DEG),
        "stiffness_min_nm_per_deg": float(slope.min() * DEG),
        "stiffness_max_nm_per_deg": float(slope.max() * DEG),
        "model_stiffness_min_nm_per_deg": float(model_k.min() * DEG),
        "model_stiffness_max_nm_per_deg": float(model_k.max() * DEG),
        "mean_stiffness_nm_per_deg": float(np.polyfit(b_mid, t_mid, 1)[0] * DEG),
        "hysteresis_nm": hysteresis,
        "samples": float(beta.size),
    }


def _branch_gap(beta: NDArray[np.float64], tau: NDArray[np.float64], rising: NDArray[np.bool_],
                bins: int) -> float:
    """Mean half-gap between the loading and unloading branches: the hysteresis half-width."""
    if rising.all() or not rising.any():
        return math.nan
    up_x, up_y = binned_mean(beta[rising], tau[rising], bins)
    dn_x, dn_y = binned_mean(beta[~rising], tau[~rising], bins)
    lo, hi = max(up_x.min(), dn_x.min()), min(up_x.max(), dn_x.max())
    grid = np.linspace(lo, hi, bins)
    gap = np.interp(grid, up_x, up_y) - np.interp(grid, dn_x, dn_y)
    return float(np.mean(np.abs(gap)) / 2.0)


def sine_fit(t: NDArray[np.float64], x: NDArray[np.float64], frequency_hz: float) -> complex:
    """Least-squares phasor of x at frequency_hz (with an offset): amplitude and phase."""
    w = 2.0 * np.pi * frequency_hz * t
    basis = np.column_stack([np.sin(w), np.cos(w), np.ones_like(t)])
    (a, b, _), *_ = np.linalg.lstsq(basis, x, rcond=None)
    return complex(a, b)  # a·sin + b·cos = |z|·sin(w + angle(z))


def whole_periods(t: NDArray[np.float64], frequency_hz: float, skip: int = 1) -> NDArray[np.bool_]:
    """Mask of the samples in whole periods after dropping the first `skip`. A sample stands for
    the tick it starts: N ticks of dt cover N·dt, so a run of 5 periods logged to its last tick
    (one dt short of the end) has 5 whole periods, not 4."""
    period = 1.0 / frequency_hz
    elapsed = t - t[0]
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    n = int(np.floor((elapsed[-1] + dt) / period + 1e-9))
    return (elapsed >= skip * period - 1e-9) & (elapsed < n * period - 1e-9)


def tracking(t: ArrayLike, desired: ArrayLike, measured: ArrayLike, frequency_hz: float,
             amplitude: float) -> dict[str, float]:
    """Sine tracking: RMS error over whole periods after the first, max error, gain, phase."""
    t, d, y = (np.asarray(a, dtype=float) for a in (t, desired, measured))
    if t.size < 2:
        raise DataError("tracking analysis: less than two whole periods recorded")
    keep = whole_periods(t, frequency_hz)
    if keep.sum() < 10:
        raise DataError("tracking analysis: less than two whole periods recorded")
    t, d, y = t[keep], d[keep], y[keep]
    e = y - d
    demand = sine_fit(t, d, frequency_hz)
    # A demand with no sine in it (a log whose demand was never recorded) defines no gain.
    ratio = sine_fit(t, y, frequency_hz) / demand if demand else complex(math.nan, math.nan)
    return {
        "rms_error_nm": rms(e),
        "rms_error_pct_amplitude": 100.0 * rms(e) / abs(amplitude) if amplitude else math.nan,
        "max_abs_error_nm": float(np.max(np.abs(e))),
        "gain": float(abs(ratio)),
        "phase_deg": float(np.degrees(np.angle(ratio))),
    }


def step_response(t: ArrayLike, measured: ArrayLike, level: float, start: float = 0.0,
                  band: float = 0.02) -> dict[str, float]:
    """One step from `start` to `level` at t[0]: rise 10-90 %, overshoot, settling, final value.

    Final value = mean of the last 20 % of the window; settling = last entry into ±band·step,
    NaN if the last sample is still outside the band (it never settled, so no max limit passes).
    """
    y = np.asarray(measured, dtype=float)
    t_s = np.asarray(t, dtype=float)
    t_s = t_s - t_s[0]
    step = level - start
    x = (y - start) / step  # normalised: 0 before, 1 at the target
    final = float(np.mean(y[int(0.8 * y.size):]))
    outside = np.flatnonzero(np.abs(y - final) > band * abs(step))
    if not outside.size:
        settling = 0.0   # inside the band from the first sample
    elif outside[-1] + 1 < t_s.size:
        settling = float(t_s[outside[-1] + 1])
    else:
        settling = math.nan   # still outside at the end of the window: never settled
    peak = float(np.max(x))
    return {
        "rise_time_s": _first_crossing(t_s, x, 0.9) - _first_crossing(t_s, x, 0.1),
        "overshoot_pct": 100.0 * max(0.0, (peak * step + start - final) / step),
        "settling_time_s": settling,
        "final_nm": final,
        "steady_state_error_nm": final - level,
    }


def _first_crossing(t: NDArray[np.float64], x: NDArray[np.float64], level: float) -> float:
    """Time x first reaches `level`, interpolated between samples; NaN if never."""
    above = np.flatnonzero(x >= level)
    if not above.size:
        return math.nan
    i = above[0]
    if i == 0:
        return float(t[0])
    return float(t[i - 1] + (level - x[i - 1]) / (x[i] - x[i - 1]) * (t[i] - t[i - 1]))


def frequency_response(u: ArrayLike, y: ArrayLike, fs_hz: float, segment: int
                       ) -> tuple[NDArray[np.float64], NDArray[np.complex128], NDArray[np.float64]]:
    """H1 = S_uy / S_uu and coherence, boxcar segments of `segment` samples, no overlap.

    For a periodic excitation, one period a segment makes the estimate leak-free.
    """
    from scipy import signal

    u, y = np.asarray(u, dtype=float), np.asarray(y, dtype=float)
    u, y = u - u.mean(), y - y.mean()
    kw = {"fs": fs_hz, "window": "boxcar", "nperseg": segment, "noverlap": 0, "detrend": False}
    f, s_uu = signal.welch(u, **kw)
    _, s_uy = signal.csd(u, y, **kw)
    _, coh = signal.coherence(u, y, **kw)
    with np.errstate(divide="ignore", invalid="ignore"):
        h = s_uy / s_uu
    return f, h, coh


MIN_COHERENCE = 0.9
SMOOTHING_OCTAVES = 1.0 / 6.0


def trusted(f: NDArray[np.float64], h: NDArray[np.complex128], coherence: NDArray[np.float64],
            f_min_hz: float, f_max_hz: float, min_coherence: float = MIN_COHERENCE) -> NDArray[np.bool_]:
    """Frequencies of an H1 estimate to believe: excited (in [f_min, f_max]) and coherent."""
    return (coherence >= min_coherence) & (f >= f_min_hz) & (f <= f_max_hz) & np.isfinite(h)


def bandwidth_hz(f: NDArray[np.float64], h: NDArray[np.complex128], coherence: NDArray[np.float64],
                 f_min_hz: float, f_max_hz: float, min_coherence: float = MIN_COHERENCE) -> dict[str, float]:
    """−3 dB bandwidth against the low-frequency gain G0, on the excited band [f_min, f_max]
    where γ² ≥ min_coherence (harmonics of a periodic signal are coherent but not excited).

    |H| is smoothed over 1/6 octave first: a nonlinear plant's harmonics put bin-to-bin
    ripple of a few dB on a chirp's H1, and the first bin to dip must not decide the bandwidth.
    G0 is the mean |H| over the first three masked frequencies. Also the first frequency
    where the phase crosses −90° and the resonant peak.
    """
    mask = trusted(f, h, coherence, f_min_hz, f_max_hz, min_coherence)
    fm, hm = f[mask], h[mask]
    if fm.size < 5:
        raise DataError(f"frequency response: only {fm.size} frequencies with coherence ≥ {min_coherence}")
    magnitude = octave_smoothed(fm, np.abs(hm), SMOOTHING_OCTAVES)
    g0 = float(np.mean(magnitude[:3]))
    db = 20.0 * np.log10(magnitude / g0)
    phase = np.degrees(np.unwrap(np.angle(hm)))
    phase -= 360.0 * np.round(phase[0] / 360.0)
    return {
        "bandwidth_hz": log_crossing(fm, db, -3.0),
        "phase_90_hz": log_crossing(fm, phase, -90.0),
        "low_frequency_gain": g0,
        "peak_db": float(np.max(db)),
        "max_coherent_hz": float(fm[-1]),
    }


def octave_smoothed(f: NDArray[np.float64], magnitude: NDArray[np.float64], octaves: float
                    ) -> NDArray[np.float64]:
    """RMS of `magnitude` over a window `octaves` wide centred (in log f) on each frequency."""
    log_f = np.log2(f)
    lo = np.searchsorted(log_f, log_f - octaves / 2.0, side="left")
    hi = np.searchsorted(log_f, log_f + octaves / 2.0, side="right")
    power = np.concatenate([[0.0], np.cumsum(magnitude**2)])
    return np.sqrt((power[hi] - power[lo]) / (hi - lo))


def log_crossing(f: NDArray[np.float64], x: NDArray[np.float64], level: float) -> float:
    """First frequency where x falls below level, interpolated on log frequency; NaN if never."""
    below = np.flatnonzero(x < level)
    if not below.size or below[0] == 0:
        return math.nan
    i = below[0]
    lf0, lf1 = np.log10(f[i - 1]), np.log10(f[i])
    frac = (level - x[i - 1]) / (x[i] - x[i - 1])
    return float(10.0 ** (lf0 + frac * (lf1 - lf0)))


def collision_recovery(t: ArrayLike, error: ArrayLike, t_release: float, desired: float,
                       hold_s: float = 0.1) -> dict[str, float]:
    """Recovery after an impact: from the first |e| > max(0.5 N·m, 5σ before release) until |e|
    stays within max(0.1 N·m, 5 % of |τ_d|) for hold_s. Also peak error, ∫|e|dt and how often
    the error left the band again after recovering (0: no chattering)."""
    t, e = np.asarray(t, dtype=float), np.asarray(error, dtype=float)
    before = e[(t < t_release) & (t >= t_release - 1.0)]
    threshold = max(0.5, 5.0 * float(np.std(before))) if before.size else 0.5
    band = max(0.1, 0.05 * abs(desired))
    after = t >= t_release
    hits = np.flatnonzero(after & (np.abs(e) > threshold))
    if not hits.size:
        raise DataError("collision analysis: no impact in the error after the release")
    i0 = hits[0]
    dt = float(np.median(np.diff(t)))
    need = max(1, round(hold_s / dt))
    inside = np.abs(e[i0:]) <= band
    run = np.convolve(inside.astype(int), np.ones(need, dtype=int), mode="valid")
    settled = np.flatnonzero(run == need)
    recovery = float(t[i0 + settled[0]] - t[i0]) if settled.size else math.nan
    exits = 0
    if settled.size:
        tail = inside[settled[0]:]
        exits = int(np.count_nonzero(tail[1:] < tail[:-1]))
    return {
        "recovery_time_s": recovery,
        "peak_error_nm": float(np.max(np.abs(e[i0:]))),
        "integral_abs_error_nm_s": float(np.sum(np.abs(e[i0:])) * dt),
        "impact_time_s": float(t[i0]),
        "band_exits_after_recovery": float(exits),
    }


def interaction(torque_nm: ArrayLike, deflection_rad: ArrayLike, desired_torque_nm: float,
                desired_deflection_rad: float) -> dict[str, float]:
    """pHRI: RMS and max interaction torque error, RMS deflection error (degrees)."""
    tau = np.asarray(torque_nm, dtype=float) - desired_torque_nm
    beta = np.asarray(deflection_rad, dtype=float) - desired_deflection_rad
    return {
        "rms_torque_error_nm": rms(tau),
        "max_abs_torque_error_nm": float(np.max(np.abs(tau))),
        "rms_deflection_error_deg": rms(beta) / DEG,
        "max_abs_deflection_error_deg": float(np.max(np.abs(beta)) / DEG),
    }


@dataclass(frozen=True, kw_only=True)
class TimingLimits:
    """How well a real-time loop must keep time for its run to PASS (a bench file's [timing];
    a protocol's [limits] may bound the same figures as "timing.<figure>")."""

    max_overrun_fraction: float = field(0.01, range=(0.0, 1.0), doc="ticks whose work ran past the next "
                                                                   "tick's deadline")
    max_skipped_fraction: float = field(0.005, range=(0.0, 1.0), doc="ticks skipped after the loop was "
                                                                    "held off")
    max_lateness_p99_us: float = field(1000.0, range=(1.0, 1e7), doc="99th percentile of tick lateness")
    max_gap_ms: float = field(20.0, range=(0.1, 1e5), doc="the longest time between two recorded ticks")

    def bands(self) -> dict[str, Limit]:
        """Each bound as a limit on the figure of `loop_timing` it bounds."""
        return {"timing.overrun_fraction": Limit(max=self.max_overrun_fraction),
                "timing.skipped_fraction": Limit(max=self.max_skipped_fraction),
                "timing.lateness_p99_us": Limit(max=self.max_lateness_p99_us),
                "timing.gap_max_ms": Limit(max=self.max_gap_ms)}


def loop_timing(lateness_s: ArrayLike, busy_s: ArrayLike, dt_s: float) -> dict[str, float]:
    """How well a real-time loop held its rate: tick lateness and work time (µs), and
    overruns, ticks whose work ran past the next tick's deadline."""
    late = np.asarray(lateness_s, dtype=float) * 1e6
    busy = np.asarray(busy_s, dtype=float) * 1e6
    if late.size == 0:
        return {}
    return {
        "lateness_median_us": float(np.median(late)),
        "lateness_p99_us": float(np.percentile(late, 99)),
        "lateness_max_us": float(late.max()),
        "busy_median_us": float(np.median(busy)),
        "busy_p99_us": float(np.percentile(busy, 99)),
        "overruns": int(np.count_nonzero(late + busy > dt_s * 1e6)),
    }


def energy_flow(torque_nm: ArrayLike, output_angle_rad: ArrayLike, deflection_rad: ArrayLike,
                model: SpringModel, held_j: ArrayLike | None = None) -> dict[str, float]:
    """Energy observer of the interaction port: E(t) = -∫ τ dq, the energy the environment has
    put into the actuator (J). Passive while E(t) never falls below minus the most energy the
    spring (∫ τ_e dβ at the deflection reached) and `held_j`, sample by sample what else the
    actuator may hold and give back (a virtual spring it renders), have held: the actuator
    then returns no more energy than it was given."""
    energy, stored = port_energy_trace(torque_nm, output_angle_rad, deflection_rad, model, held_j)
    return {
        "energy_in_j": float(energy[-1]),
        "energy_in_min_j": float(energy.min()),
        "spring_energy_max_j": float(stored[-1]),
        "passive": float(energy.min() >= -stored[-1]),
    }


def port_energy_trace(torque_nm: ArrayLike, output_angle_rad: ArrayLike, deflection_rad: ArrayLike,
                      model: SpringModel, held_j: ArrayLike | None = None
                      ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Sample by sample: the energy the environment has put in, E = −∫τ dq (J), and the most
    energy the spring (and `held_j`, see energy_flow) has held so far (J): the passivity
    observer's two sides."""
    tau = np.asarray(torque_nm, dtype=float)
    energy = -np.concatenate(([0.0], np.cumsum(_trapezoids(tau, np.asarray(output_angle_rad, dtype=float)))))
    held = model.energy_j(deflection_rad)
    if held_j is not None:
        held = held + np.asarray(held_j, dtype=float)
    return energy, np.maximum.accumulate(held)


def _trapezoids(y: NDArray[np.float64], x: NDArray[np.float64]) -> NDArray[np.float64]:
    """∫ y dx over each interval, by the trapezoid rule."""
    return 0.5 * (y[1:] + y[:-1]) * np.diff(x)
