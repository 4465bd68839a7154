"""One nuScenes scene of the devkit layout -> one drive log, as foxglove/nuscenes2mcap lays it
out, on this project's topics.

Every camera and LIDAR_TOP file of the scene in time order, keyframes and the sweeps between
them (a sweep whose file is absent is skipped and counted: downloads without sweeps still
name them in sample_data). Before each file, `map` -> `base_link` on /tf: the ego pose at that
file's own stamp. Once at the start, `base_link` -> each sensor's frame on /tf_static (its
calibrated_sensor).

Topics: `/camera/<name>/image` (the JPEG bytes as they are, or decoded for `image_format` png
or raw), `/camera/<name>/camera_info` (K from calibrated_sensor, P = [K | 0], the size from the
JPEG header), `/lidar/top/points` (x, y, z, intensity), and at each keyframe of each camera
`/camera/<name>/image/pedestrians/truth` and `.../truth_ignore` (`truth.py`).
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np

from mcaptools.convert import (
    ConvertSummary,
    ImageFormat,
    read_image_file,
    transform_from_matrix,
    write_image_file,
)
from mcaptools.convert.nuscenes.common import (
    EGO_FRAME,
    LIDAR_FRAME,
    MAP_FRAME,
    camera_frame,
    camera_info_topic,
    camera_topic,
    read_lidar_file,
)
from mcaptools.convert.nuscenes.tables import Devkit, SampleData, Scene, Sensor
from mcaptools.convert.nuscenes.truth import camera_truth
from mcaptools.errors import InputError
from mcaptools.io.sensorlog import SensorLogWriter
from mcaptools.names import TF_STATIC_TOPIC, TF_TOPIC, TRUTH, TRUTH_IGNORE, LogEncoding
from mcaptools.types import BoxesMessage, CameraCalibration, Transform


def sensor_frame(sensor: Sensor) -> str:
    """camera_front, ..., lidar_top: the frames the info-file converter uses too."""
    return camera_frame(sensor.channel) if sensor.modality == "camera" else LIDAR_FRAME


def present(devkit: Devkit, records: list[SampleData]) -> list[SampleData]:
    """The records whose files are in the download."""
    return [d for d in records if (devkit.root / d.filename).is_file()]


class SceneWriter:
    """Writes one scene's files and counts what it wrote."""

    def __init__(self, devkit: Devkit, scene: Scene, image_format: ImageFormat) -> None:
        self.devkit, self.scene, self.image_format = devkit, scene, image_format
        self.counts: Counter[str] = Counter()
        self.topics: set[str] = set()
        self.stamps: list[int] = []

    def write(self, out: Path, encoding: LogEncoding) -> ConvertSummary:
        records = self.devkit.sample_data(self.scene)
        files = present(self.devkit, records)
        self._check_keyframes(records, files)
        self.counts["sweeps_absent"] = len(records) - len(files)
        with SensorLogWriter(out, encoding) as writer:
            self._static(writer, files)
            for data in files:
                self._pose(writer, data)
                if data.sensor.modality == "camera":
                    self._camera(writer, data)
                else:
                    self._lidar(writer, data)
                self.stamps.append(data.stamp_ns)
            writer.add_metadata("nuscenes", self._metadata())
        return self._summary()

    def _check_keyframes(self, records: list[SampleData], files: list[SampleData]) -> None:
        if not records:
            raise InputError(
                f"{self.devkit.tables / 'sample_data.json'}: no camera or LIDAR_TOP file of "
                f"{self.scene.name}: nothing to convert"
            )
        found = {d.token for d in files}
        absent = [d for d in records if d.is_key_frame and d.token not in found]
        if absent:
            more = f", nor {len(absent) - 1} more of its keyframe files" if len(absent) > 1 else ""
            raise InputError(
                f"{self.devkit.root / absent[0].filename}: not found (a keyframe file of "
                f"{self.scene.name}){more}: download the samples of that scene"
            )

    def _static(self, writer: SensorLogWriter, files: list[SampleData]) -> None:
        sensors: dict[str, Sensor] = {}
        for data in files:
            known = sensors.setdefault(data.sensor.channel, data.sensor)
            if known.token != data.sensor.token:
                raise InputError(
                    f"{self.devkit.tables / 'calibrated_sensor.json'}: {data.sensor.channel} "
                    f"has two calibrations in {self.scene.name} ({known.token}, "
                    f"{data.sensor.token}); one per channel and scene is supported"
                )
        stamp = files[0].stamp_ns
        tfs = [
            transform_from_matrix(EGO_FRAME, sensor_frame(s), s.sensor_to_ego, stamp, True)
            for s in sensors.values()
        ]
        self._transforms(writer, TF_STATIC_TOPIC, tfs, stamp)

    def _pose(self, writer: SensorLogWriter, data: SampleData) -> None:
        pose = transform_from_matrix(MAP_FRAME, EGO_FRAME, data.ego_to_global, data.stamp_ns, False)
        self._transforms(writer, TF_TOPIC, [pose], data.stamp_ns)

    def _transforms(
        self, writer: SensorLogWriter, topic: str, tfs: list[Transform], stamp: int
    ) -> None:
        writer.write_transforms(topic, tfs, stamp)
        self.topics.add(topic)

    def _lidar(self, writer: SensorLogWriter, data: SampleData) -> None:
        scan = read_lidar_file(self.devkit.root / data.filename, data.stamp_ns)
        writer.write_scan(scan)
        self.counts["scans"] += 1
        self.counts["sweeps"] += not data.is_key_frame
        self.topics.add(scan.topic)

    def _camera(self, writer: SensorLogWriter, data: SampleData) -> None:
        channel, stamp, K = data.sensor.channel, data.stamp_ns, data.sensor.K
        frame_id, topic, info_topic = (
            camera_frame(channel), camera_topic(channel), camera_info_topic(channel)
        )  # fmt: skip
        image = read_image_file(self.devkit.root / data.filename)
        assert K is not None  # a camera's calibrated_sensor has camera_intrinsic (tables.py)
        calib = CameraCalibration(
            frame_id, image.width, image.height, K, np.hstack([K, np.zeros((3, 1))]),
            D=np.zeros(5), distortion_model="plumb_bob",
        )  # fmt: skip
        writer.write_calibration(info_topic, calib, stamp, stamp)
        write_image_file(writer, image, topic, frame_id, stamp, self.image_format)
        self.counts["images"] += 1
        self.counts["sweeps"] += not data.is_key_frame
        self.topics.update({topic, info_topic})
        if data.is_key_frame:
            self._truth(writer, data, image.width, image.height)

    def _truth(self, writer: SensorLogWriter, data: SampleData, width: int, height: int) -> None:
        channel, stamp = data.sensor.channel, data.stamp_ns
        truth, ignore = camera_truth(
            self.devkit.annotations(data.sample_token), data, width, height
        )
        for suffix, boxes in ((TRUTH, truth), (TRUTH_IGNORE, ignore)):
            topic = camera_topic(channel) + suffix
            writer.write_truth(BoxesMessage(topic, camera_frame(channel), stamp, stamp, boxes))
            self.topics.add(topic)
        self.counts["keyframe_images"] += 1
        self.counts["pedestrians"] += len(truth)
        self.counts["ignored"] += len(ignore)

    def _metadata(self) -> dict[str, str]:
        fields = {
            "tables": self.devkit.tables.name,
            "scene": self.scene.name,
            "description": self.scene.description,
            "keyframe_images": str(self.counts["keyframe_images"]),
            "sweeps": str(self.counts["sweeps"]),
            "sweeps_absent": str(self.counts["sweeps_absent"]),
            "ignore_regions": str(self.counts["ignored"]),
        }
        return fields | {f"log.{k}": v for k, v in self.scene.log.items() if k != "token"}

    def _summary(self) -> ConvertSummary:
        c = self.counts
        notes = [f"{c['ignored']} ignore regions (no LiDAR point) on .../truth_ignore"]
        if c["sweeps"] or c["sweeps_absent"]:
            notes.append(f"{c['sweeps']} sweeps, {c['sweeps_absent']} absent and skipped")
        return ConvertSummary(
            layout=f"nuscenes {self.scene.name}",
            images=c["images"],
            scans=c["scans"],
            pedestrians=c["pedestrians"],
            topics=tuple(sorted(self.topics)),
            first_stamp_ns=min(self.stamps, default=0),
            last_stamp_ns=max(self.stamps, default=0),
            timestamps="sample_data",
            notes="; ".join(notes),
        )
