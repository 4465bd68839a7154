"""Fuzzing in CI: every decoder and whole-file reading, on random bytes and mutated valid input.

The targets, mutations and properties live in tests/support/fuzz_targets.py (benchmarks/fuzz.py runs
the same at 10,000+ cases). A few hundred cases here, derandomised so CI is reproducible;
then one regression test for each class of crash the fuzzing found.
"""

from __future__ import annotations

import json
import random
import struct
import subprocess
import sys
import warnings
import zlib
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration as PbCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage as PbCompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform as PbFrameTransform
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mcaptools.errors import DecodeError, InputError
from mcaptools.io import ros2msg
from mcaptools.io.decode import Decoder, decoder_for
from mcaptools.io.decode.compressed import MAX_COMPRESSED_PIXELS
from mcaptools.io.encode import ros2 as encode_ros2
from mcaptools.io.read import LogReader
from mcaptools.types import CameraCalibration, CameraFrame, LidarScan
from tests.support.fuzz_targets import (
    COMPRESSED,
    LOG_TIME_NS,
    TOPIC,
    DecoderTarget,
    FuzzError,
    LogVariant,
    check_damaged_messages,
    check_decoder,
    check_file,
    decoder_targets,
    log_variants,
    mutate_file,
    mutate_log_messages,
    mutate_message,
    write_small_log,
)

TARGETS = decoder_targets()
TARGET_IDS = [t.name for t in TARGETS]
TARGETS_BY_NAME = {t.name: t for t in TARGETS}
VARIANTS = log_variants()
CDR_LE = b"\x00\x01\x00\x00"
CI = settings(
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
"""Reproducible in CI: the same cases every run, no example database."""

EXPECTED_TARGETS = {
    "protobuf:foxglove.RawImage",
    "protobuf:foxglove.CompressedImage",
    "protobuf:foxglove.PointCloud",
    "protobuf:foxglove.CameraCalibration",
    "protobuf:foxglove.FrameTransform",
    "protobuf:foxglove.FrameTransforms",
    "protobuf:mcaptools.PedestrianBoxes",
    "cdr:sensor_msgs/msg/Image",
    "cdr:sensor_msgs/msg/CompressedImage",
    "cdr:sensor_msgs/msg/PointCloud2",
    "cdr:sensor_msgs/msg/CameraInfo",
    "cdr:tf2_msgs/msg/TFMessage",
    "cdr:mcaptools/msg/PedestrianBoxes",
}


# -- the targets and the property themselves -------------------------------------------------


def test_every_decoder_is_a_target_and_its_seeds_decode() -> None:
    assert set(TARGET_IDS) == EXPECTED_TARGETS
    for target in TARGETS:
        assert target.seeds
        for seed in target.seeds:
            assert check_decoder(target, seed), target.name


def _fake(kind: str, value: object, header: object = None) -> DecoderTarget:
    def decode(data: bytes, topic: str, log_time_ns: int) -> object:
        if isinstance(value, BaseException):
            raise value
        return value

    def head(data: bytes, topic: str, log_time_ns: int) -> object:
        return header

    return DecoderTarget("fake", Decoder(kind, decode, head if header else None), [b""])  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("kind", "value"),
    [
        ("image", ValueError("not a DecodeError")),
        ("scan", LidarScan(TOPIC, "f", 0, LOG_TIME_NS, np.full((2, 3), np.nan, np.float32))),
        ("scan", LidarScan(TOPIC, "f", 0, LOG_TIME_NS, np.zeros((2, 3), np.float64))),
        ("image", CameraFrame(TOPIC, "f", 0, LOG_TIME_NS, np.zeros((2, 2), np.uint8))),
        ("calibration", CameraCalibration("f", 1, 1, np.eye(3), np.full((3, 4), np.inf))),
        ("calibration", CameraCalibration("f", 1, 1, np.eye(2), np.zeros((3, 4)))),
    ],
)
def test_the_property_catches_wrong_exceptions_and_malformed_values(
    kind: str, value: object
) -> None:
    with pytest.raises(FuzzError):
        check_decoder(_fake(kind, value), b"")


def test_the_property_catches_a_header_that_disagrees_with_the_pixels() -> None:
    from mcaptools.types import ImageHeader

    frame = CameraFrame(TOPIC, "f", 0, LOG_TIME_NS, np.zeros((4, 6, 3), np.uint8))
    header = ImageHeader(TOPIC, "f", 0, LOG_TIME_NS, 4, 6)  # width and height swapped
    with pytest.raises(FuzzError, match="header says 4x6, pixels are 6x4"):
        check_decoder(_fake("image", frame, header), b"")


# -- decoders -------------------------------------------------------------------------------


@settings(CI, max_examples=250)
@given(st.sampled_from(TARGETS), st.randoms(use_true_random=False))
def test_mutated_valid_messages_decode_well_formed_or_raise_decode_error(
    target: DecoderTarget, rng: random.Random
) -> None:
    check_decoder(target, mutate_message(rng, target, rng.choice(target.seeds)))


@settings(CI, max_examples=100)
@given(st.sampled_from(TARGETS), st.binary(max_size=300), st.booleans())
def test_random_bytes_decode_well_formed_or_raise_decode_error(
    target: DecoderTarget, data: bytes, cdr_header: bool
) -> None:
    """With a plain CDR header in front half the time, so CDR decoders read past it."""
    check_decoder(target, CDR_LE + data if cdr_header else data)


# -- whole files ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, bytes]:
    folder = tmp_path_factory.mktemp("fuzz_logs")
    out = {}
    for v in VARIANTS:
        path = write_small_log(folder / f"{v.name}.mcap", v)
        outcome = check_file(path)
        assert (outcome.error, outcome.truncated, outcome.decode_errors) == (None, None, 0)
        assert outcome.decoded == outcome.messages > 0
        out[v.name] = path.read_bytes()
    return out


@pytest.fixture(scope="module")
def case_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("fuzz_case") / "case.mcap"


@settings(CI, max_examples=150)
@given(st.sampled_from(VARIANTS), st.randoms(use_true_random=False))
def test_mutated_logs_read_to_the_end_or_raise_only_mcaptools_errors(
    logs: dict[str, bytes], case_path: Path, variant: LogVariant, rng: random.Random
) -> None:
    case_path.write_bytes(mutate_file(rng, logs[variant.name]))
    check_file(case_path)


@settings(CI, max_examples=50)
@given(st.sampled_from(VARIANTS), st.randoms(use_true_random=False))
def test_damaged_messages_in_a_sound_log_are_counted_and_nothing_else_is_lost(
    logs: dict[str, bytes], case_path: Path, variant: LogVariant, rng: random.Random
) -> None:
    case = mutate_log_messages(rng, logs[variant.name], variant, TARGETS_BY_NAME)
    case_path.write_bytes(case.data)
    check_damaged_messages(check_file(case_path), case)


CUTS_PER_LOG = 12


@pytest.mark.parametrize("variant", VARIANTS, ids=[v.name for v in VARIANTS])
def test_a_truncated_log_never_loses_messages_silently(
    logs: dict[str, bytes], tmp_path: Path, variant: LogVariant
) -> None:
    """Cut anywhere: unusable (InputError), or `truncated` set, or every message read."""
    data = logs[variant.name]
    path = tmp_path / "cut.mcap"
    path.write_bytes(data)
    total = check_file(path).messages
    for cut in np.linspace(0, len(data) - 1, CUTS_PER_LOG).astype(int):
        path.write_bytes(data[:cut])
        outcome = check_file(path)
        assert (
            isinstance(outcome.error, InputError)
            or outcome.truncated is not None
            or outcome.messages == total
        ), (cut, outcome)


# -- regressions: the crashes fuzzing found, one test per class -------------------------------


def _records(data: bytes) -> Iterator[tuple[int, int, int]]:
    """(opcode, start, body length) of each top-level record after the magic."""
    at = 8
    while at + 9 <= len(data):
        opcode, length = data[at], struct.unpack_from("<Q", data, at + 1)[0]
        yield opcode, at, length
        at += 9 + length


CHUNK, CHUNK_INDEX, SCHEMA = 0x06, 0x08, 0x03
LZ4_FRAME_MAGIC = b"\x04\x22\x4d\x18"
CHUNK_COMPRESSION_AT = 8 + 8 + 8 + 4
"""Chunk body: start and end time, uncompressed size and crc, then the compression string."""


def _chunk_records_field(data: bytes, start: int) -> int:
    """Offset of the records-length field of the chunk record at `start`."""
    name_at = start + 9 + CHUNK_COMPRESSION_AT
    return name_at + 4 + struct.unpack_from("<I", data, name_at)[0]


def _first(data: bytes, opcode: int) -> int:
    return next(start for op, start, _ in _records(data) if op == opcode)


def _expect_clean_failure(path: Path, original: bytes, damaged: bytes) -> None:
    """No crash (check_file raises FuzzError on one), and the damage shows: an error, a
    truncation, or messages missing (a damaged chunk skipped)."""
    path.write_bytes(original)
    total = check_file(path).messages
    path.write_bytes(damaged)
    outcome = check_file(path)
    assert outcome.error is not None or outcome.truncated is not None or outcome.messages < total


def test_corrupt_lz4_chunk_ends_the_stream_instead_of_raising_runtime_error(
    logs: dict[str, bytes], tmp_path: Path
) -> None:
    data = bytearray(logs["foxglove-chunked-lz4-unindexed"])
    at = _chunk_records_field(data, _first(data, CHUNK)) + 8
    assert data[at : at + 4] == LZ4_FRAME_MAGIC
    data[at + 4] = 0xFF  # frame descriptor: an unknown version
    import lz4.frame

    with pytest.raises(RuntimeError):  # what the mcap library let through
        lz4.frame.decompress(bytes(data[at : at + 64]))
    _expect_clean_failure(
        tmp_path / "lz4.mcap", logs["foxglove-chunked-lz4-unindexed"], bytes(data)
    )


def test_a_record_cut_inside_its_fields_ends_the_stream_instead_of_struct_error(
    logs: dict[str, bytes], tmp_path: Path
) -> None:
    data = logs["ros2-unchunked-unindexed"]
    schema = _first(data, SCHEMA)
    _expect_clean_failure(tmp_path / "cut.mcap", data, data[: schema + 9 + 1])  # 1 byte of a u16


@pytest.mark.parametrize("length", [(1 << 64) - 1, 1 << 62])
def test_a_huge_length_field_ends_the_stream_instead_of_overflow_or_memory_error(
    logs: dict[str, bytes], tmp_path: Path, length: int
) -> None:
    data = bytearray(logs["foxglove-chunked-none-unindexed"])
    at = _chunk_records_field(data, _first(data, CHUNK))
    assert int.from_bytes(data[at : at + 8], "little") < len(data)
    data[at : at + 8] = length.to_bytes(8, "little")
    _expect_clean_failure(
        tmp_path / "huge.mcap", logs["foxglove-chunked-none-unindexed"], bytes(data)
    )


def test_a_chunk_index_naming_an_unknown_channel_is_no_key_error(
    logs: dict[str, bytes], tmp_path: Path
) -> None:
    data = bytearray(logs["foxglove-chunked-zstd-indexed"])
    index = _first(data, CHUNK_INDEX)
    offsets = index + 9 + 8 * 4 + 4  # after the times, offset, length and the map's byte size
    data[offsets : offsets + 2] = (0xFFFF).to_bytes(2, "little")
    path = tmp_path / "index.mcap"
    path.write_bytes(bytes(data))
    check_file(path)  # the survey may stop early; the stream still reads the file
    reader = LogReader(path)
    reader.survey()
    assert sum(1 for _ in reader.stream()) > 0


CHUNK_INDEX_START_AT = 8 + 8
"""Chunk index body: message start and end time, then the chunk's start offset."""


@pytest.mark.parametrize("offset", [(1 << 63) - 16, (1 << 63) + 5])
def test_a_chunk_index_pointing_far_past_the_file_is_no_seek_error(
    logs: dict[str, bytes], tmp_path: Path, offset: int
) -> None:
    """A broken record makes the stream go on at the next chunk the index knows; an index
    entry damaged to far past the file made that seek raise OSError (EINVAL, found by
    benchmarks/fuzz.py --seed 5) or ValueError (past 2^63)."""
    data = bytearray(logs["ros2-chunked-none-indexed"])
    chunks = [start for op, start, _ in _records(bytes(data)) if op == CHUNK]
    indexes = [start for op, start, _ in _records(bytes(data)) if op == CHUNK_INDEX]
    assert len(chunks) > 2 and len(indexes) == len(chunks)
    for at in indexes[1:]:  # every later chunk's start offset: past any file
        struct.pack_into("<Q", data, at + 9 + CHUNK_INDEX_START_AT, offset)
    struct.pack_into("<Q", data, chunks[1] + 1, (1 << 62))  # the second chunk's length lies
    path = tmp_path / "index.mcap"
    path.write_bytes(bytes(data))
    outcome = check_file(path)
    assert outcome.truncated is not None and outcome.messages > 0


READ_PEAK_SCRIPT = """
import sys
from pathlib import Path
from mcaptools.io.read import LogReader
def peak():
    return next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmPeak"))
before = peak()
reader = LogReader(Path(sys.argv[1]))
reader.survey()
n = sum(1 for _ in reader.stream())
print(peak() - before, n, reader.truncated is not None)
"""


def test_a_lying_length_inside_a_record_reserves_no_gigabytes(
    logs: dict[str, bytes], tmp_path: Path
) -> None:
    """A schema whose data length says 4 GiB: BufferedReader.read(n) used to reserve n bytes
    (the mcap library passes each length field on as it is)."""
    data = bytearray(logs["ros2-unchunked-unindexed"])
    schema = _first(data, SCHEMA)
    name_at = schema + 9 + 2
    encoding_at = name_at + 4 + struct.unpack_from("<I", data, name_at)[0]
    data_at = encoding_at + 4 + struct.unpack_from("<I", data, encoding_at)[0]
    data[data_at : data_at + 4] = (0xFFFFFFF0).to_bytes(4, "little")
    path = tmp_path / "lying.mcap"
    path.write_bytes(bytes(data))
    check_file(path)
    done = subprocess.run(
        [sys.executable, "-c", READ_PEAK_SCRIPT, str(path)],
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    grew_kb, _, truncated = done.stdout.split()
    assert truncated == "True"
    assert int(grew_kb) < 256 * 1024


def _png(w: int, h: int) -> bytes:
    """The seed PNG with its IHDR claiming w x h (and a CRC that matches the lie)."""
    png = bytearray(COMPRESSED[0][1])
    png[16:24] = struct.pack(">II", w, h)
    png[29:33] = zlib.crc32(bytes(png[12:29])).to_bytes(4, "big")
    return bytes(png)


def _jpeg(w: int, h: int) -> bytes:
    jpeg = bytearray(COMPRESSED[1][1])
    sof = jpeg.index(b"\xff\xc0")
    jpeg[sof + 5 : sof + 9] = struct.pack(">HH", h, w)
    return bytes(jpeg)


BOMBS = {
    "ppm": b"P6\n30000 30000\n255\n" + bytes(64),
    "pfm": b"PF\n20000 20000\n-1.0\n" + bytes(64),
    "hdr": b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y 30000 +X 30000\n" + bytes(64),
}
"""20-byte headers OpenCV believes: 2.7, 4.8 and 10 GB reserved before the data runs out
(and HDR writes the message to a temporary file first)."""

VM_PEAK_SCRIPT = """
import json, sys
from mcaptools.errors import DecodeError
from mcaptools.io.decode.compressed import decode_compressed
def peak():
    return next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmPeak"))
before, errors = peak(), []
for name, data in json.loads(sys.argv[1]).items():
    try:
        decode_compressed(bytes.fromhex(data), name)
    except DecodeError as err:
        errors.append(str(err))
print(json.dumps({"grew_kb": peak() - before, "errors": errors}))
"""


def test_compressed_formats_that_reserve_what_their_header_claims_are_refused() -> None:
    """Fresh process, so VmPeak measures this decode alone: it must not reserve gigabytes."""
    payload = json.dumps({k: v.hex() for k, v in BOMBS.items()})
    done = subprocess.run(
        [sys.executable, "-c", VM_PEAK_SCRIPT, payload], capture_output=True, text=True, check=True
    )
    result = json.loads(done.stdout.splitlines()[-1])
    assert len(result["errors"]) == len(BOMBS)
    assert all("not a PNG, JPEG or WebP image" in e for e in result["errors"])
    assert result["grew_kb"] < 256 * 1024


@pytest.mark.parametrize("data", [_png(1 << 14, 1 << 13), _jpeg(65000, 65000)])
def test_png_or_jpeg_claiming_more_than_the_cap_is_refused_by_header_and_decode(
    data: bytes,
) -> None:
    for target in (t for t in TARGETS if t.name.endswith("CompressedImage")):
        msg = _compressed_message(target, data)
        for fn in (target.decoder.decode, target.decoder.header):
            assert fn is not None
            with pytest.raises(DecodeError, match=f"more than the {MAX_COMPRESSED_PIXELS}"):
                fn(msg, TOPIC, 0)


def _compressed_message(target: DecoderTarget, data: bytes) -> bytes:
    if target.name.startswith("protobuf"):
        return PbCompressedImage(format="png", data=data).SerializeToString()
    return encode_ros2.compressed_image(0, "f", "png", data)


@pytest.mark.parametrize("target", [t for t in TARGETS if t.name.endswith("CompressedImage")])
def test_exif_orientation_does_not_rotate_pixels_away_from_the_header(
    target: DecoderTarget,
) -> None:
    """The JPEG seed with EXIF orientation 6: 12x4 stored; OpenCV would return it 4x12."""
    _, exif = COMPRESSED[2]
    msg = _compressed_message(target, exif)
    assert target.decoder.header is not None
    header = target.decoder.header(msg, TOPIC, 0)
    frame = target.decoder.decode(msg, TOPIC, 0)
    assert isinstance(frame, CameraFrame)
    assert (header.width, header.height) == (12, 4)
    assert frame.rgb.shape == (4, 12, 3)


def test_webp_sizes_come_from_the_header_and_match_the_pixels() -> None:
    for params in ([cv2.IMWRITE_WEBP_QUALITY, 101], [cv2.IMWRITE_WEBP_QUALITY, 80]):
        ok, encoded = cv2.imencode(".webp", np.zeros((9, 17, 3), np.uint8), params)
        assert ok
        for target in (t for t in TARGETS if t.name.endswith("CompressedImage")):
            msg = _compressed_message(target, encoded.tobytes())
            assert target.decoder.header is not None
            header = target.decoder.header(msg, TOPIC, 0)
            frame = target.decoder.decode(msg, TOPIC, 0)
            assert isinstance(frame, CameraFrame)
            assert (header.width, header.height) == (17, 9) and frame.rgb.shape == (9, 17, 3)


def _ros_info(calib: CameraCalibration) -> tuple[Decoder, bytes]:
    name = ros2msg.CAMERA_INFO
    d = decoder_for("cdr", name, "ros2msg", ros2msg.full_definition(name).encode())
    assert d is not None
    return d, encode_ros2.camera_info(0, calib)


@pytest.mark.parametrize("matrix", ["K", "P", "R"])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_calibration_with_non_finite_matrices_is_a_decode_error(matrix: str, bad: float) -> None:
    K = np.array([[50.0, 0, 8], [0, 50, 6], [0, 0, 1]])
    calib = CameraCalibration("cam", 16, 12, K, np.hstack([K, np.zeros((3, 1))]), np.eye(3))
    values = getattr(calib, matrix).copy()
    values[1, 1] = bad
    calib = replace(calib, **{matrix: values})
    ros, data = _ros_info(calib)
    with pytest.raises(DecodeError, match=f"calibration {matrix} is not finite"):
        ros.decode(data, TOPIC, 0)
    fox = decoder_for("protobuf", "foxglove.CameraCalibration", "protobuf", b"")
    assert fox is not None
    pb = PbCalibration(width=16, height=12, K=calib.K.ravel().tolist(),
                       P=calib.P.ravel().tolist(), R=calib.R.ravel().tolist())  # fmt: skip
    with pytest.raises(DecodeError, match=f"calibration {matrix} is not finite"):
        fox.decode(pb.SerializeToString(), TOPIC, 0)


def test_a_huge_quaternion_is_refused_without_overflow_warnings() -> None:
    d = decoder_for("protobuf", "foxglove.FrameTransform", "protobuf", b"")
    assert d is not None
    msg = PbFrameTransform(parent_frame_id="a", child_frame_id="b")
    msg.rotation.x, msg.rotation.w = 1e300, 1e300
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(DecodeError, match="zero or not finite"):
            d.decode(msg.SerializeToString(), TOPIC, 0)
