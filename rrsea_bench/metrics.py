"""Metrics as pure functions of recorded signals (numpy arrays in SI units)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rrsea_bench.config import field
from rrsea_bench.errors import DataError
from rrsea_bench.model import SpringModel

DEG = math.pi / 180.0


@dataclass(frozen=True, kw_only=True)
class Limit:
    """A pass/fail band on one metric; either bound may be absent."""

    min: float | None = field(None)
    max: float | None = field(None)

    def passes(self, value: float) -> bool:
        if not math.isfinite(value):
            return False
        return (self.min is None or value >= self.min) and (self.max is None or value <= self.max)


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
