"""Wires the stages of ped-annotate; the only module that knows all of them.

read (survey, then stream) -> sync (camera <-> LiDAR by stamp) -> depth (range image,
projection into each camera) -> [detect -> fuse -> track: later stages] -> write
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from mcaptools import depth, interrupt
from mcaptools.detect import NO_DETECTOR, Detector, DetectorConfig
from mcaptools.detect.tiling import detect_tiled
from mcaptools.errors import InputError, UsageError
from mcaptools.fuse import FrameDetections, FusionConfig, detect_both, frame_detections
from mcaptools.io import protos
from mcaptools.io.breaks import Break
from mcaptools.io.decode import Decoded
from mcaptools.io.read import LogReader, LogSurvey, RawMessage, ReorderConfig
from mcaptools.io.sync import ScanMatcher, SyncConfig, SyncedPair, TransformTree
from mcaptools.io.write import AnnotatedWriter, RunInfo, atomic_output
from mcaptools.stats import SkewStats
from mcaptools.track.camera import CameraTracking
from mcaptools.track.flow import FlowConfig
from mcaptools.track.position3d import box_positions
from mcaptools.track.tracker import TrackerConfig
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
    detector: str = "ssdlite"
    """ssdlite (the bundled detector), a path to YOLO weights, or none (depth images only)."""
    detector_config: DetectorConfig = field(default_factory=DetectorConfig)
    person_class: int | None = None
    """Class index of people in the user's YOLO model; None = found by name in its metadata."""
    fusion: FusionConfig = field(default_factory=FusionConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    flow: FlowConfig = field(default_factory=FlowConfig)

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


@dataclass(frozen=True)
class Sensors:
    """The topics a run processes: each camera with its calibration topic (None: a camera-only
    log without calibration, for camera-only detection), and the LiDAR (None: none)."""

    cameras: dict[str, str | None]
    lidar: str | None


@dataclass
class CameraStats:
    frames: int = 0
    paired: int = 0
    unpaired: int = 0
    skew: SkewStats = field(default_factory=SkewStats)
    """Skews of the paired frames, in memory that does not grow with the log."""
    late: int = 0
    """Frames stamped before the camera's previous one (input out of order beyond the reorder
    window): detected, not tracked."""


@dataclass
class RunReport:
    """What a run did, for the summary table and the exit code."""

    input_path: Path
    output_path: Path
    sensors: Sensors
    mixed_encodings: bool = False
    """OUT is a ROS 2 bag that gained protobuf channels (`ros2 bag play` refuses those)."""
    scans: int = 0
    cameras: dict[str, CameraStats] = field(default_factory=dict)
    stage_s: dict[str, float] = field(default_factory=dict)
    decode_errors: dict[str, int] = field(default_factory=dict)
    decode_reasons: dict[str, str] = field(default_factory=dict)
    """The first decode error of each topic with errors."""
    stop: Break | None = None
    """Where the input broke off (the frames before it were processed), or None."""
    damage: list[str] = field(default_factory=list)
    """Damaged chunks and the like (`LogReader.damage`), a phrase each."""
    warnings: list[str] = field(default_factory=list)
    """What the run could not do though the input was read (no depth for a camera, ...)."""
    input_bytes: int = 0
    output_bytes: int = 0
    wall_s: float = 0.0

    @property
    def frames(self) -> int:
        return sum(c.frames for c in self.cameras.values())

    @property
    def partial(self) -> bool:
        """Part of the input was unreadable (exit 3)."""
        return self.stop is not None or bool(self.decode_errors) or bool(self.damage)

    def lost(self, processed: bool = True) -> list[str]:
        """What part of the input was unreadable, a phrase each (for the exit-3 warning;
        `processed`: say that the frames before a break were processed)."""
        out = []
        if self.stop is not None:
            done = "; the frames before the break were processed" if processed else ""
            out.append(f"{self.stop}{done}")
        out += self.damage
        if self.decode_errors:
            out.append(
                "undecodable messages skipped: "
                + ", ".join(
                    f"{n} on {t}"
                    + (f" (first: {self.decode_reasons[t]})" if t in self.decode_reasons else "")
                    for t, n in sorted(self.decode_errors.items())
                )
            )
        return out


def select_sensors(
    survey: LogSurvey, cameras: tuple[str, ...], lidar: str | None, lidar_required: bool = True
) -> Sensors:
    """The camera and LiDAR topics to process; InputError listing what was found otherwise.

    Without `lidar_required` a log with no LiDAR is fine, and so are uncalibrated cameras
    when the log has no LiDAR to project, or when no camera has a calibration (then they are
    processed on the camera alone)."""
    images = survey.topics_of_kind("image")
    calibrations = survey.topics_of_kind("calibration")
    scans = survey.topics_of_kind("scan")
    found = (
        f"image topics: {_names(images)}; calibration topics: {_names(calibrations)}; "
        f"point-cloud topics: {_names(scans)}"
    )
    for topic in cameras:
        if topic not in images:
            raise UsageError(f"{survey.path}: --camera {topic} is not an image topic ({found})")
    camera_only = not lidar_required and not scans
    chosen: dict[str, str | None] = {}
    for topic in cameras or tuple(images):
        calib = _calibration_topic(topic, images, calibrations)
        if calib is not None or camera_only:
            chosen[topic] = calib
        elif cameras and lidar_required:
            lack = f"camera {topic} has no calibration topic ({found})"
            raise InputError(f"{survey.path}: {lack}", f"{lack}, so no depth image can be made")
        elif cameras:
            chosen[topic] = None
    if not chosen and not lidar_required:
        chosen = dict.fromkeys(images)
    if not chosen:
        raise InputError(
            f"{survey.path}: no camera with a calibration ({found}); "
            "a camera needs CameraInfo or CameraCalibration beside its images",
            f"no camera has a calibration ({found}), so there is nothing to annotate",
        )
    if lidar is not None and lidar not in scans:
        raise UsageError(f"{survey.path}: --lidar {lidar} is not a point-cloud topic ({found})")
    if lidar is None:
        if len(scans) > 1:
            raise InputError(f"{survey.path}: several LiDARs; choose one with --lidar ({found})")
        if not scans and lidar_required:
            raise InputError(
                f"{survey.path}: no LiDAR ({found}); a run without a detector makes depth "
                "images only, and needs one",
                f"there is no LiDAR ({found}), which a run without a detector needs: it makes "
                "depth images only",
            )
        lidar = scans[0] if scans else None
    return Sensors(chosen, lidar)


def _names(topics: list[str]) -> str:
    return ", ".join(topics) if topics else "none"


def _calibration_topic(image: str, images: list[str], calibrations: list[str]) -> str | None:
    """The calibration topic in the image topic's namespace (the longest shared prefix)."""
    if len(images) == 1 and len(calibrations) == 1:
        return calibrations[0]
    best, best_len = None, 0
    for calib in calibrations:
        namespace = calib.rsplit("/", 1)[0]
        if image.startswith(namespace + "/") and len(namespace) > best_len:
            best, best_len = calib, len(namespace)
    return best


class _Stages:
    """Wall time per stage, accumulated."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}

    @contextmanager
    def __call__(self, name: str) -> Iterator[None]:
        start = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - start

    def timed(self, name: str, items: Iterator[Any]) -> Iterator[Any]:
        while True:
            with self(name):
                item = next(items, None)
            if item is None:
                return
            yield item


class _Run:
    """State of one run: the writer, the transform tree, the matcher, current calibrations."""

    def __init__(
        self,
        reader: LogReader,
        survey: LogSurvey,
        sensors: Sensors,
        config: PipelineConfig,
        writer: AnnotatedWriter,
        report: RunReport,
        stages: _Stages,
        detector: Detector | None,
    ) -> None:
        self.reader, self.survey, self.sensors, self.config = reader, survey, sensors, config
        self.writer, self.report, self.stages = writer, report, stages
        self.detector = detector
        self.tracks = detector is not None and config.fusion.fusion == "kalman"
        self.trackers: dict[str, CameraTracking] = {}
        self.tree = TransformTree(survey.transforms)
        self.matcher: ScanMatcher[Frame] = ScanMatcher(config.sync)
        self.pixels = config.needs_pixels
        self.calibrations: dict[str, CameraCalibration] = dict(survey.calibrations)
        self.range_config: depth.RangeImageConfig | None = None
        self.calib_to_camera = {c: cam for cam, c in sensors.cameras.items() if c is not None}
        self.no_depth = {cam for cam, c in sensors.cameras.items() if c is None}
        """Cameras processed without depth: no calibration, or no transform from the LiDAR."""
        self.uncalibrated: dict[str, str] = {}
        """Cameras with frames before their first calibration: where it was missed."""
        for camera in sensors.cameras:
            report.cameras[camera] = CameraStats()
            if sensors.lidar is not None and sensors.cameras[camera] is None:
                report.warnings.append(
                    f"{survey.path}: camera {camera} has no calibration topic: detected on the "
                    "camera alone, without LiDAR depth; add CameraInfo or "
                    "foxglove.CameraCalibration beside its images"
                )
            elif sensors.lidar is not None:
                writer.add_channel(f"{camera}/depth", protos.RawImage)
                writer.add_channel(f"{camera}/depth_color", protos.RawImage)
            if detector is not None:
                writer.add_channel(f"{camera}/pedestrians", protos.ImageAnnotations)
                writer.add_channel(f"{camera}/pedestrians/detections", protos.PedestrianBoxes)
            if self.tracks:
                writer.add_channel(f"{camera}/pedestrians/tracks", protos.PedestrianBoxes)
                self.trackers[camera] = CameraTracking(config.tracker, config.flow)
        if self.tracks and sensors.lidar is not None:
            writer.add_channel(SCENE_TOPIC, protos.SceneUpdate)
        if sensors.lidar is not None:
            writer.add_channel(f"{sensors.lidar}/range_image", protos.RawImage)

    def route(self, message: RawMessage) -> list[SyncedPair[Frame]]:
        """Decodes a message the run needs and feeds it to its stage."""
        channel = self.reader.channel(message.channel_id)
        if channel is None:
            return []
        topic = channel.topic
        wanted = (
            topic in self.sensors.cameras
            or topic == self.sensors.lidar
            or topic in self.calib_to_camera
            or channel.kind == "transforms"
        )
        if not wanted:
            return self.matcher.advance(message.log_time_ns)
        with self.stages("decode"):
            decoded = _decode(self.reader, message, channel.kind, self.pixels)
        if isinstance(decoded, LidarScan):
            self.report.scans += 1
            self.write_range_image(decoded)
        with self.stages("sync"):
            if isinstance(decoded, (CameraFrame, ImageHeader)):
                self.report.cameras[topic].frames += 1
                if self.sensors.lidar is None or topic in self.no_depth:
                    return [SyncedPair(decoded, None, None)]
                return self.matcher.add_camera(decoded)
            if isinstance(decoded, LidarScan):
                return self.matcher.add_scan(decoded)
            if isinstance(decoded, CameraCalibration):
                self.calibrations[topic] = decoded
            elif isinstance(decoded, list):
                for t in decoded:
                    self.tree.add(t)
            return self.matcher.advance(message.log_time_ns)

    def write_range_image(self, scan: LidarScan) -> None:
        with self.stages("depth"):
            if self.range_config is None:
                self.range_config = self.fit_range_image(scan)
            image = depth.range_image(scan.points, self.range_config)
        with self.stages("write"):
            self.writer.annotate(
                f"{scan.topic}/range_image",
                scan.log_time_ns,
                protos.depth_image(image, scan.frame_id, scan.stamp_ns),
            )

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

    def process(self, pair: SyncedPair[Frame]) -> None:
        """The per-frame work on a resolved camera frame: depth, then detection."""
        frame = pair.camera
        stats = self.report.cameras[frame.topic]
        x_s: Float32Array | None = None
        lidar_to_camera: FloatArray | None = None
        calib = None
        if pair.scan is not None and pair.skew_ns is not None:
            calib = self.calibration(frame)
            if calib is not None:
                lidar_to_camera = self.lidar_to_camera(frame, calib, pair.scan)
        if pair.scan is None or pair.skew_ns is None or lidar_to_camera is None:
            stats.unpaired += int(self.sensors.lidar is not None)
        else:
            assert calib is not None
            stats.paired += 1
            stats.skew.add(pair.skew_ns)
            with self.stages("depth"):
                x_s = depth.project_to_camera(pair.scan.points, lidar_to_camera, calib)
            self.write_depth(frame, x_s)
        if self.detector is not None and isinstance(frame, CameraFrame):
            with self.stages("detect"):
                found = self.detect(frame, x_s, pair.scan, lidar_to_camera)
            tracks = None
            if self.tracks and not self.late(frame, stats):
                with self.stages("track"):
                    tracks = self.trackers[frame.topic].track(frame, found)
                    tracks, cubes = self.locate(frame, tracks, pair.scan, lidar_to_camera)
                self.write_tracks(frame, tracks, cubes)
            self.write_detections(frame, found, tracks)

    def late(self, frame: CameraFrame, stats: CameraStats) -> bool:
        """Whether `frame` is stamped before the camera's last tracked frame (the input is out
        of order beyond the reorder window): then it is counted, and not tracked."""
        last = self.trackers[frame.topic].tracker.stamp_ns
        if last is None or frame.stamp_ns >= last:
            return False
        stats.late += 1
        return True

    def lidar_to_camera(
        self, frame: Frame, calib: CameraCalibration, scan: LidarScan
    ) -> FloatArray | None:
        """The LiDAR -> camera matrix; None (and a warning) for a run with a detector when the
        log has no transform linking them; InputError for a run that makes depth alone."""
        if frame.topic in self.no_depth:
            return None
        _check_size(self.survey.path, frame, calib, self.sensors.cameras[frame.topic])
        try:
            with self.stages("depth"):
                return self.tree.lookup(calib.frame_id or frame.frame_id, scan.frame_id)
        except InputError as err:
            at = f"camera {frame.topic} at log time {frame.log_time_ns / NS_PER_S:.3f} s"
            where = f"{self.survey.path}: {at}: {err}"
            if self.detector is None:
                lack = f"{at}: {err.missing or err}, so no depth image can be made"
                raise InputError(where, lack) from err
            self.no_depth.add(frame.topic)
            self.report.warnings.append(f"{where}; detected on the camera alone, without depth")
            return None

    def calibration(self, frame: Frame) -> CameraCalibration | None:
        """The camera's latest calibration. Before its first one (lost in a damaged chunk, or
        recorded late) the run goes on without depth for the frame (a run that detects, on the
        camera alone) and warns once; see `check_usable`."""
        topic = self.sensors.cameras[frame.topic]
        calib = self.calibrations.get(topic) if topic is not None else None
        if calib is None and topic is not None:
            where = (
                f"{self.survey.path}: camera {frame.topic} has no calibration message on "
                f"{topic} before log time {frame.log_time_ns / NS_PER_S:.3f} s"
            )
            if frame.topic not in self.uncalibrated:
                self.uncalibrated[frame.topic] = where
                until = "detected on the camera alone" if self.detector else "without depth"
                self.report.warnings.append(f"{where}; its frames until one arrives are {until}")
        return calib

    def check_usable(self) -> None:
        """A depth-only run that could make no depth image because no calibration ever
        arrived has nothing to write: InputError (exit 2, no OUT)."""
        if (
            self.detector is None
            and self.uncalibrated
            and not any(c.paired for c in self.report.cameras.values())
        ):
            topic, where = next(iter(self.uncalibrated.items()))
            raise InputError(
                f"{where}, nor after: no depth image could be made; record the camera's "
                "calibration (CameraInfo or foxglove.CameraCalibration)",
                f"camera {topic} has no calibration message it can decode on "
                f"{self.sensors.cameras[topic]}, so no depth image could be made",
            )

    def known_calibration(self, frame: Frame) -> CameraCalibration:
        """The calibration of a frame that has depth (so one is known)."""
        calib = self.calibration(frame)
        assert calib is not None
        return calib

    def detect(
        self,
        frame: CameraFrame,
        x_s: Float32Array | None,
        scan: LidarScan | None,
        lidar_to_camera: FloatArray | None,
    ) -> FrameDetections:
        """RGB and depth boxes of one frame, from one detector call, and their fusion."""
        assert self.detector is not None
        fusion = self.config.fusion
        camera_only = fusion.fusion == "rgb" or x_s is None
        if not camera_only and fusion.depth_detector == "image" and x_s is not None:
            rgb, depth_boxes = detect_both(self.detector, frame.rgb, x_s, fusion)
        else:
            (rgb,) = detect_tiled(self.detector, [frame.rgb], fusion.tile)
            rgb = rgb.with_columns(source=BoxSource.RGB)
            depth_boxes = Boxes.empty()
            if not camera_only and scan is not None and lidar_to_camera is not None:
                depth_boxes = self.detect_geometric(frame, scan, lidar_to_camera)
        return frame_detections(rgb, depth_boxes, x_s, fusion)

    def detect_geometric(
        self, frame: CameraFrame, scan: LidarScan, lidar_to_camera: FloatArray
    ) -> Boxes:
        from mcaptools.detect.geometric import GeometricConfig, detect_geometric

        up = _up_in(self.tree, scan.frame_id)
        return detect_geometric(
            scan.points, lidar_to_camera, self.known_calibration(frame), up, GeometricConfig()
        )

    def write_depth(self, frame: Frame, x_s: Float32Array) -> None:
        with self.stages("depth"):
            color = depth.depth_to_jet(x_s, self.config.depth_max_range_m)
        with self.stages("write"):
            self.writer.annotate(
                f"{frame.topic}/depth",
                frame.log_time_ns,
                protos.depth_image(x_s, frame.frame_id, frame.stamp_ns),
            )
            self.writer.annotate(
                f"{frame.topic}/depth_color",
                frame.log_time_ns,
                protos.rgb_image(color, frame.frame_id, frame.stamp_ns),
            )

    def locate(
        self,
        frame: CameraFrame,
        tracks: Boxes,
        scan: LidarScan | None,
        lidar_to_camera: FloatArray | None,
    ) -> tuple[Boxes, list[protos.Cube]]:
        """Each track's range and 3D position from the LiDAR points in its box (the nearest
        coherent cluster): the tracks with that range in place of the detector's, and cubes."""
        if scan is None or lidar_to_camera is None or len(tracks) == 0:
            return tracks, []
        state = self.trackers[frame.topic]
        positions = box_positions(
            scan.points, lidar_to_camera, self.known_calibration(frame), tracks.xyxy
        )
        cubes = []
        ranges = tracks.range_m.copy()
        for i, position in enumerate(positions):
            if position is None:
                continue
            track_id = int(tracks.track_id[i])
            ranges[i] = position.range_m
            speed = state.velocity(track_id, position.centroid_lidar, scan.stamp_ns)
            label = f"id {track_id} {position.range_m:.1f} m" + (
                f" {speed:.1f} m/s" if speed is not None else ""
            )
            cubes.append(
                protos.Cube(
                    entity_id=self.entity_id(frame.topic, track_id),
                    frame_id=scan.frame_id,
                    centre=tuple(float(v) for v in position.centroid_lidar),  # type: ignore[arg-type]
                    size=PEDESTRIAN_SIZE_M,
                    label=label,
                )
            )
        state.forget_all_but(set(int(t) for t in tracks.track_id))
        return tracks.with_columns(range_m=ranges), cubes

    def entity_id(self, camera: str, track_id: int) -> str:
        """The SceneUpdate entity of a track: its id (with the camera when there are several)."""
        return str(track_id) if len(self.sensors.cameras) == 1 else f"{camera}#{track_id}"

    def write_tracks(self, frame: Frame, tracks: Boxes, cubes: list[protos.Cube]) -> None:
        with self.stages("write"):
            self.writer.annotate(
                f"{frame.topic}/pedestrians/tracks",
                frame.log_time_ns,
                protos.pedestrian_boxes(tracks, frame.frame_id, frame.stamp_ns),
            )
            if self.sensors.lidar is not None:
                self.writer.annotate(
                    SCENE_TOPIC,
                    frame.log_time_ns,
                    protos.scene_update(cubes, frame.stamp_ns, SCENE_LIFETIME_NS),
                )

    def write_detections(
        self, frame: Frame, found: FrameDetections, tracks: Boxes | None = None
    ) -> None:
        boxes = found.fused
        with self.stages("write"):
            self.writer.annotate(
                f"{frame.topic}/pedestrians/detections",
                frame.log_time_ns,
                protos.pedestrian_boxes(boxes, frame.frame_id, frame.stamp_ns),
            )
            labels = [_detection_label(boxes, i) for i in range(len(boxes))]
            layers = [(boxes, protos.DETECTION_STYLE, labels)]
            if tracks is not None:
                layers.append(
                    (
                        tracks,
                        protos.TRACK_STYLE,
                        [_track_label(tracks, i) for i in range(len(tracks))],
                    )
                )
            self.writer.annotate(
                f"{frame.topic}/pedestrians",
                frame.log_time_ns,
                protos.box_annotations(layers, frame.stamp_ns),
            )


SCENE_TOPIC = "/pedestrians/scene"
SCENE_LIFETIME_NS = 300_000_000
"""How long a track's cube stays in the 3D view unless renewed (3 frames at 10 Hz)."""
PEDESTRIAN_SIZE_M = (0.6, 0.6, 1.75)
"""The cube drawn for a pedestrian: 0.6 m x 0.6 m footprint, 1.75 m tall."""


def _track_label(tracks: Boxes, i: int) -> str:
    """'id 3 8.4 m': the track id and its range when known."""
    text = f"id {int(tracks.track_id[i])}"
    return text + (f" {tracks.range_m[i]:.1f} m" if tracks.range_m[i] > 0 else "")


def _detection_label(boxes: Boxes, i: int) -> str:
    """'RGB 0.87 12.3 m': the source, the score and the range when known."""
    text = f"{BoxSource(int(boxes.source[i])).name} {boxes.score[i]:.2f}"
    return text + (f" {boxes.range_m[i]:.1f} m" if boxes.range_m[i] > 0 else "")


NS_PER_S = 1e9


def _check_size(
    path: Path, frame: Frame, calib: CameraCalibration, calib_topic: str | None
) -> None:
    """InputError when a camera's images are not the size its calibration describes (a
    calibration without a size, 0x0, fits any)."""
    if isinstance(frame, CameraFrame):
        height, width = frame.rgb.shape[:2]
    else:
        width, height = frame.width, frame.height
    if calib.width <= 0 or calib.height <= 0 or (width, height) == (calib.width, calib.height):
        return
    raise InputError(
        f"{path}: camera {frame.topic} at log time {frame.log_time_ns / NS_PER_S:.3f} s: "
        f"images are {width}x{height} but its calibration {calib_topic} is "
        f"{calib.width}x{calib.height}; record the calibration of these images"
    )


def _up_in(tree: TransformTree, frame: str) -> FloatArray:
    """The root frame's +z (up, by ROS convention for base_link and map) in `frame`."""
    root = tree.root_of(frame)
    rotation = tree.lookup(frame, root)[:3, :3]
    return np.asarray(rotation @ np.array([0.0, 0.0, 1.0]), np.float64)


def _decode(
    reader: LogReader, message: RawMessage, kind: str | None, pixels: bool
) -> Decoded | ImageHeader | None:
    """The decoded message; images as their header alone unless `pixels`."""
    if kind == "image" and not pixels:
        return reader.decode_header(message)
    return reader.decode(message)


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
        raise _damage_first(in_path, reader.survey_damage, reader.survey_stop, err) from err
    if detector is None and config.detects:
        from mcaptools.detect.loader import load_detector

        with stages("load"):
            detector = load_detector(config.detector, config.detector_config, config.person_class)
    report = RunReport(
        in_path,
        out_path,
        sensors,
        mixed_encodings=survey.profile == "ros2" and not config.only_annotations,
        input_bytes=survey.size_bytes,
    )
    if reader.lost_summary is not None:
        report.warnings.append(f"{in_path}: {_lost_summary(reader.lost_summary)}")
    total = sum(survey.count(c) for c in sensors.cameras)
    run_info = RunInfo(in_path, survey.size_bytes, config.to_dict())
    with (
        atomic_output(out_path, (in_path,)) as stream,
        AnnotatedWriter(
            stream, survey, run_info, only_annotations=config.only_annotations
        ) as writer,
    ):
        run = _Run(reader, survey, sensors, config, writer, report, stages, detector)
        try:
            _stream_through(run, progress, total)
        except InputError as err:  # unusable after all: what could not be read first
            _record_losses(report, survey, reader)
            if not report.partial:
                raise
            raise _damage_first(in_path, report.lost(False), report.stop, err) from err
        _record_losses(report, survey, reader)
        try:
            run.check_usable()
            if report.partial and report.frames == 0:  # nothing usable: no OUT
                raise InputError(
                    f"{in_path}: no camera frame could be read",
                    "no camera frame could be read, so there is nothing to annotate",
                )
        except InputError as err:
            if not report.partial:
                raise
            raise _damage_first(in_path, report.lost(False), report.stop, err) from err
        with stages("write"):
            writer.finish(
                {
                    "status": "partial" if report.partial else "done",
                    "lost": "; ".join(report.lost()),
                }
            )
    report.warnings += _late_warnings(report, config.reorder)
    report.stage_s = stages.seconds
    report.output_bytes = out_path.stat().st_size
    report.wall_s = time.perf_counter() - start
    return report


def _late_warnings(report: RunReport, reorder: ReorderConfig) -> list[str]:
    return [
        f"{report.input_path}: camera {topic}: {stats.late} of {stats.frames} frames came "
        f"stamped before the frame they follow (the log is out of order by more than the "
        f"{reorder.window_ns / NS_PER_S:g} s reorder window): detected, not tracked"
        for topic, stats in report.cameras.items()
        if stats.late
    ]


def _record_losses(report: RunReport, survey: LogSurvey, reader: LogReader) -> None:
    """What of the input the survey and the stream could not read, into `report`."""
    report.decode_errors = _merge_counts(survey.decode_errors, reader.decode_errors)
    report.decode_reasons = {t: reader.decode_reasons[t] for t in report.decode_errors}
    report.stop = reader.stop
    report.damage = reader.damage()


def _stream_through(run: _Run, progress: ProgressFn | None, total: int) -> None:
    """Every record of the input through the run: copied, routed, frames processed."""
    stages, writer = run.stages, run.writer
    done = 0
    for item in stages.timed("read", run.reader.stream()):
        interrupt.check()
        with stages("write"):
            writer.copy(item)
        pairs = run.route(item) if isinstance(item, RawMessage) else []
        for pair in pairs:
            run.process(pair)
        done += len(pairs)
        if pairs and progress is not None:
            progress(done, total)
        with stages("write"):
            writer.flush_before(run.matcher.pending_log_time_ns)
    for pair in run.matcher.finish():
        run.process(pair)
        done += 1
    if progress is not None:
        progress(done, total)


def _damage_first(path: Path, damage: list[str], stop: Break | None, err: InputError) -> InputError:
    """The error for an input found unusable (`err`) when part of it could not be read
    (`damage`, a phrase each; `stop`: where the read broke off, if it did): the damage first,
    since it may be why, then what that left the run without, then what to do."""
    if err.missing is None:  # not a lack that damage would explain (several LiDARs, ...)
        return InputError(f"{err}; the file is damaged too: {'; '.join(damage)}")
    return InputError(f"{path}: {'; '.join(damage)}; {_damage_consequence(damage, stop, err)}")


def _damage_consequence(damage: list[str], stop: Break | None, err: InputError) -> str:
    """What the damage left the run without, and what to do: 'before the break, no camera
    ...; copy it again from its source ...'."""
    where = "before the break" if stop is not None and len(damage) == 1 else "in what was read"
    if stop is not None and stop.cut_short:
        advice = "check that the copy is complete, or copy it again from its source"
    elif stop is not None:
        advice = "check that it is a drive log recorded as MCAP, or copy it again from its source"
    else:
        advice = "copy it again from its source"
    return f"{where}, {err.missing}; {advice}"


def _lost_summary(stop: Break) -> str:
    return (
        f"{stop}; that is after its data section: its summary (the index) could not be "
        "used; every message was read"
    )


def _merge_counts(a: dict[str, int], b: dict[str, int]) -> dict[str, int]:
    out = dict(a)
    for k, v in b.items():
        out[k] = max(out.get(k, 0), v)
    return out


@dataclass
class LogInfo:
    """What `mcaptools info` shows: the survey, the sensors found, and sync statistics."""

    survey: LogSurvey
    sensors: Sensors | None
    problem: str | None
    cameras: dict[str, CameraStats] = field(default_factory=dict)
    scans: int = 0
    damage: list[str] = field(default_factory=list)
    """What of the file could not be read (`RunReport.lost` phrases)."""

    def lines(self) -> list[str]:
        out = [f"damaged: {what}" for what in self.damage]
        for topic, calib in sorted(self.survey.calibrations.items()):
            fx, fy, cx, cy = calib.K[0, 0], calib.K[1, 1], calib.K[0, 2], calib.K[1, 2]
            out.append(
                f"calibration {topic}: frame {calib.frame_id}, {calib.width}x"
                f"{calib.height}, fx {fx:.1f} fy {fy:.1f} cx {cx:.1f} cy {cy:.1f}"
            )
        for t in self.survey.transforms:
            kind = "static" if t.static else "dynamic"
            xyz = ", ".join(f"{v:.3f}" for v in t.translation)
            out.append(f"transform {t.parent_frame} -> {t.child_frame} ({kind}): t = [{xyz}] m")
        if self.sensors is None:
            out.append(f"sensors: {self.problem}")
            return out
        lidar = self.sensors.lidar
        out.append(f"LiDAR {lidar}: {self.scans} scans" if lidar else "LiDAR: none (camera only)")
        for topic, stats in self.cameras.items():
            median, worst = stats.skew.median_ns, stats.skew.worst_ns
            skew = (
                f"median skew {median / 1e6:.1f} ms, worst {worst / 1e6:.1f} ms"
                if median is not None and worst is not None
                else "no pairs"
            )
            out.append(
                f"camera {topic} (calibration {self.sensors.cameras[topic] or 'none'}): "
                f"{stats.frames} frames, {stats.paired} paired, {stats.unpaired} "
                f"unpaired; {skew}"
            )
        return out


def inspect_log(in_path: Path, sync: SyncConfig) -> LogInfo:
    """Survey a log and match its camera frames to scans, without writing anything."""
    reader = LogReader(in_path)
    survey = reader.survey()
    try:
        sensors = select_sensors(survey, (), None, lidar_required=False)
    except (InputError, UsageError) as err:
        damage = reader.survey_damage
        problem = str(err).split(": ", 1)[-1]
        if damage and isinstance(err, InputError) and err.missing is not None:
            problem = _damage_consequence(damage, reader.survey_stop, err)
        return LogInfo(survey, None, problem, damage=damage + _summary_note(reader))
    log = LogInfo(survey, sensors, None)
    log.cameras = {c: CameraStats() for c in sensors.cameras}
    matcher: ScanMatcher[Frame] = ScanMatcher(sync)
    for item in reader.stream():
        if not isinstance(item, RawMessage):
            continue
        channel = reader.channel(item.channel_id)
        if channel is None or not (
            channel.topic in sensors.cameras or channel.topic == sensors.lidar
        ):
            continue
        decoded = _decode(reader, item, channel.kind, pixels=False)
        if isinstance(decoded, (CameraFrame, ImageHeader)):
            log.cameras[channel.topic].frames += 1
            _count_pairs(log, matcher.add_camera(decoded))
        elif isinstance(decoded, LidarScan):
            log.scans += 1
            _count_pairs(log, matcher.add_scan(decoded))
    _count_pairs(log, matcher.finish())
    lost = RunReport(in_path, in_path, sensors)  # for its phrases
    _record_losses(lost, survey, reader)
    log.damage = lost.lost(processed=False) + _summary_note(reader)
    return log


def _summary_note(reader: LogReader) -> list[str]:
    return [_lost_summary(reader.lost_summary)] if reader.lost_summary is not None else []


def _count_pairs(log: LogInfo, pairs: list[SyncedPair[Frame]]) -> None:
    """Counts resolved pairs as they come (holding them would hold every scan of the log)."""
    for pair in pairs:
        stats = log.cameras[pair.camera.topic]
        if pair.skew_ns is None:
            stats.unpaired += 1
        else:
            stats.paired += 1
            stats.skew.add(pair.skew_ns)
