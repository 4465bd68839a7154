"""nuScenes -> drive logs. `info`: samples described by an mmdetection3d info file."""

from __future__ import annotations

from mcaptools.convert.nuscenes.common import (
    LIDAR_FRAME,
    LIDAR_TOPIC,
    camera_frame,
    camera_topic,
    stamp_ns,
)
from mcaptools.convert.nuscenes.info import PEDESTRIAN_LABEL, find_info_file
from mcaptools.convert.nuscenes.info import convert_info as convert_nuscenes

__all__ = [
    "LIDAR_FRAME",
    "LIDAR_TOPIC",
    "PEDESTRIAN_LABEL",
    "camera_frame",
    "camera_topic",
    "convert_nuscenes",
    "find_info_file",
    "stamp_ns",
]
