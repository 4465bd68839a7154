"""What both nuScenes inputs share: channel names -> topics and frames, stamps, LiDAR files."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mcaptools.errors import InputError
from mcaptools.names import BASE_FRAME
from mcaptools.types import LidarScan

LIDAR_CHANNEL = "LIDAR_TOP"
LIDAR_FRAME = "lidar_top"
LIDAR_TOPIC = "/lidar/top/points"
EGO_FRAME = BASE_FRAME
MAP_FRAME = "map"
LIDAR_FIELDS = 5
"""A nuScenes `.pcd.bin` is float32 x 5 per point: x, y, z, intensity, ring."""
US_PER_S = 1_000_000
NS_PER_US = 1_000


def camera_name(channel: str) -> str:
    """CAM_FRONT_LEFT -> front_left."""
    return channel.removeprefix("CAM_").lower()


def camera_topic(channel: str) -> str:
    return f"/camera/{camera_name(channel)}/image"


def camera_info_topic(channel: str) -> str:
    return f"/camera/{camera_name(channel)}/camera_info"


def camera_frame(channel: str) -> str:
    return f"camera_{camera_name(channel)}"


def stamp_ns(seconds: float) -> int:
    """nuScenes stamps are whole microseconds, given as float seconds."""
    return round(float(seconds) * US_PER_S) * NS_PER_US


def read_lidar_file(path: Path, stamp: int) -> LidarScan:
    """The LIDAR_TOP scan of a `.pcd.bin` (x, y, z, intensity; the ring and non-finite
    points dropped), stamped `stamp` ns."""
    try:
        data = np.fromfile(path, dtype="<f4")
    except OSError as err:
        raise InputError(f"{path}: cannot read the LiDAR scan: {err}") from err
    if data.size % LIDAR_FIELDS:
        raise InputError(f"{path}: {data.size} floats is not N x 5 (x, y, z, intensity, ring)")
    data = data.reshape(-1, LIDAR_FIELDS)
    data = data[np.isfinite(data[:, :4]).all(axis=1)]
    points, intensity = np.ascontiguousarray(data[:, :3]), np.ascontiguousarray(data[:, 3])
    return LidarScan(LIDAR_TOPIC, LIDAR_FRAME, stamp, stamp, points, intensity)
