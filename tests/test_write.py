"""The writer copies every record of any MCAP variant unchanged, in log-time order, atomically."""

from __future__ import annotations

import errno
import hashlib
import io
import itertools
import threading
from dataclasses import dataclass
from pathlib import Path

import pytest
import zstandard
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.records import Chunk, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, IndexType, Writer

from mcaptools.errors import OutputError
from mcaptools.io.atomic import atomic_output
from mcaptools.io.read import LogReader
from mcaptools.io.write import ZSTD_LEVEL, AnnotatedWriter, RunInfo, _Worker


@dataclass(frozen=True)
class Variant:
    chunked: bool
    compression: CompressionType
    indexed: bool
    statistics: bool
    repeat: bool

    def __str__(self) -> str:
        return (
            f"{'chunked' if self.chunked else 'flat'}-{self.compression.name.lower()}-"
            f"{'idx' if self.indexed else 'noidx'}-{'stats' if self.statistics else 'nostats'}"
            f"-{'rep' if self.repeat else 'norep'}"
        )


VARIANTS = [
    Variant(chunked, compression, indexed, statistics, repeat)
    for chunked, compression, (indexed, statistics, repeat) in itertools.product(
        (True, False),
        (CompressionType.ZSTD, CompressionType.LZ4, CompressionType.NONE),
        ((True, True, True), (False, False, False), (True, False, True), (False, True, False)),
    )
    if chunked or compression == CompressionType.NONE
]


def write_variant(path: Path, v: Variant, shuffled: bool = False) -> None:
    """A log with two schemas (one repeated), duplicated topics, a schema-less channel, an
    empty channel with metadata, messages out of log-time order, attachments and metadata."""
    with path.open("wb") as f:
        w = Writer(
            f,
            chunk_size=2048,
            compression=v.compression,
            index_types=IndexType.ALL if v.indexed else IndexType.NONE,
            repeat_channels=v.repeat,
            repeat_schemas=v.repeat,
            use_chunking=v.chunked,
            use_statistics=v.statistics,
            use_summary_offsets=v.indexed,
        )
        w.start(profile="ros2", library="test")
        s1 = w.register_schema("pkg/msg/A", "ros2msg", b"int32 a")
        s2 = w.register_schema("pkg/msg/A", "ros2msg", b"int32 a")  # same schema twice
        s3 = w.register_schema("B", "jsonschema", b"{}")
        c1 = w.register_channel("/a", "cdr", s1, {"offered_qos_profiles": "- history: 3"})
        c2 = w.register_channel("/a", "cdr", s2, {})  # the same topic on a second channel
        c3 = w.register_channel("/raw", "", 0, {"k": "v"})  # no schema
        w.register_channel("/empty", "json", s3, {"latched": "true"})  # never written
        c5 = w.register_channel("/json", "json", s3, {})
        times = list(range(0, 3_000_000_000, 37_000_000))
        if shuffled:  # a few messages late by up to 0.3 s
            times = [t - 300_000_000 if i % 7 == 3 else t for i, t in enumerate(times)]
        for i, t in enumerate(times):
            ch = (c1, c2, c3, c5)[i % 4]
            w.add_message(
                ch,
                log_time=max(t, 0),
                data=bytes([i % 256]) * (i % 50 + 1),
                publish_time=max(t, 0) + 5,
                sequence=1000 + i,
            )
            if i == 10:
                w.add_attachment(
                    create_time=7,
                    log_time=t,
                    name="calib.yaml",
                    media_type="text/yaml",
                    data=b"fx: 1",
                )
                w.add_metadata("robot", {"name": "r2", "site": "lab"})
        w.finish()


def records(path: Path) -> dict[str, list[object]]:
    """Every message (with its channel and schema), attachment and metadata of a file."""
    out: dict[str, list[object]] = {"messages": [], "attachments": [], "metadata": []}
    schemas: dict[int, Schema] = {}
    channels: dict[int, tuple[str, str, dict[str, str], int]] = {}
    with path.open("rb") as f:
        for r in StreamReader(f).records:
            name = type(r).__name__
            if name == "Schema":
                schemas[r.id] = r  # type: ignore[attr-defined]
            elif name == "Channel":
                channels[r.id] = (r.topic, r.message_encoding, dict(r.metadata), r.schema_id)  # type: ignore[attr-defined]
            elif name == "Message":
                topic, enc, meta, sid = channels[r.channel_id]  # type: ignore[attr-defined]
                schema = schemas.get(sid)
                out["messages"].append(
                    (
                        topic,
                        enc,
                        tuple(sorted(meta.items())),
                        (schema.name, schema.encoding, schema.data) if schema else None,
                        r.log_time,
                        r.publish_time,
                        r.sequence,
                        bytes(r.data),  # type: ignore[attr-defined]
                    )
                )
            elif name == "Attachment":
                out["attachments"].append(
                    (
                        r.name,
                        r.media_type,
                        r.log_time,
                        r.create_time,  # type: ignore[attr-defined]
                        bytes(r.data),
                    )
                )  # type: ignore[attr-defined]
            elif name == "Metadata":
                out["metadata"].append((r.name, dict(r.metadata)))  # type: ignore[attr-defined]
            elif name == "DataEnd":
                break
    return out


def copy(src: Path, dst: Path, only_annotations: bool = False) -> None:
    reader = LogReader(src)
    survey = reader.survey()
    with atomic_output(dst, (src,)) as stream:
        writer = AnnotatedWriter(
            stream,
            survey,
            RunInfo(src, survey.size_bytes, {"k": 1}),
            only_annotations=only_annotations,
        )
        for item in reader.stream():
            writer.copy(item)
            writer.flush_before(None)
        writer.finish()


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.parametrize("variant", VARIANTS, ids=str)
def test_faithful_copy_of_every_variant(tmp_path: Path, variant: Variant) -> None:
    src, dst = tmp_path / "in.mcap", tmp_path / "out.mcap"
    write_variant(src, variant, shuffled=True)
    before = sha(src)
    copy(src, dst)
    assert sha(src) == before, "the input must not change"
    got, want = records(dst), records(src)
    assert sorted(got["messages"]) == sorted(want["messages"])  # type: ignore[type-var]
    assert got["attachments"] == want["attachments"]
    assert [m for m in got["metadata"] if m[0] != "ped-annotate"] == want["metadata"]
    times = [m[4] for m in got["messages"]]  # type: ignore[index]
    assert times == sorted(times), "the copy is in log-time order"
    with dst.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.chunk_indexes, "the copy is chunked and indexed"
        assert {c.topic for c in summary.channels.values()} >= {"/a", "/raw", "/empty", "/json"}
        empty = next(c for c in summary.channels.values() if c.topic == "/empty")
        assert empty.metadata == {"latched": "true"}
        assert reader.get_header().profile == "ros2"


def test_copy_is_deterministic(tmp_path: Path) -> None:
    src = tmp_path / "in.mcap"
    write_variant(src, VARIANTS[0])
    copy(src, tmp_path / "a.mcap")
    copy(src, tmp_path / "b.mcap")
    assert sha(tmp_path / "a.mcap") == sha(tmp_path / "b.mcap")


def test_chunks_are_compressed_at_the_package_zstd_level(tmp_path: Path) -> None:
    """Every chunk of the copy is zstd at ZSTD_LEVEL (mcap's Writer alone would write
    zstandard's default, 3, which gives other bytes for this log's chunks)."""
    src = Path(__file__).resolve().parents[1] / "sample_logs" / "day_foxglove.mcap"
    dst = tmp_path / "out.mcap"
    copy(src, dst)
    with dst.open("rb") as f:
        chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    assert chunks and all(c.compression == "zstd" for c in chunks)
    for c in chunks:
        data = zstandard.decompress(c.data, max_output_size=c.uncompressed_size)
        assert c.data == zstandard.compress(data, ZSTD_LEVEL)
    assert any(c.data != zstandard.compress(zstandard.decompress(c.data), 3) for c in chunks)


def test_metadata_record_names_the_run(tmp_path: Path) -> None:
    src = tmp_path / "in.mcap"
    write_variant(src, VARIANTS[0])
    copy(src, tmp_path / "out.mcap")
    meta = dict(records(tmp_path / "out.mcap")["metadata"])  # type: ignore[arg-type]
    run = meta["ped-annotate"]
    assert run["input"] == "in.mcap"
    assert run["input_size"] == str(src.stat().st_size)
    assert run["config"] == '{"k": 1}'
    assert run["version"]


def test_only_annotations_copies_nothing(tmp_path: Path) -> None:
    src = tmp_path / "in.mcap"
    write_variant(src, VARIANTS[0])
    copy(src, tmp_path / "out.mcap", only_annotations=True)
    got = records(tmp_path / "out.mcap")
    assert got["messages"] == [] and got["attachments"] == []


def test_failed_write_leaves_no_output(tmp_path: Path) -> None:
    out = tmp_path / "out.mcap"
    with pytest.raises(RuntimeError), atomic_output(out) as stream:
        stream.write(b"partial")
        raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_output_equal_to_input_is_refused(tmp_path: Path) -> None:
    src = tmp_path / "in.mcap"
    write_variant(src, VARIANTS[0])
    with pytest.raises(OutputError, match="output is the input"):
        copy(src, src)
    with pytest.raises(OutputError, match="output is the input"):
        copy(src, tmp_path / "." / "in.mcap")


def test_missing_output_folder_is_refused(tmp_path: Path) -> None:
    src = tmp_path / "in.mcap"
    write_variant(src, VARIANTS[0])
    with pytest.raises(OutputError, match="does not exist"):
        copy(src, tmp_path / "nope" / "out.mcap")


@settings(max_examples=25, deadline=None)
@given(
    payloads=st.lists(st.tuples(st.integers(0, 10**12), st.binary(max_size=64)), max_size=40),
    compression=st.sampled_from(list(CompressionType)),
)
def test_writer_never_alters_an_input_message(
    payloads: list[tuple[int, bytes]], compression: CompressionType
) -> None:
    buf = io.BytesIO()
    w = Writer(buf, compression=compression)
    w.start()
    sid = w.register_schema("S", "jsonschema", b"{}")
    cid = w.register_channel("/t", "json", sid)
    for seq, (t, data) in enumerate(payloads):
        w.add_message(cid, log_time=t, data=data, publish_time=t + 1, sequence=seq)
    w.finish()
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        src, dst = Path(d) / "in.mcap", Path(d) / "out.mcap"
        src.write_bytes(buf.getvalue())
        copy(src, dst)
        got = records(dst)["messages"]
    # Same messages, bytes and times; order may differ only beyond the reorder window.
    want = sorted((t, t + 1, seq, data) for seq, (t, data) in enumerate(payloads))
    assert sorted((m[4], m[5], m[6], m[7]) for m in got) == want  # type: ignore[index]


def _copy_to(src: Path, stream: io.BytesIO, background: bool) -> None:
    reader = LogReader(src)
    survey = reader.survey()
    run = RunInfo(src, survey.size_bytes, {"k": 1})
    with AnnotatedWriter(stream, survey, run, background=background) as writer:
        for item in reader.stream():
            writer.copy(item)
            writer.flush_before(None)
        writer.finish()


def test_writer_thread_writes_the_same_bytes_as_the_caller(tmp_path: Path) -> None:
    src = tmp_path / "in.mcap"
    write_variant(src, VARIANTS[0], shuffled=True)
    inline, threaded = io.BytesIO(), io.BytesIO()
    _copy_to(src, inline, background=False)
    _copy_to(src, threaded, background=True)
    assert len(inline.getvalue()) > 0
    assert threaded.getvalue() == inline.getvalue()


class _FullDisk(io.BytesIO):
    """A stream that fails like a full disk once `limit` bytes are written."""

    def __init__(self, limit: int) -> None:
        super().__init__()
        self.limit = limit

    def write(self, data: bytes) -> int:  # type: ignore[override]
        if self.tell() + len(data) > self.limit:
            raise OSError(errno.ENOSPC, "No space left on device")
        return super().write(data)


@pytest.mark.parametrize("background", [True, False])
def test_a_write_failure_in_the_writer_thread_reaches_the_caller(
    tmp_path: Path, background: bool
) -> None:
    src = tmp_path / "in.mcap"
    write_variant(src, VARIANTS[0])
    with pytest.raises(OSError, match="No space left"):
        _copy_to(src, _FullDisk(limit=src.stat().st_size // 2), background)


def test_writer_thread_runs_calls_in_order_and_bounds_what_waits() -> None:
    started: list[int] = []
    release = threading.Event()

    def call(i: int) -> None:
        started.append(i)
        release.wait(timeout=5)

    worker = _Worker(background=True, max_pending_bytes=30)
    waiter = threading.Thread(target=lambda: [worker.submit(10, call, i) for i in range(6)])
    waiter.start()
    waiter.join(timeout=0.3)
    assert waiter.is_alive(), "the fourth 10-byte call must wait while 30 bytes are pending"
    release.set()
    waiter.join(timeout=5)
    worker.drain()
    worker.close()
    assert started == list(range(6))
