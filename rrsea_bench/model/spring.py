"""Kinematic model of the rotary series elastic element (paper eq. 1-6).

β = θ - q is the deflection (rad). Every spring j has an offset φ_j; its length is
l_j = sqrt(r1² + r2² - 2·r1·r2·cos(β + φ_j)) and its force k_s·(l_j - l0). The element's
torque is τ_e(β) = Σ_j k_s·r1·r2·(1 - l0/l_j)·sin(β + φ_j), the stiffness K_eq = dτ_e/dβ.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rrsea_bench.errors import ConfigError
from rrsea_bench.model.params import SpringParams

_INVERSE_TABLE_POINTS = 4001


@dataclass(frozen=True)
class SpringModel:
    """τ_e(β), K_eq(β) and their inverse for one spring element (SI units)."""

    stiffness_n_per_m: float
    rest_length_m: float
    inner_radius_m: float
    outer_radius_m: float
    offsets_rad: tuple[float, ...]
    max_extension_m: float
    zero_offset_rad: float = 0.0  # measured β at which the element is relaxed

    @classmethod
    def from_params(cls, p: SpringParams) -> SpringModel:
        """The model of a spring table; equal tables give the one model, so that the controller
        and the safety supervisor, which judge the same β every tick, share `torque_at`'s memo."""
        model = cls(p.stiffness_n_per_m, p.rest_length_m, p.inner_radius_m, p.outer_radius_m,
                    p.offsets_rad, p.max_extension_m, math.radians(p.zero_offset_deg))
        return _interned(model)

    def __post_init__(self) -> None:
        if self.outer_radius_m - self.inner_radius_m <= self.rest_length_m:
            raise ConfigError("spring: r2 - r1 must exceed l0 (a slack element has K_eq = 0)")
        # Unique offsets with multiplicity: the per-tick scalar path evaluates each once.
        object.__setattr__(self, "_groups", tuple(Counter(self.offsets_rad).items()))
        object.__setattr__(self, "_memo", (math.nan, math.nan))  # (β, τ_e) of the last torque_at

    # -- vectorised over β ---------------------------------------------------------------

    def _angles(self, beta_rad: ArrayLike) -> NDArray[np.float64]:
        """β - zero + φ_j for every spring, shape (..., n_springs)."""
        return (np.asarray(beta_rad, dtype=float)[..., None] - self.zero_offset_rad
                + np.asarray(self.offsets_rad))

    def spring_lengths_m(self, beta_rad: ArrayLike) -> NDArray[np.float64]:
        """Length of every spring, shape (..., n_springs)."""
        a = self._angles(beta_rad)
        r1, r2 = self.inner_radius_m, self.outer_radius_m
        return np.sqrt(r1 * r1 + r2 * r2 - 2.0 * r1 * r2 * np.cos(a))

    def spring_forces_n(self, beta_rad: ArrayLike) -> NDArray[np.float64]:
        """Tension of every spring, shape (..., n_springs), paper eq. 3."""
        return self.stiffness_n_per_m * (self.spring_lengths_m(beta_rad) - self.rest_length_m)

    def torque_nm(self, beta_rad: ArrayLike) -> NDArray[np.float64]:
        """τ_e(β), paper eq. 4."""
        a = self._angles(beta_rad)
        lengths = self.spring_lengths_m(beta_rad)
        k = self.stiffness_n_per_m * self.inner_radius_m * self.outer_radius_m
        return np.sum(k * (1.0 - self.rest_length_m / lengths) * np.sin(a), axis=-1)

    def energy_j(self, beta_rad: ArrayLike) -> NDArray[np.float64]:
        """∫_0^β τ_e dβ: what the springs hold at β beyond what they hold at β = 0, ½k·Σ(L − l0)²
        less its value there (τ_e, eq. 4, is its derivative)."""
        return self._held_j(beta_rad) - self._energy_at_zero_j

    def _held_j(self, beta_rad: ArrayLike) -> NDArray[np.float64]:
        stretch = self.spring_lengths_m(beta_rad) - self.rest_length_m
        return 0.5 * self.stiffness_n_per_m * np.sum(stretch * stretch, axis=-1)

    @cached_property
    def _energy_at_zero_j(self) -> float:
        return float(self._held_j(0.0))

    def stiffness_nm_per_rad(self, beta_rad: ArrayLike) -> NDArray[np.float64]:
        """K_eq(β) = dτ_e/dβ, analytic (paper eq. 5-6)."""
        a = self._angles(beta_rad)
        r1, r2, l0 = self.inner_radius_m, self.outer_radius_m, self.rest_length_m
        lengths = self.spring_lengths_m(beta_rad)
        s = np.sin(a)
        per_spring = (l0 * r1 * r2 * s * s / lengths**3) + (1.0 - l0 / lengths) * np.cos(a)
        return self.stiffness_n_per_m * r1 * r2 * np.sum(per_spring, axis=-1)

    # -- scalar, for the real-time tick -------------------------------------------------

    def torque_at(self, beta_rad: float) -> float:
        """τ_e(β) for one deflection, without numpy overhead."""
        memo = self._memo  # type: ignore[attr-defined]
        if beta_rad == memo[0]:
            return memo[1]
        r1, r2, l0 = self.inner_radius_m, self.outer_radius_m, self.rest_length_m
        c = r1 * r1 + r2 * r2
        d = 2.0 * r1 * r2
        total = 0.0
        memo_beta = beta_rad
        beta_rad -= self.zero_offset_rad
        for phi, count in self._groups:  # type: ignore[attr-defined]
            a = beta_rad + phi
            total += count * (1.0 - l0 / math.sqrt(c - d * math.cos(a))) * math.sin(a)
        tau = self.stiffness_n_per_m * r1 * r2 * total
        object.__setattr__(self, "_memo", (memo_beta, tau))
        return tau

    def torque_function(self) -> Callable[[float], float]:
        """`torque_at` as a plain function, operation for operation (the same bits), without its
        memo and method call: for a loop that evaluates it several times a step (the simulated
        belt's solve)."""
        r1, r2, l0, zero = self.inner_radius_m, self.outer_radius_m, self.rest_length_m, self.zero_offset_rad
        c, d, k = r1 * r1 + r2 * r2, 2.0 * r1 * r2, self.stiffness_n_per_m * r1 * r2
        groups = self._groups  # type: ignore[attr-defined]
        sqrt, cos, sin = math.sqrt, math.cos, math.sin

        def torque(beta_rad: float) -> float:
            b = beta_rad - zero
            total = 0.0
            for phi, count in groups:
                a = b + phi
                total += count * (1.0 - l0 / sqrt(c - d * cos(a))) * sin(a)
            return k * total

        return torque

    def energy_at(self, beta_rad: float) -> float:
        """`energy_j` for one deflection, without numpy overhead."""
        r1, r2, l0 = self.inner_radius_m, self.outer_radius_m, self.rest_length_m
        c, d = r1 * r1 + r2 * r2, 2.0 * r1 * r2
        beta_rad -= self.zero_offset_rad
        total = 0.0
        for phi, count in self._groups:  # type: ignore[attr-defined]
            stretch = math.sqrt(c - d * math.cos(beta_rad + phi)) - l0
            total += count * stretch * stretch
        return 0.5 * self.stiffness_n_per_m * total - self._energy_at_zero_j

    # -- working space and inverse -------------------------------------------------------

    def deflection_limits_rad(self) -> tuple[float, float]:
        """(β_min, β_max) of the working space: no spring beyond its extension limit, and
        K_eq > 0 all the way from rest (a strongly pre-tensioned offset element softens)."""
        return self._limits

    @cached_property
    def _limits(self) -> tuple[float, float]:
        r1, r2 = self.inner_radius_m, self.outer_radius_m
        l_max = self.rest_length_m + self.max_extension_m
        cos_a = (r1 * r1 + r2 * r2 - l_max * l_max) / (2.0 * r1 * r2)
        if cos_a >= 1.0:
            raise ConfigError("spring: the pre-tension already exceeds the extension limit")
        a_max = math.acos(max(cos_a, -1.0))
        lo = max(-a_max - p for p in self.offsets_rad)
        hi = min(a_max - p for p in self.offsets_rad)
        if lo >= 0.0 or hi <= 0.0:
            raise ConfigError("spring: at rest a spring is already beyond its extension limit")
        zero = self.zero_offset_rad
        if self.stiffness_nm_per_rad(zero) <= 0.0:
            raise ConfigError("spring: K_eq <= 0 at rest; the element is unstable")
        return self._stiff_until(lo + zero), self._stiff_until(hi + zero)

    def _stiff_until(self, end: float) -> float:
        """The deflection short of `end` where K_eq first stops being positive."""
        beta = np.linspace(self.zero_offset_rad, end, _INVERSE_TABLE_POINTS)
        soft = np.flatnonzero(self.stiffness_nm_per_rad(beta) <= 0.0)
        return float(beta[soft[0] - 1]) if soft.size else end

    def in_working_space(self, beta_rad: ArrayLike) -> NDArray[np.bool_]:
        lo, hi = self.deflection_limits_rad()
        b = np.asarray(beta_rad, dtype=float)
        return (b >= lo) & (b <= hi)

    def torque_limits_nm(self) -> tuple[float, float]:
        """The torque range of the working space: the inverse table's ends, so exactly what
        `deflection_rad` accepts."""
        _, taus = self._inverse_table()
        return float(taus[0]), float(taus[-1])

    def deflection_rad(self, torque_nm: ArrayLike) -> NDArray[np.float64]:
        """β(τ), the inverse of τ_e on the working space (where it is monotonic)."""
        tau = np.asarray(torque_nm, dtype=float)
        betas, taus = self._inverse_table()
        slack = 1e-9 * (taus[-1] - taus[0])  # rounding at the ends is not out of range
        if np.any(tau < taus[0] - slack) or np.any(tau > taus[-1] + slack):
            raise ValueError(f"torque outside the element's range "
                             f"[{taus[0]:.3f}, {taus[-1]:.3f}] N·m")
        beta = np.interp(np.clip(tau, taus[0], taus[-1]), taus, betas)
        for _ in range(2):  # Newton polish of the table's linear interpolation
            beta = beta - (self.torque_nm(beta) - tau) / self.stiffness_nm_per_rad(beta)
        return beta

    def stiffness_at_torque(self, torque_nm: ArrayLike) -> NDArray[np.float64]:
        """K_eq where the element carries torque_nm: K_eq(β(τ))."""
        return self.stiffness_nm_per_rad(self.deflection_rad(torque_nm))

    def _inverse_table(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        return self._table

    @cached_property
    def _table(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        lo, hi = self.deflection_limits_rad()
        betas = np.linspace(lo, hi, _INVERSE_TABLE_POINTS)
        return betas, self.torque_nm(betas)


@lru_cache(maxsize=32)
def _interned(model: SpringModel) -> SpringModel:
    """The first of the equal models seen lately (a fit that makes thousands keeps a few)."""
    return model

