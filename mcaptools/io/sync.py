"""Camera <-> LiDAR matching by header stamp, and the transform tree.

`ScanMatcher` pairs each camera frame with the LiDAR scan nearest in stamp, within
`max_skew_ns`, while the log streams by: a frame waits until a scan stamped at or after it has
arrived (later scans can only be further away), or until the stream has moved `max_wait_ns`
past it, and is then resolved, paired or not. Memory is bounded by those two windows.
The matcher only reads a frame's stamps, so it takes decoded `CameraFrame`s or, for runs that
never look at pixels, `ImageHeader`s alike (anything `Stamped`).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Generic, Protocol, TypeVar

import numpy as np

from mcaptools.errors import InputError
from mcaptools.types import FloatArray, LidarScan, Transform
from mcaptools.units import NS_PER_MS


@dataclass(frozen=True)
class SyncConfig:
    """`max_skew_ns`: farthest apart a camera and a scan stamp may be and still pair.
    `max_wait_ns`: how far the stream (in log time) runs past a frame before it is resolved
    with what has arrived. `keep_scans`: scans held for frames still to come."""

    max_skew_ns: int = 50_000_000
    max_wait_ns: int = 1_000_000_000
    keep_scans: int = 8


class Stamped(Protocol):
    """What the matcher reads of a camera frame (CameraFrame and ImageHeader have it)."""

    @property
    def topic(self) -> str: ...
    @property
    def stamp_ns(self) -> int: ...
    @property
    def log_time_ns(self) -> int: ...


FrameT = TypeVar("FrameT", bound=Stamped)


@dataclass(frozen=True)
class SyncedPair(Generic[FrameT]):
    """A camera frame and its nearest scan (None when no scan was within the skew)."""

    camera: FrameT
    scan: LidarScan | None
    skew_ns: int | None
    """scan stamp - camera stamp."""


class ScanMatcher(Generic[FrameT]):
    """Streams camera frames and scans in; yields resolved `SyncedPair`s in arrival order."""

    def __init__(self, config: SyncConfig) -> None:
        self.config = config
        self._scans: deque[LidarScan] = deque(maxlen=config.keep_scans)
        self._pending: deque[FrameT] = deque()

    @property
    def pending_log_time_ns(self) -> int | None:
        """Log time of the oldest frame still waiting for its scan (None when none waits)."""
        return min((f.log_time_ns for f in self._pending), default=None)

    def add_camera(self, frame: FrameT) -> list[SyncedPair[FrameT]]:
        self._pending.append(frame)
        return self._resolve(frame.log_time_ns, final=False)

    def add_scan(self, scan: LidarScan) -> list[SyncedPair[FrameT]]:
        self._scans.append(scan)
        return self._resolve(scan.log_time_ns, final=False)

    def advance(self, log_time_ns: int) -> list[SyncedPair[FrameT]]:
        """The stream has reached `log_time_ns`; resolve frames that waited long enough."""
        return self._resolve(log_time_ns, final=False)

    def finish(self) -> list[SyncedPair[FrameT]]:
        return self._resolve(0, final=True)

    def _resolve(self, now_ns: int, final: bool) -> list[SyncedPair[FrameT]]:
        done: list[SyncedPair[FrameT]] = []
        still: deque[FrameT] = deque()
        for frame in self._pending:
            ready = (
                final
                or any(s.stamp_ns >= frame.stamp_ns for s in self._scans)
                or now_ns - frame.log_time_ns > self.config.max_wait_ns
            )
            if ready:
                done.append(self._pair(frame))
            else:
                still.append(frame)
        self._pending = still
        return done

    def _pair(self, frame: FrameT) -> SyncedPair[FrameT]:
        best: LidarScan | None = None
        for scan in self._scans:
            if best is None or abs(scan.stamp_ns - frame.stamp_ns) < abs(
                best.stamp_ns - frame.stamp_ns
            ):
                best = scan
        if best is None or abs(best.stamp_ns - frame.stamp_ns) > self.config.max_skew_ns:
            return SyncedPair(frame, None, None)
        return SyncedPair(frame, best, best.stamp_ns - frame.stamp_ns)


MAX_POSE_GAP_NS = 100 * NS_PER_MS
"""Farthest a pose (a dynamic edge of /tf) may lie from the stamp it is looked up at for
`TransformTree.lookup` to move a scan by the vehicle's motion: a camera fires within
`--max-skew-ms` (50 ms) of the scan it is paired with, and a pose a tenth of a second off
says less of the motion between them than it adds error. nuScenes logs have a pose at every
sensor stamp, 10-100 Hz odometry one within 50 ms."""


class TransformTree:
    """Static transforms of the whole log plus the latest of each dynamic one.

    `lookup(target, source)` gives the (4, 4) matrix that maps points in `source` into
    `target`, composed along the tree (e.g. lidar -> base_link -> camera).
    """

    HISTORY = 64
    """Dynamic transforms kept per child frame, for lookups at a stamp (6 s of 10 Hz /tf)."""

    def __init__(self, transforms: list[Transform] | None = None) -> None:
        self._edges: dict[str, Transform] = {}  # child frame -> transform to its parent
        self._history: dict[str, deque[Transform]] = {}  # child -> its latest dynamic ones
        for t in transforms or []:
            self.add(t)

    def add(self, t: Transform) -> None:
        known = self._edges.get(t.child_frame)
        if known is not None and known.static and not t.static:
            return  # a static edge is not overridden by a dynamic one of the same child
        self._edges[t.child_frame] = t
        if t.static:
            self._history.pop(t.child_frame, None)
        else:
            self._history.setdefault(t.child_frame, deque(maxlen=self.HISTORY)).append(t)

    def _edge(self, child: str, stamp_ns: int | None) -> Transform:
        """The edge above `child`: the latest, or the dynamic one stamped nearest `stamp_ns`."""
        history = self._history.get(child)
        if stamp_ns is None or not history:
            return self._edges[child]
        return min(history, key=lambda t: abs(t.stamp_ns - stamp_ns))

    def frames(self) -> set[str]:
        return set(self._edges) | {t.parent_frame for t in self._edges.values()}

    def root_of(self, frame: str) -> str:
        """The top of the tree above `frame` (the frame itself when it has no parent)."""
        return self._to_root(frame)[-1]

    def _to_root(self, frame: str) -> list[str]:
        chain = [frame]
        while chain[-1] in self._edges:
            parent = self._edges[chain[-1]].parent_frame
            if parent in chain:
                break  # a loop in the tree; stop at the repeat
            chain.append(parent)
        return chain

    def lookup(
        self,
        target: str,
        source: str,
        stamp_ns: int | None = None,
        source_stamp_ns: int | None = None,
    ) -> FloatArray:
        """`source` -> `target`; dynamic edges as of `stamp_ns` (the one of the kept ones
        stamped nearest it, no interpolation), or the latest of each when None.

        With `source_stamp_ns`, `source` is taken at that stamp and `target` at `stamp_ns`,
        through the root of the tree (the world-fixed frame where the log has odometry): a
        point the LiDAR saw at its stamp, in the camera as it stood at its own (a camera
        firing 40 ms after the scan is 0.4 m further on at 10 m/s). Where the edges above
        the two frames' common one are the same at both stamps (static, or one /tf for both),
        or one of them lies more than `MAX_POSE_GAP_NS` from its stamp (it tells too little
        of the motion between them), the vehicle is taken not to have moved."""
        if target == source and source_stamp_ns is None:
            return np.eye(4)
        source_stamp_ns = stamp_ns if source_stamp_ns is None else source_stamp_ns
        up_source = self._to_root(source)
        up_target = self._to_root(target)
        common = next((f for f in up_source if f in up_target), None)
        if common is None:
            known = ", ".join(sorted(self.frames())) or "none"
            lack = (
                f"no transform from frame '{source}' to frame '{target}' (frames with "
                f"transforms: {known})"
            )
            raise InputError(f"{lack}; the log needs /tf_static or /tf linking them", lack)
        below = up_source[: up_source.index(common)]
        source_to_common = self._chain_matrix(below, source_stamp_ns)
        target_to_common = self._chain_matrix(up_target[: up_target.index(common)], stamp_ns)
        motion = self._motion(up_source[up_source.index(common) : -1], source_stamp_ns, stamp_ns)
        if motion is not None:
            source_to_common = motion @ source_to_common
        return np.linalg.inv(target_to_common) @ source_to_common

    def _motion(
        self, frames: list[str], from_ns: int | None, to_ns: int | None
    ) -> FloatArray | None:
        """(4, 4) the bottom of `frames` (a chain up to just below the root) at `from_ns` ->
        the same frame at `to_ns`; None when it did not move (`lookup` says when)."""
        if from_ns is None or to_ns is None or from_ns == to_ns:
            return None
        at_from = [self._edge(f, from_ns) for f in frames]
        at_to = [self._edge(f, to_ns) for f in frames]
        if all(a is b for a, b in zip(at_from, at_to, strict=True)):
            return None
        stale = any(
            not t.static and abs(t.stamp_ns - stamp) > MAX_POSE_GAP_NS
            for edges, stamp in ((at_from, from_ns), (at_to, to_ns))
            for t in edges
        )
        if stale:
            return None
        return np.asarray(np.linalg.inv(self._matrix_of(at_to)) @ self._matrix_of(at_from))

    @staticmethod
    def _matrix_of(edges: list[Transform]) -> FloatArray:
        m = np.eye(4)
        for edge in edges:
            m = edge.matrix() @ m
        return m

    def _chain_matrix(self, frames: list[str], stamp_ns: int | None) -> FloatArray:
        return self._matrix_of([self._edge(frame, stamp_ns) for frame in frames])
