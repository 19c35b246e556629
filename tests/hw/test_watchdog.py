"""The device watchdog counts from the oldest request still unanswered, and from nothing else."""

from __future__ import annotations

import time

from rrsea_bench.hw.watchdog import Watchdog


def test_silence_counts_from_the_oldest_unanswered_request_and_ends_with_the_answer() -> None:
    """Bounds from the clock read around each request, so a loaded machine changes nothing.
    Mutant survivor: `max(1.0, now - since)` (a second of silence from the first request)."""
    dog = Watchdog()
    assert dog.silent_for_s(time.perf_counter() + 5.0) == 0.0     # nothing asked: no silence
    before = time.perf_counter()
    dog.asked()
    after = time.perf_counter()
    dog.asked()                                                    # a later request: still the first's
    assert 0.002 <= dog.silent_for_s(after + 0.002) <= 0.002 + (after - before)
    assert dog.silent_for_s(before - 1.0) == 0.0                   # a clock read before the request
    dog.answered()
    assert dog.silent_for_s(time.perf_counter() + 5.0) == 0.0
