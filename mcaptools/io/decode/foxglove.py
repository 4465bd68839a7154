"""Decoders for Foxglove protobuf messages (and the project's mcaptools.PedestrianBoxes)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration as PbCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage as PbCompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform as PbFrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms as PbFrameTransforms
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud as PbPointCloud
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage as PbRawImage
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate as PbSceneUpdate
from google.protobuf.message import DecodeError as ProtobufDecodeError

from mcaptools.errors import DecodeError
from mcaptools.io.decode import Decoded, Decoder, DecoderKind
from mcaptools.io.decode.common import (
    FieldSpec,
    PlainImage,
    PointLayout,
    apply_pose,
    check_raw_layout,
    extract_points,
    finite_matrices,
    finite_rows,
    guarded,
    pixels_to_rgb,
    unit_quaternion,
)
from mcaptools.io.decode.compressed import compressed_size, decode_compressed
from mcaptools.schemas.mcaptools.pedestrian_boxes_pb2 import PedestrianBoxes as PbBoxes
from mcaptools.types import (
    Boxes,
    BoxesMessage,
    CameraCalibration,
    CameraFrame,
    ImageHeader,
    LidarScan,
    SceneCube,
    SceneMessage,
    Transform,
)
from mcaptools.units import NS_PER_S

NUMERIC_TYPE_CODES: dict[int, str] = {
    1: "u1",
    2: "i1",
    3: "u2",
    4: "i2",
    5: "u4",
    6: "i4",
    7: "f4",
    8: "f8",
}
"""foxglove.PackedElementField.NumericType -> numpy type code (UINT8 = 1 ... FLOAT64 = 8)."""
K_SIZE, R_SIZE, P_SIZE = 9, 9, 12
IDENTITY_ROTATION = (0.0, 0.0, 0.0, 1.0)


def _parse(cls: Any, data: bytes) -> Any:
    msg = cls()
    msg.ParseFromString(bytes(data))
    return msg


def _stamp_ns(timestamp: Any) -> int:
    return int(timestamp.seconds) * NS_PER_S + int(timestamp.nanos)


def decode_raw_image(data: bytes, topic: str, log_time_ns: int) -> CameraFrame:
    """foxglove.RawImage (rgb8, bgr8, mono8, bgra8, rgba8; rows of `step` bytes) -> CameraFrame."""
    msg = _parse(PbRawImage, data)
    rgb = pixels_to_rgb(msg.data, msg.width, msg.height, msg.step, msg.encoding)
    return CameraFrame(topic, msg.frame_id, _stamp_ns(msg.timestamp), log_time_ns, rgb)


def decode_compressed_image(data: bytes, topic: str, log_time_ns: int) -> CameraFrame:
    """foxglove.CompressedImage (jpeg, png) -> CameraFrame."""
    msg = _parse(PbCompressedImage, data)
    rgb = decode_compressed(msg.data, msg.format)
    return CameraFrame(topic, msg.frame_id, _stamp_ns(msg.timestamp), log_time_ns, rgb)


def raw_image_header(data: bytes, topic: str, log_time_ns: int) -> ImageHeader:
    """foxglove.RawImage -> ImageHeader; the same layout checks as `decode_raw_image`."""
    msg = _parse(PbRawImage, data)
    check_raw_layout(len(msg.data), msg.width, msg.height, msg.step, msg.encoding)
    stamp_ns = _stamp_ns(msg.timestamp)
    return ImageHeader(topic, msg.frame_id, stamp_ns, log_time_ns, msg.width, msg.height)


def compressed_image_header(data: bytes, topic: str, log_time_ns: int) -> ImageHeader:
    """foxglove.CompressedImage -> ImageHeader, the size from the JPEG/PNG header."""
    msg = _parse(PbCompressedImage, data)
    width, height = compressed_size(msg.data, msg.format)
    return ImageHeader(topic, msg.frame_id, _stamp_ns(msg.timestamp), log_time_ns, width, height)


def decode_point_cloud(data: bytes, topic: str, log_time_ns: int) -> LidarScan:
    """foxglove.PointCloud (any packed layout) -> LidarScan in `frame_id` (its pose applied)."""
    msg = _parse(PbPointCloud, data)
    fields = []
    for f in msg.fields:
        code = NUMERIC_TYPE_CODES.get(f.type)
        if code is None:
            raise DecodeError(f"field {f.name!r} has unknown numeric type {f.type}")
        fields.append(FieldSpec(f.name, f.offset, code))
    stride = msg.point_stride
    if stride <= 0 or len(msg.data) % stride:
        raise DecodeError(
            f"{len(msg.data)} bytes of data are not a whole number of {stride}-byte points"
        )
    n = len(msg.data) // stride
    layout = PointLayout(fields, stride, width=n, height=1, row_step=n * stride)
    points, intensity = extract_points(msg.data, layout)
    if msg.HasField("pose"):
        p, q = msg.pose.position, msg.pose.orientation
        moved = apply_pose(points, np.array([p.x, p.y, p.z]), np.array([q.x, q.y, q.z, q.w]))
        if moved is not points:  # an identity pose leaves the (finite) points as they are
            points, intensity = finite_rows(moved, intensity)
    return LidarScan(topic, msg.frame_id, _stamp_ns(msg.timestamp), log_time_ns, points, intensity)


def _matrix(values: Any, size: int, shape: tuple[int, int], name: str, default: Any) -> Any:
    if len(values) == 0 and default is not None:
        return default
    if len(values) != size:
        raise DecodeError(f"calibration {name} has {len(values)} values, expected {size}")
    return np.array(values, dtype=np.float64).reshape(shape)


def decode_calibration(data: bytes, topic: str, log_time_ns: int) -> CameraCalibration:
    """foxglove.CameraCalibration -> CameraCalibration (empty R = identity, empty P = zeros)."""
    msg = _parse(PbCalibration, data)
    K = _matrix(msg.K, K_SIZE, (3, 3), "K", None)
    P = _matrix(msg.P, P_SIZE, (3, 4), "P", np.zeros((3, 4)))
    R = _matrix(msg.R, R_SIZE, (3, 3), "R", np.eye(3))
    finite_matrices(K=K, P=P, R=R)
    return CameraCalibration(
        frame_id=msg.frame_id,
        width=msg.width,
        height=msg.height,
        K=K,
        P=P,
        R=R,
        D=np.array(msg.D, dtype=np.float64),
        distortion_model=msg.distortion_model,
    )


def _transform(msg: Any) -> Transform:
    t, q = msg.translation, msg.rotation
    rotation = (
        np.array([q.x, q.y, q.z, q.w]) if msg.HasField("rotation") else np.array(IDENTITY_ROTATION)
    )
    translation = np.array([t.x, t.y, t.z], dtype=np.float64)
    if not np.isfinite(translation).all():
        raise DecodeError(f"translation {translation.tolist()} is not finite")
    return Transform(
        parent_frame=msg.parent_frame_id,
        child_frame=msg.child_frame_id,
        stamp_ns=_stamp_ns(msg.timestamp),
        translation=translation,
        rotation=unit_quaternion(rotation),
    )


def decode_frame_transform(data: bytes, topic: str, log_time_ns: int) -> list[Transform]:
    """foxglove.FrameTransform -> [Transform] (static is decided by the reader)."""
    return [_transform(_parse(PbFrameTransform, data))]


def decode_frame_transforms(data: bytes, topic: str, log_time_ns: int) -> list[Transform]:
    """foxglove.FrameTransforms -> list[Transform]."""
    return [_transform(t) for t in _parse(PbFrameTransforms, data).transforms]


def decode_boxes(data: bytes, topic: str, log_time_ns: int) -> BoxesMessage:
    """mcaptools.PedestrianBoxes -> BoxesMessage."""
    msg = _parse(PbBoxes, data)
    bs = msg.boxes
    boxes = Boxes.create(
        np.array([[b.x_min, b.y_min, b.x_max, b.y_max] for b in bs], dtype=np.float64).reshape(
            -1, 4
        ),
        score=[b.score for b in bs],
        track_id=[b.track_id for b in bs],
        source=[b.source for b in bs],
        range_m=[b.range_m for b in bs],
        visibility=[b.visibility for b in bs],
    )
    return BoxesMessage(topic, msg.frame_id, _stamp_ns(msg.timestamp), log_time_ns, boxes)


def decode_scene(data: bytes, topic: str, log_time_ns: int) -> SceneMessage:
    """foxglove.SceneUpdate -> its cubes (an entity's texts joined as the label); the stamp
    is its first entity's (0 for an update with none)."""
    msg = _parse(PbSceneUpdate, data)
    cubes = [
        SceneCube(
            entity.id,
            entity.frame_id,
            np.array([c.pose.position.x, c.pose.position.y, c.pose.position.z], np.float64),
            np.array([c.size.x, c.size.y, c.size.z], np.float64),
            " ".join(t.text for t in entity.texts),
        )
        for entity in msg.entities
        for c in entity.cubes
    ]
    stamp = _stamp_ns(msg.entities[0].timestamp) if msg.entities else 0
    return SceneMessage(topic, stamp, log_time_ns, cubes)


_HEADERS: dict[str, Callable[[bytes, str, int], ImageHeader]] = {
    "foxglove.RawImage": raw_image_header,
    "foxglove.CompressedImage": compressed_image_header,
}

_DECODERS: dict[str, tuple[DecoderKind, Callable[[bytes, str, int], Decoded]]] = {
    "foxglove.RawImage": ("image", decode_raw_image),
    "foxglove.CompressedImage": ("image", decode_compressed_image),
    "foxglove.PointCloud": ("scan", decode_point_cloud),
    "foxglove.CameraCalibration": ("calibration", decode_calibration),
    "foxglove.FrameTransform": ("transforms", decode_frame_transform),
    "foxglove.FrameTransforms": ("transforms", decode_frame_transforms),
    "mcaptools.PedestrianBoxes": ("boxes", decode_boxes),
    "foxglove.SceneUpdate": ("scene", decode_scene),
}


def decoder_for(schema_name: str) -> Decoder | None:
    """The decoder of a protobuf channel with schema `schema_name`, or None if not ours."""
    entry = _DECODERS.get(schema_name)
    if entry is None:
        return None
    kind, fn = entry
    header = _HEADERS.get(schema_name)
    return Decoder(kind, guarded(schema_name, fn), guarded(schema_name, header) if header else None)


def plain_image(data: bytes) -> PlainImage:
    """A foxglove.RawImage as it is (its pixels not interpreted); DecodeError if damaged."""
    msg = PbRawImage()
    try:
        msg.ParseFromString(data)
    except ProtobufDecodeError as err:
        raise DecodeError(f"not a foxglove.RawImage: {err}") from err
    stamp = int(msg.timestamp.seconds) * NS_PER_S + int(msg.timestamp.nanos)
    return PlainImage(stamp, msg.frame_id, msg.width, msg.height, msg.encoding, msg.step, msg.data)
