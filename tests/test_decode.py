"""Decoders: foxglove protobuf and ROS 2 CDR bytes -> the vocabulary, and nothing but DecodeError.

Messages are built here from first principles (numpy structured arrays, protobuf classes, the
CDR encoders cross-checked against mcap_ros2's own serializer), so a decoder that swaps signed
and unsigned types, ignores `step`/`row_step` padding or mis-reads byte order fails.
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import cv2
import numpy as np
import pytest
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration as PbCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage as PbCompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform as PbFrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms as PbFrameTransforms
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud as PbPointCloud
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage as PbRawImage
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap_ros2._dynamic import serialize_dynamic
from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory
from mcap_ros2.writer import Writer as Ros2Writer

from mcaptools.errors import DecodeError
from mcaptools.io import ros2msg
from mcaptools.io.decode import Decoder, decoder_for
from mcaptools.io.encode import ros2 as encode_ros2
from mcaptools.schemas.mcaptools.pedestrian_boxes_pb2 import PedestrianBoxes as PbBoxes
from mcaptools.types import (
    Boxes,
    BoxesMessage,
    BoxSource,
    CameraCalibration,
    CameraFrame,
    LidarScan,
    Transform,
)

TOPIC = "/sensor/topic"
LOG_TIME = 123_456_789
STAMP_NS = 1_700_000_000_123_456_789
FRAME = "sensor_frame"
PAD_BYTE = 0xAB

# The two enumerations, written out from their specifications (not imported from the code).
ROS_DATATYPE = {"i1": 1, "u1": 2, "i2": 3, "u2": 4, "i4": 5, "u4": 6, "f4": 7, "f8": 8}
FOXGLOVE_NUMERIC_TYPE = {"u1": 1, "i1": 2, "u2": 3, "i2": 4, "u4": 5, "i4": 6, "f4": 7, "f8": 8}
ENCODINGS = ("rgb8", "bgr8", "mono8", "bgra8", "rgba8")

FOXGLOVE_SCHEMAS = (
    "foxglove.RawImage",
    "foxglove.CompressedImage",
    "foxglove.PointCloud",
    "foxglove.CameraCalibration",
    "foxglove.FrameTransform",
    "foxglove.FrameTransforms",
    "mcaptools.PedestrianBoxes",
)
ROS2_SCHEMAS = (
    ros2msg.IMAGE,
    ros2msg.COMPRESSED_IMAGE,
    ros2msg.POINT_CLOUD2,
    ros2msg.CAMERA_INFO,
    ros2msg.TF_MESSAGE,
    ros2msg.PEDESTRIAN_BOXES,
)


def fox(schema: str) -> Decoder:
    d = decoder_for("protobuf", schema, "protobuf", b"")
    assert d is not None
    return d


def ros(schema: str) -> Decoder:
    d = decoder_for("cdr", schema, "ros2msg", ros2msg.full_definition(schema).encode())
    assert d is not None
    return d


def stamp(msg_field: Any, ns: int = STAMP_NS) -> None:
    msg_field.seconds, msg_field.nanos = divmod(ns, 1_000_000_000)


# -- dispatch -----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("schema", "kind"),
    [
        ("foxglove.RawImage", "image"),
        ("foxglove.CompressedImage", "image"),
        ("foxglove.PointCloud", "scan"),
        ("foxglove.CameraCalibration", "calibration"),
        ("foxglove.FrameTransform", "transforms"),
        ("foxglove.FrameTransforms", "transforms"),
        ("mcaptools.PedestrianBoxes", "boxes"),
        ("foxglove.SceneUpdate", "scene"),
    ],
)
def test_foxglove_kinds(schema: str, kind: str) -> None:
    assert fox(schema).kind == kind


@pytest.mark.parametrize(
    ("schema", "kind"),
    [
        ("sensor_msgs/msg/Image", "image"),
        ("sensor_msgs/Image", "image"),
        ("sensor_msgs/msg/CompressedImage", "image"),
        ("sensor_msgs/msg/PointCloud2", "scan"),
        ("sensor_msgs/msg/CameraInfo", "calibration"),
        ("tf2_msgs/msg/TFMessage", "transforms"),
        ("mcaptools/msg/PedestrianBoxes", "boxes"),
        ("visualization_msgs/msg/MarkerArray", "scene"),
    ],
)
def test_ros2_kinds(schema: str, kind: str) -> None:
    d = decoder_for("cdr", schema, "ros2msg", ros2msg.full_definition(schema).encode())
    assert d is not None
    assert d.kind == kind


@pytest.mark.parametrize(
    ("message_encoding", "schema", "schema_encoding"),
    [
        ("protobuf", "foxglove.Grid", "protobuf"),
        ("protobuf", "sensor_msgs/msg/Image", "ros2msg"),
        ("cdr", "foxglove.RawImage", "protobuf"),
        ("cdr", "std_msgs/msg/String", "ros2msg"),
        ("json", "foxglove.RawImage", "jsonschema"),
        ("cdr", "sensor_msgs/msg/Image", "ros2idl"),
    ],
)
def test_unknown_channels_have_no_decoder(
    message_encoding: str, schema: str, schema_encoding: str
) -> None:
    assert decoder_for(message_encoding, schema, schema_encoding, b"") is None


# -- raw images ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class RawCase:
    rgb: np.ndarray
    encoding: str
    step: int
    data: bytes


@st.composite
def raw_images(draw: st.DrawFn) -> RawCase:
    h, w = draw(st.integers(1, 7)), draw(st.integers(1, 9))
    encoding = draw(st.sampled_from(ENCODINGS))
    pad = draw(st.integers(0, 5))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    alpha = rng.integers(0, 256, (h, w, 1), dtype=np.uint8)
    if encoding == "mono8":
        pixels = rgb[:, :, :1]
        rgb = np.repeat(pixels, 3, axis=2)
    else:
        ordered = rgb[:, :, ::-1] if encoding.startswith("bgr") else rgb
        pixels = np.concatenate([ordered, alpha], axis=2) if encoding.endswith("a8") else ordered
    rows = pixels.reshape(h, -1)
    padded = np.concatenate([rows, np.full((h, pad), PAD_BYTE, dtype=np.uint8)], axis=1)
    return RawCase(rgb, encoding, rows.shape[1] + pad, padded.tobytes())


def foxglove_raw(case: RawCase) -> bytes:
    h, w = case.rgb.shape[:2]
    msg = PbRawImage(frame_id=FRAME, width=w, height=h, encoding=case.encoding, step=case.step)
    msg.data = case.data
    stamp(msg.timestamp)
    return msg.SerializeToString()


def ros_raw(case: RawCase) -> bytes:
    h, w = case.rgb.shape[:2]
    return encode_ros2.image(
        STAMP_NS, FRAME, height=h, width=w, encoding=case.encoding, step=case.step, data=case.data
    )


@given(raw_images())
def test_raw_image_round_trip_honours_encoding_and_step(case: RawCase) -> None:
    for data, decoder in (
        (foxglove_raw(case), fox("foxglove.RawImage")),
        (ros_raw(case), ros(ros2msg.IMAGE)),
    ):
        frame = decoder.decode(data, TOPIC, LOG_TIME)
        assert isinstance(frame, CameraFrame)
        assert frame.rgb.dtype == np.uint8
        assert frame.rgb.flags.c_contiguous
        np.testing.assert_array_equal(frame.rgb, case.rgb)
        assert (frame.topic, frame.frame_id, frame.stamp_ns, frame.log_time_ns) == (
            TOPIC, FRAME, STAMP_NS, LOG_TIME,
        )  # fmt: skip


@given(raw_images(), st.sampled_from([-1, 1]))
def test_raw_image_of_wrong_size_is_rejected_naming_sizes(case: RawCase, delta: int) -> None:
    h = case.rgb.shape[0]
    bad = RawCase(
        case.rgb, case.encoding, case.step, case.data[:-1] if delta < 0 else case.data + b"\0"
    )
    for data, decoder in (
        (foxglove_raw(bad), fox("foxglove.RawImage")),
        (ros_raw(bad), ros(ros2msg.IMAGE)),
    ):
        with pytest.raises(DecodeError, match=f"needs {h * case.step} bytes, got {len(bad.data)}"):
            decoder.decode(data, TOPIC, LOG_TIME)


def test_step_smaller_than_a_row_is_rejected() -> None:
    case = RawCase(np.zeros((2, 4, 3), np.uint8), "rgb8", 11, bytes(22))
    with pytest.raises(DecodeError, match="step 11"):
        fox("foxglove.RawImage").decode(foxglove_raw(case), TOPIC, LOG_TIME)


@pytest.mark.parametrize("encoding", ["16UC1", "32FC1", "mono16", "bayer_rggb8", ""])
def test_non_colour_encodings_are_not_images(encoding: str) -> None:
    data = encode_ros2.image(
        STAMP_NS, FRAME, height=2, width=2, encoding=encoding, step=8, data=bytes(16)
    )
    with pytest.raises(DecodeError, match="unsupported encoding"):
        ros(ros2msg.IMAGE).decode(data, TOPIC, LOG_TIME)
    msg = PbRawImage(width=2, height=2, encoding=encoding, step=8, data=bytes(16))
    with pytest.raises(DecodeError, match="unsupported encoding"):
        fox("foxglove.RawImage").decode(msg.SerializeToString(), TOPIC, LOG_TIME)


def test_decode_error_names_topic_and_time() -> None:
    with pytest.raises(DecodeError, match=f"{TOPIC} at log time {LOG_TIME} ns"):
        ros(ros2msg.IMAGE).decode(b"\x00\x01\x00\x00\x01", TOPIC, LOG_TIME)


# -- compressed images ----------------------------------------------------------------------------


def _encoded(rgb: np.ndarray, ext: str) -> bytes:
    ok, buf = cv2.imencode(ext, np.ascontiguousarray(rgb[:, :, ::-1]))
    assert ok
    return bytes(buf.tobytes())


def _smooth_image() -> np.ndarray:
    y, x = np.mgrid[0:24, 0:32]
    return np.stack([x * 8, y * 10, (x + y) * 4], axis=2).astype(np.uint8)


@pytest.mark.parametrize("encoding", ["foxglove", "ros2"])
def test_png_is_lossless_and_rgb(encoding: str) -> None:
    rgb = np.random.default_rng(1).integers(0, 256, (5, 7, 3), dtype=np.uint8)
    frame = _decode_compressed(encoding, "png", _encoded(rgb, ".png"))
    np.testing.assert_array_equal(frame.rgb, rgb)


@pytest.mark.parametrize("encoding", ["foxglove", "ros2"])
def test_jpeg_is_close_and_rgb_not_bgr(encoding: str) -> None:
    rgb = _smooth_image()
    frame = _decode_compressed(encoding, "jpeg", _encoded(rgb, ".jpg"))
    error = np.abs(frame.rgb.astype(int) - rgb.astype(int)).mean(axis=(0, 1))
    swapped = np.abs(frame.rgb[:, :, ::-1].astype(int) - rgb.astype(int)).mean(axis=(0, 1))
    assert error.max() < 6
    assert swapped.max() > 20


def _decode_compressed(encoding: str, fmt: str, data: bytes) -> CameraFrame:
    if encoding == "foxglove":
        msg = PbCompressedImage(frame_id=FRAME, format=fmt, data=data)
        stamp(msg.timestamp)
        out = fox("foxglove.CompressedImage").decode(msg.SerializeToString(), TOPIC, LOG_TIME)
    else:
        raw = encode_ros2.compressed_image(STAMP_NS, FRAME, fmt, data)
        out = ros(ros2msg.COMPRESSED_IMAGE).decode(raw, TOPIC, LOG_TIME)
    assert isinstance(out, CameraFrame)
    assert (out.frame_id, out.stamp_ns) == (FRAME, STAMP_NS)
    return out


@pytest.mark.parametrize("encoding", ["foxglove", "ros2"])
@pytest.mark.parametrize(
    "data", [b"", b"not an image at all", _encoded(_smooth_image(), ".png")[:40]]
)
def test_undecodable_compressed_images_raise(encoding: str, data: bytes) -> None:
    with pytest.raises(DecodeError):
        _decode_compressed(encoding, "png", data)


# -- point clouds ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class CloudCase:
    fields: list[tuple[str, int, str]]  # name, offset, numpy type code
    point_step: int
    height: int
    width: int
    row_step: int
    big_endian: bool
    data: bytes
    xyz: np.ndarray  # (N, 3) float32 expected, finite rows only
    intensity: np.ndarray | None


INT_RANGES = {"i1": (-128, 127), "u1": (0, 255), "i2": (-999, 999), "u2": (0, 1999),
              "i4": (-99999, 99999), "u4": (0, 99999)}  # fmt: skip


def _values(rng: np.random.Generator, code: str, shape: tuple[int, int], holes: bool) -> np.ndarray:
    if code in INT_RANGES:
        lo, hi = INT_RANGES[code]
        return rng.integers(lo, hi + 1, shape).astype(code)
    values = rng.normal(0, 50, shape).astype(code)
    if holes:
        values[rng.random(shape) < 0.2] = rng.choice([np.nan, np.inf, -np.inf])
    return values


@st.composite
def clouds(draw: st.DrawFn, organised: bool) -> CloudCase:
    """A random layout: field order, types, gaps, point padding, row padding, byte order."""
    extra = draw(st.lists(st.sampled_from(["intensity", "ring", "time"]), unique=True))
    names = ["x", "y", "z", *extra]
    names = draw(st.permutations(names))
    codes = {
        n: draw(st.sampled_from(["f4", "f8", "i2", "u2", "i4", "u1", "i1", "u4"])) for n in names
    }
    offset, fields = 0, []
    for n in names:
        offset += draw(st.integers(0, 3))
        fields.append((n, offset, codes[n]))
        offset += np.dtype(codes[n]).itemsize
    point_step = offset + draw(st.integers(0, 5))
    height = draw(st.integers(1, 4)) if organised else 1
    width = draw(st.integers(0, 12))
    row_step = width * point_step + (draw(st.integers(0, 7)) if organised else 0)
    big_endian = draw(st.booleans()) if organised else False
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    prefix = ">" if big_endian else "<"
    record = np.dtype({"names": [f[0] for f in fields], "formats": [prefix + f[2] for f in fields],
                       "offsets": [f[1] for f in fields], "itemsize": point_step})  # fmt: skip
    points = np.zeros((height, width), dtype=record)
    for n in names:
        points[n] = _values(rng, codes[n], (height, width), holes=n in "xyz")
    raw = np.frombuffer(points.tobytes(), np.uint8).reshape(height, width * point_step)
    rows = np.concatenate(
        [raw, np.full((height, row_step - raw.shape[1]), PAD_BYTE, np.uint8)], axis=1
    )
    flat = points.reshape(-1)
    with np.errstate(over="ignore"):
        xyz = np.stack([flat[n].astype(np.float32) for n in "xyz"], axis=1)
        keep = np.isfinite(xyz).all(axis=1)
        intensity = flat["intensity"].astype(np.float32)[keep] if "intensity" in names else None
    return CloudCase(
        fields,
        point_step,
        height,
        width,
        row_step,
        big_endian,
        rows.tobytes(),
        xyz[keep],
        intensity,
    )


def ros_cloud(case: CloudCase) -> bytes:
    fields = [ros2msg.PointField(n, off, ROS_DATATYPE[code]) for n, off, code in case.fields]
    return encode_ros2.point_cloud2(
        STAMP_NS, FRAME, height=case.height, width=case.width, fields=fields,
        point_step=case.point_step, row_step=case.row_step, data=case.data,
        is_bigendian=case.big_endian, is_dense=False,
    )  # fmt: skip


def foxglove_cloud(case: CloudCase, pose: tuple[list[float], list[float]] | None = None) -> bytes:
    msg = PbPointCloud(frame_id=FRAME, point_stride=case.point_step, data=case.data)
    stamp(msg.timestamp)
    for n, off, code in case.fields:
        msg.fields.add(name=n, offset=off, type=FOXGLOVE_NUMERIC_TYPE[code])
    if pose is not None:
        p, q = pose
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = p
        o = msg.pose.orientation
        o.x, o.y, o.z, o.w = q
    return msg.SerializeToString()


def _check_scan(scan: Any, case: CloudCase) -> None:
    assert isinstance(scan, LidarScan)
    assert scan.points.dtype == np.float32
    assert scan.points.shape == (len(case.xyz), 3)
    np.testing.assert_array_equal(scan.points, case.xyz)
    if case.intensity is None:
        assert scan.intensity is None
    else:
        assert scan.intensity is not None
        np.testing.assert_array_equal(scan.intensity, case.intensity)
    assert (scan.topic, scan.frame_id, scan.stamp_ns, scan.log_time_ns) == (
        TOPIC,
        FRAME,
        STAMP_NS,
        LOG_TIME,
    )


def test_numeric_type_tables_match_the_foxglove_enum() -> None:
    enum = PackedElementField.NumericType
    expected = {
        "u1": enum.Value("UINT8"), "i1": enum.Value("INT8"), "u2": enum.Value("UINT16"),
        "i2": enum.Value("INT16"), "u4": enum.Value("UINT32"), "i4": enum.Value("INT32"),
        "f4": enum.Value("FLOAT32"), "f8": enum.Value("FLOAT64"),
    }  # fmt: skip
    assert expected == FOXGLOVE_NUMERIC_TYPE


@settings(max_examples=150, suppress_health_check=[HealthCheck.too_slow])
@given(clouds(organised=True))
def test_point_cloud2_any_layout_row_padding_and_byte_order(case: CloudCase) -> None:
    _check_scan(ros(ros2msg.POINT_CLOUD2).decode(ros_cloud(case), TOPIC, LOG_TIME), case)


@settings(max_examples=150, suppress_health_check=[HealthCheck.too_slow])
@given(clouds(organised=False))
def test_foxglove_point_cloud_any_layout_and_stride(case: CloudCase) -> None:
    _check_scan(fox("foxglove.PointCloud").decode(foxglove_cloud(case), TOPIC, LOG_TIME), case)


def test_point_cloud_signed_fields_are_not_read_as_unsigned() -> None:
    values = np.array([[-3, -2, -1]], dtype="<i2")
    case = CloudCase([("x", 0, "i2"), ("y", 2, "i2"), ("z", 4, "i2")], 6, 1, 1, 6, False,
                     values.tobytes(), values.astype(np.float32), None)  # fmt: skip
    _check_scan(ros(ros2msg.POINT_CLOUD2).decode(ros_cloud(case), TOPIC, LOG_TIME), case)
    _check_scan(fox("foxglove.PointCloud").decode(foxglove_cloud(case), TOPIC, LOG_TIME), case)


def _xyz_case(xyz: np.ndarray) -> CloudCase:
    xyz = xyz.astype("<f4")
    fields = [("x", 0, "f4"), ("y", 4, "f4"), ("z", 8, "f4")]
    return CloudCase(fields, 12, 1, len(xyz), 12 * len(xyz), False, xyz.tobytes(), xyz, None)


def test_foxglove_point_cloud_pose_moves_points_into_its_frame() -> None:
    local = np.random.default_rng(2).normal(size=(20, 3)).astype(np.float32)
    q = np.array([0.1, -0.3, 0.5, 0.8])
    q /= np.linalg.norm(q)
    t = np.array([1.0, -2.0, 0.5])
    pose = Transform("parent", "child", 0, t, q).matrix()
    expected = (local.astype(np.float64) @ pose[:3, :3].T + pose[:3, 3]).astype(np.float32)
    scan = fox("foxglove.PointCloud").decode(
        foxglove_cloud(_xyz_case(local), (list(t), list(q))), TOPIC, 0
    )
    assert isinstance(scan, LidarScan)
    np.testing.assert_allclose(scan.points, expected, rtol=1e-6, atol=1e-5)


@pytest.mark.parametrize("q", [[0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 0.0]])
def test_identity_or_unset_pose_leaves_points(q: list[float]) -> None:
    local = np.random.default_rng(3).normal(size=(5, 3)).astype(np.float32)
    scan = fox("foxglove.PointCloud").decode(
        foxglove_cloud(_xyz_case(local), ([0, 0, 0], q)), TOPIC, 0
    )
    assert isinstance(scan, LidarScan)
    np.testing.assert_array_equal(scan.points, local)


def test_cloud_without_xyz_is_rejected() -> None:
    case = CloudCase(
        [("x", 0, "f4"), ("y", 4, "f4")], 8, 1, 1, 8, False, bytes(8), np.zeros((0, 3)), None
    )
    with pytest.raises(DecodeError, match="no z field"):
        ros(ros2msg.POINT_CLOUD2).decode(ros_cloud(case), TOPIC, 0)


@pytest.mark.parametrize(
    ("point_step", "row_step", "n_bytes", "reason"),
    [
        (12, 24, 23, "needs 24 bytes, got 23"),
        (12, 24, 25, "needs 24 bytes, got 25"),
        (12, 23, 23, "row step 23"),
        (10, 20, 20, "overruns"),
        (0, 0, 0, "point step 0"),
    ],
)
def test_inconsistent_cloud_sizes_are_rejected(
    point_step: int, row_step: int, n_bytes: int, reason: str
) -> None:
    fields = [("x", 0, "f4"), ("y", 4, "f4"), ("z", 8, "f4")]
    case = CloudCase(
        fields, point_step, 1, 2, row_step, False, bytes(n_bytes), np.zeros((0, 3)), None
    )
    with pytest.raises(DecodeError, match=reason):
        ros(ros2msg.POINT_CLOUD2).decode(ros_cloud(case), TOPIC, 0)


def test_foxglove_cloud_data_must_be_whole_points() -> None:
    case = _xyz_case(np.zeros((2, 3)))
    bad = CloudCase(case.fields, 12, 1, 2, 24, False, case.data[:-1], case.xyz, None)
    with pytest.raises(DecodeError, match="whole number of 12-byte points"):
        fox("foxglove.PointCloud").decode(foxglove_cloud(bad), TOPIC, 0)


# -- calibration, transforms, boxes -----------------------------------------------------------


def _calibration() -> CameraCalibration:
    rng = np.random.default_rng(4)
    return CameraCalibration(
        frame_id="camera_front", width=1242, height=375,
        K=rng.normal(size=(3, 3)), P=rng.normal(size=(3, 4)), R=rng.normal(size=(3, 3)),
        D=rng.normal(size=5), distortion_model="plumb_bob",
    )  # fmt: skip


def _check_calibration(out: Any, calib: CameraCalibration) -> None:
    assert isinstance(out, CameraCalibration)
    assert (out.frame_id, out.width, out.height, out.distortion_model) == (
        calib.frame_id, calib.width, calib.height, calib.distortion_model,
    )  # fmt: skip
    for name, shape in (("K", (3, 3)), ("P", (3, 4)), ("R", (3, 3)), ("D", (5,))):
        value = getattr(out, name)
        assert value.dtype == np.float64
        assert value.shape == shape
        np.testing.assert_array_equal(value, getattr(calib, name))


def test_camera_info_round_trip() -> None:
    calib = _calibration()
    out = ros(ros2msg.CAMERA_INFO).decode(encode_ros2.camera_info(STAMP_NS, calib), TOPIC, 0)
    _check_calibration(out, calib)


def test_foxglove_calibration_round_trip() -> None:
    calib = _calibration()
    msg = PbCalibration(
        frame_id=calib.frame_id, width=calib.width, height=calib.height,
        distortion_model=calib.distortion_model, D=list(calib.D), K=list(calib.K.ravel()),
        R=list(calib.R.ravel()), P=list(calib.P.ravel()),
    )  # fmt: skip
    _check_calibration(
        fox("foxglove.CameraCalibration").decode(msg.SerializeToString(), TOPIC, 0), calib
    )


def test_foxglove_calibration_with_wrong_k_size_is_rejected() -> None:
    msg = PbCalibration(width=2, height=2, K=[1.0] * 8)
    with pytest.raises(DecodeError, match="K has 8 values, expected 9"):
        fox("foxglove.CameraCalibration").decode(msg.SerializeToString(), TOPIC, 0)


def _transforms() -> list[Transform]:
    return [
        Transform(
            "base_link", "lidar_top", 5, np.array([1.0, 2.0, 3.0]), np.array([0.0, 0.0, 0.6, 0.8])
        ),
        Transform(
            "base_link",
            "camera_front",
            7,
            np.array([-1.0, 0.5, 0.0]),
            np.array([0.5, -0.5, 0.5, -0.5]),
        ),
    ]


def _check_transforms(out: Any, expected: list[Transform]) -> None:
    assert isinstance(out, list)
    assert len(out) == len(expected)
    for got, want in zip(out, expected, strict=True):
        assert (got.parent_frame, got.child_frame, got.stamp_ns, got.static) == (
            want.parent_frame, want.child_frame, want.stamp_ns, False,
        )  # fmt: skip
        np.testing.assert_array_equal(got.translation, want.translation)
        np.testing.assert_allclose(got.rotation, want.rotation, atol=1e-12)


def test_tf_message_round_trip() -> None:
    out = ros(ros2msg.TF_MESSAGE).decode(encode_ros2.tf_message(_transforms()), TOPIC, 0)
    _check_transforms(out, _transforms())


def _pb_transform(t: Transform, target: Any) -> None:
    target.parent_frame_id, target.child_frame_id = t.parent_frame, t.child_frame
    stamp(target.timestamp, t.stamp_ns)
    target.translation.x, target.translation.y, target.translation.z = t.translation
    target.rotation.x, target.rotation.y, target.rotation.z, target.rotation.w = t.rotation


def test_foxglove_frame_transforms_round_trip() -> None:
    msg = PbFrameTransforms()
    for t in _transforms():
        _pb_transform(t, msg.transforms.add())
    _check_transforms(
        fox("foxglove.FrameTransforms").decode(msg.SerializeToString(), TOPIC, 0), _transforms()
    )
    single = PbFrameTransform()
    _pb_transform(_transforms()[1], single)
    _check_transforms(
        fox("foxglove.FrameTransform").decode(single.SerializeToString(), TOPIC, 0),
        _transforms()[1:],
    )


def test_frame_transform_without_rotation_is_identity_and_zero_rotation_is_rejected() -> None:
    msg = PbFrameTransform(parent_frame_id="a", child_frame_id="b")
    out = fox("foxglove.FrameTransform").decode(msg.SerializeToString(), TOPIC, 0)
    assert isinstance(out, list)
    np.testing.assert_array_equal(out[0].rotation, [0, 0, 0, 1])
    msg.rotation.x = 0.0  # present but all zero
    with pytest.raises(DecodeError, match="quaternion"):
        fox("foxglove.FrameTransform").decode(msg.SerializeToString(), TOPIC, 0)


def _boxes() -> Boxes:
    return Boxes.create(
        [[1.5, 2.0, 30.25, 80.0], [100.0, 50.0, 120.0, 110.5]],
        score=[0.9, 1.0], track_id=[0, 42], source=[BoxSource.RGB, BoxSource.TRUTH],
        range_m=[0.0, 12.5], visibility=[0.0, 0.75],
    )  # fmt: skip


def _check_boxes(out: Any, boxes: Boxes) -> None:
    assert isinstance(out, BoxesMessage)
    assert (out.topic, out.frame_id, out.stamp_ns, out.log_time_ns) == (
        TOPIC,
        FRAME,
        STAMP_NS,
        LOG_TIME,
    )
    for name in ("xyxy", "score", "track_id", "source", "range_m", "visibility"):
        np.testing.assert_array_equal(getattr(out.boxes, name), getattr(boxes, name))


@pytest.mark.parametrize("boxes", [_boxes(), Boxes.empty()])
def test_pedestrian_boxes_round_trip(boxes: Boxes) -> None:
    raw = encode_ros2.pedestrian_boxes(STAMP_NS, FRAME, boxes)
    _check_boxes(ros(ros2msg.PEDESTRIAN_BOXES).decode(raw, TOPIC, LOG_TIME), boxes)
    pb = PbBoxes(frame_id=FRAME)
    stamp(pb.timestamp)
    for i in range(len(boxes)):
        x0, y0, x1, y1 = boxes.xyxy[i]
        pb.boxes.add(track_id=int(boxes.track_id[i]), x_min=x0, y_min=y0, x_max=x1, y_max=y1,
                     score=boxes.score[i], source=int(boxes.source[i]), range_m=boxes.range_m[i],
                     visibility=boxes.visibility[i])  # fmt: skip
    _check_boxes(
        fox("mcaptools.PedestrianBoxes").decode(pb.SerializeToString(), TOPIC, LOG_TIME), boxes
    )


def test_boxes_with_unparsable_schema_raise_decode_error() -> None:
    d = decoder_for("cdr", ros2msg.PEDESTRIAN_BOXES, "ros2msg", b"this is not a ros2msg %%%")
    assert d is not None
    with pytest.raises(DecodeError, match="cannot be parsed"):
        d.decode(encode_ros2.pedestrian_boxes(0, FRAME, _boxes()), TOPIC, 0)


# -- cross-checks against mcap_ros2 -----------------------------------------------------------


def _ros_messages() -> list[tuple[str, dict[str, Any]]]:
    """One message of each type as mcap_ros2 dicts (serialised by mcap_ros2's own writer)."""
    header = {"stamp": {"sec": 1_700_000_000, "nanosec": 123_456_789}, "frame_id": FRAME}
    rng = np.random.default_rng(5)
    pixels = rng.integers(0, 256, 3 * 5 * 4 + 3 * 2, dtype=np.uint8).tobytes()  # step 15 + 2 pad
    cloud = np.zeros((2, 3), dtype=[("x", ">f8"), ("y", ">f8"), ("z", ">f8"), ("intensity", ">u2")])
    for n in ("x", "y", "z"):
        cloud[n] = rng.normal(size=(2, 3))
    cloud["intensity"] = rng.integers(0, 60000, (2, 3))
    rows = np.frombuffer(cloud.tobytes(), np.uint8).reshape(2, -1)
    cloud_bytes = np.concatenate([rows, np.zeros((2, 4), np.uint8)], axis=1).tobytes()
    calib = _calibration()
    t = _transforms()[0]
    translation = dict(zip("xyz", t.translation, strict=True))
    rotation = dict(zip("xyzw", t.rotation, strict=True))
    return [
        (ros2msg.IMAGE, {"header": header, "height": 3, "width": 5, "encoding": "bgr8",
                         "is_bigendian": 0, "step": 17, "data": pixels[: 3 * 17]}),
        (ros2msg.COMPRESSED_IMAGE, {"header": header, "format": "png",
                                    "data": _encoded(_smooth_image(), ".png")}),
        (ros2msg.POINT_CLOUD2, {"header": header, "height": 2, "width": 3, "fields": [
            {"name": "x", "offset": 0, "datatype": 8, "count": 1},
            {"name": "y", "offset": 8, "datatype": 8, "count": 1},
            {"name": "z", "offset": 16, "datatype": 8, "count": 1},
            {"name": "intensity", "offset": 24, "datatype": 4, "count": 1}],
            "is_bigendian": True, "point_step": 26, "row_step": 82, "data": cloud_bytes,
            "is_dense": True}),
        (ros2msg.CAMERA_INFO, {"header": header, "height": calib.height, "width": calib.width,
                               "distortion_model": calib.distortion_model, "d": list(calib.D),
                               "k": list(calib.K.ravel()), "r": list(calib.R.ravel()),
                               "p": list(calib.P.ravel()), "binning_x": 0, "binning_y": 0,
                               "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0,
                                       "do_rectify": False}}),
        (ros2msg.TF_MESSAGE, {"transforms": [{"header": {"stamp": {"sec": 0, "nanosec": 5},
                                                         "frame_id": t.parent_frame},
                                              "child_frame_id": t.child_frame,
                                              "transform": {"translation": translation,
                                                            "rotation": rotation}}]}),
        (ros2msg.PEDESTRIAN_BOXES, {"header": header, "boxes": [
            {"track_id": 42, "x_min": 1.0, "y_min": 2.0, "x_max": 3.0, "y_max": 4.0, "score": 0.5,
             "source": 3, "range_m": 7.25, "visibility": 0.5}]}),
    ]  # fmt: skip


def _mcap_ros2_round_trip() -> list[tuple[str, bytes, Any]]:
    """(schema, raw CDR, mcap_ros2-decoded message) of each message via an MCAP file."""
    buf = io.BytesIO()
    writer = Ros2Writer(buf)
    for i, (name, msg) in enumerate(_ros_messages()):
        schema = writer.register_msgdef(name, ros2msg.full_definition(name))
        writer.write_message(f"/t{i}", schema, msg, log_time=i)
    writer.finish()  # type: ignore[no-untyped-call]
    buf.seek(0)
    reader = make_reader(buf, decoder_factories=[Ros2DecoderFactory()])
    out = []
    for record, _, message, decoded in reader.iter_decoded_messages():
        assert record is not None
        out.append((record.name, message.data, decoded))
    return out


def test_ros2_messages_written_by_mcap_ros2_decode_like_mcap_ros2_does() -> None:
    seen = set()
    for name, raw, ref in _mcap_ros2_round_trip():
        out = ros(name).decode(raw, TOPIC, LOG_TIME)
        CROSS_CHECKS[name](out, ref)
        seen.add(name)
    assert seen == set(ROS2_SCHEMAS)


def _ns(stamp_msg: Any) -> int:
    return int(stamp_msg.sec) * 1_000_000_000 + int(stamp_msg.nanosec)


def _cross_image(out: Any, ref: Any) -> None:
    assert out.stamp_ns == _ns(ref.header.stamp)
    if hasattr(ref, "format"):
        bgr = cv2.imdecode(np.frombuffer(ref.data, np.uint8), cv2.IMREAD_COLOR)
        assert bgr is not None
        decoded = bgr[:, :, ::-1]
    else:
        rows = np.frombuffer(ref.data, np.uint8).reshape(ref.height, ref.step)
        decoded = rows[:, : ref.width * 3].reshape(ref.height, ref.width, 3)[:, :, ::-1]
    np.testing.assert_array_equal(out.rgb, decoded)


def _cross_cloud(out: Any, ref: Any) -> None:
    names = [f.name for f in ref.fields]
    fmt = {8: ">f8", 4: ">u2"}
    record = np.dtype({"names": names, "formats": [fmt[f.datatype] for f in ref.fields],
                       "offsets": [f.offset for f in ref.fields],
                       "itemsize": ref.point_step})  # fmt: skip
    rows = np.frombuffer(ref.data, np.uint8).reshape(ref.height, ref.row_step)
    pts = np.ascontiguousarray(rows[:, : ref.width * ref.point_step]).view(record).reshape(-1)
    np.testing.assert_array_equal(
        out.points, np.stack([pts[n] for n in "xyz"], axis=1).astype(np.float32)
    )
    np.testing.assert_array_equal(out.intensity, pts["intensity"].astype(np.float32))
    assert (out.frame_id, out.stamp_ns) == (ref.header.frame_id, _ns(ref.header.stamp))


def _cross_calibration(out: Any, ref: Any) -> None:
    np.testing.assert_array_equal(out.K.ravel(), ref.k)
    np.testing.assert_array_equal(out.R.ravel(), ref.r)
    np.testing.assert_array_equal(out.P.ravel(), ref.p)
    np.testing.assert_array_equal(out.D, ref.d)
    assert (out.width, out.height, out.distortion_model) == (
        ref.width,
        ref.height,
        ref.distortion_model,
    )


def _cross_tf(out: Any, ref: Any) -> None:
    assert len(out) == len(ref.transforms)
    for got, want in zip(out, ref.transforms, strict=True):
        assert (got.parent_frame, got.child_frame) == (want.header.frame_id, want.child_frame_id)
        assert got.stamp_ns == _ns(want.header.stamp)
        tr, rot = want.transform.translation, want.transform.rotation
        np.testing.assert_array_equal(got.translation, [tr.x, tr.y, tr.z])
        np.testing.assert_allclose(got.rotation, [rot.x, rot.y, rot.z, rot.w])


def _cross_boxes(out: Any, ref: Any) -> None:
    assert out.stamp_ns == _ns(ref.header.stamp)
    b = ref.boxes[0]
    np.testing.assert_array_equal(out.boxes.xyxy, [[b.x_min, b.y_min, b.x_max, b.y_max]])
    assert (out.boxes.track_id[0], out.boxes.source[0], out.boxes.score[0]) == (
        b.track_id,
        b.source,
        b.score,
    )
    assert (out.boxes.range_m[0], out.boxes.visibility[0]) == (b.range_m, b.visibility)


CROSS_CHECKS: dict[str, Callable[[Any, Any], None]] = {
    ros2msg.IMAGE: _cross_image,
    ros2msg.COMPRESSED_IMAGE: _cross_image,
    ros2msg.POINT_CLOUD2: _cross_cloud,
    ros2msg.CAMERA_INFO: _cross_calibration,
    ros2msg.TF_MESSAGE: _cross_tf,
    ros2msg.PEDESTRIAN_BOXES: _cross_boxes,
}


def _our_encoding(name: str, msg: dict[str, Any]) -> bytes:
    """The same message through this package's fast encoders."""
    h = msg.get("header", {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": ""})
    ns = _ns(type("S", (), h["stamp"]))
    if name == ros2msg.IMAGE:
        return encode_ros2.image(ns, h["frame_id"], height=msg["height"], width=msg["width"],
                                    encoding=msg["encoding"], step=msg["step"],
                                    data=msg["data"])  # fmt: skip
    if name == ros2msg.COMPRESSED_IMAGE:
        return encode_ros2.compressed_image(ns, h["frame_id"], msg["format"], msg["data"])
    if name == ros2msg.POINT_CLOUD2:
        fields = [
            ros2msg.PointField(f["name"], f["offset"], f["datatype"], f["count"])
            for f in msg["fields"]
        ]
        return encode_ros2.point_cloud2(
            ns, h["frame_id"], height=msg["height"], width=msg["width"], fields=fields,
            point_step=msg["point_step"], row_step=msg["row_step"], data=msg["data"],
            is_bigendian=msg["is_bigendian"], is_dense=msg["is_dense"],
        )  # fmt: skip
    if name == ros2msg.CAMERA_INFO:
        return encode_ros2.camera_info(ns, replace(_calibration(), frame_id=h["frame_id"]))
    if name == ros2msg.TF_MESSAGE:
        return encode_ros2.tf_message(_transforms()[:1])
    b = msg["boxes"][0]
    boxes = Boxes.create([[b["x_min"], b["y_min"], b["x_max"], b["y_max"]]], score=[b["score"]],
                         track_id=[b["track_id"]], source=[b["source"]], range_m=[b["range_m"]],
                         visibility=[b["visibility"]])  # fmt: skip
    return encode_ros2.pedestrian_boxes(ns, h["frame_id"], boxes)


@pytest.mark.parametrize("index", range(len(ROS2_SCHEMAS)))
def test_fast_encoders_match_mcap_ros2_serializer_byte_for_byte(index: int) -> None:
    name, msg = _ros_messages()[index]
    reference = serialize_dynamic(name, ros2msg.full_definition(name))[name](msg)
    assert _our_encoding(name, msg) == reference


def test_full_definition_lists_each_dependency_once_with_rosbag2_separators() -> None:
    text = ros2msg.full_definition(ros2msg.TF_MESSAGE)
    blocks = text.split("=" * 80 + "\n")
    assert blocks[0] == "geometry_msgs/TransformStamped[] transforms\n"
    names = [b.splitlines()[0] for b in blocks[1:]]
    assert sorted(names) == sorted(set(names))
    assert set(names) == {f"MSG: {n}" for n in (
        "geometry_msgs/TransformStamped", "std_msgs/Header", "builtin_interfaces/Time",
        "geometry_msgs/Transform", "geometry_msgs/Vector3",
        "geometry_msgs/Quaternion")}  # fmt: skip


# -- malformed input: DecodeError and nothing else ------------------------------------------------


def _valid_ros_messages() -> list[tuple[str, bytes]]:
    return [(name, raw) for name, raw, _ in _mcap_ros2_round_trip()]


VALID_ROS = _valid_ros_messages()


@pytest.mark.parametrize(("name", "raw"), VALID_ROS, ids=[n for n, _ in VALID_ROS])
def test_every_truncation_of_a_ros2_message_raises_decode_error(name: str, raw: bytes) -> None:
    decoder = ros(name)
    decoder.decode(raw, TOPIC, 0)
    step = max(1, len(raw) // 200)
    for cut in range(0, len(raw), step):
        with pytest.raises(DecodeError):
            decoder.decode(raw[:cut], TOPIC, 0)


def _valid_foxglove_messages() -> list[tuple[str, bytes]]:
    case = RawCase(np.zeros((2, 2, 3), np.uint8), "rgb8", 6, bytes(12))
    calib = PbCalibration(width=2, height=2, K=[1.0] * 9, P=[1.0] * 12)
    tfs = PbFrameTransforms()
    _pb_transform(_transforms()[0], tfs.transforms.add())
    boxes = PbBoxes(frame_id=FRAME)
    boxes.boxes.add(x_max=3.0)
    png = PbCompressedImage(format="png", data=_encoded(_smooth_image(), ".png"))
    return [
        ("foxglove.RawImage", foxglove_raw(case)),
        ("foxglove.CompressedImage", png.SerializeToString()),
        ("foxglove.PointCloud", foxglove_cloud(_xyz_case(np.ones((3, 3))))),
        ("foxglove.CameraCalibration", calib.SerializeToString()),
        ("foxglove.FrameTransform", tfs.transforms[0].SerializeToString()),
        ("foxglove.FrameTransforms", tfs.SerializeToString()),
        ("mcaptools.PedestrianBoxes", boxes.SerializeToString()),
    ]  # fmt: skip


VALID_FOXGLOVE = _valid_foxglove_messages()


@pytest.mark.parametrize(("name", "raw"), VALID_FOXGLOVE, ids=[n for n, _ in VALID_FOXGLOVE])
def test_foxglove_message_cut_inside_its_last_field_raises_decode_error(
    name: str, raw: bytes
) -> None:
    decoder = fox(name)
    decoder.decode(raw, TOPIC, 0)
    with pytest.raises(DecodeError):
        decoder.decode(raw[:-1], TOPIC, 0)


ALL_DECODERS = [(n, fox(n)) for n in FOXGLOVE_SCHEMAS] + [(n, ros(n)) for n in ROS2_SCHEMAS]
VALID = VALID_FOXGLOVE + VALID_ROS


def _decode_or_decode_error(decoder: Decoder, data: bytes) -> None:
    with contextlib.suppress(DecodeError):
        decoder.decode(data, TOPIC, 0)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(ALL_DECODERS), st.binary(max_size=200))
def test_random_bytes_raise_only_decode_error(entry: tuple[str, Decoder], data: bytes) -> None:
    _decode_or_decode_error(entry[1], data)


@settings(max_examples=300, deadline=None)
@given(
    st.sampled_from(VALID),
    st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 255)), min_size=1, max_size=6),
)
def test_corrupted_valid_messages_raise_only_decode_error(
    entry: tuple[str, bytes], edits: list[tuple[int, int]]
) -> None:
    name, raw = entry
    data = bytearray(raw)
    for pos, value in edits:
        data[pos % len(data)] = value
    decoder = fox(name) if name in FOXGLOVE_SCHEMAS else ros(name)
    _decode_or_decode_error(decoder, bytes(data))


def _big_endian_cdr(name: str, msg: dict[str, Any]) -> bytes:
    """`msg` serialised by mcap_ros2 in big-endian CDR (encapsulation kind CDR_BE)."""
    from mcap_ros2._cdr import CdrWriter, EncapsulationKind
    from mcap_ros2._dynamic import _for_each_msgdef, _write_complex_type

    msgdefs: dict[str, Any] = {}
    _for_each_msgdef(
        name,
        ros2msg.full_definition(name),
        lambda full, short, d: msgdefs.update({full: d, short: d}),
    )
    out = io.BytesIO()
    _write_complex_type(
        name, msgdefs[name].fields, msgdefs, msg, CdrWriter(out, EncapsulationKind.CDR_BE)
    )
    return out.getvalue()


@pytest.mark.parametrize("index", range(len(ROS2_SCHEMAS)))
def test_big_endian_cdr_messages_decode_like_little_endian_ones(index: int) -> None:
    name, msg = _ros_messages()[index]
    little = serialize_dynamic(name, ros2msg.full_definition(name))[name](msg)
    big = _big_endian_cdr(name, msg)
    assert big[1] == 0 and big != little
    a, b = ros(name).decode(little, TOPIC, 0), ros(name).decode(big, TOPIC, 0)
    for x, y in zip(
        a if isinstance(a, list) else [a], b if isinstance(b, list) else [b], strict=True
    ):
        for field in vars(x):
            got, want = getattr(y, field), getattr(x, field)
            if isinstance(want, Boxes):
                got, want = vars(got), vars(want)
            np.testing.assert_equal(got, want)
