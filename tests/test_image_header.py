"""Header-only image decoding: the same stamp, frame and size as a full decode, without pixels."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage as PbCompressedImage
from hypothesis import given, settings
from hypothesis import strategies as st

from mcaptools.errors import DecodeError
from mcaptools.io import ros2msg
from mcaptools.io.decode import Decoder
from mcaptools.io.decode.compressed import compressed_size
from mcaptools.io.encode import ros2 as encode_ros2
from mcaptools.types import CameraFrame, ImageHeader
from tests.test_decode import (
    FOXGLOVE_SCHEMAS,
    FRAME,
    LOG_TIME,
    ROS2_SCHEMAS,
    STAMP_NS,
    TOPIC,
    RawCase,
    fox,
    foxglove_raw,
    raw_images,
    ros,
    ros_raw,
    stamp,
)

IMAGE_SCHEMAS = {
    "foxglove.RawImage",
    "foxglove.CompressedImage",
    ros2msg.IMAGE,
    ros2msg.COMPRESSED_IMAGE,
}


def both(decoder: Decoder, data: bytes) -> tuple[ImageHeader, CameraFrame]:
    assert decoder.header is not None
    header = decoder.header(data, TOPIC, LOG_TIME)
    frame = decoder.decode(data, TOPIC, LOG_TIME)
    assert isinstance(header, ImageHeader) and isinstance(frame, CameraFrame)
    return header, frame


def assert_same(header: ImageHeader, frame: CameraFrame) -> None:
    assert (header.topic, header.frame_id, header.stamp_ns, header.log_time_ns) == (
        frame.topic, frame.frame_id, frame.stamp_ns, frame.log_time_ns,
    )  # fmt: skip
    assert (header.height, header.width) == frame.rgb.shape[:2]


def compressed(encoding: str, fmt: str, data: bytes) -> tuple[Decoder, bytes]:
    if encoding == "foxglove":
        msg = PbCompressedImage(frame_id=FRAME, format=fmt, data=data)
        stamp(msg.timestamp)
        return fox("foxglove.CompressedImage"), msg.SerializeToString()
    raw = encode_ros2.compressed_image(STAMP_NS, FRAME, fmt, data)
    return ros(ros2msg.COMPRESSED_IMAGE), raw


def encoded(shape: tuple[int, ...], ext: str, params: list[int] | None = None) -> bytes:
    pixels = np.random.default_rng(sum(shape)).integers(0, 256, shape, dtype=np.uint8)
    ok, buf = cv2.imencode(ext, pixels, params or [])
    assert ok
    return bytes(buf.tobytes())


@pytest.mark.parametrize("schema", sorted(set(FOXGLOVE_SCHEMAS) | set(ROS2_SCHEMAS)))
def test_only_image_decoders_have_a_header_decoder(schema: str) -> None:
    decoder = fox(schema) if schema in FOXGLOVE_SCHEMAS else ros(schema)
    assert (decoder.header is not None) == (schema in IMAGE_SCHEMAS)


@given(raw_images())
def test_raw_image_header_matches_the_full_decode(case: RawCase) -> None:
    for data, decoder in (
        (foxglove_raw(case), fox("foxglove.RawImage")),
        (ros_raw(case), ros(ros2msg.IMAGE)),
    ):
        header, frame = both(decoder, data)
        assert_same(header, frame)
        assert (header.frame_id, header.stamp_ns, header.log_time_ns) == (
            FRAME, STAMP_NS, LOG_TIME,
        )  # fmt: skip


@given(raw_images())
def test_raw_image_header_rejects_what_the_full_decode_rejects(case: RawCase) -> None:
    bad = RawCase(case.rgb, case.encoding, case.step, case.data + b"\0")
    for data, decoder in (
        (foxglove_raw(bad), fox("foxglove.RawImage")),
        (ros_raw(bad), ros(ros2msg.IMAGE)),
    ):
        assert decoder.header is not None
        with pytest.raises(DecodeError, match="needs") as header_error:
            decoder.header(data, TOPIC, LOG_TIME)
        with pytest.raises(DecodeError) as full_error:
            decoder.decode(data, TOPIC, LOG_TIME)
        assert str(header_error.value) == str(full_error.value)


@settings(max_examples=40, deadline=None)
@given(
    st.integers(1, 300),
    st.integers(1, 300),
    st.sampled_from([1, 3, 4]),
    st.sampled_from(["png", "jpeg", "progressive jpeg"]),
    st.sampled_from(["foxglove", "ros2"]),
)
def test_compressed_header_size_matches_the_full_decode(
    width: int, height: int, channels: int, fmt: str, encoding: str
) -> None:
    shape = (height, width) if channels == 1 else (height, width, channels)
    if fmt == "png":
        data = encoded(shape, ".png")
    else:
        progressive = int(fmt.startswith("progressive"))
        data = encoded(
            shape[:2] + (3,) * (channels > 1), ".jpg", [cv2.IMWRITE_JPEG_PROGRESSIVE, progressive]
        )
    decoder, message = compressed(encoding, fmt.split()[-1], data)
    header, frame = both(decoder, message)
    assert_same(header, frame)
    assert (header.width, header.height) == (width, height)


def test_jpeg_header_skips_app_segments_and_fill_bytes() -> None:
    jpeg = encoded((17, 29, 3), ".jpg")
    app1 = b"\xff\xe1" + (2 + 10).to_bytes(2, "big") + b"Exif\0\0\xff\xd9\xff\xc0"
    padded = jpeg[:2] + app1 + b"\xff\xff\xff" + jpeg[2:]
    assert compressed_size(padded, "jpeg") == (29, 17)
    assert cv2.imdecode(np.frombuffer(padded, np.uint8), cv2.IMREAD_COLOR).shape == (17, 29, 3)


def test_other_formats_opencv_reads_are_refused_not_decoded_for_their_size() -> None:
    """OpenCV's BMP/PNM/... readers reserve what a header claims before reading the data."""
    bmp = encoded((6, 11, 3), ".bmp")
    assert cv2.imdecode(np.frombuffer(bmp, np.uint8), cv2.IMREAD_COLOR).shape == (6, 11, 3)
    for encoding in ("foxglove", "ros2"):
        decoder, message = compressed(encoding, "bmp", bmp)
        assert decoder.header is not None
        for fn in (decoder.header, decoder.decode):
            with pytest.raises(DecodeError, match="not a PNG, JPEG or WebP image"):
                fn(message, TOPIC, LOG_TIME)


@pytest.mark.parametrize(
    "data",
    [b"", b"not an image at all", b"\x89PNG\r\n\x1a\n" + bytes(8), b"\xff\xd8\xff\xda" + bytes(9)],
)
def test_undecodable_headers_raise(data: bytes) -> None:
    for encoding in ("foxglove", "ros2"):
        decoder, message = compressed(encoding, "png", data)
        assert decoder.header is not None
        with pytest.raises(DecodeError, match=f"{TOPIC} at log time {LOG_TIME} ns"):
            decoder.header(message, TOPIC, LOG_TIME)


@pytest.mark.parametrize("ext", [".png", ".jpg"])
def test_a_damaged_body_passes_the_header_but_not_the_full_decode(ext: str) -> None:
    """The documented price of not looking at pixels: only the header is checked."""
    image = encoded((40, 50, 3), ext)
    body = image.index(b"IDAT") if ext == ".png" else image.index(b"\xff\xda")
    damaged = image[:body] + bytes(len(image) - body)
    decoder, message = compressed("foxglove", ext[1:], damaged)
    assert decoder.header is not None
    header = decoder.header(message, TOPIC, LOG_TIME)
    assert (header.width, header.height) == (50, 40)
    with pytest.raises(DecodeError):
        decoder.decode(message, TOPIC, LOG_TIME)
