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

With `feet_from_lidar` (`TrackerConfig.feet_from_lidar`, as the tracker takes a camera box
down to the feet the LiDAR saw a frame before), a track's camera-only (RGB) box of a held
frame is taken down to the bottom of its box in the frame that comes next when that one
reaches the LiDAR's feet (a FUSED or DEPTH box, `pair_box`, or a camera box so taken down
itself: the feet go back through every held frame): the frames before the LiDAR sees a
pedestrian (a track's first frames, or scans that made no cluster of him), the camera's box
stopping at the knees. A lag of 0 holds no frame to take down.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Generic, TypeVar

import numpy as np

from mcaptools.boxes import pair_box
from mcaptools.errors import UsageError
from mcaptools.types import Boxes, BoxSource
from mcaptools.units import NS_PER_S

P = TypeVar("P")

LIDAR_FEET = (int(BoxSource.FUSED), int(BoxSource.DEPTH))
"""Sources of a track box whose bottom the LiDAR gave (`pair_box`)."""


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
    feet: set[int] = field(default_factory=set)
    """Tracks whose box of this frame reaches the feet the LiDAR saw: a FUSED or DEPTH box,
    or a camera box taken down to the next frame's (`LaggedTracks.feet_from_lidar`)."""

    def __post_init__(self) -> None:
        for boxes in (self.tracks, self.tentative):
            lidar = np.isin(boxes.source, LIDAR_FEET)
            self.feet.update(int(t) for t in boxes.track_id[lidar])


@dataclass
class LaggedTracks(Generic[P]):
    """The held frames of one camera."""

    lag: int
    feet_from_lidar: bool = False
    """A held camera-only box taken down to the LiDAR's feet of the next frame (module
    docstring)..."""
    feet_max_gap_s: float = math.inf
    """...when the next frame is at most this many seconds later (`TrackerConfig.
    feet_max_gap_s`: half a second on, the pedestrian has walked out of the feet of then)."""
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
        if self.feet_from_lidar:
            for k in range(len(self.held) - 2, -1, -1):
                earlier, later = self.held[k], self.held[k + 1]
                gap_s = (later.log_time_ns - earlier.log_time_ns) / NS_PER_S
                if gap_s <= self.feet_max_gap_s:
                    _feet_from_next(earlier, later)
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


def _feet_from_next(frame: HeldFrame[P], after: HeldFrame[P]) -> None:
    """`frame`'s camera-only track boxes (reported and tentative) taken down to the bottom of
    the same track's box in `after`, the next frame, where that one reaches the LiDAR's feet
    (its own, or taken from the frame after it: the feet go back through the held frames)."""
    nxt = Boxes.concat([after.tracks, after.tentative])
    bottoms = {
        int(t): float(box[3])
        for t, box in zip(nxt.track_id, nxt.xyxy, strict=True)
        if int(t) in after.feet
    }
    if not bottoms:
        return
    frame.tracks = _down_to(frame.tracks, bottoms, frame.feet)
    frame.tentative = _down_to(frame.tentative, bottoms, frame.feet)


def _down_to(boxes: Boxes, bottoms: dict[int, float], feet: set[int]) -> Boxes:
    """`boxes` with their camera-only boxes taken down to `bottoms` (by track id), the
    tracks so taken added to `feet`."""
    xyxy = boxes.xyxy.copy()
    for row, (track_id, source) in enumerate(zip(boxes.track_id, boxes.source, strict=True)):
        bottom = bottoms.get(int(track_id))
        if bottom is not None and int(source) == BoxSource.RGB:
            xyxy[row] = pair_box(xyxy[row], [0.0, 0.0, 0.0, bottom])
            feet.add(int(track_id))
    return boxes.with_columns(xyxy=xyxy)
