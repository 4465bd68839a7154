"""Vocabulary -> protobuf messages with Foxglove's schemas and ours (mcaptools.PedestrianBoxes):
one encoder per message, the twins of `io/decode/foxglove.py`'s decoders. The annotation
channels' (depth images, boxes, drawings, cubes) and the input-style sensor messages
(`io/sensorlog.py`: camera images, calibration, point clouds, transforms). `SCHEMAS` gives the
message class of each schema name, for registering a channel."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration as PbCalibration
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.CubePrimitive_pb2 import CubePrimitive
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.Point2_pb2 import Point2
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.TextAnnotation_pb2 import TextAnnotation
from foxglove_schemas_protobuf.TextPrimitive_pb2 import TextPrimitive
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.duration_pb2 import Duration
from google.protobuf.timestamp_pb2 import Timestamp

from mcaptools.io.encode.drawing import (
    LABEL_BACKGROUND,
    LABEL_LIFT_M,
    TRACK_CUBE_COLOR,
    Cube,
    Layer,
    corners,
    label_position,
)
from mcaptools.schemas.mcaptools.pedestrian_boxes_pb2 import PedestrianBox, PedestrianBoxes
from mcaptools.types import Boxes, CameraCalibration, Float32Array, Transform, UInt8Array
from mcaptools.units import NS_PER_S

__all__ = [
    "SCHEMAS",
    "ImageAnnotations",
    "PedestrianBoxes",
    "RawImage",
    "SceneUpdate",
    "box_annotations",
    "camera_calibration",
    "compressed_image",
    "depth_image",
    "frame_transforms",
    "pedestrian_boxes",
    "point_cloud",
    "raw_image_bytes",
    "rgb_image",
    "scene_update",
]


def timestamp(stamp_ns: int) -> Timestamp:
    return Timestamp(seconds=stamp_ns // NS_PER_S, nanos=stamp_ns % NS_PER_S)


def depth_image(depth_m: Float32Array, frame_id: str, stamp_ns: int) -> bytes:
    """A (H, W) float32 depth image in metres as a serialised foxglove.RawImage 32FC1
    (little-endian)."""
    _, w = depth_m.shape  # (H, W), or ValueError
    return raw_image_bytes(
        np.ascontiguousarray(depth_m, dtype="<f4"), "32FC1", 4 * w, frame_id, stamp_ns
    )


def rgb_image(rgb: UInt8Array, frame_id: str, stamp_ns: int) -> bytes:
    """A (H, W, 3) uint8 RGB image as a serialised foxglove.RawImage rgb8."""
    _, w, _ = rgb.shape  # (H, W, 3), or ValueError
    return raw_image_bytes(
        np.ascontiguousarray(rgb, dtype=np.uint8), "rgb8", 3 * w, frame_id, stamp_ns
    )


def raw_image_bytes(
    pixels: npt.NDArray[Any], encoding: str, step: int, frame_id: str, stamp_ns: int
) -> bytes:
    """`RawImage(...).SerializeToString(deterministic=True)` of (H, W, ...) `pixels`, with
    the pixels copied once instead of three times (to bytes, into the message, out of it:
    ~1 ms a frame for a 1242x375 depth and colour image).

    Deterministic serialisation writes fields in number order, so the message is the fields
    before `data` (timestamp 1, width 2, height 3, encoding 4, step 5), then `data` (6), then
    `frame_id` (7); protobuf itself encodes the parts around `data` (and leaves out proto3
    defaults, as it would in one message).
    """
    h, w = pixels.shape[:2]
    head = RawImage(timestamp=timestamp(stamp_ns), width=w, height=h, encoding=encoding, step=step)
    tail = RawImage(frame_id=frame_id)
    data = np.ascontiguousarray(pixels).reshape(-1).view(np.uint8).data
    field = (_DATA_TAG, _varint(len(data)), data) if len(data) else ()
    return b"".join(
        (
            head.SerializeToString(deterministic=True),
            *field,
            tail.SerializeToString(deterministic=True),
        )
    )


_DATA_TAG = bytes([(6 << 3) | 2])
"""RawImage.data: field 6, wire type 2 (length-delimited)."""


def _varint(value: int) -> bytes:
    out = bytearray()
    while value >= 0x80:
        out.append((value & 0x7F) | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def pedestrian_boxes(boxes: Boxes, frame_id: str, stamp_ns: int) -> PedestrianBoxes:
    """Boxes as a mcaptools.PedestrianBoxes message."""
    msg = PedestrianBoxes(timestamp=timestamp(stamp_ns), frame_id=frame_id)
    for i in range(len(boxes)):
        x0, y0, x1, y1 = (float(v) for v in boxes.xyxy[i])
        msg.boxes.append(
            PedestrianBox(
                track_id=int(boxes.track_id[i]),
                x_min=x0,
                y_min=y0,
                x_max=x1,
                y_max=y1,
                score=float(boxes.score[i]),
                source=int(boxes.source[i]),  # type: ignore[arg-type]
                range_m=float(boxes.range_m[i]),
                visibility=float(boxes.visibility[i]),
            )
        )
    return msg


_LABEL_BACKGROUND = Color(
    r=LABEL_BACKGROUND[0], g=LABEL_BACKGROUND[1], b=LABEL_BACKGROUND[2], a=LABEL_BACKGROUND[3]
)


def box_annotations(layers: list[Layer], stamp_ns: int) -> ImageAnnotations:
    """A foxglove.ImageAnnotations: each box a 4-point LINE_LOOP, each label a text above it
    (TextAnnotation positions are bottom-left). `layers`: (boxes, style, one label per box)."""
    stamp = timestamp(stamp_ns)
    msg = ImageAnnotations()
    for boxes, style, labels in layers:
        color = Color(r=style.color[0], g=style.color[1], b=style.color[2], a=style.color[3])
        for box, label in zip(boxes.xyxy.tolist(), labels, strict=True):
            msg.points.append(
                PointsAnnotation(
                    timestamp=stamp,
                    type=PointsAnnotation.Type.LINE_LOOP,
                    points=[Point2(x=x, y=y) for x, y in corners(box)],
                    outline_color=color,
                    thickness=style.thickness,
                )
            )
            if label:
                x, y = label_position(box, style)
                msg.texts.append(
                    TextAnnotation(
                        timestamp=stamp,
                        position=Point2(x=x, y=y),
                        text=label,
                        font_size=style.font_size,
                        text_color=color,
                        background_color=_LABEL_BACKGROUND,
                    )
                )
    return msg


def scene_update(cubes: list[Cube], stamp_ns: int, lifetime_ns: int) -> SceneUpdate:
    """A foxglove.SceneUpdate: an entity (cube + billboard label) per cube; entities with the
    same id replace earlier ones, and vanish after `lifetime_ns` unless renewed."""
    stamp = timestamp(stamp_ns)
    lifetime = Duration(seconds=lifetime_ns // NS_PER_S, nanos=lifetime_ns % NS_PER_S)
    r, g, b, a = TRACK_CUBE_COLOR
    msg = SceneUpdate()
    for cube in cubes:
        x, y, z = cube.centre
        top = z + cube.size[2] / 2 + LABEL_LIFT_M
        msg.entities.append(
            SceneEntity(
                timestamp=stamp,
                frame_id=cube.frame_id,
                id=cube.entity_id,
                lifetime=lifetime,
                cubes=[
                    CubePrimitive(
                        pose=Pose(position=Vector3(x=x, y=y, z=z), orientation=Quaternion(w=1.0)),
                        size=Vector3(x=cube.size[0], y=cube.size[1], z=cube.size[2]),
                        color=Color(r=r, g=g, b=b, a=a),
                    )
                ],
                texts=[
                    TextPrimitive(
                        pose=Pose(position=Vector3(x=x, y=y, z=top), orientation=Quaternion(w=1.0)),
                        billboard=True,
                        font_size=14.0,
                        scale_invariant=True,
                        color=Color(r=r, g=g, b=b, a=1.0),
                        text=cube.label,
                    )
                ],
            )
        )
    return msg


# -- the sensor messages of input-style logs -----------------------------------------------


def compressed_image(stamp_ns: int, frame_id: str, fmt: str, data: bytes) -> bytes:
    """A foxglove.CompressedImage of `data` as given (`fmt`: png, jpeg)."""
    msg = CompressedImage(timestamp=timestamp(stamp_ns), frame_id=frame_id, format=fmt, data=data)
    return msg.SerializeToString()


def camera_calibration(stamp_ns: int, calib: CameraCalibration) -> bytes:
    """A foxglove.CameraCalibration."""
    msg = PbCalibration(
        timestamp=timestamp(stamp_ns),
        frame_id=calib.frame_id,
        width=calib.width,
        height=calib.height,
        distortion_model=calib.distortion_model,
        D=np.asarray(calib.D, dtype=np.float64).ravel().tolist(),
        K=np.asarray(calib.K, dtype=np.float64).ravel().tolist(),
        R=np.asarray(calib.R, dtype=np.float64).ravel().tolist(),
        P=np.asarray(calib.P, dtype=np.float64).ravel().tolist(),
    )
    return msg.SerializeToString()


FLOAT32_BYTES = 4


def point_cloud(stamp_ns: int, frame_id: str, names: list[str], packed: bytes) -> bytes:
    """A foxglove.PointCloud of float32 fields `names` packed point by point, identity pose."""
    stride = FLOAT32_BYTES * len(names)
    msg = PointCloud(timestamp=timestamp(stamp_ns), frame_id=frame_id, point_stride=stride)
    msg.data = packed
    msg.pose.orientation.w = 1.0
    for i, n in enumerate(names):
        msg.fields.add(name=n, offset=i * FLOAT32_BYTES, type=PackedElementField.FLOAT32)
    return msg.SerializeToString()


def frame_transforms(transforms: Sequence[Transform]) -> bytes:
    """A foxglove.FrameTransforms."""
    msg = FrameTransforms()
    for t in transforms:
        ft = msg.transforms.add(parent_frame_id=t.parent_frame, child_frame_id=t.child_frame)
        ft.timestamp.CopyFrom(timestamp(t.stamp_ns))
        ft.translation.x, ft.translation.y, ft.translation.z = (float(v) for v in t.translation)
        q = ft.rotation
        q.x, q.y, q.z, q.w = (float(v) for v in t.rotation)
    return msg.SerializeToString()


SCHEMAS: dict[str, type[Any]] = {
    "foxglove.RawImage": RawImage,
    "foxglove.CompressedImage": CompressedImage,
    "foxglove.PointCloud": PointCloud,
    "foxglove.CameraCalibration": PbCalibration,
    "foxglove.FrameTransforms": FrameTransforms,
    "foxglove.ImageAnnotations": ImageAnnotations,
    "foxglove.SceneUpdate": SceneUpdate,
    "mcaptools.PedestrianBoxes": PedestrianBoxes,
}
"""The message class of each schema name this package writes."""
