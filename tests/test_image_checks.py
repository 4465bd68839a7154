"""Bounded cost per message: compressed images are checked before OpenCV sees them.

A damaged or lying PNG, JPEG or WebP is a DecodeError that says what is wrong, raised before
`cv2.imdecode` is called (a spy asserts it: that is how these tests check memory without
timing anything); every legitimate image still decodes, to the same pixels as OpenCV's own
decode: images OpenCV writes in many flavours, PNGs built by hand (palette, interlaced...),
the real images in ../shared/data, and the camera frames of the committed sample logs.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
import pytest
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage as PbCompressedImage
from mcap.reader import make_reader

from mcaptools.errors import DecodeError
from mcaptools.io import ros2msg
from mcaptools.io.decode import Decoder, decoder_for
from mcaptools.io.decode.compressed import (
    DEFLATE_MAX_RATIO,
    MAX_ARITHMETIC_JPEG_PIXELS,
    MAX_JPEG_SCAN_BLOCKS,
    MAX_JPEG_SCANS,
    check_compressed,
    compressed_size,
    decode_compressed,
)
from mcaptools.io.encode import ros2 as encode_ros2
from mcaptools.types import CameraFrame
from tests.support import images
from tests.support.images import PNG_SIGNATURE, chunk, ihdr
from tests.test_sample_logs import SAMPLE_FRAMES

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data"
TOPIC, LOG_TIME = "/camera/front/image", 7
OPENCV_BGR = cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION
"""OpenCV's own decode, to compare pixels with (BGR, flipped to RGB)."""

REPRODUCER = bytes.fromhex(
    "89504e470d0a1a0a0000000d4948445200000108000000060802000000716748"
    "ac8000000049444154081d01960069ff015f82"
)
"""The 51-byte PNG of BENCHMARKS.md: a 264x6 IHDR, then an IDAT whose length says 0x80000000 and
18 bytes. OpenCV 4.14 allocated and zeroed the 2 GB it claims (2.2-3.7 s) before failing."""


def image_decoders() -> Iterator[tuple[str, Decoder, Callable[[bytes], bytes]]]:
    """(name, decoder, wrap) for foxglove and ROS 2 CompressedImage: wrap(image) -> message."""
    fox = decoder_for("protobuf", "foxglove.CompressedImage", "protobuf", b"")
    name = ros2msg.COMPRESSED_IMAGE
    ros = decoder_for("cdr", name, "ros2msg", ros2msg.full_definition(name).encode())
    assert fox is not None and ros is not None

    def fox_msg(data: bytes) -> bytes:
        out: bytes = PbCompressedImage(frame_id="cam", format="png", data=data).SerializeToString()
        return out

    def ros_msg(data: bytes) -> bytes:
        return encode_ros2.compressed_image(5, "cam", "png", data)

    yield "foxglove.CompressedImage", fox, fox_msg
    yield name, ros, ros_msg


DECODERS = list(image_decoders())


@pytest.mark.parametrize(("name", "decoder", "wrap"), DECODERS, ids=[d[0] for d in DECODERS])
def test_the_51_byte_png_of_issue_14_is_refused_before_opencv(
    name: str, decoder: Decoder, wrap: Callable[[bytes], bytes], imdecode_calls: list[bytes]
) -> None:
    assert len(REPRODUCER) == 51
    with pytest.raises(DecodeError) as err:
        decoder.decode(wrap(REPRODUCER), TOPIC, LOG_TIME)
    assert str(err.value) == (
        f"{TOPIC} at log time {LOG_TIME} ns: {name}: PNG chunk IDAT at byte 33 claims "
        "2147483648 bytes, 6 are left: damaged or cut short"
    )
    assert imdecode_calls == [], "OpenCV never sees it"
    assert decoder.header is not None  # the header alone is sound: 264x6
    header = decoder.header(wrap(REPRODUCER), TOPIC, LOG_TIME)
    assert (header.width, header.height) == (264, 6)


# -- damaged and lying images: refused, saying why, before OpenCV ----------------------------


def _rgb(h: int, w: int) -> np.ndarray:
    return np.random.default_rng(h * w).integers(0, 256, (h, w, 3), dtype=np.uint8)


PNG = images.encoded(_rgb(12, 16), ".png")
PNG_CHUNKS = {kind: PNG.index(kind) - 4 for kind in (b"IHDR", b"IDAT", b"IEND")}
JPEG = images.encoded(_rgb(16, 24), ".jpg")
PROGRESSIVE = images.encoded(_rgb(16, 24), ".jpg", (cv2.IMWRITE_JPEG_PROGRESSIVE, 1))
WEBP = images.encoded(_rgb(9, 7), ".webp")


def _with_u32(data: bytes, at: int, value: int, order: Literal["big", "little"] = "big") -> bytes:
    return data[:at] + value.to_bytes(4, order) + data[at + 4 :]


def _png_lie(width: int, height: int, depth: int = 8, colour: int = 2) -> bytes:
    """PNG's IHDR replaced (CRC right), its IDAT kept: the header lies about the size."""
    start, end = PNG_CHUNKS[b"IHDR"], PNG_CHUNKS[b"IDAT"]
    return PNG[:start] + ihdr(width, height, depth, colour) + PNG[end:]


def _jpeg_segment(data: bytes, marker: int) -> int:
    """Offset of the first segment with `marker` (its 0xFF)."""
    return data.index(bytes([0xFF, marker]))


def _jpeg_sof(data: bytes, change: Callable[[bytearray], None], marker: int = 0xC0) -> bytes:
    at = _jpeg_segment(data, marker)
    length = struct.unpack_from(">H", data, at + 2)[0]
    body = bytearray(data[at + 4 : at + 2 + length])
    change(body)
    new = data[at : at + 2] + struct.pack(">H", len(body) + 2) + bytes(body)
    return data[:at] + new + data[at + 2 + length :]


def _set(offset: int, *values: int) -> Callable[[bytearray], None]:
    def change(body: bytearray) -> None:
        body[offset : offset + len(values)] = bytes(values)

    return change


def _components(raw: bytes) -> Callable[[bytearray], None]:
    """The frame header's component count and components replaced by `raw`."""

    def change(body: bytearray) -> None:
        body[5:] = raw

    return change


def _dims(width: int, height: int) -> Callable[[bytearray], None]:
    def change(body: bytearray) -> None:
        body[1:5] = struct.pack(">HH", height, width)

    return change


def _marker(new: int) -> Callable[[bytes], bytes]:
    def change(data: bytes) -> bytes:
        at = _jpeg_segment(data, 0xC0)
        return data[: at + 1] + bytes([new]) + data[at + 2 :]

    return change


def _scan_flood(data: bytes, copies: int) -> bytes:
    """The last scan (header and data) repeated `copies` more times before EOI."""
    last = data.rindex(b"\xff\xda")
    return data[:-2] + data[last:-2] * copies + data[-2:]


def _first_scan_not_dc(data: bytes) -> bytes:
    at = _jpeg_segment(data, 0xDA)
    length = struct.unpack_from(">H", data, at + 2)[0]
    spectral_start = at + 2 + length - 3
    return data[:spectral_start] + b"\x01" + data[spectral_start + 1 :]


def _palette_without_plte() -> bytes:
    png, _ = images.palette_png(5, 3, 8)
    plte = png.index(b"PLTE") - 4
    length = struct.unpack_from(">I", png, plte)[0]
    return png[:plte] + png[plte + 12 + length :]


def _animated() -> bytes:
    actl = chunk(b"acTL", struct.pack(">II", 2, 0))
    at = PNG_CHUNKS[b"IDAT"]
    return PNG[:at] + actl + PNG[at:]


def _webp_chunk_size(value: int) -> bytes:
    return _with_u32(WEBP, 16, value, "little")


BIG = 4096
"""A lie's side: 4096x4096 is MAX_COMPRESSED_PIXELS, so only the checks catch it."""
SOF_END = (
    JPEG.index(b"\xff\xc0") + 2 + struct.unpack_from(">H", JPEG, JPEG.index(b"\xff\xc0") + 2)[0]
)
"""Where the JPEG's frame header ends: damage after it passes the header reader."""
IDAT, IEND = PNG_CHUNKS[b"IDAT"], PNG_CHUNKS[b"IEND"]
VP8X_ALONE = (
    b"RIFF"
    + struct.pack("<I", 4 + 18)
    + b"WEBP"
    + b"VP8X"
    + struct.pack("<I", 10)
    + bytes(4)
    + (6).to_bytes(3, "little")
    + (8).to_bytes(3, "little")
)
"""An extended WebP header (7x9 canvas) and no image chunk."""


def _after_sof(insert: bytes) -> bytes:
    return JPEG[:SOF_END] + insert + JPEG[SOF_END:]


def _dht_length(value: int) -> bytes:
    at = JPEG.index(b"\xff\xc4", SOF_END)
    return JPEG[: at + 2] + struct.pack(">H", value) + JPEG[at + 4 :]


def _ihdr_chunk(*fields: int) -> bytes:
    return (
        PNG[: PNG_CHUNKS[b"IHDR"]] + chunk(b"IHDR", struct.pack(">IIBBBBB", *fields)) + PNG[IDAT:]
    )


DAMAGED: list[tuple[str, bytes, str]] = [
    # PNG
    ("IDAT length past the end", _with_u32(PNG, IDAT, 0x80000000),
     r"PNG chunk IDAT at byte 33 claims 2147483648 bytes, \d+ are left: damaged or cut short"),
    ("tRNS length past the end (OpenCV reads tRNS itself, uncapped)",
     PNG[:IDAT] + chunk(b"tRNS", bytes(6))[:4].replace(b"\x00\x00\x00\x06", b"\x80\x00\x00\x00")
     + b"tRNS" + bytes(6) + PNG[IDAT:],
     "PNG chunk tRNS at byte 33 claims 2147483648 bytes"),
    ("cut inside IDAT", PNG[: IEND - 10], "claims .* are left: damaged or cut short"),
    ("no IEND", PNG[:IEND], "PNG has no IEND: damaged or cut short"),
    ("chunk header cut", PNG[: IEND + 5], r"PNG is cut short inside the chunk at byte \d+"),
    ("IHDR twice", PNG[:IDAT] + PNG[8:IDAT] + PNG[IDAT:], "PNG has a second IHDR at byte 33"),
    ("chunk type not letters", PNG[: IDAT + 4] + b"ID\x00T" + PNG[IDAT + 8 :],
     "PNG chunk type b'ID\\\\x00T' at byte 33 is not 4 letters"),
    ("bit depth 7", _png_lie(16, 12, 7), "bit depth 7 with colour type 2 is no PNG"),
    ("RGB at 4 bits", _png_lie(16, 12, 4, 2), "bit depth 4 with colour type 2 is no PNG"),
    ("colour type 5", _png_lie(16, 12, 8, 5), "bit depth 8 with colour type 5 is no PNG"),
    ("interlace method 2", _ihdr_chunk(16, 12, 8, 2, 0, 0, 2), "interlace 2 methods are not PNG's"),
    ("size lie", _png_lie(BIG, BIG),
     r"PNG IHDR declares 50335744 bytes of pixel rows but its IDAT chunks hold \d+ bytes"),
    ("1-bit size lie", _png_lie(BIG, BIG, 1, 0), "PNG IHDR declares .* which inflate to at most"),
    ("no IDAT", PNG[:IDAT] + chunk(b"IEND", b""), "PNG has no IDAT chunk"),
    ("palette without PLTE", _palette_without_plte(), "palette image has no PLTE before its IDAT"),
    ("animated", _animated(), r"PNG is animated \(2 frames, acTL at byte 33\)"),
    # JPEG
    ("segment length past the end", _dht_length(0xFFFE), "segment 0xC4 at byte .* 65534 bytes"),
    ("segment length 1", _dht_length(1), "JPEG segment 0xC4 at byte .* claims 1 bytes"),
    ("cut before the scan", JPEG[: JPEG.index(b"\xff\xda") - 1], "JPEG (ends|segment|is cut)"),
    ("no EOI", JPEG[:-2], r"no end of image \(EOI\) after its scan at byte \d+: cut short"),
    ("garbage where a marker must be", _after_sof(b"\x00"), "JPEG byte .* is 0x00 where a marker"),
    ("second SOI", _after_sof(b"\xff\xd8"), "JPEG has a second start of image at byte"),
    ("EOI before any scan", JPEG[:SOF_END] + b"\xff\xd9", r"ends \(EOI at byte .*\) before any"),
    ("second frame header", _after_sof(JPEG[SOF_END - 19 : SOF_END]), "a second frame header"),
    ("no components", _jpeg_sof(JPEG, _components(b"\x00")), "declares 0 components"),
    ("5 components", _jpeg_sof(JPEG, _components(b"\x05" + b"\x01\x11\x00" * 5)),
     "declares 5 components"),
    ("component count against length", _jpeg_sof(JPEG, _set(5, 4)), "declares 4 components"),
    ("sampling 0", _jpeg_sof(JPEG, _set(7, 0x00)), "component 1 has sampling 0x0"),
    ("quantisation table 9", _jpeg_sof(JPEG, _set(8, 9)), "quantisation table 9"),
    ("16-bit baseline", _jpeg_sof(JPEG, _set(0, 16)), "16-bit samples"),
    ("hierarchical", _marker(0xC5)(JPEG), r"JPEG frame type 0xC5 \(hierarchical\) is not decoded"),
    ("scan names a component the frame lacks",
     JPEG.replace(b"\xff\xda\x00\x0c\x03\x01", b"\xff\xda\x00\x0c\x03\x09"),
     r"JPEG scan at byte \d+ names components \[9, 2, 3\] the frame lacks"),
    ("size lie", _jpeg_sof(JPEG, _dims(BIG, BIG)),
     r"JPEG frame declares 4096x4096 pixels \(\d+ blocks in its first scan\) but the scan holds"),
    ("progressive size lie", _jpeg_sof(PROGRESSIVE, _dims(BIG, BIG), 0xC2), "declares 4096x4096"),
    ("progressive, first scan not DC", _first_scan_not_dc(PROGRESSIVE), "at coefficient 1, not"),
    ("scan flood", _scan_flood(PROGRESSIVE, MAX_JPEG_SCANS),
     f"progressive JPEG has {MAX_JPEG_SCANS + 10} scans, more than {MAX_JPEG_SCANS}"),
    ("arithmetic size lie", _jpeg_sof(_marker(0xC9)(JPEG), _dims(BIG, BIG), 0xC9),
     f"arithmetic-coded JPEG of 4096x4096 pixels in 1 scans: more than the "
     f"{MAX_ARITHMETIC_JPEG_PIXELS}"),
    # WebP
    ("RIFF size past the end", _with_u32(WEBP, 4, len(WEBP), "little"),
     "WebP RIFF header claims .* follow it: damaged or cut short"),
    ("cut", WEBP[:-3], "WebP RIFF header claims"),
    ("chunk size past the RIFF", _webp_chunk_size(0x7FFFFFFF),
     "WebP chunk b'VP8.?.?' at byte 12 claims 2147483647 bytes"),
    ("no image chunk", VP8X_ALONE, r"WebP has no image chunk \(VP8, VP8L or ANMF\)"),
]  # fmt: skip
"""(what, bytes, the reason the error must give)."""


@pytest.mark.parametrize(("what", "data", "reason"), DAMAGED, ids=[d[0] for d in DAMAGED])
def test_damaged_or_lying_images_are_refused_before_opencv_saying_why(
    what: str, data: bytes, reason: str, imdecode_calls: list[bytes]
) -> None:
    """The header alone reads (only the checks can tell), and both decoders give the reason."""
    compressed_size(data, "x")
    for _, decoder, wrap in DECODERS:
        with pytest.raises(DecodeError, match=reason):
            decoder.decode(wrap(data), TOPIC, LOG_TIME)
    assert imdecode_calls == []


def test_a_scan_before_any_frame_header_is_refused_by_the_check_itself() -> None:
    """The header reader refuses it first; the check alone says so too."""
    data = JPEG[:2] + JPEG[JPEG.index(b"\xff\xda") :]
    with pytest.raises(DecodeError, match="comes before any frame header"):
        check_compressed(data)


def test_a_scan_flood_within_the_scan_limit_is_bounded_by_blocks(
    imdecode_calls: list[bytes],
) -> None:
    """200 scans pass the scan count; over a 2048x2048 4:4:4 image they are 200 x 196,608
    blocks, past MAX_JPEG_SCAN_BLOCKS."""
    flat = images.encoded(
        np.zeros((2048, 2048, 3), np.uint8),
        ".jpg",
        (cv2.IMWRITE_JPEG_PROGRESSIVE, 1, cv2.IMWRITE_JPEG_SAMPLING_FACTOR,
         cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444),
    )  # fmt: skip
    assert MAX_JPEG_SCAN_BLOCKS < 200 * 3 * (2048 // 8) ** 2
    decode_compressed(_scan_flood(flat, 5), "jpeg")  # 15 scans: fine
    imdecode_calls.clear()
    with pytest.raises(DecodeError, match="in 200 scans: 200 x 196608 blocks, more than"):
        decode_compressed(_scan_flood(flat, 190), "jpeg")
    assert imdecode_calls == []


def test_deflate_at_its_best_still_passes_the_idat_bound() -> None:
    """An all-zero image compressed as hard as zlib can: its ratio (1028:1) comes within 1% of
    deflate's 1032:1, and passes."""
    w, h = 4096, 1024
    rows = bytes((1 + 3 * w) * h)
    idat = zlib.compress(rows, 9)
    assert 0.99 * DEFLATE_MAX_RATIO < len(rows) / len(idat) <= DEFLATE_MAX_RATIO
    png = PNG_SIGNATURE + ihdr(w, h, 8, 2) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")
    assert decode_compressed(png, "png").shape == (h, w, 3)


# -- legitimate images: all accepted, the same pixels as OpenCV's own decode ------------------


def _opencv_rgb(data: bytes) -> np.ndarray:
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), OPENCV_BGR)
    assert bgr is not None
    return np.ascontiguousarray(bgr[:, :, ::-1])


def _assert_decodes_like_opencv(data: bytes) -> None:
    rgb = decode_compressed(data, "image")
    assert rgb.dtype == np.uint8 and rgb.flags.c_contiguous
    np.testing.assert_array_equal(rgb, _opencv_rgb(data))


OPENCV_SAMPLES = [*images.opencv_samples(images.SMALL_SIZES), *images.flat_samples()]
"""Every flavour at small sizes; at camera sizes the flat images, nearest the bounds (all
flavours at camera sizes: benchmarks/image_checks.py)."""


@pytest.mark.parametrize("sample", OPENCV_SAMPLES, ids=[s.name for s in OPENCV_SAMPLES])
def test_images_opencv_writes_pass_and_decode_like_opencv(sample: images.Sample) -> None:
    _assert_decodes_like_opencv(sample.data)


HAND_BUILT = list(images.hand_built_samples())


@pytest.mark.parametrize(("sample", "bgr"), HAND_BUILT, ids=[s.name for s, _ in HAND_BUILT])
def test_hand_built_pngs_pass_and_hold_their_pixels(sample: images.Sample, bgr: np.ndarray) -> None:
    """Palette (1-8 bits, tRNS), interlaced, low-bit grey, text chunks, many IDATs, bytes
    after IEND: OpenCV reads the pixels they were built from, and so does decode_compressed."""
    expected = bgr if bgr.ndim == 3 else np.repeat(bgr[:, :, None], 3, axis=2)
    np.testing.assert_array_equal(decode_compressed(sample.data, "png"), expected[:, :, ::-1])
    _assert_decodes_like_opencv(sample.data)


def test_real_images_in_shared_data_pass_and_decode_like_opencv() -> None:
    """KITTI PNGs, nuScenes and MOT17 JPEGs, photos (non-commercial data, read in place)."""
    files = list(images.files_under([DATA]))
    if not files:
        pytest.skip(f"no real images under {DATA} (the shared data is absent)")
    kinds = {p.suffix.lower() for p in files}
    assert {".png", ".jpg"} <= kinds, kinds
    for path in files:
        _assert_decodes_like_opencv(path.read_bytes())


def test_the_sample_logs_camera_frames_decode_like_opencv() -> None:
    """Every compressed camera frame of sample_logs/*.mcap, through the log's own decoder."""
    frames = 0
    for log in sorted((REPO / "sample_logs").glob("*.mcap")):
        with log.open("rb") as f:
            for schema, channel, message in make_reader(f).iter_messages():
                assert schema is not None
                if not schema.name.endswith("CompressedImage"):
                    continue
                decoder = decoder_for(
                    channel.message_encoding, schema.name, schema.encoding, schema.data
                )
                assert decoder is not None
                frame = decoder.decode(message.data, channel.topic, message.log_time)
                assert isinstance(frame, CameraFrame)
                np.testing.assert_array_equal(
                    frame.rgb, _opencv_rgb(_image_bytes(schema.name, message.data))
                )
                frames += 1
    assert frames == 2 * SAMPLE_FRAMES, "both sample logs have camera frames"


def _image_bytes(schema: str, data: bytes) -> bytes:
    if schema == ros2msg.COMPRESSED_IMAGE:
        from mcaptools.io.decode.ros2 import _compressed_fields

        return bytes(_compressed_fields(data)[3])
    msg = PbCompressedImage()
    msg.ParseFromString(data)
    return bytes(msg.data)
