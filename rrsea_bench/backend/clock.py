"""Clocks for the control loop: the loop asks to sleep until a deadline.

A simulated backend supplies a clock whose sleep advances the plant; hardware uses
RealTimeClock, which sleeps, then spins to the deadline.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod


class Clock(ABC):
    """Seconds since the clock started."""

    @abstractmethod
    def now(self) -> float: ...

    @abstractmethod
    def sleep_until(self, t_s: float) -> None: ...


class RealTimeClock(Clock):
    """Monotonic wall time; sleeps coarsely, then spins the last `spin_s` to the deadline."""

    def __init__(self, spin_s: float = 200e-6) -> None:
        # time.sleep overshoots by ~90 µs (p99 ~140 µs) on a loaded Linux box: spin the rest.
        self._t0 = time.perf_counter()
        self._spin_s = spin_s

    def now(self) -> float:
        return time.perf_counter() - self._t0

    def sleep_until(self, t_s: float) -> None:
        remaining = t_s - self.now()
        if remaining > self._spin_s:
            time.sleep(remaining - self._spin_s)
        while self.now() < t_s:
            pass
