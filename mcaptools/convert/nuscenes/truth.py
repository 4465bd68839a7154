"""Pedestrian truth of one camera image from the nuScenes 3D boxes of its sample.

A box is in the global frame. Into the camera: global -> ego by the ego pose at the camera's
own stamp (each camera fires as the LiDAR sweeps past it, up to ~45 ms from the sample's
stamp, and the car moves meanwhile), then ego -> camera by its calibrated_sensor. The 2D box
is the bounding rectangle of the 8 projected corners, clipped to the image; a box that
reaches behind the near plane is first cut there (its corners in front plus the points where
its edges cross the plane), so a pedestrian beside the lens still gets the part in view. A box
wholly behind the near plane or outside the image is left out. Pixel-edge coordinates: (0, 0)
is the top-left corner of the top-left pixel, so a projected u (pixel centres at integers,
as K has them) is x = u + 0.5.

`track_id`: the instance's (the same pedestrian across samples). `range_m`: the z-depth of the
box centre in the camera frame, as the depth images measure it (and as the KITTI and info-file
converters write it). `visibility`: the annotation's level (over all six cameras, not this
one), 0 where the download has no visibility table.

Boxes with no LiDAR point (`MIN_LIDAR_POINTS`) go to the ignore list, which the converter
writes on `C/pedestrians/truth_ignore`; boxes under 25 px tall stay in the truth, where
`mcaptools.eval.truth.ignored` already marks them (and visibility under 0.5).
"""

from __future__ import annotations

import numpy as np

from mcaptools.convert.nuscenes.tables import Annotation, SampleData
from mcaptools.types import Boxes, BoxSource, FloatArray

NEAR_PLANE_M = 0.1
"""Box parts nearer than this in front of the lens are cut off before projecting: a point at
depth 0 projects to infinity. The devkit's "in front of the camera" test uses the same 0.1 m."""
MIN_LIDAR_POINTS = 1
"""A box with fewer LiDAR points is an ignore region: its annotators placed it from other
frames or the camera alone, no depth image can show it, and the nuScenes detection benchmark
drops such boxes too. A detection on it is neither right nor wrong."""
PIXEL_CENTRE_OFFSET = 0.5
"""K maps to pixel-centre coordinates (integers at pixel centres); boxes are in pixel-edge
coordinates (types.py), half a pixel further."""
TRUTH_DECIMALS = 3
"""Boxes and ranges are rounded to 1e-3 px and m: the matrix products behind them round their
last bit differently on other CPUs, and truth is what every evaluation counts against."""
CORNER_SIGNS = np.array(
    [
        [1, 1, 1],
        [1, -1, 1],
        [1, -1, -1],
        [1, 1, -1],
        [-1, 1, 1],
        [-1, -1, 1],
        [-1, -1, -1],
        [-1, 1, -1],
    ],
    np.float64,
)
"""The 8 corners as signs of (length, width, height) / 2 along the box's x, y, z (the devkit's
order: 0-3 the front face, 4-7 the back)."""
BOX_EDGES = (
    (0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4),
    (0, 4), (1, 5), (2, 6), (3, 7),
)  # fmt: skip
"""The 12 edges of a box as pairs of corner indices (`CORNER_SIGNS`)."""


def box_corners(box: Annotation) -> FloatArray:
    """(8, 3) corners of `box` in the global frame."""
    width, length, height = box.size_wlh
    local = CORNER_SIGNS * (np.array([length, width, height]) / 2.0)
    return np.asarray(local @ box.rotation.T + box.centre, np.float64)


def global_to_camera(data: SampleData) -> FloatArray:
    """(4, 4) global -> camera of one camera file: its ego pose, then its calibration."""
    camera_to_global = data.ego_to_global @ data.sensor.sensor_to_ego
    return np.asarray(np.linalg.inv(camera_to_global), np.float64)


def clip_to_near_plane(points: FloatArray) -> FloatArray:
    """The vertices of a box's part in front of the near plane: (M, 3), M = 0 when the box is
    wholly behind it. `points` (8, 3) are its corners in the camera frame (z forward)."""
    z = points[:, 2]
    kept = [points[z >= NEAR_PLANE_M]]
    for a, b in BOX_EDGES:
        if (z[a] >= NEAR_PLANE_M) != (z[b] >= NEAR_PLANE_M):
            t = (NEAR_PLANE_M - z[a]) / (z[b] - z[a])
            kept.append((points[a] + t * (points[b] - points[a]))[None, :])
    return np.concatenate(kept)


def image_box(corners_camera: FloatArray, K: FloatArray, width: int, height: int) -> FloatArray:
    """(4,) x_min, y_min, x_max, y_max of the box with `corners_camera` (8, 3), clipped to
    the image; NaNs when no part of it is in front of the camera and in the image."""
    front = clip_to_near_plane(corners_camera)
    if not len(front):
        return np.full(4, np.nan)
    uvw = front @ K.T
    uv = uvw[:, :2] / uvw[:, 2:3] + PIXEL_CENTRE_OFFSET
    x0, y0 = np.maximum(uv.min(axis=0), 0.0)
    x1, y1 = np.minimum(uv.max(axis=0), [float(width), float(height)])
    if x1 <= x0 or y1 <= y0:
        return np.full(4, np.nan)
    return np.array([x0, y0, x1, y1])


def camera_truth(
    boxes: list[Annotation], data: SampleData, width: int, height: int
) -> tuple[Boxes, Boxes]:
    """(truth, ignore regions) of one camera image of `width` x `height` from its sample's
    pedestrian boxes; `data` is the camera's file (its stamp's ego pose, its calibration)."""
    K = data.sensor.K
    if K is None:
        raise ValueError(f"{data.filename}: not a camera (no camera_intrinsic)")
    to_camera = global_to_camera(data)
    rows, kept = [], []
    for box in boxes:
        corners = box_corners(box) @ to_camera[:3, :3].T + to_camera[:3, 3]
        xyxy = image_box(corners, K, width, height)
        if np.isfinite(xyxy).all():
            depth = float((to_camera[:3, :3] @ box.centre + to_camera[:3, 3])[2])
            rows.append((xyxy, max(depth, 0.0)))
            kept.append(box)
    everything = Boxes.create(
        np.round(np.array([r[0] for r in rows], np.float64).reshape(-1, 4), TRUTH_DECIMALS),
        track_id=[b.track_id for b in kept],
        source=np.full(len(kept), BoxSource.TRUTH),
        range_m=np.round([r[1] for r in rows], TRUTH_DECIMALS),
        visibility=[b.visibility for b in kept],
    )
    sparse = np.array([b.num_lidar_pts < MIN_LIDAR_POINTS for b in kept], bool)
    return everything.take(~sparse), everything.take(sparse)
