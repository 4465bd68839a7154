"""SensorLogWriter: input-style logs that any MCAP reader opens and our decoders read back."""

from __future__ import annotations

from collections import Counter, defaultdict
from pathlib import Path
from tempfile import TemporaryDirectory
from typing import Any

import cv2
import numpy as np
import pytest
from google.protobuf.descriptor_pb2 import FileDescriptorSet
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Message, SummaryOffset
from mcap.stream_reader import StreamReader
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory
from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory

from mcaptools import __version__
from mcaptools.errors import UsageError
from mcaptools.io.decode import decoder_for
from mcaptools.io.sensorlog import SensorLogWriter
from mcaptools.types import (
    Boxes,
    BoxesMessage,
    BoxSource,
    CameraCalibration,
    CameraFrame,
    LidarScan,
    Transform,
)

ENCODINGS = ("foxglove", "ros2")
CAMERA = "/camera/front/image"
COMPRESSED = "/camera/front/image/compressed"
INFO = "/camera/front/camera_info"
LIDAR = "/lidar/top/points"
TRUTH = f"{CAMERA}/pedestrians/truth"
T0 = 1_317_000_000_000_000_000
FRAME_NS = 100_000_000
N_FRAMES = 3


def _calibration() -> CameraCalibration:
    K = np.array([[721.5, 0.0, 609.6], [0.0, 721.5, 172.9], [0.0, 0.0, 1.0]])
    P = np.hstack([K, np.array([[44.9], [0.2], [0.003]])])
    return CameraCalibration(
        "camera_front", 64, 48, K, P, np.eye(3), np.array([0.1, -0.2, 0, 0, 0.01]), "plumb_bob"
    )


def _static() -> list[Transform]:
    optical = np.array([-0.5, 0.5, -0.5, 0.5])  # x right, y down, z forward
    return [
        Transform(
            "base_link", "lidar_top", T0, np.array([0.0, 0.0, 1.7]), np.array([0, 0, 0, 1.0])
        ),
        Transform("base_link", "camera_front", T0, np.array([0.3, 0.0, 1.6]), optical),
    ]


def _frame(i: int, topic: str = CAMERA) -> CameraFrame:
    rng = np.random.default_rng(i)
    rgb = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    return CameraFrame(topic, "camera_front", T0 + i * FRAME_NS + 7, T0 + i * FRAME_NS + 9, rgb)


def _scan(i: int) -> LidarScan:
    rng = np.random.default_rng(100 + i)
    points = rng.normal(0, 20, (500, 3)).astype(np.float32)
    intensity = rng.random(500).astype(np.float32)
    return LidarScan(
        LIDAR, "lidar_top", T0 + i * FRAME_NS + 3, T0 + i * FRAME_NS + 5, points, intensity
    )


def _truth(i: int) -> BoxesMessage:
    frame = _frame(i)
    boxes = Boxes.create([[10.0 + i, 5.0, 20.5, 40.0]], track_id=[i + 1], source=[BoxSource.TRUTH],
                         range_m=[8.5], visibility=[0.6])  # fmt: skip
    return BoxesMessage(TRUTH, frame.frame_id, frame.stamp_ns, frame.log_time_ns, boxes)


def _write_drive(path: Path, encoding: Any, **options: Any) -> None:
    with SensorLogWriter(path, encoding, attachments=True, **options) as w:
        w.add_metadata("drive", {"source": "test", "frames": str(N_FRAMES)})
        w.add_attachment("calib.txt", "text/plain", b"P2: 1 2 3", T0)
        w.write_transforms("/tf_static", _static(), T0)
        for i in range(N_FRAMES):
            w.write_calibration(INFO, _calibration(), _frame(i).stamp_ns, _frame(i).log_time_ns)
            w.write_image(_frame(i))
            w.write_image(_frame(i, COMPRESSED), "png")
            w.write_scan(_scan(i))
            w.write_truth(_truth(i))
            w.write_transforms("/tf", [_static()[0]], T0 + i * FRAME_NS)


def _decoded(path: Path) -> dict[str, list[Any]]:
    """Every message of the log through our decoders, by topic."""
    out: dict[str, list[Any]] = defaultdict(list)
    with path.open("rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            assert schema is not None
            decoder = decoder_for(
                channel.message_encoding, schema.name, schema.encoding, schema.data
            )
            assert decoder is not None, schema.name
            out[channel.topic].append(decoder.decode(message.data, channel.topic, message.log_time))
    return out


@pytest.fixture(scope="module", params=ENCODINGS)
def drive(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> tuple[str, Path]:
    path = tmp_path_factory.mktemp("drive") / f"{request.param}.mcap"
    _write_drive(path, request.param)
    return request.param, path


def test_every_message_type_round_trips(drive: tuple[str, Path]) -> None:
    _, path = drive
    got = _decoded(path)
    assert set(got) == {"/tf_static", "/tf", INFO, CAMERA, COMPRESSED, LIDAR, TRUTH}
    for i in range(N_FRAMES):
        for topic in (CAMERA, COMPRESSED):
            frame = got[topic][i]
            assert (frame.topic, frame.frame_id, frame.stamp_ns, frame.log_time_ns) == (
                topic, "camera_front", _frame(i).stamp_ns, _frame(i).log_time_ns,
            )  # fmt: skip
            np.testing.assert_array_equal(frame.rgb, _frame(i).rgb)
        scan = got[LIDAR][i]
        np.testing.assert_array_equal(scan.points, _scan(i).points)
        np.testing.assert_array_equal(scan.intensity, _scan(i).intensity)
        assert (scan.frame_id, scan.stamp_ns, scan.log_time_ns) == (
            "lidar_top",
            _scan(i).stamp_ns,
            _scan(i).log_time_ns,
        )
        calib = got[INFO][i]
        for name in ("K", "P", "R", "D"):
            np.testing.assert_array_equal(getattr(calib, name), getattr(_calibration(), name))
        assert (calib.frame_id, calib.width, calib.height) == ("camera_front", 64, 48)
        truth = got[TRUTH][i]
        assert (truth.frame_id, truth.stamp_ns, truth.log_time_ns) == (
            "camera_front",
            _frame(i).stamp_ns,
            _frame(i).log_time_ns,
        )
        for name in ("xyxy", "score", "track_id", "source", "range_m", "visibility"):
            np.testing.assert_array_equal(
                getattr(truth.boxes, name), getattr(_truth(i).boxes, name)
            )
    (static,) = got["/tf_static"]
    for t, want in zip(static, _static(), strict=True):
        assert (t.parent_frame, t.child_frame, t.stamp_ns) == (
            want.parent_frame,
            want.child_frame,
            want.stamp_ns,
        )
        np.testing.assert_array_equal(t.translation, want.translation)
        np.testing.assert_array_equal(t.rotation, want.rotation)


def test_header_schemas_and_channels(drive: tuple[str, Path]) -> None:
    encoding, path = drive
    with path.open("rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
        assert summary is not None
        metadata = list(reader.iter_metadata())
        attachments = list(reader.iter_attachments())
    assert header.library == f"mcaptools {__version__}"
    assert header.profile == ("ros2" if encoding == "ros2" else "")
    want = ("ros2msg", "cdr") if encoding == "ros2" else ("protobuf", "protobuf")
    assert {s.encoding for s in summary.schemas.values()} == {want[0]}
    assert {c.message_encoding for c in summary.channels.values()} == {want[1]}
    names = Counter(s.name for s in summary.schemas.values())
    assert max(names.values()) == 1, "each schema is registered once"
    assert len(names) == 6  # /tf and /tf_static share one
    topics = Counter(c.topic for c in summary.channels.values())
    assert max(topics.values()) == 1, "one channel per topic"
    assert [(m.name, m.metadata) for m in metadata] == [
        ("drive", {"source": "test", "frames": "3"})
    ]
    assert [(a.name, a.media_type, a.data, a.log_time, a.create_time) for a in attachments] == [
        ("calib.txt", "text/plain", b"P2: 1 2 3", T0, 0)
    ]


def test_sequences_count_per_channel_and_publish_time_is_log_time(drive: tuple[str, Path]) -> None:
    _, path = drive
    sequences: dict[int, list[int]] = defaultdict(list)
    with path.open("rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
            sequences[channel.id].append(message.sequence)
            assert message.publish_time == message.log_time
    for seq in sequences.values():
        assert seq == list(range(len(seq)))


def test_reference_decoders_read_every_message(drive: tuple[str, Path]) -> None:
    """The log is standard: mcap_ros2 / mcap_protobuf decode it from the embedded schemas."""
    encoding, path = drive
    factory = Ros2DecoderFactory() if encoding == "ros2" else ProtobufDecoderFactory()
    count, truth = 0, []
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[factory])
        for _, channel, _, decoded in reader.iter_decoded_messages():
            if channel.topic == TRUTH:
                first = decoded.boxes[0]
                truth.append((first.track_id, first.range_m, first.visibility))
            count += 1
    assert count == 1 + 6 * N_FRAMES
    assert truth == [(i + 1, 8.5, 0.6) for i in range(N_FRAMES)]


def test_ros2_schema_text_has_dependencies_with_separators(tmp_path: Path) -> None:
    path = tmp_path / "r.mcap"
    _write_drive(path, "ros2")
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    schemas = {s.name: s.data.decode() for s in summary.schemas.values()}
    assert set(schemas) == {
        "sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/PointCloud2",
        "sensor_msgs/msg/CameraInfo", "tf2_msgs/msg/TFMessage", "mcaptools/msg/PedestrianBoxes",
    }  # fmt: skip
    sep = "=" * 80 + "\nMSG: "
    assert f"{sep}std_msgs/Header\n" in schemas["sensor_msgs/msg/Image"]
    assert (
        f"{sep}builtin_interfaces/Time\nint32 sec\nuint32 nanosec"
        in schemas["sensor_msgs/msg/Image"]
    )
    assert f"{sep}sensor_msgs/PointField\n" in schemas["sensor_msgs/msg/PointCloud2"]
    assert f"{sep}sensor_msgs/RegionOfInterest\n" in schemas["sensor_msgs/msg/CameraInfo"]
    geometry = ("TransformStamped", "Transform", "Vector3", "Quaternion")
    for dep in (f"geometry_msgs/{name}" for name in geometry):
        assert f"{sep}{dep}\n" in schemas["tf2_msgs/msg/TFMessage"]
    assert f"{sep}mcaptools/PedestrianBox\n" in schemas["mcaptools/msg/PedestrianBoxes"]


def test_foxglove_schemas_are_self_contained_descriptor_sets(tmp_path: Path) -> None:
    path = tmp_path / "f.mcap"
    _write_drive(path, "foxglove")
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    for schema in summary.schemas.values():
        fds = FileDescriptorSet.FromString(schema.data)
        files = [fd.name for fd in fds.file]
        assert "google/protobuf/timestamp.proto" in files
        package, _, message = schema.name.rpartition(".")
        top = [
            fd
            for fd in fds.file
            if fd.package == package and message in [m.name for m in fd.message_type]
        ]
        assert top, schema.name
        imported = {dep for fd in fds.file for dep in fd.dependency}
        assert imported <= set(files), "every import is in the set"


@pytest.mark.parametrize("encoding", ENCODINGS)
def test_same_calls_give_the_same_bytes(encoding: str, tmp_path: Path) -> None:
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    _write_drive(a, encoding)
    _write_drive(b, encoding)
    assert a.read_bytes() == b.read_bytes()


@pytest.mark.parametrize(
    "options",
    [
        {"compression": "lz4"},
        {"compression": "none"},
        {"use_chunking": False},
        {"use_summary": False},
        {"use_summary": False, "use_chunking": False, "compression": "none"},
        {"chunk_size": 1024},
    ],
    ids=["lz4", "none", "unchunked", "no-summary", "plain", "small-chunks"],
)
@pytest.mark.parametrize("encoding", ENCODINGS)
def test_file_variants_read_back_identically(
    encoding: str, options: dict[str, Any], tmp_path: Path
) -> None:
    reference, variant = tmp_path / "ref.mcap", tmp_path / "variant.mcap"
    _write_drive(reference, encoding)
    _write_drive(variant, encoding, **options)
    with variant.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert (summary is None) == (options.get("use_summary") is False)
    assert _raw_messages(variant) == _raw_messages(reference)


def _raw_messages(path: Path) -> list[tuple[str, int, int, bytes]]:
    """Every message record in file order, read by a plain linear pass."""
    channels: dict[int, str] = {}
    out = []
    with path.open("rb") as f:
        for record in StreamReader(f).records:
            if isinstance(record, Channel):
                channels[record.id] = record.topic
            elif isinstance(record, Message):
                out.append(
                    (channels[record.channel_id], record.sequence, record.log_time, record.data)
                )
    return out


@pytest.mark.parametrize("encoding", ENCODINGS)
@pytest.mark.parametrize("fmt", ["raw", "png", "jpeg"])
def test_image_formats(encoding: Any, fmt: Any, tmp_path: Path) -> None:
    y, x = np.mgrid[0:40, 0:56]
    rgb = np.stack([x * 4, y * 6, (x + y) * 2], axis=2).astype(np.uint8)
    frame = CameraFrame(CAMERA, "camera_front", 11, 12, rgb)
    path = tmp_path / "img.mcap"
    with SensorLogWriter(path, encoding) as w:
        w.write_image(frame, fmt)
    (decoded,) = _decoded(path)[CAMERA]
    error = np.abs(decoded.rgb.astype(int) - rgb.astype(int))
    assert error.max() == 0 if fmt != "jpeg" else error.mean() < 3
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    (schema,) = summary.schemas.values()
    raw = fmt == "raw"
    if encoding == "ros2":
        assert schema.name == (
            "sensor_msgs/msg/Image" if raw else "sensor_msgs/msg/CompressedImage"
        )
    else:
        assert schema.name == ("foxglove.RawImage" if raw else "foxglove.CompressedImage")


@settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    encoding=st.sampled_from(ENCODINGS),
    n=st.integers(0, 50),
    with_intensity=st.booleans(),
    seed=st.integers(0, 2**32 - 1),
)
def test_scans_round_trip(
    encoding: Any, n: int, with_intensity: bool, seed: int, tmp_path: Path
) -> None:
    rng = np.random.default_rng(seed)
    points = rng.normal(0, 30, (n, 3)).astype(np.float32)
    intensity = rng.random(n).astype(np.float32) if with_intensity else None
    path = tmp_path / f"scan-{encoding}.mcap"
    with SensorLogWriter(path, encoding) as w:
        w.write_scan(LidarScan(LIDAR, "lidar_top", 1, 2, points, intensity))
    (scan,) = _decoded(path)[LIDAR]
    np.testing.assert_array_equal(scan.points, points)
    if intensity is None:
        assert scan.intensity is None
    else:
        np.testing.assert_array_equal(scan.intensity, intensity)


@pytest.mark.parametrize("encoding", ENCODINGS)
def test_one_topic_cannot_carry_two_types(encoding: Any, tmp_path: Path) -> None:
    with SensorLogWriter(tmp_path / "x.mcap", encoding) as w:
        w.write_image(_frame(0))
        with pytest.raises(UsageError, match=f"topic {CAMERA} already carries"):
            w.write_image(_frame(1), "png")


@pytest.mark.parametrize(
    "rgb",
    [np.zeros((4, 4), np.uint8), np.zeros((4, 4, 4), np.uint8), np.zeros((4, 4, 3), np.float32)],
)
def test_images_must_be_rgb_uint8(rgb: np.ndarray, tmp_path: Path) -> None:
    with (
        SensorLogWriter(tmp_path / "x.mcap", "ros2") as w,
        pytest.raises(UsageError, match=r"\(H, W, 3\) uint8"),
    ):
        w.write_image(CameraFrame(CAMERA, "c", 0, 0, rgb))


def test_writing_after_finish_is_a_usage_error(tmp_path: Path) -> None:
    w = SensorLogWriter(tmp_path / "x.mcap", "foxglove")
    w.finish()
    w.finish()  # idempotent
    with pytest.raises(UsageError, match="already finished"):
        w.write_scan(_scan(0))


def test_ros2_tf_static_is_latched_for_playback(tmp_path: Path) -> None:
    path = tmp_path / "r.mcap"
    _write_drive(path, "ros2")
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    by_topic = {c.topic: c.metadata for c in summary.channels.values()}
    assert "durability: 1" in by_topic["/tf_static"]["offered_qos_profiles"]
    assert "offered_qos_profiles" not in by_topic["/tf"]


# -- already-encoded images: bytes pass straight through ------------------------------------


def _gradient() -> np.ndarray:
    y, x = np.mgrid[0:40, 0:56]
    return np.stack([x * 4, y * 6, (x + y) * 2], axis=2).astype(np.uint8)


def _opencv_bytes(rgb: np.ndarray, fmt: str) -> bytes:
    ok, encoded = cv2.imencode(".png" if fmt == "png" else ".jpg", rgb[:, :, ::-1])
    assert ok
    return encoded.tobytes()


def _payloads(path: Path, encoding: str) -> list[tuple[str, str, bytes]]:
    """(topic, format, data) of every CompressedImage, read by the reference decoders."""
    factory = Ros2DecoderFactory() if encoding == "ros2" else ProtobufDecoderFactory()
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[factory])
        return [
            (channel.topic, decoded.format, bytes(decoded.data))
            for _, channel, _, decoded in reader.iter_decoded_messages()
        ]


@pytest.mark.parametrize("encoding", ENCODINGS)
@pytest.mark.parametrize("fmt", ["png", "jpeg"])
def test_compressed_images_round_trip_with_their_bytes_unchanged(
    encoding: Any, fmt: Any, tmp_path: Path
) -> None:
    rgb = _gradient()
    data = _opencv_bytes(rgb, fmt)
    path = tmp_path / "img.mcap"
    with SensorLogWriter(path, encoding) as w:
        w.write_compressed_image(COMPRESSED, "camera_front", 11, 12, fmt, data)
    (frame,) = _decoded(path)[COMPRESSED]
    assert (frame.topic, frame.frame_id, frame.stamp_ns, frame.log_time_ns) == (
        COMPRESSED, "camera_front", 11, 12,
    )  # fmt: skip
    np.testing.assert_array_equal(
        frame.rgb, cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
    )
    if fmt == "png":
        np.testing.assert_array_equal(frame.rgb, rgb)
    assert _payloads(path, encoding) == [(COMPRESSED, fmt, data)]
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    (schema,) = summary.schemas.values()
    assert schema.name == (
        "sensor_msgs/msg/CompressedImage" if encoding == "ros2" else "foxglove.CompressedImage"
    )


@pytest.mark.parametrize("encoding", ENCODINGS)
@pytest.mark.parametrize("fmt", ["png", "jpeg"])
def test_write_image_compressed_is_write_compressed_image_of_opencvs_bytes(
    encoding: Any, fmt: Any, tmp_path: Path
) -> None:
    frame = CameraFrame(COMPRESSED, "camera_front", 11, 12, _gradient())
    via_frame, via_bytes = tmp_path / "frame.mcap", tmp_path / "bytes.mcap"
    with SensorLogWriter(via_frame, encoding) as w:
        w.write_image(frame, fmt)
    with SensorLogWriter(via_bytes, encoding) as w:
        w.write_compressed_image(
            COMPRESSED, "camera_front", 11, 12, fmt, _opencv_bytes(frame.rgb, fmt)
        )
    assert via_frame.read_bytes() == via_bytes.read_bytes()


@settings(max_examples=25, deadline=None)
@given(
    encoding=st.sampled_from(ENCODINGS),
    fmt=st.sampled_from(["png", "jpeg"]),
    tail=st.binary(max_size=300),
)
def test_compressed_bytes_are_written_as_given(encoding: Any, fmt: Any, tail: bytes) -> None:
    """The writer checks the signature only: it neither decodes nor re-encodes the rest."""
    data = (b"\x89PNG\r\n\x1a\n" if fmt == "png" else b"\xff\xd8") + tail
    with TemporaryDirectory() as folder:
        path = Path(folder) / "x.mcap"
        with SensorLogWriter(path, encoding) as w:
            w.write_compressed_image(COMPRESSED, "c", 1, 2, fmt, data)
        assert _payloads(path, encoding) == [(COMPRESSED, fmt, data)]


@pytest.mark.parametrize(
    ("fmt", "data", "match"),
    [
        ("bmp", b"\x89PNG\r\n\x1a\n", "unknown compressed format 'bmp': use png or jpeg"),
        ("jpeg", b"\x89PNG\r\n\x1a\n", "8 bytes labelled jpeg do not start with the jpeg"),
        ("png", b"\xff\xd8\xff\xe0", "4 bytes labelled png do not start with the png"),
        ("png", b"", "0 bytes labelled png"),
    ],
)
def test_compressed_images_must_be_what_their_format_says(
    fmt: Any, data: bytes, match: str, tmp_path: Path
) -> None:
    with (
        SensorLogWriter(tmp_path / "x.mcap", "foxglove") as w,
        pytest.raises(UsageError, match=f"{COMPRESSED} at 5 ns: {match}"),
    ):
        w.write_compressed_image(COMPRESSED, "c", 5, 6, fmt, data)


def test_a_log_without_attachments_has_no_attachment_index_group(tmp_path: Path) -> None:
    """No summary offset for an empty AttachmentIndex group (pymcap-cli's doctor calls it
    SUMMARY_OFFSET_WITHOUT_GROUP); a writer that may attach says so, and gets the index."""

    def groups(path: Path) -> set[int]:
        with path.open("rb") as f:
            return {r.group_opcode for r in StreamReader(f).records if isinstance(r, SummaryOffset)}

    plain, attached = tmp_path / "plain.mcap", tmp_path / "attached.mcap"
    with SensorLogWriter(plain, "ros2") as w:
        w.add_metadata("drive", {"source": "test"})
        with pytest.raises(UsageError, match="attachments=True"):
            w.add_attachment("a.txt", "text/plain", b"x", T0)
    with SensorLogWriter(attached, "ros2", attachments=True) as w:
        w.add_attachment("a.txt", "text/plain", b"x", T0)
    assert Opcode.ATTACHMENT_INDEX not in groups(plain)
    assert Opcode.METADATA_INDEX in groups(plain)
    assert Opcode.ATTACHMENT_INDEX in groups(attached)
    with attached.open("rb") as f:
        assert len(list(make_reader(f).iter_attachments())) == 1
