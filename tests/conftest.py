"""Shared fixtures: where the real data lives, a skip when it is absent, and `--code-path`."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("MCAPTOOLS_DATA", REPO.parent / "shared" / "data"))
SAMPLE_LOGS = REPO / "sample_logs"


CODE_PATHS = {
    "default": "every optimised kernel this machine has",
    "cv2-plain": "OpenCV's optimised (SIMD) paths off: cv2.setUseOptimized(False)",
    "ort-plain": "onnxruntime's graph optimisations off (ORT_DISABLE_ALL): unfused kernels",
}
"""`pytest --code-path NAME`: the kernels the tests run on in this process, so that a golden's
tolerance is shown to hold on another machine's code path (CONTRIBUTING.md). numpy's SIMD
dispatch is limited from outside, by NPY_DISABLE_CPU_FEATURES (`.ci/run`)."""


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--code-path",
        choices=sorted(CODE_PATHS),
        default="default",
        help="kernels to run the tests on: "
        + "; ".join(f"{k}: {v}" for k, v in CODE_PATHS.items()),
    )


def pytest_configure(config: pytest.Config) -> None:
    path = config.getoption("--code-path")
    if path == "cv2-plain":
        import cv2

        cv2.setUseOptimized(False)
    elif path == "ort-plain":
        from mcaptools.detect import runtime

        runtime.GRAPH_OPTIMIZATION_LEVEL = "ORT_DISABLE_ALL"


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
