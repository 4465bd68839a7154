"""Reading ahead: order kept, work done once per item, errors raised where they happened,
and the thread stopped when the caller stops early."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import pytest

from mcaptools.readahead import read_ahead


def test_items_come_in_order_with_their_work() -> None:
    seen_in: list[str] = []

    def work(i: int) -> int:
        seen_in.append(threading.current_thread().name)
        return i * i

    out = list(read_ahead(iter(range(100)), work, depth=4))
    assert out == [(i, i * i) for i in range(100)]
    assert set(seen_in) == {"mcaptools-read-ahead"}  # the work ran in the thread


def test_an_error_is_raised_after_the_items_before_it() -> None:
    def items() -> Iterator[int]:
        yield from range(3)
        raise OSError("disk gone")

    got = []
    with pytest.raises(OSError, match="disk gone"):
        for item, _ in read_ahead(items(), lambda i: i, depth=2):
            got.append(item)
    assert got == [0, 1, 2]


def test_an_error_in_the_work_is_raised_too() -> None:
    def work(i: int) -> int:
        if i == 5:
            raise ValueError("bad record 5")
        return i

    with pytest.raises(ValueError, match="bad record 5"):
        list(read_ahead(iter(range(10)), work, depth=3))


def test_stopping_early_stops_the_thread() -> None:
    produced = []

    def endless() -> Iterator[int]:
        i = 0
        while True:
            produced.append(i)
            yield i
            i += 1

    stream = read_ahead(endless(), lambda i: i, depth=2)
    assert next(stream) == (0, 0)
    time.sleep(0.2)
    assert len(produced) <= 4  # never more than `depth` ahead (plus the one in hand)
    stream.close()
    assert not any(t.name == "mcaptools-read-ahead" for t in threading.enumerate())


def test_depth_must_be_positive() -> None:
    with pytest.raises(ValueError, match="depth must be >= 1"):
        next(read_ahead(iter([1]), lambda i: i, depth=0))
