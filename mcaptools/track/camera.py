"""The tracking stage of one camera: its tracker, its optical flow, and where its tracks are
in 3D (range, position and speed from the LiDAR points in their boxes).

Where the camera is blind (night, far), a track only depth boxes have updated is reported
(source DEPTH) on the LiDAR's word alone once it has kept a person's 3D shape over several
frames: located in frames in a row that span `LidarOnlyConfig.min_span_s` (3 at 10 Hz, 2 at
2 Hz), its height (the box's height at its range) within a person's and steady, and its
speed over the ground (in the world-fixed frame of the log's odometry, `Rig.world_from`) a
walking one. Temporal and 3D consistency stand in for the camera's confirmation."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from mcaptools.depth import focal_lengths, projection_matrix
from mcaptools.errors import UsageError
from mcaptools.fuse import FrameDetections
from mcaptools.track.flow import BoxFlow, FlowConfig
from mcaptools.track.position3d import (
    PositionConfig,
    VelocityConfig,
    VelocityEstimator,
    box_positions,
)
from mcaptools.track.tracker import Ground, Spot, Tracker, TrackerConfig
from mcaptools.types import (
    Boxes,
    BoxSource,
    CameraCalibration,
    CameraFrame,
    Float32Array,
    FloatArray,
    UInt8Array,
)
from mcaptools.units import NS_PER_S

ScanView = tuple[Float32Array, FloatArray, CameraCalibration, int, FloatArray]
"""A frame's scan as the camera sees it: the points (N, 3), LiDAR -> camera (4, 4), the
calibration, the scan's stamp and world <- LiDAR (4, 4) at it."""


@dataclass(frozen=True)
class LidarOnlyConfig:
    """When a track no camera box has updated is reported on its LiDAR evidence alone."""

    enabled: bool = True
    min_frames: int = 2
    """Fewest frames in a row the track must be located in (its box holding a LiDAR
    cluster)..."""
    min_span_s: float = 0.15
    """...and the time they must span (s), the speed over the ground read from the same
    frames (`VelocityConfig` with these two in place of its own): 3 frames at 10 Hz, as 3
    frames were counted before, 2 at 2 Hz (nuScenes keyframes), where 3 frames were a
    second, longer than the LiDAR sees many a pedestrian. The checks are made on the fewest
    newest frames that meet both. Measured (docs/history.md "Tracker rules as they came in":
    "LiDAR-only checks over a time"; simulated seeds 100-102 at 2 Hz, 30 frames, day and
    night, IoU 0.5): the bundled SSDLite's tracks 59 TP / 6 FP -> 63 / 6; the tests' YOLOv8,
    10 Hz (seeds 900, the samples) and nuScenes scene-0523 unchanged."""
    height_m: tuple[float, float] = (1.0, 2.1)
    """Least and most height (m) of a person: the box's height in pixels times its range
    over the focal length, every frame."""
    max_height_spread_m: float = 0.35
    """Most difference between the tallest and shortest of those heights: a fragment of a
    car or a wall seen from a moving vehicle grows and shrinks; a person stays a person."""
    confirmed_score: float = 0.72
    """Least score of a track so confirmed: the precision measured for such tracks, as the
    score calibrations measure it. Simulated seeds 300-303 (day and night, 40 frames; the
    calibration logs), default pipeline, bundled detector: 33 of 45 DEPTH track boxes lay on
    a pedestrian, (33 + 1) / (45 + 2) = 0.72. Their boxes' own calibrated scores (0.22-0.6)
    said how often the LiDAR alone is right in one frame, not after these checks. Since
    `GeometricConfig.min_headroom_m` all 55 such boxes lie on a pedestrian and the
    DEPTH boxes' own scores are 0.93 (the refitted LiDAR calibration), so the floor seldom
    acts; raising it to what it measures now (0.93 or 56 / 57 = 0.98) ranked the lag-filled
    boxes worse on the paper-table logs (night Kalman LAMR 58.7% -> 59.2% / 60.6%): kept."""
    max_speed_mps: float = 3.0
    """Fastest speed over the ground of a walking (or jogging) person. In a log without
    odometry speeds are relative to the vehicle, so a moving vehicle sees standing things
    move and this rejects them (a safe failure: no LiDAR-only track, not a false one)."""

    def __post_init__(self) -> None:
        if self.min_frames < 1:
            raise UsageError(f"LidarOnlyConfig.min_frames must be >= 1, got {self.min_frames}")
        if not self.min_span_s >= 0:
            raise UsageError(f"LidarOnlyConfig.min_span_s must be >= 0, got {self.min_span_s}")

    @property
    def min_span_ns(self) -> int:
        return round(self.min_span_s * NS_PER_S)


def box_height_m(box: FloatArray, range_m: float, calib: CameraCalibration) -> float:
    """The height in metres at `range_m` of a box [x_min, y_min, x_max, y_max] in the image
    of `calib`: its rows times the range over the focal length fy (down the image)."""
    _, fy = focal_lengths(calib)
    return float(box[3] - box[1]) * range_m / fy


class LidarEvidence:
    """The 3D facts of one depth-only track, frame by frame, and whether they make a person."""

    def __init__(self, config: LidarOnlyConfig, velocity: VelocityConfig) -> None:
        self.config = config
        self.frames: list[tuple[int, float]] = []
        """(stamp, height) of the frames the checks are made on."""
        self.velocity = VelocityEstimator(
            replace(velocity, min_samples=config.min_frames, min_span_s=config.min_span_s)
        )

    @property
    def heights(self) -> list[float]:
        return [h for _, h in self.frames]

    def add(self, stamp_ns: int, world_position: FloatArray, height_m: float) -> bool:
        """One located frame; whether the track now passes every check."""
        cfg = self.config
        span_ns = cfg.min_span_ns
        self.frames.append((stamp_ns, height_m))
        while len(self.frames) > cfg.min_frames and stamp_ns - self.frames[1][0] >= span_ns:
            self.frames.pop(0)  # the newer frames meet both on their own
        speed = self.velocity.update(world_position, stamp_ns)
        if len(self.frames) < cfg.min_frames or stamp_ns - self.frames[0][0] < span_ns:
            return False
        low, high = cfg.height_m
        if not all(low <= h <= high for h in self.heights):
            return False
        if max(self.heights) - min(self.heights) > cfg.max_height_spread_m:
            return False
        return speed is not None and float(np.linalg.norm(speed)) <= cfg.max_speed_mps


@dataclass(frozen=True)
class TrackPlace:
    """Where a track is in 3D: the centroid (3,) of the LiDAR cluster in its box, in the
    LiDAR frame, its range (m), and its speed (m/s) once enough positions are known: over the
    ground where the log has the vehicle's odometry (`Rig.world_from`), else relative to the
    vehicle."""

    track_id: int
    centroid_lidar: FloatArray
    range_m: float
    speed_mps: float | None
    world_m: FloatArray
    """The centroid (3,) in the world-fixed frame (the LiDAR's own without odometry)."""


class CameraTracking:
    """The tracking state of one camera: its tracker, its optical flow, the previous image,
    and a 3D velocity estimator per track."""

    def __init__(
        self,
        tracker: TrackerConfig,
        flow: FlowConfig,
        position: PositionConfig | None = None,
        velocity: VelocityConfig | None = None,
        lidar_only: LidarOnlyConfig | None = None,
    ) -> None:
        self.tracker = Tracker(tracker)
        self.lidar_only = lidar_only or LidarOnlyConfig()
        self.evidence: dict[int, LidarEvidence] = {}
        self.flow = BoxFlow(flow)
        self.position = position or PositionConfig()
        self.velocity_config = velocity or VelocityConfig()
        self.previous: UInt8Array | None = None
        self.velocities: dict[int, VelocityEstimator] = {}

    def track(
        self, frame: CameraFrame, found: FrameDetections, scan: ScanView | None = None
    ) -> Boxes:
        """Predict, measure optical flow in each track's previous box, update (RGB, depth;
        with the frame's scan, where its boxes stand in the world: the ground rounds)."""
        flow: dict[int, tuple[float, float]] = {}
        last = self.tracker.last_boxes()
        previous_stamp = self.tracker.stamp_ns
        same_size = self.previous is not None and self.previous.shape == frame.rgb.shape
        if self.previous is not None and same_size and last and previous_stamp is not None:
            dt_s = (frame.stamp_ns - previous_stamp) / NS_PER_S
            if 0 < dt_s <= self.flow.config.max_gap_s:
                ids = list(last)
                v, ok = self.flow.velocities(
                    self.previous, frame.rgb, np.array([last[i] for i in ids]), dt_s
                )
                flow = {i: (float(v[k, 0]), float(v[k, 1])) for k, i in enumerate(ids) if ok[k]}
        self.previous = frame.rgb
        ground = None
        if scan is not None:
            _, lidar_to_camera, calib, _, world_from_lidar = scan
            ground = self.ground(lidar_to_camera, calib, world_from_lidar)
        return self.tracker.update(
            frame.stamp_ns, found.rgb, found.depth, flow, found.weak_depth, ground
        )

    @staticmethod
    def ground(
        lidar_to_camera: FloatArray, calib: CameraCalibration, world_from_lidar: FloatArray
    ) -> Ground:
        """Where boxes of this frame stand: each box's centre taken back into the world at
        its range (the z-depth the LiDAR gave it), through the projection the depth image
        is made with."""
        m = projection_matrix(lidar_to_camera, calib)
        to_lidar = np.linalg.inv(m[:, :3])
        rotation, shift = world_from_lidar[:3, :3], world_from_lidar[:3, 3]

        def spots(boxes: FloatArray, ranges: FloatArray) -> list[Spot | None]:
            xyxy = np.asarray(boxes, np.float64).reshape(-1, 4)
            r = np.asarray(ranges, np.float64).reshape(-1)
            pixels = np.stack([xyxy[:, 0::2].mean(1), xyxy[:, 1::2].mean(1), np.ones(len(r))], 1)
            lidar = (r[:, None] * pixels - m[:, 3]) @ to_lidar.T
            world = lidar @ rotation.T + shift
            return [Spot(w, float(d)) if d > 0 else None for w, d in zip(world, r, strict=True)]

        return spots

    def locate(
        self,
        tracks: Boxes,
        points: Float32Array,
        lidar_to_camera: FloatArray,
        calib: CameraCalibration,
        stamp_ns: int,
        world_from_lidar: FloatArray | None = None,
    ) -> tuple[Boxes, list[TrackPlace]]:
        """Each track's range and 3D position from the scan's points in its box (the nearest
        coherent cluster), and its speed: the tracks with that range in place of the
        detector's, and the places of those located. `world_from_lidar` (4, 4): the frame
        speeds are measured in (default: the LiDAR's own)."""
        world = np.eye(4) if world_from_lidar is None else world_from_lidar
        lidar_seen = np.isin(tracks.source, (BoxSource.FUSED, BoxSource.DEPTH))
        nearest = np.where(
            lidar_seen & (tracks.range_m > 0), tracks.range_m - self.position.occluder_gap_m, 0.0
        )
        positions = box_positions(
            points, lidar_to_camera, calib, tracks.xyxy, self.position, nearest
        )
        places = []
        ranges = tracks.range_m.copy()
        for i, position in enumerate(positions):
            if position is None:
                continue
            track_id = int(tracks.track_id[i])
            ranges[i] = position.range_m
            in_world = world[:3, :3] @ position.centroid_lidar + world[:3, 3]
            speed = self.velocity(track_id, in_world, stamp_ns)
            places.append(
                TrackPlace(track_id, position.centroid_lidar, position.range_m, speed, in_world)
            )
        self.forget_all_but({int(t) for t in tracks.track_id})
        return tracks.with_columns(range_m=ranges), places

    def confirm_by_lidar(
        self,
        points: Float32Array,
        lidar_to_camera: FloatArray,
        calib: CameraCalibration,
        stamp_ns: int,
        world_from_lidar: FloatArray,
    ) -> Boxes:
        """Weighs the 3D evidence of the depth-only tracks of this frame (`LidarOnlyConfig`),
        confirms those that pass; the frame's reported tracks with them."""
        candidates = self.tracker.depth_only() if self.lidar_only.enabled else {}
        ids = list(candidates)
        if ids:
            boxes = np.array([candidates[i] for i in ids])
            positions = box_positions(points, lidar_to_camera, calib, boxes, self.position)
            for track_id, box, position in zip(ids, boxes, positions, strict=True):
                if position is None:
                    self.evidence.pop(track_id, None)  # not located: the run starts again
                    continue
                height_m = box_height_m(box, position.range_m, calib)
                where = world_from_lidar[:3, :3] @ position.centroid_lidar
                where = where + world_from_lidar[:3, 3]
                evidence = self.evidence.setdefault(
                    track_id, LidarEvidence(self.lidar_only, self.velocity_config)
                )
                if evidence.add(stamp_ns, where, height_m):
                    self.tracker.confirm(track_id, self.lidar_only.confirmed_score)
        for track_id in set(self.evidence) - set(ids):
            del self.evidence[track_id]  # confirmed, or no longer a depth-only candidate
        return self.tracker.report()

    def velocity(self, track_id: int, position: FloatArray, stamp_ns: int) -> float | None:
        """The track's 3D speed (m/s) once enough positions are known."""
        estimator = self.velocities.setdefault(track_id, VelocityEstimator(self.velocity_config))
        v = estimator.update(position, stamp_ns)
        return None if v is None else float(np.linalg.norm(v))

    def forget_all_but(self, live: set[int]) -> None:
        for track_id in set(self.velocities) - live:
            del self.velocities[track_id]
