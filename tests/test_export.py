"""`mcaptools export`: boxes channels as MOTChallenge txt and COCO json, read back by the
formats' own conventions.

MOT: `convert mot` of a synthetic sequence, exported again, gives back the gt rows that the
converter keeps (class 1, flag 1) column for column: frame numbers from 1, 1-based pixels.
COCO: the json's fields checked against the COCO conventions (bbox [x, y, w, h] from 0,
area = w * h, unique ids, every annotation's image present). Tracks of a ped-annotate run
(tests.support.doubles.BlobDetector) are exported and compared with the channel read directly.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from mcaptools.cli import app
from mcaptools.convert.mot import CAMERA_TOPIC, convert_mot
from mcaptools.errors import InputError
from mcaptools.export import export_log
from mcaptools.io.read import LogReader, RawMessage
from mcaptools.pipeline import PipelineConfig, annotate_log
from mcaptools.types import BoxesMessage, ImageHeader
from tests.support.doubles import BlobDetector
from tests.support.logs import H as LOG_H
from tests.support.logs import W as LOG_W
from tests.support.logs import write_log
from tests.test_convert_mot import GT, H, W, write_sequence

runner = CliRunner(env={"COLUMNS": "200"})
FRAMES = 3
BLOB = (20, 18, 30, 40)
FRACTIONAL_GT = GT + "2,7,5.5,6.5,7.25,3.75,1,1,1.0\n"
"""The test sequence's gt plus a pedestrian with fractional pixels (exact in float32)."""


def kept_gt_rows(gt: str, frames: int) -> list[list[str]]:
    """The first six columns of the gt rows `convert mot` keeps as truth: class 1, flag 1,
    frames that have an image."""
    rows = [line.split(",") for line in gt.splitlines() if line.strip()]
    return sorted(r[:6] for r in rows if r[7] == "1" and r[6] != "0" and 1 <= int(r[0]) <= frames)


def converted(tmp_path: Path, gt: str = FRACTIONAL_GT, encoding: str = "foxglove") -> Path:
    seq = write_sequence(tmp_path / "MOT17-98", frames=FRAMES, gt=gt)
    out = tmp_path / "mot.mcap"
    convert_mot(seq, out, encoding)
    return out


def read_mot(path: Path) -> list[list[str]]:
    return [line.split(",") for line in path.read_text().splitlines()]


@pytest.mark.parametrize("encoding", ["foxglove", "ros2"])
def test_truth_to_mot_gives_back_the_gt_rows(tmp_path: Path, encoding: str) -> None:
    log = converted(tmp_path, encoding=encoding)
    out = tmp_path / "gt.txt"
    result = runner.invoke(
        app, ["export", str(log), "--format", "mot", "--channel", "truth", "--output", str(out)]
    )
    assert result.exit_code == 0, result.output
    rows = read_mot(out)
    assert all(len(r) == 10 and r[6:] == ["1", "-1", "-1", "-1"] for r in rows)
    assert sorted(r[:6] for r in rows) == kept_gt_rows(FRACTIONAL_GT, FRAMES)
    assert [int(r[0]) for r in rows] == sorted(int(r[0]) for r in rows), "frame order"


coordinate = st.integers(1, 60).map(lambda v: v / 4)  # quarter pixels: exact in float32


@settings(
    max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    st.lists(
        st.tuples(st.integers(1, FRAMES), coordinate, coordinate, coordinate, coordinate),
        min_size=1,
        max_size=8,
    )
)
def test_any_gt_round_trips(tmp_path_factory: pytest.TempPathFactory, rows: list[Any]) -> None:
    def num(v: float) -> str:
        return f"{v:g}"

    gt = "".join(
        f"{k},{i},{num(x)},{num(y)},{num(w)},{num(h)},1,1,1\n"
        for i, (k, x, y, w, h) in enumerate(rows, start=1)
    )
    tmp = tmp_path_factory.mktemp("gt")
    log = converted(tmp, gt)
    summary = export_log(log, "mot", "truth", output=tmp / "out.txt")
    assert summary.boxes == len(rows) and summary.frames == FRAMES
    assert sorted(r[:6] for r in read_mot(tmp / "out.txt")) == kept_gt_rows(gt, FRAMES)


def test_truth_to_coco_follows_the_coco_conventions(tmp_path: Path) -> None:
    log = converted(tmp_path)
    out = tmp_path / "gt.json"
    result = runner.invoke(
        app, ["export", str(log), "--format", "coco", "--channel", "truth", "--output", str(out)]
    )
    assert result.exit_code == 0, result.output
    doc = json.loads(out.read_text())
    assert doc["categories"] == [{"id": 1, "name": "person", "supercategory": "person"}]
    images = {im["id"]: im for im in doc["images"]}
    assert len(images) == len(doc["images"]) == FRAMES, "image ids unique"
    assert {(im["width"], im["height"]) for im in images.values()} == {(W, H)}
    assert sorted(im["file_name"] for im in images.values()) == [
        f"camera_front_image/{k:06d}.jpg" for k in range(1, FRAMES + 1)
    ]
    stamps = [im["stamp_ns"] for im in sorted(images.values(), key=lambda im: im["frame"])]
    assert stamps == sorted(stamps) and len(set(stamps)) == FRAMES
    anns = doc["annotations"]
    assert len({a["id"] for a in anns}) == len(anns), "annotation ids unique"
    gt_by_frame = [
        (int(r[0]), int(r[1]), [float(v) for v in r[2:6]]) for r in kept_gt_rows(FRACTIONAL_GT, 3)
    ]
    got = []
    for a in anns:
        assert a["image_id"] in images and a["category_id"] == 1 and a["iscrowd"] == 0
        x, y, w, h = a["bbox"]
        assert a["area"] == pytest.approx(w * h) and w > 0 and h > 0
        assert x >= 0 and y >= 0 and x + w <= W and y + h <= H
        assert "score" not in a, "truth has no score"
        # COCO's origin is the top-left corner of the image, MOT's the top-left pixel (1, 1)
        got.append((images[a["image_id"]]["frame"], a["track_id"], [x + 1, y + 1, w, h]))
    assert sorted(got) == sorted(gt_by_frame)


def channel_of(path: Path, topic: str) -> tuple[list[int], dict[int, BoxesMessage]]:
    """Image stamps of the camera and boxes messages of `topic`, read directly."""
    reader = LogReader(path)
    reader.survey()
    stamps, boxes = [], {}
    for item in reader.stream():
        if isinstance(item, RawMessage):
            info = reader.channel(item.channel_id)
            assert info is not None
            if info.topic == "/camera/front/image":
                header = reader.decode_header(item)
                assert isinstance(header, ImageHeader)
                stamps.append(header.stamp_ns)
            elif info.topic == topic:
                decoded = reader.decode(item)
                assert isinstance(decoded, BoxesMessage)
                boxes[decoded.stamp_ns] = decoded
    return sorted(stamps), boxes


@pytest.fixture(scope="module")
def annotated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("annotated")
    src = write_log(tmp / "in.mcap", frames=6, blob=BLOB)
    annotate_log(src, tmp / "out.mcap", PipelineConfig(), detector=BlobDetector())
    return tmp / "out.mcap"


def test_tracks_of_ped_annotate_export_as_mot_and_coco(annotated: Path, tmp_path: Path) -> None:
    stamps, tracks = channel_of(annotated, "/camera/front/image/pedestrians/tracks")
    want = [
        (k, int(m.boxes.track_id[i]), *(float(v) for v in m.boxes.xyxy[i]), float(m.boxes.score[i]))
        for k, stamp in enumerate(stamps, start=1)
        if (m := tracks.get(stamp)) is not None
        for i in range(len(m.boxes))
    ]
    assert len(want) >= 4 and all(t[1] > 0 for t in want), "the blob is tracked"
    export_log(annotated, "mot", "tracks", output=tmp_path / "t.txt")
    rows = [[float(v) for v in r] for r in read_mot(tmp_path / "t.txt")]
    assert len(rows) == len(want)
    for r, (k, ident, x0, y0, x1, y1, score) in zip(rows, want, strict=True):
        assert (r[0], r[1]) == (k, ident)
        assert r[2:6] == pytest.approx([x0 + 1, y0 + 1, x1 - x0, y1 - y0], abs=0.006)
        assert r[6] == pytest.approx(score, abs=1e-4) and r[7:] == [-1, -1, -1]

    export_log(annotated, "coco", "tracks", output=tmp_path / "t.json")
    doc = json.loads((tmp_path / "t.json").read_text())
    assert len(doc["images"]) == len(stamps)
    assert {(im["width"], im["height"]) for im in doc["images"]} == {(LOG_W, LOG_H)}
    frame_of = {im["id"]: im["frame"] for im in doc["images"]}
    got = [
        (frame_of[a["image_id"]], a["track_id"], a["bbox"], a["score"]) for a in doc["annotations"]
    ]
    assert len(got) == len(want)
    for (k, ident, bbox, score), (wk, wid, x0, y0, x1, y1, wscore) in zip(got, want, strict=True):
        assert (k, ident) == (wk, wid)
        assert bbox == pytest.approx([x0, y0, x1 - x0, y1 - y0], abs=0.006)
        assert score == pytest.approx(wscore, abs=1e-4)


def test_detections_have_no_id_in_mot(annotated: Path, tmp_path: Path) -> None:
    stamps, detections = channel_of(annotated, "/camera/front/image/pedestrians/detections")
    export_log(annotated, "mot", "detections", output=tmp_path / "det.txt")
    rows = read_mot(tmp_path / "det.txt")
    assert len(rows) == sum(len(m.boxes) for m in detections.values()) > 0
    assert {r[1] for r in rows} == {"-1"}
    assert {int(r[0]) for r in rows} <= set(range(1, len(stamps) + 1))


def test_a_missing_channel_is_one_line_naming_the_channels_found(tmp_path: Path) -> None:
    log = converted(tmp_path)
    out = tmp_path / "tracks.txt"
    result = runner.invoke(app, ["export", str(log), "--format", "mot", "--output", str(out)])
    assert result.exit_code == 2
    line = result.output.strip()
    assert "\n" not in line and line.startswith("error: ")
    assert "pedestrians/tracks" in line and f"{CAMERA_TOPIC}/pedestrians/truth" in line
    assert not out.exists() and list(tmp_path.glob(".tracks.txt*")) == []
    with pytest.raises(InputError, match="--camera /camera/back/image"):
        export_log(log, "coco", "truth", cameras=("/camera/back/image",))


def test_several_cameras_give_one_mot_file_each(tmp_path: Path) -> None:
    src = write_log(tmp_path / "in.mcap", frames=3, cameras=("front", "left"), blob=BLOB)
    out = tmp_path / "out.mcap"
    annotate_log(src, out, PipelineConfig(), detector=BlobDetector())
    summary = export_log(out, "mot", "detections")
    folder = tmp_path / "out_detections_mot"
    assert set(summary.paths) == {
        folder / "camera_front_image.txt",
        folder / "camera_left_image.txt",
    }
    for path in summary.paths:
        assert {int(r[0]) for r in read_mot(path)} == {1, 2, 3}, "frames from 1 per camera"
    coco = tmp_path / "left.json"
    result = runner.invoke(
        app,
        [
            *("export", str(out), "--format", "coco", "--channel", "detections"),
            *("--camera", "/camera/left/image", "--output", str(coco)),
        ],
    )
    assert result.exit_code == 0, result.output
    doc = json.loads(coco.read_text())
    assert {im["camera"] for im in doc["images"]} == {"/camera/left/image"}
