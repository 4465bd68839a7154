"""Box geometry on (N, 4) float arrays [x_min, y_min, x_max, y_max] in pixels."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from mcaptools.types import FloatArray, IntArray


def areas(xyxy: FloatArray) -> FloatArray:
    """(N,) areas; boxes with x_max < x_min or y_max < y_min have area 0."""
    wh = np.clip(xyxy[:, 2:4] - xyxy[:, 0:2], 0.0, None)
    return wh[:, 0] * wh[:, 1]


def intersections(a: FloatArray, b: FloatArray) -> FloatArray:
    """(N, M) intersection areas of every box of `a` with every box of `b`."""
    a = np.asarray(a, np.float64).reshape(-1, 4)
    b = np.asarray(b, np.float64).reshape(-1, 4)
    top_left = np.maximum(a[:, None, :2], b[None, :, :2])
    bottom_right = np.minimum(a[:, None, 2:], b[None, :, 2:])
    wh = np.clip(bottom_right - top_left, 0.0, None)
    return np.asarray(wh[..., 0] * wh[..., 1], np.float64)


def iou_matrix(a: FloatArray, b: FloatArray) -> FloatArray:
    """(N, M) intersection over union of every box of `a` with every box of `b`, in [0, 1]."""
    a = np.asarray(a, np.float64).reshape(-1, 4)
    b = np.asarray(b, np.float64).reshape(-1, 4)
    inter = intersections(a, b)
    union = areas(a)[:, None] + areas(b)[None, :] - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        iou = np.where(union > 0, inter / union, 0.0)
    return np.clip(iou, 0.0, 1.0)


def nms(xyxy: FloatArray, scores: FloatArray, iou_threshold: float) -> IntArray:
    """Greedy non-maximum suppression: indices kept, highest score first.

    A box is dropped when its IoU with a kept, higher-scoring box exceeds `iou_threshold`.
    Ties in score keep the lower index first, so the result is deterministic.
    """
    order = np.lexsort((np.arange(len(scores)), -np.asarray(scores)))
    keep: list[int] = []
    suppressed = np.zeros(len(order), bool)
    iou = iou_matrix(xyxy, xyxy)
    for rank, i in enumerate(order):
        if suppressed[rank]:
            continue
        keep.append(int(i))
        suppressed[rank + 1 :] |= iou[i, order[rank + 1 :]] > iou_threshold
    return np.asarray(keep, np.int64)


def clip_to_image(xyxy: FloatArray, width: int, height: int) -> FloatArray:
    """Boxes clipped to the image [0, width] x [0, height]."""
    out = np.asarray(xyxy, np.float64).copy()
    out[:, 0::2] = np.clip(out[:, 0::2], 0.0, width)
    out[:, 1::2] = np.clip(out[:, 1::2], 0.0, height)
    return out


def pair_box(camera: npt.ArrayLike, lidar: npt.ArrayLike) -> FloatArray:
    """The (4,) xyxy box of a pedestrian both sensors found: the camera's box, its bottom taken
    down to the LiDAR box's where that is lower. A LiDAR box's bottom is its cluster's points
    dropped onto the ground under them (`mcaptools.detect.geometric`, step 7): the feet, which
    the camera's box stops short of when the legs are dark or cut off. Its top and sides stay
    the camera's (a sparse LiDAR's top beam may pass under the head, and its boxes are widened,
    `GuidedConfig.min_width_m`). Measured in docs/history.md "Tracker rules as they came in": "A
    pair's box reaches the LiDAR's ground"."""
    box = np.array(camera, np.float64).reshape(4)
    box[3] = max(box[3], float(np.asarray(lidar, np.float64).reshape(4)[3]))
    return box


def either_right(a: float, b: float) -> float:
    """The score of a box two sensors both found: 1 - (1 - a)(1 - b), the chance that at
    least one is right if each is, independently, as sure as its calibrated score says."""
    return 1.0 - (1.0 - a) * (1.0 - b)
