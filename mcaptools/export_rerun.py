"""`mcaptools export OUT.mcap --format rerun --output X.rrd`: an annotated log as a Rerun
recording (rerun-sdk, the `rerun` extra: `pip install 'mcaptools[rerun]'`), which Rerun's
viewer draws: its MCAP loader keeps our boxes, drawings and cubes as raw data and shows 32FC1
depth as a black image.

One timeline, `log_time`: the MCAP log time of each message (Rerun's own wall-clock
`log_time` and `log_tick` are turned off). Entities, in the LiDAR's frame
(the recording's root, `lidar/`), or the root itself for a log without a LiDAR:

  lidar/points                     Points3D    each scan
  lidar/pedestrians                Boxes3D     the cubes of /pedestrians/scene (id, range, speed)
  lidar/cameras/<C>                Transform3D the camera in the LiDAR frame, and its Pinhole
  lidar/cameras/<C>/image          EncodedImage the camera image (JPEG)
  lidar/cameras/<C>/depth          DepthImage  C/depth in metres
  lidar/cameras/<C>/detections     Boxes2D     C/pedestrians/detections: source, score, range
                                               (labels on hover)
  lidar/cameras/<C>/tracks         Boxes2D     C/pedestrians/tracks: class id = track id (a
                                               colour per id), label id, source, range
  lidar/cameras/<C>/truth          Boxes2D     C/pedestrians/truth, where the log has it

<C> is the camera topic with its slashes as underscores. The recording opens with the 3D
view above the cameras' images. A camera's boxes are logged at its
image's log time, so a frame's image and boxes show together. Written to a temporary file
and renamed when complete, as every output of this package.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from mcaptools.annotations import detection_label, range_text
from mcaptools.errors import DecodeError, InputError, UsageError
from mcaptools.io.atomic import atomic_path
from mcaptools.io.decode import plain_image
from mcaptools.io.read import LogReader, RawMessage
from mcaptools.io.sync import TransformTree
from mcaptools.names import DEPTH, DETECTIONS, SCENE_TOPIC, TRACKS, TRUTH
from mcaptools.sensors import Sensors, select_sensors
from mcaptools.types import (
    Boxes,
    BoxesMessage,
    BoxSource,
    CameraCalibration,
    CameraFrame,
    LidarScan,
    SceneMessage,
    Transform,
)

TIMELINE = "log_time"
ROOT = "lidar"
JPEG_QUALITY = 90
BOX_LAYERS = {DETECTIONS: "detections", TRACKS: "tracks", TRUTH: "truth"}
"""Boxes channel suffix -> the entity under the camera."""
COLORS = {"detections": (0, 255, 0), "truth": (255, 255, 0)}
"""Detections green and truth yellow, as ped-annotate draws them; tracks: a colour per id."""
POINT_RADIUS_M = 0.03


@dataclass
class RerunSummary:
    """What an export wrote."""

    path: Path
    cameras: tuple[str, ...]
    counts: dict[str, int] = field(default_factory=dict)
    """Rows logged per archetype (Image, Pinhole, DepthImage, Boxes2D, Points3D, Boxes3D,
    Transform3D)."""

    def __str__(self) -> str:
        rows = ", ".join(f"{n} {k}" for k, n in sorted(self.counts.items()))
        return f"{len(self.cameras)} camera(s) ({', '.join(self.cameras)}): {rows} -> {self.path}"


def camera_entity(camera: str, sensors: Sensors) -> str:
    """The entity of a camera: under the LiDAR's frame, or the root without a LiDAR."""
    slug = re.sub(r"[^A-Za-z0-9]+", "_", camera).strip("_") or "camera"
    return f"{ROOT}/cameras/{slug}" if sensors.lidar is not None else f"cameras/{slug}"


def track_labels(boxes: Boxes) -> list[str]:
    """'id 3 DEPTH 12.3 m': a track's id, its source in this frame and its range if known."""
    return [
        f"id {int(boxes.track_id[i])} {BoxSource(int(boxes.source[i])).name}" + range_text(boxes, i)
        for i in range(len(boxes))
    ]


def _rerun() -> Any:
    try:
        import rerun
    except ImportError as err:
        raise UsageError(
            "--format rerun needs rerun-sdk: pip install 'mcaptools[rerun]' (or rerun-sdk)"
        ) from err
    return rerun


class _Recording:
    """The recording being written, and what it needs to place the cameras."""

    def __init__(self, rr: Any, stream: Any, sensors: Sensors) -> None:
        self.rr, self.stream, self.sensors = rr, stream, sensors
        self.tree = TransformTree([])
        self.lidar_frame: str | None = None
        self.calibrations: dict[str, CameraCalibration] = {}
        self.placed: set[str] = set()
        """Cameras whose pose in the LiDAR frame has been logged."""
        self.counts: dict[str, int] = {}
        self.boxes: dict[tuple[str, str, int], Boxes] = {}
        """Boxes messages whose image is still to come: (camera, layer, stamp)."""
        self.images: dict[str, dict[int, int]] = {c: {} for c in sensors.cameras}
        """Per camera, the log time of each image seen, by stamp."""

    def log(self, entity: str, log_time_ns: int, archetype: Any, *more: Any) -> None:
        self.stream.set_time(TIMELINE, timestamp=np.datetime64(log_time_ns, "ns"))
        self.stream.log(entity, archetype, *more)
        for a in (archetype, *more):
            name = type(a).__name__
            self.counts[name] = self.counts.get(name, 0) + 1

    # -- each kind of message ----------------------------------------------------------------

    def scan(self, scan: LidarScan) -> None:
        self.lidar_frame = scan.frame_id
        points = self.rr.Points3D(scan.points, radii=POINT_RADIUS_M)
        self.log(f"{ROOT}/points", scan.log_time_ns, points)
        for camera in self.sensors.cameras:  # cameras whose images came before any scan
            if camera not in self.placed:
                self._place(camera, None, scan.log_time_ns)

    def transforms(self, transforms: list[Transform]) -> None:
        for t in transforms:
            self.tree.add(t)

    def calibration(self, camera: str, calib: CameraCalibration) -> None:
        self.calibrations[camera] = calib

    def image(self, frame: CameraFrame) -> None:
        rr, entity = self.rr, camera_entity(frame.topic, self.sensors)
        self._place(frame.topic, frame.frame_id, frame.log_time_ns)
        ok, jpeg = cv2.imencode(
            ".jpg",
            cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR),
            [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY],
        )
        if ok:
            image = rr.EncodedImage(contents=jpeg.tobytes(), media_type="image/jpeg")
            self.log(f"{entity}/image", frame.log_time_ns, image)
        self.images[frame.topic][frame.stamp_ns] = frame.log_time_ns
        for layer in BOX_LAYERS.values():
            boxes = self.boxes.pop((frame.topic, layer, frame.stamp_ns), None)
            if boxes is not None:
                self._boxes(frame.topic, layer, frame.log_time_ns, boxes)

    def depth(self, camera: str, message_encoding: str, data: bytes, log_time_ns: int) -> None:
        try:
            depth = plain_image(message_encoding, data).depth()
        except DecodeError:  # a damaged depth message: no depth for that frame
            return
        if depth is not None:
            entity = f"{camera_entity(camera, self.sensors)}/depth"
            self.log(entity, log_time_ns, self.rr.DepthImage(depth, meter=1.0))

    def boxes_message(self, camera: str, layer: str, message: BoxesMessage) -> None:
        """At its image's log time: now if the image came first, else when it comes."""
        when = self.images[camera].get(message.stamp_ns)
        if when is None:
            self.boxes[(camera, layer, message.stamp_ns)] = message.boxes
        else:
            self._boxes(camera, layer, when, message.boxes)

    def _boxes(self, camera: str, layer: str, log_time_ns: int, boxes: Boxes) -> None:
        rr = self.rr
        entity = f"{camera_entity(camera, self.sensors)}/{layer}"
        common: dict[str, Any] = {"array": boxes.xyxy, "array_format": rr.Box2DFormat.XYXY}
        if layer == "tracks":
            common |= {"class_ids": boxes.track_id, "labels": track_labels(boxes)}
        elif layer == "detections":
            # labelled on hover only: the tracks' labels are the ones drawn
            labels = [detection_label(boxes, i) for i in range(len(boxes))]
            common |= {"colors": COLORS[layer], "labels": labels, "show_labels": False}
        else:
            common |= {"colors": COLORS[layer]}
        self.log(entity, log_time_ns, rr.Boxes2D(**common))

    def scene(self, message: SceneMessage) -> None:
        cubes = message.cubes
        boxes = self.rr.Boxes3D(
            centers=np.array([c.centre for c in cubes]).reshape(-1, 3),
            sizes=np.array([c.size for c in cubes]).reshape(-1, 3),
            labels=[c.label for c in cubes],
            class_ids=[_track_id(c.entity_id) for c in cubes],
        )
        self.log(f"{ROOT}/pedestrians", message.log_time_ns, boxes)

    def _place(self, camera: str, frame_id: str | None, log_time_ns: int) -> None:
        """The camera's Pinhole and, once the LiDAR's frame is known, its pose in it (camera
        -> LiDAR, from the transform tree): logged with each image, and at the first scan
        for a camera whose images came before it."""
        calib = self.calibrations.get(camera)
        if calib is None:
            return
        rr = self.rr
        pinhole = rr.Pinhole(
            image_from_camera=np.asarray(calib.P, np.float64)[:3, :3],
            resolution=[calib.width, calib.height],
        )
        placed = []
        if self.lidar_frame is not None:
            try:
                camera_frame = calib.frame_id or frame_id or ""
                lidar_to_camera = self.tree.lookup(camera_frame, self.lidar_frame)
            except InputError:
                lidar_to_camera = None
            if lidar_to_camera is not None:
                pose = np.linalg.inv(lidar_to_camera)
                placed = [rr.Transform3D(translation=pose[:3, 3], mat3x3=pose[:3, :3])]
                self.placed.add(camera)
        self.log(camera_entity(camera, self.sensors), log_time_ns, pinhole, *placed)


def _blueprint(sensors: Sensors) -> Any:
    """The views a recording opens with: the 3D scene on top (with a LiDAR), each camera's
    image with its depth and boxes below, side by side."""
    import rerun.blueprint as rrb

    cameras = [rrb.Spatial2DView(origin=camera_entity(c, sensors), name=c) for c in sensors.cameras]
    if sensors.lidar is None:
        return rrb.Blueprint(rrb.Grid(*cameras), collapse_panels=True)
    scene = rrb.Spatial3DView(origin=ROOT, name="LiDAR, tracks and cameras")
    return rrb.Blueprint(
        rrb.Vertical(scene, rrb.Grid(*cameras), row_shares=[1, 1]), collapse_panels=True
    )


def _track_id(entity_id: str) -> int:
    """The track id at the end of a cube's entity id ('3', 'camera#3'); 0 when none."""
    tail = entity_id.rsplit("#", 1)[-1]
    return int(tail) if tail.isdigit() else 0


def export_rerun(log: Path, output: Path | None, cameras: tuple[str, ...] = ()) -> RerunSummary:
    """Writes the Rerun recording of annotated `log` to `output` (default: beside it, .rrd)."""
    rr = _rerun()
    reader = LogReader(log)
    survey = reader.survey()
    try:
        sensors = select_sensors(survey, cameras, None, lidar_required=False)
    except InputError as err:
        if survey.topics_of_kind("boxes"):  # boxes, but no camera to draw them on
            raise InputError(
                f"{log}: no camera images (an --only-annotations sidecar?): export the full "
                "annotated log, whose images the boxes are drawn on"
            ) from err
        raise
    out = output if output is not None else log.with_suffix(".rrd")
    if out.suffix != ".rrd":
        raise UsageError(f"--output {out}: a Rerun recording ends in .rrd")
    calibration_of = {t: c for c, t in sensors.cameras.items() if t is not None}
    box_topics = {
        f"{camera}{suffix}": (camera, layer)
        for camera in sensors.cameras
        for suffix, layer in BOX_LAYERS.items()
    }
    depth_topics = {f"{camera}{DEPTH}": camera for camera in sensors.cameras}
    with atomic_path(out, (log,)) as tmp:
        stream = rr.RecordingStream("mcaptools", recording_id=log.name)
        stream.set_log_time_enabled(False)  # Rerun's own wall-clock timelines: off, so that
        stream.set_log_tick_enabled(False)  # log_time is the log's, the only timeline
        stream.save(tmp, default_blueprint=_blueprint(sensors))
        rec = _Recording(rr, stream, sensors)
        for camera, calib in survey.calibrations.items():
            if camera in calibration_of:
                rec.calibration(calibration_of[camera], calib)
        rec.transforms(list(survey.transforms))
        for item in reader.stream():
            if isinstance(item, RawMessage):
                _take(reader, item, rec, calibration_of, box_topics, depth_topics)
        if reader.truncated:
            raise InputError(f"{log}: {reader.truncated}; repair or re-record the log")
        stream.flush()
        stream.disconnect()
    return RerunSummary(out, tuple(sensors.cameras), rec.counts)


def _take(
    reader: LogReader,
    item: RawMessage,
    rec: _Recording,
    calibration_of: dict[str, str],
    box_topics: dict[str, tuple[str, str]],
    depth_topics: dict[str, str],
) -> None:
    channel = reader.channel(item.channel_id)
    if channel is None:
        return
    topic = channel.topic
    if topic in depth_topics:
        rec.depth(depth_topics[topic], channel.message_encoding, item.data, item.log_time_ns)
        return
    wanted = (
        topic in rec.sensors.cameras
        or topic == rec.sensors.lidar
        or topic in calibration_of
        or topic in box_topics
        or topic == SCENE_TOPIC
        or channel.kind == "transforms"
    )
    if not wanted:
        return
    decoded = reader.decode(item)
    if decoded is None:
        return
    if isinstance(decoded, CameraFrame):
        rec.image(decoded)
    elif isinstance(decoded, LidarScan):
        rec.scan(decoded)
    elif isinstance(decoded, CameraCalibration):
        rec.calibration(calibration_of[topic], decoded)
    elif isinstance(decoded, list):
        rec.transforms(decoded)
    elif isinstance(decoded, BoxesMessage):
        rec.boxes_message(*box_topics[topic], decoded)
    elif isinstance(decoded, SceneMessage):
        rec.scene(decoded)
