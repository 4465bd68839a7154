"""Files written atomically: to a hidden temporary name beside OUT, renamed onto OUT when
complete, so a failed or interrupted run never leaves a partial OUT.

The temporary name is `.OUT.HOST-PIDNS.PID.RANDOM.partial`: a run removes the partials of its
OUT left by dead processes of this host and pid namespace (zombies, not yet reaped, count as
dead; a reused pid is told apart by its process start time), never a live process's nor another
host's. The folder is fsynced after the
rename. ped-annotate's output, `mcaptools simulate`, `convert` and `export` all write this way.
"""

from __future__ import annotations

import contextlib
import os
import socket
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO

from mcaptools.errors import OutputError

PARTIAL_SUFFIX = ".partial"
CLOCK_SLACK_S = 2.0
"""How much later than a partial file's last change its pid's process may have started and
still be taken for its writer (/proc start times are in ticks since a boot time in seconds)."""


def partial_prefix(out: Path) -> str:
    """The start of the name of every temporary file of `out`: `.OUT.`."""
    return f".{out.name}."


def host_tag() -> str:
    """Where this process's pid means something: the machine's name and, on Linux, its pid
    namespace (a container may share the host's name, never its pids); safe in a file name
    (no dots: they separate the name's fields)."""
    name = "".join(c if c.isalnum() or c in "-_" else "_" for c in socket.gethostname())
    try:
        return f"{name}-{os.stat('/proc/self/ns/pid').st_ino}"
    except OSError:
        return name


def _partial_owner(out: Path, name: str) -> tuple[str, int] | None:
    """(host, pid) of the process that made temporary file `name` of `out`, or None when
    `name` is not one (`.OUT.HOST.PID.RANDOM.partial`)."""
    prefix = partial_prefix(out)
    if not (name.startswith(prefix) and name.endswith(PARTIAL_SUFFIX)):
        return None
    fields = name[len(prefix) : -len(PARTIAL_SUFFIX)].split(".")
    if len(fields) != 3 or not fields[1].isdigit():
        return None
    return fields[0], int(fields[1])


def _process_start_s(pid: int) -> float | None:
    """When process `pid` started (seconds since the epoch), None when unknown (not Linux)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        boot = next(
            float(line.split()[1])
            for line in Path("/proc/stat").read_text().splitlines()
            if line.startswith("btime ")
        )
    except (OSError, StopIteration, ValueError, IndexError):
        return None
    ticks = int(stat.rsplit(")", 1)[1].split()[19])  # field 22: starttime, after comm
    return boot + ticks / os.sysconf("SC_CLK_TCK")


PF_EXITING = 0x4
"""The kernel's flag of a task that is exiting (field 9 of /proc/PID/task/TID/stat)."""


def _exited(pid: int) -> bool:
    """Whether process `pid` is dead though its pid still exists: every one of its threads
    is a zombie, or exiting (killed). A SIGKILLed batch's workers are orphans, zombies until
    the pid-1 process reaps them, which some (a container's, a VM's init) take seconds to
    do, or never do; a zombie writes nothing. False when unknown (not Linux)."""
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
        stats = [Path(f"/proc/{pid}/task/{tid}/stat").read_text() for tid in tasks]
    except OSError:
        return False
    for stat in stats:
        fields = stat.rsplit(")", 1)[1].split()  # after comm: state is field 3, flags 9
        if fields[0] not in "ZX" and not int(fields[6]) & PF_EXITING:
            return False
    return bool(stats)


def _writer_alive(pid: int, partial: Path) -> bool:
    """Whether process `pid` (of this host) may still be writing `partial`: it exists and
    is not a zombie nor exiting, and it did not start after the file last changed (then the
    pid was reused)."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # alive, another user's
    if _exited(pid):
        return False
    started = _process_start_s(pid)
    try:
        changed = partial.stat().st_mtime
    except FileNotFoundError:
        return True  # gone already: nothing to remove
    return started is None or started <= changed + CLOCK_SLACK_S


def remove_stale_partials(out: Path) -> list[Path]:
    """Removes the temporary files of `out` left by dead processes of this host (a run killed
    with SIGKILL, or a crashed machine): never one of a live process, of another host (a
    shared folder) or of another pid namespace (a container). Returns what it removed."""
    out = out.absolute()
    host = host_tag()
    removed: list[Path] = []
    try:
        names = os.listdir(out.parent)
    except OSError:
        return removed
    for name in sorted(names):
        owner = _partial_owner(out, name)
        if owner is None or owner[0] != host:
            continue
        path = out.parent / name
        if not _writer_alive(owner[1], path):
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
                removed.append(path)
    return removed


def _fsync_folder(folder: Path) -> None:
    """Makes a rename in `folder` durable (a crash of the machine keeps OUT); best effort."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def check_output(out: Path, inputs: tuple[Path, ...] = ()) -> Path:
    """`out` made absolute; OutputError when it cannot be written: one of `inputs`, in a
    folder that does not exist, or a folder itself. Writes nothing (so a command can check an
    output it writes last before it starts)."""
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
    return out


@contextmanager
def atomic_path(out: Path, inputs: tuple[Path, ...] = ()) -> Iterator[Path]:
    """A temporary path that becomes `out` only if the block completes.

    The temporary file is hidden in OUT's folder (so the final rename is atomic) and named
    after this host and process (`.OUT.HOST.PID.RANDOM.partial`); on any error (or
    KeyboardInterrupt) it is removed and OUT is left as it was. A process killed outright
    (SIGKILL) cannot remove it: the next run onto the same OUT does (`remove_stale_partials`).
    Runs onto the same OUT at once each write their own file; OUT is always one complete run's
    output (the last to finish), never a mix.
    """
    out = check_output(out, inputs)
    folder = out.parent
    remove_stale_partials(out)
    try:
        fd, tmp_name = tempfile.mkstemp(
            prefix=f"{partial_prefix(out)}{host_tag()}.{os.getpid()}.",
            suffix=PARTIAL_SUFFIX,
            dir=folder,
        )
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
        _fsync_folder(folder)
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
