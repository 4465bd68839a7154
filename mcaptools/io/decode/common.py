"""Helpers shared by the foxglove and ROS 2 decoders: raw pixels, packed points, poses, error
wrapping (compressed images: `compressed.py`)."""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from mcaptools.errors import DecodeError
from mcaptools.types import Float32Array, FloatArray, UInt8Array

T = TypeVar("T")
Buffer = bytes | bytearray | memoryview

CHANNELS_BY_ENCODING: dict[str, int] = {"rgb8": 3, "bgr8": 3, "mono8": 1, "bgra8": 4, "rgba8": 4}
"""8-bit colour encodings this package turns into RGB, and their channels per pixel."""
INTENSITY_FIELD = "intensity"
XYZ_FIELDS = ("x", "y", "z")


DEPTH_ENCODING = "32FC1"
"""The encoding of ped-annotate's depth images: little-endian float32 metres."""


@dataclass(frozen=True)
class PlainImage:
    """An uncompressed image message as it is (foxglove.RawImage, sensor_msgs/msg/Image): what
    reads ped-annotate's own image channels back (depth 32FC1, colour rgb8)."""

    stamp_ns: int
    frame_id: str
    width: int
    height: int
    encoding: str
    step: int
    data: Buffer

    def depth(self) -> Float32Array | None:
        """(H, W) metres of a 32FC1 image with rows of 4 * width bytes; None otherwise."""
        w, h = self.width, self.height
        if self.encoding != DEPTH_ENCODING or self.step != 4 * w or len(self.data) != 4 * w * h:
            return None
        return np.frombuffer(self.data, dtype="<f4").reshape(h, w).astype(np.float32)

    def rgb(self) -> UInt8Array | None:
        """(H, W, 3) of an rgb8 image with rows of 3 * width bytes; None otherwise."""
        w, h = self.width, self.height
        if self.encoding != "rgb8" or self.step != 3 * w or len(self.data) != 3 * w * h:
            return None
        return np.frombuffer(self.data, dtype=np.uint8).reshape(h, w, 3).copy()


def guarded(what: str, fn: Callable[[bytes, str, int], T]) -> Callable[[bytes, str, int], T]:
    """Wrap decoder `fn` so that every failure is a DecodeError naming topic, time and `what`.

    Malformed bytes make parsers fail in many ways (protobuf, struct, numpy, cv2); at this
    boundary each becomes one DecodeError, chained to the original, that the reader counts.
    """

    @functools.wraps(fn)
    def decode(data: bytes, topic: str, log_time_ns: int) -> T:
        try:
            return fn(data, topic, log_time_ns)
        except DecodeError as err:
            raise DecodeError(f"{topic} at log time {log_time_ns} ns: {what}: {err}") from err
        except MemoryError:
            raise
        except Exception as err:
            raise DecodeError(
                f"{topic} at log time {log_time_ns} ns: {what}: malformed message "
                f"({type(err).__name__}: {err})"
            ) from err

    return decode


def check_raw_layout(size: int, width: int, height: int, step: int, encoding: str) -> int:
    """The row step of a raw image of `size` bytes (0 = packed rows); DecodeError when the
    encoding is not one we read or the bytes do not fit the layout."""
    channels = CHANNELS_BY_ENCODING.get(encoding)
    if channels is None:
        known = ", ".join(CHANNELS_BY_ENCODING)
        raise DecodeError(f"unsupported encoding {encoding!r} (images must be one of {known})")
    if width <= 0 or height <= 0:
        raise DecodeError(f"empty image ({width}x{height})")
    row_bytes = width * channels
    if step == 0:
        step = row_bytes
    if step < row_bytes:
        raise DecodeError(f"step {step} is less than width {width} x {channels} bytes")
    if size != height * step:
        raise DecodeError(
            f"{encoding} image {width}x{height} with step {step} needs {height * step} bytes, "
            f"got {size}"
        )
    return step


def pixels_to_rgb(data: Buffer, width: int, height: int, step: int, encoding: str) -> UInt8Array:
    """(H, W, 3) RGB uint8 from raw rows of `step` bytes (padding after each row is dropped)."""
    step = check_raw_layout(len(data), width, height, step, encoding)
    channels = CHANNELS_BY_ENCODING[encoding]
    rows = np.frombuffer(data, dtype=np.uint8).reshape(height, step)
    pixels = rows[:, : width * channels].reshape(height, width, channels)
    return _to_rgb(pixels, encoding)


def _to_rgb(pixels: UInt8Array, encoding: str) -> UInt8Array:
    if encoding == "mono8":
        rgb = np.repeat(pixels, 3, axis=2)
    elif encoding in ("bgr8", "bgra8"):
        rgb = pixels[:, :, 2::-1]
    else:
        rgb = pixels[:, :, :3]
    return np.array(rgb, dtype=np.uint8, order="C", copy=True)


@dataclass(frozen=True)
class FieldSpec:
    """One packed field of a point: byte `offset` within the point and numpy type code ('f4')."""

    name: str
    offset: int
    type_code: str


@dataclass(frozen=True)
class PointLayout:
    """How points sit in a buffer: `height` rows of `width` points, `row_step` bytes a row."""

    fields: Sequence[FieldSpec]
    point_step: int
    width: int
    height: int
    row_step: int
    big_endian: bool = False


def extract_points(data: Buffer, layout: PointLayout) -> tuple[Float32Array, Float32Array | None]:
    """x, y, z (N, 3) float32 and intensity (N,) or None; rows with non-finite xyz dropped."""
    by_name: dict[str, FieldSpec] = {}
    for f in layout.fields:
        by_name.setdefault(f.name, f)
    missing = [name for name in XYZ_FIELDS if name not in by_name]
    if missing:
        raise DecodeError(
            f"point cloud has no {', '.join(missing)} field (fields: {list(by_name)})"
        )
    wanted = [by_name[n] for n in (*XYZ_FIELDS, INTENSITY_FIELD) if n in by_name]
    records = _records(data, layout, wanted)
    with np.errstate(over="ignore", invalid="ignore"):  # float64 beyond float32 -> inf, dropped
        xyz = np.stack([records[n].astype(np.float32) for n in XYZ_FIELDS], axis=1)
        intensity = None
        if INTENSITY_FIELD in by_name:
            intensity = records[INTENSITY_FIELD].astype(np.float32)
    return finite_rows(xyz, intensity)


def finite_rows(
    xyz: Float32Array, intensity: Float32Array | None
) -> tuple[Float32Array, Float32Array | None]:
    """The rows of `xyz` (and `intensity`) whose x, y and z are all finite, contiguous.

    Dense clouds (every point finite, the common case) come back without a copy when they
    already are contiguous float32. (`all(axis=1)` and boolean indexing cost ~1.5 ms each on
    a 120k-point cloud; the column test and `np.take` below ~0.2 ms.)
    """
    finite = np.isfinite(xyz)
    if finite.all():
        points = np.ascontiguousarray(xyz, dtype=np.float32)
        if intensity is None:
            return points, None
        return points, np.ascontiguousarray(intensity, dtype=np.float32)
    keep = np.flatnonzero(finite[:, 0] & finite[:, 1] & finite[:, 2])
    points = np.ascontiguousarray(np.take(xyz, keep, axis=0), dtype=np.float32)
    if intensity is None:
        return points, None
    return points, np.ascontiguousarray(np.take(intensity, keep), dtype=np.float32)


def _records(data: Buffer, layout: PointLayout, wanted: Sequence[FieldSpec]) -> np.ndarray:
    """The points as a flat structured array holding only the `wanted` fields."""
    step, width, height = layout.point_step, layout.width, layout.height
    if step <= 0:
        raise DecodeError(f"point step {step} must be positive")
    if width < 0 or height < 0:
        raise DecodeError(f"negative cloud size {width}x{height}")
    row_bytes = width * step
    if layout.row_step < row_bytes:
        raise DecodeError(f"row step {layout.row_step} is less than {width} points x {step} bytes")
    if len(data) != height * layout.row_step:
        raise DecodeError(
            f"cloud {width}x{height} with row step {layout.row_step} needs "
            f"{height * layout.row_step} bytes, got {len(data)}"
        )
    prefix = ">" if layout.big_endian else "<"
    dtypes = [np.dtype(prefix + f.type_code) for f in wanted]
    for f, dt in zip(wanted, dtypes, strict=True):
        if f.offset < 0 or f.offset + dt.itemsize > step:
            raise DecodeError(
                f"field {f.name!r} at offset {f.offset} ({dt.itemsize} bytes) overruns the "
                f"{step}-byte point"
            )
    record = np.dtype(
        {
            "names": [f.name for f in wanted],
            "formats": dtypes,
            "offsets": [f.offset for f in wanted],
            "itemsize": step,
        }
    )
    if height == 0 or width == 0:
        return np.zeros(0, dtype=record)
    if layout.row_step == row_bytes:  # no row padding: view the buffer as it is
        return np.frombuffer(data, dtype=record, count=height * width)
    rows = np.frombuffer(data, dtype=np.uint8).reshape(height, layout.row_step)
    packed = np.ascontiguousarray(rows[:, :row_bytes]).reshape(-1)
    return packed.view(record)


def apply_pose(
    points: Float32Array, position: FloatArray, rotation_xyzw: FloatArray
) -> Float32Array:
    """Points moved by the pose (rotation then translation), unless the pose is the identity.

    An all-zero quaternion (an unset protobuf field) counts as no rotation.
    """
    if not (np.isfinite(position).all() and np.isfinite(rotation_xyzw).all()):
        raise DecodeError(f"pose is not finite: {position}, {rotation_xyzw}")
    with np.errstate(over="ignore", invalid="ignore"):  # huge values: inf, refused or dropped
        norm = float(np.linalg.norm(rotation_xyzw))
        if not np.isfinite(norm):
            raise DecodeError(f"pose rotation {rotation_xyzw} has no finite norm")
        rotated = norm > 0 and not np.allclose(rotation_xyzw / norm, (0.0, 0.0, 0.0, 1.0))
        if not rotated and not position.any():
            return points
        out = points.astype(np.float64)
        if rotated:
            out = out @ quaternion_matrix(rotation_xyzw / norm).T
        out = out + position
        result: Float32Array = out.astype(np.float32)
    return result


def quaternion_matrix(q: FloatArray) -> FloatArray:
    """(3, 3) rotation of the unit quaternion q = (x, y, z, w)."""
    x, y, z, w = (float(v) for v in q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def unit_quaternion(q: FloatArray) -> FloatArray:
    """`q` normalised; DecodeError for a zero or non-finite quaternion."""
    with np.errstate(over="ignore", invalid="ignore"):  # a huge component: an inf norm, refused
        norm = float(np.linalg.norm(q))
    if not np.isfinite(norm) or norm == 0.0:
        raise DecodeError(f"rotation quaternion {q.tolist()} is zero or not finite")
    result: FloatArray = q / norm
    return result


def finite_matrices(**matrices: FloatArray) -> None:
    """DecodeError naming the first calibration matrix (K, P, R) with a NaN or an inf: a
    projection through it would put every point at a meaningless pixel."""
    for name, m in matrices.items():
        if not np.isfinite(m).all():
            raise DecodeError(f"calibration {name} is not finite: {m.ravel().tolist()}")
