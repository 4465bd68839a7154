"""What C libraries print while decoding (libjpeg's 'Corrupt JPEG data: ...') is caught and
said once per topic in the warning format; Python's own output is untouched; what no decoder
claims still reaches stderr (after the run)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from tests.support.logs import write_log

CORRUPT = (1, 3)
"""Frames whose JPEG loses the second half of its entropy-coded data (EOI kept)."""


def jpeg_log(path: Path) -> Path:
    """The wall log of tests/support/logs.py in JPEG, `CORRUPT` frames damaged: their scan
    (the entropy-coded data after the SOS marker) cut in half, the EOI marker kept."""

    def damaged(i: int, data: bytes) -> bytes:
        if i not in CORRUPT:
            return data
        scan = data.index(b"\xff\xda")
        return data[: scan + (len(data) - scan) // 2] + b"\xff\xd9"

    return write_log(path, jpeg=damaged, blob=(10, 10, 40, 30))


def test_ped_annotate_says_libjpegs_complaint_once_in_the_warning_format(tmp_path: Path) -> None:
    src = jpeg_log(tmp_path / "in.mcap")
    out = tmp_path / "out.mcap"
    ped_annotate = Path(sys.executable).parent / "ped-annotate"
    result = subprocess.run(
        [str(ped_annotate), str(src), str(out), "-q"], capture_output=True, text=True, check=False
    )
    assert result.returncode == 0, result.stderr
    assert out.exists()
    lines = result.stderr.splitlines()
    assert not [line for line in lines if line.startswith("Corrupt JPEG")], result.stderr
    said = [line for line in lines if "Corrupt JPEG data" in line]
    assert len(said) == 1, result.stderr
    assert said[0].startswith(f"warning: {src}: /camera/front/image at log time 1.103 s: ")
    assert "and on 1 more of its images" in said[0]


SNIPPET = """
import os, sys
from mcaptools.io.decode import native
with native.NativeStderr():
    print("python line", file=sys.stderr, flush=True)
    os.write(2, b"before\\n")
    start = native.mark()
    os.write(2, b"claimed by a decoder\\n")
    native.said(start)
    assert native.take() == "claimed by a decoder"
    assert native.take() == ""
    os.write(2, b"after\\n")
    print("python again", file=sys.stderr, flush=True)
print("outside", file=sys.stderr, flush=True)
"""


def test_python_output_passes_and_unclaimed_text_comes_after() -> None:
    result = subprocess.run(
        [sys.executable, "-c", SNIPPET], capture_output=True, text=True, check=False
    )
    assert result.returncode == 0, result.stderr
    assert result.stderr.splitlines() == [
        "python line",
        "python again",
        "before",
        "after",
        "outside",
    ]


def test_without_the_block_nothing_is_caught() -> None:
    from mcaptools.io.decode import native

    start = native.mark()
    assert start == -1
    native.said(start)
    assert native.take() == ""


def test_batch_says_it_in_the_logs_warnings(tmp_path: Path) -> None:
    from mcaptools.batch import Job, run_one
    from mcaptools.pipeline import PipelineConfig

    src = jpeg_log(tmp_path / "in.mcap")
    result = run_one(Job(src, tmp_path / "out.mcap"), PipelineConfig())
    assert result.status == "done"
    assert [w for w in result.warnings if "Corrupt JPEG data" in w]
