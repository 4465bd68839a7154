"""Why a linear read of an MCAP file stopped at byte N: cut short, or bytes that are no record.

The bytes where the reader stopped tell cheaply which it is. A file cut short (a partial copy,
a recording that stopped) ends inside a record that is sound as far as it goes: a known
opcode, fields that fit the length it claims, names in UTF-8, a message on a channel the file
has defined. Damage, or a file that is not MCAP past its magic, shows as a first record that is
no header (the MCAP specification puts the header first), or a record whose own fields
disagree with its length. Where the bytes say neither (a record of a type this reader does not
know that claims more than the file holds: the specification lets future versions and
applications add record types), the verdict says it cannot tell.
"""

from __future__ import annotations

import codecs
from collections.abc import Container
from dataclasses import dataclass
from typing import BinaryIO

from mcap.opcode import Opcode

MCAP_MAGIC = b"\x89MCAP0\r\n"
RECORD_PREFIX_BYTES = 9
"""A record's opcode (1 byte) and the length of its content (8 bytes)."""
RECORD_HEAD_BYTES = 4096
"""Bytes of a record read to judge it: its fixed fields and names (a topic, a chunk's
compression), not its bulk data."""

_WIDTH = {"u2": 2, "channel": 2, "u4": 4, "u8": 8, "str": 4, "bytes4": 4, "bytes8": 8}
"""Bytes of each field (of the length, for the sized ones)."""
_SIZED = frozenset({"str", "bytes4", "bytes8"})
_FIELDS: dict[int, tuple[str, ...]] = {
    Opcode.HEADER: ("str", "str"),
    Opcode.SCHEMA: ("u2", "str", "str", "bytes4"),
    Opcode.CHANNEL: ("u2", "u2", "str", "str", "bytes4"),
    Opcode.MESSAGE: ("channel", "u4", "u8", "u8"),
    Opcode.CHUNK: ("u8", "u8", "u8", "u4", "str", "bytes8"),
    Opcode.MESSAGE_INDEX: ("u2", "bytes4"),
    Opcode.ATTACHMENT: ("u8", "u8", "str", "str", "bytes8", "u4"),
    Opcode.METADATA: ("str", "bytes4"),
    Opcode.DATA_END: ("u4",),
}
"""The fields of the records a data section holds, in order (MCAP specification); a message's
data fills the rest of it. Summary records are known by their opcode alone."""


@dataclass(frozen=True)
class Break:
    """Where a linear read of a file stopped, and what the bytes there are."""

    offset: int
    """Where the record that could not be read starts."""
    size_bytes: int
    cut_short: bool | None
    """True: the file ends inside (or between) sound records; False: the bytes at `offset` are
    no sound MCAP record (damage, or not MCAP past its magic); None: they cannot tell."""
    why: str

    def __str__(self) -> str:
        return f"unreadable after byte {self.offset} of {self.size_bytes}: {self.why}"


def diagnose(
    f: BinaryIO,
    offset: int,
    size: int,
    channels: Container[int],
    err: BaseException | None = None,
) -> Break:
    """What the record at `offset` of `f` (of `size` bytes) is, that a reader could not read
    (with `err`); records of unknown types that fit in the file are passed over, as readers do.
    `channels`: the channel ids the file has defined before it."""
    while True:
        f.seek(offset)
        head = f.read(RECORD_HEAD_BYTES)
        if not head:
            return Break(
                offset,
                size,
                True,
                "cut short between two records, before its closing records (data end, "
                "summary, footer)",
            )
        opcode = head[0]
        name = _name(opcode)
        if offset == len(MCAP_MAGIC) and opcode != Opcode.HEADER:
            return Break(
                offset,
                size,
                False,
                f"not an MCAP file past its magic: its first record (opcode 0x{opcode:02x}) is "
                "no header",
            )
        if len(head) < RECORD_PREFIX_BYTES:
            if name is None:
                return Break(offset, size, None, f"{_unknown(opcode)}, cut off")
            return Break(offset, size, True, f"cut short inside the length of a {name} record")
        length = int.from_bytes(head[1:RECORD_PREFIX_BYTES], "little")
        present = size - offset - RECORD_PREFIX_BYTES
        if name is None:
            if length <= present:
                offset += RECORD_PREFIX_BYTES + length
                continue
            return Break(
                offset,
                size,
                None,
                f"{_unknown(opcode)} claims {length} bytes, more than the file holds (damaged, "
                "or cut short inside a record of a type this reader does not know)",
            )
        past_end = length > present
        wrong = _contradiction(opcode, length, head[RECORD_PREFIX_BYTES:], channels, past_end)
        if wrong is not None:
            return Break(offset, size, False, f"damaged: a {name} record there {wrong}")
        if past_end:
            return Break(
                offset,
                size,
                True,
                f"cut short inside a {name} record ({present} of its {length} bytes are there)",
            )
        reason = f" ({first_line(err)})" if err is not None else ""
        return Break(offset, size, False, f"damaged: a {name} record there does not read{reason}")


def _contradiction(
    opcode: int, length: int, body: bytes, channels: Container[int], past_end: bool
) -> str | None:
    """What in a record's fields (as far as `body`, the start of its content, holds them)
    cannot be in a sound record of `length` bytes; None when nothing. A record that runs
    `past_end` of the file must be filled by its fields (in one that fits, the specification
    allows fields this reader does not know after them)."""
    layout = _FIELDS.get(opcode, ())
    pos = 0
    values: list[int] = []
    for field in layout:
        width = _WIDTH[field]
        if pos + width > length:
            return f"claims {length} bytes, too few for its own fields"
        if pos + width > len(body):
            return None  # the file (or what was read of it) ends here: nothing disagrees
        value = int.from_bytes(body[pos : pos + width], "little")
        values.append(value)
        pos += width
        if field == "channel" and value not in channels:
            return f"is on channel {value}, which no channel record before it defines"
        if field in _SIZED:
            if value > length - pos:
                return f"holds a field of {value} bytes, more than its {length}"
            if field == "str" and not _utf8(body[pos : pos + value], pos + value <= len(body)):
                return "holds a name that is not UTF-8 text"
            pos += value
    if opcode == Opcode.CHUNK and values[0] > values[1]:
        return "has its log times backwards (its first message after its last)"
    if past_end and layout and opcode != Opcode.MESSAGE and pos < length:
        return f"claims {length} bytes, more than the file holds, but its fields end after {pos}"
    return None


def _name(opcode: int) -> str | None:
    """'chunk', 'message index', ...; None for an opcode this reader does not know."""
    try:
        return Opcode(opcode).name.lower().replace("_", " ")
    except ValueError:
        return None


def _unknown(opcode: int) -> str:
    return f"a record of unknown opcode 0x{opcode:02x}"


def _utf8(data: bytes, complete: bool) -> bool:
    """Whether `data` is UTF-8 (or, unless `complete`, the start of some)."""
    try:
        codecs.getincrementaldecoder("utf-8")().decode(data, final=complete)
    except UnicodeDecodeError:
        return False
    return True


def first_line(err: BaseException) -> str:
    """An exception's message, one line of at most 120 characters."""
    text = str(err).strip() or type(err).__name__
    return text.splitlines()[0][:120]
