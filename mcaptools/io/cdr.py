"""CDR (ROS 2 wire format) primitives: a bounds-checked reader and a little-endian builder.

Both count alignment from the end of the 4-byte encapsulation header, as ROS 2 does. Only
per-message fields go through Python; bulk arrays are sliced out whole for `numpy.frombuffer`.
"""

from __future__ import annotations

import struct

import numpy as np

from mcaptools.errors import DecodeError
from mcaptools.types import FloatArray
from mcaptools.units import NS_PER_S

HEADER_SIZE = 4
"""Bytes of the encapsulation header (0x00, kind, options x2) before the payload."""
CDR_LE_HEADER = b"\x00\x01\x00\x00"
"""Encapsulation header of plain little-endian CDR (kind CDR_LE = 1)."""
_KIND_BYTE = 1
_LITTLE_ENDIAN_BIT = 1
_PLAIN_KINDS = (0, 1)
"""CDR_BE and CDR_LE; parameter-list (PL_CDR) encodings are not plain layouts."""


class CdrReader:
    """Reads a CDR message field by field; every read past the end raises DecodeError."""

    __slots__ = ("_data", "_end", "_prefix", "little_endian", "offset")

    def __init__(self, data: bytes | bytearray | memoryview) -> None:
        view = memoryview(data).cast("B")
        if len(view) < HEADER_SIZE:
            raise DecodeError(f"CDR message of {len(view)} bytes is shorter than its 4-byte header")
        kind = view[_KIND_BYTE]
        if kind not in _PLAIN_KINDS:
            raise DecodeError(
                f"unsupported CDR encapsulation kind {kind} (expected CDR_LE or CDR_BE)"
            )
        self._data = view
        self._end = len(view)
        self.little_endian = bool(kind & _LITTLE_ENDIAN_BIT)
        self._prefix = "<" if self.little_endian else ">"
        self.offset = HEADER_SIZE

    @property
    def remaining(self) -> int:
        """Bytes left after the current offset."""
        return self._end - self.offset

    def _take(self, size: int, align: int) -> int:
        """Align to `align`, reserve `size` bytes and return their start offset."""
        pad = (-(self.offset - HEADER_SIZE)) % align if align > 1 else 0
        start = self.offset + pad
        if size < 0 or start + size > self._end:
            raise DecodeError(
                f"CDR message truncated: needs {size} bytes at offset {start}, has {self._end}"
            )
        self.offset = start + size
        return start

    def _scalar(self, fmt: str, size: int) -> int | float:
        start = self._take(size, size)
        value: int | float = struct.unpack_from(self._prefix + fmt, self._data, start)[0]
        return value

    def uint8(self) -> int:
        return int(self._scalar("B", 1))

    def int32(self) -> int:
        return int(self._scalar("i", 4))

    def uint32(self) -> int:
        return int(self._scalar("I", 4))

    def float64(self) -> float:
        return float(self._scalar("d", 8))

    def string(self) -> str:
        """A uint32 length (with the NUL) followed by UTF-8 bytes and a NUL."""
        length = self.uint32()
        start = self._take(length, 1)
        raw = bytes(self._data[start : start + length])
        if raw.endswith(b"\0"):
            raw = raw[:-1]
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError as err:
            raise DecodeError(f"CDR string at offset {start} is not UTF-8: {err}") from err

    def byte_sequence(self) -> memoryview:
        """A `uint8[]`: its bytes, as a view into the message (no copy)."""
        length = self.uint32()
        start = self._take(length, 1)
        return self._data[start : start + length]

    def float64_array(self, count: int) -> FloatArray:
        """`count` float64 values (a fixed-size array)."""
        start = self._take(8 * count, 8)
        dtype = np.dtype(self._prefix + "f8")
        return np.frombuffer(self._data, dtype=dtype, count=count, offset=start).astype(np.float64)

    def float64_sequence(self) -> FloatArray:
        """A `float64[]`: a uint32 count, then the values."""
        count = self.uint32()
        if count == 0:
            return np.zeros(0)
        if count * 8 > self.remaining:
            raise DecodeError(
                f"CDR float64[] of {count} values exceeds the {self.remaining} bytes left"
            )
        return self.float64_array(count)

    def stamp_ns(self) -> int:
        """A builtin_interfaces/Time (int32 sec, uint32 nanosec) as integer nanoseconds."""
        sec = self.int32()
        nanosec = self.uint32()
        return sec * NS_PER_S + nanosec


class CdrBuilder:
    """Builds a little-endian CDR message; call `getvalue()` for the bytes with header."""

    __slots__ = ("_buf",)

    def __init__(self) -> None:
        self._buf = bytearray(CDR_LE_HEADER)

    def _align(self, size: int) -> None:
        pad = (-(len(self._buf) - HEADER_SIZE)) % size
        if pad:
            self._buf.extend(b"\0" * pad)

    def _scalar(self, fmt: str, size: int, value: int | float) -> CdrBuilder:
        self._align(size)
        self._buf.extend(struct.pack("<" + fmt, value))
        return self

    def uint8(self, value: int) -> CdrBuilder:
        return self._scalar("B", 1, value)

    def int32(self, value: int) -> CdrBuilder:
        return self._scalar("i", 4, value)

    def uint32(self, value: int) -> CdrBuilder:
        return self._scalar("I", 4, value)

    def float32(self, value: float) -> CdrBuilder:
        return self._scalar("f", 4, value)

    def float64(self, value: float) -> CdrBuilder:
        return self._scalar("d", 8, value)

    def string(self, value: str) -> CdrBuilder:
        raw = value.encode("utf-8") + b"\0"
        self.uint32(len(raw))
        self._buf.extend(raw)
        return self

    def byte_sequence(self, value: bytes | bytearray | memoryview) -> CdrBuilder:
        self.uint32(len(value))
        self._buf.extend(value)
        return self

    def float64_array(self, values: FloatArray) -> CdrBuilder:
        """Fixed-size float64 array (no count)."""
        self._align(8)
        self._buf.extend(np.ascontiguousarray(values, dtype="<f8").tobytes())
        return self

    def float64_sequence(self, values: FloatArray) -> CdrBuilder:
        self.uint32(len(values))
        if len(values):
            self.float64_array(values)
        return self

    def stamp_ns(self, stamp_ns: int) -> CdrBuilder:
        sec, nanosec = divmod(int(stamp_ns), NS_PER_S)
        return self.int32(sec).uint32(nanosec)

    def getvalue(self) -> bytes:
        return bytes(self._buf)
