"""Message decoders: MCAP message bytes -> the vocabulary of `mcaptools.types`.

`decoder_for(message_encoding, schema_name, schema_encoding, schema_data)` returns a `Decoder`
for the messages this package understands, or None for any other channel (those are only copied).
The reader asks once per channel and caches the answer.

Kinds and what their decoders return (topic and log_time are passed in by the reader):
  "image"        -> CameraFrame          (foxglove.RawImage/CompressedImage,
                                          sensor_msgs Image/CompressedImage)
  "scan"         -> LidarScan            (foxglove.PointCloud, sensor_msgs/msg/PointCloud2)
  "calibration"  -> CameraCalibration    (foxglove.CameraCalibration, sensor_msgs/msg/CameraInfo)
  "transforms"   -> list[Transform]      (foxglove.FrameTransform(s), tf2_msgs/msg/TFMessage)
  "boxes"        -> BoxesMessage         (mcaptools.PedestrianBoxes, protobuf or ros2msg)
  "scene"        -> SceneMessage         (foxglove.SceneUpdate, visualization_msgs/MarkerArray:
                                          their cubes, as ped-annotate's /pedestrians/scene)
`plain_image(message_encoding, data)` reads an uncompressed image message as it is (what
reads ped-annotate's own depth and colour channels back, in either encoding).
Image decoders also have a `header` function -> ImageHeader (stamp, frame_id, size) that does
not touch the pixels, for runs that never look at them.
Decoders raise `mcaptools.errors.DecodeError` (with the reason) on a message they cannot read.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, TypeAlias

from mcaptools.io.decode.common import PlainImage
from mcaptools.types import (
    BoxesMessage,
    CameraCalibration,
    CameraFrame,
    ImageHeader,
    LidarScan,
    SceneMessage,
    Transform,
)

DecoderKind: TypeAlias = Literal["image", "scan", "calibration", "transforms", "boxes", "scene"]
Decoded: TypeAlias = (
    CameraFrame | LidarScan | CameraCalibration | list[Transform] | BoxesMessage | SceneMessage
)

PROTOBUF = "protobuf"
CDR = "cdr"
ROS2MSG = "ros2msg"


@dataclass(frozen=True)
class Decoder:
    """What a channel holds (`kind`) and how to decode one of its messages.

    `decode(data, topic, log_time_ns)` returns the decoded value or raises DecodeError;
    `header(data, topic, log_time_ns)` (images only, else None) the image's header alone.
    """

    kind: DecoderKind
    decode: Callable[[bytes, str, int], Decoded]
    header: Callable[[bytes, str, int], ImageHeader] | None = None


def decoder_for(
    message_encoding: str, schema_name: str, schema_encoding: str, schema_data: bytes
) -> Decoder | None:
    """The decoder of a channel, or None when this package does not read its messages."""
    if message_encoding == PROTOBUF and schema_encoding == PROTOBUF:
        from mcaptools.io.decode import foxglove

        return foxglove.decoder_for(schema_name)
    if message_encoding == CDR and schema_encoding == ROS2MSG:
        from mcaptools.io.decode import ros2

        return ros2.decoder_for(schema_name, schema_data)
    return None


def plain_image(message_encoding: str, data: bytes) -> PlainImage:
    """An uncompressed image message (foxglove.RawImage or sensor_msgs/msg/Image, by the
    channel's message encoding) as it is; DecodeError when it cannot be read."""
    if message_encoding == CDR:
        from mcaptools.io.decode import ros2

        return ros2.plain_image(data)
    from mcaptools.io.decode import foxglove

    return foxglove.plain_image(data)
