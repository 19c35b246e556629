"""The sweep report's reading of its metrics, on hand-made frames (the sweep itself: test_sweep.py)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from rrsea_bench.sweep.report import better_sense, pareto_front, yield_table
from rrsea_bench.sweep.spec import SweepSpec
from rrsea_bench.types import Limit, Outcome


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


def test_the_yield_of_all_protocols_counts_the_samples_that_passed_every_one() -> None:
    """Worked by hand: at k = 1 sample 0 passes both protocols, sample 1 only the step, sample 2
    only the sine: step 2/3, sine 2/3, both 1/3 (not the 3/3 of the samples that passed either).
    At k = 2 one of two samples fails the step: 1/2, sine 2/2, both 1/2. Planted: `.all()` ->
    `.any()` in the every-protocol column passed the suite before this test."""
    spec = SweepSpec(name="s", source="s.toml", protocols=("step", "sine_tracking"), config="high",
                     controller=None, grid={"k": (1, 2)}, samples=3, seed=0, random={}, pareto=None)
    P, F = Outcome.PASS, Outcome.FAIL
    rows = [(1, 0, "step", P), (1, 0, "sine_tracking", P), (1, 1, "step", P), (1, 1, "sine_tracking", F),
            (1, 2, "step", F), (1, 2, "sine_tracking", P),
            (2, 0, "step", P), (2, 0, "sine_tracking", P), (2, 1, "step", F), (2, 1, "sine_tracking", P)]
    frame = pd.DataFrame(rows, columns=["k", "point", "protocol", "outcome"])
    table = yield_table(frame, spec)
    assert table.loc[1].to_dict() == pytest.approx({"step": 2 / 3, "sine_tracking": 2 / 3,
                                                    "all protocols": 1 / 3})
    assert table.loc[2].to_dict() == pytest.approx({"step": 0.5, "sine_tracking": 1.0, "all protocols": 0.5})
