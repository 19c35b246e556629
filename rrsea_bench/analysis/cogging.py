"""`cogging` (output free): the drive turns slowly one way, then back, under its speed loop; the
torque it makes, at the motor's output, against the motor's angle is the cogging (and ripple)
profile, the friction being the same at every angle of one pass:

    k_t·i(φ) = F ± ... + A·sin(m·φ + ψ) + ...

m the dominant harmonic (cycles per revolution of the motor's output: for a gearmotor, the
magnets' LCM with the slots times the gear ratio), A its amplitude, ψ its phase. The harmonic is
found in the passes' spectra over angle and refined by least squares; A, ψ are fitted pass by
pass at it, and given as the passes' means with Student's t intervals (samples within a pass are
not independent; passes are). std and peak-to-peak are those of the profile smoothed over an
eighth of the dominant period (mjbots' firmware_validate.py judges ripple on these two).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rrsea_bench.analysis.holds import settled_holds
from rrsea_bench.errors import DataError
from rrsea_bench.log.reader import RunLog
from rrsea_bench.model.params import ActuatorParams

SETTLED_FRACTION = 0.9    # of each pass: all but its start, where the drive takes up the speed
_MIN_CYCLES_PER_REV = 2.0  # a slower variation over a pass is friction's, not the magnets'


# The drive chain's inertia (the parameter file's) is known to about this fraction: what the
# correction for it adds to the cogging is uncertain by as much, and the interval says so.
INERTIA_UNCERTAINTY = 0.1


@dataclass(frozen=True)
class Pass:
    """One pass at a constant speed, at the motor's output: its angle, the torque the current
    made less the spring's pull through the belt (the spring model at the measured deflection, /n),
    and the torque that accelerated the drive chain's inertia (J·dω/dt, a backward difference)."""

    angle_rad: NDArray[np.float64]
    current_torque_nm: NDArray[np.float64]
    inertia_torque_nm: NDArray[np.float64]
    velocity_rad_s: float   # mean ω, signed
    speed_rad_s: NDArray[np.float64]   # ω at each sample
    dt_s: float             # the sampling step

    @property
    def torque_nm(self) -> NDArray[np.float64]:
        """The torque against cogging and friction: what the current made, less what accelerated."""
        return self.current_torque_nm - self.inertia_torque_nm

    def difference_gain(self, cycles_per_rev: float) -> complex:
        """What a backward difference does to a harmonic at this many cycles per turn and the
        pass's speed: (1 − e^(−jx))/(jx), x = m·v·dt (signed: a pass back turns it the other way)."""
        x = cycles_per_rev * self.velocity_rad_s * self.dt_s
        return complex((1.0 - np.exp(-1j * x)) / (1j * x)) if x != 0.0 else 1.0 + 0.0j


@dataclass(frozen=True)
class CoggingFit:
    """The dominant harmonic of the torque over the motor's angle, with 95 % half-intervals."""

    cycles_per_rev: float
    amplitude_nm: float
    amplitude_ci95_nm: float
    phase_rad: float
    std_nm: float
    peak_to_peak_nm: float
    passes: int


def detrended(p: Pass, torque: NDArray[np.float64]) -> NDArray[np.float64]:
    """A torque of the pass less a straight line over the pass's angle (the friction)."""
    design = np.column_stack([np.ones_like(p.angle_rad), p.angle_rad - p.angle_rad.mean()])
    return torque - design @ np.linalg.lstsq(design, torque, rcond=None)[0]


def _harmonic(p: Pass, residual: NDArray[np.float64], m: float) -> NDArray[np.float64]:
    """(a, b) of a·sin(mφ) + b·cos(mφ) fitted to the pass's residual."""
    design = np.column_stack([np.sin(m * p.angle_rad), np.cos(m * p.angle_rad)])
    return np.linalg.lstsq(design, residual, rcond=None)[0]


def _phasor(ab: NDArray[np.float64]) -> complex:
    """a·sin(mφ) + b·cos(mφ) as Re{(b − j·a)·e^{j·m·φ}}."""
    return complex(ab[1], -ab[0])


def _spectrum_peak(passes: list[Pass], residuals: list[NDArray[np.float64]]) -> tuple[float, float]:
    """The strongest harmonic of the passes' spectra over angle (cycles/rev), and its bin width."""
    top = math.inf
    spectra = []
    for p, r in zip(passes, residuals, strict=True):
        order = np.argsort(p.angle_rad)
        phi, res = p.angle_rad[order], r[order]
        step = float(np.median(np.diff(phi)))
        if step <= 0.0:
            raise DataError("the motor's angle does not advance over a pass")
        grid = np.arange(phi[0], phi[-1], step)
        uniform = np.interp(grid, phi, res) * np.hanning(grid.size)
        cycles = np.fft.rfftfreq(grid.size, step) * 2.0 * math.pi
        spectra.append((cycles, np.abs(np.fft.rfft(uniform))))
        top = min(top, float(cycles[-1]))
    width = max(float(c[1]) for c, _ in spectra)
    common = np.arange(_MIN_CYCLES_PER_REV, top, width / 4.0)
    if common.size < 3:
        raise DataError("the passes are too short to resolve a harmonic over the motor's angle")
    power = sum(np.interp(common, c, a) ** 2 for c, a in spectra)
    return float(common[int(np.argmax(power))]), width


def fit_cogging(passes: list[Pass], source: str = "the log") -> CoggingFit:
    """The law above from passes at constant speed. Raises DataError for fewer than two passes,
    or passes too short to resolve a harmonic."""
    from scipy import stats
    from scipy.optimize import minimize_scalar

    if len(passes) < 2:
        raise DataError(f"{source}: a cogging fit needs at least two passes ({len(passes)})")
    residuals = [detrended(p, p.torque_nm) for p in passes]
    try:
        peak, width = _spectrum_peak(passes, residuals)
    except DataError as e:
        raise DataError(f"{source}: {e}") from e

    def power(m: float) -> float:
        return -sum(math.hypot(*_harmonic(p, r, m)) ** 2 for p, r in zip(passes, residuals, strict=True))

    m = float(minimize_scalar(power, bounds=(max(peak - width, _MIN_CYCLES_PER_REV), peak + width),
                              method="bounded", options={"xatol": 1e-3 * width}).x)
    # At m, each pass's cogging: the current's harmonic less the inertia's, this one restored
    # from what the backward difference did to it (as phasors b − j·a).
    current = np.array([_phasor(_harmonic(p, detrended(p, p.current_torque_nm), m)) for p in passes])
    inertia = np.array([_phasor(_harmonic(p, detrended(p, p.inertia_torque_nm), m)) / p.difference_gain(m)
                        for p in passes])
    cogging = current - inertia
    amplitudes = np.abs(cogging)
    n = len(passes)
    scatter = float(stats.t.ppf(0.975, n - 1)) * float(np.std(amplitudes, ddof=1)) / math.sqrt(n)
    # The inertia's part is uncertain by the file's J, and by when in the tick the current was
    # read against the speed's difference over it (±¼ tick: a phase of ±x/4, x = m·v·dt).
    phase_per_tick = float(np.mean([abs(m * p.velocity_rad_s * p.dt_s) for p in passes]))
    systematic = (INERTIA_UNCERTAINTY + phase_per_tick / 4.0) * float(np.mean(np.abs(inertia)))
    half = math.hypot(scatter, systematic)
    mean = complex(np.mean(cogging))
    a, b = -mean.imag, mean.real
    smooth = [_smoothed(p, r, m) for p, r in zip(passes, residuals, strict=True)]
    std, peak_to_peak = (float(np.mean([f(s) for s in smooth])) for f in (np.std, np.ptp))
    return CoggingFit(m, float(np.mean(amplitudes)), half, math.atan2(b, a), std, peak_to_peak, n)


def _smoothed(p: Pass, residual: NDArray[np.float64], m: float) -> NDArray[np.float64]:
    """The residual averaged over an eighth of the dominant period in angle: noise off, profile on."""
    order = np.argsort(p.angle_rad)
    step = float(np.median(np.diff(p.angle_rad[order])))
    width = max(1, round(2.0 * math.pi / m / 8.0 / step)) if step > 0 else 1
    kernel = np.ones(width) / width
    smooth = np.convolve(residual[order], kernel, mode="valid")
    return smooth if smooth.size else residual


def passes_of(log: RunLog, params: ActuatorParams) -> list[Pass]:
    """Each held speed's motor angle and the cogging torque at the motor's output over its
    settled part: the parameter file's k_t × the measured current, less what accelerated the
    drive chain's inertia (J·dω/dt, ω the drive's speed). The speed loop takes up a cogging
    well below its bandwidth as current; nearer it, the rest goes into the speed's ripple."""
    s = log.samples
    levels = [float(x) for x in log.config.get("excitation", {}).get("levels", ())]
    angle = s["motor_angle_rad"].to_numpy(dtype=float)
    t, speed = s["t_s"].to_numpy(dtype=float), s["motor_velocity_rad_s"].to_numpy(dtype=float)
    d = params.drive
    inertia = d.drive_inertia_kg_m2 / d.belt_ratio**2   # at the motor's output
    # Backward: the current read at a tick is the one that acted over the interval before it.
    accel = np.concatenate([[0.0], np.diff(speed) / np.diff(t)]) if t.size > 1 else np.zeros_like(t)
    # The spring's pull on the plate: the free output's inertia rides on it, and a cogging near the
    # output's own mode swings it.
    spring = s["tau_model_nm"].to_numpy(dtype=float) / d.belt_ratio
    current = d.torque_constant_nm_per_a * s["motor_current_a"].to_numpy(dtype=float) - spring
    dt = 1.0 / params.controller.loop_rate_hz
    passes = []
    for hold in settled_holds(s["phase"].to_numpy(), levels, SETTLED_FRACTION):
        rows = hold.rows[np.isfinite(angle[hold.rows]) & np.isfinite(current[hold.rows])
                         & np.isfinite(accel[hold.rows])]
        if hold.level != 0.0 and rows.size >= 16:
            passes.append(Pass(angle[rows], current[rows], inertia * accel[rows], float(np.mean(speed[rows])),
                               speed[rows], dt))
    return passes


def analyse(log: RunLog, params: ActuatorParams) -> dict[str, float]:
    """The cogging metrics (measurements.py) of a `cogging` run. Raises DataError as fit_cogging does."""
    passes = passes_of(log, params)
    fit = fit_cogging(passes, str(log.path))
    turned = sum(float(np.ptp(p.angle_rad)) for p in passes) / (2.0 * math.pi)
    ripple = float(np.mean([np.std(p.speed_rad_s) / abs(p.velocity_rad_s) for p in passes]))
    return {"cogging_cycles_per_rev": fit.cycles_per_rev, "cogging_amplitude_nm": fit.amplitude_nm,
            "cogging_amplitude_ci95_nm": fit.amplitude_ci95_nm, "cogging_phase_rad": fit.phase_rad,
            "ripple_std_nm": fit.std_nm, "ripple_peak_to_peak_nm": fit.peak_to_peak_nm,
            "speed_ripple_pct": 100.0 * ripple, "motor_turns": turned, "passes": float(fit.passes)}
