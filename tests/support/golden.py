"""Golden files: what a test got, against what a reviewed run wrote to tests/golden/.

A golden test calls `check_golden(name, got, compare)`. `compare(got, want)` lists the
differences that matter, with the test's tolerances (an empty list passes): never an exact
comparison of floats that another CPU may round differently in the last bit.

To regenerate after an intended change (CONTRIBUTING.md):

    MCAPTOOLS_UPDATE_GOLDEN=1 pytest tests/...    # writes every golden file it reaches, and FAILS
    git diff tests/golden                         # review what changed, and why
    pytest tests/...                              # passes against the new files

A regenerating run always fails after writing, so no run (CI included) can pass by regenerating.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

GOLDEN_DIR = Path(__file__).resolve().parents[1] / "golden"
UPDATE_ENV = "MCAPTOOLS_UPDATE_GOLDEN"
MAX_LINES = 30
"""Differences shown in a failure before the rest are counted."""

Compare = Callable[[Any, Any], list[str]]


def dumps(value: Any) -> str:
    """JSON with one line per innermost list of numbers, so a change reads as a diff of the
    rows it touches."""
    text = json.dumps(value, indent=1, sort_keys=True)
    text = re.sub(r"\[\s+([-\d.e,\s]+?)\s+\]", lambda m: "[" + " ".join(m[1].split()) + "]", text)
    return text + "\n"


def check_golden(name: str, got: Any, compare: Compare) -> None:
    """Compare `got` with tests/golden/`name`; with MCAPTOOLS_UPDATE_GOLDEN set, write it
    there instead and fail."""
    path = GOLDEN_DIR / name
    if regenerating():
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(dumps(got))
        shown = path.relative_to(GOLDEN_DIR.parent.parent)
        pytest.fail(
            f"{UPDATE_ENV} is set: wrote {shown}; review `git diff {shown}`, then rerun "
            f"without {UPDATE_ENV}"
        )
    compare_with_golden(name, got, compare)


def compare_with_golden(name: str, got: Any, compare: Compare) -> None:
    """Fail, listing the differences, unless `got` matches tests/golden/`name` (never writes)."""
    path = GOLDEN_DIR / name
    if not path.exists():
        pytest.fail(f"no golden file {path}; make it with {UPDATE_ENV}=1 and review it")
    want = json.loads(path.read_text())
    problems = compare(json.loads(json.dumps(got)), want)
    if problems:
        shown = problems[:MAX_LINES]
        if len(problems) > MAX_LINES:
            shown.append(f"... and {len(problems) - MAX_LINES} more")
        pytest.fail(f"{name} differs from what the test got:\n" + "\n".join(shown))


def regenerating() -> bool:
    """Whether this run rewrites the golden files (MCAPTOOLS_UPDATE_GOLDEN set)."""
    return bool(os.environ.get(UPDATE_ENV))


def equal(got: Any, want: Any, where: str = "") -> list[str]:
    """Differences between two JSON values, compared exactly (ints, strings, structure)."""
    if isinstance(got, dict) and isinstance(want, dict):
        out = [f"{where}/{k}: missing" for k in sorted(set(want) - set(got))]
        out += [f"{where}/{k}: not in the golden file" for k in sorted(set(got) - set(want))]
        for k in sorted(set(got) & set(want)):
            out += equal(got[k], want[k], f"{where}/{k}")
        return out
    if isinstance(got, list) and isinstance(want, list):
        if len(got) != len(want):
            return [f"{where}: {len(got)} items, golden {len(want)}"]
        return [
            d
            for i, (g, w) in enumerate(zip(got, want, strict=True))
            for d in equal(g, w, f"{where}[{i}]")
        ]
    return [] if got == want else [f"{where}: {got!r}, golden {want!r}"]
