"""Decoders for ROS 2 CDR messages.

Image, CompressedImage, PointCloud2, CameraInfo and TFMessage have fixed layouts and are read
field by field with `CdrReader`, bulk data through `numpy.frombuffer` (no per-point Python).
mcaptools/msg/PedestrianBoxes is read with mcap_ros2's dynamic decoder from the file's own
schema text, so older or newer versions of the message still decode.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from mcap_ros2._dynamic import generate_dynamic

from mcaptools.errors import DecodeError
from mcaptools.io import ros2msg
from mcaptools.io.cdr import CdrReader
from mcaptools.io.decode import Decoded, Decoder, DecoderKind
from mcaptools.io.decode.common import (
    FieldSpec,
    PlainImage,
    PointLayout,
    check_raw_layout,
    extract_points,
    finite_matrices,
    guarded,
    pixels_to_rgb,
    unit_quaternion,
)
from mcaptools.io.decode.compressed import compressed_size, decode_compressed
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

DATATYPE_CODES: dict[int, str] = {
    1: "i1",
    2: "u1",
    3: "i2",
    4: "u2",
    5: "i4",
    6: "u4",
    7: "f4",
    8: "f8",
}
"""sensor_msgs/PointField datatype -> numpy type code (INT8 = 1 ... FLOAT64 = 8)."""
MIN_POINT_FIELD_BYTES = 13
"""A PointField is at least a 4-byte name length, offset, datatype and count."""
MIN_TRANSFORM_BYTES = 8 + 4 + 4 + 7 * 8
"""A TransformStamped is at least a stamp, two string lengths and seven float64."""
K_SIZE, R_SIZE, P_SIZE = 9, 9, 12
ROI_UINT32_FIELDS = 4


def _header(r: CdrReader) -> tuple[int, str]:
    """std_msgs/Header -> (stamp_ns, frame_id)."""
    stamp_ns = r.stamp_ns()
    return stamp_ns, r.string()


def _image_fields(data: bytes) -> tuple[int, str, int, int, str, int, memoryview]:
    """sensor_msgs/msg/Image -> stamp_ns, frame_id, height, width, encoding, step, pixels."""
    r = CdrReader(data)
    stamp_ns, frame_id = _header(r)
    height, width = r.uint32(), r.uint32()
    encoding = r.string()
    r.uint8()  # is_bigendian: irrelevant for 8-bit channels
    step = r.uint32()
    return stamp_ns, frame_id, height, width, encoding, step, r.byte_sequence()


def plain_image(data: bytes) -> PlainImage:
    """A sensor_msgs/msg/Image as it is (its pixels not interpreted); DecodeError if damaged."""
    stamp_ns, frame_id, height, width, encoding, step, pixels = _image_fields(data)
    return PlainImage(stamp_ns, frame_id, width, height, encoding, step, pixels)


def decode_image(data: bytes, topic: str, log_time_ns: int) -> CameraFrame:
    """sensor_msgs/msg/Image (rgb8, bgr8, mono8, bgra8, rgba8; rows of `step` bytes)."""
    stamp_ns, frame_id, height, width, encoding, step, pixels = _image_fields(data)
    rgb = pixels_to_rgb(pixels, width, height, step, encoding)
    return CameraFrame(topic, frame_id, stamp_ns, log_time_ns, rgb)


def image_header(data: bytes, topic: str, log_time_ns: int) -> ImageHeader:
    """sensor_msgs/msg/Image -> ImageHeader; the same layout checks as `decode_image`."""
    stamp_ns, frame_id, height, width, encoding, step, pixels = _image_fields(data)
    check_raw_layout(len(pixels), width, height, step, encoding)
    return ImageHeader(topic, frame_id, stamp_ns, log_time_ns, width, height)


def _compressed_fields(data: bytes) -> tuple[int, str, str, memoryview]:
    """sensor_msgs/msg/CompressedImage -> stamp_ns, frame_id, format, data."""
    r = CdrReader(data)
    stamp_ns, frame_id = _header(r)
    fmt = r.string()
    return stamp_ns, frame_id, fmt, r.byte_sequence()


def decode_compressed_image(data: bytes, topic: str, log_time_ns: int) -> CameraFrame:
    """sensor_msgs/msg/CompressedImage (jpeg, png)."""
    stamp_ns, frame_id, fmt, encoded = _compressed_fields(data)
    rgb = decode_compressed(encoded, fmt)
    return CameraFrame(topic, frame_id, stamp_ns, log_time_ns, rgb)


def compressed_image_header(data: bytes, topic: str, log_time_ns: int) -> ImageHeader:
    """sensor_msgs/msg/CompressedImage -> ImageHeader, the size from the JPEG/PNG header."""
    stamp_ns, frame_id, fmt, encoded = _compressed_fields(data)
    width, height = compressed_size(encoded, fmt)
    return ImageHeader(topic, frame_id, stamp_ns, log_time_ns, width, height)


def _point_fields(r: CdrReader) -> list[FieldSpec]:
    count = r.uint32()
    if count * MIN_POINT_FIELD_BYTES > r.remaining:
        raise DecodeError(f"{count} point fields cannot fit in the {r.remaining} bytes left")
    fields = []
    for _ in range(count):
        name, offset, datatype = r.string(), r.uint32(), r.uint8()
        r.uint32()  # count: only the first element of a field is used
        code = DATATYPE_CODES.get(datatype)
        if code is None:
            raise DecodeError(f"point field {name!r} has unknown datatype {datatype}")
        fields.append(FieldSpec(name, offset, code))
    return fields


def decode_point_cloud2(data: bytes, topic: str, log_time_ns: int) -> LidarScan:
    """sensor_msgs/msg/PointCloud2 (any layout, organised or not, either byte order)."""
    r = CdrReader(data)
    stamp_ns, frame_id = _header(r)
    height, width = r.uint32(), r.uint32()
    fields = _point_fields(r)
    big_endian = bool(r.uint8())
    point_step, row_step = r.uint32(), r.uint32()
    packed = r.byte_sequence()
    r.uint8()  # is_dense: non-finite points are dropped either way
    layout = PointLayout(fields, point_step, width, height, row_step, big_endian)
    points, intensity = extract_points(packed, layout)
    return LidarScan(topic, frame_id, stamp_ns, log_time_ns, points, intensity)


def decode_camera_info(data: bytes, topic: str, log_time_ns: int) -> CameraCalibration:
    """sensor_msgs/msg/CameraInfo -> CameraCalibration (binning and ROI are ignored)."""
    r = CdrReader(data)
    _, frame_id = _header(r)
    height, width = r.uint32(), r.uint32()
    distortion_model = r.string()
    D = r.float64_sequence()
    K = r.float64_array(K_SIZE).reshape(3, 3)
    R = r.float64_array(R_SIZE).reshape(3, 3)
    P = r.float64_array(P_SIZE).reshape(3, 4)
    r.uint32()  # binning_x
    r.uint32()  # binning_y
    for _ in range(ROI_UINT32_FIELDS):
        r.uint32()
    r.uint8()  # roi.do_rectify
    finite_matrices(K=K, P=P, R=R)
    return CameraCalibration(frame_id, width, height, K, P, R, D, distortion_model)


def decode_tf_message(data: bytes, topic: str, log_time_ns: int) -> list[Transform]:
    """tf2_msgs/msg/TFMessage -> list[Transform] (static is decided by the reader)."""
    r = CdrReader(data)
    count = r.uint32()
    if count * MIN_TRANSFORM_BYTES > r.remaining:
        raise DecodeError(f"{count} transforms cannot fit in the {r.remaining} bytes left")
    transforms = []
    for _ in range(count):
        stamp_ns, parent = _header(r)
        child = r.string()
        translation = r.float64_array(3)
        rotation = r.float64_array(4)
        if not np.isfinite(translation).all():
            raise DecodeError(f"translation {translation.tolist()} of {child!r} is not finite")
        transforms.append(
            Transform(parent, child, stamp_ns, translation, unit_quaternion(rotation))
        )
    return transforms


def _field(obj: Any, name: str, default: float = 0.0) -> Any:
    value = getattr(obj, name, None)
    return default if value is None else value


def _dynamic(schema_name: str, schema_data: bytes) -> Callable[[bytes], Any]:
    """mcap_ros2's parser of the channel's own ros2msg text; where the text is broken, one
    that fails every message with the reason."""
    try:
        parse: Callable[[bytes], Any] = generate_dynamic(schema_name, schema_data.decode("utf-8"))[
            schema_name
        ]
    except Exception as err:  # the schema text, not a message, is broken: every message fails
        reason = f"schema {schema_name!r} cannot be parsed ({type(err).__name__}: {err})"

        def broken(data: bytes) -> Any:
            raise DecodeError(reason)

        return broken
    return parse


def _boxes_decoder(schema_name: str, schema_data: bytes) -> Callable[[bytes, str, int], Decoded]:
    """A PedestrianBoxes decoder built from the channel's own ros2msg text."""
    parse = _dynamic(schema_name, schema_data)

    def decode(data: bytes, topic: str, log_time_ns: int) -> BoxesMessage:
        msg = parse(bytes(data))
        stamp = msg.header.stamp
        items = list(msg.boxes)
        boxes = Boxes.create(
            [
                [_field(b, "x_min"), _field(b, "y_min"), _field(b, "x_max"), _field(b, "y_max")]
                for b in items
            ],
            score=[_field(b, "score") for b in items],
            track_id=[_field(b, "track_id", 0) for b in items],
            source=[_field(b, "source", 0) for b in items],
            range_m=[_field(b, "range_m") for b in items],
            visibility=[_field(b, "visibility") for b in items],
        )
        stamp_ns = int(stamp.sec) * NS_PER_S + int(stamp.nanosec)
        return BoxesMessage(topic, str(msg.header.frame_id), stamp_ns, log_time_ns, boxes)

    return decode


def _scene_decoder(schema_name: str, schema_data: bytes) -> Callable[[bytes, str, int], Decoded]:
    """A visualization_msgs/MarkerArray decoder (its CUBE markers, each labelled with the
    text marker that `io/encode/ros2.py` pairs with it), from the channel's own text."""
    parse = _dynamic(schema_name, schema_data)

    def decode(data: bytes, topic: str, log_time_ns: int) -> SceneMessage:
        markers = list(parse(bytes(data)).markers)
        labels = {
            (str(m.ns), int(m.id)): str(m.text)
            for m in markers
            if int(m.type) == ros2msg.MARKER_TEXT
        }
        cubes = []
        for m in markers:
            if int(m.type) != ros2msg.MARKER_CUBE:
                continue
            p, s = m.pose.position, m.scale
            ns = str(m.ns)
            cubes.append(
                SceneCube(
                    f"{ns}#{int(m.id)}",
                    str(m.header.frame_id),
                    np.array([p.x, p.y, p.z], np.float64),
                    np.array([s.x, s.y, s.z], np.float64),
                    labels.get((ns + ros2msg.MARKER_LABELS_SUFFIX, int(m.id)), ""),
                )
            )
        stamp = markers[0].header.stamp if markers else None
        stamp_ns = int(stamp.sec) * NS_PER_S + int(stamp.nanosec) if stamp is not None else 0
        return SceneMessage(topic, stamp_ns, log_time_ns, cubes)

    return decode


_FIXED: dict[str, tuple[DecoderKind, Callable[[bytes, str, int], Decoded]]] = {
    ros2msg.short_name(ros2msg.IMAGE): ("image", decode_image),
    ros2msg.short_name(ros2msg.COMPRESSED_IMAGE): ("image", decode_compressed_image),
    ros2msg.short_name(ros2msg.POINT_CLOUD2): ("scan", decode_point_cloud2),
    ros2msg.short_name(ros2msg.CAMERA_INFO): ("calibration", decode_camera_info),
    ros2msg.short_name(ros2msg.TF_MESSAGE): ("transforms", decode_tf_message),
}


_HEADERS: dict[str, Callable[[bytes, str, int], ImageHeader]] = {
    ros2msg.short_name(ros2msg.IMAGE): image_header,
    ros2msg.short_name(ros2msg.COMPRESSED_IMAGE): compressed_image_header,
}


def decoder_for(schema_name: str, schema_data: bytes) -> Decoder | None:
    """The decoder of a CDR channel with ros2msg schema `schema_name`, or None if not ours."""
    key = ros2msg.short_name(schema_name)
    if key in _FIXED:
        kind, fn = _FIXED[key]
        header = _HEADERS.get(key)
        return Decoder(
            kind, guarded(schema_name, fn), guarded(schema_name, header) if header else None
        )
    if key == ros2msg.short_name(ros2msg.PEDESTRIAN_BOXES):
        return Decoder("boxes", guarded(schema_name, _boxes_decoder(schema_name, schema_data)))
    if key == ros2msg.short_name(ros2msg.MARKER_ARRAY):
        return Decoder("scene", guarded(schema_name, _scene_decoder(schema_name, schema_data)))
    return None
