"""Shared fixtures: where the real data lives, and a skip when it is absent."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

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


@pytest.fixture
def imdecode_calls(monkeypatch: pytest.MonkeyPatch) -> list[bytes]:
    """The bytes of each cv2.imdecode call (it still decodes): for tests that show a damaged
    image is refused before OpenCV sees it."""
    import cv2

    calls: list[bytes] = []
    real = cv2.imdecode

    def spy(buf: Any, flags: int) -> Any:
        calls.append(bytes(buf))
        return real(buf, flags)

    monkeypatch.setattr(cv2, "imdecode", spy)
    return calls
