"""The `ped-annotate` metadata record of an output: what made it, to decide whether to redo it.

Every OUT carries one metadata record named `ped-annotate` (written by io/write.py) with the
version, the input's name, size and fingerprint, and the run's options, and last a
`ped-annotate.result` record with what the run lost. `mcaptools batch` reads them back to skip
logs that are already done with the same input, options and version.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.reader import make_reader

from mcaptools import __version__

METADATA_NAME = "ped-annotate"
RESULT_NAME = "ped-annotate.result"
"""A second record, written last: `status` done or partial, and `lost`, what of the input was
unreadable (the exit-3 warning's words), so a batch that skips the log can say it again."""
FINGERPRINT_SPAN = 1 << 20
"""Bytes hashed at each end of the input: MCAP's header and first chunks, and its summary and
footer (whose CRC covers the summary): different logs differ there; hashing the whole of a
multi-GB log on every batch rerun would cost more than it adds."""


def input_fingerprint(path: Path) -> str:
    """sha256 over the input's size and its first and last `FINGERPRINT_SPAN` bytes."""
    size = path.stat().st_size
    digest = hashlib.sha256(str(size).encode())
    with path.open("rb") as f:
        digest.update(f.read(FINGERPRINT_SPAN))
        if size > FINGERPRINT_SPAN:
            f.seek(max(FINGERPRINT_SPAN, size - FINGERPRINT_SPAN))
            digest.update(f.read(FINGERPRINT_SPAN))
    return digest.hexdigest()


def run_record(input_path: Path, input_size: int, config: dict[str, Any]) -> dict[str, str]:
    """The record written into OUT for a run of `config` on `input_path`."""
    return {
        "version": __version__,
        "input": input_path.name,
        "input_size": str(input_size),
        "input_fingerprint": input_fingerprint(input_path),
        "config": json.dumps(config, sort_keys=True),
    }


def read_run_records(path: Path) -> dict[str, dict[str, str]]:
    """The `ped-annotate` and `ped-annotate.result` records of an existing OUT, by name;
    empty if it has none or is not readable (a foreign or damaged file is then redone)."""
    found: dict[str, dict[str, str]] = {}
    try:
        with path.open("rb") as f:
            for record in make_reader(f).iter_metadata():
                if record.name in (METADATA_NAME, RESULT_NAME):
                    found[record.name] = dict(record.metadata)
    except (OSError, McapError, ValueError, EOFError, KeyError, IndexError):
        return {}
    return found
