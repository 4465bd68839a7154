"""The real detector through the commands: `mcaptools detect` on photos, and `ped-annotate`
on a converted KITTI object log and on the day sample log (golden detections)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from mcaptools.cli import app
from mcaptools.eval.matching import match_frame
from mcaptools.io.read import LogReader, RawMessage
from mcaptools.pipeline import PipelineConfig, annotate_log
from mcaptools.types import BoxesMessage
from tests.conftest import SAMPLE_LOGS, shared_data

runner = CliRunner(env={"COLUMNS": "200"})
GOLDEN = Path(__file__).parent / "golden" / "sample_boxes.json"
BOX_TOLERANCE_PX = 1.0
SCORE_TOLERANCE = 0.01


def boxes_of(path: Path, suffix: str) -> list[BoxesMessage]:
    reader = LogReader(path)
    reader.survey()
    out = []
    for item in reader.stream():
        if isinstance(item, RawMessage):
            channel = reader.channel(item.channel_id)
            if channel is not None and channel.topic.endswith(suffix):
                decoded = reader.decode(item)
                assert isinstance(decoded, BoxesMessage)
                out.append(decoded)
    return out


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


def test_detect_command_refuses_a_missing_image(tmp_path: Path) -> None:
    result = runner.invoke(app, ["detect", str(tmp_path / "nope.png")])
    assert result.exit_code == 2
    assert result.output.strip() == f"error: {tmp_path / 'nope.png'}: no such file"


def test_ped_annotate_finds_the_kitti_pedestrian(tmp_path: Path) -> None:
    from mcaptools.convert.kitti import convert_kitti

    convert_kitti(shared_data("kitti-object"), tmp_path / "kitti.mcap")
    report = annotate_log(tmp_path / "kitti.mcap", tmp_path / "out.mcap", PipelineConfig())
    assert report.frames == 3
    found = boxes_of(tmp_path / "out.mcap", "/pedestrians/detections")
    truth = boxes_of(tmp_path / "out.mcap", "/pedestrians/truth")
    first = next(t for t in truth if len(t.boxes))
    detections = next(d for d in found if d.stamp_ns == first.stamp_ns)
    m = match_frame(detections.boxes, first.boxes)
    assert m.tp == 1, (detections.boxes.xyxy, first.boxes.xyxy)
    i = int((m.truth_of >= 0).nonzero()[0][0])
    assert abs(detections.boxes.range_m[i] - 8.41) < 0.5, "range from the LiDAR depth in the box"


def digest(messages: list[BoxesMessage]) -> list[dict[str, Any]]:
    """Per message: its stamp and each box as [x_min, y_min, x_max, y_max, score, source,
    track_id]."""
    return [
        {
            "stamp_ns": m.stamp_ns,
            "boxes": [
                [round(float(v), 2) for v in m.boxes.xyxy[i]]
                + [
                    round(float(m.boxes.score[i]), 4),
                    int(m.boxes.source[i]),
                    int(m.boxes.track_id[i]),
                ]
                for i in range(len(m.boxes))
            ],
        }
        for m in messages
    ]


@pytest.mark.parametrize("name", ["day_foxglove", "night_ros2"])
def test_sample_log_detections_and_tracks_match_golden(tmp_path: Path, name: str) -> None:
    """Detections and tracks (ids, boxes, scores, sources) on a sample log, within 1 px and
    0.01 of the golden file (regenerate with MCAPTOOLS_UPDATE_GOLDEN=1 after an intended
    change and review the diff)."""
    annotate_log(SAMPLE_LOGS / f"{name}.mcap", tmp_path / "out.mcap", PipelineConfig())
    got = {
        channel: digest(boxes_of(tmp_path / "out.mcap", f"/pedestrians/{channel}"))
        for channel in ("detections", "tracks")
    }
    golden = GOLDEN.parent / f"{name}_boxes.json"
    if os.environ.get("MCAPTOOLS_UPDATE_GOLDEN"):
        golden.write_text(json.dumps(got, indent=1) + "\n")
    want = json.loads(golden.read_text())
    for channel in ("detections", "tracks"):
        assert [g["stamp_ns"] for g in got[channel]] == [w["stamp_ns"] for w in want[channel]]
        for g, w in zip(got[channel], want[channel], strict=True):
            assert len(g["boxes"]) == len(w["boxes"]), (channel, g["stamp_ns"])
            for a, b in zip(sorted(g["boxes"]), sorted(w["boxes"]), strict=True):
                assert (
                    max(abs(x - y) for x, y in zip(a[:4], b[:4], strict=True)) <= BOX_TOLERANCE_PX
                )
                assert abs(a[4] - b[4]) <= SCORE_TOLERANCE and a[5:] == b[5:]
