"""The channels ped-annotate adds to OUT: DESIGN.md's channel contract (the topic names are in
`names.py`, each once).

For each processed camera topic C and the LiDAR topic L (the types of `--output-encoding
protobuf`; ros2's are in `io/encode/outputs.py`):

  C/depth                   RawImage 32FC1  LiDAR z-depth in metres projected into C (0 = none)
  C/depth_color             RawImage rgb8   the same, jet colour map
  L/range_image             RawImage 32FC1  spherical range image of the scan
  C/pedestrians             ImageAnnotations  detections (green) and tracks (cyan), labelled
  C/pedestrians/detections  PedestrianBoxes  every detection of the frame, with its source
  C/pedestrians/tracks      PedestrianBoxes  confirmed tracks of the frame, with their ids
  /pedestrians/scene        SceneUpdate     a cube per located track, in the LiDAR frame
                            (ros2: MarkerArray, a CUBE and a TEXT_VIEW_FACING marker each)

Ground truth, where a log has it, is on C/pedestrians/truth (passed through from IN). Every
message has the log time and the stamp of the camera frame (or scan) it annotates.
`AnnotationChannels` registers a run's channels and writes each kind of message.
"""

from __future__ import annotations

from mcaptools.fuse import FrameDetections
from mcaptools.io.encode.drawing import DETECTION_STYLE, TRACK_STYLE, Cube, Layer
from mcaptools.io.encode.outputs import ChannelKind, OutputEncoding
from mcaptools.io.write import AnnotatedWriter
from mcaptools.names import (
    DEPTH,
    DEPTH_COLOR,
    DETECTIONS,
    PEDESTRIANS,
    RANGE_IMAGE,
    SCENE_NAMESPACE,
    SCENE_TOPIC,
    TRACKS,
)
from mcaptools.sensors import Sensors
from mcaptools.track.camera import TrackPlace
from mcaptools.types import (
    Boxes,
    BoxSource,
    CameraFrame,
    Float32Array,
    ImageHeader,
    LidarScan,
    UInt8Array,
)

SCENE_LIFETIME_NS = 300_000_000
"""How long a track's cube stays in the 3D view unless renewed (3 frames at 10 Hz)."""
PEDESTRIAN_SIZE_M = (0.6, 0.6, 1.75)
"""The cube drawn for a pedestrian: 0.6 m x 0.6 m footprint, 1.75 m tall."""

Frame = CameraFrame | ImageHeader


class AnnotationChannels:
    """The annotation channels of one run, registered when it starts (in a fixed order, so the
    same run gives the same bytes), and one call per kind of message."""

    def __init__(
        self,
        writer: AnnotatedWriter,
        sensors: Sensors,
        encoding: OutputEncoding,
        *,
        detects: bool,
        tracks: bool,
    ) -> None:
        self.writer, self.sensors, self.encoding = writer, sensors, encoding
        lidar = sensors.lidar

        def add(topic: str, kind: ChannelKind) -> None:
            writer.add_channel(topic, encoding.schema(kind), encoding.message_encoding)

        for camera, calibration in sensors.cameras.items():
            if lidar is not None and calibration is not None:
                add(camera + DEPTH, ChannelKind.IMAGE)
                add(camera + DEPTH_COLOR, ChannelKind.IMAGE)
            if detects:
                add(camera + PEDESTRIANS, ChannelKind.ANNOTATIONS)
                add(camera + DETECTIONS, ChannelKind.BOXES)
            if tracks:
                add(camera + TRACKS, ChannelKind.BOXES)
        if tracks and lidar is not None:
            add(SCENE_TOPIC, ChannelKind.SCENE)
        if lidar is not None:
            add(lidar + RANGE_IMAGE, ChannelKind.IMAGE)

    def range_image(self, scan: LidarScan, image: Float32Array) -> None:
        data = self.encoding.depth_image(image, scan.frame_id, scan.stamp_ns)
        self.writer.annotate(scan.topic + RANGE_IMAGE, scan.log_time_ns, data)

    def depth(self, frame: Frame, x_s: Float32Array, colour: UInt8Array) -> None:
        """x_s on C/depth, and its colour view on C/depth_color."""
        when = frame.log_time_ns
        data = self.encoding.depth_image(x_s, frame.frame_id, frame.stamp_ns)
        self.writer.annotate(frame.topic + DEPTH, when, data)
        data = self.encoding.rgb_image(colour, frame.frame_id, frame.stamp_ns)
        self.writer.annotate(frame.topic + DEPTH_COLOR, when, data)

    def tracks(
        self, frame: Frame, tracks: Boxes, places: list[TrackPlace], lidar_frame: str
    ) -> None:
        """The tracks on C/pedestrians/tracks, and (with a LiDAR) a cube per located one."""
        when = frame.log_time_ns
        data = self.encoding.boxes(tracks, frame.frame_id, frame.stamp_ns)
        self.writer.annotate(frame.topic + TRACKS, when, data)
        if self.sensors.lidar is not None:
            cubes = [self._cube(frame.topic, place, lidar_frame) for place in places]
            update = self.encoding.scene(cubes, frame.stamp_ns, SCENE_LIFETIME_NS)
            self.writer.annotate(SCENE_TOPIC, when, update)

    def detections(self, frame: Frame, found: FrameDetections, tracks: Boxes | None) -> None:
        """The frame's detections on C/pedestrians/detections, and the detections and tracks
        drawn on C/pedestrians."""
        boxes, when = found.fused, frame.log_time_ns
        data = self.encoding.boxes(boxes, frame.frame_id, frame.stamp_ns)
        self.writer.annotate(frame.topic + DETECTIONS, when, data)
        labels = [detection_label(boxes, i) for i in range(len(boxes))]
        layers: list[Layer] = [(boxes, DETECTION_STYLE, labels)]
        if tracks is not None:
            labels = [track_label(tracks, i) for i in range(len(tracks))]
            layers.append((tracks, TRACK_STYLE, labels))
        drawn = self.encoding.annotations(layers, frame.stamp_ns)
        self.writer.annotate(frame.topic + PEDESTRIANS, when, drawn)

    def _cube(self, camera: str, place: TrackPlace, lidar_frame: str) -> Cube:
        label = f"id {place.track_id} {place.range_m:.1f} m" + (
            f" {place.speed_mps:.1f} m/s" if place.speed_mps is not None else ""
        )
        return Cube(
            entity_id=str(place.track_id),  # the run's id across cameras (track.identity)
            namespace=SCENE_NAMESPACE,
            track_id=place.track_id,
            frame_id=lidar_frame,
            centre=tuple(float(v) for v in place.centroid_lidar),  # type: ignore[arg-type]
            size=PEDESTRIAN_SIZE_M,
            label=label,
        )


def range_text(boxes: Boxes, i: int) -> str:
    """' 8.4 m': box i's range when known, else ''."""
    return f" {boxes.range_m[i]:.1f} m" if boxes.range_m[i] > 0 else ""


def track_label(tracks: Boxes, i: int) -> str:
    """'id 3 8.4 m': the track id and its range when known."""
    return f"id {int(tracks.track_id[i])}" + range_text(tracks, i)


def detection_label(boxes: Boxes, i: int) -> str:
    """'RGB 0.87 12.3 m': the source, the score and the range when known."""
    return f"{BoxSource(int(boxes.source[i])).name} {boxes.score[i]:.2f}" + range_text(boxes, i)
