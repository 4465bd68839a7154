"""Statistics that must not grow with the log (mcaptools/stats.py): the sync skews."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from mcaptools.stats import MAX_SKEW_BINS, SkewStats
from mcaptools.units import NS_PER_MS


@settings(max_examples=60, deadline=None)
@given(skews=st.lists(st.integers(-(10**9), 10**9), min_size=1, max_size=300))
def test_skew_stats_give_the_median_and_worst_in_bounded_memory(skews: list[int]) -> None:
    stats = SkewStats()
    for s in skews:
        stats.add(s)
    sizes = sorted(abs(s) for s in skews)
    assert stats.count == len(skews)
    assert (stats.min_ns, stats.max_ns, stats.worst_ns) == (min(skews), max(skews), sizes[-1])
    assert stats.median_ns is not None
    assert abs(stats.median_ns - sizes[len(sizes) // 2]) < stats.bin_ns
    assert stats.bins <= MAX_SKEW_BINS


def test_skew_stats_stay_bounded_over_a_long_log() -> None:
    stats = SkewStats()
    rng = np.random.default_rng(0)
    values = rng.integers(-50 * NS_PER_MS, 50 * NS_PER_MS, 100_000)
    for v in values:
        stats.add(int(v))
    assert stats.bins <= MAX_SKEW_BINS
    exact = np.sort(np.abs(values))[len(values) // 2]
    assert stats.median_ns is not None and abs(stats.median_ns - exact) < stats.bin_ns
    assert stats.bin_ns < 100_000, "still finer than the 0.1 ms the report prints"
