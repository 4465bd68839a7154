"""The real detector through the commands: `mcaptools detect` on photos, and `ped-annotate`
on a converted KITTI object log (the sample logs' golden outputs: test_pipeline_golden.py)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from typer.testing import CliRunner

from mcaptools.cli import app
from mcaptools.detect.loader import calibration_for
from mcaptools.eval.matching import match_frame
from mcaptools.io.read import LogReader, RawMessage
from mcaptools.pipeline import PipelineConfig, annotate_log
from mcaptools.types import CameraFrame
from tests.conftest import SAMPLE_LOGS, shared_data
from tests.support.digest import boxes_messages

runner = CliRunner(env={"COLUMNS": "200"})


def test_detect_command_prints_json_boxes_for_photos() -> None:
    bus = shared_data("photos", "bus.jpg")
    horses = shared_data("photos", "horses.jpg")
    result = runner.invoke(app, ["detect", str(bus), str(horses), "--tile", "none", "--json"])
    assert result.exit_code == 0, result.output
    found = json.loads(result.output)
    assert list(found) == [str(bus), str(horses)]
    assert len(found[str(bus)]) == 2, "the original graph finds two people in bus.jpg"
    assert found[str(horses)] == []
    for box in found[str(bus)]:
        x0, y0, x1, y1 = box["box"]
        assert 0 <= x0 < x1 <= 810 and 0 <= y0 < y1 <= 1080 and box["score"] >= 0.3


def detect_json(image: Path, *args: str) -> list[dict[str, Any]]:
    result = runner.invoke(app, ["detect", str(image), "--json", *args])
    assert result.exit_code == 0, result.output
    boxes: list[dict[str, Any]] = json.loads(result.output)[str(image)]
    return sorted(boxes, key=lambda b: b["box"])


def test_detect_keeps_the_boxes_at_min_score_and_calibrates_their_scores(tmp_path: Path) -> None:
    """The day sample's last frame, where the bundled detector finds five boxes (raw scores
    0.32-0.93): --min-score 0.5 keeps those at or above it, and the scores printed without
    --score-calibration none are the raw ones through the bundled calibration."""
    reader = LogReader(SAMPLE_LOGS / "day_foxglove.mcap")
    reader.survey()
    frames = [reader.decode(m) for m in reader.stream() if isinstance(m, RawMessage)]
    last = [f for f in frames if isinstance(f, CameraFrame)][-1]
    image = tmp_path / "frame.png"
    cv2.imwrite(str(image), cv2.cvtColor(last.rgb, cv2.COLOR_RGB2BGR))
    raw = detect_json(image, "--score-calibration", "none")
    want = [b for b in raw if b["score"] >= 0.5]
    assert 0 < len(want) < len(raw)
    assert detect_json(image, "--score-calibration", "none", "--min-score", "0.5") == want
    calibrated = detect_json(image)
    assert [b["box"] for b in calibrated] == [b["box"] for b in raw]
    bundled = calibration_for("ssdlite", "auto")
    assert bundled is not None
    np.testing.assert_allclose(
        [b["score"] for b in calibrated],
        bundled.apply(np.array([b["score"] for b in raw])),
        atol=2e-4,  # both printed to 4 decimals
    )


def test_detect_command_refuses_a_missing_image(tmp_path: Path) -> None:
    result = runner.invoke(app, ["detect", str(tmp_path / "nope.png")])
    assert result.exit_code == 2
    assert result.output.strip() == f"error: {tmp_path / 'nope.png'}: no such file"


def test_ped_annotate_finds_the_kitti_pedestrian(tmp_path: Path) -> None:
    from mcaptools.convert.kitti import convert_kitti

    convert_kitti(shared_data("kitti-object"), tmp_path / "kitti.mcap")
    report = annotate_log(tmp_path / "kitti.mcap", tmp_path / "out.mcap", PipelineConfig())
    assert report.frames == 3
    found = boxes_messages(tmp_path / "out.mcap", "/pedestrians/detections")
    truth = boxes_messages(tmp_path / "out.mcap", "/pedestrians/truth")
    first = next(t for t in truth if len(t.boxes))
    detections = next(d for d in found if d.stamp_ns == first.stamp_ns)
    m = match_frame(detections.boxes, first.boxes)
    assert m.tp == 1, (detections.boxes.xyxy, first.boxes.xyxy)
    i = int((m.truth_of >= 0).nonzero()[0][0])
    assert abs(detections.boxes.range_m[i] - 8.41) < 0.5, "range from the LiDAR depth in the box"
