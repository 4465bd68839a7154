"""Dataset converters: folders of a public driving dataset -> an input-style MCAP drive log.

Each converter streams its frames through `mcaptools.io.sensorlog.SensorLogWriter` (so the
log looks like what a robot records: images, scans, calibration, transforms, and ground truth
where the dataset has labels) and returns a `ConvertSummary`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from mcaptools.errors import DecodeError, InputError
from mcaptools.io.decode.compressed import compressed_size, decode_compressed
from mcaptools.io.sensorlog import CompressedFormat, SensorLogWriter, compressed_format
from mcaptools.types import CameraFrame, FloatArray, Transform, UInt8Array
from mcaptools.units import NS_PER_S

FRAME_PERIOD_NS = 100_000_000
"""10 Hz: the frame rate given to datasets that come without timestamps."""

ImageFormat = Literal["png", "jpeg", "raw"]
"""How a converter writes images: a file already in that format passes through byte for
byte; any other is decoded (and, for png/jpeg, re-encoded by OpenCV)."""


@dataclass(frozen=True)
class ConvertSummary:
    """What a converter wrote: the layout it recognised, counts and the time span."""

    layout: str
    images: int
    scans: int
    pedestrians: int
    topics: tuple[str, ...]
    first_stamp_ns: int
    last_stamp_ns: int
    timestamps: str
    """Where the stamps came from: "timestamps.txt" or "10 Hz (no timestamps)"."""
    notes: str = ""
    """Anything else worth a line: what was skipped, where ignore regions went."""

    def __str__(self) -> str:
        span_s = (self.last_stamp_ns - self.first_stamp_ns) / NS_PER_S
        text = (
            f"{self.layout}: {self.images} images, {self.scans} scans, "
            f"{self.pedestrians} pedestrian boxes, {span_s:.1f} s ({self.timestamps})"
        )
        return f"{text}; {self.notes}" if self.notes else text


def rotation_to_quaternion(R: FloatArray) -> FloatArray:
    """Unit quaternion (x, y, z, w) of the rotation nearest to R (3, 3), w >= 0.

    Calibration files print rotations to 7 digits, so R is first made orthonormal (SVD).
    """
    U, _, Vt = np.linalg.svd(np.asarray(R, dtype=np.float64).reshape(3, 3))
    m = U @ Vt
    if np.linalg.det(m) < 0:
        raise ValueError(f"not a rotation (a reflection): {np.asarray(R).tolist()}")
    # Shepperd's method: pivot on the largest of w, x, y, z for stability.
    trace = float(np.trace(m))
    pivots = [trace, m[0, 0], m[1, 1], m[2, 2]]
    k = int(np.argmax(pivots))
    if k == 0:
        s = 2.0 * np.sqrt(1.0 + trace)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4]
    elif k == 1:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [s / 4, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif k == 2:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 1] + m[1, 0]) / s, s / 4, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, s / 4, (m[1, 0] - m[0, 1]) / s]
    quat = np.array(q, dtype=np.float64)
    quat /= np.linalg.norm(quat)
    return -quat if quat[3] < 0 else quat


def transform_from_matrix(
    parent: str, child: str, child_to_parent: FloatArray, stamp_ns: int, static: bool
) -> Transform:
    """The `Transform` of a (4, 4) rigid matrix that maps `child` points into `parent`."""
    m = np.asarray(child_to_parent, dtype=np.float64).reshape(4, 4)
    return Transform(
        parent_frame=parent,
        child_frame=child,
        stamp_ns=stamp_ns,
        translation=m[:3, 3].copy(),
        rotation=rotation_to_quaternion(m[:3, :3]),
        static=static,
    )


@dataclass(frozen=True)
class ImageFile:
    """An image file as stored: its bytes, the format they start with (None: neither PNG
    nor JPEG) and its (width, height) from the header."""

    path: Path
    data: bytes
    fmt: CompressedFormat | None
    width: int
    height: int

    def rgb(self) -> UInt8Array:
        """(H, W, 3) uint8 RGB, decoded as the log's readers decode it."""
        try:
            return decode_compressed(self.data, self.fmt or self.path.suffix)
        except DecodeError as err:
            raise InputError(f"{self.path}: cannot decode the image: {err}") from err


def read_image_file(path: Path) -> ImageFile:
    """The file's bytes and size; the pixels are decoded only where `ImageFile.rgb` is called."""
    try:
        data = path.read_bytes()
    except OSError as err:
        raise InputError(f"{path}: cannot read the image: {err}") from err
    fmt = compressed_format(data)
    try:
        width, height = compressed_size(data, fmt or path.suffix)
    except DecodeError as err:
        raise InputError(f"{path}: not a readable image ({err}); expected PNG or JPEG") from err
    return ImageFile(path, data, fmt, width, height)


def write_image_file(
    writer: SensorLogWriter,
    image: ImageFile,
    topic: str,
    frame_id: str,
    stamp_ns: int,
    image_format: ImageFormat,
) -> None:
    """`image` on `topic` (log time = `stamp_ns`): its own bytes when it already is
    `image_format`, else its pixels through `SensorLogWriter.write_image`."""
    if image.fmt is not None and image.fmt == image_format:
        writer.write_compressed_image(topic, frame_id, stamp_ns, stamp_ns, image.fmt, image.data)
    else:
        frame = CameraFrame(topic, frame_id, stamp_ns, stamp_ns, image.rgb())
        writer.write_image(frame, image_format)
