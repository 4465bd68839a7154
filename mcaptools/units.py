"""Units every module shares. Time is integer nanoseconds, as MCAP keeps it."""

from __future__ import annotations

NS_PER_S = 1_000_000_000
NS_PER_MS = 1_000_000
