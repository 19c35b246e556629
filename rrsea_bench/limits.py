"""A pass/fail band on one metric: what a protocol file's [limits] tables hold, what the
verdict applies. Without numpy, so that reading a protocol file does not import the metrics."""

from __future__ import annotations

import math
from dataclasses import dataclass

from rrsea_bench.config import field


@dataclass(frozen=True, kw_only=True)
class Limit:
    """A pass/fail band on one metric; either bound may be absent."""

    min: float | None = field(None)
    max: float | None = field(None)

    def passes(self, value: float) -> bool:
        if not math.isfinite(value):
            return False
        return (self.min is None or value >= self.min) and (self.max is None or value <= self.max)
