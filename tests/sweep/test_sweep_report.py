"""The sweep report's reading of its metrics, on hand-made frames (the sweep itself: test_sweep.py)."""

from __future__ import annotations

import numpy as np

from rrsea_bench.sweep.report import better_sense, pareto_front
from rrsea_bench.types import Limit


def test_a_metric_bounded_only_from_below_is_maximised_on_the_pareto_front() -> None:
    """A bandwidth (`min` only) is better higher, a tracking error (`max` only) lower: the front
    of (error, bandwidth) is the points no other beats with less error *and* more bandwidth.
    Planted: sweep/report.py, the sense always +1 (every metric minimised): the front became the
    points of least bandwidth."""
    limits = {"chirp": {"bandwidth_hz": Limit(min=5.0)}, "sine": {"rms_error_nm": Limit(max=0.3)},
              "steps": {"overshoot_pct": Limit(min=0.0, max=20.0)}}
    assert better_sense(limits, "chirp.bandwidth_hz") == -1.0
    assert better_sense(limits, "sine.rms_error_nm") == 1.0
    assert better_sense(limits, "steps.overshoot_pct") == 1.0     # a band: its bound above rules
    assert better_sense(limits, "steps.rise_time_s") == 1.0       # no limit: less is better
    error = np.array([0.10, 0.20, 0.30, 0.15, 0.30])
    bandwidth = np.array([4.0, 9.0, 12.0, 3.0, 8.0])
    front = pareto_front(error, bandwidth, better_sense(limits, "sine.rms_error_nm"),
                         better_sense(limits, "chirp.bandwidth_hz"))
    assert sorted(front.tolist()) == [0, 1, 2]   # 3 has more error and less bandwidth than 0; 4 than 1
