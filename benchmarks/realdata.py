"""Where the benchmarks read real data: the folder `MCAPTOOLS_DATA` names, else ../shared/data
beside the checkout (as the tests read it). BENCHMARKS.md, "Data", lists its sets and their
sources."""

from __future__ import annotations

import os
from pathlib import Path

DATA = Path(
    os.environ.get("MCAPTOOLS_DATA", Path(__file__).resolve().parents[2] / "shared" / "data")
)
