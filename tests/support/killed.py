"""Temporary files left the way a writer killed outright (SIGKILL) leaves them."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

_WRITER = """
import sys, time
from pathlib import Path
from mcaptools.io.atomic import atomic_path
with atomic_path(Path(sys.argv[1])) as tmp:
    tmp.write_bytes(b"half an output")
    print(tmp, flush=True)
    time.sleep(600)
"""


def killed_writer(out: Path) -> tuple[subprocess.Popen[str], Path]:
    """A process that wrote part of `out` through `atomic_path` and was SIGKILLed, and its
    temporary file. It is not reaped: a zombie until the caller waits for it (as a killed
    batch's workers are until pid 1 reaps them)."""
    proc = subprocess.Popen(
        [sys.executable, "-c", _WRITER, str(out)], stdout=subprocess.PIPE, text=True
    )
    assert proc.stdout is not None
    partial = Path(proc.stdout.readline().strip())
    proc.send_signal(signal.SIGKILL)
    deadline = time.monotonic() + 30
    while process_state(proc.pid) != "Z":
        assert time.monotonic() < deadline, "the killed writer never became a zombie"
        time.sleep(0.01)
    assert partial.is_file()
    return proc, partial


def process_state(pid: int) -> str:
    """The state letter of /proc/PID/stat (Z: a zombie); "" when there is no such process."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return ""
    return stat.rsplit(")", 1)[1].split()[0]
