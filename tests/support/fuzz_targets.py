"""Fuzz targets shared by tests/test_fuzz.py (hypothesis, in CI) and benchmarks/fuzz.py (10k+).

A *decoder target* is one (encoding, schema) pair that `decoder_for` accepts, with valid
encoded messages to mutate. Its property (`check_decoder`): `decode` (and `header`, where the
decoder has one) either returns a well-formed value -- arrays of the declared shape and dtype,
finite where the vocabulary promises it, a header that agrees with the decoded image -- or
raises `DecodeError`; nothing else, and within `HANG_S`.

A *file target* is one small MCAP log (encoding x compression x chunked x indexed). Its
property (`check_file`): `LogReader` survey + stream + decode + decode_header over the bytes
either raises an `mcaptools.errors` error or ends, with `truncated` set and `decode_errors`
counted where it had to, every decoded value well-formed.

`mutate` makes the inputs: bit flips, byte sets, "interesting" integers over length fields,
inserts, deletes, truncations, duplicated slices and random bytes.
"""

from __future__ import annotations

import io
import math
import random
import struct
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration as PbCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage as PbCompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform as PbFrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms as PbFrameTransforms
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud as PbPointCloud
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage as PbRawImage
from mcap.reader import make_reader
from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as McapWriter

from mcaptools.errors import DecodeError, McapToolsError
from mcaptools.io import ros2msg
from mcaptools.io.decode import Decoded, Decoder, decoder_for, ros2
from mcaptools.io.encode import ros2 as encode_ros2
from mcaptools.io.read import LogReader, RawMessage
from mcaptools.io.sensorlog import SensorLogWriter
from mcaptools.schemas.mcaptools.pedestrian_boxes_pb2 import PedestrianBoxes as PbBoxes
from mcaptools.types import (
    Boxes,
    BoxesMessage,
    CameraCalibration,
    CameraFrame,
    ImageHeader,
    LidarScan,
    Transform,
)
from tests.support import images
from tests.support.image_mutations import mutate_image

TOPIC = "/fuzz/topic"
LOG_TIME_NS = 42
STAMP_NS = 1_700_000_000_123_456_789
FRAME = "fuzz_frame"
HANG_S = 5.0
"""A case that takes longer than this hangs (a valid small message decodes in < 5 ms)."""
MAX_IMAGE_PIXELS = 1 << 26
"""No decoded image this large can come out of the few-KiB messages fuzzed here."""
UNIT_NORM_TOL = 1e-6
INTERESTING_U32 = (0, 1, 2, 3, 4, 7, 8, 0x7F, 0x80, 0xFF, 0x100, 0x7FFF, 0x8000, 0xFFFF,
                   0x10000, 0x7FFFFFFF, 0x80000000, 0xFFFFFFFE, 0xFFFFFFFF)  # fmt: skip
"""Values for length and size fields: zero, off by one, sign and width boundaries."""
MAX_MUTATIONS = 6


class FuzzError(AssertionError):
    """A target broke its property: an exception of the wrong kind, a malformed value, a hang."""


# -- valid messages -------------------------------------------------------------------------------


def _stamp(msg_field: Any, ns: int = STAMP_NS) -> None:
    msg_field.seconds, msg_field.nanos = divmod(ns, 1_000_000_000)


def _rgb(h: int, w: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)


def _encoded(rgb: np.ndarray, ext: str) -> bytes:
    ok, buf = cv2.imencode(ext, np.ascontiguousarray(rgb[:, :, ::-1]))
    assert ok
    return bytes(buf.tobytes())


def _exif_rotated(jpeg: bytes) -> bytes:
    """`jpeg` with an EXIF APP1 segment whose orientation tag (6) says: rotate 90 degrees."""
    entry = struct.pack("<HHHII", 1, EXIF_ORIENTATION_TAG, EXIF_SHORT, 1, EXIF_ROTATE_90)
    tiff = b"II*\x00" + struct.pack("<I", 8) + entry + struct.pack("<I", 0)
    app1 = b"\xff\xe1" + struct.pack(">H", 2 + 6 + len(tiff)) + b"Exif\x00\x00" + tiff
    return jpeg[:2] + app1 + jpeg[2:]


EXIF_ORIENTATION_TAG, EXIF_SHORT, EXIF_ROTATE_90 = 0x0112, 3, 6


def _encoded_with(pixels: np.ndarray, ext: str, *params: int) -> bytes:
    ok, buf = cv2.imencode(ext, pixels, list(params))
    assert ok
    return bytes(buf.tobytes())


COMPRESSED = (
    ("png", _encoded(_rgb(6, 8), ".png")),
    ("jpeg", _encoded(_rgb(8, 16, 1), ".jpg")),
    ("jpeg", _exif_rotated(_encoded(_rgb(4, 12, 2), ".jpg"))),
    ("webp", _encoded(_rgb(5, 7, 3), ".webp")),
    ("png", _encoded_with(_rgb(5, 9, 4)[:, :, 0].astype(np.uint16) * 257, ".png")),
    ("png", images.palette_png(11, 6, 4, transparent=True)[0]),
    ("png", images.png(_rgb(9, 10, 5), 8, 2, interlace=True, idat_chunks=2)),
    ("jpeg", _encoded_with(_rgb(16, 24, 6), ".jpg", cv2.IMWRITE_JPEG_PROGRESSIVE, 1)),
    ("jpeg", _encoded_with(_rgb(9, 13, 7)[:, :, 0].copy(), ".jpg")),
    ("jpeg", _encoded_with(_rgb(16, 32, 8), ".jpg", cv2.IMWRITE_JPEG_RST_INTERVAL, 1,
                           cv2.IMWRITE_JPEG_SAMPLING_FACTOR, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_420)),
    ("webp", _encoded_with(_rgb(6, 9, 9), ".webp", cv2.IMWRITE_WEBP_QUALITY, 101)),
)  # fmt: skip
"""Seeds of the compressed-image targets: colour, grey 16-bit, palette and interlaced PNG;
baseline, EXIF-rotated, progressive, grey and 4:2:0 JPEG with restart markers; lossy and
lossless WebP."""
RAW_LAYOUTS = (("rgb8", 4, 3, 12), ("bgra8", 3, 2, 13), ("mono8", 5, 4, 7))
"""(encoding, width, height, step): packed rows, padded rows."""
CHANNELS = {"rgb8": 3, "bgr8": 3, "mono8": 1, "bgra8": 4, "rgba8": 4}


def _raw_data(encoding: str, width: int, height: int, step: int) -> bytes:
    assert step >= width * CHANNELS[encoding]
    return bytes(np.random.default_rng(width).integers(0, 256, height * step, dtype=np.uint8))


def _cloud_bytes(n: int, big_endian: bool = False, fields: int = 4) -> bytes:
    rng = np.random.default_rng(n)
    return rng.normal(0, 10, (n, fields)).astype(">f4" if big_endian else "<f4").tobytes()


def _transforms() -> list[Transform]:
    q = np.array([0.0, 0.0, np.sin(0.3), np.cos(0.3)])
    return [
        Transform("base_link", "lidar_top", STAMP_NS, np.array([0.1, 0.0, 1.8]), q),
        Transform("base_link", "camera", STAMP_NS + 5, np.array([1.0, -0.5, 1.2]), q[[3, 0, 1, 2]]),
    ]


def _calibration() -> CameraCalibration:
    K = np.array([[50.0, 0, 8], [0, 50.0, 6], [0, 0, 1]])
    D = np.array([0.01, -0.02, 0.0, 0.0, 0.001])
    return CameraCalibration(
        FRAME, 16, 12, K, np.hstack([K, np.zeros((3, 1))]), np.eye(3), D, "plumb_bob"
    )


def _boxes(n: int) -> Boxes:
    xyxy = np.array([[1.0 + i, 2.0, 5.0 + i, 9.5] for i in range(n)]).reshape(-1, 4)
    return Boxes.create(
        xyxy,
        score=np.linspace(0.5, 0.9, n),
        track_id=np.arange(1, n + 1),
        source=np.arange(n) % 6,
        range_m=np.full(n, 7.5),
    )


def _foxglove_seeds() -> dict[str, list[bytes]]:
    raw = []
    for encoding, w, h, step in RAW_LAYOUTS:
        msg = PbRawImage(
            frame_id=FRAME,
            width=w,
            height=h,
            encoding=encoding,
            step=step,
            data=_raw_data(encoding, w, h, step),
        )
        _stamp(msg.timestamp)
        raw.append(msg.SerializeToString())
    compressed = []
    for fmt, data in COMPRESSED:
        cmsg = PbCompressedImage(frame_id=FRAME, format=fmt, data=data)
        _stamp(cmsg.timestamp)
        compressed.append(cmsg.SerializeToString())
    clouds = []
    for n, pose in ((6, False), (3, True)):
        pc = PbPointCloud(frame_id=FRAME, point_stride=16, data=_cloud_bytes(n))
        _stamp(pc.timestamp)
        for i, name in enumerate(("x", "y", "z", "intensity")):
            pc.fields.add(name=name, offset=4 * i, type=PackedElementField.FLOAT32)
        if pose:
            pc.pose.position.x, pc.pose.orientation.z, pc.pose.orientation.w = 1.0, 0.6, 0.8
        clouds.append(pc.SerializeToString())
    c = _calibration()
    calib = PbCalibration(
        frame_id=FRAME,
        width=c.width,
        height=c.height,
        distortion_model="plumb_bob",
        D=c.D.tolist(),
        K=c.K.ravel().tolist(),
        R=c.R.ravel().tolist(),
        P=c.P.ravel().tolist(),
    )
    _stamp(calib.timestamp)
    tfs = PbFrameTransforms()
    for t in _transforms():
        ft = tfs.transforms.add(parent_frame_id=t.parent_frame, child_frame_id=t.child_frame)
        _stamp(ft.timestamp, t.stamp_ns)
        ft.translation.x, ft.translation.y, ft.translation.z = (float(v) for v in t.translation)
        ft.rotation.x, ft.rotation.y, ft.rotation.z, ft.rotation.w = (float(v) for v in t.rotation)
    single = PbFrameTransform()
    single.CopyFrom(tfs.transforms[0])
    boxes = []
    for n in (0, 3):
        pb = PbBoxes(frame_id=FRAME)
        _stamp(pb.timestamp)
        b = _boxes(n)
        for i in range(n):
            x0, y0, x1, y1 = (float(v) for v in b.xyxy[i])
            pb.boxes.add(
                track_id=int(b.track_id[i]),
                x_min=x0,
                y_min=y0,
                x_max=x1,
                y_max=y1,
                score=float(b.score[i]),
                source=int(b.source[i]),
                range_m=float(b.range_m[i]),
            )
        boxes.append(pb.SerializeToString())
    return {
        "foxglove.RawImage": raw,
        "foxglove.CompressedImage": compressed,
        "foxglove.PointCloud": clouds,
        "foxglove.CameraCalibration": [calib.SerializeToString()],
        "foxglove.FrameTransform": [single.SerializeToString()],
        "foxglove.FrameTransforms": [tfs.SerializeToString()],
        "mcaptools.PedestrianBoxes": boxes,
    }


def _ros_clouds() -> list[bytes]:
    f32 = ros2msg.PointFieldType.FLOAT32
    fields = [ros2msg.PointField(n, 4 * i, f32) for i, n in enumerate(("x", "y", "z", "intensity"))]
    flat = encode_ros2.point_cloud2(
        STAMP_NS,
        FRAME,
        height=1,
        width=5,
        fields=fields,
        point_step=16,
        row_step=80,
        data=_cloud_bytes(5),
    )
    # organised 2 x 3, big-endian, 4 bytes of padding after each row
    rows = np.frombuffer(_cloud_bytes(6, big_endian=True), np.uint8).reshape(2, 48)
    padded = np.concatenate([rows, np.zeros((2, 4), np.uint8)], axis=1).tobytes()
    organised = encode_ros2.point_cloud2(
        STAMP_NS,
        FRAME,
        height=2,
        width=3,
        fields=fields,
        point_step=16,
        row_step=52,
        data=padded,
        is_bigendian=True,
        is_dense=False,
    )
    return [flat, organised]


def _ros_seeds() -> dict[str, list[bytes]]:
    raw = [
        encode_ros2.image(
            STAMP_NS,
            FRAME,
            height=h,
            width=w,
            encoding=encoding,
            step=step,
            data=_raw_data(encoding, w, h, step),
        )
        for encoding, w, h, step in RAW_LAYOUTS
    ]
    return {
        ros2msg.IMAGE: raw,
        ros2msg.COMPRESSED_IMAGE: [
            encode_ros2.compressed_image(STAMP_NS, FRAME, fmt, data) for fmt, data in COMPRESSED
        ],
        ros2msg.POINT_CLOUD2: _ros_clouds(),
        ros2msg.CAMERA_INFO: [encode_ros2.camera_info(STAMP_NS, _calibration())],
        ros2msg.TF_MESSAGE: [encode_ros2.tf_message(_transforms())],
        ros2msg.PEDESTRIAN_BOXES: [
            encode_ros2.pedestrian_boxes(STAMP_NS, FRAME, _boxes(n)) for n in (0, 3)
        ],
    }


PROTOBUF_CLASSES: dict[str, Any] = {
    "foxglove.RawImage": PbRawImage,
    "foxglove.CompressedImage": PbCompressedImage,
    "foxglove.PointCloud": PbPointCloud,
    "foxglove.CameraCalibration": PbCalibration,
    "foxglove.FrameTransform": PbFrameTransform,
    "foxglove.FrameTransforms": PbFrameTransforms,
    "mcaptools.PedestrianBoxes": PbBoxes,
}


@dataclass(frozen=True)
class DecoderTarget:
    """One (encoding, schema) pair `decoder_for` accepts, and valid messages of it."""

    name: str
    decoder: Decoder
    seeds: Sequence[bytes]
    message_class: Any = None
    """The protobuf class of a protobuf target (for field-level mutations), else None."""


def decoder_targets() -> list[DecoderTarget]:
    """Every decoder this package has, each with its valid seed messages."""
    targets = []
    for schema, seeds in _foxglove_seeds().items():
        d = decoder_for("protobuf", schema, "protobuf", b"")
        assert d is not None, schema
        targets.append(DecoderTarget(f"protobuf:{schema}", d, seeds, PROTOBUF_CLASSES[schema]))
    for schema, seeds in _ros_seeds().items():
        d = decoder_for("cdr", schema, "ros2msg", ros2msg.full_definition(schema).encode())
        assert d is not None, schema
        targets.append(DecoderTarget(f"cdr:{schema}", d, seeds))
    return targets


# -- mutations ------------------------------------------------------------------------------------


def _flip_bit(rng: random.Random, data: bytearray) -> None:
    if data:
        i = rng.randrange(len(data))
        data[i] ^= 1 << rng.randrange(8)


def _set_byte(rng: random.Random, data: bytearray) -> None:
    if data:
        data[rng.randrange(len(data))] = rng.choice((0, 1, 0x7F, 0x80, 0xFF, rng.randrange(256)))


def _interesting_int(rng: random.Random, data: bytearray) -> None:
    """A boundary value over 1, 2, 4 or 8 bytes (either byte order): length fields lie."""
    width = rng.choice((1, 2, 4, 4, 4, 8))
    if len(data) < width:
        return
    value = rng.choice(INTERESTING_U32) % (1 << (8 * width))
    if width == 8 and rng.random() < 0.5:
        value = rng.choice((1 << 63, (1 << 64) - 1, 1 << 40))
    i = rng.randrange(len(data) - width + 1)
    data[i : i + width] = value.to_bytes(width, rng.choice(("little", "big")))


def _insert(rng: random.Random, data: bytearray) -> None:
    i = rng.randrange(len(data) + 1)
    data[i:i] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 8)))


def _delete(rng: random.Random, data: bytearray) -> None:
    if data:
        i = rng.randrange(len(data))
        del data[i : i + rng.randint(1, 16)]


def _duplicate(rng: random.Random, data: bytearray) -> None:
    if data:
        i = rng.randrange(len(data))
        piece = data[i : i + rng.randint(1, 64)]
        j = rng.randrange(len(data) + 1)
        data[j:j] = piece


def _truncate(rng: random.Random, data: bytearray) -> None:
    del data[rng.randrange(len(data) + 1) :]


MUTATORS: tuple[Callable[[random.Random, bytearray], None], ...] = (
    _flip_bit, _flip_bit, _set_byte, _interesting_int, _interesting_int, _insert, _delete,
    _duplicate, _truncate,
)  # fmt: skip


def mutate(rng: random.Random, data: bytes, max_mutations: int = MAX_MUTATIONS) -> bytes:
    """`data` with 1..`max_mutations` random edits; one case in twenty is random bytes."""
    if rng.random() < 0.05:
        return bytes(rng.randrange(256) for _ in range(rng.randrange(len(data) + 16)))
    out = bytearray(data)
    for _ in range(rng.randint(1, max_mutations)):
        rng.choice(MUTATORS)(rng, out)
    return bytes(out)


INTERESTING_FLOATS = (0.0, -0.0, 1.0, -1.0, 1e-300, 1e300, -1e300, 3.5e38, math.inf, -math.inf,
                      math.nan)  # fmt: skip
INTERESTING_STRINGS = ("", "x", "y", "z", "intensity", "rgb8", "bgr8", "mono8", "rgba8", "bgra8",
                       "32FC1", "png", "jpeg", "webp", "\u00e9\u0000", "x" * 300)  # fmt: skip
INT_BITS = {1: 32, 2: 64, 3: 32, 4: 64, 8: 32}
"""protobuf cpp_type -> width: INT32, INT64, UINT32, UINT64, ENUM."""
SIGNED_CPP_TYPES = frozenset({1, 2, 8})
CPP_DOUBLE, CPP_FLOAT, CPP_BOOL, CPP_STRING, CPP_MESSAGE = 5, 6, 7, 9, 10


def _field_value(rng: random.Random, field: Any, old: Any) -> Any:
    """A boundary or random value of the field's own type (a message that still serialises)."""
    kind = field.cpp_type
    if kind in INT_BITS:
        bits = INT_BITS[kind]
        if kind in SIGNED_CPP_TYPES:
            lo, hi = -(1 << (bits - 1)), (1 << (bits - 1)) - 1
        else:
            lo, hi = 0, (1 << bits) - 1
        value = rng.choice((lo, hi, 0, 1, -1, 2, 3, 16, 1 << 16, 1 << 31, rng.randint(lo, hi)))
        return min(max(value, lo), hi)
    if kind in (CPP_DOUBLE, CPP_FLOAT):
        return rng.choice((*INTERESTING_FLOATS, rng.uniform(-1e3, 1e3)))
    if kind == CPP_BOOL:
        return rng.random() < 0.5
    if kind == CPP_STRING and field.type == field.TYPE_BYTES:
        return mutate(rng, bytes(old)) if isinstance(old, bytes) and old else rng.randbytes(9)
    return rng.choice(INTERESTING_STRINGS)


def _mutate_field(rng: random.Random, msg: Any, depth: int = 0) -> None:
    fields = msg.DESCRIPTOR.fields
    if not fields:
        return
    field = rng.choice(fields)
    if field.cpp_type == CPP_MESSAGE:
        if field.is_repeated:
            items = getattr(msg, field.name)
            if items and rng.random() < 0.6 and depth < 3:
                _mutate_field(rng, rng.choice(items), depth + 1)
            elif items and rng.random() < 0.5:
                del items[rng.randrange(len(items))]
            else:
                items.add()
        elif rng.random() < 0.2:
            msg.ClearField(field.name)
        elif depth < 3:
            _mutate_field(rng, getattr(msg, field.name), depth + 1)
        return
    if field.is_repeated:
        items = getattr(msg, field.name)
        if items and rng.random() < 0.4:
            items[rng.randrange(len(items))] = _field_value(rng, field, None)
        elif items and rng.random() < 0.5:
            del items[rng.randrange(len(items)) :]
        else:
            items.append(_field_value(rng, field, None))
        return
    setattr(msg, field.name, _field_value(rng, field, getattr(msg, field.name)))


# CDR messages with well-formed framing and random field values (sizes, steps, layouts,
# encodings, NaN/inf): what byte flips rarely reach, the decoders' own checks.


def _size(rng: random.Random) -> int:
    return rng.choice((0, 1, 2, 3, 4, 5, 8, 12, 16, 0x7FFFFFFF, 0xFFFFFFFF, rng.randrange(64)))


def _float(rng: random.Random) -> float:
    return rng.choice((*INTERESTING_FLOATS, rng.uniform(-100, 100), rng.uniform(-1, 1)))


def _floats(rng: random.Random, n: int) -> np.ndarray:
    return np.array([_float(rng) if rng.random() < 0.3 else rng.uniform(-5, 5) for _ in range(n)])


def _blob(rng: random.Random, n: int) -> bytes:
    return rng.randbytes(n if n <= MAX_BLOB_BYTES else rng.randrange(MAX_BLOB_BYTES))


MAX_BLOB_BYTES = 512
"""Data fields of generated messages stay small even when their sizes claim gigabytes."""
POINT_FIELD_NAMES = ("x", "y", "z", "intensity", "ring", "", "x")


def _cdr_image(rng: random.Random) -> bytes:
    h, w = _size(rng), _size(rng)
    encoding = rng.choice(INTERESTING_STRINGS)
    step = rng.choice((0, w, 3 * w, 4 * w + 1, _size(rng))) % (1 << 32)
    return encode_ros2.image(
        STAMP_NS, FRAME, height=h, width=w, encoding=encoding, step=step, data=_blob(rng, h * step)
    )


def _cdr_compressed(rng: random.Random) -> bytes:
    fmt, data = rng.choice(COMPRESSED)
    data = mutate(rng, data) if rng.random() < 0.7 else data
    return encode_ros2.compressed_image(STAMP_NS, FRAME, rng.choice((fmt, "")), data)


IMAGE_MUTATION_SHARE = 0.5
"""Compressed-image cases whose image gets structure-aware edits (tests/support/image_mutations.py):
chunk and segment lengths, image sizes, cuts; what byte flips rarely reach."""


def _mutate_compressed_image(rng: random.Random, target: DecoderTarget, data: bytes) -> bytes:
    """The image inside CompressedImage message `data` mutated by `mutate_image` (1-3 times,
    then a byte-level edit in one case of five), the message framing kept sound."""
    if target.message_class is not None:
        msg = PbCompressedImage()
        msg.ParseFromString(data)
        fmt, image = msg.format, bytes(msg.data)
    else:
        _, _, fmt, view = ros2._compressed_fields(data)
        image = bytes(view)
    for _ in range(rng.randint(1, 3)):
        image = mutate_image(rng, image)
    if rng.random() < 0.2:
        image = mutate(rng, image, max_mutations=2)
    if target.message_class is None:
        return encode_ros2.compressed_image(STAMP_NS, FRAME, fmt, image)
    msg.data = image
    out: bytes = msg.SerializeToString()
    return out


def _cdr_cloud(rng: random.Random) -> bytes:
    fields = [
        ros2msg.PointField(
            rng.choice(POINT_FIELD_NAMES),
            rng.choice((0, 4, 8, 12, _size(rng))),
            rng.randrange(10),
            rng.choice((0, 1, 3)),
        )
        for _ in range(rng.randrange(6))
    ]
    h, w = _size(rng), _size(rng)
    step = rng.choice((12, 16, 0, _size(rng)))
    row_step = rng.choice((w * step, w * step + 4, _size(rng))) % (1 << 32)
    return encode_ros2.point_cloud2(
        STAMP_NS,
        FRAME,
        height=h,
        width=w,
        fields=fields,
        point_step=step,
        row_step=row_step,
        data=_blob(rng, h * row_step),
        is_bigendian=rng.random() < 0.5,
    )


def _cdr_camera_info(rng: random.Random) -> bytes:
    c = CameraCalibration(
        FRAME,
        _size(rng),
        _size(rng),
        _floats(rng, 9).reshape(3, 3),
        _floats(rng, 12).reshape(3, 4),
        _floats(rng, 9).reshape(3, 3),
        _floats(rng, rng.randrange(16)),
        rng.choice(INTERESTING_STRINGS),
    )
    return encode_ros2.camera_info(STAMP_NS, c)


def _cdr_tf(rng: random.Random) -> bytes:
    return encode_ros2.tf_message(
        [
            Transform(
                rng.choice(INTERESTING_STRINGS),
                rng.choice(INTERESTING_STRINGS),
                rng.randrange(1 << 60),
                _floats(rng, 3),
                _floats(rng, 4),
            )
            for _ in range(rng.randrange(4))
        ]
    )


def _cdr_boxes(rng: random.Random) -> bytes:
    n = rng.randrange(5)
    boxes = Boxes.create(
        _floats(rng, 4 * n).reshape(-1, 4),
        score=_floats(rng, n),
        track_id=[rng.randrange(1 << 32) for _ in range(n)],
        source=[rng.randrange(256) for _ in range(n)],
        range_m=_floats(rng, n),
        visibility=_floats(rng, n),
    )
    return encode_ros2.pedestrian_boxes(rng.randrange(1 << 60), FRAME, boxes)


CDR_GENERATORS: dict[str, Callable[[random.Random], bytes]] = {
    ros2msg.IMAGE: _cdr_image,
    ros2msg.COMPRESSED_IMAGE: _cdr_compressed,
    ros2msg.POINT_CLOUD2: _cdr_cloud,
    ros2msg.CAMERA_INFO: _cdr_camera_info,
    ros2msg.TF_MESSAGE: _cdr_tf,
    ros2msg.PEDESTRIAN_BOXES: _cdr_boxes,
}


def mutate_message(rng: random.Random, target: DecoderTarget, data: bytes) -> bytes:
    """A field-level mutation of a valid message (sizes, encodings, types, strides, NaN/inf,
    missing or extra repeated values: protobuf fields edited, CDR messages generated with
    random values); a byte-level mutation of `data` half the time. A compressed image's
    pixels get structure-aware edits (`IMAGE_MUTATION_SHARE`)."""
    if target.name.endswith("CompressedImage") and rng.random() < IMAGE_MUTATION_SHARE:
        return _mutate_compressed_image(rng, target, data)
    if rng.random() < 0.5:
        return mutate(rng, data)
    generate = CDR_GENERATORS.get(target.name.removeprefix("cdr:"))
    if generate is not None:
        out = generate(rng)
        return mutate(rng, out, max_mutations=1) if rng.random() < 0.2 else out
    if target.message_class is None:
        return mutate(rng, data)
    msg = target.message_class()
    msg.ParseFromString(data)
    for _ in range(rng.randint(1, 3)):
        _mutate_field(rng, msg)
    out: bytes = msg.SerializeToString()
    return mutate(rng, out, max_mutations=1) if rng.random() < 0.2 else out


def mutate_file(rng: random.Random, data: bytes) -> bytes:
    """A log's bytes with a few edits (a truncation in one case of four: logs get cut)."""
    if rng.random() < 0.25:
        return data[: rng.randrange(len(data) + 1)]
    return mutate(rng, data, max_mutations=3)


# -- properties -----------------------------------------------------------------------------------


def _require(ok: bool, what: str) -> None:
    if not ok:
        raise FuzzError(what)


def _array(a: Any, dtype: Any, shape: tuple[int | None, ...], name: str) -> None:
    _require(isinstance(a, np.ndarray), f"{name} is {type(a).__name__}, not an array")
    _require(a.dtype == np.dtype(dtype), f"{name} has dtype {a.dtype}, not {np.dtype(dtype)}")
    _require(
        a.ndim == len(shape)
        and all(s is None or s == n for s, n in zip(shape, a.shape, strict=False)),
        f"{name} has shape {a.shape}, not {shape}",
    )


def _stamped(value: Any, topic: str, log_time_ns: int) -> None:
    _require(isinstance(value.frame_id, str), "frame_id is not a str")
    _require(type(value.stamp_ns) is int, f"stamp_ns {value.stamp_ns!r} is not an int")
    _require((value.topic, value.log_time_ns) == (topic, log_time_ns), "topic/log time changed")


def _check_image(v: Any, topic: str, log_time_ns: int) -> None:
    _require(isinstance(v, CameraFrame), f"image decoder returned {type(v).__name__}")
    _stamped(v, topic, log_time_ns)
    _array(v.rgb, np.uint8, (None, None, 3), "rgb")
    h, w = v.rgb.shape[:2]
    _require(h > 0 and w > 0 and h * w <= MAX_IMAGE_PIXELS, f"image of {w}x{h} pixels")
    _require(v.rgb.flags.c_contiguous, "rgb is not C-contiguous")


def _check_scan(v: Any, topic: str, log_time_ns: int) -> None:
    _require(isinstance(v, LidarScan), f"scan decoder returned {type(v).__name__}")
    _stamped(v, topic, log_time_ns)
    _array(v.points, np.float32, (None, 3), "points")
    _require(bool(np.isfinite(v.points).all()), "points are not all finite")
    if v.intensity is not None:
        _array(v.intensity, np.float32, (len(v.points),), "intensity")


def _check_calibration(v: Any, topic: str, log_time_ns: int) -> None:
    _require(isinstance(v, CameraCalibration), f"calibration decoder returned {type(v)}")
    _require(isinstance(v.frame_id, str) and isinstance(v.distortion_model, str), "names")
    _require(type(v.width) is int and type(v.height) is int, "width/height are not ints")
    _require(v.width >= 0 and v.height >= 0, f"negative size {v.width}x{v.height}")
    for name, shape in (("K", (3, 3)), ("P", (3, 4)), ("R", (3, 3)), ("D", (None,))):
        _array(getattr(v, name), np.float64, shape, name)
        _require(name == "D" or bool(np.isfinite(getattr(v, name)).all()), f"{name} not finite")


def _check_transforms(v: Any, topic: str, log_time_ns: int) -> None:
    _require(isinstance(v, list), f"transforms decoder returned {type(v).__name__}")
    for t in v:
        _require(isinstance(t, Transform), f"transform is {type(t).__name__}")
        _require(isinstance(t.parent_frame, str) and isinstance(t.child_frame, str), "frames")
        _require(type(t.stamp_ns) is int, "stamp_ns is not an int")
        _array(t.translation, np.float64, (3,), "translation")
        _array(t.rotation, np.float64, (4,), "rotation")
        _require(bool(np.isfinite(t.translation).all()), "translation is not finite")
        norm = float(np.linalg.norm(t.rotation))
        _require(abs(norm - 1.0) < UNIT_NORM_TOL, f"rotation norm {norm} is not 1")


def _check_boxes(v: Any, topic: str, log_time_ns: int) -> None:
    _require(isinstance(v, BoxesMessage), f"boxes decoder returned {type(v).__name__}")
    _stamped(v, topic, log_time_ns)
    b = v.boxes
    _require(isinstance(b, Boxes), "boxes is not Boxes")
    n = len(b)
    _array(b.xyxy, np.float64, (n, 4), "xyxy")
    for name, dtype in (
        ("score", np.float64),
        ("track_id", np.int64),
        ("source", np.int64),
        ("range_m", np.float64),
        ("visibility", np.float64),
    ):
        _array(getattr(b, name), dtype, (n,), name)


CHECKS: dict[str, Callable[[Any, str, int], None]] = {
    "image": _check_image,
    "scan": _check_scan,
    "calibration": _check_calibration,
    "transforms": _check_transforms,
    "boxes": _check_boxes,
}


def check_value(
    kind: str, value: Decoded, topic: str = TOPIC, log_time_ns: int = LOG_TIME_NS
) -> None:
    """FuzzError unless `value` is a well-formed decoded message of `kind`."""
    CHECKS[kind](value, topic, log_time_ns)


def check_header(header: Any, frame: Any) -> None:
    """FuzzError unless `header` is a sound ImageHeader (of `frame`'s size, when decoded)."""
    _require(isinstance(header, ImageHeader), f"header is {type(header).__name__}")
    _require(type(header.width) is int and type(header.height) is int, "size is not ints")
    _require(header.width > 0 and header.height > 0, f"header size {header.width}x{header.height}")
    if frame is not None:
        h, w = frame.rgb.shape[:2]
        _require(
            (header.width, header.height) == (w, h),
            f"header says {header.width}x{header.height}, pixels are {w}x{h}",
        )
        _require((header.frame_id, header.stamp_ns) == (frame.frame_id, frame.stamp_ns), "stamp")


def _attempt(fn: Callable[[bytes, str, int], Any], data: bytes) -> tuple[Any, DecodeError | None]:
    try:
        return fn(data, TOPIC, LOG_TIME_NS), None
    except DecodeError as err:
        _require(bool(str(err)), "DecodeError without a reason")
        return None, err
    except Exception as err:
        raise FuzzError(f"raised {type(err).__name__}: {err}") from err


def check_decoder(target: DecoderTarget, data: bytes) -> bool:
    """Runs the decoder target's property on `data`; True when it decoded, FuzzError if broken."""
    start = time.perf_counter()
    decoder = target.decoder
    value, error = _attempt(decoder.decode, data)
    if error is None:
        check_value(decoder.kind, value)
    if decoder.header is not None:
        header, header_error = _attempt(decoder.header, data)
        if header_error is None:
            check_header(header, value)
        elif error is None:
            raise FuzzError(f"pixels decode but the header does not: {header_error}")
        if error is not None and header_error is None and _is_raw(target):
            raise FuzzError(f"raw image header passes but its pixels do not: {error}")
    _require(time.perf_counter() - start < HANG_S, f"took over {HANG_S} s")
    return error is None


def _is_raw(target: DecoderTarget) -> bool:
    return target.name.endswith(("foxglove.RawImage", ros2msg.IMAGE))


# -- whole files ----------------------------------------------------------------------------------

Compression = Literal["zstd", "lz4", "none"]
Encoding = Literal["foxglove", "ros2"]


@dataclass(frozen=True)
class LogVariant:
    encoding: Encoding
    compression: Compression
    chunked: bool
    indexed: bool

    @property
    def name(self) -> str:
        chunks = f"chunked-{self.compression}" if self.chunked else "unchunked"
        return f"{self.encoding}-{chunks}-{'indexed' if self.indexed else 'unindexed'}"


def log_variants() -> list[LogVariant]:
    """Every encoding x (zstd, lz4, uncompressed chunks, no chunks) x (indexed or not)."""
    out = []
    for encoding in ("foxglove", "ros2"):
        for compression, chunked in (
            ("zstd", True),
            ("lz4", True),
            ("none", True),
            ("none", False),
        ):
            for indexed in (True, False):
                out.append(LogVariant(encoding, compression, chunked, indexed))  # type: ignore[arg-type]
    return out


SMALL_CHUNK_BYTES = 1500
"""Several chunks in a few-KiB log."""
MS = 1_000_000


def write_small_log(path: Path, v: LogVariant) -> Path:
    """A few-KiB log with every kind of message: tf_static, calibration, raw, PNG and JPEG
    images, scans, dynamic /tf, truth boxes, metadata and an attachment; several chunks."""
    with SensorLogWriter(
        path,
        v.encoding,
        compression=v.compression,
        chunk_size=SMALL_CHUNK_BYTES,
        use_chunking=v.chunked,
        use_summary=v.indexed,
        attachments=True,
    ) as w:
        w.write_transforms("/tf_static", _transforms(), 0)
        w.write_calibration("/camera/front/camera_info", _calibration(), 0, 0)
        w.add_metadata("fuzz", {"case": v.name})
        for i in range(3):
            t = 1_000 * MS + 100 * MS * i
            points = np.random.default_rng(i).normal(0, 5, (20, 3)).astype(np.float32)
            w.write_scan(
                LidarScan(
                    "/lidar/top/points", "lidar_top", t, t, points, np.arange(20, dtype=np.float32)
                )
            )
            for camera, fmt in (("front", "raw"), ("rear", "png"), ("left", "jpeg")):
                stamp = t + 3 * MS
                rgb = _rgb(12, 16, i)
                w.write_image(
                    CameraFrame(f"/camera/{camera}/image", camera, stamp, stamp, rgb), fmt
                )
            w.write_transforms("/tf", _transforms()[:1], t)
            w.write_truth(
                BoxesMessage(
                    "/camera/front/image/pedestrians/truth",
                    "camera",
                    t + 3 * MS,
                    t + 3 * MS,
                    _boxes(i),
                )
            )
        w.add_attachment("notes.txt", "text/plain", b"fuzz", 2_000 * MS)
    return path


@dataclass
class FileOutcome:
    """What reading one (mutated) log gave."""

    error: McapToolsError | None = None
    truncated: str | None = None
    messages: int = 0
    decoded: int = 0
    decode_errors: int = 0


def check_file(path: Path) -> FileOutcome:
    """Reads `path` as the pipeline does; FuzzError on any exception not from mcaptools.errors,
    a malformed decoded value or a hang."""
    start = time.perf_counter()
    outcome = FileOutcome()
    try:
        _read_all(LogReader(path), outcome)
    except McapToolsError as err:
        _require(bool(str(err)), f"{type(err).__name__} without a message")
        outcome.error = err
    except FuzzError:
        raise
    except Exception as err:
        raise FuzzError(f"reading raised {type(err).__name__}: {err}") from err
    _require(time.perf_counter() - start < HANG_S, f"took over {HANG_S} s")
    return outcome


def _read_all(reader: LogReader, outcome: FileOutcome) -> None:
    survey = reader.survey()
    for topic, calib in survey.calibrations.items():
        check_value("calibration", calib, topic)
    _check_transforms(survey.transforms, "", 0)
    _require(all(n > 0 for n in survey.decode_errors.values()), "survey counts are not positive")
    for item in reader.stream():
        if not isinstance(item, RawMessage):
            continue
        outcome.messages += 1
        info = reader.channel(item.channel_id)
        value = reader.decode(item)
        if value is not None:
            _require(info is not None and info.kind is not None, "decoded a channel of no kind")
            assert info is not None and info.kind is not None
            check_value(info.kind, value, info.topic, item.log_time_ns)
            outcome.decoded += 1
        header = reader.decode_header(item)
        if header is not None:
            check_header(header, None)
    _require(reader.truncated is None or isinstance(reader.truncated, str), "truncated")
    _require(all(n > 0 for n in reader.decode_errors.values()), "decode counts are not positive")
    outcome.truncated = reader.truncated
    outcome.decode_errors = sum(reader.decode_errors.values())


# -- logs with sound structure and damaged messages -------------------------------------------

_COMPRESSION_TYPES = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}


@dataclass(frozen=True)
class MessageMutation:
    """A log rewritten record for record with some message payloads mutated."""

    data: bytes
    messages: int
    mutated: int


def mutate_log_messages(
    rng: random.Random, data: bytes, v: LogVariant, targets: dict[str, DecoderTarget]
) -> MessageMutation:
    """The log `data` (of variant `v`) written again with the same layout options, each
    message of a decodable channel mutated with probability 1/4 (`mutate_message`)."""
    out = io.BytesIO()
    writer = McapWriter(
        out,
        chunk_size=SMALL_CHUNK_BYTES,
        compression=_COMPRESSION_TYPES[v.compression],
        use_chunking=v.chunked,
        repeat_channels=v.indexed,
        repeat_schemas=v.indexed,
        use_statistics=v.indexed,
        use_summary_offsets=v.indexed,
        index_types=IndexType.ALL if v.indexed else IndexType.NONE,
    )
    writer.start(profile="", library="fuzz")
    schemas: dict[int, int] = {}
    channels: dict[int, int] = {}
    messages = mutated = 0
    for schema, channel, message in make_reader(io.BytesIO(data)).iter_messages():
        if schema is not None and schema.id not in schemas:
            schemas[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
        if channel.id not in channels:
            channels[channel.id] = writer.register_channel(
                channel.topic,
                channel.message_encoding,
                schemas.get(channel.schema_id, 0),
                dict(channel.metadata),
            )
        payload = message.data
        target = targets.get(f"{channel.message_encoding}:{schema.name if schema else ''}")
        if target is not None and rng.random() < MESSAGE_MUTATION_RATE:
            payload = mutate_message(rng, target, payload)
            mutated += 1
        writer.add_message(
            channels[channel.id], message.log_time, payload, message.publish_time, message.sequence
        )
        messages += 1
    writer.finish()
    return MessageMutation(out.getvalue(), messages, mutated)


MESSAGE_MUTATION_RATE = 0.25
DECODES_PER_IMAGE = 2
"""An image message is decoded twice by `check_file` (pixels and header), so it can count
two decode errors."""


def check_damaged_messages(outcome: FileOutcome, case: MessageMutation) -> None:
    """A log whose structure is sound loses nothing: not truncated, every message read, at
    most the mutated ones (each at most twice) counted as decode errors."""
    _require(outcome.error is None, f"a sound log raised {outcome.error}")
    _require(outcome.truncated is None, f"a sound log was truncated: {outcome.truncated}")
    _require(
        outcome.messages == case.messages, f"read {outcome.messages} of {case.messages} messages"
    )
    _require(
        outcome.decode_errors <= DECODES_PER_IMAGE * case.mutated,
        f"{outcome.decode_errors} decode errors from {case.mutated} damaged messages",
    )
