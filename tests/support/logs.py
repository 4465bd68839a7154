"""Small input logs made in the tests (a camera looking at a wall, a LiDAR that sees it)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Literal

import cv2
import numpy as np

from mcaptools.io.sensorlog import SensorLogWriter
from mcaptools.types import CameraCalibration, CameraFrame, LidarScan, Transform

MS = 1_000_000
W, H = 64, 48
WALL_M = 10.0
FOCAL_PX = 100.0
"""The camera's focal length: a blob 10 px wide on the wall is 1 m wide there (one person, as
the LiDAR's measure of camera boxes, `FusionConfig.max_width_m`, allows)."""
# camera optical frame (x right, y down, z forward) from base_link (x forward, y left, z up)
OPTICAL = np.array([-0.5, 0.5, -0.5, 0.5])


def calibration(frame_id: str = "camera_front") -> CameraCalibration:
    K = np.array([[FOCAL_PX, 0, W / 2], [0, FOCAL_PX, H / 2], [0, 0, 1]])
    P = np.hstack([K, np.zeros((3, 1))])
    return CameraCalibration(frame_id, W, H, K, P)


def wall_points(n: int = 2000, seed: int = 0) -> np.ndarray:
    """Points on a wall WALL_M ahead of the LiDAR (x forward), 8 m wide, 3 m tall."""
    rng = np.random.default_rng(seed)
    y = rng.uniform(-4, 4, n)
    z = rng.uniform(-1.5, 1.5, n)
    return np.stack([np.full(n, WALL_M), y, z], axis=1).astype(np.float32)


def write_log(
    path: Path,
    encoding: Literal["foxglove", "ros2"] = "foxglove",
    frames: int = 5,
    cameras: tuple[str, ...] = ("front",),
    lidars: tuple[str, ...] = ("top",),
    with_calibration: bool = True,
    with_transforms: bool = True,
    camera_offset_ns: int = 3 * MS,
    use_summary: bool = True,
    chunk_size: int = 1 << 20,
    blob: tuple[int, int, int, int] | None = None,
    jpeg: Callable[[int, bytes], bytes] | None = None,
    calibrate: Callable[[str], CameraCalibration] = calibration,
) -> Path:
    """A log at 10 Hz: camera frames `camera_offset_ns` after each scan; `blob` (x0, y0, x1,
    y1) draws a white rectangle in every image (what tests.support.doubles.BlobDetector finds).
    `jpeg`: images written as JPEG, frame i's bytes as `jpeg(i, bytes)` makes them.
    `calibrate(frame_id)`: each camera's calibration (default: `calibration`)."""
    with SensorLogWriter(path, encoding, use_summary=use_summary, chunk_size=chunk_size) as w:
        if with_transforms:
            tfs = [
                Transform(
                    "base_link",
                    "lidar_top",
                    0,
                    np.array([0.0, 0, 1.8]),
                    np.array([0.0, 0, 0, 1]),
                    True,
                )
            ]
            tfs += [
                Transform("base_link", f"camera_{c}", 0, np.array([0.0, 0, 1.8]), OPTICAL, True)
                for c in cameras
            ]
            w.write_transforms("/tf_static", tfs, 0)
        for c in cameras:
            if with_calibration:
                w.write_calibration(f"/camera/{c}/camera_info", calibrate(f"camera_{c}"), 0, 0)
        for i in range(frames):
            t = 1_000 * MS + i * 100 * MS
            for lidar in lidars:
                w.write_scan(
                    LidarScan(f"/lidar/{lidar}/points", "lidar_top", t, t, wall_points(seed=i))
                )
            for c in cameras:
                rgb = np.full((H, W, 3), 10 * i % 256, np.uint8)
                if blob is not None:
                    rgb[blob[1] : blob[3], blob[0] : blob[2]] = 255
                stamp = t + camera_offset_ns
                frame = CameraFrame(f"/camera/{c}/image", f"camera_{c}", stamp, stamp, rgb)
                if jpeg is None:
                    w.write_image(frame)
                    continue
                data = jpeg(
                    i, cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))[1].tobytes()
                )
                w.write_compressed_image(frame.topic, frame.frame_id, stamp, stamp, "jpeg", data)
    return path
