"""Signals ask a run to stop; it stops at its next safe point (mcaptools.interrupt)."""

from __future__ import annotations

import os
import signal

import pytest

from mcaptools import interrupt


def test_first_signal_asks_second_one_interrupts_and_handlers_come_back() -> None:
    before = signal.getsignal(signal.SIGTERM)
    with interrupt.stop_on_signals():
        interrupt.check()  # nothing asked yet
        os.kill(os.getpid(), signal.SIGTERM)  # delivered before the next bytecode
        assert interrupt.requested()
        with pytest.raises(KeyboardInterrupt):
            interrupt.check()
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)  # asked twice: at once
            for _ in range(10_000):
                pass
    assert not interrupt.requested()
    assert signal.getsignal(signal.SIGTERM) == before
    interrupt.check()  # outside the block nothing is asked
