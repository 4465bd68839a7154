"""Bad input, handled: every broken log a fleet holds, through `ped-annotate`.

Every case is made here from a tiny good log (tests/support/logs.py), broken in one way, and run
through the CLI (in-process with CliRunner; a few in a subprocess). For each we check the
contract of DESIGN.md: the exit code (0 done, 2 unusable input, 3 done but part of the input
unreadable, 1 anything else), one line on stderr that names the file (and topic or byte where
it matters), no traceback, no OUT unless the run finished (and no hidden partial file beside
it), the input unchanged (sha256), and every readable frame processed: OUT holds one C/depth
message for each camera frame that could be read.

Contracts chosen here (a perception engineer's expectations):
- A log with nothing readable (empty, not MCAP, cut inside its first records, every chunk
  unreadable, every image undecodable) is unusable: exit 2, no OUT; the line leads with what
  is wrong with the file (what it is instead of MCAP, where it breaks off and whether it was
  cut short or is damaged there, the chunks skipped), then what that leaves the run without,
  then what to do.
- A log cut short, or with damaged chunks, gives the frames that can be read and exit 3; the
  warning says where the file broke (byte N of the file's size, cut short or damaged) or how
  many chunks were skipped (the first's offset and log times). A damaged chunk loses its own
  messages only; a frame whose scan was in it has no depth image. A cut after the data end
  (in the summary or footer) loses nothing: exit 0, with a warning that says where.
- A chunk that fails its CRC check (an uncompressed chunk with a flipped bit) is used as read
  (its messages decode or are counted as undecodable) and reported: exit 3.
- Single undecodable messages (bad sizes, unknown pixel encodings) are skipped and counted per
  topic with the first reason: exit 3.
- Channels with schemas or encodings we do not read are copied through untouched: exit 0.
  Two channels on one topic are one stream: every message that decodes is used.
- Depth-only runs (--detector none) need a calibrated camera and a transform from the LiDAR to
  it: without either nothing can be made, so exit 2 with a line that says what to add. Runs
  with a detector go on with the camera alone and warn (exit 0). Images of another size than
  their calibration: the calibration is wrong for them, exit 2 naming both sizes.
- An unwritable OUT folder or a full disk: exit 2 (OutputError), no OUT, no partial file.
"""

from __future__ import annotations

import ctypes
import errno
import hashlib
import io
import os
import pathlib
import random
import re
import resource
import signal
import subprocess
import sys
import tempfile
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage as PbCompressedImage
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage as PbRawImage
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Footer, Message
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, IndexType, Writer
from mcap_protobuf.schema import build_file_descriptor_set
from typer.testing import CliRunner, Result

from mcaptools.cli import annotate_app
from mcaptools.io.sensorlog import SensorLogWriter
from mcaptools.types import CameraFrame, LidarScan
from tests.support.doubles import BlobDetector
from tests.support.logs import MS, H, W, calibration, wall_points, write_log

CAMERA_OFFSET_NS = 3 * MS
"""write_log's default: each camera frame 3 ms after its scan."""

runner = CliRunner(env={"COLUMNS": "200"})
CAMERA = "/camera/front/image"
LIDAR = "/lidar/top/points"
DEPTH = f"{CAMERA}/depth"
FRAMES = 6
SMALL_CHUNKS = 1 << 14
"""Each scan (2000 points, 32 kB) in a chunk of its own: many chunks to break."""


# --- helpers -------------------------------------------------------------------------------------


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def counts(path: Path) -> Counter[str]:
    """Messages per topic of an MCAP file."""
    with path.open("rb") as f:
        return Counter(channel.topic for _, channel, _ in make_reader(f).iter_messages())


@dataclass
class Outcome:
    code: int
    stdout: str
    stderr: str
    out: Path

    @property
    def line(self) -> str:
        """The one error line (exit 2), or the last warning line (exit 3: what was lost; the
        warnings of what the run did without, one line each, come before it)."""
        lines = self.stderr.strip().splitlines()
        if self.code == 3:
            assert lines and all(x.startswith("warning: ") for x in lines), self.stderr
            return lines[-1]
        assert len(lines) == 1, f"one line on stderr, got: {self.stderr!r}"
        return lines[0]

    def topics(self) -> Counter[str]:
        return counts(self.out)


def run(src: Path, *args: str, out: Path | None = None, detector: str = "none") -> Outcome:
    """ped-annotate in-process (quiet: stderr holds only the error or warning line), with
    the checks every case shares."""
    out = out or src.with_name("out.mcap")
    before = sha256(src) if src.is_file() else None
    result: Result = runner.invoke(
        annotate_app, [str(src), str(out), "--detector", detector, "--quiet", *args]
    )
    outcome = Outcome(result.exit_code, result.stdout, result.stderr, out)
    check_common(outcome, src, before, result.exception)
    return outcome


def check_common(
    o: Outcome, src: Path, before: str | None, exception: BaseException | None = None
) -> None:
    assert "Traceback" not in o.stdout + o.stderr
    assert o.code in (0, 1, 2, 3), (o.code, exception)
    assert o.code != 1, f"an internal error: {o.stderr}"
    if o.code != 0:
        prefix = "warning: " if o.code == 3 else "error: "
        assert o.line.startswith(prefix), o.stderr
    if o.out.absolute().resolve() != src.absolute().resolve():
        assert o.out.exists() == (o.code in (0, 3)), "OUT exists exactly when the run finished"
    siblings = o.out.parent.iterdir() if o.out.parent.is_dir() else iter(())
    partials = [p.name for p in siblings if p.name.startswith(f".{o.out.name}.")]
    assert partials == [], "no hidden partial file left beside OUT"
    if before is not None:
        assert sha256(src) == before, "the input is never changed"


def good_log(path: Path, **kwargs: Any) -> Path:
    kwargs.setdefault("frames", FRAMES)
    kwargs.setdefault("chunk_size", SMALL_CHUNKS)
    return write_log(path, **kwargs)


@dataclass(frozen=True)
class Span:
    """A top-level record of a file: where it is, and the camera images in it."""

    kind: str
    start: int
    end: int
    image_times: tuple[int, ...]
    """Log times of the camera images in it."""
    scan_times: tuple[int, ...]
    payload: tuple[int, int]
    """Where its chunk records (a chunk) or message data (a message) lie."""

    @property
    def images(self) -> int:
        return len(self.image_times)


def layout(path: Path) -> list[Span]:
    topics: dict[int, str] = {}
    spans: list[Span] = []
    with path.open("rb") as f:
        records = StreamReader(f, emit_chunks=True).records
        while True:
            start = f.tell()
            record = next(records, None)
            if record is None:
                return spans
            end = f.tell()
            inner = breakup_chunk(record) if isinstance(record, Chunk) else [record]
            times: dict[str, list[int]] = {CAMERA: [], LIDAR: []}
            for r in inner:
                if isinstance(r, Channel):
                    topics[r.id] = r.topic
                elif isinstance(r, Message) and topics.get(r.channel_id) in times:
                    times[topics[r.channel_id]].append(r.log_time)
            data = record.data if isinstance(record, (Chunk, Message)) else b""
            spans.append(
                Span(
                    type(record).__name__,
                    start,
                    end,
                    tuple(times[CAMERA]),
                    tuple(times[LIDAR]),
                    (end - len(data), end),
                )
            )
            if isinstance(record, Footer):
                return spans


def readable(spans: list[Span]) -> tuple[int, int]:
    """Camera frames in `spans`, and those of them whose scan (3 ms before:
    tests/support/logs.py) is there too: the frames that get a depth image."""
    images = [t for s in spans for t in s.image_times]
    scans = {t for s in spans for t in s.scan_times}
    return len(images), sum(t - CAMERA_OFFSET_NS in scans for t in images)


def rewrite(
    src: Path,
    dst: Path,
    *,
    edit: Callable[[str, int, bytes], bytes] | None = None,
    order: Callable[[list[tuple[str, Message]]], list[tuple[str, Message]]] | None = None,
    chunked: bool = True,
    compression: CompressionType = CompressionType.ZSTD,
    summary: bool = True,
    extra: Callable[[Writer], None] | None = None,
) -> Path:
    """A copy of `src` written again: messages edited (`edit(topic, index on topic, data)`),
    reordered in the file, unchunked, uncompressed or without summary; `extra` adds more."""
    with src.open("rb") as f:
        reader = make_reader(f)
        summary_ = reader.get_summary()
        assert summary_ is not None
        messages = [(c.topic, m) for _, c, m in reader.iter_messages(log_time_order=False)]
    with dst.open("wb") as f:
        w = Writer(
            f,
            chunk_size=SMALL_CHUNKS,
            compression=compression,
            use_chunking=chunked,
            index_types=IndexType.ALL if summary else IndexType.NONE,
            use_statistics=summary,
            use_summary_offsets=summary,
            repeat_channels=summary,
            repeat_schemas=summary,
        )
        w.start()
        schema_ids = {
            s.id: w.register_schema(s.name, s.encoding, s.data)
            for s in sorted(summary_.schemas.values(), key=lambda s: s.id)
        }
        channel_ids = {
            c.id: w.register_channel(c.topic, c.message_encoding, schema_ids[c.schema_id])
            for c in sorted(summary_.channels.values(), key=lambda c: c.id)
        }
        seen: Counter[str] = Counter()
        for topic, m in order(messages) if order else messages:
            data = edit(topic, seen[topic], m.data) if edit else m.data
            seen[topic] += 1
            w.add_message(channel_ids[m.channel_id], m.log_time, data, m.publish_time, m.sequence)
        if extra is not None:
            extra(w)
        w.finish()
    return dst


def edit_image(
    which: set[int], change: Callable[[Any], None]
) -> Callable[[str, int, bytes], bytes]:
    """An `edit` that applies `change` to the RawImage of camera frames `which`."""

    def edit(topic: str, i: int, data: bytes) -> bytes:
        if topic != CAMERA or i not in which:
            return data
        msg = PbRawImage()
        msg.ParseFromString(data)
        change(msg)
        return msg.SerializeToString()

    return edit


def flip(path: Path, offset: int, bit: int = 0) -> None:
    data = bytearray(path.read_bytes())
    data[offset] ^= 1 << bit
    path.write_bytes(bytes(data))


def assert_all_frames(o: Outcome, frames: int = FRAMES) -> None:
    topics = o.topics()
    assert topics[CAMERA] == frames, "the camera frames are copied"
    assert topics[DEPTH] == frames, "every camera frame has its depth image"


# --- not an MCAP, empty, folders, IN == OUT ------------------------------------------------------


def test_a_folder_as_input_or_the_input_as_output_is_refused(tmp_path: Path) -> None:
    folder = tmp_path / "logs"
    folder.mkdir()
    o = run(folder)
    assert o.code == 2 and "folder" in o.line and str(folder) in o.line
    src = good_log(tmp_path / "in.mcap")
    o = run(src, out=src)
    assert o.code == 2 and "output is the input" in o.line
    assert src.exists()
    o = run(src, out=tmp_path / "." / "in.mcap")
    assert o.code == 2 and "output is the input" in o.line
    link = tmp_path / "link.mcap"
    link.symlink_to(src)
    o = run(src, out=link)
    assert o.code == 2 and "output is the input" in o.line
    assert link.is_symlink() and sha256(link) == sha256(src)


# --- truncation ----------------------------------------------------------------------------------


def _cut(spans: list[Span], where: str, size: int) -> int:
    chunks = [s for s in spans if s.kind in ("Chunk", "Message")]
    data_end = next(s for s in spans if s.kind == "DataEnd")
    return {
        "in the magic": 5,
        "in the header": 12,
        "in the first chunk": (chunks[0].start + chunks[0].end) // 2,
        "in a middle chunk": (chunks[len(chunks) // 2].start + chunks[len(chunks) // 2].end) // 2,
        "in the last chunk": chunks[-1].end - 3,
        "at a chunk boundary": chunks[len(chunks) // 2].end,
        "before the data end": data_end.start,
        "in the summary": (data_end.end + size) // 2,
        "in the closing magic": size - 3,
    }[where]


CUTS = (
    "in the magic",
    "in the header",
    "in the first chunk",
    "in a middle chunk",
    "in the last chunk",
    "at a chunk boundary",
    "before the data end",
    "in the summary",
    "in the closing magic",
)


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The good logs every truncation case cuts: chunked (zstd, indexed), unchunked, and a
    ROS 2 (CDR) one."""
    d = tmp_path_factory.mktemp("logs")
    chunked = good_log(d / "chunked.mcap")
    return {
        "chunked": chunked,
        "unchunked": rewrite(chunked, d / "unchunked.mcap", chunked=False),
        "ros2": good_log(d / "ros2.mcap", encoding="ros2"),
    }


@pytest.mark.parametrize("kind", ["chunked", "unchunked", "ros2"])
@pytest.mark.parametrize("where", CUTS)
def test_a_truncated_log_gives_the_frames_before_the_break(
    tmp_path: Path, logs: dict[str, Path], kind: str, where: str
) -> None:
    spans = layout(logs[kind])
    check_cut(logs[kind], spans, _cut(spans, where, logs[kind].stat().st_size), tmp_path)


@pytest.mark.filterwarnings("error::RuntimeWarning")
@settings(max_examples=40, deadline=None, derandomize=True)
@given(st.data())
def test_a_log_cut_anywhere(logs: dict[str, Path], data: st.DataObject) -> None:
    """Cuts at any byte (of the chunked and the unchunked log) keep the same contract."""
    kind = data.draw(st.sampled_from(["chunked", "unchunked"]))
    size = logs[kind].stat().st_size
    cut = data.draw(st.integers(0, size - 1))
    with tempfile.TemporaryDirectory() as d:
        check_cut(logs[kind], layout(logs[kind]), cut, Path(d))


def check_cut(log: Path, spans: list[Span], cut: int, folder: Path) -> None:
    """`log` cut after `cut` bytes: the frames before the break, and the exit code for it."""
    src = folder / "in.mcap"
    src.write_bytes(log.read_bytes()[:cut])
    images, depths = readable([s for s in spans if s.end <= cut])
    data_end = next(s for s in spans if s.kind == "DataEnd")
    o = run(src)
    if cut < 8:
        assert o.code == 2 and ("cut short inside the MCAP magic" in o.line or "empty" in o.line)
    elif images == 0:
        assert o.code == 2, o.stderr
        assert str(src) in o.line
    elif cut >= data_end.end:
        assert o.code == 0, "nothing of the data section is lost"
        assert_all_frames(o)
    else:
        assert o.code == 3, o.stderr
        assert str(src) in o.line and "after byte" in o.line and f"of {cut}" in o.line
        assert o.topics()[CAMERA] == images, "each frame before the break, no other"
        assert o.topics()[DEPTH] == depths


# --- the line leads with the cause ---------------------------------------------------------------

MAGIC = b"\x89MCAP0\r\n"
PREFIX = 9
"""A record's opcode and length, before its content (MCAP specification)."""


@dataclass(frozen=True)
class Broken:
    """A broken input, and how its line must start (after 'error: PATH: ')."""

    content: bytes
    cause: str


def _record_name(span: Span) -> str:
    """'chunk index' for a ChunkIndex span."""
    return re.sub(r"(?<!^)([A-Z])", r" \1", span.kind).lower()


def _cut_inside(log: Path, span: Span) -> Broken:
    """`log` cut in the middle of the content of the record `span`."""
    cut = (span.start + PREFIX + span.end) // 2
    content = span.end - span.start - PREFIX
    return Broken(
        log.read_bytes()[:cut],
        f"unreadable after byte {span.start} of {cut}: cut short inside a {_record_name(span)} "
        f"record ({cut - span.start - PREFIX} of its {content} bytes are there)",
    )


def _plain(content: bytes, cause: str) -> Callable[[dict[str, Path]], Broken]:
    return lambda logs: Broken(content, cause)


def _random_behind_the_magic(logs: dict[str, Path]) -> Broken:
    data = random.Random(14).randbytes(5000)
    assert data[0] != 0x01, "this seed's first record is no header"
    return Broken(
        MAGIC + data,
        f"unreadable after byte 8 of 5008: not an MCAP file past its magic: its first record "
        f"(opcode 0x{data[0]:02x}) is no header",
    )


def _a_header_then_no_record(logs: dict[str, Path]) -> Broken:
    """The header of a good log, then an opcode no MCAP version has used yet, claiming 1 TiB."""
    header = next(s for s in layout(logs["chunked"]) if s.kind == "Header")
    head = logs["chunked"].read_bytes()[: header.end]
    data = head + b"\x42" + (1 << 40).to_bytes(8, "little") + random.Random(3).randbytes(300)
    return Broken(
        data,
        f"unreadable after byte {header.end} of {len(data)}: a record of unknown opcode 0x42 "
        f"claims {1 << 40} bytes, more than the file holds (damaged, or cut short",
    )


def _cut_in_the_first_chunk(logs: dict[str, Path]) -> Broken:
    first = next(s for s in layout(logs["chunked"]) if s.kind == "Chunk")
    assert not first.images, "the first chunk holds no camera frame"
    return _cut_inside(logs["chunked"], first)


def _the_sample_log_cut_in_its_first_chunk(logs: dict[str, Path]) -> Broken:
    sample = Path(__file__).parents[1] / "sample_logs" / "day_foxglove.mcap"
    first = next(s for s in layout(sample) if s.kind == "Chunk")
    return _cut_inside(sample, first)


def _cut_in_a_middle_chunk(logs: dict[str, Path]) -> Broken:
    chunks = [s for s in layout(logs["chunked"]) if s.kind == "Chunk"]
    return _cut_inside(logs["chunked"], chunks[len(chunks) // 2])


def _cut_in_a_message(logs: dict[str, Path]) -> Broken:
    images = [s for s in layout(logs["unchunked"]) if s.kind == "Message" and s.images]
    return _cut_inside(logs["unchunked"], images[FRAMES // 2])


def _cut_in_the_summary(logs: dict[str, Path]) -> Broken:
    spans = layout(logs["chunked"])
    data_end = next(i for i, s in enumerate(spans) if s.kind == "DataEnd")
    summary = spans[data_end + 1 : -1]
    return _cut_inside(logs["chunked"], summary[len(summary) // 2])


def _a_chunk_length_flipped(logs: dict[str, Path]) -> Broken:
    """The top byte of a chunk's length in an unindexed log (no index to go on with)."""
    log = logs["unchunked"].with_name("unindexed.mcap")
    if not log.exists():
        rewrite(logs["chunked"], log, summary=False)
    chunks = [s for s in layout(log) if s.kind == "Chunk"]
    damaged = chunks[len(chunks) // 2]
    data = bytearray(log.read_bytes())
    data[damaged.start + 8] ^= 1 << 6
    content = damaged.end - damaged.start - PREFIX
    return Broken(
        bytes(data),
        f"unreadable after byte {damaged.start} of {len(data)}: damaged: a chunk record there "
        f"claims {content | 1 << 62} bytes, more than the file holds, but its fields end "
        f"after {content}",
    )


def _the_first_chunk_undecompressable(logs: dict[str, Path]) -> Broken:
    first = next(s for s in layout(logs["chunked"]) if s.kind == "Chunk")
    data = bytearray(logs["chunked"].read_bytes())
    data[first.payload[0] + 1] ^= 1 << 3
    assert len(first.scan_times) == 1 and not first.images
    return Broken(
        bytes(data),
        f"1 damaged chunk skipped (3 messages lost: 1 on {CALIB}, 1 on {LIDAR}, 1 on /tf_static; "
        f"the first at byte {first.start}, log time 0.000-1.000 s: ",
    )


CALIB = "/camera/front/camera_info"
NO_CAMERA = "before the break, no camera has a calibration (image topics: none; "
NOTHING = "so there is nothing to annotate"
NOT_MCAP = "check that it is a drive log recorded as MCAP, or copy it again from its source"
INCOMPLETE = "check that the copy is complete, or copy it again from its source"
READ_ON = "the frames before the break were processed"
GIVE_MCAP = "give a drive log recorded as MCAP"

LEADS = [
    pytest.param(_plain(b"", "empty (0 bytes)"), 2, [GIVE_MCAP], id="empty"),
    pytest.param(
        _plain(b"hello, I am a text file\n", "not an MCAP file: it is text (it starts 'hello,"),
        2,
        [GIVE_MCAP],
        id="a text file",
    ),
    pytest.param(
        _plain(b"\x89PNG\r\n\x1a\n" + bytes(100), "not an MCAP file: it is a PNG image"),
        2,
        [GIVE_MCAP],
        id="a PNG renamed .mcap",
    ),
    pytest.param(
        _plain(b"SQLite format 3\x00" + bytes(100), "not an MCAP file: it is an SQLite database"),
        2,
        ["(a ROS 2 .db3 bag?)", "convert it to MCAP first (mcap convert"],
        id="a ROS 2 .db3 bag renamed .mcap",
    ),
    pytest.param(
        _plain(MAGIC[:5], "cut short inside the MCAP magic (5 of its 8 bytes)"),
        2,
        [INCOMPLETE],
        id="a cut in the magic",
    ),
    pytest.param(
        _random_behind_the_magic, 2, [NO_CAMERA, NOTHING, NOT_MCAP], id="random bytes behind"
    ),
    pytest.param(_a_header_then_no_record, 2, [NO_CAMERA, NOTHING, NOT_MCAP], id="no record"),
    pytest.param(_cut_in_the_first_chunk, 2, [NO_CAMERA, NOTHING, INCOMPLETE], id="first chunk"),
    pytest.param(
        _the_sample_log_cut_in_its_first_chunk,
        2,
        [NO_CAMERA, NOTHING, INCOMPLETE],
        id="the sample log cut in its first chunk",
    ),
    pytest.param(_cut_in_a_middle_chunk, 3, [READ_ON], id="a cut in a middle chunk"),
    pytest.param(_cut_in_a_message, 3, [READ_ON], id="a cut in a message of an unchunked log"),
    pytest.param(_a_chunk_length_flipped, 3, [READ_ON], id="a chunk length flipped"),
    pytest.param(
        _cut_in_the_summary,
        0,
        ["that is after its data section", "every message was read"],
        id="a cut in the summary",
    ),
    pytest.param(
        _the_first_chunk_undecompressable,
        2,
        [
            f"in what was read, camera {CAMERA} has no calibration message it can decode on "
            f"{CALIB}, so no depth image could be made",
            "copy it again from its source",
        ],
        id="the first chunk undecompressable",
    ),
]


@pytest.mark.parametrize(("build", "code", "then"), LEADS)
def test_the_line_leads_with_the_cause(
    tmp_path: Path,
    logs: dict[str, Path],
    build: Callable[[dict[str, Path]], Broken],
    code: int,
    then: list[str],
) -> None:
    """The one line (an error, or the warning of a run that read on) starts with the file and
    what is wrong with it, then says what that means for the run, then what to do."""
    broken = build(logs)
    src = tmp_path / "in.mcap"
    src.write_bytes(broken.content)
    o = run(src)
    assert o.code == code, o.stderr
    head = f"{'error' if code == 2 else 'warning'}: {src}: {broken.cause}"
    assert o.line.startswith(head), f"\n{o.line}\nshould start\n{head}"
    at = len(head)
    for words in then:
        found = o.line.find(words, at)
        assert found >= 0, f"{words!r} after the cause and what came before it: {o.line}"
        at = found + len(words)


@pytest.mark.parametrize(
    ("build", "sensors"),
    [
        (_random_behind_the_magic, NO_CAMERA),
        (_cut_in_the_first_chunk, NO_CAMERA),
        (_cut_in_the_summary, "LiDAR /lidar/top/points: 6 scans"),
    ],
)
def test_info_leads_with_the_cause(
    tmp_path: Path,
    logs: dict[str, Path],
    build: Callable[[dict[str, Path]], Broken],
    sensors: str,
) -> None:
    """`mcaptools info` says the same: what is damaged first, then what that leaves."""
    from mcaptools.cli import app

    broken = build(logs)
    src = tmp_path / "in.mcap"
    src.write_bytes(broken.content)
    result = runner.invoke(app, ["info", str(src)])
    assert result.exit_code == 0 and "Traceback" not in result.output
    lines = [x for x in result.stdout.splitlines() if x.startswith(("damaged: ", "sensors: "))]
    assert lines[0].startswith(f"damaged: {broken.cause}"), result.stdout
    if sensors == NO_CAMERA:
        assert lines[1].startswith(f"sensors: {sensors}") and NOTHING in lines[1]
    else:
        assert len(lines) == 1 and sensors in result.stdout


# --- damaged chunks and messages -----------------------------------------------------------------


@pytest.mark.parametrize("summary", [True, False])
@pytest.mark.parametrize(
    ("compression", "where"),
    [
        (CompressionType.ZSTD, "frame header"),
        (CompressionType.ZSTD, "middle"),
        (CompressionType.LZ4, "frame header"),
    ],
)
def test_a_bit_flip_in_a_compressed_chunk_loses_that_chunk_at_most(
    tmp_path: Path, summary: bool, compression: CompressionType, where: str
) -> None:
    """A flip in the zstd or lz4 frame header makes the chunk undecompressable: its frames are
    lost, the others processed. One in the middle may still decompress (zstd stores
    incompressible bytes as they are, and has no checksum here): then its CRC check fails."""
    good = good_log(tmp_path / "good.mcap")
    src = rewrite(good, tmp_path / "in.mcap", summary=summary, compression=compression)
    chunks = [s for s in layout(src) if s.kind == "Chunk"]
    # a chunk with a middle camera frame, away from the first chunk's calibration and transforms
    damaged = [s for s in chunks[1:] if s.images][len(chunks) // 4]
    start, end = damaged.payload
    flip(src, start + 1 if where == "frame header" else (start + end) // 2, bit=3)
    o = run(src)
    assert o.code == 3, o.stderr
    assert str(src) in o.line and f"at byte {damaged.start}" in o.line, o.line
    skipped = "1 damaged chunk skipped" in o.line
    if where == "frame header":
        assert skipped
    else:
        assert skipped or "1 chunk failed the CRC check" in o.line
    if skipped and summary:  # the chunk's message index says what it held
        assert f"{damaged.images} on {CAMERA}" in o.line
    images, depths = readable([s for s in chunks if s != damaged or not skipped])
    assert images < FRAMES or not skipped
    assert o.topics()[CAMERA] == images
    assert o.topics()[DEPTH] == depths


@pytest.mark.parametrize("summary", [True, False])
def test_a_bit_flip_in_a_record_length(tmp_path: Path, summary: bool) -> None:
    """A chunk's record length made larger than the file: the records after it cannot be
    found by reading on. An indexed file goes on at the next chunk its index knows (that chunk
    lost); an unindexed one ends there, as if cut (the frames before it processed)."""
    src = rewrite(good_log(tmp_path / "good.mcap"), tmp_path / "in.mcap", summary=summary)
    spans = layout(src)
    chunks = [s for s in spans if s.kind == "Chunk"]
    damaged = [s for s in chunks[1:] if s.images][len(chunks) // 4]
    flip(src, damaged.start + 8, bit=6)  # the top byte of the 8-byte length after the opcode
    o = run(src)
    assert o.code == 3, o.stderr
    assert str(src) in o.line
    if summary:
        resume = next(s.start for s in chunks if s.start > damaged.start)
        assert f"the first {damaged.start}-{resume}" in o.line, o.line
        kept = [s for s in chunks if s != damaged]
    else:
        assert f"unreadable after byte {damaged.start}" in o.line, o.line
        kept = [s for s in chunks if s.end <= damaged.start]
    images, depths = readable(kept)
    assert o.topics()[CAMERA] == images < FRAMES
    assert o.topics()[DEPTH] == depths


@pytest.mark.filterwarnings("error::RuntimeWarning")  # an overflow is a bug too
@settings(max_examples=40, deadline=None, derandomize=True)
@given(st.data())
def test_a_bit_flip_anywhere(logs: dict[str, Path], data: st.DataObject) -> None:
    """One flipped bit anywhere in a log (chunked or not): never a crash or a traceback, OUT
    only from a finished run, never more depth images than camera frames; a run that ends
    with 0 processed every frame."""
    kind = data.draw(st.sampled_from(["chunked", "unchunked"]))
    good = logs[kind].read_bytes()
    offset = data.draw(st.integers(0, len(good) - 1))
    bit = data.draw(st.integers(0, 7))
    with tempfile.TemporaryDirectory() as d:
        src = Path(d) / "in.mcap"
        src.write_bytes(good)
        flip(src, offset, bit)
        o = run(src)  # the checks every case shares
        if o.code in (0, 3):
            topics = o.topics()
            assert topics[DEPTH] <= topics[CAMERA] <= FRAMES
        if o.code == 0:
            assert topics[CAMERA] == FRAMES


def test_a_damaged_first_chunk_loses_the_calibration(tmp_path: Path) -> None:
    """The chunk with the calibration and /tf_static cannot be read: nothing can be projected
    (exit 2), and the line says why: the damaged chunk."""
    src = good_log(tmp_path / "in.mcap")
    first = next(s for s in layout(src) if s.kind == "Chunk")
    flip(src, first.payload[0] + 1, bit=3)
    o = run(src)
    assert o.code == 2, o.stderr
    assert str(src) in o.line and CAMERA in o.line and "calibration" in o.line
    assert "1 damaged chunk skipped (" in o.line and f"the first at byte {first.start}," in o.line
    assert "1 on /camera/front/camera_info" in o.line, "what the chunk held, from its index"


def test_a_damaged_chunk_with_a_channel_definition(tmp_path: Path) -> None:
    """An unindexed log whose camera channel is defined in a chunk that cannot be read: no
    camera is known (exit 2), and the line says which chunk was lost."""
    src = good_log(tmp_path / "in.mcap", use_summary=False)
    first_image = next(s for s in layout(src) if s.kind == "Chunk" and s.images)
    flip(src, first_image.payload[0] + 1, bit=3)
    o = run(src)
    assert o.code == 2, o.stderr
    assert str(src) in o.line and "image topics: none" in o.line
    assert f"1 damaged chunk skipped (the first at byte {first_image.start}" in o.line


def test_every_chunk_unreadable_is_unusable_input(tmp_path: Path) -> None:
    """Chunks in a compression nobody knows ("zstd" renamed "brot"): nothing can be read."""
    src = tmp_path / "in.mcap"
    good = good_log(tmp_path / "good.mcap")
    src.write_bytes(good.read_bytes().replace(b"zstd", b"brot"))
    o = run(src)
    assert o.code == 2 and str(src) in o.line
    assert "brot" in o.line, "the reason: a compression mcaptools cannot read"


def test_a_bit_flip_in_an_uncompressed_chunk_fails_its_crc(tmp_path: Path) -> None:
    """The chunk is used as read (pixels of a depth run are not looked at) and reported."""
    src = rewrite(
        good_log(tmp_path / "good.mcap"), tmp_path / "in.mcap", compression=CompressionType.NONE
    )
    chunks = [s for s in layout(src) if s.kind == "Chunk" and s.images]
    flip(src, chunks[2].payload[1] - 100)  # in the pixels of the chunk's last image
    o = run(src)
    assert o.code == 3, o.stderr
    assert "CRC" in o.line and str(src) in o.line
    assert_all_frames(o)


def _image_data(src: Path, frame: int) -> tuple[int, int]:
    messages = [s for s in layout(src) if s.kind == "Message"]
    with src.open("rb") as f:
        reader = make_reader(f)
        order = [c.topic for _, c, _ in reader.iter_messages(log_time_order=False)]
    cameras = [s for s, topic in zip(messages, order, strict=True) if topic == CAMERA]
    return cameras[frame].payload


@pytest.mark.parametrize(
    ("where", "undecodable"),
    [
        ("the first byte (a protobuf tag)", 1),
        ("a pixel", 0),
    ],
)
def test_a_bit_flip_in_message_data(tmp_path: Path, where: str, undecodable: int) -> None:
    """An unchunked log (no CRC): a flip in a message's framing makes it undecodable (skipped,
    counted, exit 3); a flip in its pixels is invisible to a depth run (exit 0)."""
    src = rewrite(good_log(tmp_path / "good.mcap"), tmp_path / "in.mcap", chunked=False)
    start, end = _image_data(src, 2)
    flip(src, start if undecodable else (start + end) // 2, bit=2)
    o = run(src)
    if undecodable:
        assert o.code == 3, o.stderr
        assert f"1 on {CAMERA}" in o.line and str(src) in o.line
    else:
        assert o.code == 0, o.stderr
    assert o.topics()[DEPTH] == FRAMES - undecodable
    assert o.topics()[CAMERA] == FRAMES, "an undecodable message is still copied"


# --- index, order, topics ------------------------------------------------------------------------


@pytest.mark.parametrize("chunked", [True, False])
def test_no_summary_or_indexes(tmp_path: Path, chunked: bool) -> None:
    good = good_log(tmp_path / "good.mcap")
    src = rewrite(good, tmp_path / "in.mcap", summary=False, chunked=chunked)
    o = run(src)
    assert o.code == 0, o.stderr
    assert o.topics() == run(good, out=tmp_path / "ref.mcap").topics()


@pytest.mark.parametrize("chunked", [True, False])
def test_out_of_order_log_times_are_put_in_order(tmp_path: Path, chunked: bool) -> None:
    """Messages written newest-first within every 0.3 s: OUT is in log-time order, every frame
    paired with its scan."""
    good = good_log(tmp_path / "good.mcap")

    def shuffled(messages: list[tuple[str, Message]]) -> list[tuple[str, Message]]:
        return sorted(messages, key=lambda tm: (tm[1].log_time // (300 * MS), -tm[1].log_time))

    src = rewrite(good, tmp_path / "in.mcap", order=shuffled, chunked=chunked)
    o = run(src)
    assert o.code == 0, o.stderr
    assert_all_frames(o)
    with o.out.open("rb") as f:
        times = [m.log_time for _, _, m in make_reader(f).iter_messages(log_time_order=False)]
    assert times == sorted(times)
    with o.out.open("rb") as f:
        depth_times = [m.log_time for _, _, m in make_reader(f).iter_messages(topics=[DEPTH])]
    with good.open("rb") as f:
        camera_times = [m.log_time for _, _, m in make_reader(f).iter_messages(topics=[CAMERA])]
    assert depth_times == camera_times


def test_a_frame_later_than_the_reorder_window(tmp_path: Path) -> None:
    """One camera frame written 4.7 s after its log time (the reorder window holds 2 s): it is
    still copied, but its scan has left the matcher by then, so it has no depth image and is
    counted unpaired (memory stays bounded; exit 0: nothing was unreadable)."""
    frames = 50
    good = good_log(tmp_path / "good.mcap", frames=frames)

    def late(messages: list[tuple[str, Message]]) -> list[tuple[str, Message]]:
        k = [i for i, (topic, _) in enumerate(messages) if topic == CAMERA][3]
        return [*messages[:k], *messages[k + 1 :], messages[k]]

    src = rewrite(good, tmp_path / "in.mcap", order=late)
    o = run(src)
    assert o.code == 0, o.stderr
    assert o.topics()[CAMERA] == frames and o.topics()[DEPTH] == frames - 1
    shown = runner.invoke(annotate_app, [str(src), str(o.out), "--detector", "none"])
    lines = shown.stdout.splitlines()
    pairing = next(i for i, line in enumerate(lines) if "pairing with" in line)
    row = next(line for line in lines[pairing:] if CAMERA in line)
    cells = [cell.strip() for cell in row.split("│")]
    assert cells[2:5] == [str(frames), str(frames - 1), "1"], "frames, paired, unpaired"


def _png_frames(w: Writer, topic: str, schema_name: str = "foxglove.CompressedImage") -> None:
    import cv2

    fds = build_file_descriptor_set(PbCompressedImage).SerializeToString()
    schema = w.register_schema(schema_name, "protobuf", fds)
    channel = w.register_channel(topic, "protobuf", schema)
    for i in range(FRAMES):
        t = 1_000 * MS + i * 100 * MS + 50 * MS
        ok, png = cv2.imencode(".png", np.zeros((H, W, 3), np.uint8))
        assert ok
        msg = PbCompressedImage(frame_id="camera_front", data=png.tobytes(), format="png")
        msg.timestamp.FromNanoseconds(t)
        w.add_message(channel, t, msg.SerializeToString(), t)


def test_duplicated_topics_both_decodable(tmp_path: Path) -> None:
    """A second channel on the camera topic with another image schema (PNG frames between the
    raw ones): both are frames of the same camera."""
    good = good_log(tmp_path / "good.mcap")
    src = rewrite(good, tmp_path / "in.mcap", extra=lambda w: _png_frames(w, CAMERA))
    o = run(src)
    assert o.code == 0, o.stderr
    assert o.topics()[CAMERA] == 2 * FRAMES
    assert o.topics()[DEPTH] == 2 * FRAMES


def test_duplicated_topics_one_unknown_schema(tmp_path: Path) -> None:
    """A second channel on the camera topic with a schema we do not read: copied, not used."""
    good = good_log(tmp_path / "good.mcap")
    src = rewrite(
        good, tmp_path / "in.mcap", extra=lambda w: _png_frames(w, CAMERA, "acme.FancyImage")
    )
    o = run(src)
    assert o.code == 0, o.stderr
    assert o.topics()[CAMERA] == 2 * FRAMES
    assert o.topics()[DEPTH] == FRAMES


def test_unknown_schemas_and_encodings_are_copied(tmp_path: Path) -> None:
    def extra(w: Writer) -> None:
        radar = w.register_channel("/radar", "protobuf", w.register_schema("acme.Radar", "x", b""))
        cbor = w.register_channel("/camera/back/image", "cbor", 0)
        for i in range(3):
            w.add_message(radar, 1_000 * MS + i, b"\x01\x02", 0)
            w.add_message(cbor, 1_000 * MS + i, b"\xa0", 0)

    src = rewrite(good_log(tmp_path / "good.mcap"), tmp_path / "in.mcap", extra=extra)
    o = run(src)
    assert o.code == 0, o.stderr
    assert o.topics()["/radar"] == 3 and o.topics()["/camera/back/image"] == 3
    assert_all_frames(o)


def test_a_camera_topic_in_an_unknown_schema_is_no_camera(tmp_path: Path) -> None:
    good = good_log(tmp_path / "good.mcap")
    src = tmp_path / "in.mcap"
    src.write_bytes(good.read_bytes().replace(b"foxglove.RawImage", b"foxglove.RawImagX"))
    o = run(src)
    assert o.code == 2 and str(src) in o.line
    assert "image topics: none" in o.line, "the line says what was found"


# --- camera pixels -------------------------------------------------------------------------------


def _truncate_pixels(msg: Any) -> None:
    msg.data = msg.data[:-7]


def _yuv(msg: Any) -> None:
    msg.encoding = "yuv422"


@pytest.mark.parametrize(
    ("change", "reason"),
    [(_truncate_pixels, "needs"), (_yuv, "unsupported encoding 'yuv422'")],
)
def test_undecodable_images_are_skipped_and_counted(
    tmp_path: Path, change: Callable[[Any], None], reason: str
) -> None:
    src = rewrite(
        good_log(tmp_path / "good.mcap"), tmp_path / "in.mcap", edit=edit_image({1, 4}, change)
    )
    o = run(src)
    assert o.code == 3, o.stderr
    assert f"2 on {CAMERA}" in o.line and reason in o.line and str(src) in o.line
    assert o.topics()[DEPTH] == FRAMES - 2
    assert o.topics()[CAMERA] == FRAMES


def test_every_image_undecodable_is_unusable_input(tmp_path: Path) -> None:
    src = rewrite(
        good_log(tmp_path / "good.mcap"),
        tmp_path / "in.mcap",
        edit=edit_image(set(range(FRAMES)), _yuv),
    )
    o = run(src)
    assert o.code == 2, o.stderr
    assert CAMERA in o.line and "yuv422" in o.line and str(src) in o.line


@pytest.fixture
def blob_detector(monkeypatch: pytest.MonkeyPatch) -> BlobDetector:
    """`--detector blobs` loads tests.support.doubles.BlobDetector (fast, sees white rectangles)."""
    import mcaptools.detect.loader as loader

    detector = BlobDetector()
    real = loader.load_detector

    def load(name: str, *args: Any, **kwargs: Any) -> Any:
        return detector if name == "blobs" else real(name, *args, **kwargs)

    monkeypatch.setattr(loader, "load_detector", load)
    return detector


def test_image_size_mismatch_with_a_detector(tmp_path: Path, blob_detector: BlobDetector) -> None:
    """The detector reads pixels: an image whose bytes do not fit its size is skipped."""
    good = good_log(tmp_path / "good.mcap", blob=(20, 10, 30, 30))
    src = rewrite(good, tmp_path / "in.mcap", edit=edit_image({2}, _truncate_pixels))
    o = run(src, detector="blobs")
    assert o.code == 3, o.stderr
    assert f"1 on {CAMERA}" in o.line
    assert o.topics()[f"{CAMERA}/pedestrians/detections"] == FRAMES - 1
    assert o.topics()[DEPTH] == FRAMES - 1


def test_images_of_another_size_than_the_calibration(
    tmp_path: Path, blob_detector: BlobDetector
) -> None:
    """Images twice the calibrated size: the calibration does not describe them (exit 2)."""
    src = tmp_path / "in.mcap"
    with SensorLogWriter(src, "foxglove", chunk_size=SMALL_CHUNKS) as w:
        _static_tf(w)
        w.write_calibration("/camera/front/camera_info", calibration(), 0, 0)
        for i in range(3):
            t = 1_000 * MS + i * 100 * MS
            w.write_scan(LidarScan(LIDAR, "lidar_top", t, t, wall_points(seed=i)))
            rgb = np.zeros((2 * H, 2 * W, 3), np.uint8)
            w.write_image(CameraFrame(CAMERA, "camera_front", t + MS, t + MS, rgb))
    o = run(src, detector="blobs")
    assert o.code == 2, o.stderr
    assert CAMERA in o.line and f"{2 * W}x{2 * H}" in o.line and f"{W}x{H}" in o.line


def _png(rgb: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", rgb[:, :, ::-1])
    assert ok
    return bytes(buf.tobytes())


def _lying_png(rgb: np.ndarray) -> bytes:
    """The PNG of `rgb` as the 51-byte message of BENCHMARKS.md: its first IDAT's length set to
    0x80000000 and the file cut 18 bytes after the chunk starts (OpenCV 4.14 allocated and
    zeroed the 2 GB the length claims, 2-4 s a frame, before failing)."""
    good = _png(rgb)
    idat = good.index(b"IDAT") - 4
    return good[:idat] + (0x80000000).to_bytes(4, "big") + good[idat + 4 : idat + 18]


def _compressed_log(path: Path, encoding: str, damaged: set[int]) -> tuple[Path, set[bytes]]:
    """A PNG camera at 10 Hz with its LiDAR; the frames in `damaged` are `_lying_png`s. The
    damaged images' bytes come back too."""
    bad = set()
    with SensorLogWriter(path, encoding, chunk_size=SMALL_CHUNKS) as w:  # type: ignore[arg-type]
        _static_tf(w)
        w.write_calibration("/camera/front/camera_info", calibration(), 0, 0)
        for i in range(FRAMES):
            t = 1_000 * MS + i * 100 * MS
            w.write_scan(LidarScan(LIDAR, "lidar_top", t, t, wall_points(seed=i)))
            rgb = np.full((H, W, 3), 20 * i, np.uint8)
            rgb[10:30, 20:30] = 255
            data = _lying_png(rgb) if i in damaged else _png(rgb)
            if i in damaged:
                bad.add(data)
            w.write_compressed_image(CAMERA, "camera_front", t + MS, t + MS, "png", data)
    return path, bad


@pytest.mark.parametrize("encoding", ["foxglove", "ros2"])
def test_pngs_whose_idat_claims_gigabytes_are_undecodable_and_never_reach_opencv(
    tmp_path: Path, blob_detector: BlobDetector, imdecode_calls: list[bytes], encoding: str
) -> None:
    """Two frames of six are PNG bombs (51 bytes, an IDAT claiming 2 GiB). They are counted
    and warned about (exit 3), the other frames are processed; OpenCV is never handed them."""
    src, bad = _compressed_log(tmp_path / "in.mcap", encoding, damaged={1, 4})
    o = run(src, detector="blobs")
    assert o.code == 3, o.stderr
    assert f"2 on {CAMERA}" in o.line and str(src) in o.line
    assert "PNG chunk IDAT at byte 33 claims 2147483648 bytes" in o.line, o.line
    assert o.topics()[f"{CAMERA}/pedestrians/detections"] == FRAMES - 2
    assert o.topics()[CAMERA] == FRAMES, "the damaged messages are still copied"
    assert imdecode_calls and not bad & set(imdecode_calls)


@pytest.mark.parametrize("encoding", ["foxglove", "ros2"])
def test_every_png_claiming_gigabytes_is_unusable_input(
    tmp_path: Path, blob_detector: BlobDetector, imdecode_calls: list[bytes], encoding: str
) -> None:
    """No frame decodable: exit 2, one line saying why, no OUT; OpenCV never called."""
    src, _ = _compressed_log(tmp_path / "in.mcap", encoding, damaged=set(range(FRAMES)))
    o = run(src, detector="blobs")
    assert o.code == 2, o.stderr
    assert CAMERA in o.line and str(src) in o.line
    assert "PNG chunk IDAT at byte 33 claims 2147483648 bytes" in o.line, o.line
    assert not o.out.exists()
    assert imdecode_calls == []


# --- calibration and transforms ------------------------------------------------------------------


def test_a_camera_without_calibration_depth_only(tmp_path: Path) -> None:
    src = good_log(tmp_path / "in.mcap", with_calibration=False)
    o = run(src)
    assert o.code == 2 and str(src) in o.line
    assert CAMERA in o.line and "calibration" in o.line and "CameraInfo" in o.line


def test_a_camera_without_calibration_with_a_detector(
    tmp_path: Path, blob_detector: BlobDetector
) -> None:
    src = good_log(tmp_path / "in.mcap", with_calibration=False, blob=(20, 10, 30, 30))
    o = run(src, detector="blobs")
    assert o.code == 0, o.stderr
    assert CAMERA in o.stderr and "calibration" in o.stderr, "a warning says why no depth"
    topics = o.topics()
    assert topics[f"{CAMERA}/pedestrians/detections"] == FRAMES
    assert topics[DEPTH] == 0


def test_every_calibration_undecodable(tmp_path: Path) -> None:
    """The calibration topic is there but none of its messages decodes: nothing can be
    projected (exit 2), and the line says why."""

    def garbage(topic: str, i: int, data: bytes) -> bytes:
        return b"\xff\xfe not a calibration" if topic.endswith("camera_info") else data

    src = rewrite(good_log(tmp_path / "good.mcap"), tmp_path / "in.mcap", edit=garbage)
    o = run(src)
    assert o.code == 2, o.stderr
    assert str(src) in o.line and "no calibration message" in o.line
    assert "1 on /camera/front/camera_info" in o.line and "undecodable" in o.line


def test_every_calibration_undecodable_with_a_detector(
    tmp_path: Path, blob_detector: BlobDetector
) -> None:
    """The same log with a detector: every frame is detected on the camera alone (a warning
    says why there is no depth), and the undecodable calibration makes it exit 3."""

    def garbage(topic: str, i: int, data: bytes) -> bytes:
        return b"\xff\xfe not a calibration" if topic.endswith("camera_info") else data

    good = good_log(tmp_path / "good.mcap", blob=(20, 10, 30, 30))
    src = rewrite(good, tmp_path / "in.mcap", edit=garbage)
    o = run(src, detector="blobs")
    assert o.code == 3, o.stderr
    assert "no calibration message" in o.stderr and "camera alone" in o.stderr
    assert "1 on /camera/front/camera_info" in o.line and "undecodable" in o.line
    topics = o.topics()
    assert topics[f"{CAMERA}/pedestrians/detections"] == FRAMES
    assert topics[DEPTH] == 0


def test_a_lidar_without_a_transform_depth_only(tmp_path: Path) -> None:
    src = good_log(tmp_path / "in.mcap", with_transforms=False)
    o = run(src)
    assert o.code == 2, o.stderr
    assert str(src) in o.line and "lidar_top" in o.line and "camera_front" in o.line
    assert "/tf_static" in o.line and CAMERA in o.line


def test_a_lidar_without_a_transform_with_a_detector(
    tmp_path: Path, blob_detector: BlobDetector
) -> None:
    src = good_log(tmp_path / "in.mcap", with_transforms=False, blob=(20, 10, 30, 30))
    o = run(src, detector="blobs")
    assert o.code == 0, o.stderr
    assert "lidar_top" in o.stderr and "/tf_static" in o.stderr, "a warning says why no depth"
    topics = o.topics()
    assert topics[f"{CAMERA}/pedestrians/detections"] == FRAMES
    assert topics[DEPTH] == 0


# --- scans ---------------------------------------------------------------------------------------


def _static_tf(w: SensorLogWriter) -> None:
    from mcaptools.types import Transform
    from tests.support.logs import OPTICAL

    w.write_transforms(
        "/tf_static",
        [
            Transform(
                "base_link", "lidar_top", 0, np.array([0.0, 0, 1.8]), np.array([0.0, 0, 0, 1]), True
            ),
            Transform("base_link", "camera_front", 0, np.array([0.0, 0, 1.8]), OPTICAL, True),
        ],
        0,
    )


def _scan_log(path: Path, scans: list[np.ndarray]) -> Path:
    with SensorLogWriter(path, "foxglove", chunk_size=SMALL_CHUNKS) as w:
        _static_tf(w)
        w.write_calibration("/camera/front/camera_info", calibration(), 0, 0)
        for i, points in enumerate(scans):
            t = 1_000 * MS + i * 100 * MS
            w.write_scan(LidarScan(LIDAR, "lidar_top", t, t, points.astype(np.float32)))
            rgb = np.zeros((H, W, 3), np.uint8)
            w.write_image(CameraFrame(CAMERA, "camera_front", t + MS, t + MS, rgb))
    return path


def _depth_images(path: Path) -> list[np.ndarray]:
    out = []
    with path.open("rb") as f:
        for _, _, m in make_reader(f).iter_messages(topics=[DEPTH]):
            msg = PbRawImage()
            msg.ParseFromString(m.data)
            out.append(np.frombuffer(msg.data, np.float32).reshape(msg.height, msg.width))
    return out


@pytest.mark.filterwarnings("error::RuntimeWarning")  # no overflow, not even a warning
@pytest.mark.parametrize("first", ["empty", "huge"])
def test_scans_with_no_points_or_nan_and_inf(tmp_path: Path, first: str) -> None:
    """Empty scans (first and later) give empty depth images; NaN and inf points are left out,
    and so are points too far to matter (3e38 m, the largest float32: found by a bit flip)."""
    wall = wall_points()
    bad = wall.copy()
    bad[::3, 0] = np.nan
    bad[1::3, 1] = np.inf
    bad[2::7, 2] = -np.inf
    all_nan = np.full((100, 3), np.nan)
    empty = np.zeros((0, 3))
    huge = np.full((50, 3), 3e38)
    huge[::2] *= -1
    opening = empty if first == "empty" else huge
    src = _scan_log(tmp_path / "in.mcap", [opening, wall, bad, all_nan, empty, wall])
    o = run(src)
    assert o.code == 0, o.stderr
    images = _depth_images(o.out)
    assert len(images) == 6
    assert all(np.isfinite(im).all() for im in images)
    assert [bool((im > 0).any()) for im in images] == [False, True, True, False, False, True]
    assert o.topics()[f"{LIDAR}/range_image"] == 6


# --- output --------------------------------------------------------------------------------------


def test_an_unwritable_output_folder(tmp_path: Path) -> None:
    src = good_log(tmp_path / "in.mcap")
    o = run(src, out=Path("/sys/out.mcap"))  # sysfs: nobody may create files there, not even root
    assert o.code == 2 and "/sys" in o.line and "writable" in o.line
    assert not Path("/sys/out.mcap").exists()
    missing = tmp_path / "no" / "such" / "out.mcap"
    o = run(src, out=missing)
    assert o.code == 2 and "does not exist" in o.line


ROOT_POWERS = {"CAP_CHOWN": 0, "CAP_DAC_OVERRIDE": 1, "CAP_FOWNER": 3}
"""The capabilities (linux/capability.h) that let root write in, chown or chmod a folder that
is not its own whatever its mode says."""
PR_CAPBSET_DROP = 24
"""prctl option (linux/prctl.h): remove a capability from the bounding set, so that programs
this process runs never have it."""
NOBODY = 65534
"""The unprivileged user and group of most Linux systems."""


def _without_root_powers() -> None:
    """In the child before exec: drop ROOT_POWERS from the bounding set. Root's program then
    starts without them, and the kernel checks a folder's mode for it as for anyone."""
    libc = ctypes.CDLL(None, use_errno=True)
    for name, cap in ROOT_POWERS.items():
        if libc.prctl(PR_CAPBSET_DROP, cap, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), f"prctl(PR_CAPBSET_DROP, {name})")


def test_a_read_only_output_folder(tmp_path: Path) -> None:
    """A folder the run may not write in: exit 2 naming it, no OUT, nothing left in it. Run
    by root too (CI): in a folder of another user (nobody), mode 0555, by a ped-annotate that
    starts without the capabilities that would override that."""
    src = good_log(tmp_path / "in.mcap")
    folder = tmp_path / "ro"
    folder.mkdir()
    root = os.geteuid() == 0
    if root:
        os.chown(folder, NOBODY, NOBODY)
    folder.chmod(0o555)
    preexec = _without_root_powers if root else None
    try:
        probe = subprocess.run(
            [sys.executable, "-c", f"open({str(folder / 'probe')!r}, 'wb')"],
            capture_output=True,
            text=True,
            check=False,
            preexec_fn=preexec,
        )
        assert probe.returncode != 0 and "PermissionError" in probe.stderr, "really unwritable"
        out = folder / "out.mcap"
        p = _shell([str(src), str(out)], preexec)
        o = Outcome(p.returncode, p.stdout, p.stderr, out)
        check_common(o, src, sha256(src))
        assert o.code == 2 and str(folder) in o.line and "writable" in o.line, o.stderr
        assert list(folder.iterdir()) == [], "nothing left in the folder"
    finally:
        folder.chmod(0o755)


class FullDisk(io.RawIOBase):
    """A file whose writes fail with ENOSPC once `room` bytes are written."""

    def __init__(self, real: Any, room: int) -> None:
        self.real, self.room = real, room

    def writable(self) -> bool:
        return True

    def write(self, data: Any) -> int:
        size = len(memoryview(data).cast("B"))
        if size > self.room:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.room -= size
        return int(self.real.write(data))

    def tell(self) -> int:
        return int(self.real.tell())

    def close(self) -> None:
        self.real.close()
        super().close()


def test_a_full_disk_leaves_no_output(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    src = good_log(tmp_path / "in.mcap")
    real_open = pathlib.Path.open

    def open_(self: Path, mode: str = "r", *args: Any, **kwargs: Any) -> Any:
        f = real_open(self, mode, *args, **kwargs)
        if self.name.endswith(".partial") and "w" in mode:
            return FullDisk(f, room=50_000)
        return f

    monkeypatch.setattr(pathlib.Path, "open", open_)
    o = run(src)
    assert o.code == 2, o.stderr
    assert "No space left on device" in o.line and "out.mcap" in o.line


def test_info_says_what_is_damaged(tmp_path: Path) -> None:
    """`mcaptools info` on a damaged log says what is damaged (and still exits 0)."""
    from mcaptools.cli import app

    src = rewrite(good_log(tmp_path / "good.mcap"), tmp_path / "in.mcap")
    damaged = [s for s in layout(src) if s.kind == "Chunk" and s.images][2]
    flip(src, damaged.payload[0] + 1, bit=3)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(src.read_bytes()[:50])
    for path, words in ((src, "1 damaged chunk skipped"), (cut, "unreadable after byte")):
        before = sha256(path)
        result = runner.invoke(app, ["info", str(path)])
        assert result.exit_code == 0 and "Traceback" not in result.output
        damage = [line for line in result.stdout.splitlines() if line.startswith("damaged: ")]
        assert len(damage) == 1 and words in damage[0], result.stdout
        assert sha256(path) == before


# --- in a subprocess: what a user's shell sees ---------------------------------------------------


def _shell(
    args: list[str], preexec: Callable[[], None] | None = None
) -> subprocess.CompletedProcess[str]:
    bindir = Path(sys.executable).parent
    return subprocess.run(
        [str(bindir / "ped-annotate"), *args, "--detector", "none", "--quiet"],
        capture_output=True,
        text=True,
        check=False,
        preexec_fn=preexec,
    )


def _no_big_files() -> None:
    """A file size limit (64 kB) as a quota: writes past it fail with EFBIG."""
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (64_000, 64_000))


def test_in_a_subprocess(tmp_path: Path) -> None:
    good = good_log(tmp_path / "good.mcap")
    truncated = tmp_path / "cut.mcap"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    flipped = rewrite(good, tmp_path / "flipped.mcap", chunked=False)
    flip(flipped, _image_data(flipped, 1)[0], bit=2)
    cases: list[tuple[Path, Path, int, Callable[[], None] | None]] = [
        (good, tmp_path / "good.out.mcap", 0, None),
        (truncated, tmp_path / "cut.out.mcap", 3, None),
        (flipped, tmp_path / "flipped.out.mcap", 3, None),
        (tmp_path, tmp_path / "dir.out.mcap", 2, None),
        (good, good, 2, None),
        (good, tmp_path / "quota.out.mcap", 2, _no_big_files),
    ]
    for src, out, code, preexec in cases:
        before = sha256(src) if src.is_file() else None
        p = _shell([str(src), str(out)], preexec)
        o = Outcome(p.returncode, p.stdout, p.stderr, out)
        assert o.code == code, (src.name, p.stderr)
        check_common(o, src, before)
        if preexec is not None:
            assert "File too large" in o.line
