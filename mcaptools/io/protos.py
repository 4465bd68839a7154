"""Vocabulary -> the protobuf messages of the annotation channels (Foxglove schemas, ours)."""

from __future__ import annotations

import numpy as np
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from google.protobuf.timestamp_pb2 import Timestamp

from mcaptools.schemas.mcaptools.pedestrian_boxes_pb2 import PedestrianBox, PedestrianBoxes
from mcaptools.types import Boxes, Float32Array, UInt8Array

__all__ = ["PedestrianBoxes", "RawImage", "depth_image", "pedestrian_boxes", "rgb_image"]

NS_PER_S = 1_000_000_000


def timestamp(stamp_ns: int) -> Timestamp:
    return Timestamp(seconds=stamp_ns // NS_PER_S, nanos=stamp_ns % NS_PER_S)


def depth_image(depth_m: Float32Array, frame_id: str, stamp_ns: int) -> RawImage:
    """A (H, W) float32 depth image in metres as a foxglove.RawImage 32FC1 (little-endian)."""
    h, w = depth_m.shape
    data = np.ascontiguousarray(depth_m, dtype="<f4").tobytes()
    return RawImage(
        timestamp=timestamp(stamp_ns),
        frame_id=frame_id,
        width=w,
        height=h,
        encoding="32FC1",
        step=4 * w,
        data=data,
    )


def rgb_image(rgb: UInt8Array, frame_id: str, stamp_ns: int) -> RawImage:
    """A (H, W, 3) uint8 RGB image as a foxglove.RawImage rgb8."""
    h, w, _ = rgb.shape
    return RawImage(
        timestamp=timestamp(stamp_ns),
        frame_id=frame_id,
        width=w,
        height=h,
        encoding="rgb8",
        step=3 * w,
        data=np.ascontiguousarray(rgb).tobytes(),
    )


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
