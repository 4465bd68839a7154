"""The annotation channels in either encoding: `OutputEncoding` gives each kind of channel its
schema and encodes its messages, as protobuf with Foxglove's schemas (`PROTOBUF`) or as ROS 2
messages with their ros2msg definitions (`ROS2`), so a ROS 2 bag stays one encoding
(`ped-annotate --output-encoding`, DESIGN.md's channel contract):

  kind         protobuf                    ros2
  image        foxglove.RawImage           sensor_msgs/msg/Image
  annotations  foxglove.ImageAnnotations   foxglove_msgs/msg/ImageAnnotations
  boxes        mcaptools.PedestrianBoxes   mcaptools/msg/PedestrianBoxes
  scene        foxglove.SceneUpdate        visualization_msgs/msg/MarkerArray
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Any, ClassVar, Literal, Protocol

from mcap_protobuf.schema import build_file_descriptor_set

from mcaptools.io.encode import foxglove, ros2
from mcaptools.io.encode.drawing import Cube, Layer
from mcaptools.io.ros2msg import (
    IMAGE,
    IMAGE_ANNOTATIONS,
    MARKER_ARRAY,
    PEDESTRIAN_BOXES,
    full_definition,
)
from mcaptools.types import Boxes, Float32Array, UInt8Array

EncodingName = Literal["protobuf", "ros2"]
ENCODING_CHOICES = ("auto", "protobuf", "ros2")
"""`--output-encoding`: auto is the input's camera encoding."""


class ChannelKind(Enum):
    IMAGE = "image"
    ANNOTATIONS = "annotations"
    BOXES = "boxes"
    SCENE = "scene"


@dataclass(frozen=True)
class Schema:
    """An MCAP schema record: name, encoding (protobuf, ros2msg) and data."""

    name: str
    encoding: str
    data: bytes


class OutputEncoding(Protocol):
    """How the annotation channels of one run are written: the message encoding of their
    channels, the schema of each kind, one encoder per message."""

    name: EncodingName
    message_encoding: str
    sidecar_profile: str
    """The MCAP profile of an `--only-annotations` file in this encoding."""

    def schema(self, kind: ChannelKind) -> Schema: ...

    def depth_image(self, depth_m: Float32Array, frame_id: str, stamp_ns: int) -> bytes: ...

    def rgb_image(self, rgb: UInt8Array, frame_id: str, stamp_ns: int) -> bytes: ...

    def boxes(self, boxes: Boxes, frame_id: str, stamp_ns: int) -> bytes: ...

    def annotations(self, layers: list[Layer], stamp_ns: int) -> bytes: ...

    def scene(self, cubes: Sequence[Cube], stamp_ns: int, lifetime_ns: int) -> bytes: ...


class Protobuf:
    """Foxglove's protobuf schemas and mcaptools.PedestrianBoxes (self-describing)."""

    name: EncodingName = "protobuf"
    message_encoding = "protobuf"
    sidecar_profile = ""
    _CLASSES: ClassVar[dict[ChannelKind, Any]] = {
        ChannelKind.IMAGE: foxglove.RawImage,
        ChannelKind.ANNOTATIONS: foxglove.ImageAnnotations,
        ChannelKind.BOXES: foxglove.PedestrianBoxes,
        ChannelKind.SCENE: foxglove.SceneUpdate,
    }

    def schema(self, kind: ChannelKind) -> Schema:
        message_class = self._CLASSES[kind]
        fds = build_file_descriptor_set(message_class=message_class)
        return Schema(message_class.DESCRIPTOR.full_name, "protobuf", fds.SerializeToString())

    def depth_image(self, depth_m: Float32Array, frame_id: str, stamp_ns: int) -> bytes:
        return foxglove.depth_image(depth_m, frame_id, stamp_ns)

    def rgb_image(self, rgb: UInt8Array, frame_id: str, stamp_ns: int) -> bytes:
        return foxglove.rgb_image(rgb, frame_id, stamp_ns)

    def boxes(self, boxes: Boxes, frame_id: str, stamp_ns: int) -> bytes:
        msg = foxglove.pedestrian_boxes(boxes, frame_id, stamp_ns)
        return msg.SerializeToString(deterministic=True)

    def annotations(self, layers: list[Layer], stamp_ns: int) -> bytes:
        return foxglove.box_annotations(layers, stamp_ns).SerializeToString(deterministic=True)

    def scene(self, cubes: Sequence[Cube], stamp_ns: int, lifetime_ns: int) -> bytes:
        msg = foxglove.scene_update(list(cubes), stamp_ns, lifetime_ns)
        return msg.SerializeToString(deterministic=True)


class Ros2:
    """ROS 2 messages (CDR) with their ros2msg definitions embedded, as rosbag2 stores them."""

    name: EncodingName = "ros2"
    message_encoding = "cdr"
    sidecar_profile = "ros2"
    _TYPES: ClassVar[dict[ChannelKind, str]] = {
        ChannelKind.IMAGE: IMAGE,
        ChannelKind.ANNOTATIONS: IMAGE_ANNOTATIONS,
        ChannelKind.BOXES: PEDESTRIAN_BOXES,
        ChannelKind.SCENE: MARKER_ARRAY,
    }

    def schema(self, kind: ChannelKind) -> Schema:
        name = self._TYPES[kind]
        return Schema(name, "ros2msg", full_definition(name).encode())

    def depth_image(self, depth_m: Float32Array, frame_id: str, stamp_ns: int) -> bytes:
        return ros2.depth_image(depth_m, frame_id, stamp_ns)

    def rgb_image(self, rgb: UInt8Array, frame_id: str, stamp_ns: int) -> bytes:
        return ros2.rgb_image(rgb, frame_id, stamp_ns)

    def boxes(self, boxes: Boxes, frame_id: str, stamp_ns: int) -> bytes:
        return ros2.pedestrian_boxes(stamp_ns, frame_id, boxes)

    def annotations(self, layers: list[Layer], stamp_ns: int) -> bytes:
        return ros2.image_annotations(layers, stamp_ns)

    def scene(self, cubes: Sequence[Cube], stamp_ns: int, lifetime_ns: int) -> bytes:
        return ros2.marker_array(cubes, stamp_ns, lifetime_ns)


PROTOBUF: OutputEncoding = Protobuf()
ROS2: OutputEncoding = Ros2()


def output_encoding(name: EncodingName) -> OutputEncoding:
    """The encoding called `name` (protobuf, ros2)."""
    return ROS2 if name == "ros2" else PROTOBUF


def resolve(choice: str, camera_encodings: Sequence[str]) -> EncodingName:
    """`--output-encoding`'s choice for a log whose cameras' channels have these message
    encodings: auto is ros2 where every camera is CDR (a ROS 2 bag), else protobuf."""
    if choice == "ros2":
        return "ros2"
    if choice == "protobuf":
        return "protobuf"
    cdr = bool(camera_encodings) and all(e == ROS2.message_encoding for e in camera_encodings)
    return "ros2" if cdr else "protobuf"
