"""Structure-aware mutations of PNG, JPEG and WebP bytes, for tests/support/fuzz_targets.py.

Random byte flips rarely hit the few bytes that make an image decoder reserve memory or loop:
a PNG chunk length, the IHDR size, a JPEG frame's dimensions or a WebP RIFF size. These
mutations parse the image (leniently), change one of those fields or cut, drop, duplicate or
insert whole chunks and segments, and write it back (PNG CRCs fixed most of the time, so
libpng's CRC check does not stop a lie at the door).
"""

from __future__ import annotations

import random
import struct
import zlib
from collections.abc import Callable

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
JPEG_SOI = b"\xff\xd8"
JPEG_EOI = b"\xff\xd9"
INTERESTING_U32 = (0, 1, 2, 7, 8, 13, 0x7F, 0x80, 0xFF, 0x100, 0x7FFF, 0x8000, 0xFFFF, 0x10000,
                   0x7FFFFFFF, 0x80000000, 0xFFFFFFFE, 0xFFFFFFFF)  # fmt: skip
INTERESTING_U16 = (0, 1, 2, 7, 8, 9, 15, 16, 17, 255, 256, 4096, 8192, 0x3FFF, 0x4000, 0x7FFF,
                   0x8000, 0xFFFE, 0xFFFF)  # fmt: skip
PNG_CHUNK_TYPES = (b"IHDR", b"PLTE", b"IDAT", b"IEND", b"tRNS", b"acTL", b"fcTL", b"fdAT",
                   b"iCCP", b"zTXt", b"tEXt", b"iTXt", b"bKGD", b"eXIf", b"CgBI")  # fmt: skip
"""Critical, APNG, compressed-text and metadata chunks: what OpenCV and libpng read apart."""
BIG_LENGTHS = (1 << 20, 1 << 26, 1 << 28, 1 << 30, 0x7FFFFFFF, 0x80000000)
"""Lengths a reader can still allocate (under the fuzz's 4 GiB cap), and would zero."""
FIX_CRC_SHARE = 0.8
SIZES = (1, 2, 3, 8, 16, 255, 256, 1000, 4096, 8192, 16384, 65535, 1 << 20, 1 << 24)
"""Image dimensions a lie picks from."""
BIG_SIZES = (2048, 4096, 8000, 8192, 16384, 30000)
"""Both dimensions of a lie at once: megapixels to gigapixels from a few hundred bytes."""
BIG_SIZE_SHARE = 0.4


def _size(rng: random.Random, old: int, bits: int) -> int:
    value = rng.choice((*SIZES, old * rng.choice((2, 16, 256)), old + rng.randint(-2, 2), 0))
    return max(0, value) % (1 << bits)


def _big_size(rng: random.Random) -> tuple[int, int]:
    return rng.choice(BIG_SIZES), rng.choice(BIG_SIZES)


# -- PNG ------------------------------------------------------------------------------------------

Chunk = list[bytes]
"""[type, data] of one PNG chunk."""


def _png_chunks(data: bytes) -> tuple[list[Chunk], bytes]:
    """The chunks after the signature, as far as their lengths hold, and what follows."""
    chunks: list[Chunk] = []
    at = len(PNG_SIGNATURE)
    while at + 12 <= len(data):
        (length,) = struct.unpack_from(">I", data, at)
        if at + 12 + length > len(data):
            break
        chunks.append([data[at + 4 : at + 8], data[at + 8 : at + 8 + length]])
        at += 12 + length
    return chunks, data[at:]


def _png_bytes(chunks: list[Chunk], rest: bytes, fix_crc: bool) -> bytes:
    out = bytearray(PNG_SIGNATURE)
    for kind, body in chunks:
        crc = zlib.crc32(kind + body) if fix_crc else zlib.crc32(body)
        out += struct.pack(">I", len(body)) + kind + body + struct.pack(">I", crc)
    return bytes(out + rest)


def _png_ihdr(rng: random.Random, chunks: list[Chunk]) -> None:
    ihdr = next((c for c in chunks if c[0] == b"IHDR" and len(c[1]) == 13), None)
    if ihdr is None:
        return
    body = bytearray(ihdr[1])
    field = rng.randrange(5)
    if rng.random() < BIG_SIZE_SHARE:
        struct.pack_into(">II", body, 0, *_big_size(rng))
    elif field < 2:
        (old,) = struct.unpack_from(">I", body, 4 * field)
        value = _size(rng, old, 32) if rng.random() < 0.7 else rng.choice(INTERESTING_U32)
        struct.pack_into(">I", body, 4 * field, value)
    elif field == 2:
        body[8] = rng.choice((0, 1, 2, 3, 4, 5, 8, 16, 32, 255))
    elif field == 3:
        body[9] = rng.choice((0, 1, 2, 3, 4, 5, 6, 7, 8, 255))
    else:
        body[10 + rng.randrange(3)] = rng.choice((0, 1, 2, 64, 255))
    ihdr[1] = bytes(body)


def _png_apng(rng: random.Random) -> Chunk:
    if rng.random() < 0.4:
        frames = rng.choice((0, 1, 2, 3, 1000, 0xFFFFFFFF))
        return [b"acTL", struct.pack(">II", frames, rng.choice((0, 1)))]
    w, h, x, y = (rng.choice((0, 1, 4, 8, 1 << 16, 0x7FFFFFFF, 0xFFFFFFFF)) for _ in range(4))
    dispose, blend = rng.choice((0, 1, 2, 3)), rng.choice((0, 1, 2))
    return [
        b"fcTL",
        struct.pack(">IIIIIHHBB", rng.randrange(3), w, h, x, y, 1, 10, dispose, blend),
    ]


def _png_insert(rng: random.Random, chunks: list[Chunk]) -> None:
    kind = rng.choice(PNG_CHUNK_TYPES)
    if kind in (b"acTL", b"fcTL"):
        new = _png_apng(rng)
    elif kind in (b"iCCP", b"zTXt"):  # compressed: a small zlib bomb
        new = [kind, b"x\x00\x00" + zlib.compress(bytes(rng.choice((10, 1 << 16, 1 << 22))))]
    elif kind == b"PLTE":
        new = [kind, rng.randbytes(3 * rng.choice((0, 1, 2, 16, 256, 257)))]
    elif kind == b"IDAT":
        new = [kind, zlib.compress(bytes(rng.choice((0, 10, 1 << 16, 1 << 22))))]
    else:
        new = [kind, rng.randbytes(rng.choice((0, 1, 6, 13, 64)))]
    chunks.insert(rng.randrange(len(chunks) + 1), new)


def _png_idat(rng: random.Random, chunks: list[Chunk]) -> None:
    """An IDAT cut (everything after it dropped, or only its data shortened), duplicated, or
    dropped."""
    idats = [i for i, c in enumerate(chunks) if c[0] == b"IDAT"]
    if not idats:
        return
    i = rng.choice(idats)
    op = rng.randrange(4)
    if op == 0:
        chunks[i][1] = chunks[i][1][: rng.randrange(len(chunks[i][1]) + 1)]
    elif op == 1:
        del chunks[i + 1 :]
    elif op == 2:
        chunks[i:i] = [list(chunks[i]) for _ in range(rng.choice((1, 2, 50)))]
    else:
        del chunks[i]


def _png_chunk_order(rng: random.Random, chunks: list[Chunk]) -> None:
    if not chunks:
        return
    i, j = rng.randrange(len(chunks)), rng.randrange(len(chunks))
    op = rng.randrange(4)
    if op == 0:
        chunks[i], chunks[j] = chunks[j], chunks[i]
    elif op == 1:
        del chunks[i]
    elif op == 2:
        chunks.insert(j, list(chunks[i]))
    else:
        chunks[i][0] = rng.choice((*PNG_CHUNK_TYPES, rng.randbytes(4)))


def _png_length_field(rng: random.Random, data: bytes) -> bytes:
    """One chunk's length field overwritten (the chunks stay where they are)."""
    starts, at = [], len(PNG_SIGNATURE)
    while at + 12 <= len(data):
        starts.append(at)
        at += 12 + struct.unpack_from(">I", data, at)[0]
    if not starts:
        return data
    at = rng.choice(starts)
    (old,) = struct.unpack_from(">I", data, at)
    value = rng.choice((*INTERESTING_U32, *BIG_LENGTHS, old + rng.randint(-4, 4)))
    out = bytearray(data)
    struct.pack_into(">I", out, at, value % (1 << 32))
    return bytes(out)


PNG_EDITS: tuple[Callable[[random.Random, list[Chunk]], None], ...] = (
    _png_ihdr, _png_ihdr, _png_insert, _png_idat, _png_idat, _png_chunk_order,
)  # fmt: skip


def mutate_png(rng: random.Random, data: bytes) -> bytes:
    if rng.random() < 0.35:
        return _png_length_field(rng, data)
    chunks, rest = _png_chunks(data)
    for _ in range(rng.randint(1, 3)):
        rng.choice(PNG_EDITS)(rng, chunks)
    if rng.random() < 0.1:
        rest = rng.choice((b"", rest + rng.randbytes(8), bytes(64)))
    return _png_bytes(chunks, rest, fix_crc=rng.random() < FIX_CRC_SHARE)


# -- JPEG -----------------------------------------------------------------------------------------

Segment = list[bytes]
"""[marker byte, body] of one JPEG marker segment (body without the length field)."""
STANDALONE = frozenset({0x01, *range(0xD0, 0xD8)})
SOF_MARKERS = (0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCF)


def _jpeg_segments(data: bytes) -> tuple[list[Segment], bytes]:
    """The marker segments from SOI up to and including the first SOS, and the rest (scan
    data, later segments, EOI) as bytes."""
    segments: list[Segment] = []
    at = len(JPEG_SOI)
    while at + 4 <= len(data) and data[at] == 0xFF:
        marker = data[at + 1]
        if marker in STANDALONE or marker == 0xFF:
            at += 1 if marker == 0xFF else 2
            continue
        (length,) = struct.unpack_from(">H", data, at + 2)
        if length < 2 or at + 2 + length > len(data):
            break
        segments.append([bytes([marker]), data[at + 4 : at + 2 + length]])
        at += 2 + length
        if marker == 0xDA:
            break
    return segments, data[at:]


def _jpeg_bytes(segments: list[Segment], rest: bytes) -> bytes:
    out = bytearray(JPEG_SOI)
    for marker, body in segments:
        out += b"\xff" + marker + struct.pack(">H", (len(body) + 2) & 0xFFFF) + body
    return bytes(out + rest)


def _jpeg_sof(rng: random.Random, segments: list[Segment], rest: bytes) -> bytes:
    sof = next((s for s in segments if s[0][0] in range(0xC0, 0xD0) and s[0][0] not in
                (0xC4, 0xC8, 0xCC) and len(s[1]) >= 6), None)  # fmt: skip
    if sof is None:
        return rest
    body = bytearray(sof[1])
    op = rng.randrange(6)
    if rng.random() < BIG_SIZE_SHARE:
        struct.pack_into(">HH", body, 1, *_big_size(rng))
    elif op < 2:  # height or width
        at = 1 + 2 * op
        (old,) = struct.unpack_from(">H", body, at)
        value = _size(rng, old, 16) if rng.random() < 0.7 else rng.choice(INTERESTING_U16)
        struct.pack_into(">H", body, at, value)
    elif op == 2:
        body[0] = rng.choice((0, 1, 2, 8, 12, 16, 255))
    elif op == 3:  # component count, the length following or not
        count = rng.choice((0, 1, 2, 3, 4, 5, 10, 255))
        body[5] = count
        if rng.random() < 0.5:
            comps = bytes(body[6:9]) or b"\x01\x11\x00"
            body[6:] = (comps * count)[: 3 * count]
    elif op == 4 and len(body) >= 9:  # sampling factors or table of one component
        i = 6 + 3 * rng.randrange((len(body) - 6) // 3)
        body[i + rng.choice((1, 1, 2))] = rng.choice((0x00, 0x11, 0x12, 0x21, 0x22, 0x44, 0x41,
                                                      0x14, 0x55, 0xFF, 0x03, 0x04))  # fmt: skip
    else:
        sof[0] = bytes([rng.choice(SOF_MARKERS)])
    sof[1] = bytes(body)
    return rest


def _jpeg_sos(rng: random.Random, segments: list[Segment], rest: bytes) -> bytes:
    """The first scan's header (components, spectral selection, approximation) edited."""
    sos = next((s for s in segments if s[0] == b"\xda" and len(s[1]) >= 4), None)
    if sos is None:
        return rest
    body = bytearray(sos[1])
    op = rng.randrange(3)
    if op == 0:
        body[0] = rng.choice((0, 1, 2, 3, 4, 5, 255))
    elif op == 1:
        body[-3 + rng.randrange(3)] = rng.choice((0, 1, 5, 63, 64, 0x10, 0x01, 0xFF))
    else:
        i = 1 + 2 * rng.randrange(max(1, (len(body) - 4) // 2))
        body[i + rng.randrange(2)] = rng.choice((0, 1, 2, 3, 4, 0x11, 0xFF))
    sos[1] = bytes(body)
    return rest


def _jpeg_scan(rng: random.Random, segments: list[Segment], rest: bytes) -> bytes:
    """The scan data cut (EOI dropped or appended), its EOI dropped, extra scans, restart
    markers or a restart interval added."""
    op = rng.randrange(6)
    if op == 0:
        cut = rest[: rng.randrange(len(rest) + 1)]
        return cut + (JPEG_EOI if rng.random() < 0.5 else b"")
    if op == 1:
        return rest.removesuffix(JPEG_EOI)
    if op == 2:  # the same scan header and data again, many times: a progressive flood
        sos = next((s for s in segments if s[0] == b"\xda"), None)
        if sos is None:
            return rest
        scan = b"\xff\xda" + struct.pack(">H", len(sos[1]) + 2) + sos[1]
        data = rest.removesuffix(JPEG_EOI)
        return data + (scan + data[: rng.randrange(len(data) + 1)]) * rng.choice((2, 10, 200))
    if op == 3:
        i = rng.randrange(len(rest) + 1)
        return rest[:i] + bytes([0xFF, 0xD0 + rng.randrange(8)]) + rest[i:]
    if op == 4:
        interval = rng.choice((0, 1, 2, 0xFFFF))
        segments.insert(max(0, len(segments) - 1), [b"\xdd", struct.pack(">H", interval)])
        return rest
    return rest + rng.choice((bytes(100), b"\xff\xd9" * 3, rng.randbytes(32)))


def _jpeg_segment(rng: random.Random, segments: list[Segment], rest: bytes) -> bytes:
    """A segment dropped, duplicated, or its tables scrambled; or a huge APP segment."""
    if not segments:
        return rest
    i = rng.randrange(len(segments))
    op = rng.randrange(4)
    if op == 0:
        del segments[i]
    elif op == 1:
        segments.insert(i, list(segments[i]))
    elif op == 2 and segments[i][1]:
        body = bytearray(segments[i][1])
        for _ in range(rng.randint(1, 4)):
            body[rng.randrange(len(body))] = rng.choice((0, 1, 0x10, 0xFF, rng.randrange(256)))
        segments[i][1] = bytes(body)
    else:
        segments.insert(i, [bytes([0xE0 + rng.randrange(16)]), rng.randbytes(rng.choice((0, 9)))])
    return rest


def _jpeg_length_field(rng: random.Random, data: bytes) -> bytes:
    """One segment's length field overwritten (the segments stay where they are)."""
    starts, at = [], len(JPEG_SOI)
    while at + 4 <= len(data) and data[at] == 0xFF and data[at + 1] != 0xDA:
        starts.append(at)
        at += 2 + struct.unpack_from(">H", data, at + 2)[0]
    if not starts:
        return data
    at = rng.choice(starts)
    (old,) = struct.unpack_from(">H", data, at + 2)
    out = bytearray(data)
    struct.pack_into(">H", out, at + 2, rng.choice((*INTERESTING_U16, old + 1, old - 1)) % 65536)
    return bytes(out)


JPEG_EDITS: tuple[Callable[[random.Random, list[Segment], bytes], bytes], ...] = (
    _jpeg_sof, _jpeg_sof, _jpeg_sof, _jpeg_sos, _jpeg_scan, _jpeg_scan, _jpeg_segment,
)  # fmt: skip


def mutate_jpeg(rng: random.Random, data: bytes) -> bytes:
    if rng.random() < 0.2:
        return _jpeg_length_field(rng, data)
    segments, rest = _jpeg_segments(data)
    for _ in range(rng.randint(1, 3)):
        rest = rng.choice(JPEG_EDITS)(rng, segments, rest)
    return _jpeg_bytes(segments, rest)


# -- WebP -----------------------------------------------------------------------------------------


def mutate_webp(rng: random.Random, data: bytes) -> bytes:
    """The RIFF size, the first chunk's size or fourcc, the VP8/VP8L/VP8X dimensions, a cut,
    or an extra chunk."""
    out = bytearray(data)
    if len(out) < 30:
        return data
    op = rng.randrange(6)
    if op == 0:
        value = rng.choice((*INTERESTING_U32, len(out) - 8 + rng.randint(-9, 9)))
        struct.pack_into("<I", out, 4, value % (1 << 32))
    elif op == 1:
        value = rng.choice((*INTERESTING_U32, len(out) - 20 + rng.randint(-9, 9)))
        struct.pack_into("<I", out, 16, value % (1 << 32))
    elif op == 2:
        out[12:16] = rng.choice((b"VP8 ", b"VP8L", b"VP8X", b"ALPH", b"ANIM", b"ANMF"))
    elif op == 3:
        kind = bytes(out[12:16])
        if kind == b"VP8 ":  # 14-bit width and height (with 2 scale bits) after the start code
            struct.pack_into("<H", out, 26, rng.choice(INTERESTING_U16))
            struct.pack_into("<H", out, 28, rng.choice(INTERESTING_U16))
        elif kind == b"VP8L":  # 14-bit width-1 and height-1 packed after the signature byte
            w, h = _size(rng, 8, 14), _size(rng, 8, 14)
            bits = struct.unpack_from("<I", out, 21)[0] & ~((1 << 28) - 1)
            struct.pack_into("<I", out, 21, bits | (w & 0x3FFF) | ((h & 0x3FFF) << 14))
        else:  # VP8X: 24-bit canvas width-1 and height-1
            out[24:27] = _size(rng, 8, 24).to_bytes(3, "little")
            out[27:30] = _size(rng, 8, 24).to_bytes(3, "little")
    elif op == 4:
        del out[rng.randrange(12, len(out)) :]
    else:
        extra = rng.choice((b"ALPH", b"ANIM", b"ICCP", b"EXIF", b"VP8X")) + struct.pack(
            "<I", rng.choice((0, 4, 10, 0xFFFFFFF0))
        )
        out[12:12] = extra + rng.randbytes(10)
        struct.pack_into("<I", out, 4, len(out) - 8)
    return bytes(out)


def mutate_image(rng: random.Random, data: bytes) -> bytes:
    """`data` (a PNG, JPEG or WebP) with a structure-aware edit; other bytes as they are."""
    if data.startswith(PNG_SIGNATURE):
        return mutate_png(rng, data)
    if data.startswith(JPEG_SOI):
        return mutate_jpeg(rng, data)
    if data.startswith(b"RIFF"):
        return mutate_webp(rng, data)
    return data
