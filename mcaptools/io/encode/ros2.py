"""Vocabulary -> ROS 2 messages (CDR, with the `ros2msg` definitions of `io/ros2msg.py`):
one encoder per message, the twins of `io/decode/ros2.py`'s decoders. Each returns the
message's serialised bytes."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from mcaptools.io.cdr import CdrBuilder
from mcaptools.io.encode.drawing import (
    LABEL_BACKGROUND,
    LABEL_LIFT_M,
    RGBA,
    TRACK_CUBE_COLOR,
    Cube,
    Layer,
    corners,
    label_position,
)
from mcaptools.io.ros2msg import MARKER_CUBE, MARKER_LABELS_SUFFIX, MARKER_TEXT, PointField
from mcaptools.types import Boxes, CameraCalibration, Float32Array, Transform, UInt8Array
from mcaptools.units import NS_PER_S


def _header(b: CdrBuilder, stamp_ns: int, frame_id: str) -> CdrBuilder:
    return b.stamp_ns(stamp_ns).string(frame_id)


def image(
    stamp_ns: int,
    frame_id: str,
    *,
    height: int,
    width: int,
    encoding: str,
    step: int,
    data: bytes | memoryview,
    is_bigendian: bool = False,
) -> bytes:
    """A sensor_msgs/msg/Image."""
    b = _header(CdrBuilder(), stamp_ns, frame_id)
    b.uint32(height).uint32(width).string(encoding).uint8(int(is_bigendian)).uint32(step)
    return b.byte_sequence(data).getvalue()


def depth_image(depth_m: Float32Array, frame_id: str, stamp_ns: int) -> bytes:
    """A (H, W) float32 depth image in metres as a sensor_msgs/msg/Image 32FC1
    (little-endian)."""
    h, w = depth_m.shape  # (H, W), or ValueError
    data = np.ascontiguousarray(depth_m, dtype="<f4").reshape(-1).view(np.uint8).data
    return image(stamp_ns, frame_id, height=h, width=w, encoding="32FC1", step=4 * w, data=data)


def rgb_image(rgb: UInt8Array, frame_id: str, stamp_ns: int) -> bytes:
    """A (H, W, 3) uint8 RGB image as a sensor_msgs/msg/Image rgb8."""
    h, w, _ = rgb.shape  # (H, W, 3), or ValueError
    data = np.ascontiguousarray(rgb, dtype=np.uint8).reshape(-1).data
    return image(stamp_ns, frame_id, height=h, width=w, encoding="rgb8", step=3 * w, data=data)


def compressed_image(stamp_ns: int, frame_id: str, fmt: str, data: bytes) -> bytes:
    """A sensor_msgs/msg/CompressedImage (`fmt` e.g. 'jpeg' or 'png')."""
    return _header(CdrBuilder(), stamp_ns, frame_id).string(fmt).byte_sequence(data).getvalue()


def point_cloud2(
    stamp_ns: int,
    frame_id: str,
    *,
    height: int,
    width: int,
    fields: Sequence[PointField],
    point_step: int,
    row_step: int,
    data: bytes | memoryview,
    is_bigendian: bool = False,
    is_dense: bool = True,
) -> bytes:
    """A sensor_msgs/msg/PointCloud2 with the given layout and raw `data`."""
    b = _header(CdrBuilder(), stamp_ns, frame_id).uint32(height).uint32(width)
    b.uint32(len(fields))
    for f in fields:
        b.string(f.name).uint32(f.offset).uint8(f.datatype).uint32(f.count)
    b.uint8(int(is_bigendian)).uint32(point_step).uint32(row_step).byte_sequence(data)
    return b.uint8(int(is_dense)).getvalue()


def camera_info(stamp_ns: int, calib: CameraCalibration) -> bytes:
    """A sensor_msgs/msg/CameraInfo (binning 0, empty ROI)."""
    b = _header(CdrBuilder(), stamp_ns, calib.frame_id).uint32(calib.height).uint32(calib.width)
    b.string(calib.distortion_model).float64_sequence(np.asarray(calib.D, dtype=np.float64).ravel())
    b.float64_array(np.asarray(calib.K, dtype=np.float64).reshape(9))
    b.float64_array(np.asarray(calib.R, dtype=np.float64).reshape(9))
    b.float64_array(np.asarray(calib.P, dtype=np.float64).reshape(12))
    b.uint32(0).uint32(0)  # binning_x, binning_y
    b.uint32(0).uint32(0).uint32(0).uint32(0).uint8(0)  # roi: offsets, size, do_rectify
    return b.getvalue()


def tf_message(transforms: Sequence[Transform]) -> bytes:
    """A tf2_msgs/msg/TFMessage (header.frame_id = parent, child_frame_id = child)."""
    b = CdrBuilder().uint32(len(transforms))
    for t in transforms:
        _header(b, t.stamp_ns, t.parent_frame).string(t.child_frame)
        b.float64_array(np.asarray(t.translation, dtype=np.float64).reshape(3))
        b.float64_array(np.asarray(t.rotation, dtype=np.float64).reshape(4))
    return b.getvalue()


def pedestrian_boxes(stamp_ns: int, frame_id: str, boxes: Boxes) -> bytes:
    """A mcaptools/msg/PedestrianBoxes."""
    b = _header(CdrBuilder(), stamp_ns, frame_id).uint32(len(boxes))
    for i in range(len(boxes)):
        b.uint32(int(boxes.track_id[i]))
        for v in boxes.xyxy[i]:
            b.float64(float(v))
        b.float64(float(boxes.score[i])).uint8(int(boxes.source[i]))
        b.float64(float(boxes.range_m[i])).float64(float(boxes.visibility[i]))
    return b.getvalue()


POINTS_LINE_LOOP = 2
"""foxglove_msgs/PointsAnnotation.LINE_LOOP."""


def _color(b: CdrBuilder, rgba: RGBA) -> CdrBuilder:
    """A foxglove_msgs/Color (float64 r, g, b, a)."""
    for v in rgba:
        b.float64(v)
    return b


def image_annotations(layers: Sequence[Layer], stamp_ns: int) -> bytes:
    """A foxglove_msgs/msg/ImageAnnotations (what Foxglove draws on a ROS 2 image): each box
    a 4-point LINE_LOOP, each label a text above it; the twin of `foxglove.box_annotations`."""
    boxes_of = [(boxes.xyxy.tolist(), style, labels) for boxes, style, labels in layers]
    b = CdrBuilder().uint32(0)  # no circles
    b.uint32(sum(len(boxes) for boxes, _, _ in boxes_of))
    for boxes, style, _ in boxes_of:
        for box in boxes:
            b.stamp_ns(stamp_ns).uint8(POINTS_LINE_LOOP).uint32(4)
            for x, y in corners(box):
                b.float64(x).float64(y)
            _color(b, style.color).uint32(0)  # outline colour, no per-point colours
            _color(b, (0.0, 0.0, 0.0, 0.0)).float64(style.thickness)  # no fill
    texts = [
        (box, style, label)
        for boxes, style, labels in boxes_of
        for box, label in zip(boxes, labels, strict=True)
        if label
    ]
    b.uint32(len(texts))
    for box, style, label in texts:
        x, y = label_position(box, style)
        b.stamp_ns(stamp_ns).float64(x).float64(y).string(label).float64(style.font_size)
        _color(_color(b, style.color), LABEL_BACKGROUND)
    return b.getvalue()


LABEL_HEIGHT_M = 0.3
"""Height of a cube's label text (a TEXT_VIEW_FACING marker's scale.z)."""


def _marker(
    b: CdrBuilder,
    cube: Cube,
    stamp_ns: int,
    lifetime_ns: int,
    *,
    kind: int,
    namespace: str,
    position: tuple[float, float, float],
    scale: tuple[float, float, float],
    color: RGBA,
    text: str,
) -> None:
    """One visualization_msgs/Marker (ADD) with nothing in its optional fields."""
    _header(b, stamp_ns, cube.frame_id).string(namespace).int32(cube.track_id)
    b.int32(kind).int32(0)  # action ADD
    for v in (*position, 0.0, 0.0, 0.0, 1.0, *scale):  # pose (identity rotation), scale
        b.float64(v)
    for v in color:
        b.float32(v)
    sec, nanosec = divmod(lifetime_ns, NS_PER_S)
    b.int32(sec).uint32(nanosec).uint8(0)  # lifetime, frame_locked
    b.uint32(0).uint32(0).string("")  # points, colors, texture_resource
    _header(b, 0, "").string("").uint32(0)  # texture: an empty CompressedImage
    b.uint32(0).string(text).string("")  # uv_coordinates, text, mesh_resource
    b.string("").uint32(0).uint8(0)  # mesh_file, mesh_use_embedded_materials


def marker_array(cubes: Sequence[Cube], stamp_ns: int, lifetime_ns: int) -> bytes:
    """A visualization_msgs/msg/MarkerArray (RViz, Foxglove): per cube a CUBE marker
    (namespace "pedestrians", id the track id) and its label (TEXT_VIEW_FACING, in the
    namespace + MARKER_LABELS_SUFFIX) above it; each vanishes after `lifetime_ns` unless renewed.
    The twin of `foxglove.scene_update`."""
    b = CdrBuilder().uint32(2 * len(cubes))
    r, g, bl, _ = TRACK_CUBE_COLOR
    for cube in cubes:
        x, y, z = cube.centre
        _marker(
            b,
            cube,
            stamp_ns,
            lifetime_ns,
            kind=MARKER_CUBE,
            namespace=cube.namespace,
            position=cube.centre,
            scale=cube.size,
            color=TRACK_CUBE_COLOR,
            text="",
        )
        top = z + cube.size[2] / 2 + LABEL_LIFT_M
        _marker(
            b,
            cube,
            stamp_ns,
            lifetime_ns,
            kind=MARKER_TEXT,
            namespace=cube.namespace + MARKER_LABELS_SUFFIX,
            position=(x, y, top),
            scale=(0.0, 0.0, LABEL_HEIGHT_M),
            color=(r, g, bl, 1.0),
            text=cube.label,
        )
    return b.getvalue()
