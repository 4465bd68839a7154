"""The reader: the survey (first calibrations, transforms) and the log-time ordered stream."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration as PbCalibration
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.writer import CompressionType, IndexType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

from mcaptools.io.read import LogReader, RawAttachment, RawMessage, ReorderConfig
from mcaptools.io.sensorlog import SensorLogWriter
from mcaptools.types import CameraCalibration, Transform
from tests.support.logs import calibration

NEVER = ReorderConfig(window_ns=10**18, max_messages=10**9)
"""A window no log fills: what leaves it early was released by the chunk index."""


def calibration_log(path: Path, use_summary: bool, broken_first: bool = False) -> Path:
    """Calibrations on one topic whose fx grows with each message, plus /tf_static and a
    dynamic /tf frame first seen late in the log."""
    base = calibration()
    with SensorLogWriter(path, "foxglove", use_summary=use_summary, chunk_size=512) as w:
        w.write_transforms("/tf_static", [_tf("base_link", "lidar", 1.0, static=True)], 0)
        for i in range(6):
            K = base.K.copy()
            K[0, 0] = 100.0 + i
            calib = CameraCalibration(base.frame_id, base.width, base.height, K, base.P)
            w.write_calibration("/camera/front/camera_info", calib, i, 10 + i)
            if i == 4:
                w.write_transforms("/tf", [_tf("base_link", "late", 2.0)], 10 + i)
    if broken_first:
        return _with_broken_calibration(path)
    return path


def _tf(parent: str, child: str, x: float, static: bool = False) -> Transform:
    return Transform(parent, child, 0, np.array([x, 0, 0]), np.array([0.0, 0, 0, 1]), static)


def _with_broken_calibration(path: Path) -> Path:
    """A log with an undecodable calibration before a good one on the same topic."""
    out = path.with_suffix(".broken.mcap")
    with out.open("wb") as f:
        w = Writer(f, chunk_size=512, compression=CompressionType.NONE)
        w.start()
        fds = build_file_descriptor_set(PbCalibration).SerializeToString()
        schema = w.register_schema("foxglove.CameraCalibration", "protobuf", fds)
        channel = w.register_channel("/camera/front/camera_info", "protobuf", schema)
        w.add_message(channel, log_time=1, data=b"\xff\xff not protobuf", publish_time=1)
        good = PbCalibration(frame_id="cam", width=4, height=3, K=[7.0, 0, 2, 0, 7, 1, 0, 0, 1])
        for t in (2, 3):
            w.add_message(channel, log_time=t, data=good.SerializeToString(), publish_time=t)
        w.finish()
    return out


def test_survey_takes_the_first_calibration_and_every_transform(tmp_path: Path) -> None:
    surveys = [
        LogReader(calibration_log(tmp_path / f"{s}.mcap", use_summary=s)).survey()
        for s in (True, False)
    ]
    assert [s.indexed for s in surveys] == [True, False]
    for survey in surveys:
        calib = survey.calibrations["/camera/front/camera_info"]
        assert calib.K[0, 0] == 100.0, "the first calibration, not a later one"
        edges = {(t.parent_frame, t.child_frame, t.static) for t in survey.transforms}
        assert edges == {("base_link", "lidar", True), ("base_link", "late", False)}


def test_survey_skips_an_undecodable_first_calibration(tmp_path: Path) -> None:
    survey = LogReader(calibration_log(tmp_path / "in.mcap", True, broken_first=True)).survey()
    assert survey.calibrations["/camera/front/camera_info"].K[0, 0] == 7.0
    assert survey.decode_errors == {"/camera/front/camera_info": 1}


def chunked_log(path: Path, times: list[int], indexed: bool, attachment_at: int | None) -> Path:
    with path.open("wb") as f:
        w = Writer(
            f,
            chunk_size=256,
            compression=CompressionType.ZSTD,
            index_types=IndexType.ALL if indexed else IndexType.NONE,
            use_statistics=indexed,
            use_summary_offsets=indexed,
            repeat_channels=indexed,
            repeat_schemas=indexed,
        )
        w.start()
        channel = w.register_channel("/raw", "", 0)
        for i, t in enumerate(times):
            if i == attachment_at:
                w.add_attachment(0, t, "note.txt", "text/plain", b"x")
            w.add_message(channel, log_time=t, data=i.to_bytes(4, "little") * 16, publish_time=t)
        w.finish()
    return path


def stream_order(path: Path) -> list[object]:
    reader = LogReader(path, NEVER)
    reader.survey()
    return [
        int.from_bytes(item.data[:4], "little") if isinstance(item, RawMessage) else "attachment"
        for item in reader.stream()
        if isinstance(item, (RawMessage, RawAttachment))
    ]


@settings(max_examples=30, deadline=None)
@given(st.lists(st.integers(0, 50), min_size=1, max_size=120))
def test_indexed_stream_is_in_log_time_order_without_a_window(times: list[int]) -> None:
    """However disordered the chunks, releasing by the chunk index gives the exact sort (ties
    in file order) that an unbounded window gives."""
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        path = chunked_log(Path(d) / "in.mcap", times, indexed=True, attachment_at=None)
        got = stream_order(path)
    assert got == sorted(range(len(times)), key=lambda i: (times[i], i))


def test_ordered_indexed_logs_are_released_chunk_by_chunk(tmp_path: Path) -> None:
    times = list(range(0, 200 * 10_000_000, 10_000_000))
    indexed = stream_order(chunked_log(tmp_path / "a.mcap", times, True, attachment_at=150))
    unindexed = stream_order(chunked_log(tmp_path / "b.mcap", times, False, attachment_at=150))
    assert [x for x in indexed if x != "attachment"] == list(range(200))
    assert unindexed.index("attachment") == 0, "no index: every message waits in the window"
    assert 100 < indexed.index("attachment") <= 150, "index: held about one chunk deep"


@pytest.mark.parametrize("indexed", [True, False])
def test_the_survey_counts_attachments(tmp_path: Path, indexed: bool) -> None:
    """From the statistics of an indexed log, counted by the linear survey otherwise (the
    output's attachment index depends on it)."""
    path = tmp_path / "att.mcap"
    with path.open("wb") as f:
        w = (
            Writer(f)
            if indexed
            else Writer(
                f,
                index_types=IndexType.NONE,
                use_statistics=False,
                use_summary_offsets=False,
                repeat_channels=False,
                repeat_schemas=False,
            )
        )
        w.start("", "test")
        for t in (1, 2):
            w.add_attachment(0, t, f"{t}.txt", "text/plain", b"x")
        w.finish()
    survey = LogReader(path).survey()
    assert (survey.indexed, survey.attachments) == (indexed, 2)
