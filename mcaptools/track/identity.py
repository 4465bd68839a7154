"""One pedestrian, one id across cameras: the ids a multi-camera run writes.

Each camera has its own tracker, whose ids count from 1. With several cameras the written
ids are the run's own (`PedestrianIds`): a camera's new track takes the id of a pedestrian
another camera located at the same place in the world (its LiDAR cluster's centroid, in the
world-fixed frame of the log's odometry, within `CrossCameraConfig.max_distance_m`, seen
within `max_gap_s`), else a new one. nuScenes' six cameras overlap at their edges: a
pedestrian walking from one image into the next keeps his id, and both cameras' cubes on
/pedestrians/scene are one entity. With one camera the tracker's ids are written as they are.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from mcaptools.errors import UsageError
from mcaptools.track.camera import TrackPlace
from mcaptools.types import Boxes, FloatArray
from mcaptools.units import NS_PER_S


@dataclass(frozen=True)
class CrossCameraConfig:
    """When a camera's new track is a pedestrian another camera already tracks."""

    max_distance_m: float = 0.8
    """Farthest apart (m, in the world) the two cameras' centroids of his LiDAR cluster may
    be: one person is about 0.5 m across, and each camera sees a different side of him (the
    centroid of the returns in its box); two people walking side by side are a metre apart."""
    max_gap_s: float = 1.0
    """Oldest the other camera's place may be: two nuScenes keyframes (2 Hz) apart at most,
    where a walker moves 1.4 m, so the place is still where he was."""

    def __post_init__(self) -> None:
        if not (self.max_distance_m >= 0 and self.max_gap_s >= 0):
            raise UsageError(
                "CrossCameraConfig needs max_distance_m >= 0 and max_gap_s >= 0, got "
                f"{self.max_distance_m}, {self.max_gap_s}"
            )


FORGET_AFTER_S = 10.0
"""A camera's track not written for this long is gone (a tracker keeps one unseen for
`TrackerConfig.max_age_s`, 3 s): its id is forgotten, so that what is kept stays as small on
an hour of log as on a minute."""


@dataclass
class _Seen:
    camera: str
    world_m: FloatArray
    stamp_ns: int


class PedestrianIds:
    """The run's pedestrian ids, from each camera's track ids (the module docstring)."""

    def __init__(self, cameras: list[str], config: CrossCameraConfig | None = None) -> None:
        self.config = config or CrossCameraConfig()
        self.shared = len(cameras) > 1
        self._ids: dict[str, dict[int, tuple[int, int]]] = {c: {} for c in cameras}
        """Per camera, its track id -> (the run's id, the stamp it was last written at)."""
        self._seen: dict[int, _Seen] = {}
        """Per run's id, where and when a camera last located it."""
        self._next = 1

    def assign(
        self, camera: str, stamp_ns: int, tracks: Boxes, places: list[TrackPlace]
    ) -> tuple[Boxes, list[TrackPlace]]:
        """The frame's tracks and places with the run's ids in place of the camera's."""
        if not self.shared:
            return tracks, places
        self._forget(stamp_ns)
        mine = self._ids[camera]
        where = {p.track_id: p.world_m for p in places}
        taken = {g for g, _ in mine.values()}
        ids = []
        for local in (int(t) for t in tracks.track_id):
            if local not in mine:
                match = self._match(camera, where.get(local), stamp_ns, taken)
                mine[local] = (match if match is not None else self._new(), stamp_ns)
                taken.add(mine[local][0])
            pedestrian = mine[local][0]
            mine[local] = (pedestrian, stamp_ns)
            ids.append(pedestrian)
            if local in where:
                self._seen[pedestrian] = _Seen(camera, where[local], stamp_ns)
        out = tracks.with_columns(track_id=np.array(ids, np.int64).reshape(-1))
        # a place is of one of the frame's tracks (`CameraTracking.locate`)
        return out, [replace(p, track_id=mine[p.track_id][0]) for p in places if p.track_id in mine]

    def _forget(self, stamp_ns: int) -> None:
        horizon = stamp_ns - FORGET_AFTER_S * NS_PER_S
        for mine in self._ids.values():
            for local in [k for k, (_, last) in mine.items() if last < horizon]:
                del mine[local]
        for pedestrian in [g for g, s in self._seen.items() if s.stamp_ns < horizon]:
            del self._seen[pedestrian]

    def _new(self) -> int:
        self._next += 1
        return self._next - 1

    def _match(
        self, camera: str, world_m: FloatArray | None, stamp_ns: int, taken: set[int]
    ) -> int | None:
        """The id another camera saw nearest `world_m` (within the config's bounds), or None."""
        if world_m is None:
            return None
        best, best_d = None, self.config.max_distance_m
        for pedestrian, seen in self._seen.items():
            if seen.camera == camera or pedestrian in taken:
                continue
            if abs(stamp_ns - seen.stamp_ns) / NS_PER_S > self.config.max_gap_s:
                continue
            d = float(np.linalg.norm(np.asarray(world_m) - seen.world_m))
            if d <= best_d:
                best, best_d = pedestrian, d
        return best
