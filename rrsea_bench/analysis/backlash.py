"""`backlash` (output locked): the drive's current swept slowly through zero, back and forth; the
motor's angle through the belt against the inner plate's is the belt stage's stretch s:

    s = θ_m/n − θ = c + τ/k_belt + h·sgn(τ)  (+ δ·θ̇: the encoders read δ apart)

with τ the torque the belt carries (the spring's, which the locked output's sensor reads), c the
encoders' relative zero, k_belt the belt's stiffness and 2h the dead band, the backlash. Near
τ = 0 the motor end crosses the dead band while the plate stays: those samples (within the
exclusion band about the sensor's zero, found by a search) are left out. Fitted cycle by cycle:
the figures are the cycles' means, with Student's t intervals over cycles (samples within a cycle
are not independent draws; cycles are).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rrsea_bench.analysis.metrics import DEG
from rrsea_bench.errors import DataError
from rrsea_bench.log.reader import RunLog
from rrsea_bench.model.params import ActuatorParams

# Samples this close to the belt's zero torque are left out: the dead band's crossing, and the
# spring's hitch hysteresis (the plate rests anywhere within it). At least MIN_EXCLUSION_NM.
MIN_EXCLUSION_NM = 0.3
_OFFSET_GRID_NM = np.linspace(-0.5, 0.5, 101)   # where the sensor may read the belt's zero


@dataclass(frozen=True)
class Cycle:
    """One reversal cycle's samples."""

    stretch_rad: NDArray[np.float64]
    torque_nm: NDArray[np.float64]
    plate_speed_rad_s: NDArray[np.float64]


@dataclass(frozen=True)
class BacklashFit:
    """The belt stage's dead band and stiffness, each with its 95 % half-interval over cycles."""

    backlash_rad: float
    backlash_ci95_rad: float
    compliance_rad_per_nm: float
    compliance_ci95_rad_per_nm: float
    sensor_zero_nm: float         # the torque reading at which the belt carries nothing
    residual_rms_rad: float
    cycles: int


def fit_cycle(cycle: Cycle, exclusion_nm: float) -> tuple[float, float, float, float]:
    """(2h, 1/k, sensor zero, residual RMS) of one cycle: the law above at the sensor zero that
    fits best. A term in the plate's speed takes up the time between the drive's and the plate
    encoder's readings (on a bench, a fraction of a tick: a stretch that lags the sweep).

    Raises DataError where too few samples lie outside the exclusion band on either side."""
    stretch, torque = cycle.stretch_rad, cycle.torque_nm
    best: tuple[float, float, float, float] | None = None
    for zero in _OFFSET_GRID_NM:
        above, below = torque > zero + exclusion_nm, torque < zero - exclusion_nm
        used = above | below
        if above.sum() < 10 or below.sum() < 10:
            continue
        design = np.column_stack([np.ones(used.sum()), torque[used], np.where(above[used], 1.0, -1.0),
                                  cycle.plate_speed_rad_s[used]])
        coef, *_ = np.linalg.lstsq(design, stretch[used], rcond=None)
        ssr = float(np.sum((stretch[used] - design @ coef) ** 2))
        rms = math.sqrt(ssr / used.sum())
        if best is None or rms < best[3]:
            best = (2.0 * float(coef[2]), float(coef[1]), float(zero), rms)
    if best is None:
        raise DataError(f"the torque never went {exclusion_nm:g} N·m beyond its zero both ways: "
                        "no belt load to read a dead band against")
    return best


def fit_backlash(cycles: list[Cycle], exclusion_nm: float, resolution_rad: float = 0.0,
                 source: str = "the log") -> BacklashFit:
    """The law above, cycle by cycle, from each cycle's (stretch, torque) samples. The intervals
    are the cycles' scatter and, in quadrature, the encoders' resolution: a dead band known to
    better than half a count, or a stretch over the torque span, is not measured but rounded.

    Raises DataError for fewer than two cycles or a cycle that never loads the belt both ways."""
    from scipy import stats

    if len(cycles) < 2:
        raise DataError(f"{source}: a backlash fit needs at least two cycles ({len(cycles)})")
    try:
        fits = np.array([fit_cycle(cycle, exclusion_nm) for cycle in cycles])
    except DataError as e:
        raise DataError(f"{source}: {e}") from e
    n = len(fits)
    scatter = float(stats.t.ppf(0.975, n - 1)) * fits.std(axis=0, ddof=1) / math.sqrt(n)
    span_nm = min(float(np.ptp(c.torque_nm)) for c in cycles)
    backlash_half = math.hypot(scatter[0], 0.5 * resolution_rad)
    compliance_half = math.hypot(scatter[1], 0.5 * resolution_rad / span_nm if span_nm > 0 else math.inf)
    mean = fits.mean(axis=0)
    return BacklashFit(float(mean[0]), backlash_half, float(mean[1]), compliance_half, float(mean[2]),
                       float(mean[3]), n)


def stretch_cycles(log: RunLog, params: ActuatorParams) -> list[Cycle]:
    """Each whole cycle of the triangle's samples: the belt's stretch, the sensor's torque, the
    plate's speed (the controller's estimate, as logged)."""
    s = log.samples
    excitation = log.config.get("excitation", {})
    period, count = float(excitation.get("period_s", 0.0)), int(excitation.get("cycles", 0))
    settle = float(log.config.get("protocol", {}).get("settle_s", 0.0))
    torque = s["tau_sensor_nm"].to_numpy(dtype=float)
    if not np.isfinite(torque).any():
        raise DataError(f"{log.path}: a backlash run reads the belt's load on the torque sensor; "
                        "this log has none")
    t = s["t_s"].to_numpy(dtype=float) - settle
    stretch = (s["motor_angle_rad"].to_numpy(dtype=float) / params.drive.belt_ratio
               - s["inner_angle_rad"].to_numpy(dtype=float))
    speed = np.nan_to_num(s["velocity_estimate_rad_s"].to_numpy(dtype=float))
    cycles = []
    for k in range(count):
        rows = (t >= k * period) & (t < (k + 1) * period) & np.isfinite(torque) & np.isfinite(stretch)
        if t.size and t[-1] >= (k + 1) * period - 2.0 * (t[1] - t[0] if t.size > 1 else 0.0):
            cycles.append(Cycle(stretch[rows], torque[rows], speed[rows]))
    return cycles


def analyse(log: RunLog, params: ActuatorParams) -> dict[str, float]:
    """The backlash metrics (measurements.py) of a `backlash` run. Raises DataError as
    fit_backlash does, and for a log without a torque sensor."""
    exclusion = max(MIN_EXCLUSION_NM, 3.0 * params.spring.hysteresis_nm)
    cycles = stretch_cycles(log, params)
    count_rad = 2.0 * math.pi / 2**params.sensors.encoder_bits   # the plate encoder's
    fit = fit_backlash(cycles, exclusion, count_rad, str(log.path))
    c, c_half = fit.compliance_rad_per_nm, fit.compliance_ci95_rad_per_nm
    # A stretch at the largest torque that the interval cannot tell from zero, or below one count
    # of the plate encoder, is a belt stiffer than the encoders resolve: infinitely stiff here.
    peak_nm = max(float(np.max(np.abs(cycle.torque_nm))) for cycle in cycles)
    resolved = c > c_half and c * peak_nm > count_rad
    return {"backlash_deg": fit.backlash_rad / DEG, "backlash_ci95_deg": fit.backlash_ci95_rad / DEG,
            "belt_compliance_urad_per_nm": c * 1e6, "belt_compliance_ci95_urad_per_nm": c_half * 1e6,
            "belt_stiffness_nm_per_rad": 1.0 / c if resolved else math.inf,
            "fit_rms_deg": fit.residual_rms_rad / DEG,
            "exclusion_nm": exclusion, "cycles": float(fit.cycles)}
