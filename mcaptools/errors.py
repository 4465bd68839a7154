"""One exception family. Every message names the file, topic or time and says what to do next.

`cli.py` maps these to exit codes (DESIGN.md): UsageError and InputError -> 2,
everything else -> 1. Partial input (exit 3) is reported through `RunReport`, not raised.
"""

from __future__ import annotations


class McapToolsError(Exception):
    """Base of every error this package raises on purpose."""


class UsageError(McapToolsError):
    """Bad options or a request that cannot be met (exit 2)."""


class InputError(McapToolsError):
    """The input log cannot be used (exit 2): not an MCAP, no camera, no LiDAR, ..."""

    def __init__(self, message: str, missing: str | None = None) -> None:
        super().__init__(message)
        self.missing = missing
        """For an input that lacks what the run needs (a camera, a calibration, a transform):
        what, and what that means for the run, without the file's name or what to do. Where
        part of the file could not be read, that may be why: the message then says first
        what was damaged, and this after it."""


class DecodeError(McapToolsError):
    """One message could not be decoded; the reader skips and counts it."""


class OutputError(McapToolsError):
    """The output cannot be written (exit 2): unwritable folder, disk full, OUT == IN."""
