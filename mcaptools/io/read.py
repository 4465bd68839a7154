"""MCAP in: a survey pass (what the log holds), then a stream of every record in log-time order.

The survey reads the summary when the file has one and otherwise makes one linear pass; either
way it decodes only calibrations and transforms, so static transforms and calibrations are known
for the whole log before the first frame is processed. The streaming pass reads the file
linearly (chunk by chunk, never the whole file) and puts messages back into log-time order
within a bounded window. In an indexed file the chunk index bounds the log time of everything
still to be read, so messages leave the window as soon as nothing later can precede them: an
ordered log is held about one chunk deep instead of a whole window (2 s of sensor data).
"""

from __future__ import annotations

import contextlib
import heapq
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import BinaryIO

from mcap.data_stream import ReadDataStream
from mcap.exceptions import (
    EndOfFile,
    McapError,
    UnsupportedCompressionError,
)
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Message,
    MessageIndex,
    Metadata,
    Schema,
    Statistics,
)
from mcap.stream_reader import StreamReader

from mcaptools import interrupt
from mcaptools.errors import DecodeError, InputError
from mcaptools.io.bounded import bounded
from mcaptools.io.breaks import MCAP_MAGIC, Break, diagnose, first_line
from mcaptools.io.decode import Decoded, Decoder, decoder_for, native
from mcaptools.names import TF_STATIC_TOPIC
from mcaptools.types import (
    CameraCalibration,
    ImageHeader,
    Transform,
)
from mcaptools.units import NS_PER_S

STATIC_TRANSFORM_TOPICS = frozenset({TF_STATIC_TOPIC})

# What a broken file can raise from inside the mcap library (truncation, bad lengths, bad CRCs;
# found by tests/test_fuzz.py): a record cut short (struct.error), a length too large to
# allocate or index (MemoryError, OverflowError), a chunk index naming a channel the summary
# lacks (LookupError), a corrupt lz4 chunk (lz4.frame raises RuntimeError).
READ_ERRORS: tuple[type[BaseException], ...] = (
    McapError, EOFError, ValueError, OSError, struct.error, MemoryError, OverflowError,
    LookupError, RuntimeError,
)  # fmt: skip
try:  # zstandard raises its own error on a corrupt chunk
    import zstandard

    READ_ERRORS = (*READ_ERRORS, zstandard.ZstdError)
except ImportError:  # pragma: no cover - zstandard is a dependency
    pass


@dataclass(frozen=True)
class ReorderConfig:
    """Bounds of the window that puts an unordered input back into log-time order.

    A message is released once a message `window_ns` newer has been read, or once
    `max_messages` or `max_bytes` of message data are held; inputs disordered by more than
    that stay disordered. In an indexed file it is also released once no chunk still to be
    read starts before it.
    """

    window_ns: int = 2_000_000_000
    max_messages: int = 4096
    max_bytes: int = 512 << 20
    """Message data held at most (2 s of four raw 1080p cameras at 30 Hz would be 1.5 GB)."""


@dataclass(frozen=True)
class RawMessage:
    """One input message, as it is in the file."""

    channel_id: int
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes


@dataclass(frozen=True)
class RawAttachment:
    log_time_ns: int
    create_time_ns: int
    name: str
    media_type: str
    data: bytes


@dataclass(frozen=True)
class RawMetadata:
    name: str
    metadata: dict[str, str]


StreamItem = RawMessage | RawAttachment | RawMetadata


@dataclass(frozen=True)
class SchemaInfo:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class ChannelInfo:
    id: int
    topic: str
    message_encoding: str
    schema_id: int
    metadata: dict[str, str]
    kind: str | None
    """What the decoders make of it: image, scan, calibration, transforms, boxes, or None."""


@dataclass
class LogSurvey:
    """What a log holds, known before its messages are processed."""

    path: Path
    size_bytes: int
    profile: str
    indexed: bool
    schemas: list[SchemaInfo] = field(default_factory=list)
    channels: list[ChannelInfo] = field(default_factory=list)
    message_counts: dict[int, int] = field(default_factory=dict)
    calibrations: dict[str, CameraCalibration] = field(default_factory=dict)
    """First calibration of each calibration topic."""
    transforms: list[Transform] = field(default_factory=list)
    """Static transforms of the whole log, and the first sighting of every dynamic one."""
    decode_errors: dict[str, int] = field(default_factory=dict)
    attachments: int | None = None
    """Attachments the log holds (its statistics, or counted by a linear survey); None where
    nothing says."""

    def topics_of_kind(self, kind: str) -> list[str]:
        return sorted({c.topic for c in self.channels if c.kind == kind})

    def count(self, topic: str) -> int:
        return sum(self.message_counts.get(c.id, 0) for c in self.channels if c.topic == topic)


def check_mcap(path: Path) -> int:
    """Size of `path`; InputError when it is missing, empty, a folder or not an MCAP."""
    if not path.exists():
        raise InputError(f"{path}: no such file")
    if path.is_dir():
        raise InputError(f"{path}: is a folder; give an .mcap file")
    size = path.stat().st_size
    with path.open("rb") as f:
        start = f.read(SNIFF_BYTES)
    if not start.startswith(MCAP_MAGIC):
        raise InputError(f"{path}: {_not_mcap(start, size)}")
    return size


SNIFF_BYTES = 64
"""Bytes read from the start of a file to say what it is when it is not MCAP."""
TEXT_SHOWN = 40
"""Characters of a text file's first line shown to say which file it is."""
OTHER_FORMATS = (
    (b"#ROSBAG V2.0", "a ROS 1 bag", "convert it to MCAP first (mcap convert IN.bag OUT.mcap)"),
    (
        b"SQLite format 3\x00",
        "an SQLite database (a ROS 2 .db3 bag?)",
        "convert it to MCAP first (mcap convert IN.db3 OUT.mcap)",
    ),
    (b"\x89PNG\r\n\x1a\n", "a PNG image", ""),
    (b"\xff\xd8\xff", "a JPEG image", ""),
)
"""(magic, what a file starting with it is, what to do) for the files most often given instead
of an MCAP log."""


def _not_mcap(start: bytes, size: int) -> str:
    """Why a file that starts with `start` (and is `size` bytes long) is no MCAP, and what to
    do."""
    give = "give a drive log recorded as MCAP"
    if size == 0:
        return f"empty (0 bytes); {give}"
    if len(start) < len(MCAP_MAGIC) and MCAP_MAGIC.startswith(start):
        return (
            f"cut short inside the MCAP magic ({size} of its {len(MCAP_MAGIC)} bytes); check "
            "that the copy is complete, or copy it again from its source"
        )
    for magic, what, todo in OTHER_FORMATS:
        if start.startswith(magic):
            return f"not an MCAP file: it is {what}; {todo or give}"
    if _is_text(start):
        lines = start.decode("utf-8", errors="replace").strip().splitlines()
        first = lines[0][:TEXT_SHOWN] if lines else ""
        shown = f" (it starts {first!r})" if first else ""
        return f"not an MCAP file: it is text{shown}; {give}"
    return f"not an MCAP file: it does not start with the MCAP magic; {give}"


def _is_text(start: bytes) -> bool:
    """Whether a file's first bytes read as UTF-8 text (no control bytes but whitespace)."""
    try:
        text = start.decode("utf-8")
    except UnicodeDecodeError:
        text = start[:-3].decode("utf-8", errors="replace")  # a character cut at the end
        if "\ufffd" in text:
            return False
    return all(c.isprintable() or c in "\t\r\n" for c in text)


class LogReader:
    """Reads one MCAP file: `survey()` once, then `stream()` and `decode()`."""

    def __init__(self, path: Path, reorder: ReorderConfig | None = None) -> None:
        self.path = path
        self.reorder = reorder or ReorderConfig()
        self.size_bytes = check_mcap(path)
        self._decoders: dict[int, Decoder | None] = {}
        self._channels: dict[int, ChannelInfo] = {}
        self._schemas: dict[int, SchemaInfo] = {}
        self._chunk_floors: dict[int, int] | None = None
        self._chunk_starts: list[int] = []
        """Offsets of the chunks the index knows, ascending: where to go on past damage."""
        """End offset of each indexed chunk -> the earliest log time in it or any later one."""
        self.stop: Break | None = None
        """Where and why the streaming pass stopped early (a broken file), or None."""
        self.decode_errors: dict[str, int] = {}
        self.decode_reasons: dict[str, str] = {}
        """The first decode error of each topic (both passes)."""
        self.decoder_said: dict[str, native.Said] = {}
        """Per topic, what the image decoder's C libraries printed (`io/decode/native.py`):
        the first message's log time and text, and how many messages made them print."""
        self.lost_chunks: list[_ChunkDamage] = []
        """Chunks of the streaming pass that could not be decompressed: skipped."""
        self.crc_failures: list[int] = []
        """Offsets of chunks whose CRC check failed: their records were used as read."""
        self.broken_chunks: list[_ChunkDamage] = []
        """Chunks whose records break off inside: the records before the break were used."""
        self.skipped_spans: list[tuple[int, int, str]] = []
        """(from, to, why): unreadable bytes between records, skipped to the next indexed chunk."""
        self.orphans = 0
        """Messages on a channel the file never defines (its Channel record was lost)."""
        self.survey_damage: list[str] = []
        """What a linear survey could not read (where it stopped, then `damage()`)."""
        self.survey_stop: Break | None = None
        """Where a linear survey stopped early, or None."""
        self.lost_summary: Break | None = None
        """Where the records after the data end (summary, footer, closing magic) break off:
        nothing of the data is lost, only the index. None when the file ends soundly (or
        its summary was read)."""
        self._data_end: int | None = None
        """Where the data end record of the last linear pass ends."""

    @property
    def truncated(self) -> str | None:
        """Why the streaming pass stopped early (a broken file), or None."""
        return str(self.stop) if self.stop is not None else None

    # --- survey ---------------------------------------------------------------------------

    def survey(self) -> LogSurvey:
        """Schemas, channels, counts, calibrations and transforms of the whole log."""
        with self.path.open("rb") as f:
            summary = _read_summary(f)
        if summary is not None:
            return self._survey_indexed(summary)
        survey = self._survey_linear()
        if self.survey_stop is None and self._data_end is not None:
            self.lost_summary = self._check_end(self._data_end)
        return survey

    def _survey_indexed(self, summary: _Summary) -> LogSurvey:
        survey = LogSurvey(self.path, self.size_bytes, summary.profile, indexed=True)
        for schema in sorted(summary.schemas.values(), key=lambda s: s.id):
            self._add_schema(schema)
        for channel in sorted(summary.channels.values(), key=lambda c: c.id):
            self._add_channel(channel)
        survey.schemas = list(self._schemas.values())
        survey.channels = list(self._channels.values())
        survey.message_counts = dict(summary.message_counts)
        survey.attachments = summary.attachments
        self._chunk_floors = summary.chunk_floors
        self._chunk_starts = summary.chunk_starts
        # a broken file stops the survey early; the streaming pass reports the damage
        with self.path.open("rb") as f, contextlib.suppress(*READ_ERRORS):
            self._survey_seeking(survey, SeekingReader(bounded(f)))
        survey.decode_errors = dict(self.decode_errors)
        self.decode_errors.clear()
        return survey

    def _survey_seeking(self, survey: LogSurvey, reader: SeekingReader) -> None:
        """Every transform message, and the first calibration of each topic that decodes.

        Only the first calibration: logs that repeat it with every image (KITTI converted)
        would otherwise have every chunk read (and decompressed) twice.
        """
        transforms = sorted({c.topic for c in survey.channels if c.kind == "transforms"})
        if transforms:
            for _, channel, message in reader.iter_messages(topics=transforms):
                self._survey_message(survey, channel.id, message)
        for topic in sorted({c.topic for c in survey.channels if c.kind == "calibration"}):
            for _, channel, message in reader.iter_messages(topics=[topic]):
                self._survey_message(survey, channel.id, message)
                if topic in survey.calibrations:
                    break

    def _survey_linear(self) -> LogSurvey:
        survey = LogSurvey(self.path, self.size_bytes, "", indexed=False, attachments=0)
        counts: dict[int, int] = {}
        with self.path.open("rb") as f:
            # damage ends or skips part of the pass; the streaming pass reports it again
            for record, _ in self._records(f, note=True):
                interrupt.check()  # a linear pass over a big unindexed log takes a while
                if isinstance(record, Header):
                    survey.profile = record.profile
                elif isinstance(record, Schema):
                    self._add_schema(record)
                elif isinstance(record, Channel):
                    self._add_channel(record)
                elif isinstance(record, Message):
                    counts[record.channel_id] = counts.get(record.channel_id, 0) + 1
                    info = self._channels.get(record.channel_id)
                    if info is not None and info.kind in ("calibration", "transforms"):
                        self._survey_message(survey, record.channel_id, record)
                elif isinstance(record, Attachment):
                    survey.attachments = (survey.attachments or 0) + 1
        survey.schemas = list(self._schemas.values())
        survey.channels = list(self._channels.values())
        survey.message_counts = counts
        self.survey_stop = self.stop
        self.survey_damage = ([str(self.stop)] if self.stop else []) + self.damage()
        self.stop, self.lost_chunks, self.crc_failures, self.broken_chunks = None, [], [], []
        self.skipped_spans = []
        survey.decode_errors = dict(self.decode_errors)
        self.decode_errors.clear()
        return survey

    def _survey_message(self, survey: LogSurvey, channel_id: int, message: Message) -> None:
        info = self._channels[channel_id]
        raw = RawMessage(
            channel_id,
            message.log_time,
            message.publish_time,
            message.sequence,
            bytes(message.data),
        )
        decoded = self.decode(raw)
        if isinstance(decoded, CameraCalibration):
            survey.calibrations.setdefault(info.topic, decoded)
        elif isinstance(decoded, list):
            static = info.topic in STATIC_TRANSFORM_TOPICS
            known = {(t.parent_frame, t.child_frame) for t in survey.transforms}
            for t in decoded:
                edge = (t.parent_frame, t.child_frame)
                if edge not in known:
                    survey.transforms.append(_with_static(t, static))
                    known.add(edge)
                elif static:  # a log that repeats /tf_static: the latest, not one more
                    at = next(
                        i
                        for i, old in enumerate(survey.transforms)
                        if (old.parent_frame, old.child_frame) == edge
                    )
                    survey.transforms[at] = _with_static(t, static)

    def _add_schema(self, schema: Schema) -> None:
        if schema.id not in self._schemas:
            self._schemas[schema.id] = SchemaInfo(
                schema.id, schema.name, schema.encoding, bytes(schema.data)
            )

    def _add_channel(self, channel: Channel) -> None:
        if channel.id in self._channels:
            return
        schema = self._schemas.get(channel.schema_id)
        decoder = None
        if schema is not None:
            decoder = decoder_for(
                channel.message_encoding, schema.name, schema.encoding, schema.data
            )
        self._decoders[channel.id] = decoder
        self._channels[channel.id] = ChannelInfo(
            channel.id,
            channel.topic,
            channel.message_encoding,
            channel.schema_id,
            dict(channel.metadata),
            decoder.kind if decoder else None,
        )

    # --- streaming --------------------------------------------------------------------------

    def stream(self) -> Iterator[StreamItem]:
        """Every message, attachment and metadata record of the data section.

        Messages come in log-time order (within the reorder window); ties keep file order.
        A broken file ends the stream early and sets `truncated` to the reason.
        """
        held: list[tuple[int, int, RawMessage]] = []
        counter = 0
        newest = 0
        held_bytes = 0
        for item, floor_ns in self._linear():
            if not isinstance(item, RawMessage):
                yield item
                continue
            heapq.heappush(held, (item.log_time_ns, counter, item))
            counter += 1
            held_bytes += len(item.data)
            newest = max(newest, item.log_time_ns)
            while held and (
                held[0][0] <= newest - self.reorder.window_ns
                or len(held) > self.reorder.max_messages
                or held_bytes > self.reorder.max_bytes
                or (floor_ns is not None and held[0][0] <= floor_ns)
            ):
                released = heapq.heappop(held)[2]
                held_bytes -= len(released.data)
                yield released
        while held:
            yield heapq.heappop(held)[2]

    def _linear(self) -> Iterator[tuple[StreamItem, int | None]]:
        """Each record with, for messages, the least log time of any message still to be read
        (from the chunk index; None when unknown)."""
        floors = self._chunk_floors
        with self.path.open("rb") as f:
            for record, chunk_end in self._records(f, note=True):
                item = self._item(record)
                floor_ns = None
                if floors is not None and isinstance(item, RawMessage):
                    # the whole chunk this message came from has been read
                    floor_ns = floors.get(chunk_end) if chunk_end is not None else None
                    if floor_ns is None:  # a message the index does not know: stop trusting it
                        floors = None
                if item is not None:
                    yield item, floor_ns

    def _records(self, f: BinaryIO, note: bool) -> Iterator[tuple[object, int | None]]:
        """Each record up to the data end, those of chunks broken out, with the end offset of
        the chunk a record came from (None outside chunks).

        A chunk that cannot be decompressed is skipped, one that fails its CRC check is used
        as read, one whose records break off inside gives those before the break; a file
        broken outside chunks goes on at the next chunk its index knows, or ends there (it is
        cut short, or has no index). With `note` each is recorded for `damage()`.
        """
        skipped: _ChunkDamage | None = None  # its message index (if any) says what it held
        records = self._reader(f, at_start=True)
        while True:
            start = max(f.tell(), len(MCAP_MAGIC))  # the first record follows the magic
            try:
                record = next(records)
            except StopIteration:
                return
            except READ_ERRORS as err:
                where = diagnose(f, start, self.size_bytes, self._channels, err) if note else None
                # the index knows where the next chunk is (inside the file: a damaged index
                # can point anywhere, past 2^63 too, where seek fails): go on there
                resume = next((c for c in self._chunk_starts if start < c < self.size_bytes), None)
                if resume is not None:
                    if where is not None:
                        self.skipped_spans.append((where.offset, resume, where.why))
                    f.seek(resume)
                    records = self._reader(f, at_start=False)
                    continue
                if where is not None:
                    self.stop = where
                return
            if isinstance(record, Chunk):
                end = f.tell()
                lost = len(self.lost_chunks)
                for inner in self._chunk_records(record, start, note):
                    yield inner, end
                skipped = self.lost_chunks[-1] if len(self.lost_chunks) > lost else None
            elif isinstance(record, MessageIndex):  # the index of the chunk just read
                if skipped is not None:
                    skipped.messages[record.channel_id] = len(record.records)
            else:
                skipped = None
                yield record, None
            if isinstance(record, (DataEnd, Footer)):
                if note:
                    self._data_end = f.tell()
                return

    def _check_end(self, data_end: int) -> Break | None:
        """Where the records after the data end (ending at `data_end`) break off, or None
        when the file goes on to its footer and closing magic, as an MCAP file must."""
        with self.path.open("rb") as f:
            f.seek(data_end)
            records = StreamReader(
                bounded(f), skip_magic=True, record_size_limit=self.size_bytes
            ).records
            footer = False
            while True:
                start = f.tell()
                try:
                    footer = isinstance(next(records), Footer)
                except StopIteration:
                    return None
                except READ_ERRORS as err:
                    if not footer:
                        return diagnose(f, start, self.size_bytes, self._channels, err)
                    f.seek(start)  # only the closing magic was left to read
                    if MCAP_MAGIC.startswith(f.read(len(MCAP_MAGIC))):
                        return Break(start, self.size_bytes, True, "cut short in its closing magic")
                    return Break(
                        start, self.size_bytes, False, "damaged: no MCAP magic after its footer"
                    )

    def _reader(self, f: BinaryIO, at_start: bool) -> Iterator[McapRecord]:
        """The records of `f` from where it is (the start of the file, or of a record)."""
        return StreamReader(
            bounded(f),
            skip_magic=not at_start,
            emit_chunks=True,
            record_size_limit=self.size_bytes,
        ).records

    def _chunk_records(self, chunk: Chunk, offset: int, note: bool) -> list[object]:
        """The schema, channel and message records of a chunk, as far as they can be read."""
        try:
            data = _decompress(chunk)
        except READ_ERRORS as err:
            if note:
                self.lost_chunks.append(_ChunkDamage.of(chunk, offset, first_line(err)))
            return []
        if note and chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
            self.crc_failures.append(offset)
        records: list[object] = []
        stream = ReadDataStream(BytesIO(data))
        try:
            while stream.count < len(data):
                opcode = stream.read1()
                length = stream.read8()
                if opcode == Opcode.MESSAGE:
                    records.append(Message.read(stream, length))
                elif opcode == Opcode.CHANNEL:
                    records.append(Channel.read(stream))
                elif opcode == Opcode.SCHEMA:
                    records.append(Schema.read(stream))
                else:
                    stream.read(length)
        except READ_ERRORS as err:
            if note:
                why = f"after {len(records)} records: {_why_in_chunk(err)}"
                self.broken_chunks.append(_ChunkDamage.of(chunk, offset, why))
        return records

    def damage(self) -> list[str]:
        """What of the file the streaming pass could not read (besides `truncated` and
        undecodable messages), a phrase each; empty for a sound file."""
        notes = []
        if self.lost_chunks:
            counts: dict[str, int] = {}
            for chunk in self.lost_chunks:
                for channel_id, n in chunk.messages.items():
                    info = self._channels.get(channel_id)
                    topic = info.topic if info else f"channel {channel_id}"
                    counts[topic] = counts.get(topic, 0) + n
            held = ", ".join(f"{n} on {t}" for t, n in sorted(counts.items()))
            held = f"{_plural(sum(counts.values()), 'message')} lost: {held}; " if held else ""
            notes.append(
                f"{_plural(len(self.lost_chunks), 'damaged chunk')} skipped ({held}the first "
                f"{self.lost_chunks[0]})"
            )
        if self.skipped_spans:
            start, end, why = self.skipped_spans[0]
            notes.append(
                f"unreadable bytes skipped to the next chunk the index knows, "
                f"{len(self.skipped_spans)}x (the first {start}-{end}: {why})"
            )
        if self.crc_failures:
            notes.append(
                f"{_plural(len(self.crc_failures), 'chunk')} failed the CRC check (the first at "
                f"byte {self.crc_failures[0]}); their messages were used as read"
            )
        if self.broken_chunks:
            first = self.broken_chunks[0]
            notes.append(
                f"{_plural(len(self.broken_chunks), 'chunk')} broken inside (the first {first}); "
                "the records before each break were used"
            )
        if self.orphans:
            notes.append(
                f"{_plural(self.orphans, 'message')} on channels the file never defines skipped"
            )
        return notes

    def _item(self, record: object) -> StreamItem | None:
        if isinstance(record, Message):
            if record.channel_id not in self._channels:
                self.orphans += 1  # its Channel record was in a chunk that was lost
                return None
            return RawMessage(
                record.channel_id,
                record.log_time,
                record.publish_time,
                record.sequence,
                bytes(record.data),
            )
        if isinstance(record, Schema):
            self._add_schema(record)
        elif isinstance(record, Channel):
            self._add_channel(record)
        elif isinstance(record, Attachment):
            return RawAttachment(
                record.log_time,
                record.create_time,
                record.name,
                record.media_type,
                bytes(record.data),
            )
        elif isinstance(record, Metadata):
            return RawMetadata(record.name, dict(record.metadata))
        return None

    # --- decoding ---------------------------------------------------------------------------

    def channel(self, channel_id: int) -> ChannelInfo | None:
        return self._channels.get(channel_id)

    def decode(self, message: RawMessage) -> Decoded | None:
        """The decoded message, or None (not a kind we read, or undecodable: counted per topic)."""
        decoder = self._decoders.get(message.channel_id)
        if decoder is None:
            return None
        topic = self._channels[message.channel_id].topic
        try:
            return decoder.decode(message.data, topic, message.log_time_ns)
        except DecodeError as err:
            self._undecodable(topic, err)
            return None
        finally:
            text = native.take()
            if text:
                known = self.decoder_said.get(topic)
                if known is None:
                    self.decoder_said[topic] = native.Said(message.log_time_ns, text)
                else:
                    known.count += 1

    def decode_header(self, message: RawMessage) -> ImageHeader | None:
        """An image message's header without its pixels, or None (not an image, or
        undecodable: counted per topic). The pixels are not looked at, so a JPEG/PNG with a
        sound header and a damaged body passes here where `decode` counts it."""
        decoder = self._decoders.get(message.channel_id)
        if decoder is None or decoder.header is None:
            return None
        topic = self._channels[message.channel_id].topic
        try:
            return decoder.header(message.data, topic, message.log_time_ns)
        except DecodeError as err:
            self._undecodable(topic, err)
            return None

    def decode_as(self, message: RawMessage, pixels: bool) -> Decoded | ImageHeader | None:
        """`decode`, but an image as its `decode_header` alone unless `pixels` (for runs that
        never look at pixels: decoding a 1242x375 PNG costs ~10 ms a frame)."""
        decoder = self._decoders.get(message.channel_id)
        if not pixels and decoder is not None and decoder.kind == "image":
            return self.decode_header(message)
        return self.decode(message)

    def _undecodable(self, topic: str, err: DecodeError) -> None:
        self.decode_errors[topic] = self.decode_errors.get(topic, 0) + 1
        self.decode_reasons.setdefault(topic, str(err).removeprefix(f"{topic} at ")[:200])


def decoded(path: Path) -> Iterator[Decoded]:
    """Every message of the log at `path` that decodes, as the pipeline decodes it, in log
    order (for tools and tests that read a log's frames or scenes)."""
    reader = LogReader(path)
    reader.survey()
    for item in reader.stream():
        if isinstance(item, RawMessage):
            message = reader.decode(item)
            if message is not None:
                yield message


def _with_static(t: Transform, static: bool) -> Transform:
    if t.static == static:
        return t
    return Transform(t.parent_frame, t.child_frame, t.stamp_ns, t.translation, t.rotation, static)


def _why_in_chunk(err: BaseException) -> str:
    """Why a chunk's records break off inside it."""
    if isinstance(err, (EndOfFile, EOFError, struct.error)):
        return "a record runs past the end of the chunk's data"
    return first_line(err)


def _plural(n: int, what: str) -> str:
    return f"{n} {what}" if n == 1 else f"{n} {what}s"


@dataclass
class _ChunkDamage:
    offset: int
    start_ns: int
    end_ns: int
    why: str
    messages: dict[int, int] = field(default_factory=dict)
    """Messages per channel id it held, from its message index (empty when not indexed)."""

    @staticmethod
    def of(chunk: Chunk, offset: int, why: str) -> _ChunkDamage:
        return _ChunkDamage(offset, chunk.message_start_time, chunk.message_end_time, why)

    def __str__(self) -> str:
        return (
            f"at byte {self.offset}, log time {self.start_ns / NS_PER_S:.3f}-"
            f"{self.end_ns / NS_PER_S:.3f} s: {self.why}"
        )


def _decompress(chunk: Chunk) -> bytes:
    """A chunk's records; McapError for a compression we cannot read or a size mismatch."""
    if chunk.compression == "zstd":
        import zstandard

        data = zstandard.decompress(chunk.data, max_output_size=chunk.uncompressed_size)
    elif chunk.compression == "lz4":
        import lz4.frame

        data = lz4.frame.decompress(chunk.data)
    elif chunk.compression == "":
        data = chunk.data
    else:
        raise UnsupportedCompressionError(repr(chunk.compression))
    if len(data) != chunk.uncompressed_size:
        raise McapError(
            f"chunk decompresses to {len(data)} bytes, its header says {chunk.uncompressed_size}"
        )
    return bytes(data)


@dataclass
class _Summary:
    profile: str
    schemas: dict[int, Schema]
    channels: dict[int, Channel]
    message_counts: dict[int, int]
    chunk_floors: dict[int, int] | None
    """End offset of each chunk -> the earliest log time in it or any chunk after it."""
    chunk_starts: list[int]
    attachments: int


def _read_summary(f: BinaryIO) -> _Summary | None:
    """The summary of an indexed file with statistics, or None (then a linear survey runs)."""
    try:
        reader = SeekingReader(bounded(f))
        header = reader.get_header()
        summary = reader.get_summary()
    except READ_ERRORS:
        return None
    if summary is None or summary.statistics is None:
        return None
    stats: Statistics = summary.statistics
    if stats.channel_count != len(summary.channels) or stats.schema_count != len(summary.schemas):
        return None
    return _Summary(
        header.profile,
        dict(summary.schemas),
        dict(summary.channels),
        dict(stats.channel_message_counts),
        _chunk_floors(summary.chunk_indexes),
        sorted(c.chunk_start_offset for c in summary.chunk_indexes),
        stats.attachment_count,
    )


def _chunk_floors(chunks: list[ChunkIndex]) -> dict[int, int] | None:
    """End offset of each chunk -> the least message start time of it and every later chunk
    (in file order); None for an unchunked file."""
    if not chunks:
        return None
    floors: dict[int, int] = {}
    earliest: int | None = None
    for chunk in sorted(chunks, key=lambda c: c.chunk_start_offset, reverse=True):
        start = chunk.message_start_time
        earliest = start if earliest is None else min(earliest, start)
        floors[chunk.chunk_start_offset + chunk.chunk_length] = earliest
    return floors
