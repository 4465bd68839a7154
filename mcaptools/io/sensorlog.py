"""Writes input-style drive logs (what a robot records) in foxglove protobuf or ROS 2 CDR.

Used by `mcaptools simulate`, `mcaptools convert kitti` and by tests that need input logs.
Each schema is registered once and each topic gets one channel; sequence numbers count per
channel from 0 and publish_time equals log_time. The output depends only on the calls made
(no wall-clock time, a fixed library string), so the same calls give the same bytes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO, Literal

import cv2
import numpy as np
from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as McapWriter
from mcap_protobuf.schema import build_file_descriptor_set

from mcaptools import __version__
from mcaptools.errors import OutputError, UsageError
from mcaptools.io import ros2msg
from mcaptools.io.decode.compressed import JPEG_SOI, PNG_SIGNATURE
from mcaptools.io.encode import foxglove, ros2
from mcaptools.io.write import indexes
from mcaptools.names import TF_STATIC_TOPIC, LogEncoding
from mcaptools.types import BoxesMessage, CameraCalibration, CameraFrame, LidarScan, Transform

LIBRARY = f"mcaptools {__version__}"
ROS2_PROFILE = "ros2"
ROS2_SCHEMA_ENCODING = "ros2msg"
CDR = "cdr"
PROTOBUF = "protobuf"
FLOAT32_BYTES = 4
XYZ = ("x", "y", "z")
INTENSITY = "intensity"
TF_STATIC_QOS = (
    "- history: 3\n  depth: 0\n  reliability: 1\n  durability: 1\n"
    "  deadline:\n    sec: 2147483647\n    nsec: 4294967295\n"
    "  lifespan:\n    sec: 2147483647\n    nsec: 4294967295\n"
    "  liveliness: 1\n  liveliness_lease_duration:\n    sec: 2147483647\n    nsec: 4294967295\n"
    "  avoid_ros_namespace_conventions: false\n"
)
"""offered_qos_profiles of a latched (transient local) /tf_static publisher, as rosbag2 records."""

_COMPRESSION = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}
_IMAGE_FORMATS = ("raw", "png", "jpeg")
CompressedFormat = Literal["png", "jpeg"]
_SIGNATURES: dict[CompressedFormat, bytes] = {"png": PNG_SIGNATURE, "jpeg": JPEG_SOI}
"""The bytes each compressed format starts with (PNG's 8-byte signature, JPEG's SOI marker)."""


@dataclass(frozen=True)
class _Channel:
    channel_id: int
    schema_name: str


def _check_rgb(frame: CameraFrame) -> None:
    rgb = frame.rgb
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise UsageError(
            f"{frame.topic} at {frame.stamp_ns} ns: image must be (H, W, 3) uint8 RGB, "
            f"got {rgb.shape} {rgb.dtype}"
        )


def compressed_format(data: bytes) -> CompressedFormat | None:
    """The format whose signature `data` starts with ("png" or "jpeg"), or None."""
    for fmt, signature in _SIGNATURES.items():
        if data.startswith(signature):
            return fmt
    return None


def _check_compressed(topic: str, stamp_ns: int, fmt: str, data: bytes) -> None:
    if fmt not in _SIGNATURES:
        raise UsageError(
            f"{topic} at {stamp_ns} ns: unknown compressed format {fmt!r}: use png or jpeg"
        )
    if compressed_format(data) != fmt:
        raise UsageError(
            f"{topic} at {stamp_ns} ns: {len(data)} bytes labelled {fmt} do not start with the "
            f"{fmt} signature {_SIGNATURES[fmt]!r}: pass the file's bytes and its own format"
        )


JPEG_QUALITY = 95
"""OpenCV's own default quality of `write_image`'s JPEG (0..100)."""


def _compress(frame: CameraFrame, fmt: str, jpeg_quality: int = JPEG_QUALITY) -> bytes:
    ext = ".jpg" if fmt == "jpeg" else ".png"
    params = [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality] if fmt == "jpeg" else []
    ok, encoded = cv2.imencode(ext, np.ascontiguousarray(frame.rgb[:, :, ::-1]), params)
    if not ok:
        raise UsageError(f"{frame.topic} at {frame.stamp_ns} ns: OpenCV could not encode {fmt}")
    return bytes(encoded.tobytes())


def _packed_points(scan: LidarScan) -> tuple[list[str], bytes]:
    """Field names and the little-endian float32 point records of a scan."""
    points = np.asarray(scan.points, dtype=np.float32).reshape(-1, 3)
    names = list(XYZ)
    columns = [points]
    if scan.intensity is not None:
        intensity = np.asarray(scan.intensity, dtype=np.float32).reshape(-1, 1)
        if len(intensity) != len(points):
            raise UsageError(
                f"{scan.topic} at {scan.stamp_ns} ns: {len(intensity)} intensities for "
                f"{len(points)} points"
            )
        names.append(INTENSITY)
        columns.append(intensity)
    packed = np.ascontiguousarray(np.hstack(columns), dtype="<f4")
    return names, packed.tobytes()


class SensorLogWriter:
    """Writes a drive log in foxglove (protobuf) or ros2 (CDR) encoding; a context manager."""

    def __init__(
        self,
        path: Path | str,
        encoding: LogEncoding,
        *,
        compression: Literal["zstd", "lz4", "none"] = "zstd",
        chunk_size: int = 1 << 20,
        use_chunking: bool = True,
        use_summary: bool = True,
        attachments: bool = False,
    ) -> None:
        if encoding not in ("foxglove", "ros2"):
            raise UsageError(f"unknown log encoding {encoding!r}: use 'foxglove' or 'ros2'")
        if compression not in _COMPRESSION:
            raise UsageError(f"unknown compression {compression!r}: use zstd, lz4 or none")
        self.path = Path(path)
        self.encoding = encoding
        try:
            self._stream: IO[bytes] = self.path.open("wb")
        except OSError as err:
            raise OutputError(f"cannot write log {self.path}: {err}") from err
        self._writer = McapWriter(
            self._stream,
            chunk_size=chunk_size,
            compression=_COMPRESSION[compression],
            use_chunking=use_chunking,
            repeat_channels=use_summary,
            repeat_schemas=use_summary,
            use_statistics=use_summary,
            use_summary_offsets=use_summary,
            index_types=indexes(attachments) if use_summary else IndexType.NONE,
        )
        self._attachments = attachments
        self._writer.start(profile=ROS2_PROFILE if encoding == "ros2" else "", library=LIBRARY)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, _Channel] = {}
        self._sequences: dict[int, int] = {}
        self._finished = False

    def __enter__(self) -> SensorLogWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.finish()

    def finish(self) -> None:
        """Write the summary and close the file (idempotent)."""
        if self._finished:
            return
        self._finished = True
        try:
            self._writer.finish()  # type: ignore[no-untyped-call]
        finally:
            self._stream.close()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._writer.add_metadata(name, dict(data))

    def add_attachment(self, name: str, media_type: str, data: bytes, log_time_ns: int) -> None:
        """An attachment record (a writer made with `attachments=True` only)."""
        if not self._attachments:
            raise UsageError(
                f"{self.path}: add_attachment on a SensorLogWriter made without attachments=True"
            )
        self._writer.add_attachment(
            create_time=0, log_time=log_time_ns, name=name, media_type=media_type, data=data
        )

    # -- channels ---------------------------------------------------------------------------

    def _schema_id(self, name: str) -> int:
        schema_id = self._schemas.get(name)
        if schema_id is None:
            if self.encoding == "ros2":
                data = ros2msg.full_definition(name).encode("utf-8")
                schema_id = self._writer.register_schema(name, ROS2_SCHEMA_ENCODING, data)
            else:
                fds = build_file_descriptor_set(foxglove.SCHEMAS[name])
                schema_id = self._writer.register_schema(name, PROTOBUF, fds.SerializeToString())
            self._schemas[name] = schema_id
        return schema_id

    def _channel_id(self, topic: str, schema_name: str) -> int:
        channel = self._channels.get(topic)
        if channel is None:
            schema_id = self._schema_id(schema_name)
            metadata = {}
            if self.encoding == "ros2" and topic == TF_STATIC_TOPIC:
                metadata["offered_qos_profiles"] = TF_STATIC_QOS
            message_encoding = CDR if self.encoding == "ros2" else PROTOBUF
            channel_id = self._writer.register_channel(topic, message_encoding, schema_id, metadata)
            channel = _Channel(channel_id, schema_name)
            self._channels[topic] = channel
            self._sequences[channel_id] = 0
        elif channel.schema_name != schema_name:
            raise UsageError(
                f"topic {topic} already carries {channel.schema_name}; cannot also write "
                f"{schema_name} on it: use another topic"
            )
        return channel.channel_id

    def _write(self, topic: str, schema_name: str, data: bytes, log_time_ns: int) -> None:
        if self._finished:
            raise UsageError(f"{self.path}: log already finished; cannot write {topic}")
        channel_id = self._channel_id(topic, schema_name)
        sequence = self._sequences[channel_id]
        self._sequences[channel_id] = sequence + 1
        self._writer.add_message(
            channel_id=channel_id,
            log_time=log_time_ns,
            data=data,
            publish_time=log_time_ns,
            sequence=sequence,
        )

    def _ros2(self) -> bool:
        return self.encoding == "ros2"

    # -- messages ---------------------------------------------------------------------------

    def write_calibration(
        self, topic: str, calib: CameraCalibration, stamp_ns: int, log_time_ns: int
    ) -> None:
        if self._ros2():
            data = ros2.camera_info(stamp_ns, calib)
            self._write(topic, ros2msg.CAMERA_INFO, data, log_time_ns)
            return
        data = foxglove.camera_calibration(stamp_ns, calib)
        self._write(topic, "foxglove.CameraCalibration", data, log_time_ns)

    def write_image(
        self,
        frame: CameraFrame,
        fmt: Literal["raw", "png", "jpeg"] = "raw",
        jpeg_quality: int = JPEG_QUALITY,
    ) -> None:
        """One camera image; raw is rgb8, png/jpeg are compressed with OpenCV (JPEG at
        `jpeg_quality`, 0..100)."""
        _check_rgb(frame)
        if fmt not in _IMAGE_FORMATS:
            raise UsageError(f"unknown image format {fmt!r}: use raw, png or jpeg")
        if fmt == "raw":
            self._write_raw(frame)
            return
        self.write_compressed_image(
            frame.topic, frame.frame_id, frame.stamp_ns, frame.log_time_ns, fmt,
            _compress(frame, fmt, jpeg_quality),
        )  # fmt: skip

    def write_compressed_image(
        self,
        topic: str,
        frame_id: str,
        stamp_ns: int,
        log_time_ns: int,
        fmt: CompressedFormat,
        data: bytes,
    ) -> None:
        """One image already encoded as PNG or JPEG, its bytes written as given.

        foxglove: foxglove.CompressedImage; ros2: sensor_msgs/msg/CompressedImage, `format`
        = `fmt`. `data` must start with the signature of `fmt` (UsageError otherwise), so a
        viewer never gets bytes that are not what the message says.
        """
        _check_compressed(topic, stamp_ns, fmt, data)
        if self._ros2():
            encoded = ros2.compressed_image(stamp_ns, frame_id, fmt, data)
            self._write(topic, ros2msg.COMPRESSED_IMAGE, encoded, log_time_ns)
            return
        encoded = foxglove.compressed_image(stamp_ns, frame_id, fmt, data)
        self._write(topic, "foxglove.CompressedImage", encoded, log_time_ns)

    def _write_raw(self, frame: CameraFrame) -> None:
        if self._ros2():
            height, width = frame.rgb.shape[:2]
            data = ros2.image(
                frame.stamp_ns, frame.frame_id, height=height, width=width,
                encoding="rgb8", step=3 * width, data=np.ascontiguousarray(frame.rgb).tobytes(),
            )  # fmt: skip
            self._write(frame.topic, ros2msg.IMAGE, data, frame.log_time_ns)
            return
        data = foxglove.rgb_image(frame.rgb, frame.frame_id, frame.stamp_ns)
        self._write(frame.topic, "foxglove.RawImage", data, frame.log_time_ns)

    def write_scan(self, scan: LidarScan) -> None:
        """One LiDAR scan: fields x, y, z (+ intensity) float32, unorganised."""
        names, packed = _packed_points(scan)
        if self._ros2():
            stride = FLOAT32_BYTES * len(names)
            fields = [
                ros2msg.PointField(n, i * FLOAT32_BYTES, ros2msg.PointFieldType.FLOAT32)
                for i, n in enumerate(names)
            ]
            n_points = len(packed) // stride
            data = ros2.point_cloud2(
                scan.stamp_ns, scan.frame_id, height=1, width=n_points, fields=fields,
                point_step=stride, row_step=n_points * stride, data=packed,
            )  # fmt: skip
            self._write(scan.topic, ros2msg.POINT_CLOUD2, data, scan.log_time_ns)
            return
        data = foxglove.point_cloud(scan.stamp_ns, scan.frame_id, names, packed)
        self._write(scan.topic, "foxglove.PointCloud", data, scan.log_time_ns)

    def write_transforms(
        self, topic: str, transforms: Sequence[Transform], log_time_ns: int
    ) -> None:
        """foxglove: one foxglove.FrameTransforms; ros2: one tf2_msgs/msg/TFMessage."""
        if self._ros2():
            data = ros2.tf_message(transforms)
            self._write(topic, ros2msg.TF_MESSAGE, data, log_time_ns)
            return
        data = foxglove.frame_transforms(transforms)
        self._write(topic, "foxglove.FrameTransforms", data, log_time_ns)

    def write_truth(self, msg: BoxesMessage) -> None:
        """Pedestrian boxes (mcaptools.PedestrianBoxes) on `msg.topic`."""
        if self._ros2():
            data = ros2.pedestrian_boxes(msg.stamp_ns, msg.frame_id, msg.boxes)
            self._write(msg.topic, ros2msg.PEDESTRIAN_BOXES, data, msg.log_time_ns)
            return
        pb = foxglove.pedestrian_boxes(msg.boxes, msg.frame_id, msg.stamp_ns)
        self._write(msg.topic, "mcaptools.PedestrianBoxes", pb.SerializeToString(), msg.log_time_ns)
