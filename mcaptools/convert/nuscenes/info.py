"""`convert_info(src, out)`: nuScenes samples, from an mmdetection3d info file -> a drive log.

Input: a folder with one mmdet3d v1.x info file as JSON (`*.json` holding `data_list`; or the
file itself), the camera JPEGs and LIDAR_TOP `.pcd.bin` files it names, next to it or under
`samples/<CHANNEL>/` as in the nuScenes tree.

Frames: `base_link` (the ego vehicle) -> `lidar_top` (lidar2ego, on /tf_static), and
`lidar_top` -> `camera_<name>` (the inverse of lidar2cam) on /tf with each camera's stamp,
written before that camera's image. lidar2cam, not cam2ego and lidar2ego: mmdet3d's lidar2cam
carries the ego motion between the LiDAR and the camera stamps (up to 0.33 m in the demo
sample, 35 ms apart), and with it 57% of the 30 boxes with 5 or more depth pixels have their
median depth within 1 m of their centre's, against 50% without. The ego pose (ego2global) is
`map` -> `base_link` on /tf at the LiDAR stamp.

Topics: `/camera/<name>/image` (name: front, front_left, ..., back_right; the sample's JPEG
files byte for byte with image_format "jpeg", the default; "png" and "raw" decode them),
`/camera/<name>/camera_info` (K = cam2img, P = [K | 0], the size from the JPEG header),
`/lidar/top/points` (x, y, z, intensity; self-hits left in), and per camera
`/camera/<name>/image/pedestrians/truth`: the sample's `cam_instances` of category
pedestrian, the 2D box as given, range_m = their `depth` (z-depth of the 3D centre, as for
KITTI), visibility 0 (not in the info file), track_id 0 (no instance tokens there).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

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
    LIDAR_CHANNEL,
    LIDAR_FRAME,
    LIDAR_TOPIC,
    MAP_FRAME,
    camera_frame,
    camera_info_topic,
    camera_topic,
    read_lidar_file,
    stamp_ns,
)
from mcaptools.errors import InputError, UsageError
from mcaptools.io.sensorlog import SensorLogWriter
from mcaptools.names import TF_STATIC_TOPIC, TF_TOPIC, TRUTH
from mcaptools.types import (
    Boxes,
    BoxesMessage,
    BoxSource,
    CameraCalibration,
    FloatArray,
    Transform,
)

PEDESTRIAN_LABEL = 7  # mmdet3d nuScenes category id (metainfo.categories.pedestrian)
EXPECTED = (
    "an mmdetection3d nuScenes info file (*.json with data_list) and the files it names "
    "(next to it or under samples/<CHANNEL>/)"
)


@dataclass(frozen=True)
class _Sample:
    index: int
    record: dict[str, Any]


def convert_info(
    src: Path | str,
    out: Path | str,
    encoding: str = "foxglove",
    *,
    image_format: ImageFormat = "jpeg",
) -> ConvertSummary:
    """Converts the samples of a nuScenes info file into the drive log `out`."""
    info_path = find_info_file(Path(src))
    samples = _load_samples(info_path)
    if encoding not in ("foxglove", "ros2"):
        raise UsageError(f"unknown encoding {encoding!r}: use foxglove or ros2")
    builder = _Builder(info_path, image_format)
    with SensorLogWriter(out, "ros2" if encoding == "ros2" else "foxglove") as writer:
        for sample in samples:
            builder.write_sample(writer, sample)
        writer.add_metadata(
            "nuscenes",
            {"info_file": info_path.name, "samples": str(len(samples))},
        )
    return builder.summary()


def info_files(folder: Path) -> list[Path]:
    """The `*.json` in `folder` that hold a data_list."""
    return [p for p in sorted(folder.glob("*.json")) if '"data_list"' in p.read_text()]


def find_info_file(src: Path) -> Path:
    """The info JSON: `src` itself, or the one `*.json` with a data_list in the folder."""
    if src.is_file():
        return src
    if not src.is_dir():
        raise InputError(f"{src}: not a file or folder; expected {EXPECTED}")
    candidates = info_files(src)
    if len(candidates) != 1:
        found = ", ".join(p.name for p in candidates) or "none"
        raise InputError(f"{src}: needs exactly one info file, found {found}; expected {EXPECTED}")
    return candidates[0]


def _load_samples(path: Path) -> list[_Sample]:
    try:
        data = json.loads(path.read_text())
        records = data["data_list"]
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise InputError(f"{path}: not an mmdet3d info file ({err}); expected {EXPECTED}") from err
    if not records:
        raise InputError(f"{path}: data_list is empty")
    return [_Sample(i, r) for i, r in enumerate(records)]


def _field(sample: _Sample, path: Path, *keys: str) -> Any:
    value: Any = sample.record
    for key in keys:
        if not isinstance(value, dict) or key not in value:
            raise InputError(f"{path}: sample {sample.index} has no {'.'.join(keys)}")
        value = value[key]
    return value


def _matrix(sample: _Sample, path: Path, *keys: str, shape: tuple[int, int] = (4, 4)) -> FloatArray:
    m = np.asarray(_field(sample, path, *keys), dtype=np.float64)
    if m.shape != shape:
        raise InputError(
            f"{path}: sample {sample.index} {'.'.join(keys)} is not {shape[0]}x{shape[1]}"
        )
    return m


class _Builder:
    """Writes samples and counts what it wrote."""

    def __init__(self, info_path: Path, image_format: ImageFormat) -> None:
        self.info_path, self.image_format = info_path, image_format
        self.images = self.scans = self.pedestrians = 0
        self.topics: set[str] = set()
        self.stamps: list[int] = []
        self._static_written = False

    def locate(self, name: str, channel: str) -> Path:
        folder = self.info_path.parent
        for path in (folder / name, folder / "samples" / channel / name):
            if path.is_file():
                return path
        raise InputError(f"{self.info_path}: {name} not found next to it or in samples/{channel}/")

    def write_sample(self, writer: SensorLogWriter, sample: _Sample) -> None:
        lidar_stamp = stamp_ns(_field(sample, self.info_path, "timestamp"))
        messages = [(lidar_stamp, 1, LIDAR_CHANNEL)]
        cameras = _field(sample, self.info_path, "images")
        for channel in cameras:
            camera_stamp = stamp_ns(_field(sample, self.info_path, "images", channel, "timestamp"))
            messages.append((camera_stamp, 0, channel))
        for stamp, _, channel in sorted(messages):
            if channel == LIDAR_CHANNEL:
                self._write_lidar(writer, sample, stamp)
            else:
                self._write_camera(writer, sample, channel, stamp)
            self.stamps.append(stamp)

    def _write_lidar(self, writer: SensorLogWriter, sample: _Sample, stamp: int) -> None:
        lidar2ego = _matrix(sample, self.info_path, "lidar_points", "lidar2ego")
        if not self._static_written:
            tf = transform_from_matrix(EGO_FRAME, LIDAR_FRAME, lidar2ego, stamp, True)
            self._transforms(writer, TF_STATIC_TOPIC, [tf], stamp)
            self._static_written = True
        ego = _matrix(sample, self.info_path, "ego2global")
        pose = transform_from_matrix(MAP_FRAME, EGO_FRAME, ego, stamp, False)
        self._transforms(writer, TF_TOPIC, [pose], stamp)
        name = _field(sample, self.info_path, "lidar_points", "lidar_path")
        path = self.locate(Path(name).name, LIDAR_CHANNEL)
        writer.write_scan(read_lidar_file(path, stamp))
        self.scans += 1
        self.topics.add(LIDAR_TOPIC)

    def _write_camera(
        self, writer: SensorLogWriter, sample: _Sample, channel: str, stamp: int
    ) -> None:
        frame_id, topic = camera_frame(channel), camera_topic(channel)
        name = Path(_field(sample, self.info_path, "images", channel, "img_path")).name
        image = read_image_file(self.locate(name, channel))
        K = _matrix(sample, self.info_path, "images", channel, "cam2img", shape=(3, 3))
        calib = CameraCalibration(
            frame_id, image.width, image.height, K, np.hstack([K, np.zeros((3, 1))]),
            D=np.zeros(5), distortion_model="plumb_bob",
        )  # fmt: skip
        info_topic = camera_info_topic(channel)
        writer.write_calibration(info_topic, calib, stamp, stamp)
        lidar2cam = _matrix(sample, self.info_path, "images", channel, "lidar2cam")
        cam_to_lidar = np.asarray(np.linalg.inv(lidar2cam), dtype=np.float64)
        tf = transform_from_matrix(LIDAR_FRAME, frame_id, cam_to_lidar, stamp, False)
        self._transforms(writer, TF_TOPIC, [tf], stamp)
        write_image_file(writer, image, topic, frame_id, stamp, self.image_format)
        boxes = pedestrian_boxes(sample.record.get("cam_instances", {}).get(channel, []))
        writer.write_truth(BoxesMessage(topic + TRUTH, frame_id, stamp, stamp, boxes))
        self.images += 1
        self.pedestrians += len(boxes)
        self.topics.update({topic, info_topic, topic + TRUTH})

    def _transforms(
        self, writer: SensorLogWriter, topic: str, tfs: list[Transform], stamp: int
    ) -> None:
        writer.write_transforms(topic, tfs, stamp)
        self.topics.add(topic)

    def summary(self) -> ConvertSummary:
        return ConvertSummary(
            layout="nuscenes",
            images=self.images,
            scans=self.scans,
            pedestrians=self.pedestrians,
            topics=tuple(sorted(self.topics)),
            first_stamp_ns=min(self.stamps, default=0),
            last_stamp_ns=max(self.stamps, default=0),
            timestamps="info file",
        )


def pedestrian_boxes(instances: list[dict[str, Any]]) -> Boxes:
    """Truth boxes of one camera's `cam_instances` of category pedestrian."""
    chosen = [i for i in instances if i.get("bbox_label") == PEDESTRIAN_LABEL]
    n = len(chosen)
    return Boxes.create(
        np.array([i["bbox"] for i in chosen], dtype=np.float64).reshape(n, 4),
        source=np.full(n, BoxSource.TRUTH),
        range_m=[float(i.get("depth", 0.0)) for i in chosen],
    )
