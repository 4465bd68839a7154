"""The tracking stage of one camera: its tracker, its optical flow, and where its tracks are
in 3D (range, position and speed from the LiDAR points in their boxes)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mcaptools.fuse import FrameDetections
from mcaptools.track.flow import BoxFlow, FlowConfig
from mcaptools.track.position3d import (
    PositionConfig,
    VelocityConfig,
    VelocityEstimator,
    box_positions,
)
from mcaptools.track.tracker import Tracker, TrackerConfig
from mcaptools.types import (
    Boxes,
    CameraCalibration,
    CameraFrame,
    Float32Array,
    FloatArray,
    UInt8Array,
)
from mcaptools.units import NS_PER_S


@dataclass(frozen=True)
class TrackPlace:
    """Where a track is in 3D: the centroid (3,) of the LiDAR cluster in its box, in the
    LiDAR frame, its range (m), and its speed (m/s) once enough positions are known."""

    track_id: int
    centroid_lidar: FloatArray
    range_m: float
    speed_mps: float | None


class CameraTracking:
    """The tracking state of one camera: its tracker, its optical flow, the previous image,
    and a 3D velocity estimator per track."""

    def __init__(
        self,
        tracker: TrackerConfig,
        flow: FlowConfig,
        position: PositionConfig | None = None,
        velocity: VelocityConfig | None = None,
    ) -> None:
        self.tracker = Tracker(tracker)
        self.flow = BoxFlow(flow)
        self.position = position or PositionConfig()
        self.velocity_config = velocity or VelocityConfig()
        self.previous: UInt8Array | None = None
        self.velocities: dict[int, VelocityEstimator] = {}

    def track(self, frame: CameraFrame, found: FrameDetections) -> Boxes:
        """Predict, measure optical flow in each track's previous box, update (RGB, depth)."""
        flow: dict[int, tuple[float, float]] = {}
        last = self.tracker.last_boxes()
        previous_stamp = self.tracker.stamp_ns
        same_size = self.previous is not None and self.previous.shape == frame.rgb.shape
        if self.previous is not None and same_size and last and previous_stamp is not None:
            dt_s = (frame.stamp_ns - previous_stamp) / NS_PER_S
            if dt_s > 0:
                ids = list(last)
                v, ok = self.flow.velocities(
                    self.previous, frame.rgb, np.array([last[i] for i in ids]), dt_s
                )
                flow = {i: (float(v[k, 0]), float(v[k, 1])) for k, i in enumerate(ids) if ok[k]}
        self.previous = frame.rgb
        return self.tracker.update(frame.stamp_ns, found.rgb, found.depth, flow)

    def locate(
        self,
        tracks: Boxes,
        points: Float32Array,
        lidar_to_camera: FloatArray,
        calib: CameraCalibration,
        stamp_ns: int,
    ) -> tuple[Boxes, list[TrackPlace]]:
        """Each track's range and 3D position from the scan's points in its box (the nearest
        coherent cluster), and its speed: the tracks with that range in place of the
        detector's, and the places of those located."""
        positions = box_positions(points, lidar_to_camera, calib, tracks.xyxy, self.position)
        places = []
        ranges = tracks.range_m.copy()
        for i, position in enumerate(positions):
            if position is None:
                continue
            track_id = int(tracks.track_id[i])
            ranges[i] = position.range_m
            speed = self.velocity(track_id, position.centroid_lidar, stamp_ns)
            places.append(TrackPlace(track_id, position.centroid_lidar, position.range_m, speed))
        self.forget_all_but({int(t) for t in tracks.track_id})
        return tracks.with_columns(range_m=ranges), places

    def velocity(self, track_id: int, position: FloatArray, stamp_ns: int) -> float | None:
        """The track's 3D speed (m/s) once enough positions are known."""
        estimator = self.velocities.setdefault(track_id, VelocityEstimator(self.velocity_config))
        v = estimator.update(position, stamp_ns)
        return None if v is None else float(np.linalg.norm(v))

    def forget_all_but(self, live: set[int]) -> None:
        for track_id in set(self.velocities) - live:
            del self.velocities[track_id]
