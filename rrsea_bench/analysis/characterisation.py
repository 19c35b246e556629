"""Characterisation beyond the paper: what a lab measures first of every unit it builds.

`torque_constant` (output locked): the drive's current is stepped up and down through its
range and held; at each hold the inner plate has come to rest where the spring holds the motor:

    τ_sensor = n·k_t·i − d·F + b

with n the belt ratio, k_t the unit's torque constant, d = +1 after a step up and −1 after a
step down (the plate stops with friction F, at the plate, against the way it came), b the
sensor's offset. A least-squares fit over the holds' means gives k_t, F and b with 95 %
intervals (Student's t on the residual variance: the stops' scatter inside the friction band
is the noise).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rrsea_bench.analysis.holds import settled_holds
from rrsea_bench.errors import DataError


@dataclass(frozen=True)
class TorqueConstantFit:
    """k_t, the friction band and the sensor offset, each with its 95 % half-interval."""

    torque_constant_nm_per_a: float
    torque_constant_ci95_nm_per_a: float
    friction_nm: float          # at the inner plate
    friction_ci95_nm: float
    sensor_offset_nm: float
    residual_rms_nm: float
    top_over_bottom: float      # k_t over the upper half of |i| against the lower half: 1 if linear


def fit_torque_constant(current_a: NDArray[np.float64], torque_nm: NDArray[np.float64],
                        direction: NDArray[np.float64], belt_ratio: float, source: str = "the log"
                        ) -> TorqueConstantFit:
    """The fit above, from each hold's mean current, sensor torque and direction (±1).

    Raises DataError for fewer than four holds, holds of one direction only, or currents that
    do not span a range (nothing to fit a slope to)."""
    from scipy import stats

    i, tau, d = (np.asarray(a, dtype=float) for a in (current_a, torque_nm, direction))
    if i.size < 4 or not (np.any(d > 0) and np.any(d < 0)):
        raise DataError(f"{source}: a torque-constant fit needs at least four holds, steps up and "
                        f"down ({i.size} holds)")
    if np.ptp(i) <= 1e-3:
        raise DataError(f"{source}: the holds' currents span {np.ptp(i):.3g} A: no slope to fit")
    design = np.column_stack([i, -d, np.ones_like(i)])
    coef, *_ = np.linalg.lstsq(design, tau, rcond=None)
    residual = tau - design @ coef
    dof = i.size - design.shape[1]
    variance = float(residual @ residual) / dof if dof > 0 else math.inf
    covariance = variance * np.linalg.inv(design.T @ design)
    t95 = float(stats.t.ppf(0.975, dof)) if dof > 0 else math.inf
    half = t95 * np.sqrt(np.diag(covariance))
    order = np.argsort(np.abs(i))
    lower, upper = order[: i.size // 2], order[i.size // 2:]

    def slope(rows: NDArray[np.int64]) -> float:
        part = design[rows]
        if np.ptp(part[:, 0]) <= 1e-3 or np.linalg.matrix_rank(part) < 3:
            return math.nan
        return float(np.linalg.lstsq(part, tau[rows], rcond=None)[0][0])

    return TorqueConstantFit(float(coef[0]) / belt_ratio, float(half[0]) / belt_ratio, float(coef[1]),
                             float(half[1]), float(coef[2]), float(np.sqrt(np.mean(residual**2))),
                             slope(upper) / slope(lower))


def hold_means(phase: NDArray[np.int64], columns: dict[str, NDArray[np.float64]], levels: list[float]
               ) -> tuple[dict[str, NDArray[np.float64]], NDArray[np.float64]]:
    """Each hold's mean of every column over its settled part, and each hold's direction (+1
    after a step up from the previous level, −1 after one down); a level equal to the one before
    it is no step and is left out (analysis/holds.py)."""
    holds = [h for h in settled_holds(phase, levels) if h.level != h.previous]
    means = {name: np.array([float(np.mean(values[h.rows])) for h in holds])
             for name, values in columns.items()}
    return means, np.array([1.0 if h.level > h.previous else -1.0 for h in holds])
