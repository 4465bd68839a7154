"""Stopping a run cleanly on Ctrl-C (SIGINT) or SIGTERM: the signal asks, the run stops safely.

A KeyboardInterrupt raised straight from a signal handler lands wherever the main thread is,
inside the standard library's locks too (the writer thread's executor); a lock left held there
hangs the clean-up, and the run never exits. So, inside `stop_on_signals`, the first signal only
sets a flag, and the long loops (every message read, every log waited for) call `check()`,
which raises KeyboardInterrupt between two messages. A second signal raises at once, for a run
stuck in one long call.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@dataclass
class _State:
    requested: bool = False


_STATE = _State()
"""Signals are process-wide, and so is the request they make."""


def requested() -> bool:
    """Whether a stop was asked for (inside `stop_on_signals`)."""
    return _STATE.requested


def check() -> None:
    """Raises KeyboardInterrupt if a stop was asked for; call it where stopping is safe."""
    if _STATE.requested:
        raise KeyboardInterrupt


def _ask(signum: int, frame: object) -> None:
    if _STATE.requested:
        raise KeyboardInterrupt  # asked twice: now
    _STATE.requested = True


@contextmanager
def stop_on_signals(signals: Sequence[signal.Signals] = STOP_SIGNALS) -> Iterator[None]:
    """Within the block, `signals` ask the run to stop (see the module's docstring)."""
    if threading.current_thread() is not threading.main_thread():
        yield  # handlers can only be set from the main thread
        return
    previous = {s: signal.signal(s, _ask) for s in signals}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        _STATE.requested = False
