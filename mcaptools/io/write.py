"""MCAP out: a faithful copy of the input plus annotation channels, written atomically.

Every schema and channel of the input is registered up front (in id order, so the output is
deterministic), every input message is copied with its bytes, log_time, publish_time and
sequence, attachments and metadata records are copied, and annotation messages are merged in
log-time order. Merging is bounded: entries are held in a heap only until the pipeline's
watermark (the log time of the oldest frame still being worked on) passes them.

The file is written to a hidden temporary name beside OUT and renamed onto OUT only when
complete, so a failed or interrupted run never leaves a partial OUT.
"""

from __future__ import annotations

import heapq
import json
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

from google.protobuf.message import Message as ProtoMessage
from mcap.writer import CompressionType, IndexType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

from mcaptools import __version__
from mcaptools.errors import OutputError
from mcaptools.io.read import LogSurvey, RawAttachment, RawMessage, RawMetadata, StreamItem

CHUNK_SIZE = 1 << 20
LIBRARY = f"mcaptools {__version__}"
METADATA_NAME = "ped-annotate"

# Heap order within one log time: input messages first, then annotations, in arrival order.
_INPUT, _ANNOTATION = 0, 1


@dataclass(order=True)
class _Entry:
    log_time_ns: int
    klass: int
    order: int
    channel_id: int = field(compare=False)
    publish_time_ns: int = field(compare=False)
    sequence: int = field(compare=False)
    data: bytes = field(compare=False)


@dataclass(frozen=True)
class RunInfo:
    """What the `ped-annotate` metadata record of the output says."""

    input_path: Path
    input_size: int
    config: dict[str, Any]

    def record(self) -> dict[str, str]:
        return {
            "version": __version__,
            "input": self.input_path.name,
            "input_size": str(self.input_size),
            "config": json.dumps(self.config, sort_keys=True),
        }


class AnnotatedWriter:
    """Writes OUT: the copy (unless `only_annotations`) and the annotation channels."""

    def __init__(
        self, stream: BinaryIO, survey: LogSurvey, run: RunInfo, *, only_annotations: bool = False
    ) -> None:
        self._only_annotations = only_annotations
        self._writer = Writer(
            stream,
            chunk_size=CHUNK_SIZE,
            compression=CompressionType.ZSTD,
            index_types=IndexType.ALL,
        )
        self._writer.start(profile="" if only_annotations else survey.profile, library=LIBRARY)
        self._schema_ids: dict[int, int] = {0: 0}
        self._channel_ids: dict[int, int] = {}
        self._annotation_schemas: dict[str, int] = {}
        self._topics: dict[str, int] = {}
        self._heap: list[_Entry] = []
        self._order = 0
        self._seq: dict[int, int] = {}
        if not only_annotations:
            for schema in survey.schemas:
                self._schema_ids[schema.id] = self._writer.register_schema(
                    schema.name, schema.encoding, schema.data
                )
            for channel in survey.channels:
                self._channel_ids[channel.id] = self._register_input_channel(
                    channel.topic, channel.message_encoding, channel.schema_id, channel.metadata
                )
        self._writer.add_metadata(METADATA_NAME, run.record())

    def _register_input_channel(
        self, topic: str, encoding: str, schema_id: int, metadata: dict[str, str]
    ) -> int:
        return self._writer.register_channel(
            topic, encoding, self._schema_ids.get(schema_id, 0), dict(metadata)
        )

    # --- annotation channels ---------------------------------------------------------------

    def add_channel(self, topic: str, message_class: type[ProtoMessage]) -> None:
        """Registers an annotation channel (protobuf) once; call in a fixed order."""
        if topic in self._topics:
            return
        name = message_class.DESCRIPTOR.full_name
        if name not in self._annotation_schemas:
            fds = build_file_descriptor_set(message_class=message_class)
            self._annotation_schemas[name] = self._writer.register_schema(
                name=name, encoding="protobuf", data=fds.SerializeToString()
            )
        self._topics[topic] = self._writer.register_channel(
            topic, "protobuf", self._annotation_schemas[name], {}
        )

    def annotate(self, topic: str, log_time_ns: int, message: ProtoMessage) -> None:
        """Queues an annotation message at `log_time_ns` (the log time of what it annotates)."""
        channel_id = self._topics[topic]
        sequence = self._seq.get(channel_id, 0)
        self._seq[channel_id] = sequence + 1
        self._push(
            _ANNOTATION,
            channel_id,
            log_time_ns,
            log_time_ns,
            sequence,
            message.SerializeToString(deterministic=True),
        )

    # --- the copy ---------------------------------------------------------------------------

    def copy(self, item: StreamItem) -> None:
        """Copies one input record (a no-op for messages with `only_annotations`)."""
        if self._only_annotations:
            return
        if isinstance(item, RawMessage):
            channel_id = self._channel_ids.get(item.channel_id)
            if channel_id is None:
                raise OutputError(f"message on unknown channel {item.channel_id}")
            self._push(
                _INPUT, channel_id, item.log_time_ns, item.publish_time_ns, item.sequence, item.data
            )
        elif isinstance(item, RawAttachment):
            self._writer.add_attachment(
                item.create_time_ns, item.log_time_ns, item.name, item.media_type, item.data
            )
        elif isinstance(item, RawMetadata):
            self._writer.add_metadata(item.name, item.metadata)

    def add_input_channel(
        self, channel_id: int, topic: str, encoding: str, schema_id: int, metadata: dict[str, str]
    ) -> None:
        """A channel first seen while streaming (an unindexed file whose survey stopped early)."""
        if not self._only_annotations and channel_id not in self._channel_ids:
            self._channel_ids[channel_id] = self._register_input_channel(
                topic, encoding, schema_id, metadata
            )

    def _push(
        self,
        klass: int,
        channel_id: int,
        log_time_ns: int,
        publish_time_ns: int,
        sequence: int,
        data: bytes,
    ) -> None:
        heapq.heappush(
            self._heap,
            _Entry(log_time_ns, klass, self._order, channel_id, publish_time_ns, sequence, data),
        )
        self._order += 1

    def flush_before(self, watermark_ns: int | None) -> None:
        """Writes every queued entry that nothing still being worked on can precede.

        `watermark_ns` is the log time of the oldest frame whose annotations are still to come;
        None means none is, and everything queued is written.
        """
        while self._heap and (
            watermark_ns is None
            or (self._heap[0].log_time_ns, self._heap[0].klass) < (watermark_ns, _ANNOTATION)
        ):
            e = heapq.heappop(self._heap)
            self._writer.add_message(
                e.channel_id, e.log_time_ns, e.data, e.publish_time_ns, e.sequence
            )

    @property
    def queued(self) -> int:
        return len(self._heap)

    def finish(self) -> None:
        self.flush_before(None)
        self._writer.finish()  # type: ignore[no-untyped-call]


@contextmanager
def atomic_path(out: Path, inputs: tuple[Path, ...] = ()) -> Iterator[Path]:
    """A temporary path that becomes `out` only if the block completes.

    The temporary file is hidden in OUT's folder (so the final rename is atomic); on any
    error (or KeyboardInterrupt) it is removed and OUT is left as it was.
    """
    out = out.absolute()
    for path in inputs:
        same = out.exists() and path.exists() and os.path.samefile(path, out)
        if same or path.absolute() == out:
            raise OutputError(f"{out}: output is the input; choose another OUT")
    folder = out.parent
    if not folder.is_dir():
        raise OutputError(f"{out}: folder {folder} does not exist; create it first")
    if out.is_dir():
        raise OutputError(f"{out}: is a folder; give a file name for OUT")
    try:
        fd, tmp_name = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".partial", dir=folder)
    except OSError as err:
        raise OutputError(
            f"{out}: cannot write in {folder} ({err.strerror}); choose a writable folder"
        ) from err
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        with tmp.open("rb+") as f:
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, out)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        raise OutputError(
            f"{out}: writing failed ({err.strerror or err}); check free space and permissions"
        ) from err
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


@contextmanager
def atomic_output(out: Path, inputs: tuple[Path, ...] = ()) -> Iterator[BinaryIO]:
    """A binary stream that becomes `out` only if the block completes (see `atomic_path`)."""
    with atomic_path(out, inputs) as tmp, tmp.open("wb") as stream:
        yield stream
