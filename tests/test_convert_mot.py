"""`convert mot`: a MOTChallenge sequence folder -> a camera-only log with truth and distractors.

A synthetic sequence (written here, a few pixels) pins the mapping exactly: stamps, the
1-based box origin, which gt rows become truth, distractors or nothing. The real MOT17-mini
sequences (../shared/data, skipped when absent) are converted and read back against their
own gt.txt, counted here independently.
"""

from __future__ import annotations

import csv
from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory
from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory
from typer.testing import CliRunner

from mcaptools.cli import app
from mcaptools.convert.mot import (
    CAMERA_FRAME,
    CAMERA_TOPIC,
    DISTRACTOR_CLASSES,
    EPOCH_NS,
    IGNORE_TOPIC,
    TRUTH_TOPIC,
    convert_mot,
    read_detections,
)
from mcaptools.errors import InputError
from mcaptools.eval.mot import evaluate, pair_by_stamp
from mcaptools.io.read import Decoded, LogReader, RawMessage
from mcaptools.types import Boxes, BoxesMessage, BoxSource, CameraFrame

from .conftest import shared_data

W, H = 32, 24
RATE = 25  # 40 ms frames
GT = """\
1,1,3,4,10,12,1,1,1.0
1,2,20,2,5,8,1,1,0.25
1,3,1,1,4,4,0,7,0.5
1,4,10,10,6,6,0,3,1.0
1,5,15,15,2,2,0,1,1.0
2,1,4,4,10,12,1,1,0.9
2,6,2,2,3,3,0,8,1.0
3,2,21,3,5,8,1,1,0.75
9,1,4,4,10,12,1,1,1.0
"""
"""Frame 1: two pedestrians, a static person (distractor), a car and a flag-0 pedestrian
(both left out); frame 2: one pedestrian and a distractor; frame 3: one pedestrian; frame 9
has no image (the folder holds the first frames only)."""


def write_sequence(root: Path, frames: int = 3, gt: str | None = GT, rate: int = RATE) -> Path:
    (root / "img1").mkdir(parents=True)
    for k in range(1, frames + 1):
        ok, jpg = cv2.imencode(".jpg", np.full((H, W, 3), 40 * k, np.uint8))
        assert ok
        (root / "img1" / f"{k:06d}.jpg").write_bytes(jpg.tobytes())
    (root / "seqinfo.ini").write_text(
        f"[Sequence]\nname={root.name}\nimDir=img1\nframeRate={rate}\nseqLength=600\n"
        f"imWidth={W}\nimHeight={H}\nimExt=.jpg\n"
    )
    if gt is not None:
        (root / "gt").mkdir()
        (root / "gt" / "gt.txt").write_text(gt)
    return root


def read_log(path: Path) -> dict[str, list[Decoded]]:
    reader = LogReader(path)
    reader.survey()
    out: dict[str, list[Decoded]] = defaultdict(list)
    for item in reader.stream():
        if isinstance(item, RawMessage):
            channel = reader.channel(item.channel_id)
            decoded = reader.decode(item)
            assert channel is not None and decoded is not None, "every message decodes"
            out[channel.topic].append(decoded)
    return out


def boxes_of(messages: list[Decoded]) -> list[Boxes]:
    assert all(isinstance(m, BoxesMessage) for m in messages)
    return [m.boxes for m in messages if isinstance(m, BoxesMessage)]


@pytest.mark.parametrize("encoding", ["foxglove", "ros2"])
def test_synthetic_sequence_maps_exactly(tmp_path: Path, encoding: str) -> None:
    seq = write_sequence(tmp_path / "MOT17-99-TEST")
    out = tmp_path / "out.mcap"
    summary = convert_mot(seq, out, encoding)
    assert (summary.images, summary.scans, summary.pedestrians) == (3, 0, 4)
    log = read_log(out)
    assert set(log) == {CAMERA_TOPIC, TRUTH_TOPIC, IGNORE_TOPIC}  # no calibration, no LiDAR
    images = log[CAMERA_TOPIC]
    stamps = [m.stamp_ns for m in images if isinstance(m, CameraFrame)]
    assert stamps == [EPOCH_NS, EPOCH_NS + 40_000_000, EPOCH_NS + 80_000_000]
    assert all(isinstance(m, CameraFrame) and m.frame_id == CAMERA_FRAME for m in images)
    truth = [m for m in log[TRUTH_TOPIC] if isinstance(m, BoxesMessage)]
    assert [m.stamp_ns for m in truth] == stamps and [m.log_time_ns for m in truth] == stamps
    first = truth[0].boxes
    assert first.track_id.tolist() == [1, 2]
    # (bb_left, bb_top, w, h) = (3, 4, 10, 12), 1-based -> x 2..12, y 3..15
    assert first.xyxy.tolist() == [[2.0, 3.0, 12.0, 15.0], [19.0, 1.0, 24.0, 9.0]]
    assert first.visibility.tolist() == [1.0, 0.25]
    assert np.all(first.source == BoxSource.TRUTH)
    assert [b.track_id.tolist() for b in boxes_of(log[TRUTH_TOPIC])] == [[1, 2], [1], [2]]
    assert [b.track_id.tolist() for b in boxes_of(log[IGNORE_TOPIC])] == [[3], [6], []]


def test_jpeg_bytes_pass_through(tmp_path: Path) -> None:
    seq = write_sequence(tmp_path / "seq")
    out = tmp_path / "out.mcap"
    convert_mot(seq, out)
    with out.open("rb") as f:
        reader = make_reader(f, decoder_factories=[ProtobufDecoderFactory()])
        payloads = [
            (getattr(schema, "name", None), decoded.format, bytes(decoded.data))
            for schema, _, _, decoded in reader.iter_decoded_messages(topics=[CAMERA_TOPIC])
        ]
    files = [p.read_bytes() for p in sorted((seq / "img1").glob("*.jpg"))]
    assert payloads == [("foxglove.CompressedImage", "jpeg", data) for data in files]


def test_ros2_images_are_compressed_images(tmp_path: Path) -> None:
    seq = write_sequence(tmp_path / "seq", frames=1)
    out = tmp_path / "out.mcap"
    convert_mot(seq, out, "ros2")
    with out.open("rb") as f:
        reader = make_reader(f, decoder_factories=[Ros2DecoderFactory()])
        (schema, _, _, msg), *_ = reader.iter_decoded_messages(topics=[CAMERA_TOPIC])
    assert (
        getattr(schema, "name", None) == "sensor_msgs/msg/CompressedImage" and msg.format == "jpeg"
    )
    assert bytes(msg.data) == (seq / "img1" / "000001.jpg").read_bytes()


def test_without_gt_only_images(tmp_path: Path) -> None:
    seq = write_sequence(tmp_path / "seq", gt=None)
    out = tmp_path / "out.mcap"
    summary = convert_mot(seq, out)
    assert summary.topics == (CAMERA_TOPIC,) and summary.pedestrians == 0
    assert set(read_log(out)) == {CAMERA_TOPIC}


def test_parent_of_sequences_is_refused_with_their_names(tmp_path: Path) -> None:
    write_sequence(tmp_path / "MOT17-01")
    write_sequence(tmp_path / "MOT17-02")
    with pytest.raises(InputError, match=r"2 MOTChallenge sequences \(MOT17-01, MOT17-02\)"):
        convert_mot(tmp_path, tmp_path / "out.mcap")
    result = CliRunner().invoke(app, ["convert", "mot", str(tmp_path), str(tmp_path / "o.mcap")])
    assert result.exit_code == 2 and "MOT17-01" in result.output
    assert not (tmp_path / "o.mcap").exists()


def test_cli_converts_one_sequence(tmp_path: Path) -> None:
    seq = write_sequence(tmp_path / "seq")
    result = CliRunner().invoke(app, ["convert", "mot", str(seq), str(tmp_path / "o.mcap")])
    assert result.exit_code == 0, result.output
    assert "3 images" in result.output and "4 pedestrian boxes" in result.output


def test_bad_inputs_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"no seqinfo\.ini"):
        convert_mot(tmp_path, tmp_path / "out.mcap")
    seq = write_sequence(tmp_path / "seq", gt="1,1,3,4,10\n")
    with pytest.raises(
        InputError, match=r"gt\.txt:1: not a MOTChallenge gt\.txt .* line \(5 columns\)"
    ):
        convert_mot(seq, tmp_path / "out.mcap")
    other = write_sequence(tmp_path / "other")
    _, jpg = cv2.imencode(".jpg", np.zeros((H + 1, W, 3), np.uint8))
    (other / "img1" / "000002.jpg").write_bytes(jpg.tobytes())
    with pytest.raises(InputError, match=r"000002.jpg: 32x25, but .*seqinfo.ini says 32x24"):
        convert_mot(other, tmp_path / "out.mcap")
    broken = write_sequence(tmp_path / "broken")
    (broken / "seqinfo.ini").write_text("[Sequence]\nname=x\nimWidth=3\n")
    with pytest.raises(InputError, match="frameRate"):
        convert_mot(broken, tmp_path / "out.mcap")


def test_read_detections(tmp_path: Path) -> None:
    path = tmp_path / "det.txt"
    path.write_text("1,-1,11,21,5,10,0.9\n1,-1,1,1,2,2,0.2,-1,-1,-1\n3,-1,5,5,5,5,1.5\n")
    dets = read_detections(path)
    assert sorted(dets) == [1, 3]
    assert dets[1].xyxy.tolist() == [[10.0, 20.0, 15.0, 30.0], [0.0, 0.0, 2.0, 2.0]]
    assert dets[1].score.tolist() == [0.9, 0.2]


def gt_rows(path: Path) -> list[list[float]]:
    with path.open() as f:
        return [[float(v) for v in row] for row in csv.reader(f) if row]


@pytest.mark.parametrize(
    "name",
    ["MOT17-02-FRCNN", "MOT17-04-FRCNN", "MOT17-05-FRCNN", "MOT17-10-FRCNN", "MOT17-11-FRCNN"],
)
def test_real_sequence_against_its_gt(tmp_path: Path, name: str) -> None:
    seq = shared_data("mot17-mini", name)
    out = tmp_path / f"{name}.mcap"
    summary = convert_mot(seq, out)
    rows = gt_rows(seq / "gt" / "gt.txt")
    pedestrians = [r for r in rows if r[7] == 1 and r[6] == 1]
    distractors = [r for r in rows if r[7] in DISTRACTOR_CLASSES]
    n_images = len(list((seq / "img1").glob("*.jpg")))
    assert summary.images == n_images and summary.pedestrians == len(pedestrians)
    log = read_log(out)
    assert len(log[CAMERA_TOPIC]) == n_images == len(log[TRUTH_TOPIC])
    truth = boxes_of(log[TRUTH_TOPIC])
    ignore = boxes_of(log[IGNORE_TOPIC])
    assert sum(map(len, ignore)) == len(distractors)
    ids = {int(i) for b in truth for i in b.track_id}
    assert ids == {int(r[1]) for r in pedestrians}
    # The truth and the distractors as tracks: every distractor's track is removed,
    # the rest is perfect.
    stamps = [m.stamp_ns for m in log[TRUTH_TOPIC] if isinstance(m, BoxesMessage)]
    everything = {
        s: Boxes.concat([t, d]).with_columns(track_id=np.arange(1, len(t) + len(d) + 1))
        for s, t, d in zip(stamps, truth, ignore, strict=True)
    }
    frames = pair_by_stamp(dict(zip(stamps, truth, strict=True)), everything,
                           dict(zip(stamps, ignore, strict=True)))  # fmt: skip
    m = evaluate(frames)
    assert m.removed_on_distractors == len(distractors)
    assert (m.clear.fp, m.clear.fn, m.clear.tp) == (0, 0, len(pedestrians))
