"""The holds of a staircase excitation: each level's settled samples, for the characterisation
analyses (torque constant, drag, cogging) that judge a unit by what it does while held."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

SETTLED_FRACTION = 0.5   # of each hold: the last half, once the plate has come to rest


@dataclass(frozen=True)
class Hold:
    """One level of the staircase: its value, the one before it, and its settled rows."""

    index: int
    level: float
    previous: float
    rows: NDArray[np.int64]


def settled_holds(phase: NDArray[np.int64], levels: list[float],
                  fraction: float = SETTLED_FRACTION) -> list[Hold]:
    """Each level's last `fraction` of samples. Phase k + 1 of the log is level k of the staircase
    (the settle phase is level 0's predecessor, 0); a hold with fewer than two samples (a run cut
    short) is left out."""
    holds = []
    previous = 0.0
    for k, level in enumerate(levels):
        rows = np.flatnonzero(phase == k + 1)
        if rows.size >= 2:
            settled = rows[int(rows.size * (1.0 - fraction)):]
            if settled.size >= 2:
                holds.append(Hold(k, float(level), previous, settled))
        previous = float(level)
    return holds
