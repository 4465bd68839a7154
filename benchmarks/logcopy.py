"""A writer that copies an MCAP log's profile, schemas and channels (for benchmark logs)."""

from __future__ import annotations

from typing import Any, BinaryIO

from mcap.writer import CompressionType, Writer


def copying_writer(reader: Any, out: BinaryIO, library: str) -> tuple[Writer, dict[int, int]]:
    """A started zstd Writer on `out` with the profile, schemas and channels of `reader`'s
    log (an mcap reader with a summary), and the map from its channel ids to the new ones."""
    summary = reader.get_summary()
    assert summary is not None, "the log has no summary"
    writer = Writer(out, compression=CompressionType.ZSTD)
    writer.start(profile=reader.get_header().profile, library=library)
    schemas = {
        s.id: writer.register_schema(s.name, s.encoding, s.data) for s in summary.schemas.values()
    }
    channels = {
        c.id: writer.register_channel(
            c.topic, c.message_encoding, schemas.get(c.schema_id, 0), c.metadata
        )
        for c in summary.channels.values()
    }
    return writer, channels
