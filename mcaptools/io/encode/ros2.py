"""Vocabulary -> ROS 2 messages (CDR, with the `ros2msg` definitions of `io/ros2msg.py`):
one encoder per message, the twins of `io/decode/ros2.py`'s decoders. Each returns the
message's serialised bytes."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from mcaptools.io.cdr import CdrBuilder
from mcaptools.io.ros2msg import PointField
from mcaptools.types import Boxes, CameraCalibration, Transform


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
