"""What C libraries print to stderr while decoding an image ("Corrupt JPEG data: premature
end of data segment", from libjpeg inside OpenCV): caught, and said once per topic in the
warning format instead of as raw lines among ours.

`NativeStderr` (a context manager the commands hold while a run lasts) points file
descriptor 2 at a temporary file and Python's `sys.stderr`, where it wrote to descriptor 2,
at a copy of the real one: what Python writes (the progress bar, the tables, warnings) still
reaches the terminal; what C code writes is kept. A decoder brackets its C call with
`mark()` and `said(mark)`: the text written meanwhile (C's stderr is unbuffered), held for
the thread that decoded, which `take()` hands to the reader with the message's topic and log
time. What no decoder claims (another library's messages) is written to the real stderr when
the block ends.

Without a `NativeStderr` block (the library used from Python, the tests) nothing is
redirected and the libraries' messages reach stderr as before.
"""

from __future__ import annotations

import os
import sys
import tempfile
import threading
from dataclasses import dataclass
from types import TracebackType
from typing import IO

_active: NativeStderr | None = None
_held = threading.local()
MAX_SAID = 200
"""Characters kept of what a decode printed (the first line is what a warning shows)."""


@dataclass
class Said:
    """What the C libraries printed decoding a topic's messages: the first such message's log
    time and text, and how many messages made them print."""

    log_time_ns: int
    text: str
    count: int = 1


class NativeStderr:
    """File descriptor 2 redirected to a temporary file while the block lasts."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._claimed: list[tuple[int, int]] = []
        self._saved = -1
        self._file: IO[bytes] | None = None
        self._python_stderr: IO[str] | None = None
        self._nested = False

    def __enter__(self) -> NativeStderr:
        global _active
        if _active is not None:  # inside another block: that one catches
            self._nested = True
            return self
        sys.stderr.flush()
        self._saved = os.dup(2)
        self._file = tempfile.TemporaryFile()
        os.dup2(self._file.fileno(), 2)
        if _writes_to_fd2(sys.stderr):  # Python's own stderr goes on to the real one
            self._python_stderr = sys.stderr
            sys.stderr = open(  # closed in __exit__
                self._saved, "w", buffering=1, closefd=False, errors="backslashreplace"
            )
        _active = self
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        global _active
        if self._nested:
            return
        _active = None
        assert self._file is not None
        sys.stderr.flush()
        os.dup2(self._saved, 2)
        if self._python_stderr is not None:
            sys.stderr.close()
            sys.stderr = self._python_stderr
        os.close(self._saved)
        unclaimed = self._unclaimed()
        self._file.close()
        if unclaimed:
            os.write(2, unclaimed)

    def size(self) -> int:
        assert self._file is not None
        return os.fstat(self._file.fileno()).st_size

    def claim(self, start: int) -> str:
        """The text written since `start`, claimed (not passed on at the end)."""
        assert self._file is not None
        end = self.size()
        if end <= start:
            return ""
        with self._lock:
            self._claimed.append((start, end))
        return os.pread(self._file.fileno(), end - start, start).decode("utf-8", "replace")

    def _unclaimed(self) -> bytes:
        assert self._file is not None
        end, parts, at = self.size(), [], 0
        for start, stop in sorted(self._claimed):
            if start > at:
                parts.append(os.pread(self._file.fileno(), start - at, at))
            at = max(at, stop)
        if end > at:
            parts.append(os.pread(self._file.fileno(), end - at, at))
        return b"".join(parts)


def _writes_to_fd2(stream: IO[str]) -> bool:
    """Whether `stream` writes to file descriptor 2 (not so under a test runner's capture)."""
    try:
        return stream.fileno() == 2
    except (AttributeError, OSError, ValueError):
        return False


def mark() -> int:
    """Where C's stderr stands now (-1 when nothing is redirected)."""
    active = _active
    return active.size() if active is not None else -1


def said(start: int) -> None:
    """Holds, for this thread's `take()`, what C code wrote since `mark()` returned `start`."""
    active = _active
    if active is None or start < 0:
        return
    text = active.claim(start).strip()
    if text:
        _held.text = text[:MAX_SAID]


def take() -> str:
    """What the last decode in this thread printed ('' for nothing), and forgets it."""
    text: str = getattr(_held, "text", "")
    _held.text = ""
    return text
