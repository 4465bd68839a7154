"""Reading ahead: the next records read and decoded in one background thread while the
pipeline works on the current frame.

Reading (zstd chunks), PNG/JPEG decoding (OpenCV) and point-cloud parsing release the GIL
for most of their time, and much of a frame's own work (clustering, tracking, Python glue)
runs on one core: on a 2-core machine the second core is idle for that part of the frame.
Items come out in the order they went in, each with what `work` made of it, so what the
pipeline does with them (and the bytes it writes) is the same as reading in line; an
exception in the thread is raised in the caller at the item where it happened. At most
`depth` items wait, so memory stays bounded.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable, Iterator
from typing import Generic, TypeVar

T = TypeVar("T")
U = TypeVar("U")

_PUT_TIMEOUT_S = 0.1
"""How often a blocked producer looks whether the consumer has gone."""


class _End(Generic[T]):
    """The producer is done: normally (error None) or with an exception for the caller."""

    def __init__(self, error: BaseException | None) -> None:
        self.error = error


def read_ahead(items: Iterator[T], work: Callable[[T], U], depth: int) -> Iterator[tuple[T, U]]:
    """(item, work(item)) for each of `items`, in order, produced up to `depth` ahead by one
    daemon thread. Closing the iterator early (an error, Ctrl-C) stops the thread."""
    if depth < 1:
        raise ValueError(f"read_ahead depth must be >= 1, got {depth}")
    ready: queue.Queue[tuple[T, U] | _End[T]] = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def put(entry: tuple[T, U] | _End[T]) -> bool:
        while not stop.is_set():
            try:
                ready.put(entry, timeout=_PUT_TIMEOUT_S)
                return True
            except queue.Full:
                continue
        return False

    def produce() -> None:
        try:
            for item in items:
                if not put((item, work(item))):
                    return
        except BaseException as err:  # handed to the caller, raised there
            put(_End(err))
            return
        put(_End(None))

    thread = threading.Thread(target=produce, name="mcaptools-read-ahead", daemon=True)
    thread.start()
    try:
        while True:
            entry = ready.get()
            if isinstance(entry, _End):
                if entry.error is not None:
                    raise entry.error
                return
            yield entry
    finally:
        stop.set()
        thread.join()
