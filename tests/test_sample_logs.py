"""The committed sample logs: `mcaptools simulate` still makes them (the same content on any
machine, the same bytes twice on one), and ped-annotate's depth output on them matches golden
JSON (a change in the output shows up as a diff of that file; tests/support/golden.py says how to
regenerate it).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from mcaptools.pipeline import PipelineConfig, annotate_log
from mcaptools.sim import SimConfig, write_simulated_log
from tests.conftest import SAMPLE_LOGS
from tests.support.digest import compare_image_moments, image_moments
from tests.support.golden import check_golden, equal
from tests.support.logcontent import content_differences

SAMPLE_FRAMES = 16
"""Frames of each sample log: 1.6 s of driving at 10 Hz, as many as keep both logs within
MAX_SAMPLES_BYTES with the simulator's default camera (KITTI's 1242x375, JPEG) and LiDAR."""
# How each committed sample log was made (the README gives the same commands).
SAMPLES = {
    "day_foxglove.mcap": SimConfig(
        seed=1, frames=SAMPLE_FRAMES, lighting="day", encoding="foxglove"
    ),
    "night_ros2.mcap": SimConfig(seed=2, frames=SAMPLE_FRAMES, lighting="night", encoding="ros2"),
}
MAX_SAMPLES_BYTES = 8_000_000
"""Both sample logs together (they are committed, and every clone downloads them)."""
TWICE_FRAMES = 3
"""Frames of the logs simulated twice for the same-bytes check (the whole samples would cost
20 s more and check nothing more)."""


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.parametrize("name", sorted(SAMPLES))
def test_sample_log_regenerates_with_the_same_content(tmp_path: Path, name: str) -> None:
    """The same topics, stamps, counts, truth and metadata exactly; pixels and points within
    tests.support.logcontent.Tolerance (another CPU rounds the simulator's last bits its way)."""
    committed = SAMPLE_LOGS / name
    assert sum((SAMPLE_LOGS / n).stat().st_size for n in SAMPLES) <= MAX_SAMPLES_BYTES
    summary = write_simulated_log(tmp_path / name, SAMPLES[name])
    assert summary.frames == SAMPLE_FRAMES
    differences = content_differences(tmp_path / name, committed)
    assert differences == [], (
        f"mcaptools simulate no longer makes sample_logs/{name}; if the change is intended, "
        "regenerate it (see sample_logs/README.md):\n" + "\n".join(differences)
    )


@pytest.mark.parametrize("name", sorted(SAMPLES))
def test_simulate_gives_the_same_bytes_twice(tmp_path: Path, name: str) -> None:
    config = replace(SAMPLES[name], frames=TWICE_FRAMES)
    write_simulated_log(tmp_path / "a.mcap", config)
    write_simulated_log(tmp_path / "b.mcap", config)
    assert sha256(tmp_path / "a.mcap") == sha256(tmp_path / "b.mcap")


def digest(path: Path) -> dict[str, Any]:
    """Message counts, image moments of the new channels (tests/support/digest.py) and the
    run record's input and config."""
    out = image_moments(path)
    with path.open("rb") as f:
        meta = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
    run = meta["ped-annotate"]
    out["ped-annotate"] = {"input": run["input"], "config": json.loads(run["config"])}
    return out


def compare_digests(got: dict[str, Any], want: dict[str, Any]) -> list[str]:
    """Image moments within their rounding bounds, the run record exactly."""
    run = equal(got.get("ped-annotate"), want.get("ped-annotate"), "/ped-annotate")
    return compare_image_moments(got, want) + run


@pytest.mark.parametrize("name", sorted(SAMPLES))
def test_annotated_sample_log_matches_golden(tmp_path: Path, name: str) -> None:
    out = tmp_path / "out.mcap"
    report = annotate_log(SAMPLE_LOGS / name, out, PipelineConfig(detector="none"))
    assert report.frames == SAMPLE_FRAMES and not report.partial
    check_golden(f"{Path(name).stem}.json", digest(out), compare_digests)
