"""Shared fixtures: where the real data lives, and a skip when it is absent."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("MCAPTOOLS_DATA", REPO.parent / "shared" / "data"))
SAMPLE_LOGS = REPO / "sample_logs"


def shared_data(*parts: str) -> Path:
    """Path under ../shared/data; skips the test (with the reason) when it is absent."""
    path = SHARED_DATA.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"real data not found at {path} (set MCAPTOOLS_DATA or add ../shared/data)")
    return path
