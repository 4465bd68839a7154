"""A read-only binary file whose reads never ask for more bytes than the file has left.

The mcap library reads each length field of a record (a string, a schema's data, an
attachment) and then calls `read(length)` with it as it is; `BufferedReader.read(n)` reserves
`n` bytes before it reads. In a damaged file one flipped bit in a 4-byte length asks for up to
4 GiB, an 8-byte one for more than exists. Wrapped in `BoundedFile`, such a read gets the bytes
that are there (a short read, which the library then reports as a broken record) and reserves
no more than the file's size. Found by tests/test_fuzz.py.
"""

from __future__ import annotations

import io
import os
from typing import BinaryIO, cast


class BoundedFile:
    """`f` (opened "rb", seekable) with every `read(n)` clamped to the bytes left in it."""

    def __init__(self, f: BinaryIO) -> None:
        self._f = f
        self.size = os.fstat(f.fileno()).st_size

    def read(self, n: int | None = -1) -> bytes:
        if n is None or n < 0:
            return self._f.read()
        return self._f.read(min(n, max(self.size - self._f.tell(), 0)))

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        return self._f.seek(offset, whence)

    def tell(self) -> int:
        return self._f.tell()

    def seekable(self) -> bool:
        return True

    def readable(self) -> bool:
        return True


def bounded(f: BinaryIO) -> BinaryIO:
    """`f` wrapped in a `BoundedFile`, typed as the file the mcap readers take."""
    return cast(BinaryIO, BoundedFile(f))
