"""Fixed-lag reporting: ped-annotate annotates recorded logs, so it can wait a few frames
before it writes a camera frame's tracks, and report a track from the frame it was born in
rather than from the frame that confirmed it (a weak camera box waits for its second hit, a
LiDAR-only track for three frames of 3D checks: without the wait those first frames are
never reported).

`LaggedTracks` holds each camera's last `lag` frames. When a track is reported for the first
time, it is added to the held frames in which it was tentative and seen (with its box of that
frame, and the score its confirmation gave it: the frame's box was right as often as the
confirmed track is). A frame is released, to be written, once `lag` newer frames came, or
at the end of the log. Only confirmed tracks are filled in, so what is reported stays what
the tracker confirms; 0 writes each frame as it is tracked (nothing held).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Generic, TypeVar

import numpy as np

from mcaptools.errors import UsageError
from mcaptools.types import Boxes

P = TypeVar("P")


@dataclass
class HeldFrame(Generic[P]):
    """One tracked frame waiting to be written: what it reports (`tracks`, filled in as later
    frames confirm tracks) and the tracks it saw but did not report (`tentative`). `payload`
    is the caller's (what else it writes with the frame)."""

    log_time_ns: int
    tracks: Boxes
    tentative: Boxes
    payload: P
    filled: int = 0
    """Boxes added to `tracks` by later confirmations."""


@dataclass
class LaggedTracks(Generic[P]):
    """The held frames of one camera."""

    lag: int
    held: deque[HeldFrame[P]] = field(default_factory=deque)
    reported: set[int] = field(default_factory=set)
    """Track ids reported in some frame so far."""

    def __post_init__(self) -> None:
        if self.lag < 0:
            raise UsageError(f"track lag must be >= 0 frames, got {self.lag}")

    def push(self, frame: HeldFrame[P]) -> list[HeldFrame[P]]:
        """Adds a tracked frame (its newly reported tracks filled into the held frames); the
        frames now `lag` behind, to write, oldest first."""
        new = [int(t) for t in frame.tracks.track_id if int(t) not in self.reported]
        for track_id in new:
            score = float(frame.tracks.score[frame.tracks.track_id == track_id][0])
            for earlier in self.held:
                _fill(earlier, track_id, score)
        self.reported.update(new)
        self.held.append(frame)
        out = []
        while len(self.held) > self.lag:
            out.append(self.held.popleft())
        return out

    def flush(self, cut_short: set[int] | frozenset[int] = frozenset()) -> list[HeldFrame[P]]:
        """Every held frame, oldest first (the end of the log), with the tracks in `cut_short`
        (tentative tracks the end of the log left waiting for a frame that could have
        confirmed them) filled in where they were seen, each box with its own score."""
        for track_id in sorted(cut_short - self.reported):
            for earlier in self.held:
                _fill(earlier, track_id, None)
        out = list(self.held)
        self.held.clear()
        return out

    @property
    def oldest_log_time_ns(self) -> int | None:
        """The log time of the oldest held frame (what the output may not be written past)."""
        return self.held[0].log_time_ns if self.held else None


def _fill(frame: HeldFrame[P], track_id: int, score: float | None) -> None:
    """`track_id`'s tentative box of `frame` added to its reported tracks, scored `score`
    (None: the box's own)."""
    row = np.flatnonzero(frame.tentative.track_id == track_id)
    if row.size == 0 or np.any(frame.tracks.track_id == track_id):
        return
    box = frame.tentative.take(row[:1])
    if score is not None:
        box = box.with_columns(score=np.array([score]))
    frame.tracks = Boxes.concat([frame.tracks, box])
    frame.filled += 1
