"""Where a camera's LiDAR depth comes from: its latest calibration, and the LiDAR -> camera
transform of the log's transform tree (/tf_static, /tf, foxglove.FrameTransform(s)).

A camera frame with neither goes without depth: a run that detects goes on with it on the
camera alone, and says so once in its warnings; a run that makes depth alone cannot.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mcaptools.errors import InputError
from mcaptools.io.read import LogSurvey
from mcaptools.io.sync import TransformTree
from mcaptools.sensors import Sensors
from mcaptools.types import (
    CameraCalibration,
    CameraFrame,
    FloatArray,
    ImageHeader,
    LidarScan,
    Transform,
)
from mcaptools.units import NS_PER_S

Frame = CameraFrame | ImageHeader


@dataclass(frozen=True)
class CameraView:
    """What projects a scan into a camera frame: the camera's calibration and the (4, 4)
    LiDAR -> camera transform."""

    calibration: CameraCalibration
    lidar_to_camera: FloatArray


class Rig:
    """The calibrations and transforms of a run, as they arrive; `warnings` gets a line for
    each camera that goes without depth, and why."""

    def __init__(
        self, survey: LogSurvey, sensors: Sensors, *, detects: bool, warnings: list[str]
    ) -> None:
        self.path, self.sensors, self.detects, self.warnings = (
            survey.path,
            sensors,
            detects,
            warnings,
        )
        self.tree = TransformTree(survey.transforms)
        self.calibrations: dict[str, CameraCalibration] = dict(survey.calibrations)
        self.calibration_topics = {c for c in sensors.cameras.values() if c is not None}
        self.no_depth = {cam for cam, c in sensors.cameras.items() if c is None}
        """Cameras processed without depth: no calibration, or no transform from the LiDAR."""
        self.uncalibrated: dict[str, str] = {}
        """Cameras with frames before their first calibration: where it was missed."""
        for camera, calibration in sensors.cameras.items():
            if sensors.lidar is not None and calibration is None:
                warnings.append(
                    f"{self.path}: camera {camera} has no calibration topic: detected on the "
                    "camera alone, without LiDAR depth; add CameraInfo or "
                    "foxglove.CameraCalibration beside its images"
                )

    def add_calibration(self, topic: str, calib: CameraCalibration) -> None:
        self.calibrations[topic] = calib

    def add_transforms(self, transforms: list[Transform]) -> None:
        for t in transforms:
            self.tree.add(t)

    def has_depth(self, camera: str) -> bool:
        """Whether the camera's frames can get depth at all (a LiDAR, and a way to it)."""
        return self.sensors.lidar is not None and camera not in self.no_depth

    def view(self, frame: Frame, scan: LidarScan) -> CameraView | None:
        """The frame's calibration and LiDAR -> camera transform; None when one is missing."""
        calib = self.calibration(frame)
        if calib is None:
            return None
        lidar_to_camera = self.lidar_to_camera(frame, calib, scan)
        return None if lidar_to_camera is None else CameraView(calib, lidar_to_camera)

    def world_from(self, frame_id: str, stamp_ns: int) -> FloatArray:
        """(4, 4) `frame_id` -> the root of its transform tree at `stamp_ns` (the /tf stamped
        nearest it): the world-fixed frame (odom, map) where the log has the vehicle's
        odometry, else the vehicle's own frame (speeds measured in it are then relative to
        the vehicle)."""
        return self.tree.lookup(self.tree.root_of(frame_id), frame_id, stamp_ns)

    def up(self, frame_id: str) -> FloatArray:
        """The root frame's +z (up, by ROS convention for base_link and map) in `frame_id`."""
        root = self.tree.root_of(frame_id)
        rotation = self.tree.lookup(frame_id, root)[:3, :3]
        return np.asarray(rotation @ np.array([0.0, 0.0, 1.0]), np.float64)

    def calibration(self, frame: Frame) -> CameraCalibration | None:
        """The camera's latest calibration. Before its first one (lost in a damaged chunk, or
        recorded late) the run goes on without depth for the frame (a run that detects, on the
        camera alone) and warns once; see `check_usable`."""
        topic = self.sensors.cameras[frame.topic]
        calib = self.calibrations.get(topic) if topic is not None else None
        if calib is None and topic is not None:
            where = (
                f"{self.path}: camera {frame.topic} has no calibration message on "
                f"{topic} before log time {frame.log_time_ns / NS_PER_S:.3f} s"
            )
            if frame.topic not in self.uncalibrated:
                self.uncalibrated[frame.topic] = where
                until = "detected on the camera alone" if self.detects else "without depth"
                self.warnings.append(f"{where}; its frames until one arrives are {until}")
        return calib

    def lidar_to_camera(
        self, frame: Frame, calib: CameraCalibration, scan: LidarScan
    ) -> FloatArray | None:
        """The LiDAR -> camera matrix; None (and a warning) for a run with a detector when the
        log has no transform linking them; InputError for a run that makes depth alone."""
        if frame.topic in self.no_depth:
            return None
        _check_size(self.path, frame, calib, self.sensors.cameras[frame.topic])
        try:
            camera = calib.frame_id or frame.frame_id
            # the scan as the LiDAR saw it at its stamp, in the camera as it stood at its own
            return self.tree.lookup(camera, scan.frame_id, frame.stamp_ns, scan.stamp_ns)
        except InputError as err:
            at = f"camera {frame.topic} at log time {frame.log_time_ns / NS_PER_S:.3f} s"
            where = f"{self.path}: {at}: {err}"
            if not self.detects:
                lack = f"{at}: {err.missing or err}, so no depth image can be made"
                raise InputError(where, lack) from err
            self.no_depth.add(frame.topic)
            self.warnings.append(f"{where}; detected on the camera alone, without depth")
            return None

    def check_usable(self, paired: bool) -> None:
        """A depth-only run that could make no depth image (`paired`: no frame was) because
        no calibration ever arrived has nothing to write: InputError (exit 2, no OUT)."""
        if not self.detects and self.uncalibrated and not paired:
            topic, where = next(iter(self.uncalibrated.items()))
            raise InputError(
                f"{where}, nor after: no depth image could be made; record the camera's "
                "calibration (CameraInfo or foxglove.CameraCalibration)",
                f"camera {topic} has no calibration message it can decode on "
                f"{self.sensors.cameras[topic]}, so no depth image could be made",
            )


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
