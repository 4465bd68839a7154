"""The tracking stage of one camera: its tracker, its optical flow and the 3D velocities."""

from __future__ import annotations

import numpy as np

from mcaptools.fuse import FrameDetections
from mcaptools.track.flow import BoxFlow, FlowConfig
from mcaptools.track.position3d import VelocityEstimator
from mcaptools.track.tracker import Tracker, TrackerConfig
from mcaptools.types import Boxes, CameraFrame, FloatArray, UInt8Array


class CameraTracking:
    """The tracking state of one camera: its tracker, its optical flow, the previous image,
    and a 3D velocity estimator per track."""

    def __init__(self, tracker: TrackerConfig, flow: FlowConfig) -> None:
        self.tracker = Tracker(tracker)
        self.flow = BoxFlow(flow)
        self.previous: UInt8Array | None = None
        self.velocities: dict[int, VelocityEstimator] = {}

    def track(self, frame: CameraFrame, found: FrameDetections) -> Boxes:
        """Predict, measure optical flow in each track's previous box, update (RGB, depth)."""
        flow: dict[int, tuple[float, float]] = {}
        last = self.tracker.last_boxes()
        previous_stamp = self.tracker.stamp_ns
        same_size = self.previous is not None and self.previous.shape == frame.rgb.shape
        if self.previous is not None and same_size and last and previous_stamp is not None:
            dt_s = (frame.stamp_ns - previous_stamp) / 1e9
            if dt_s > 0:
                ids = list(last)
                v, ok = self.flow.velocities(
                    self.previous, frame.rgb, np.array([last[i] for i in ids]), dt_s
                )
                flow = {i: (float(v[k, 0]), float(v[k, 1])) for k, i in enumerate(ids) if ok[k]}
        self.previous = frame.rgb
        return self.tracker.update(frame.stamp_ns, found.rgb, found.depth, flow)

    def velocity(self, track_id: int, position: FloatArray, stamp_ns: int) -> float | None:
        """The track's 3D speed (m/s) once enough positions are known."""
        estimator = self.velocities.setdefault(track_id, VelocityEstimator())
        v = estimator.update(position, stamp_ns)
        return None if v is None else float(np.linalg.norm(v))

    def forget_all_but(self, live: set[int]) -> None:
        for track_id in set(self.velocities) - live:
            del self.velocities[track_id]
