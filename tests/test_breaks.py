"""What the bytes at a break are (mcaptools.io.breaks): cut short, damaged, or cannot tell.

Each case is a file made here record by record (the MCAP specification's layout), cut or
damaged in one way; `diagnose` is asked about the record where a reader stopped.
"""

from __future__ import annotations

import io

import pytest

from mcaptools.io.breaks import diagnose

MAGIC = b"\x89MCAP0\r\n"


def record(opcode: int, content: bytes) -> bytes:
    return bytes([opcode]) + len(content).to_bytes(8, "little") + content


def text(s: bytes) -> bytes:
    return len(s).to_bytes(4, "little") + s


HEADER = record(0x01, text(b"") + text(b"test"))
START = len(MAGIC) + len(HEADER)
"""Where the record after the header starts."""


def chunk(start_ns: int, end_ns: int, records: bytes, compression: bytes = b"") -> bytes:
    content = (
        start_ns.to_bytes(8, "little")
        + end_ns.to_bytes(8, "little")
        + len(records).to_bytes(8, "little")
        + bytes(4)
        + text(compression)
        + len(records).to_bytes(8, "little")
        + records
    )
    return record(0x06, content)


def message(channel: int, data: bytes) -> bytes:
    return record(0x05, channel.to_bytes(2, "little") + bytes(4 + 8 + 8) + data)


def schema(name: bytes) -> bytes:
    return record(0x03, (1).to_bytes(2, "little") + text(name) + text(b"protobuf") + text(b"x"))


def damaged_length(rec: bytes, length: int) -> bytes:
    return rec[:1] + length.to_bytes(8, "little") + rec[9:]


CASES = [
    pytest.param(b"", {1}, True, "cut short between two records", id="between records"),
    pytest.param(
        message(1, bytes(50))[:4], {1}, True, "inside the length of a message", id="in a length"
    ),
    pytest.param(
        message(1, bytes(500))[:200],
        {1},
        True,
        "cut short inside a message record (191 of its 522 bytes are there)",
        id="in a message",
    ),
    pytest.param(
        message(7, bytes(500))[:200],
        {1},
        False,
        "damaged: a message record there is on channel 7, which no channel record before it",
        id="a message on no channel",
    ),
    pytest.param(
        chunk(5, 9, bytes(1000), b"zstd")[:40],
        set(),
        True,
        "cut short inside a chunk record (31 of its",
        id="in a chunk's compression",
    ),
    pytest.param(
        chunk(9, 5, bytes(1000))[:400],
        set(),
        False,
        "damaged: a chunk record there has its log times backwards",
        id="a chunk's times backwards",
    ),
    pytest.param(
        damaged_length(chunk(5, 9, bytes(1000)), 1 << 40)[:400],
        set(),
        False,
        f"claims {1 << 40} bytes, more than the file holds, but its fields end after 1040",
        id="a chunk's length damaged",
    ),
    pytest.param(
        schema(b"\xff\xfe\xfd")[:20],
        set(),
        False,
        "damaged: a schema record there holds a name that is not UTF-8 text",
        id="a name not UTF-8",
    ),
    pytest.param(
        damaged_length(schema(b"foxglove.RawImage"), 20) + bytes(100),
        set(),
        False,
        "damaged: a schema record there holds a field of 17 bytes, more than its 20",
        id="a field longer than its record",
    ),
    pytest.param(
        record(0x90, b"private") + chunk(5, 9, bytes(1000))[:100],
        set(),
        True,
        "cut short inside a chunk record",
        id="past a private record that fits",
    ),
    pytest.param(
        record(0x90, bytes(100))[:50],
        set(),
        None,
        "a record of unknown opcode 0x90 claims 100 bytes, more than the file holds",
        id="in a record of an unknown type",
    ),
]


@pytest.mark.parametrize(("after", "channels", "cut_short", "why"), CASES)
def test_what_the_bytes_at_a_break_are(
    after: bytes, channels: set[int], cut_short: bool | None, why: str
) -> None:
    data = MAGIC + HEADER + after
    where = diagnose(io.BytesIO(data), START, len(data), channels)
    assert where.cut_short is cut_short, where
    assert why in where.why, where
    assert str(where).startswith(f"unreadable after byte {where.offset} of {len(data)}: ")


def test_a_first_record_that_is_no_header() -> None:
    data = MAGIC + message(1, bytes(20))
    where = diagnose(io.BytesIO(data), len(MAGIC), len(data), {1})
    assert where.cut_short is False
    assert where.why.startswith("not an MCAP file past its magic: its first record (opcode 0x05)")


def test_a_record_that_fits_and_does_not_read() -> None:
    """Sound as far as its fields go, whole in the file, and yet the reader failed in it."""
    data = MAGIC + HEADER + message(1, bytes(20)) + HEADER
    where = diagnose(io.BytesIO(data), START, len(data), {1}, ValueError("bad bytes\nmore"))
    assert (where.cut_short, where.why) == (
        False,
        "damaged: a message record there does not read (bad bytes)",
    )
