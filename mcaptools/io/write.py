"""ped-annotate's output: a faithful copy of the input plus the annotation channels.

Every schema and channel of the input is registered up front (in id order, so the output is
deterministic), every input message is copied with its bytes, log_time, publish_time and
sequence, attachments and metadata records are copied, and annotation messages are merged in
log-time order. Merging is bounded: entries are held in a heap only until the pipeline's
watermark (the log time of the oldest frame still being worked on) passes them.

The mcap Writer itself runs in one worker thread, fed in order: its chunk compression, CRCs
and file writes release the GIL, so they overlap the pipeline's own work on a second core (on
a KITTI drive, compressing the copy is most of what a faithful copy costs). The calls reach
the Writer in the same order either way, so the bytes are the same; what waits for the worker
is bounded by `MAX_PENDING_BYTES`, and a failure in it is raised in the caller's thread.

`pipeline.py` writes it onto the temporary file of `io/atomic.py`, renamed onto OUT when complete.
"""

from __future__ import annotations

import heapq
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO

import mcap.writer
import zstandard
from mcap.writer import CompressionType, IndexType, Writer

from mcaptools import __version__
from mcaptools.errors import OutputError
from mcaptools.io.encode.outputs import Schema
from mcaptools.io.read import LogSurvey, RawAttachment, RawMessage, RawMetadata, StreamItem
from mcaptools.io.record import METADATA_NAME, RESULT_NAME, run_record

CHUNK_SIZE = 1 << 20
LIBRARY = f"mcaptools {__version__}"
MAX_PENDING_BYTES = 64 * CHUNK_SIZE
"""Message bytes handed to the writer thread and not yet written, at most (then the caller
waits): enough to keep it compressing while the pipeline works on the next frame, for six
cameras of 1600x900 too (their depth and colour images are 60 MB a frame). At 4 MiB, under
one such image, the pipeline waited for the writer at every image."""

ZSTD_LEVEL = 1
"""The zstd level of every MCAP this package writes (mcap's Writer has no level of its own
and compresses at zstandard's default, 3). Measured on a KITTI drive played 4 times (80
frames of 1242x375 PNG and HDL-64E scans, BENCHMARKS.md): ped-annotate 1.2x faster end to
end (the writer thread shares the second core with the detector), for an output 10% larger
(193.7 MB against 175.6); on a 6-camera nuScenes log 1.03x and 2.7% larger."""


class _ChunkZstd:
    """What mcap's Writer compresses a chunk with (it calls `zstandard.compress` of its own
    module's `zstandard`): zstandard at `ZSTD_LEVEL`. Set when this module is imported, so
    every Writer of the package (this one and `io.sensorlog`'s) uses it."""

    @staticmethod
    def compress(data: bytes) -> bytes:
        out: bytes = zstandard.compress(data, ZSTD_LEVEL)
        return out


mcap.writer.zstandard = _ChunkZstd()  # type: ignore[attr-defined,assignment]

# Heap order within one log time: input messages first, then annotations, in arrival order.
_INPUT, _ANNOTATION = 0, 1

_Entry = tuple[int, int, int, int, int, int, bytes]
"""(log_time_ns, klass, order, channel_id, publish_time_ns, sequence, data): a plain tuple,
compared in C; `order` is unique, so comparisons never reach the data."""


class _Worker:
    """Runs calls one at a time, in submission order, in a single background thread (or
    inline when not `background`). `submit` waits while more than `max_pending_bytes` are
    queued; the first failure in the worker is raised by the next `submit` or `drain`."""

    def __init__(self, background: bool, max_pending_bytes: int = MAX_PENDING_BYTES) -> None:
        self._pool = (
            ThreadPoolExecutor(max_workers=1, thread_name_prefix="mcap-writer")
            if background
            else None
        )
        self._max_pending = max_pending_bytes
        self._pending: deque[tuple[Future[None], int]] = deque()
        self._pending_bytes = 0

    def submit(self, size: int, fn: Callable[..., Any], *args: Any) -> None:
        if self._pool is None:
            fn(*args)
            return
        self._pending.append((self._pool.submit(fn, *args), size))
        self._pending_bytes += size
        while self._pending and (
            self._pending_bytes > self._max_pending or self._pending[0][0].done()
        ):
            self._wait_oldest()

    def drain(self) -> None:
        """Waits for every call submitted so far."""
        while self._pending:
            self._wait_oldest()

    def _wait_oldest(self) -> None:
        future, size = self._pending.popleft()
        self._pending_bytes -= size
        future.result()

    def close(self) -> None:
        """Stops the thread: calls not yet started are dropped (after a failure)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pending.clear()
            self._pending_bytes = 0


@dataclass(frozen=True)
class RunInfo:
    """What the `ped-annotate` metadata record of the output says."""

    input_path: Path
    input_size: int
    config: dict[str, Any]

    def record(self) -> dict[str, str]:
        return run_record(self.input_path, self.input_size, self.config)


def indexes(attachments: bool) -> IndexType:
    """Every index, but no attachment index for a file that will hold no attachment: the mcap
    Writer would record a summary offset for the empty group, which readers such as
    pymcap-cli's doctor report as an error (OUT here; `io/sensorlog.py`'s logs too)."""
    return IndexType.ALL if attachments else IndexType.ALL & ~IndexType.ATTACHMENT


def index_types(survey: LogSurvey, only_annotations: bool) -> IndexType:
    """OUT's indexes: an attachment index only where the copy may hold one (a log whose
    survey cannot say keeps it)."""
    return indexes(not only_annotations and survey.attachments != 0)


class AnnotatedWriter:
    """Writes OUT: the copy (unless `only_annotations`) and the annotation channels.

    A context manager: leaving the block stops the writer thread (`finish` completes OUT).
    `sidecar_profile`: the MCAP profile of an `only_annotations` file (a copy keeps the
    input's). `background=False` runs the mcap Writer in the caller's thread (same bytes,
    slower).
    """

    def __init__(
        self,
        stream: BinaryIO,
        survey: LogSurvey,
        run: RunInfo,
        *,
        only_annotations: bool = False,
        sidecar_profile: str = "",
        background: bool = True,
    ) -> None:
        self._only_annotations = only_annotations
        self._writer = Writer(
            stream,
            chunk_size=CHUNK_SIZE,
            compression=CompressionType.ZSTD,
            index_types=index_types(survey, only_annotations),
        )
        profile = sidecar_profile if only_annotations else survey.profile
        self._writer.start(profile=profile, library=LIBRARY)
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
        self._worker = _Worker(background)

    def __enter__(self) -> AnnotatedWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self._worker.close()

    def _register_input_channel(
        self, topic: str, encoding: str, schema_id: int, metadata: dict[str, str]
    ) -> int:
        return self._writer.register_channel(
            topic, encoding, self._schema_ids.get(schema_id, 0), dict(metadata)
        )

    # --- annotation channels ---------------------------------------------------------------

    def add_channel(self, topic: str, schema: Schema, message_encoding: str) -> None:
        """Registers an annotation channel once (its schema once per name); call in a fixed
        order."""
        if topic in self._topics:
            return
        self._worker.drain()  # the Writer is not thread-safe: let the worker finish first
        if schema.name not in self._annotation_schemas:
            self._annotation_schemas[schema.name] = self._writer.register_schema(
                name=schema.name, encoding=schema.encoding, data=schema.data
            )
        self._topics[topic] = self._writer.register_channel(
            topic, message_encoding, self._annotation_schemas[schema.name], {}
        )

    def annotate(self, topic: str, log_time_ns: int, data: bytes) -> None:
        """Queues an annotation message (its bytes) at `log_time_ns` (the log time of what it
        annotates)."""
        channel_id = self._topics[topic]
        sequence = self._seq.get(channel_id, 0)
        self._seq[channel_id] = sequence + 1
        self._push(_ANNOTATION, channel_id, log_time_ns, log_time_ns, sequence, data)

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
            self._worker.submit(
                len(item.data),
                self._writer.add_attachment,
                item.create_time_ns,
                item.log_time_ns,
                item.name,
                item.media_type,
                item.data,
            )
        elif isinstance(item, RawMetadata):
            self._worker.submit(0, self._writer.add_metadata, item.name, item.metadata)

    def add_input_channel(
        self, channel_id: int, topic: str, encoding: str, schema_id: int, metadata: dict[str, str]
    ) -> None:
        """A channel first seen while streaming (an unindexed file whose survey stopped early)."""
        if not self._only_annotations and channel_id not in self._channel_ids:
            self._worker.drain()  # the Writer is not thread-safe: let the worker finish first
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
            (log_time_ns, klass, self._order, channel_id, publish_time_ns, sequence, data),
        )
        self._order += 1

    def flush_before(self, watermark_ns: int | None) -> None:
        """Writes every queued entry that nothing still being worked on can precede.

        `watermark_ns` is the log time of the oldest frame whose annotations are still to come;
        None means none is, and everything queued is written.
        """
        heap = self._heap
        while heap and (
            watermark_ns is None or (heap[0][0], heap[0][1]) < (watermark_ns, _ANNOTATION)
        ):
            log_time_ns, _, _, channel_id, publish_time_ns, sequence, data = heapq.heappop(heap)
            self._worker.submit(
                len(data),
                self._writer.add_message,
                channel_id,
                log_time_ns,
                data,
                publish_time_ns,
                sequence,
            )

    @property
    def queued(self) -> int:
        return len(self._heap)

    def finish(self, result: dict[str, str] | None = None) -> None:
        """Writes what is queued, the run's `result` record (what it lost), the summary and
        the footer, and stops the writer thread."""
        self.flush_before(None)
        if result is not None:
            self._worker.submit(0, self._writer.add_metadata, RESULT_NAME, result)
        self._worker.submit(0, self._writer.finish)
        self._worker.drain()
        self._worker.close()
