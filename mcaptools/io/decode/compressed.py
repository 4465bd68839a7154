"""Compressed camera images (PNG, JPEG, WebP): checked before OpenCV sees them, then decoded.

OpenCV reserves what a header claims before it finds the data missing (2 GB and 2 s for a
51-byte PNG whose IDAT says 2^31 bytes), so `check_compressed` first walks what is cheap to
walk (chunks and segments, their lengths inside the data, a header's sizes against the bytes
that could code them) and refuses lies as a DecodeError: an undecodable message, counted and
warned, the frame going on without it. Each bound is a named constant saying why.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import cv2
import numpy as np

from mcaptools.errors import DecodeError
from mcaptools.io.decode import native
from mcaptools.io.decode.common import Buffer
from mcaptools.types import UInt8Array

MAX_COMPRESSED_PIXELS = 1 << 24
"""Largest compressed image decoded (16.8 Mpx, 4096x4096; a 4K UHD frame is 8.3). Decoding
one this size costs up to ~140 MB and 0.6 s (OpenCV holds its 3-byte pixels twice; a
progressive JPEG or a lossless WebP adds its own buffers; BENCHMARKS.md), and a flat image
that size fits in 700 bytes (lossless WebP) or 130 kB (PNG): the bound on what one message
can cost whatever its bytes, under the 256 MB a message may take."""
IMREAD_FLAGS = cv2.IMREAD_COLOR_RGB | cv2.IMREAD_IGNORE_ORIENTATION
"""RGB (decoded as such, no copy to reorder channels), and the stored pixel grid: an EXIF
orientation tag must not rotate the image away from its calibration (and from the size in
its header)."""


def decode_compressed(data: Buffer, fmt: str) -> UInt8Array:
    """(H, W, 3) RGB uint8 from PNG, JPEG or WebP bytes, of the size their header declares.

    `check_compressed` looks at the bytes first, so OpenCV only sees an image whose structure
    is sound and whose bytes can hold the pixels its header declares: what a message costs
    to decode is bounded by its size, not by what its header claims.
    """
    width, height = compressed_size(data, fmt)
    check_compressed(data)
    start = native.mark()
    try:
        rgb = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), IMREAD_FLAGS)
    except cv2.error as err:
        raise DecodeError(f"{len(data)} bytes of format {fmt!r}: OpenCV failed ({err})") from err
    finally:
        native.said(start)  # what libjpeg/libpng printed, for the reader to warn about
    if rgb is None or rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise DecodeError(f"{len(data)} bytes of format {fmt!r} are not a decodable image")
    if rgb.shape[:2] != (height, width):
        raise DecodeError(
            f"{fmt!r} header declares {width}x{height} pixels but the image decodes to "
            f"{rgb.shape[1]}x{rgb.shape[0]}"
        )
    return np.ascontiguousarray(rgb)


def compressed_size(data: Buffer, fmt: str) -> tuple[int, int]:
    """(width, height) of PNG, JPEG or WebP bytes, read from the header alone.

    Only the header is read: an image whose body is damaged passes here (and fails
    `decode_compressed`). Other formats are refused rather than decoded to learn their size:
    OpenCV's readers of BMP, PNM, PFM, HDR... reserve whatever size a header claims
    (gigabytes from a 20-byte message) before they find the data missing. Sizes above
    `MAX_COMPRESSED_PIXELS` are refused too.
    """
    if len(data) == 0:
        raise DecodeError(f"compressed image ({fmt!r}) has no data")
    head = bytes(data[:HEADER_PREFIX_BYTES])
    size = None
    if head.startswith(PNG_SIGNATURE):
        size = _png_size(head)
    elif head.startswith(JPEG_SOI):
        size = _jpeg_size(data)
    elif head.startswith(RIFF) and head[8:12] == WEBP:
        size = _webp_size(head)
    else:
        raise DecodeError(
            f"{len(data)} bytes labelled {fmt!r} are not a PNG, JPEG or WebP image "
            f"(they start with {head[:8]!r})"
        )
    if size is None:
        raise DecodeError(f"{len(data)} bytes labelled {fmt!r}: the image header is unreadable")
    width, height = size
    if width * height > MAX_COMPRESSED_PIXELS:
        raise DecodeError(
            f"{fmt!r} header declares {width}x{height} pixels, more than the "
            f"{MAX_COMPRESSED_PIXELS} this reader decodes"
        )
    return size


def check_compressed(data: Buffer) -> None:
    """DecodeError unless PNG, JPEG or WebP `data` is sound where that is cheap to see
    (`check_png`, `check_jpeg`, `check_webp`): microseconds a frame, against milliseconds for
    the decode (BENCHMARKS.md). What they refuse is damaged, cut short, or lies about its
    size; other bytes pass (`compressed_size` refuses them)."""
    view = memoryview(data).cast("B")
    head = bytes(view[: len(PNG_SIGNATURE)])
    if head.startswith(PNG_SIGNATURE):
        check_png(view)
    elif head.startswith(JPEG_SOI):
        check_jpeg(data if isinstance(data, bytes) else bytes(view))
    elif head.startswith(RIFF):
        check_webp(view)


PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PNG_IHDR_BYTES = 16
"""IHDR chunk: length (4), type (4), width (4), height (4), all big-endian."""
JPEG_SOI = b"\xff\xd8"
JPEG_STANDALONE_MARKERS = frozenset({0x01, *range(0xD0, 0xD9)})
"""Markers without a length field: TEM, RST0..RST7, SOI."""
JPEG_SOF_MARKERS = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
"""Start-of-frame markers (SOF0..SOF15 less DHT, JPG and DAC); they hold the image size."""
JPEG_SCAN_MARKERS = frozenset({0xDA, 0xD9})
"""Start of scan and end of image: no frame header can follow."""
RIFF, WEBP = b"RIFF", b"WEBP"
WEBP_HEADER_BYTES = 30
"""RIFF header (12), chunk header (8) and the first 10 bytes of the VP8/VP8L/VP8X payload."""
WEBP_VP8_START_CODE = b"\x9d\x01\x2a"
WEBP_VP8L_SIGNATURE = 0x2F
WEBP_14_BITS = 0x3FFF
HEADER_PREFIX_BYTES = max(len(PNG_SIGNATURE) + PNG_IHDR_BYTES, WEBP_HEADER_BYTES)


def _webp_size(head: bytes) -> tuple[int, int] | None:
    """The size in a WebP's first chunk (lossy VP8, lossless VP8L or extended VP8X)."""
    if len(head) < WEBP_HEADER_BYTES:
        return None
    chunk, payload = head[12:16], head[20:]
    if chunk == b"VP8 " and payload[3:6] == WEBP_VP8_START_CODE:
        width = int.from_bytes(payload[6:8], "little") & WEBP_14_BITS
        height = int.from_bytes(payload[8:10], "little") & WEBP_14_BITS
    elif chunk == b"VP8L" and payload[0] == WEBP_VP8L_SIGNATURE:
        bits = int.from_bytes(payload[1:5], "little")
        width, height = (bits & WEBP_14_BITS) + 1, ((bits >> 14) & WEBP_14_BITS) + 1
    elif chunk == b"VP8X":
        width = int.from_bytes(payload[4:7], "little") + 1
        height = int.from_bytes(payload[7:10], "little") + 1
    else:
        return None
    return (width, height) if width > 0 and height > 0 else None


def _png_size(head: bytes) -> tuple[int, int] | None:
    n = len(PNG_SIGNATURE)
    if len(head) < n + PNG_IHDR_BYTES or head[n + 4 : n + 8] != b"IHDR":
        return None
    width = int.from_bytes(head[n + 8 : n + 12], "big")
    height = int.from_bytes(head[n + 12 : n + 16], "big")
    return (width, height) if width > 0 and height > 0 else None


def _jpeg_size(data: Buffer) -> tuple[int, int] | None:
    """The size in the first start-of-frame segment; None if the markers do not lead there."""
    view = memoryview(data).cast("B")
    i = len(JPEG_SOI)
    while i + 4 <= len(view):
        if view[i] != 0xFF:
            return None
        marker = view[i + 1]
        if marker == 0xFF:  # fill byte before a marker
            i += 1
            continue
        if marker in JPEG_STANDALONE_MARKERS:
            i += 2
            continue
        if marker in JPEG_SCAN_MARKERS:
            return None
        if marker in JPEG_SOF_MARKERS:
            if i + 9 > len(view):
                return None
            height = (view[i + 5] << 8) | view[i + 6]
            width = (view[i + 7] << 8) | view[i + 8]
            return (width, height) if width > 0 and height > 0 else None
        i += 2 + ((view[i + 2] << 8) | view[i + 3])
    return None


# -- structure checks before the decoder ----------------------------------------------------
# Each refuses what a sound image cannot be, so that OpenCV never reserves memory, or spends
# time, for pixels the bytes cannot hold (OpenCV 4.14's PNG reader allocates and zeroes
# whatever length a chunk claims: 2 GB from a 51-byte message).

PNG_CHUNK_OVERHEAD = 12
"""Length (4), type (4) and CRC (4) around each chunk's data."""
PNG_MAX_CHUNK_BYTES = (1 << 31) - 1
"""The PNG specification's limit on a chunk length: more is damage, never a big image."""
PNG_IHDR_LENGTH = 13
PNG_COLOUR_TYPES: dict[int, tuple[int, frozenset[int]]] = {
    0: (1, frozenset({1, 2, 4, 8, 16})),  # grey
    2: (3, frozenset({8, 16})),  # RGB
    3: (1, frozenset({1, 2, 4, 8})),  # palette indices
    4: (2, frozenset({8, 16})),  # grey and alpha
    6: (4, frozenset({8, 16})),  # RGBA
}
"""Colour type -> (samples a pixel, the bit depths allowed with it) (PNG spec, 11.2.2)."""
PNG_PALETTE = 3
ADAM7_PASSES = ((0, 0, 8, 8), (4, 0, 8, 8), (0, 4, 4, 8), (2, 0, 4, 4), (0, 2, 2, 4),
                (1, 0, 2, 2), (0, 1, 1, 2))  # fmt: skip
"""Interlaced PNG passes: (first column, first row, column step, row step)."""
DEFLATE_MAX_RATIO = 1032
"""Deflate's best: a 258-byte match coded in 2 bits (1-bit length and distance codes), so no
zlib stream inflates to more than 1032 times its size. IDAT bytes fewer than the filtered rows
the IHDR declares / 1032 cannot hold the image: damage, or a header lying about its size."""


def check_png(view: memoryview) -> None:
    """DecodeError unless the PNG's chunks lie inside the data (each at most 2^31-1 bytes, its
    type letters), IHDR first with a valid bit depth and colour type, a PLTE before the pixels
    of a palette image, IDAT chunks that can hold the declared pixels (`DEFLATE_MAX_RATIO`),
    no animation (acTL of more than one frame), and IEND. Bytes after IEND are ignored, as
    decoders do."""
    at = len(PNG_SIGNATURE)
    length, kind = _png_chunk(view, at)
    if kind != b"IHDR":
        raise DecodeError(f"PNG chunk {kind.decode('latin-1')} at byte {at}: IHDR must be first")
    filtered, needs_palette = _png_filtered_bytes(view[at + 8 : at + 8 + length], at)
    idat = 0
    while True:
        at += PNG_CHUNK_OVERHEAD + length
        length, kind = _png_chunk(view, at)
        if kind == b"IDAT":  # most chunks of a big image: the fewest tests first
            if needs_palette:
                raise DecodeError(f"PNG palette image has no PLTE before its IDAT at byte {at}")
            idat += length
        elif kind == b"IEND":
            break
        elif kind == b"PLTE":
            needs_palette = False
        elif kind == b"IHDR":
            raise DecodeError(f"PNG has a second IHDR at byte {at}: damaged")
        elif kind == b"acTL" and length >= 4 and _u32(view, at + 8) > 1:
            raise DecodeError(
                f"PNG is animated ({_u32(view, at + 8)} frames, acTL at byte {at}): a camera "
                "frame is one image, and OpenCV decodes an animation through 3 more of them"
            )
    if idat == 0:
        raise DecodeError("PNG has no IDAT chunk: no pixels")
    if idat * DEFLATE_MAX_RATIO < filtered:
        raise DecodeError(
            f"PNG IHDR declares {filtered} bytes of pixel rows but its IDAT chunks hold "
            f"{idat} bytes, which inflate to at most {idat * DEFLATE_MAX_RATIO}: damaged or "
            "a lie about its size"
        )


def _png_chunk(view: memoryview, at: int) -> tuple[int, bytes]:
    """(data length, type) of the chunk at `at`; DecodeError unless the whole chunk is inside
    the data, at most 2^31-1 bytes, and its type is 4 letters."""
    n = len(view)
    if at + PNG_CHUNK_OVERHEAD > n:
        if at == n:
            raise DecodeError("PNG has no IEND: damaged or cut short")
        raise DecodeError(f"PNG is cut short inside the chunk at byte {at}")
    length, kind = struct.unpack_from(">I4s", view, at)
    left = n - at - PNG_CHUNK_OVERHEAD
    if length > left or length > PNG_MAX_CHUNK_BYTES:
        raise DecodeError(
            f"PNG chunk {kind.decode('latin-1')} at byte {at} claims {length} bytes, {left} "
            "are left: damaged or cut short"
        )
    if not kind.isalpha():
        raise DecodeError(f"PNG chunk type {kind!r} at byte {at} is not 4 letters: damaged")
    return length, kind


def _u32(view: memoryview, at: int) -> int:
    value: int = struct.unpack_from(">I", view, at)[0]
    return value


def _png_filtered_bytes(ihdr: memoryview, at: int) -> tuple[int, bool]:
    """What the IDAT stream of this IHDR inflates to (every row of every pass, 7 if
    interlaced, with its filter byte), and whether it is a palette image (it needs a PLTE)."""
    if len(ihdr) != PNG_IHDR_LENGTH:
        raise DecodeError(f"PNG IHDR at byte {at} is {len(ihdr)} bytes, not {PNG_IHDR_LENGTH}")
    width, height, depth, colour, compression, filtering, interlace = struct.unpack_from(
        ">IIBBBBB", ihdr
    )
    samples, depths = PNG_COLOUR_TYPES.get(colour, (0, frozenset()))
    if depth not in depths:
        raise DecodeError(f"PNG IHDR: bit depth {depth} with colour type {colour} is no PNG")
    if compression or filtering or interlace > 1:
        raise DecodeError(
            f"PNG IHDR: compression {compression}, filter {filtering}, interlace {interlace} "
            "methods are not PNG's (0, 0, 0 or 1)"
        )
    bits = samples * depth
    passes = ADAM7_PASSES if interlace else ((0, 0, 1, 1),)
    total = 0
    for x0, y0, dx, dy in passes:
        columns, rows = max(0, width - x0 + dx - 1) // dx, max(0, height - y0 + dy - 1) // dy
        if columns and rows:
            total += rows * (1 + (columns * bits + 7) // 8)
    return total, colour == PNG_PALETTE


JPEG_EOI = b"\xff\xd9"
JPEG_SOS = 0xDA
JPEG_UNDECODED_SOF = frozenset({0xC5, 0xC6, 0xC7, 0xC8, 0xCD, 0xCE, 0xCF})
"""Hierarchical frames (SOF5-7, SOF13-15) and the reserved JPG marker: libjpeg refuses them."""
JPEG_ARITHMETIC_SOF = frozenset({0xC9, 0xCA, 0xCB})
JPEG_PROGRESSIVE_SOF = frozenset({0xC2, 0xCA})
JPEG_LOSSLESS_SOF = frozenset({0xC3, 0xCB})
JPEG_DCT_PRECISIONS = frozenset({8, 12})
JPEG_LOSSLESS_PRECISIONS = range(2, 17)
JPEG_MAX_COMPONENTS = 4
"""Grey, YCbCr (or RGB) and CMYK/YCCK: libjpeg makes no colour image of any other count."""
JPEG_MAX_SAMPLING = 4
JPEG_MAX_TABLE = 3
JPEG_BLOCKS_PER_BYTE = 8
"""A Huffman-coded scan spends at least one bit on each 8x8 block of its components (the
shortest Huffman code, for the DC difference; a progressive JPEG's first scan is a DC scan),
so its bytes x 8 bound the blocks it can code. A frame claiming more is a lie (or damage) that
would make libjpeg allocate the whole image and fill it with grey."""
JPEG_BLOCK = 8
MAX_JPEG_SCANS = 256
"""Most scans a progressive JPEG may have (nvImageCodec's default limit, after the cure53
audit of libjpeg-turbo): each scan makes libjpeg pass over every block of its components
again, and a scan can be a few bytes long. Encoders write 6 to 18 (libjpeg's scripts; one
splitting every coefficient ~200)."""
MAX_JPEG_SCAN_BLOCKS = 1 << 23
"""Most scans x blocks a progressive JPEG may cost: ten scans (libjpeg's script) of the
largest image decoded (4096x4096, 3 full-size components: 786,432 blocks). An extra scan
costs 25-70 ns a block (BENCHMARKS.md): a 205 kB 4096x4096 JPEG with its last scan repeated
250 times took 3.6-5.3 s; this caps a flood at about what the largest legitimate image
costs (0.3-0.6 s)."""
MAX_ARITHMETIC_JPEG_PIXELS = 1 << 23
"""Most pixels x scans of an arithmetic-coded JPEG decoded (8.4 Mpx: a 3840x2160 frame in one
scan). Arithmetic coding can spend a tiny fraction of a bit on a block, so its bytes bound
nothing: a 1.2 kB message declaring 4096x2048 pixels (a restart after each block) took
230-360 ms and 48 MB. No camera writes these; the cap bounds what a lie costs."""


@dataclass(frozen=True)
class _JpegFrame:
    """What a JPEG frame header (SOF) declares: its marker and each component's sampling."""

    marker: int
    width: int
    height: int
    sampling: dict[int, tuple[int, int]]
    """Component id -> (horizontal, vertical) sampling factors."""


def check_jpeg(data: bytes) -> None:
    """DecodeError unless the JPEG's marker segments fit in the data up to its first scan
    (SOS), after one frame header (SOF) of a kind libjpeg decodes with sane components; an
    end-of-image marker (EOI) follows the scan; the scan's bytes can code the blocks the
    frame declares (`JPEG_BLOCKS_PER_BYTE`); and a progressive JPEG's scans are not a flood
    (`MAX_JPEG_SCANS`, `MAX_JPEG_SCAN_BLOCKS`). Arithmetic coding: `MAX_ARITHMETIC_JPEG_PIXELS`.

    A JPEG without EOI is cut short: OpenCV 4.14 refuses it after decoding what is there
    (libjpeg would fill the rest with grey); here it is refused before.
    """
    n = len(data)
    frame: _JpegFrame | None = None
    at = len(JPEG_SOI)
    while True:
        at, marker = _jpeg_marker(data, at)
        if marker in JPEG_STANDALONE_MARKERS:
            if marker == JPEG_SOI[1]:
                raise DecodeError(f"JPEG has a second start of image at byte {at}: damaged")
            at += 2
            continue
        if marker == JPEG_EOI[1]:
            raise DecodeError(f"JPEG ends (EOI at byte {at}) before any scan: no image")
        if at + 4 > n:
            raise DecodeError(f"JPEG is cut short inside the marker at byte {at}")
        length = (data[at + 2] << 8) | data[at + 3]
        left = n - at - 2
        if not 2 <= length <= left:
            raise DecodeError(
                f"JPEG segment 0x{marker:02X} at byte {at} claims {length} bytes, {left} are "
                "left: damaged or cut short"
            )
        body = data[at + 4 : at + 2 + length]
        if marker in JPEG_SOF_MARKERS:
            if frame is not None:
                raise DecodeError(f"JPEG has a second frame header at byte {at}: damaged")
            frame = _jpeg_frame(marker, body, at)
        elif marker == JPEG_SOS:
            if frame is None:
                raise DecodeError(f"JPEG scan at byte {at} comes before any frame header")
            _check_jpeg_scan(data, at, body, frame)
            return
        at += 2 + length


def _jpeg_marker(data: bytes, at: int) -> tuple[int, int]:
    """(offset of its 0xFF, marker code) of the marker at `at`, after any fill bytes."""
    n = len(data)
    if at >= n:
        raise DecodeError(f"JPEG ends at byte {at}, before its first scan: cut short")
    if data[at] != 0xFF:
        raise DecodeError(f"JPEG byte {at} is 0x{data[at]:02X} where a marker must be: damaged")
    while at + 1 < n and data[at + 1] == 0xFF:
        at += 1
    if at + 1 >= n:
        raise DecodeError(f"JPEG ends at byte {n}, before its first scan: cut short")
    return at, data[at + 1]


def _jpeg_frame(marker: int, body: bytes, at: int) -> _JpegFrame:
    if marker in JPEG_UNDECODED_SOF:
        raise DecodeError(f"JPEG frame type 0x{marker:02X} (hierarchical) is not decoded")
    count = body[5] if len(body) >= 6 else 0
    if not 1 <= count <= JPEG_MAX_COMPONENTS or len(body) != 6 + 3 * count:
        raise DecodeError(
            f"JPEG frame header at byte {at} ({len(body) + 2} bytes) declares {count} "
            f"components: 1 to {JPEG_MAX_COMPONENTS}, 3 bytes each, make an image"
        )
    precision = body[0]
    lossless = marker in JPEG_LOSSLESS_SOF
    if precision not in (JPEG_LOSSLESS_PRECISIONS if lossless else JPEG_DCT_PRECISIONS):
        raise DecodeError(f"JPEG frame header at byte {at}: {precision}-bit samples")
    sampling = {}
    for i in range(6, len(body), 3):
        h, v, table = body[i + 1] >> 4, body[i + 1] & 0x0F, body[i + 2]
        if not (1 <= h <= JPEG_MAX_SAMPLING and 1 <= v <= JPEG_MAX_SAMPLING) or (
            table > JPEG_MAX_TABLE
        ):
            raise DecodeError(
                f"JPEG frame header at byte {at}: component {body[i]} has sampling {h}x{v} "
                f"and quantisation table {table} (1-{JPEG_MAX_SAMPLING}, 0-{JPEG_MAX_TABLE})"
            )
        sampling[body[i]] = (h, v)
    height, width = struct.unpack_from(">HH", body, 1)
    return _JpegFrame(marker, width, height, sampling)


def _check_jpeg_scan(data: bytes, at: int, body: bytes, frame: _JpegFrame) -> None:
    """The first scan's header (`body`, of the SOS at `at`) against the frame; then the
    bytes from it to EOI against the blocks it must code and the scans that follow."""
    count = body[0] if body else 0
    if not 1 <= count <= JPEG_MAX_COMPONENTS or len(body) != 4 + 2 * count:
        raise DecodeError(f"JPEG scan header at byte {at} ({len(body) + 2} bytes) is malformed")
    ids = [body[1 + 2 * i] for i in range(count)]
    if any(c not in frame.sampling for c in ids):
        raise DecodeError(f"JPEG scan at byte {at} names components {ids} the frame lacks")
    progressive = frame.marker in JPEG_PROGRESSIVE_SOF
    if progressive and body[-3] != 0:
        raise DecodeError(
            f"progressive JPEG's first scan (byte {at}) starts at coefficient {body[-3]}, not "
            "with the DC scan it must begin with: damaged"
        )
    start = at + 4 + len(body)
    end = data.rfind(JPEG_EOI, start)
    if end < 0:
        raise DecodeError(f"JPEG has no end of image (EOI) after its scan at byte {at}: cut short")
    scans = 1 + data.count(b"\xff\xda", start, end) if progressive else 1
    blocks = {c: _jpeg_blocks(frame, c) for c in frame.sampling}
    if frame.marker in JPEG_ARITHMETIC_SOF:
        if frame.width * frame.height * scans > MAX_ARITHMETIC_JPEG_PIXELS:
            raise DecodeError(
                f"arithmetic-coded JPEG of {frame.width}x{frame.height} pixels in {scans} "
                f"scans: more than the {MAX_ARITHMETIC_JPEG_PIXELS} pixels x scans decoded"
            )
    elif sum(blocks[c] for c in ids) > JPEG_BLOCKS_PER_BYTE * (end - start):
        raise DecodeError(
            f"JPEG frame declares {frame.width}x{frame.height} pixels "
            f"({sum(blocks[c] for c in ids)} blocks in its first scan) but the scan holds "
            f"{end - start} bytes, at least one bit a block is needed: damaged or a lie "
            "about its size"
        )
    if scans > MAX_JPEG_SCANS:
        raise DecodeError(f"progressive JPEG has {scans} scans, more than {MAX_JPEG_SCANS}")
    if scans * sum(blocks.values()) > MAX_JPEG_SCAN_BLOCKS:
        raise DecodeError(
            f"progressive JPEG of {frame.width}x{frame.height} pixels in {scans} scans: "
            f"{scans} x {sum(blocks.values())} blocks, more than {MAX_JPEG_SCAN_BLOCKS}"
        )


def _jpeg_blocks(frame: _JpegFrame, component: int) -> int:
    """The 8x8 blocks of one component: its samples (the image subsampled by its factors
    against the largest ones), rounded up to whole blocks."""
    h_max = max(h for h, _ in frame.sampling.values())
    v_max = max(v for _, v in frame.sampling.values())
    h, v = frame.sampling[component]
    columns = -(-frame.width * h // h_max)
    rows = -(-frame.height * v // v_max)
    return -(-columns // JPEG_BLOCK) * -(-rows // JPEG_BLOCK)


WEBP_CHUNK_HEADER = 8
"""FourCC (4) and little-endian size (4); the data is padded to an even length."""
WEBP_IMAGE_CHUNKS = frozenset({b"VP8 ", b"VP8L", b"ANMF"})


def check_webp(view: memoryview) -> None:
    """DecodeError unless the RIFF size fits in the data and the chunks fit in the RIFF, one
    of them an image (VP8, VP8L, or an animation frame). Bytes after the RIFF are ignored."""
    n = len(view)
    riff = int.from_bytes(view[4:8], "little")
    if riff + WEBP_CHUNK_HEADER > n or riff < len(WEBP) + WEBP_CHUNK_HEADER:
        raise DecodeError(
            f"WebP RIFF header claims {riff} bytes, {n - WEBP_CHUNK_HEADER} follow it: "
            "damaged or cut short"
        )
    end = WEBP_CHUNK_HEADER + riff
    at = WEBP_CHUNK_HEADER + len(WEBP)
    image = False
    while at < end:
        if at + WEBP_CHUNK_HEADER > end:
            raise DecodeError(f"WebP chunk at byte {at} is cut short by the RIFF size {riff}")
        kind = bytes(view[at : at + 4])
        size = int.from_bytes(view[at + 4 : at + 8], "little")
        if size > end - at - WEBP_CHUNK_HEADER:
            raise DecodeError(
                f"WebP chunk {kind!r} at byte {at} claims {size} bytes, "
                f"{end - at - WEBP_CHUNK_HEADER} are left in the RIFF: damaged or cut short"
            )
        image = image or kind in WEBP_IMAGE_CHUNKS
        at += WEBP_CHUNK_HEADER + size + (size & 1)
    if not image:
        raise DecodeError("WebP has no image chunk (VP8, VP8L or ANMF)")
