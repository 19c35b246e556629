"""The controllers' velocity estimate: a derivative that rolls off above its cut-off."""

from __future__ import annotations

import math


def differentiator_coefficients(cutoff_hz: float, dt_s: float) -> tuple[float, float]:
    """(a, b) of ω_c·s/(s + ω_c) by backward Euler: v_k = a·v_{k-1} + b·(x_k - x_{k-1}), i.e.
    b·(z - 1)/(z - a). The controller runs it and the linearised loop (design/linear.py) models it."""
    wc_dt = 2.0 * math.pi * cutoff_hz * dt_s
    return 1.0 / (1.0 + wc_dt), wc_dt / (1.0 + wc_dt) / dt_s


class Differentiator:
    """ω_c·s/(s + ω_c), backward Euler: a derivative that rolls off above ω_c."""

    def __init__(self, cutoff_hz: float, dt_s: float) -> None:
        self._a, self._b = differentiator_coefficients(cutoff_hz, dt_s)
        self._x = math.nan
        self.value = 0.0

    def restart(self, x: float, value: float) -> None:
        """Forget the history: after a gap of unknown length, x - x_prev means nothing."""
        self._x, self.value = x, value

    def update(self, x: float) -> float:
        if self._x != self._x:  # first sample: no history, no derivative
            self._x = x
        self.value = self._a * self.value + self._b * (x - self._x)
        self._x = x
        return self.value
