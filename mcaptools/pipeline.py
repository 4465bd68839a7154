"""Wires the stages of ped-annotate; the only module that knows all of them.

Per log: read (survey, then stream every record in log-time order, copying it to OUT) -> sync
(each camera frame paired with the LiDAR scan nearest in stamp). Per camera frame (`_Run.process`):
depth (the scan projected into the camera: x_s) -> detect (one detector call for the camera
image and x_s, or LiDAR clusters; `fuse.py`) -> track (Kalman filters fed by both sensors and
optical flow; `track/`) -> write (the channels of `annotations.py`). `rig.py` finds each
frame's calibration and LiDAR -> camera transform, `sensors.py` the topics, `report.py` what
the run found.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from mcaptools import depth, interrupt
from mcaptools.annotations import AnnotationChannels
from mcaptools.detect import NO_DETECTOR, Detector, DetectorConfig, Views, detect_together, loader
from mcaptools.detect.band import band_rows, ground_height_m, near_range_m, whole_scale
from mcaptools.detect.geometric import (
    Cluster,
    GeometricConfig,
    boxes_from_clusters,
    detect_geometric,
    geometric_clusters,
)
from mcaptools.detect.guided import (
    GuidedConfig,
    calibrated,
    lidar_calibration,
    shape_score,
    widened,
)
from mcaptools.detect.tiling import tiled_views
from mcaptools.errors import InputError, UsageError
from mcaptools.fuse import (
    FrameDetections,
    FusionConfig,
    both_views,
    frame_detections,
    guided_detections,
    guided_views,
    lidar_sized,
    resolved_depth_detector,
)
from mcaptools.io.atomic import atomic_output
from mcaptools.io.decode import Decoded
from mcaptools.io.encode import outputs
from mcaptools.io.encode.outputs import ROS2, OutputEncoding, output_encoding
from mcaptools.io.read import LogReader, LogSurvey, RawMessage, ReorderConfig, StreamItem
from mcaptools.io.sync import ScanMatcher, SyncConfig, SyncedPair
from mcaptools.io.write import AnnotatedWriter, RunInfo
from mcaptools.readahead import read_ahead
from mcaptools.report import (
    CameraStats,
    RunReport,
    damage_first,
    decoder_warnings,
    late_warnings,
    lost_summary,
    record_losses,
)
from mcaptools.rig import CameraView, Rig
from mcaptools.sensors import Sensors, select_sensors
from mcaptools.track.camera import CameraTracking, LidarOnlyConfig, TrackPlace
from mcaptools.track.flow import FlowConfig
from mcaptools.track.identity import CrossCameraConfig, PedestrianIds
from mcaptools.track.lag import HeldFrame, LaggedTracks
from mcaptools.track.position3d import PositionConfig, VelocityConfig
from mcaptools.track.tracker import TrackerConfig, in_view, same_pedestrian
from mcaptools.types import (
    Boxes,
    BoxSource,
    CameraCalibration,
    CameraFrame,
    Float32Array,
    FloatArray,
    ImageHeader,
    LidarScan,
)

READ_AHEAD = 8


@dataclass(frozen=True)
class _Written:
    """What a camera frame writes beside its tracks: its detections, and where its located
    tracks are in 3D (their cubes)."""

    frame: Frame
    found: FrameDetections
    places: list[TrackPlace]
    lidar_frame: str


"""Records read and decoded ahead of the frame being worked on (`mcaptools.readahead`): two
or three frames' messages (an image, a scan, transforms). 16 measured no faster on KITTI raw
and held ~15 MB more."""
ProgressFn = Callable[[int, int], None]
"""progress(camera frames done, camera frames in the log)."""
Frame = CameraFrame | ImageHeader
"""A camera message as a run sees it: with its pixels when a stage needs them, else its header."""


@dataclass(frozen=True)
class PipelineConfig:
    """Every option of a ped-annotate run; recorded in the output's metadata."""

    cameras: tuple[str, ...] = ()
    """Camera image topics to process; empty = every image topic with a calibration."""
    lidar: str | None = None
    """LiDAR topic; None = the only point-cloud topic of the log."""
    sync: SyncConfig = field(default_factory=SyncConfig)
    reorder: ReorderConfig = field(default_factory=ReorderConfig)
    depth_max_range_m: float = 80.0
    """Range that maps to the end of the grey and jet scales."""
    range_rows: int | None = None
    """Rows (elevation bins) of the range image; None = fitted to the first scan."""
    range_cols: int | None = None
    """Columns (azimuth bins) of the range image; None = fitted to the first scan."""
    only_annotations: bool = False
    """Write the new channels alone (a sidecar), not the copy of the input."""
    output_encoding: str = "auto"
    """The new channels' encoding: protobuf (Foxglove schemas), ros2 (CDR, ros2msg), or auto
    (ros2 for a log whose cameras are ROS 2 messages, so a ROS 2 bag stays one)."""
    detector: str = "ssdlite"
    """ssdlite (the bundled detector), a path to YOLO weights, or none (depth images only)."""
    detector_config: DetectorConfig = field(default_factory=DetectorConfig)
    person_class: int | None = None
    """Class index of people in the user's YOLO model; None = found by name in its metadata."""
    fusion: FusionConfig = field(default_factory=FusionConfig)
    geometric: GeometricConfig = field(default_factory=GeometricConfig)
    """The LiDAR-cluster depth detector (`fusion.depth_detector == "geometric"`, and the
    proposals of "guided")."""
    guided: GuidedConfig = field(default_factory=GuidedConfig)
    """How guided detection judges the proposals (`fusion.depth_detector == "guided"`)."""
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    flow: FlowConfig = field(default_factory=FlowConfig)
    position: PositionConfig = field(default_factory=PositionConfig)
    """How a track's range and 3D position come from the LiDAR points in its box."""
    velocity: VelocityConfig = field(default_factory=VelocityConfig)
    """How a track's 3D speed comes from its positions."""
    lidar_only: LidarOnlyConfig = field(default_factory=LidarOnlyConfig)
    """When a track only the LiDAR has seen is reported (`track.camera`)."""
    cross_camera: CrossCameraConfig = field(default_factory=CrossCameraConfig)
    """When two cameras' tracks are one pedestrian: one id, one cube (`track.identity`)."""
    track_lag: int = 2
    """Frames a camera frame's tracks wait before they are written, so that a track confirmed
    within them is reported from its first frame (`track.lag`; 0: written as tracked). Measured
    (docs/history.md "Tracker rules as they came in": "Tracks reported from their first frame"):
    paper-table Kalman LAMR 71.0% -> 69.5% (lag 1 69.6%, 3 69.3%) at the same precision; the
    samples' tracks day 16 -> 18 of 43 true, night 5 -> 7 of 29."""

    def __post_init__(self) -> None:
        if self.track_lag < 0:
            raise UsageError(f"track lag must be >= 0 frames, got {self.track_lag}")
        if self.output_encoding not in outputs.ENCODING_CHOICES:
            choices = ", ".join(outputs.ENCODING_CHOICES)
            raise UsageError(f"output encoding {self.output_encoding!r}: expected one of {choices}")

    @property
    def detects(self) -> bool:
        return self.detector != NO_DETECTOR

    @property
    def needs_pixels(self) -> bool:
        """Whether a stage of the run reads camera pixels: the detector does. Without it (the
        depth stage needs only the image's stamp and frame) images are decoded to their
        `ImageHeader`s: decoding a 1242x375 PNG costs ~10 ms a frame."""
        return self.detects

    @property
    def needs_lidar(self) -> bool:
        """A run that detects also runs on a camera-only log (then on the camera alone);
        a depth-only run (no detector) needs a LiDAR."""
        return not self.detects

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class _Stages:
    """Wall time per stage, accumulated (from the read-ahead thread too)."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self._lock = threading.Lock()

    @contextmanager
    def __call__(self, name: str) -> Iterator[None]:
        start = time.perf_counter()
        try:
            yield
        finally:
            spent = time.perf_counter() - start
            with self._lock:
                self.seconds[name] = self.seconds.get(name, 0.0) + spent

    def timed(self, name: str, items: Iterator[Any]) -> Iterator[Any]:
        while True:
            with self(name):
                item = next(items, None)
            if item is None:
                return
            yield item


@dataclass(frozen=True)
class _RangedScan:
    """A decoded scan and its range image (`_Run.decode`)."""

    scan: LidarScan
    range_image: Float32Array


@dataclass
class _ScanMemo:
    """What the run works out once per scan, for every camera paired with it: its clusters
    and their shape scores (`scored_clusters`), the ground's height under the LiDAR (`band`;
    in a 1-tuple: None is a scan with no ground found)."""

    key: tuple[str, int, int]
    clusters: tuple[list[Cluster], list[float]] | None = None
    ground: tuple[float | None] | None = None
    views: dict[str, CameraView] = field(default_factory=dict)
    """The view of each camera paired with the scan so far, by topic: its clusters are of the
    points near them (`GuidedConfig.view_margin_m`), made again when another camera joins
    (not for the same camera's next frame: the margin holds what it moved)."""

    def see(self, views: dict[str, CameraView]) -> None:
        """The cameras of a group paired with the scan: clusters made before for other cameras
        only are made again."""
        new = {topic: v for topic, v in views.items() if topic not in self.views}
        if new:
            self.views.update(new)
            self.clusters = None


class _Run:
    """One run: the reader, the rig, the matcher, a tracker per camera, the channels."""

    def __init__(
        self,
        reader: LogReader,
        survey: LogSurvey,
        sensors: Sensors,
        config: PipelineConfig,
        writer: AnnotatedWriter,
        encoding: OutputEncoding,
        report: RunReport,
        stages: _Stages,
        detector: Detector | None,
    ) -> None:
        self.reader, self.sensors, self.config = reader, sensors, config
        self.writer, self.report, self.stages, self.detector = writer, report, stages, detector
        tracks = detector is not None and config.fusion.fusion == "kalman"
        self.rig = Rig(survey, sensors, detects=detector is not None, warnings=report.warnings)
        self.matcher: ScanMatcher[Frame] = ScanMatcher(config.sync)
        self.channels = AnnotationChannels(
            writer, sensors, encoding, detects=detector is not None, tracks=tracks
        )
        self.trackers = (
            {
                c: CameraTracking(
                    config.tracker, config.flow, config.position, config.velocity, config.lidar_only
                )
                for c in sensors.cameras
            }
            if tracks
            else {}
        )
        self.lagged: dict[str, LaggedTracks[_Written]] = {
            c: LaggedTracks(
                config.track_lag,
                config.tracker.feet_from_lidar,
                config.tracker.feet_max_gap_s,
            )
            for c in self.trackers
        }
        """Each camera's tracked frames waiting `track_lag` frames to be written."""
        self.identities = PedestrianIds(list(self.trackers), config.cross_camera)
        """The run's pedestrian ids: one per pedestrian across cameras (`track.identity`)."""
        self.written: dict[str, set[int]] = {c: set() for c in self.trackers}
        """Each camera's track ids written in its last written frame (`without_repeats`)."""
        self.fusion = replace(
            config.fusion,
            depth_detector=resolved_depth_detector(config.fusion.depth_detector),
        )
        """The fusion config with `depth_detector` auto resolved for the run's detector."""
        self.guided = config.guided.resolved(bundled=config.detector == loader.BUNDLED)
        """The guided config with its tiles auto resolved for the run's detector."""
        guided = self.fusion.depth_detector == "guided"
        self.lidar_calibration = (
            lidar_calibration(config.guided.lidar_calibration) if guided else None
        )
        """The LiDAR-only DEPTH boxes' shape-score calibration (guided detection only)."""
        self.range_config: depth.RangeImageConfig | None = None
        self._scan_memo: _ScanMemo | None = None
        """What was worked out of the last scan (`scan_memo`)."""
        for camera in sensors.cameras:
            report.cameras[camera] = CameraStats()

    def wanted(self, message: RawMessage) -> bool:
        """Whether the run decodes this message (its cameras, LiDAR, calibrations, transforms)."""
        channel = self.reader.channel(message.channel_id)
        if channel is None:
            return False
        topic = channel.topic
        return (
            topic in self.sensors.cameras
            or topic == self.sensors.lidar
            or topic in self.rig.calibration_topics
            or channel.kind == "transforms"
        )

    def decode(self, item: StreamItem) -> Decoded | ImageHeader | _RangedScan | None:
        """A record as the run reads it: decoded where the run wants it, else None; a scan
        with its range image (run in the read-ahead thread, `_stream_through`: the range
        image needs the scan alone, and the frame's own work waits for none of it)."""
        if not isinstance(item, RawMessage) or not self.wanted(item):
            return None
        with self.stages("decode"):
            decoded = self.reader.decode_as(item, self.config.needs_pixels)
        if isinstance(decoded, LidarScan):
            with self.stages("depth"):
                if self.range_config is None:
                    self.range_config = self.fit_range_image(decoded)
                return _RangedScan(decoded, depth.range_image(decoded.points, self.range_config))
        return decoded

    def route(
        self, message: RawMessage, decoded: Decoded | ImageHeader | _RangedScan | None
    ) -> list[SyncedPair[Frame]]:
        """Feeds a decoded message (`decoded`: what `decode` made of it; None for one the run
        does not need or could not decode) to its stage; the camera frames it resolves
        (paired with a scan, or known to have none)."""
        channel = self.reader.channel(message.channel_id)
        if decoded is None or channel is None:
            return self.matcher.advance(message.log_time_ns)
        topic = channel.topic
        if isinstance(decoded, _RangedScan):
            self.report.scans += 1
            with self.stages("write"):
                self.channels.range_image(decoded.scan, decoded.range_image)
            decoded = decoded.scan
        with self.stages("sync"):
            if isinstance(decoded, (CameraFrame, ImageHeader)):
                self.report.cameras[topic].frames += 1
                if not self.rig.has_depth(topic):
                    return [SyncedPair(decoded, None, None)]
                return self.matcher.add_camera(decoded)
            if isinstance(decoded, LidarScan):
                return self.matcher.add_scan(decoded)
            if isinstance(decoded, CameraCalibration):
                self.rig.add_calibration(topic, decoded)
            elif isinstance(decoded, list):
                self.rig.add_transforms(decoded)
            return self.matcher.advance(message.log_time_ns)

    def process(self, pairs: list[SyncedPair[Frame]]) -> None:
        """Camera frames resolved together, as the method goes: depth; detect, the frames
        paired with one scan (a synchronized camera group) in ONE detector call; track;
        write (each frame's tracks once `track_lag` newer frames could confirm more of them:
        `track.lag`)."""
        for group in scan_groups(pairs):
            views = [self.view(pair) for pair in group]
            if group[0].scan is not None:
                paired = zip(group, views, strict=True)
                seen = {p.camera.topic: v for p, v in paired if v is not None}
                self.scan_memo(group[0].scan).see(seen)
            detecting = []
            for pair, view in zip(group, views, strict=True):
                frame, scan = pair.camera, pair.scan
                x_s = self.depth_image(frame, scan, view) if view is not None else None
                if self.detector is not None and isinstance(frame, CameraFrame):
                    detecting.append((frame, scan, view, self.detect(frame, x_s, scan, view)))
            if not detecting:
                continue
            assert self.detector is not None
            with self.stages("detect"):
                found = detect_together(self.detector, [steps for *_, steps in detecting])
            for (frame, scan, view, _), boxes in zip(detecting, found, strict=True):
                self.tracked(frame, boxes, scan, view)

    def tracked(
        self,
        frame: CameraFrame,
        found: FrameDetections,
        scan: LidarScan | None,
        view: CameraView | None,
    ) -> None:
        """A detected frame tracked, and written when its lag allows."""
        tracked = self.track(frame, found, scan, view)
        height, width = frame.rgb.shape[:2]
        # what the writing needs of the frame: not its pixels, held for `track_lag` frames
        header = ImageHeader(
            frame.topic, frame.frame_id, frame.stamp_ns, frame.log_time_ns, width, height
        )
        if tracked is None:
            self.write(_Written(header, found, [], ""), None)
            return
        tracks, tentative, places, lidar_frame = tracked
        written = _Written(header, found, places, lidar_frame)
        for ready in self.lagged[frame.topic].push(
            HeldFrame(frame.log_time_ns, tracks, tentative, written)
        ):
            self.write(ready.payload, ready.tracks)

    def write(self, w: _Written, tracks: Boxes | None) -> None:
        """A frame's detections, tracks (None: not tracked) and their cubes, the drawing of
        both, and their counts."""
        stats = self.report.cameras[w.frame.topic]
        stats.count_detections(w.found.fused.source)
        with self.stages("write"):
            if tracks is not None:
                tracks, places = self.identities.assign(
                    w.frame.topic, w.frame.stamp_ns, tracks, w.places
                )
                tracks, w = self.without_repeats(tracks, replace(w, places=places))
                stats.count_tracks(tracks.track_id)
                self.channels.tracks(w.frame, tracks, w.places, w.lidar_frame)
            self.channels.detections(w.frame, w.found, tracks)

    def without_repeats(self, tracks: Boxes, w: _Written) -> tuple[Boxes, _Written]:
        """The frame's tracks less those repeating a better one (`same_pedestrian`, the
        tracks written in the camera's last frame its `first`), and its places less theirs."""
        cfg = self.trackers[w.frame.topic].tracker.config
        before = self.written[w.frame.topic]
        first = np.array([int(t) in before for t in tracks.track_id], bool)
        repeat = same_pedestrian(
            tracks, cfg.repeat_overlap, cfg.repeat_range_gap_m, cfg.repeat_without_range, first
        )
        self.written[w.frame.topic] = {int(t) for t in tracks.track_id[~repeat]}
        if not repeat.any():
            return tracks, w
        gone = set(tracks.track_id[repeat].tolist())
        places = [p for p in w.places if p.track_id not in gone]
        return tracks.take(np.flatnonzero(~repeat)), replace(w, places=places)

    def flush_held(self) -> None:
        """The frames still held (the end of the log)."""
        for camera, lagged in self.lagged.items():
            for held in lagged.flush(self.trackers[camera].tracker.cut_short()):
                self.write(held.payload, held.tracks)

    def watermark(self) -> int | None:
        """The log time of the oldest frame whose annotations are still to come: one the
        matcher has not paired yet, or one held for `track_lag`; None when none is."""
        times = [self.matcher.pending_log_time_ns]
        times += [lagged.oldest_log_time_ns for lagged in self.lagged.values()]
        known = [t for t in times if t is not None]
        return min(known) if known else None

    # --- the steps ---

    def view(self, pair: SyncedPair[Frame]) -> CameraView | None:
        """The calibration and LiDAR -> camera transform of a frame paired with a scan, or
        None (unpaired, or no way to project); counted in the camera's statistics."""
        frame, stats = pair.camera, self.report.cameras[pair.camera.topic]
        view = None
        if pair.scan is not None and pair.skew_ns is not None:
            with self.stages("depth"):
                view = self.rig.view(frame, pair.scan)
        if view is None or pair.skew_ns is None:
            stats.unpaired += int(self.sensors.lidar is not None)
            return None
        stats.paired += 1
        stats.skew.add(pair.skew_ns)
        return view

    def depth_image(self, frame: Frame, scan: LidarScan | None, view: CameraView) -> Float32Array:
        """x_s: the scan projected into the camera (nearest point wins), written with its
        colour view."""
        assert scan is not None
        with self.stages("depth"):
            x_s = depth.project_to_camera(scan.points, view.lidar_to_camera, view.calibration)
            colour = depth.depth_to_jet(x_s, self.config.depth_max_range_m)
        with self.stages("write"):
            self.channels.depth(frame, x_s, colour)
        return x_s

    def detect(
        self,
        frame: CameraFrame,
        x_s: Float32Array | None,
        scan: LidarScan | None,
        view: CameraView | None,
    ) -> Views[FrameDetections]:
        """RGB and depth boxes of one frame, from one detector call, and their fusion, as
        steps (`detect.Views`: the frames of a camera group share the call)."""
        assert self.detector is not None
        fusion = self.fusion
        camera_only = fusion.fusion == "rgb" or x_s is None
        focal_px = depth.focal_lengths(view.calibration) if view is not None else None
        if not camera_only and fusion.depth_detector == "image" and x_s is not None:
            rgb, depth_boxes = yield from both_views(frame.rgb, x_s, fusion)
        elif (
            not camera_only
            and fusion.depth_detector == "guided"
            and scan is not None
            and view is not None
        ):
            proposals = self.proposals(scan, view)
            band = self.band(frame, scan, view) if self.guided.tiles == "band" else None
            size = self.detector.input_size
            judged = yield from guided_views(
                frame.rgb, proposals, fusion, self.guided, x_s, focal_px, band, size
            )
            return guided_detections(calibrated(judged, self.lidar_calibration), x_s, fusion)
        else:
            (rgb,) = yield from tiled_views([frame.rgb], fusion.tile)
            rgb = rgb.with_columns(source=BoxSource.RGB)
            depth_boxes = Boxes.empty()
            if not camera_only and scan is not None and view is not None:
                depth_boxes = self.detect_geometric(scan, view)
        if not camera_only:
            rgb = lidar_sized(rgb, x_s, focal_px, fusion)
        return frame_detections(rgb, depth_boxes, x_s, fusion)

    def detect_geometric(self, scan: LidarScan, view: CameraView) -> Boxes:
        up = self.rig.up(scan.frame_id)
        return detect_geometric(
            scan.points, view.lidar_to_camera, view.calibration, up, self.config.geometric
        )

    def proposals(self, scan: LidarScan, view: CameraView) -> Boxes:
        """The person-shaped clusters of the scan the camera sees, scored by shape."""
        up = self.rig.up(scan.frame_id)
        geometric = self.config.geometric
        clusters, scores = self.scored_clusters(scan, up)
        boxes, seen = boxes_from_clusters(
            scan.points, clusters, view.lidar_to_camera, view.calibration, up, geometric
        )
        if not len(boxes):
            return boxes
        score_of = {id(c): s for c, s in zip(clusters, scores, strict=True)}
        boxes = boxes.with_columns(score=[score_of[id(c)] for c in seen])
        return widened(boxes, view.calibration, self.guided.min_width_m)

    def band(self, frame: CameraFrame, scan: LidarScan, view: CameraView) -> tuple[int, int] | None:
        """The rows of the frame where a pedestrian too small for the detector's whole-image
        view can stand (`detect.band`), or None (no ground under the LiDAR in this scan)."""
        assert self.detector is not None
        up = self.rig.up(scan.frame_id)
        memo = self.scan_memo(scan)
        if memo.ground is None:
            memo.ground = (ground_height_m(scan.points, up),)
        (ground_m,) = memo.ground
        if ground_m is None:
            return None
        height, width = frame.rgb.shape[:2]
        scale = whole_scale(width, height, self.detector.input_size)
        fy = depth.focal_lengths(view.calibration)[1]
        cfg = self.guided.band
        near_m = near_range_m(fy, scale, cfg)
        return band_rows(view.lidar_to_camera, view.calibration, up, ground_m, near_m, cfg)

    def scored_clusters(self, scan: LidarScan, up: FloatArray) -> tuple[list[Cluster], list[float]]:
        """The scan's clusters and their shape scores, computed once per scan (every camera
        paired with it proposes from the same clusters)."""
        memo = self.scan_memo(scan)
        if memo.clusters is None:
            geometric = self.config.geometric
            within = None
            if math.isfinite(self.guided.view_margin_m) and memo.views:
                near = np.zeros(len(scan.points), bool)
                for v in memo.views.values():
                    margin = self.guided.view_margin_m
                    near |= depth.near_view(scan.points, v.lidar_to_camera, v.calibration, margin)
                within = np.flatnonzero(near)
            clusters = geometric_clusters(scan.points, up, geometric, within)
            unit = np.asarray(up, np.float64) / np.linalg.norm(up)
            scores = [
                shape_score(scan.points, c, unit, geometric, self.guided).score for c in clusters
            ]
            memo.clusters = (clusters, scores)
        return memo.clusters

    def scan_memo(self, scan: LidarScan) -> _ScanMemo:
        """The memo of `scan`: a new one when the scan is not the last one's."""
        key = (scan.topic, scan.stamp_ns, scan.log_time_ns)
        if self._scan_memo is None or self._scan_memo.key != key:
            self._scan_memo = _ScanMemo(key)
        return self._scan_memo

    def track(
        self,
        frame: CameraFrame,
        found: FrameDetections,
        scan: LidarScan | None,
        view: CameraView | None,
    ) -> tuple[Boxes, Boxes, list[TrackPlace], str] | None:
        """The camera's confirmed tracks after this frame, located in 3D where the scan
        allows, its tentative ones, the places of those located and the LiDAR's frame; None
        for a run that does not track, or a frame that came late."""
        if not self.trackers or self.late(frame):
            return None
        tracking = self.trackers[frame.topic]
        places: list[TrackPlace] = []
        with self.stages("track"):
            where = None
            if scan is not None and view is not None:
                world = self.rig.world_from(scan.frame_id, scan.stamp_ns)
                where = (scan.points, view.lidar_to_camera, view.calibration, scan.stamp_ns, world)
            tracks = tracking.track(frame, found, where)
            if where is not None:
                tracks = tracking.confirm_by_lidar(*where)
            height, width = frame.rgb.shape[:2]
            tracks = in_view(tracks, width, height, self.config.tracker.min_in_view)
            if where is not None and len(tracks):
                tracks, places = tracking.locate(tracks, *where)
        lidar_frame = scan.frame_id if scan is not None else ""
        return tracks, tracking.tracker.tentative(), places, lidar_frame

    def late(self, frame: CameraFrame) -> bool:
        """Whether `frame` is stamped before the camera's last tracked frame (the input is out
        of order beyond the reorder window): then it is counted, and not tracked."""
        last = self.trackers[frame.topic].tracker.stamp_ns
        if last is None or frame.stamp_ns >= last:
            return False
        self.report.cameras[frame.topic].late += 1
        return True

    def fit_range_image(self, scan: LidarScan) -> depth.RangeImageConfig:
        """The range image size: fitted to the first scan, with the rows/cols asked for."""
        fitted = depth.RangeImageConfig.for_points(
            scan.points, max_range_m=self.config.depth_max_range_m
        )
        return replace(
            fitted,
            rows=self.config.range_rows or fitted.rows,
            cols=self.config.range_cols or fitted.cols,
        )

    def check_usable(self) -> None:
        self.rig.check_usable(paired=any(c.paired for c in self.report.cameras.values()))


def annotate_log(
    in_path: Path,
    out_path: Path,
    config: PipelineConfig,
    progress: ProgressFn | None = None,
    detector: Detector | None = None,
) -> RunReport:
    """ped-annotate: reads IN, writes OUT (atomically) with the annotation channels.

    `detector` overrides the one `config.detector` names (for tests and embedding)."""
    start = time.perf_counter()
    stages = _Stages()
    reader = LogReader(in_path, config.reorder)
    with stages("read"):
        survey = reader.survey()
    try:
        sensors = select_sensors(survey, config.cameras, config.lidar, config.needs_lidar)
    except InputError as err:  # what the survey could not read first: it may be why
        if not reader.survey_damage:
            raise
        raise damage_first(in_path, reader.survey_damage, reader.survey_stop, err) from err
    if detector is None and config.detects:
        with stages("load"):
            detector = loader.load_detector(
                config.detector, config.detector_config, config.person_class
            )
    camera_encodings = [c.message_encoding for c in survey.channels if c.topic in sensors.cameras]
    encoding = output_encoding(outputs.resolve(config.output_encoding, camera_encodings))
    report = RunReport(
        in_path,
        out_path,
        sensors,
        mixed_encodings=survey.profile == "ros2"
        and encoding.message_encoding != ROS2.message_encoding
        and not config.only_annotations,
        input_bytes=survey.size_bytes,
    )
    if reader.lost_summary is not None:
        report.warnings.append(f"{in_path}: {lost_summary(reader.lost_summary)}")
    if config.detects:
        raw = loader.uncalibrated_warning(config.detector, config.detector_config.calibration)
        report.warnings += [raw] if raw else []
    total = sum(survey.count(c) for c in sensors.cameras)
    run_info = RunInfo(in_path, survey.size_bytes, config.to_dict())
    with (
        atomic_output(out_path, (in_path,)) as stream,
        AnnotatedWriter(
            stream,
            survey,
            run_info,
            only_annotations=config.only_annotations,
            sidecar_profile=encoding.sidecar_profile,
        ) as writer,
    ):
        run = _Run(reader, survey, sensors, config, writer, encoding, report, stages, detector)
        try:
            _stream_through(run, progress, total)
            record_losses(report, survey, reader)
            run.check_usable()
            if report.partial and report.frames == 0:  # nothing usable: no OUT
                raise InputError(
                    f"{in_path}: no camera frame could be read",
                    "no camera frame could be read, so there is nothing to annotate",
                )
        except InputError as err:  # unusable after all: what could not be read, first
            record_losses(report, survey, reader)
            if not report.partial:
                raise
            raise damage_first(in_path, report.lost(False), report.stop, err) from err
        with stages("write"):
            writer.finish(
                {
                    "status": "partial" if report.partial else "done",
                    "lost": "; ".join(report.lost()),
                }
            )
    report.warnings += late_warnings(report, config.reorder) + decoder_warnings(in_path, reader)
    report.stage_s = stages.seconds
    report.output_bytes = out_path.stat().st_size
    report.wall_s = time.perf_counter() - start
    return report


def _stream_through(run: _Run, progress: ProgressFn | None, total: int) -> None:
    """Every record of the input through the run: copied, routed, frames processed."""
    stages, writer = run.stages, run.writer
    done = 0
    records = stages.timed("read", run.reader.stream())
    # Ahead only where pixels are decoded: a depth-only run decodes image headers alone, and
    # reading ahead measured no faster there (docs/experiments.md).
    decoded_records = (
        read_ahead(records, run.decode, READ_AHEAD)
        if run.config.needs_pixels
        else ((item, run.decode(item)) for item in records)
    )
    for item, decoded in decoded_records:
        interrupt.check()
        with stages("write"):
            writer.copy(item)
        pairs = run.route(item, decoded) if isinstance(item, RawMessage) else []
        run.process(pairs)
        done += len(pairs)
        if pairs and progress is not None:
            progress(done, total)
        with stages("write"):
            writer.flush_before(run.watermark())
    last = run.matcher.finish()
    run.process(last)
    done += len(last)
    run.flush_held()
    if progress is not None:
        progress(done, total)


def scan_groups(pairs: list[SyncedPair[Frame]]) -> list[list[SyncedPair[Frame]]]:
    """The pairs in runs of those paired with one scan (each camera once; a frame with no
    scan alone), their order kept."""
    groups: list[list[SyncedPair[Frame]]] = []
    for pair in pairs:
        last = groups[-1] if groups else None
        if (
            last is not None
            and pair.scan is not None
            and last[-1].scan is pair.scan
            and all(p.camera.topic != pair.camera.topic for p in last)
        ):
            last.append(pair)
        else:
            groups.append([pair])
    return groups
