"""The device watchdog: how long a device has left a request unanswered."""

from __future__ import annotations

import math
import time


class Watchdog:
    """Counts from the oldest request still unanswered, so that a stall of our own, when
    nothing was asked, does not count against the device."""

    def __init__(self) -> None:
        self._since_s = math.inf

    def asked(self) -> None:
        self._since_s = min(self._since_s, time.perf_counter())

    def answered(self) -> None:
        self._since_s = math.inf

    def silent_for_s(self, now_s: float) -> float:
        return max(0.0, now_s - self._since_s)
