"""What every command shares: the consoles, one-line errors and exit codes, the progress bar.

Exit codes (DESIGN.md): 0 done; 2 bad usage or unusable input (one line, no traceback);
3 done, but part of the input was unreadable; 1 anything else.
"""

from __future__ import annotations

import os
import sys
import traceback
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import NoReturn, TypeVar

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from mcaptools.errors import InputError, McapToolsError, OutputError, UsageError

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_PARTIAL = 0, 1, 2, 3
T = TypeVar("T")


def err() -> Console:
    return Console(stderr=True, highlight=False, soft_wrap=True)


PIPE_WIDTH = 160
"""Width of tables written to a file or pipe (no terminal to fit), unless COLUMNS says."""


def out() -> Console:
    width = None if sys.stdout.isatty() or os.environ.get("COLUMNS") else PIPE_WIDTH
    return Console(highlight=False, width=width)


def fail(message: str, code: int) -> NoReturn:
    err().print(f"error: {message}", markup=False, soft_wrap=True)
    raise typer.Exit(code)


def guarded(work: Callable[[], T]) -> T:
    """Runs `work`, turning our errors into one line and an exit code, never a traceback."""
    try:
        return work()
    except (UsageError, InputError, OutputError) as error:
        fail(str(error), EXIT_BAD_INPUT)
    except McapToolsError as error:
        fail(str(error), EXIT_FAILED)
    except KeyboardInterrupt:
        fail("interrupted; no output was written", EXIT_FAILED)
    except typer.Exit:
        raise
    except Exception as error:  # a bug: still one line, the traceback only on request
        if os.environ.get("MCAPTOOLS_DEBUG"):
            traceback.print_exc()
        fail(
            f"internal error: {type(error).__name__}: {error} "
            "(set MCAPTOOLS_DEBUG=1 for the traceback and report it)",
            EXIT_FAILED,
        )


@contextmanager
def progress_bar(quiet: bool, what: str) -> Iterator[Callable[[int, int], None]]:
    """A rich progress bar on a terminal (frames, frames/s, ETA); nothing otherwise."""
    if quiet or not err().is_terminal:
        yield lambda done, total: None
        return
    columns = (
        TextColumn(f"[bold]{what}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[rate]}"),
        TimeRemainingColumn(),
    )
    with Progress(*columns, console=err(), transient=True) as bar:
        task = bar.add_task(what, total=None, rate="")

        def update(done: int, total: int) -> None:
            elapsed = bar.tasks[0].elapsed or 0.0
            rate = f"{done / elapsed:.1f} frames/s" if elapsed > 0 else ""
            bar.update(task, completed=done, total=max(total, done), rate=rate)

        yield update
