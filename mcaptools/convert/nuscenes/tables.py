"""The nuScenes devkit layout read from its JSON tables, without the devkit.

`DIR/v1.0-*/` holds the tables (scene, sample, sample_data, sample_annotation, instance,
category, sensor, calibrated_sensor, ego_pose; visibility and log where the download has them),
`DIR/samples/<CHANNEL>/` the keyframes' files and `DIR/sweeps/<CHANNEL>/` the others'; each
sample_data's `filename` is relative to DIR. The devkit itself would refuse a folder that lacks
an optional table (and cut extracts do), so the tables are read as JSON.

Rows become the small records below, with matrices instead of quaternions and nanoseconds
instead of microseconds; a row that lacks a field the conversion needs is an InputError naming
the table, the row's token and the field.
"""

from __future__ import annotations

import json
import re
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mcaptools.convert.nuscenes.common import LIDAR_CHANNEL, NS_PER_US
from mcaptools.errors import InputError, UsageError
from mcaptools.types import FloatArray, Transform

VERSION_GLOB = "v1.0-*"
"""The tables' folder: v1.0-mini, v1.0-trainval, v1.0-test as the downloads name it."""
REQUIRED_TABLES = (
    "scene",
    "sample",
    "sample_data",
    "sample_annotation",
    "instance",
    "category",
    "sensor",
    "calibrated_sensor",
    "ego_pose",
)
PEDESTRIAN_PREFIX = "human.pedestrian."
"""The nuScenes categories of pedestrians: adult, child, construction_worker, police_officer,
wheelchair, stroller, personal_mobility (the benchmark's `pedestrian` class is these)."""
VISIBILITY_LEVEL = re.compile(r"v(\d+)-(\d+)")
"""A visibility row's level, e.g. "v40-60": the percent of the object visible in the six
cameras' images, as a range."""
CONVERTED_MODALITIES = ("camera", "lidar")
"""Radar sample_data are left out: the pipeline reads cameras and LiDAR only."""


@dataclass(frozen=True)
class Sensor:
    """A calibrated sensor: `sensor_to_ego` (4, 4), `K` (3, 3) for a camera (else None)."""

    token: str
    channel: str
    modality: str
    sensor_to_ego: FloatArray
    K: FloatArray | None


@dataclass(frozen=True)
class SampleData:
    """One file of one sensor: `ego_to_global` (4, 4) is the ego pose at `stamp_ns`."""

    token: str
    sample_token: str
    sensor: Sensor
    stamp_ns: int
    filename: str
    is_key_frame: bool
    ego_to_global: FloatArray


@dataclass(frozen=True)
class Annotation:
    """A pedestrian's 3D box in the global frame at one sample: `centre` (3,), `size_wlh` (3,)
    width, length, height in metres, `rotation` (3, 3) box -> global (x along the length);
    `visibility` the middle of its level's range as a fraction, 0 where not given."""

    instance_token: str
    track_id: int
    centre: FloatArray
    size_wlh: FloatArray
    rotation: FloatArray
    num_lidar_pts: int
    visibility: float


@dataclass(frozen=True)
class Scene:
    token: str
    name: str
    description: str
    log: dict[str, str]
    """The log table's row (logfile, vehicle, date_captured, location) where there is one."""


def pose_matrix(translation: Any, rotation_wxyz: Any) -> FloatArray:
    """The (4, 4) matrix of a nuScenes pose: translation (3,), rotation as w, x, y, z."""
    w, x, y, z = (float(v) for v in rotation_wxyz)
    t = Transform("", "", 0, np.asarray(translation, np.float64), np.array([x, y, z, w]))
    return t.matrix()


def find_tables(src: Path) -> Path | None:
    """The folder of the tables: `src` itself when it is a v1.0-* folder, or the one v1.0-*
    folder in `src`; None when `src` has none (it is no devkit layout)."""
    if not src.is_dir():
        return None
    if src.match(VERSION_GLOB):
        return src
    found = sorted(p for p in src.glob(VERSION_GLOB) if p.is_dir())
    if len(found) > 1:
        names = ", ".join(p.name for p in found)
        raise UsageError(f"{src}: holds {names}: point at one of them (e.g. {found[0]})")
    return found[0] if found else None


class Devkit:
    """The tables of one nuScenes version, indexed for converting scene by scene."""

    def __init__(self, tables: Path) -> None:
        self.tables = tables
        self.root = tables.parent
        """The dataroot: sample_data filenames (samples/..., sweeps/...) are relative to it."""
        missing = [t for t in REQUIRED_TABLES if not (tables / f"{t}.json").is_file()]
        if missing:
            raise InputError(
                f"{tables}: lacks {', '.join(f'{t}.json' for t in missing)} (nuScenes tables "
                "the conversion needs): copy the whole v1.0-* folder of the download"
            )
        self._scenes = self._read("scene")
        self._scene_samples: dict[str, list[str]] = defaultdict(list)
        for row in self._read("sample"):
            scene = _get(row, "scene_token", self, "sample")
            self._scene_samples[scene].append(_get(row, "token", self, "sample"))
        self._sensors = self._load_sensors()
        self._data_by_sample = self._load_sample_data()
        self._annotations = self._load_annotations()

    # -- reading ----------------------------------------------------------------------------

    def _read(self, table: str) -> list[dict[str, Any]]:
        """The rows of `table`; [] for an optional table the folder lacks."""
        path = self.tables / f"{table}.json"
        if table not in REQUIRED_TABLES and not path.is_file():
            return []
        try:
            rows = json.loads(path.read_text())
        except (OSError, ValueError) as err:
            raise InputError(f"{path}: not a readable nuScenes table ({err})") from err
        if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
            raise InputError(f"{path}: not a nuScenes table (a JSON list of records)")
        return rows

    def _by_token(self, table: str) -> dict[str, dict[str, Any]]:
        return {_get(r, "token", self, table): r for r in self._read(table)}

    def _load_sensors(self) -> dict[str, Sensor]:
        sensors = self._by_token("sensor")
        out = {}
        for token, row in self._by_token("calibrated_sensor").items():
            sensor = sensors.get(_get(row, "sensor_token", self, "calibrated_sensor"))
            if sensor is None:
                raise InputError(f"{self.tables / 'sensor.json'}: no sensor of {token}")
            K = None
            if sensor.get("modality") == "camera":
                K = np.asarray(row.get("camera_intrinsic") or [], np.float64)
                if K.shape != (3, 3):
                    raise InputError(
                        f"{self.tables / 'calibrated_sensor.json'}: {token}: the camera's "
                        "camera_intrinsic is not 3x3"
                    )
            pose = pose_matrix(
                _get(row, "translation", self, "calibrated_sensor"),
                _get(row, "rotation", self, "calibrated_sensor"),
            )
            channel = _get(sensor, "channel", self, "sensor")
            out[token] = Sensor(token, channel, _get(sensor, "modality", self, "sensor"), pose, K)
        return out

    def _load_sample_data(self) -> dict[str, list[SampleData]]:
        poses = self._by_token("ego_pose")
        out: dict[str, list[SampleData]] = defaultdict(list)
        for row in self._read("sample_data"):
            sensor = self._sensors.get(_get(row, "calibrated_sensor_token", self, "sample_data"))
            token = _get(row, "token", self, "sample_data")
            if sensor is None or sensor.modality not in CONVERTED_MODALITIES:
                continue
            if sensor.modality == "lidar" and sensor.channel != LIDAR_CHANNEL:
                continue
            pose = poses.get(_get(row, "ego_pose_token", self, "sample_data"))
            if pose is None:
                raise InputError(f"{self.tables / 'ego_pose.json'}: no ego pose of {token}")
            record = SampleData(
                token=token,
                sample_token=_get(row, "sample_token", self, "sample_data"),
                sensor=sensor,
                stamp_ns=int(_get(row, "timestamp", self, "sample_data")) * NS_PER_US,
                filename=_get(row, "filename", self, "sample_data"),
                is_key_frame=bool(_get(row, "is_key_frame", self, "sample_data")),
                ego_to_global=pose_matrix(
                    _get(pose, "translation", self, "ego_pose"),
                    _get(pose, "rotation", self, "ego_pose"),
                ),
            )
            out[record.sample_token].append(record)
        return out

    def _load_annotations(self) -> dict[str, list[Annotation]]:
        """The pedestrians' boxes by sample token; the track id of an instance is its
        position in instance.json + 1 (0 means no track)."""
        pedestrian = {
            token
            for token, row in self._by_token("category").items()
            if str(_get(row, "name", self, "category")).startswith(PEDESTRIAN_PREFIX)
        }
        track_ids = {
            _get(row, "token", self, "instance"): i + 1
            for i, row in enumerate(self._read("instance"))
            if _get(row, "category_token", self, "instance") in pedestrian
        }
        visibility = self._visibility()
        out: dict[str, list[Annotation]] = defaultdict(list)
        for row in self._read("sample_annotation"):
            track_id = track_ids.get(_get(row, "instance_token", self, "sample_annotation"))
            if track_id is not None:
                sample = _get(row, "sample_token", self, "sample_annotation")
                out[sample].append(self._annotation(row, track_id, visibility))
        return out

    def _annotation(
        self, row: dict[str, Any], track_id: int, visibility: dict[str, float]
    ) -> Annotation:
        def get(key: str) -> Any:
            return _get(row, key, self, "sample_annotation")

        pose = pose_matrix(get("translation"), get("rotation"))
        return Annotation(
            instance_token=get("instance_token"),
            track_id=track_id,
            centre=pose[:3, 3].copy(),
            size_wlh=np.asarray(get("size"), np.float64),
            rotation=pose[:3, :3].copy(),
            num_lidar_pts=int(get("num_lidar_pts")),
            visibility=visibility.get(str(row.get("visibility_token", "")), 0.0),
        )

    def _visibility(self) -> dict[str, float]:
        """Visibility token -> the middle of its level's range (v40-60 -> 0.5); {} without
        the table (then every box's visibility is "not given")."""
        out = {}
        for row in self._read("visibility"):
            level = str(_get(row, "level", self, "visibility"))
            match = VISIBILITY_LEVEL.fullmatch(level)
            if match is None:
                raise InputError(
                    f"{self.tables / 'visibility.json'}: level {level!r} is not vLOW-HIGH "
                    "(percent visible, e.g. v40-60)"
                )
            low, high = int(match[1]), int(match[2])
            out[str(_get(row, "token", self, "visibility"))] = (low + high) / 200.0
        return out

    # -- scenes -----------------------------------------------------------------------------

    def scenes(self) -> list[Scene]:
        logs = self._by_token("log")
        return [
            Scene(
                token=_get(r, "token", self, "scene"),
                name=str(_get(r, "name", self, "scene")),
                description=str(r.get("description", "")),
                log={k: str(v) for k, v in logs.get(r.get("log_token", ""), {}).items()},
            )
            for r in self._scenes
        ]

    def scene(self, name: str) -> Scene:
        scenes = self.scenes()
        for scene in scenes:
            if scene.name == name:
                return scene
        listed = ", ".join(s.name for s in scenes[:5]) + (", ..." if len(scenes) > 5 else "")
        raise UsageError(
            f"{self.tables}: no scene {name!r}; its scenes ({len(scenes)}): {listed}: "
            "give one of them to --scene"
        )

    def sample_data(self, scene: Scene) -> list[SampleData]:
        """The camera and LIDAR_TOP files of `scene`, keyframes and sweeps, in time order."""
        tokens = self._scene_samples.get(scene.token, [])
        records = [d for t in tokens for d in self._data_by_sample.get(t, [])]
        return sorted(records, key=lambda d: (d.stamp_ns, d.sensor.channel))

    def annotations(self, sample_token: str) -> list[Annotation]:
        """The pedestrians' boxes of one sample (one keyframe)."""
        return self._annotations.get(sample_token, [])


def _get(row: dict[str, Any], key: str, devkit: Devkit, table: str) -> Any:
    if key not in row:
        token = row.get("token", "?")
        raise InputError(f"{devkit.tables / f'{table}.json'}: row {token} has no {key!r}")
    return row[key]
