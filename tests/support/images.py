"""Legitimate compressed images of every kind the image checks must accept.

OpenCV writes PNG (8/16-bit, grey, colour, alpha), JPEG (qualities, progressive, optimised
Huffman tables, subsampling, restart intervals, grey) and WebP (lossy, lossless); PNGs OpenCV
cannot write (palette at 1/2/4/8 bits, with and without tRNS; Adam7 interlaced; several IDAT
chunks; text chunks; bytes after IEND) are built here by hand with zlib. Each comes with the
pixels OpenCV decodes it to (BGR, or grey), so a test can also check the builder.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
ADAM7 = ((0, 0, 8, 8), (4, 0, 8, 8), (0, 4, 4, 8), (2, 0, 4, 4), (0, 2, 2, 4), (1, 0, 2, 2),
         (0, 1, 1, 2))  # fmt: skip
"""(first column, first row, column step, row step) of each interlaced pass."""
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".webp")


@dataclass(frozen=True)
class Sample:
    name: str
    data: bytes


def chunk(kind: bytes, data: bytes) -> bytes:
    """One PNG chunk: length, type, data, CRC."""
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def ihdr(width: int, height: int, depth: int, colour: int, interlace: int = 0) -> bytes:
    return chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, depth, colour, 0, 0, interlace))


def _rows(samples: np.ndarray, depth: int) -> bytes:
    """Filter type 0 (none) before each row of `samples` (H, W*channels), packed to `depth`
    bits (big-endian within a byte, as PNG packs them)."""
    if depth == 16:
        packed = samples.astype(">u2").view(np.uint8).reshape(samples.shape[0], -1)
    elif depth == 8:
        packed = samples.astype(np.uint8)
    else:
        per_byte = 8 // depth
        h, w = samples.shape
        padded = np.zeros((h, -(-w // per_byte) * per_byte), np.uint8)
        padded[:, :w] = samples
        groups = padded.reshape(h, -1, per_byte).astype(np.uint16)
        shifts = np.arange(per_byte - 1, -1, -1, dtype=np.uint16) * depth
        packed = (groups << shifts).sum(axis=2).astype(np.uint8)
    return b"".join(b"\x00" + row.tobytes() for row in packed)


def png(
    samples: np.ndarray,
    depth: int,
    colour: int,
    *,
    interlace: bool = False,
    before_idat: bytes = b"",
    idat_chunks: int = 1,
    after_iend: bytes = b"",
) -> bytes:
    """A PNG of `samples` (H, W, channels) at `depth` bits, colour type `colour`; Adam7 passes
    when `interlace`; `before_idat` chunks (PLTE, tRNS, tEXt) as given; the zlib stream split
    over `idat_chunks` IDATs; `after_iend` bytes of trailing garbage."""
    h, w, c = samples.shape
    if interlace:
        raw = b"".join(
            _rows(samples[y0::dy, x0::dx].reshape(-1, len(range(x0, w, dx)) * c), depth)
            for x0, y0, dx, dy in ADAM7
            if x0 < w and y0 < h
        )
    else:
        raw = _rows(samples.reshape(h, w * c), depth)
    stream = zlib.compress(raw, 9)
    step = -(-len(stream) // idat_chunks)
    idats = b"".join(chunk(b"IDAT", stream[i : i + step]) for i in range(0, len(stream), step))
    return (
        PNG_SIGNATURE
        + ihdr(w, h, depth, colour, int(interlace))
        + before_idat
        + idats
        + chunk(b"IEND", b"")
        + after_iend
    )


def palette_png(
    width: int, height: int, depth: int, *, transparent: bool = False, seed: int = 0
) -> tuple[bytes, np.ndarray]:
    """A palette PNG of random indices at `depth` bits (with a tRNS chunk when
    `transparent`), and the BGR pixels it holds."""
    rng = np.random.default_rng(seed)
    colours = rng.integers(0, 256, (1 << depth, 3), dtype=np.uint8)
    indices = rng.integers(0, 1 << depth, (height, width, 1), dtype=np.uint8)
    extra = chunk(b"PLTE", colours.tobytes())
    if transparent:
        extra += chunk(b"tRNS", bytes(range(0, 256, 256 >> depth))[: 1 << depth])
    data = png(indices, depth, 3, before_idat=extra)
    return data, colours[indices[:, :, 0]][:, :, ::-1]


def encoded(pixels: np.ndarray, ext: str, params: tuple[int, ...] = ()) -> bytes:
    ok, buf = cv2.imencode(ext, pixels, list(params))
    assert ok, (ext, pixels.shape, params)
    return bytes(buf.tobytes())


def _photo_like(h: int, w: int, channels: int, seed: int) -> np.ndarray:
    """Smooth gradients with some noise: compresses like a camera image, not like noise."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:h, 0:w]
    base = (x * 255 // max(w - 1, 1) + y * 127 // max(h - 1, 1)) % 256
    noise = rng.integers(0, 24, (h, w, channels))
    out: np.ndarray = ((base[:, :, None] + noise + 40 * np.arange(channels)) % 256).astype(np.uint8)
    return out


SMALL_SIZES = ((1, 1), (1, 7), (7, 1), (3, 5), (8, 8), (17, 9), (64, 48))
"""(height, width): single pixels, odd sizes, not multiples of 8 or 16."""
CAMERA_SIZES = ((375, 1242), (900, 1600))
"""KITTI's and nuScenes' frames."""
SIZES = SMALL_SIZES + CAMERA_SIZES


def flat_samples(sizes: tuple[tuple[int, int], ...] = CAMERA_SIZES) -> Iterator[Sample]:
    """Black images, compressed as hard as each format can: the closest a legitimate image
    comes to the checks' bounds on bytes against pixels."""
    for h, w in sizes:
        black, tag = np.zeros((h, w, 3), np.uint8), f"{w}x{h}"
        level9 = (cv2.IMWRITE_PNG_COMPRESSION, 9)
        yield Sample(f"png black level 9 {tag}", encoded(black, ".png", level9))
        yield Sample(f"png grey 1-bit black {tag}", png(np.zeros((h, w, 1), np.uint8), 1, 0))
        for progressive in (0, 1):
            q1 = (cv2.IMWRITE_JPEG_QUALITY, 1, cv2.IMWRITE_JPEG_PROGRESSIVE, progressive)
            yield Sample(
                f"jpeg black q1 progressive={progressive} {tag}", encoded(black, ".jpg", q1)
            )
            grey = encoded(black[:, :, 0].copy(), ".jpg", q1)
            yield Sample(f"jpeg grey black q1 progressive={progressive} {tag}", grey)
        yield Sample(
            f"webp lossless black {tag}", encoded(black, ".webp", (cv2.IMWRITE_WEBP_QUALITY, 101))
        )
        yield Sample(
            f"webp lossy black {tag}", encoded(black, ".webp", (cv2.IMWRITE_WEBP_QUALITY, 1))
        )


def opencv_samples(sizes: tuple[tuple[int, int], ...] = SIZES) -> Iterator[Sample]:
    """Images OpenCV writes: each of `sizes` as PNG, JPEG and WebP in many flavours."""
    for h, w in sizes:
        colour = _photo_like(h, w, 3, h * w)
        grey = colour[:, :, 0].copy()
        tag = f"{w}x{h}"
        yield Sample(f"png rgb {tag}", encoded(colour, ".png"))
        yield Sample(
            f"png rgb level 9 {tag}", encoded(colour, ".png", (cv2.IMWRITE_PNG_COMPRESSION, 9))
        )
        yield Sample(
            f"png rgb level 0 {tag}", encoded(colour, ".png", (cv2.IMWRITE_PNG_COMPRESSION, 0))
        )
        yield Sample(f"png grey {tag}", encoded(grey, ".png"))
        yield Sample(f"png rgba {tag}", encoded(np.dstack([colour, grey]), ".png"))
        yield Sample(f"png rgb 16-bit {tag}", encoded(colour.astype(np.uint16) * 257, ".png"))
        yield Sample(f"png grey 16-bit {tag}", encoded(grey.astype(np.uint16) * 251, ".png"))
        yield Sample(
            f"png black {tag}",
            encoded(np.zeros_like(colour), ".png", (cv2.IMWRITE_PNG_COMPRESSION, 9)),
        )
        for quality in (1, 50, 95, 100):
            q = (cv2.IMWRITE_JPEG_QUALITY, quality)
            yield Sample(f"jpeg q{quality} {tag}", encoded(colour, ".jpg", q))
            yield Sample(
                f"jpeg progressive q{quality} {tag}",
                encoded(colour, ".jpg", (*q, cv2.IMWRITE_JPEG_PROGRESSIVE, 1)),
            )
        yield Sample(
            f"jpeg optimised {tag}", encoded(colour, ".jpg", (cv2.IMWRITE_JPEG_OPTIMIZE, 1))
        )
        yield Sample(
            f"jpeg restarts {tag}", encoded(colour, ".jpg", (cv2.IMWRITE_JPEG_RST_INTERVAL, 1))
        )
        for sampling in (
            cv2.IMWRITE_JPEG_SAMPLING_FACTOR_411,
            cv2.IMWRITE_JPEG_SAMPLING_FACTOR_420,
            cv2.IMWRITE_JPEG_SAMPLING_FACTOR_422,
            cv2.IMWRITE_JPEG_SAMPLING_FACTOR_440,
            cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444,
        ):
            yield Sample(
                f"jpeg sampling {sampling:x} {tag}",
                encoded(colour, ".jpg", (cv2.IMWRITE_JPEG_SAMPLING_FACTOR, sampling)),
            )
        yield Sample(f"jpeg grey {tag}", encoded(grey, ".jpg"))
        yield Sample(
            f"jpeg grey progressive {tag}", encoded(grey, ".jpg", (cv2.IMWRITE_JPEG_PROGRESSIVE, 1))
        )
        yield Sample(
            f"jpeg black {tag}",
            encoded(np.zeros_like(colour), ".jpg", (cv2.IMWRITE_JPEG_QUALITY, 1)),
        )
        yield Sample(f"webp lossy {tag}", encoded(colour, ".webp", (cv2.IMWRITE_WEBP_QUALITY, 80)))
        yield Sample(
            f"webp lossless {tag}", encoded(colour, ".webp", (cv2.IMWRITE_WEBP_QUALITY, 101))
        )
        yield Sample(f"webp alpha {tag}", encoded(np.dstack([colour, grey]), ".webp"))


def hand_built_samples() -> Iterator[tuple[Sample, np.ndarray]]:
    """PNGs OpenCV does not write, with the BGR (or grey, 2-D) pixels each holds."""
    for h, w in ((1, 1), (3, 5), (9, 17), (48, 64)):
        tag = f"{w}x{h}"
        for depth in (1, 2, 4, 8):
            for transparent in (False, True):
                data, bgr = palette_png(w, h, depth, transparent=transparent, seed=depth)
                yield Sample(f"png palette {depth}-bit tRNS={transparent} {tag}", data), bgr
        rng = np.random.default_rng(h)
        rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        bgr = rgb[:, :, ::-1]
        yield Sample(f"png interlaced rgb {tag}", png(rgb, 8, 2, interlace=True)), bgr
        rgb16 = rgb.astype(np.uint16) * 257
        yield Sample(f"png interlaced rgb 16-bit {tag}", png(rgb16, 16, 2, interlace=True)), bgr
        for depth in (1, 2, 4, 8):
            grey = rng.integers(0, 1 << depth, (h, w, 1), dtype=np.uint8)
            scaled = (grey[:, :, 0].astype(np.int64) * 255 // ((1 << depth) - 1)).astype(np.uint8)
            for interlace in (False, True):
                data = png(grey, depth, 0, interlace=interlace)
                yield Sample(f"png grey {depth}-bit interlaced={interlace} {tag}", data), scaled
        text = chunk(b"tEXt", b"Software\x00mcaptools tests") + chunk(
            b"gAMA", struct.pack(">I", 45455)
        )
        yield Sample(f"png text chunks {tag}", png(rgb, 8, 2, before_idat=text)), bgr
        yield Sample(f"png 5 IDATs {tag}", png(rgb, 8, 2, idat_chunks=5)), bgr
        yield Sample(f"png bytes after IEND {tag}", png(rgb, 8, 2, after_iend=bytes(100))), bgr
        yield (
            Sample(f"png grey+alpha {tag}", png(np.dstack([rgb[:, :, :1], rgb[:, :, 1:2]]), 8, 4)),
            np.repeat(rgb[:, :, :1], 3, axis=2),
        )


def files_under(roots: list[Path]) -> Iterator[Path]:
    """Every PNG, JPEG and WebP file under `roots` (symbolic links not followed)."""
    for root in roots:
        if root.is_dir():
            for path in sorted(root.rglob("*")):
                if path.suffix.lower() in IMAGE_SUFFIXES and path.is_file():
                    yield path
