"""Run statistics kept in memory that does not grow with the log's length."""

from __future__ import annotations

from dataclasses import dataclass, field

SKEW_BIN_NS = 10_000
"""Width of a skew histogram bin at first (0.01 ms; the report prints 0.1 ms)."""
MAX_SKEW_BINS = 1024
"""Most bins held; past that the bins are merged in pairs (twice as wide)."""


@dataclass
class SkewStats:
    """The camera-LiDAR skews (scan stamp - camera stamp) of a camera's pairs, in bounded memory.

    Count, least and greatest skew are exact; the median of |skew| comes from a histogram of
    |skew| (at most `MAX_SKEW_BINS` bins, each `bin_ns` wide): the mean of the values in the bin
    that holds it, so it is exact when they are all equal and off by less than `bin_ns` else.
    """

    count: int = 0
    min_ns: int | None = None
    max_ns: int | None = None
    bin_ns: int = SKEW_BIN_NS
    _bins: dict[int, list[int]] = field(default_factory=dict, repr=False)
    """bin index -> [values, sum of their |skew|]."""

    def add(self, skew_ns: int) -> None:
        self.count += 1
        self.min_ns = skew_ns if self.min_ns is None else min(self.min_ns, skew_ns)
        self.max_ns = skew_ns if self.max_ns is None else max(self.max_ns, skew_ns)
        size = abs(skew_ns)
        entry = self._bins.setdefault(size // self.bin_ns, [0, 0])
        entry[0] += 1
        entry[1] += size
        if len(self._bins) > MAX_SKEW_BINS:
            self._coarsen()

    def _coarsen(self) -> None:
        merged: dict[int, list[int]] = {}
        for index, (n, total) in self._bins.items():
            entry = merged.setdefault(index // 2, [0, 0])
            entry[0] += n
            entry[1] += total
        self._bins = merged
        self.bin_ns *= 2

    @property
    def bins(self) -> int:
        """Histogram bins held (at most `MAX_SKEW_BINS`)."""
        return len(self._bins)

    @property
    def worst_ns(self) -> int | None:
        """The greatest |skew|, exact; None without pairs."""
        if self.min_ns is None or self.max_ns is None:
            return None
        return max(abs(self.min_ns), abs(self.max_ns))

    @property
    def median_ns(self) -> float | None:
        """The median |skew| (the value of rank count // 2, as `sorted(...)[count // 2]`);
        None without pairs."""
        if self.count == 0:
            return None
        rank = self.count // 2
        for index in sorted(self._bins):
            n, total = self._bins[index]
            if rank < n:
                return total / n
            rank -= n
        raise AssertionError("unreachable: the bins hold `count` values")
