"""ped-annotate end to end on logs made in the tests: channels, depth values, sync, selection."""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import SummaryOffset
from mcap.stream_reader import StreamReader
from mcap.writer import Writer

from mcaptools.errors import InputError, UsageError
from mcaptools.fuse import FusionConfig
from mcaptools.info import inspect_log
from mcaptools.io.decode import plain_image
from mcaptools.io.sensorlog import SensorLogWriter
from mcaptools.io.sync import SyncConfig
from mcaptools.pipeline import PipelineConfig, annotate_log
from mcaptools.schemas.mcaptools.pedestrian_boxes_pb2 import PedestrianBox, PedestrianBoxes
from mcaptools.track.tracker import TrackerConfig
from mcaptools.types import (
    Boxes,
    CameraCalibration,
    CameraFrame,
    LidarScan,
    Transform,
    UInt8Array,
)
from tests.support.doubles import BlobDetector
from tests.support.logs import MS, OPTICAL, WALL_M, H, W, write_log

TRACKS_TOPIC = "/camera/front/image/pedestrians/tracks"


def messages(path: Path, topic: str) -> list[tuple[int, bytes]]:
    with path.open("rb") as f:
        return [
            (m.log_time, bytes(m.data)) for _, _, m in make_reader(f).iter_messages(topics=[topic])
        ]


@pytest.mark.parametrize("encoding", ["foxglove", "ros2"])
def test_depth_channels_are_written(tmp_path: Path, encoding: str) -> None:
    src = write_log(tmp_path / "in.mcap", encoding)  # type: ignore[arg-type]
    out = tmp_path / "out.mcap"
    report = annotate_log(src, out, PipelineConfig(detector="none"))
    assert report.frames == 5 and report.scans == 5
    stats = report.cameras["/camera/front/image"]
    assert (stats.paired, stats.unpaired) == (5, 0)
    assert (stats.skew.count, stats.skew.min_ns, stats.skew.max_ns) == (5, -3 * MS, -3 * MS)
    depth = messages(out, "/camera/front/image/depth")
    images = messages(out, "/camera/front/image")
    assert [t for t, _ in depth] == [t for t, _ in images], "depth has the image's log time"
    new = "cdr" if encoding == "ros2" else "protobuf"  # the input's encoding (auto)
    msg = plain_image(new, depth[0][1])
    assert (msg.width, msg.height, msg.encoding) == (W, H, "32FC1")
    d = msg.depth()
    assert d is not None
    # The wall (8 m x 3 m, 10 m ahead, f = 100 px) covers every column and rows 9..39; 1600
    # of its 2000 points are in view, so (nearest wins) about 1 - exp(-1600 / (64 x 30)) =
    # 57% of those pixels hold a return.
    rows, cols = np.nonzero(d)
    assert (cols.min(), cols.max(), rows.min(), rows.max()) == (0, W - 1, 9, 39)
    assert np.count_nonzero(d) > 0.5 * W * 30
    np.testing.assert_allclose(d[d > 0], WALL_M, atol=1e-3)
    color = plain_image(new, messages(out, "/camera/front/image/depth_color")[0][1])
    assert color.encoding == "rgb8" and color.rgb() is not None
    ranges = messages(out, "/lidar/top/points/range_image")
    assert len(ranges) == 5
    r = plain_image(new, ranges[0][1])
    assert r.encoding == "32FC1" and r.frame_id == "lidar_top"


def test_output_is_deterministic_and_input_unchanged(tmp_path: Path) -> None:
    src = write_log(tmp_path / "in.mcap")
    before = src.read_bytes()
    annotate_log(src, tmp_path / "a.mcap", PipelineConfig(detector="none"))
    annotate_log(src, tmp_path / "b.mcap", PipelineConfig(detector="none"))
    assert src.read_bytes() == before
    a, b = ((tmp_path / n).read_bytes() for n in ("a.mcap", "b.mcap"))
    assert hashlib.sha256(a).digest() == hashlib.sha256(b).digest()


def _with_every_record_kind(src: Path, dst: Path) -> None:
    """`src` rewritten with what a recorder may set and a sensor log of ours never does: publish
    times apart from log times, sequence numbers, an attachment and a metadata record."""
    with src.open("rb") as f, dst.open("wb") as g:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        writer = Writer(g)
        writer.start(profile=reader.get_header().profile, library="test")
        schemas = {
            i: writer.register_schema(s.name, s.encoding, s.data)
            for i, s in summary.schemas.items()
        }
        channels = {
            i: writer.register_channel(
                c.topic, c.message_encoding, schemas[c.schema_id], c.metadata
            )
            for i, c in summary.channels.items()
        }
        writer.add_attachment(create_time=3, log_time=5, name="a.yaml", media_type="x", data=b"a")
        writer.add_metadata("robot", {"name": "r2"})
        for k, (_, channel, m) in enumerate(reader.iter_messages(log_time_order=True)):
            writer.add_message(
                channels[channel.id], m.log_time, m.data, m.log_time // 2 + k, sequence=7 + k
            )
        writer.finish()


def test_every_input_record_reaches_the_output_unchanged(tmp_path: Path) -> None:
    """Every message (bytes, log and publish time, sequence), attachment and metadata record."""
    src = tmp_path / "in.mcap"
    _with_every_record_kind(write_log(tmp_path / "plain.mcap", blob=(20, 18, 30, 40)), src)
    annotate_log(src, tmp_path / "out.mcap", PipelineConfig(), detector=BlobDetector())

    def records(path: Path) -> tuple[list[tuple[object, ...]], list[object], list[object]]:
        with path.open("rb") as f:
            reader = make_reader(f)
            messages = [
                (c.topic, m.log_time, m.publish_time, m.sequence, bytes(m.data))
                for _, c, m in reader.iter_messages(log_time_order=True)
            ]
            attachments = [
                (a.name, a.create_time, a.log_time, a.data) for a in reader.iter_attachments()
            ]
            metadata = [(m.name, m.metadata) for m in reader.iter_metadata()]
        return messages, attachments, metadata

    (got, got_att, got_meta), (want, want_att, want_meta) = (
        records(tmp_path / "out.mcap"),
        records(src),
    )
    topics = {m[0] for m in want}
    assert [m for m in got if m[0] in topics] == want
    assert got_att == want_att and want_meta == [m for m in got_meta if m[0] == "robot"]
    assert Opcode.ATTACHMENT_INDEX in summary_groups(tmp_path / "out.mcap")


def summary_groups(path: Path) -> list[int]:
    """The opcodes of the groups the file's summary offsets point to."""
    with path.open("rb") as f:
        return [r.group_opcode for r in StreamReader(f).records if isinstance(r, SummaryOffset)]


def test_no_summary_offset_for_an_empty_attachment_group(tmp_path: Path) -> None:
    """A log without attachments gives an output without an attachment index group: the
    mcap Writer would point a summary offset at an empty group (pymcap-cli doctor: error
    SUMMARY_OFFSET_WITHOUT_GROUP). The other groups are all there."""
    src = write_log(tmp_path / "in.mcap")
    for only in (False, True):
        out = tmp_path / f"out-{only}.mcap"
        config = PipelineConfig(only_annotations=only)
        annotate_log(src, out, config, detector=BlobDetector())
        groups = summary_groups(out)
        assert Opcode.ATTACHMENT_INDEX not in groups
        assert {Opcode.SCHEMA, Opcode.CHANNEL, Opcode.CHUNK_INDEX, Opcode.METADATA_INDEX} <= set(
            groups
        )


def test_only_annotations_writes_a_sidecar(tmp_path: Path) -> None:
    src = write_log(tmp_path / "in.mcap", "ros2")
    out = tmp_path / "side.mcap"
    assert annotate_log(
        src, tmp_path / "full.mcap", PipelineConfig(detector="none", output_encoding="protobuf")
    ).mixed_encodings
    assert not annotate_log(
        src, tmp_path / "ros2.mcap", PipelineConfig(detector="none")
    ).mixed_encodings
    assert not annotate_log(
        src, out, PipelineConfig(detector="none", only_annotations=True, output_encoding="protobuf")
    ).mixed_encodings
    with out.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        topics = {c.topic for c in summary.channels.values()}
        assert reader.get_header().profile == ""
    assert topics == {
        "/camera/front/image/depth",
        "/camera/front/image/depth_color",
        "/lidar/top/points/range_image",
    }


def test_unpaired_frames_are_counted(tmp_path: Path) -> None:
    src = write_log(tmp_path / "in.mcap", camera_offset_ns=60 * MS)
    report = annotate_log(
        src,
        tmp_path / "out.mcap",
        PipelineConfig(detector="none", sync=SyncConfig(max_skew_ns=30 * MS)),
    )
    stats = report.cameras["/camera/front/image"]
    assert (stats.frames, stats.paired, stats.unpaired) == (5, 0, 5)
    assert messages(tmp_path / "out.mcap", "/camera/front/image/depth") == []


def test_every_camera_against_the_same_lidar(tmp_path: Path) -> None:
    src = write_log(tmp_path / "in.mcap", cameras=("front", "left"))
    report = annotate_log(src, tmp_path / "out.mcap", PipelineConfig(detector="none"))
    assert sorted(report.cameras) == ["/camera/front/image", "/camera/left/image"]
    assert all(s.paired == 5 for s in report.cameras.values())
    only = annotate_log(
        src, tmp_path / "one.mcap", PipelineConfig(detector="none", cameras=("/camera/left/image",))
    )
    assert list(only.cameras) == ["/camera/left/image"]


def test_the_cameras_paired_with_one_scan_share_one_detector_call(tmp_path: Path) -> None:
    """Three cameras against one LiDAR: one detector call per scan, over every camera's
    views (the group's frames batched as one frame's views are), and the same boxes as a
    call per frame gives."""
    cameras = ("front", "left", "right")
    src = write_log(tmp_path / "in.mcap", cameras=cameras, blob=(20, 18, 30, 40))
    config = PipelineConfig(fusion=FusionConfig(fusion="naive", depth_detector="image"))
    det = BlobDetector()
    report = annotate_log(src, tmp_path / "out.mcap", config, detector=det)
    assert report.frames == 15
    assert len(det.calls) == 5, "one call per scan"
    assert all(call == [(2 * H, W)] * len(cameras) for call in det.calls)
    one = BlobDetector()
    for camera in cameras:
        alone = replace(config, cameras=(f"/camera/{camera}/image",))
        out = tmp_path / f"{camera}.mcap"
        annotate_log(src, out, alone, detector=one)
        topic = f"/camera/{camera}/image/pedestrians/detections"
        assert messages(out, topic) == messages(tmp_path / "out.mcap", topic)


def test_a_point_lands_on_its_pixel_through_a_lidar_mounted_on_a_mount(tmp_path: Path) -> None:
    """The LiDAR -> camera transform composed along the tree, lidar -> mount -> base_link ->
    camera, links that rotate about different axes and translate (so their order matters):
    a LiDAR point lands on the pixel computed here by hand, at its z-depth."""
    s = math.sqrt(0.5)
    yaw_90 = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])  # mount -> base_link, about z
    roll_90 = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # lidar -> mount, about x
    optical = np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])  # camera -> base_link
    mount_in_base, lidar_in_mount = np.array([1.0, 0, 1.5]), np.array([0.0, 0.1, 0.2])
    camera_in_base = np.array([1.5, 0.0, 1.2])
    point = np.array([0.5, -0.7, 9.1])  # in the LiDAR frame
    in_base = yaw_90 @ (roll_90 @ point + lidar_in_mount) + mount_in_base
    np.testing.assert_allclose(in_base, [10.0, 0.5, 1.0])  # 10 m ahead, 0.5 m left, 1 m up
    in_camera = optical.T @ (in_base - camera_in_base)
    np.testing.assert_allclose(in_camera, [-0.5, 0.2, 8.5])  # left of and below the camera
    # non-square pixels too: u = 70 * -0.5 / 8.5 + 32 = 27.88, v = 50 * 0.2 / 8.5 + 24 = 25.18
    K = np.array([[70.0, 0, 32], [0, 50.0, 24], [0, 0, 1]])
    want_row, want_col = 25, 28
    src = tmp_path / "in.mcap"
    with SensorLogWriter(src, "foxglove") as w:
        w.write_transforms(
            "/tf_static",
            [
                Transform("base_link", "mount", 0, mount_in_base, np.array([0, 0, s, s]), True),
                Transform("mount", "lidar", 0, lidar_in_mount, np.array([s, 0, 0, s]), True),
                Transform("base_link", "camera", 0, camera_in_base, OPTICAL, True),
            ],
            0,
        )
        calib = CameraCalibration("camera", W, H, K, np.hstack([K, np.zeros((3, 1))]))
        w.write_calibration("/camera/front/camera_info", calib, 0, 0)
        t = 1_000 * MS
        w.write_scan(LidarScan("/lidar/top/points", "lidar", t, t, point[None].astype(np.float32)))
        rgb = np.zeros((H, W, 3), np.uint8)
        w.write_image(CameraFrame("/camera/front/image", "camera", t + MS, t + MS, rgb))
    out = tmp_path / "out.mcap"
    annotate_log(src, out, PipelineConfig(detector="none"))
    ((_, data),) = messages(out, "/camera/front/image/depth")
    depth = np.frombuffer(RawImage.FromString(data).data, "<f4").reshape(H, W)
    rows, cols = np.nonzero(depth)
    assert (rows.tolist(), cols.tolist()) == ([want_row], [want_col])
    assert depth[want_row, want_col] == pytest.approx(8.5, abs=1e-5)


def test_unindexed_input_gives_the_same_output(tmp_path: Path) -> None:
    a = write_log(tmp_path / "a.mcap")
    b = write_log(tmp_path / "b.mcap", use_summary=False)
    annotate_log(a, tmp_path / "oa.mcap", PipelineConfig(detector="none"))
    annotate_log(b, tmp_path / "ob.mcap", PipelineConfig(detector="none"))
    topic = "/camera/front/image/depth"
    assert messages(tmp_path / "oa.mcap", topic) == messages(tmp_path / "ob.mcap", topic)


@pytest.mark.parametrize(
    ("kwargs", "config", "error", "match"),
    [
        (
            {"with_calibration": False},
            PipelineConfig(detector="none"),
            InputError,
            "no camera with a calibration.*image topics: /camera/front/image",
        ),
        ({"lidars": ()}, PipelineConfig(detector="none"), InputError, "no LiDAR"),
        (
            {"lidars": ("a", "b")},
            PipelineConfig(detector="none"),
            InputError,
            "several LiDARs; choose one with --lidar.*/lidar/a/points, /lidar/b/points",
        ),
        (
            {},
            PipelineConfig(detector="none", lidar="/nope"),
            UsageError,
            "--lidar /nope is not a point-cloud",
        ),
        (
            {},
            PipelineConfig(detector="none", cameras=("/nope",)),
            UsageError,
            "--camera /nope is not an image",
        ),
        (
            {"with_transforms": False},
            PipelineConfig(detector="none"),
            InputError,
            "no transform from frame 'lidar_top' to frame 'camera_front'",
        ),
    ],
)
def test_unusable_input_is_refused_with_what_was_found(
    tmp_path: Path,
    kwargs: dict[str, object],
    config: PipelineConfig,
    error: type[Exception],
    match: str,
) -> None:
    src = write_log(tmp_path / "in.mcap", **kwargs)  # type: ignore[arg-type]
    with pytest.raises(error, match=match):
        annotate_log(src, tmp_path / "out.mcap", config)
    assert not (tmp_path / "out.mcap").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["in.mcap"], "no partial output left"


def test_info_reports_sync(tmp_path: Path) -> None:
    src = write_log(tmp_path / "in.mcap")
    log = inspect_log(src, SyncConfig())
    text = "\n".join(log.lines())
    assert (
        "camera /camera/front/image (calibration /camera/front/camera_info): 5 frames, "
        "5 paired, 0 unpaired; median skew 3.0 ms, worst 3.0 ms" in text
    )
    assert "LiDAR /lidar/top/points: 5 scans" in text


@pytest.mark.parametrize("encoding", ["foxglove", "ros2"])
def test_depth_only_runs_skip_pixels_and_write_what_pixel_runs_write(
    tmp_path: Path, encoding: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    src = write_log(tmp_path / "in.mcap", encoding)  # type: ignore[arg-type]
    assert not PipelineConfig(detector="none").needs_pixels
    with monkeypatch.context() as m:
        module = "foxglove" if encoding == "foxglove" else "ros2"

        def no_pixels(*args: object) -> None:
            raise AssertionError("a depth-only run decoded pixels")

        m.setattr(f"mcaptools.io.decode.{module}.pixels_to_rgb", no_pixels)
        headers = annotate_log(src, tmp_path / "headers.mcap", PipelineConfig(detector="none"))
    monkeypatch.setattr(PipelineConfig, "needs_pixels", property(lambda self: True))
    pixels = annotate_log(src, tmp_path / "pixels.mcap", PipelineConfig(detector="none"))
    assert (
        (headers.frames, headers.decode_errors) == (pixels.frames, pixels.decode_errors) == (5, {})
    )
    assert (tmp_path / "headers.mcap").read_bytes() == (tmp_path / "pixels.mcap").read_bytes()


def test_detections_are_written_with_their_source_and_range(tmp_path: Path) -> None:
    src = write_log(tmp_path / "in.mcap", blob=(20, 18, 30, 40))
    det = BlobDetector()
    config = PipelineConfig(fusion=FusionConfig(fusion="naive", depth_detector="image"))
    report = annotate_log(src, tmp_path / "out.mcap", config, detector=det)
    assert report.frames == 5
    assert len(det.calls) == 5, "one detector call per frame, for both sensors"
    assert det.calls[0] == [(2 * H, W)], "x = [x_r; x_s], small images are not tiled"
    boxes = [
        PedestrianBoxes.FromString(d)
        for _, d in messages(tmp_path / "out.mcap", "/camera/front/image/pedestrians/detections")
    ]
    assert len(boxes) == 5
    (box,) = boxes[0].boxes
    assert (box.x_min, box.y_min, box.x_max, box.y_max) == (20, 18, 30, 40)
    assert box.source == PedestrianBox.RGB
    assert box.range_m == pytest.approx(WALL_M, abs=1e-3), "range from the LiDAR depth in it"
    drawn = ImageAnnotations.FromString(
        messages(tmp_path / "out.mcap", "/camera/front/image/pedestrians")[0][1]
    )
    (loop,) = drawn.points
    assert [(p.x, p.y) for p in loop.points] == [(20, 18), (30, 18), (30, 40), (20, 40)]
    assert (loop.outline_color.g, loop.outline_color.r) == (1.0, 0.0), "detections are green"
    assert drawn.texts[0].text == "RGB 0.90 10.0 m"


def test_camera_only_detection_runs_without_lidar(tmp_path: Path) -> None:
    src = write_log(tmp_path / "in.mcap", lidars=(), blob=(20, 18, 30, 40))
    with pytest.raises(InputError, match=r"no LiDAR.*needs one"):
        annotate_log(src, tmp_path / "out.mcap", PipelineConfig(detector="none"))
    config = PipelineConfig(fusion=FusionConfig(fusion="rgb"))
    report = annotate_log(src, tmp_path / "out.mcap", config, detector=BlobDetector())
    assert report.cameras["/camera/front/image"].frames == 5
    topics = {t for t in report_topics(tmp_path / "out.mcap")}
    assert "/camera/front/image/pedestrians/detections" in topics
    assert not any(t.endswith("/depth") for t in topics)
    (box,) = PedestrianBoxes.FromString(
        messages(tmp_path / "out.mcap", "/camera/front/image/pedestrians/detections")[0][1]
    ).boxes
    assert box.range_m == 0.0 and box.source == PedestrianBox.RGB


def report_topics(path: Path) -> set[str]:
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return {c.topic for c in summary.channels.values()}


def test_kalman_fusion_tracks_a_pedestrian_in_2d_and_3d(tmp_path: Path) -> None:
    """A blob the camera sees in every frame in front of the LiDAR's wall: one confirmed track
    with one id, its range from the LiDAR points in its box, a cyan box and a 3D cube."""
    src = write_log(tmp_path / "in.mcap", frames=8, blob=(20, 18, 30, 40))
    out = tmp_path / "out.mcap"
    annotate_log(src, out, PipelineConfig(), detector=BlobDetector())
    tracks = [
        PedestrianBoxes.FromString(d).boxes
        for _, d in messages(out, "/camera/front/image/pedestrians/tracks")
    ]
    assert len(tracks) == 8
    assert [len(t) for t in tracks[:1]] == [1], "a confident box is a track from its first frame"
    confirmed = [b for t in tracks for b in t]
    assert len(confirmed) == 8 and {b.track_id for b in confirmed} == {1}
    assert all(b.source == PedestrianBox.RGB for b in confirmed)
    assert all(b.range_m == pytest.approx(WALL_M, abs=0.05) for b in confirmed)
    last = confirmed[-1]
    assert (last.x_min, last.y_min, last.x_max, last.y_max) == pytest.approx(
        (20, 18, 30, 40), abs=0.5
    )
    drawn = ImageAnnotations.FromString(messages(out, "/camera/front/image/pedestrians")[-1][1])
    cyan = [p for p in drawn.points if p.outline_color.b == 1.0 and p.outline_color.g == 1.0]
    assert len(cyan) == 1 and any(t.text.startswith("id 1 10.0 m") for t in drawn.texts)
    scenes = [SceneUpdate.FromString(d) for _, d in messages(out, "/pedestrians/scene")]
    assert len(scenes) == 8
    (entity,) = scenes[-1].entities
    assert entity.id == "1" and entity.frame_id == "lidar_top"
    assert entity.cubes[0].pose.position.x == pytest.approx(WALL_M, abs=0.05)
    assert entity.lifetime.nanos > 0


class _UpperBodyToo(BlobDetector):
    """Each blob's box, and a second, weaker box on its upper 40% (a detector that sees a
    pedestrian's upper body apart from the whole: IoU 0.41, under the tiles' merge IoU)."""

    def detect(self, images: Sequence[UInt8Array]) -> list[Boxes]:
        out = []
        for boxes in super().detect(images):
            upper = boxes.xyxy.copy()
            upper[:, 3] = upper[:, 1] + 0.4 * (upper[:, 3] - upper[:, 1])
            out.append(Boxes.concat([boxes, Boxes.create(upper, np.full(len(upper), 0.8))]))
        return out


@pytest.mark.parametrize(
    ("lidars", "tracker", "written"),
    [
        (("top",), TrackerConfig(), 1),
        (("top",), TrackerConfig(repeat_overlap=1.01), 2),
        ((), TrackerConfig(), 1),
        ((), TrackerConfig(repeat_without_range=False), 2),
    ],
)
def test_a_track_inside_a_better_one_is_not_written(
    tmp_path: Path, lidars: tuple[str, ...], tracker: TrackerConfig, written: int
) -> None:
    """Two camera boxes on one blob start two tracks. Both at the wall's range: the weaker,
    inside the other, is the same pedestrian and is written neither as a box nor as a cube
    (`repeat_overlap` 1.01 turns that off: both are written). Without a LiDAR no range tells
    a pedestrian behind another from the upper-body box of the same one, and the weaker is
    taken for a repeat too (`repeat_without_range`; off: both are written)."""
    src = write_log(tmp_path / "in.mcap", frames=4, lidars=lidars, blob=(20, 18, 30, 40))
    out = tmp_path / "out.mcap"
    annotate_log(src, out, PipelineConfig(tracker=tracker), detector=_UpperBodyToo())
    tracks = [
        PedestrianBoxes.FromString(d).boxes
        for _, d in messages(out, "/camera/front/image/pedestrians/tracks")
    ]
    assert [len(t) for t in tracks] == [written] * 4
    assert all((t[0].range_m > 0) == bool(lidars) for t in tracks)
    if lidars:
        scenes = [SceneUpdate.FromString(d) for _, d in messages(out, "/pedestrians/scene")]
        assert [len(s.entities) for s in scenes] == [written] * 4
    if written == 1:
        assert all(t[0].y_max == pytest.approx(40, abs=0.5) for t in tracks)  # the whole blob


@pytest.mark.parametrize("stack", ["vertical", "batch"])
def test_depth_boxes_come_back_in_camera_pixels_where_the_lidar_points_are(
    tmp_path: Path, stack: str
) -> None:
    """The detector sees the depth image below the camera image (vertical: its boxes are
    moved up by the offset o = H) or as a second image (batch): either way a depth box lands
    exactly around the LiDAR points that the depth channel shows, thickened by the view's
    dilation. (The wall, 10 m away, is a bright blob in a 12 m grey view.)"""
    src = write_log(tmp_path / "in.mcap", frames=3)
    out = tmp_path / "out.mcap"
    fusion = FusionConfig(stack=stack, depth_detector="image", depth_view_range_m=12.0)  # type: ignore[arg-type]
    annotate_log(src, out, PipelineConfig(fusion=fusion), detector=BlobDetector())
    depths = messages(out, "/camera/front/image/depth")
    found = messages(out, "/camera/front/image/pedestrians/detections")
    assert len(depths) == len(found) == 3
    r = fusion.depth_dilate_px
    for (_, d), (_, b) in zip(depths, found, strict=True):
        image = RawImage.FromString(d)
        rows, cols = np.nonzero(np.frombuffer(image.data, "<f4").reshape(H, W) > 0)
        (box,) = PedestrianBoxes.FromString(b).boxes
        assert box.source == PedestrianBox.DEPTH
        assert (box.x_min, box.y_min, box.x_max, box.y_max) == (
            max(cols.min() - r, 0),
            max(rows.min() - r, 0),
            min(cols.max() + 1 + r, W),
            min(rows.max() + 1 + r, H),
        )


def _non_square(with_p: bool) -> Callable[[str], CameraCalibration]:
    """The tests' camera with pixels twice as tall as wide (fx 100, fy 50), its P given or
    left empty (foxglove.CameraCalibration allows it: the projection is then [K | 0])."""

    def calibrate(frame_id: str) -> CameraCalibration:
        K = np.array([[100.0, 0, W / 2], [0, 50.0, H / 2], [0, 0, 1]])
        P = np.hstack([K, np.zeros((3, 1))]) if with_p else np.zeros((3, 4))
        return CameraCalibration(frame_id, W, H, K, P)

    return calibrate


@pytest.mark.parametrize("depth_detector", ["geometric", "guided"])
@pytest.mark.parametrize("with_p", [True, False], ids=["P", "no-P"])
def test_the_lidar_measures_the_cameras_boxes_with_fx_across_and_fy_down(
    tmp_path: Path, depth_detector: str, with_p: bool
) -> None:
    """The blob before the wall 10 m away is 10 px wide, 1 m by fx (a pedestrian's width;
    2 m by fy), and 22 px tall, 4.4 m by fy: its track's top is taken down to
    `FusionConfig.max_height_m` 2.4 m (12 px) above its bottom. With P left empty the
    focal lengths are K's, as the projection's are."""
    fusion = FusionConfig(depth_detector=depth_detector)  # type: ignore[arg-type]
    src = write_log(
        tmp_path / "in.mcap", frames=4, blob=(20, 18, 30, 40), calibrate=_non_square(with_p)
    )
    out = tmp_path / "out.mcap"
    annotate_log(src, out, PipelineConfig(fusion=fusion), detector=BlobDetector())
    tracks = [PedestrianBoxes.FromString(d).boxes for _, d in messages(out, TRACKS_TOPIC)]
    assert [len(t) for t in tracks] == [1, 1, 1, 1]
    for (box,) in tracks:
        assert (box.x_min, box.y_min, box.x_max, box.y_max) == pytest.approx(
            (20, 40 - 2.4 * 50 / WALL_M, 30, 40), abs=0.5
        )


def test_the_report_counts_what_the_channels_hold(tmp_path: Path) -> None:
    """The run's answer (detections by source, confirmed tracks, the longest track) is what
    the output's detections and tracks channels hold."""
    from collections import Counter

    from mcaptools.types import BoxSource
    from tests.support.digest import boxes_messages

    src = write_log(tmp_path / "in.mcap", frames=8, blob=(20, 18, 30, 40))
    out = tmp_path / "out.mcap"
    report = annotate_log(src, out, PipelineConfig(), detector=BlobDetector())
    (stats,) = report.cameras.values()
    detections = Counter(
        BoxSource(int(s)).name
        for m in boxes_messages(out, "/pedestrians/detections")
        for s in m.boxes.source
    )
    tracks = Counter(
        int(t) for m in boxes_messages(out, "/pedestrians/tracks") for t in m.boxes.track_id
    )
    assert sum(detections.values()) > 0 and tracks
    assert stats.detections == dict(detections)
    assert stats.track_frames == dict(tracks)
    assert stats.longest_track == max(tracks.values())


def test_a_camera_only_report_has_no_lidar_line(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from mcaptools.cli import annotate_app

    src = write_log(tmp_path / "in.mcap", lidars=())
    result = CliRunner().invoke(annotate_app, [str(src), str(tmp_path / "o.mcap")])
    assert result.exit_code == 0, result.output
    assert "detections" in result.output and "longest track" in result.output
    assert "scans of" not in result.output and "pairing with" not in result.output
    with_lidar = write_log(tmp_path / "l.mcap")
    result = CliRunner().invoke(annotate_app, [str(with_lidar), str(tmp_path / "p.mcap")])
    assert "5 scans of /lidar/top/points" in result.output and "pairing with" in result.output
