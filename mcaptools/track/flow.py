"""Optical-flow velocity of boxes: sparse Lucas-Kanade inside each box, forward-backward checked.

The flow observation of the tracker: between two consecutive frames of one camera,

1. **Grey once.** Each frame is converted to grey once; the current frame's grey is
   cached and reused as the previous frame's on the next call (when the same array object
   comes back as `prev`). OpenCV's Python binding does not take prebuilt pyramids
   (`cv2.buildOpticalFlowPyramid`'s output is refused by `calcOpticalFlowPyrLK`), so each
   LK call builds its own.
2. **Features only where the boxes are.** `cv2.goodFeaturesToTrack` runs on each box's
   crop of the previous grey frame (its central `inner_fraction`, clipped to the image),
   at most `max_features_per_box` corners, `min_distance_px` apart, at least
   `quality_level` times the crop's best corner response. A crop costs a few hundred
   microseconds at most; the whole image is never scanned.
3. **One LK call forward, one backward.** All boxes' points go through
   `cv2.calcOpticalFlowPyrLK` together (prev -> cur), and the tracked points back
   (cur -> prev). A point is good when both calls track it (status 1, which includes
   LK's own texture test `min_eigen_threshold`) and it comes back within
   `max_fb_error_px` of where it started (Kalal et al., "Forward-backward error", 2010):
   points on an occluder, on a region that changed, or on a flat patch fail it.
4. **Robust median.** A box's displacement is the per-axis median of its good points'
   displacements (a person's box also holds background; the median follows the majority,
   the person, while they fill most of the central part); its velocity is that over
   `dt_s`. A box with fewer than `min_good_points` good points has no velocity (valid
   False, velocity 0).

Velocities are pixels per second in the image's own pixels: +x right, +y down.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from mcaptools.errors import UsageError
from mcaptools.types import BoolArray, Float32Array, FloatArray, IntArray, UInt8Array

_GREY_CHANNELS = 3


@dataclass(frozen=True)
class FlowConfig:
    """Every parameter of `BoxFlow` (the module docstring gives the steps)."""

    max_features_per_box: int = 30
    """Most corners taken in one box (`maxCorners`): 30 keep the median stable (a person
    box gives 20-30 good points) at ~2 us of LK per point."""
    quality_level: float = 0.01
    """Corners weaker than this share of the crop's strongest corner are dropped
    (`qualityLevel`); relative, so a dim night box still gets its corners."""
    min_distance_px: float = 3.0
    """Least distance between two corners of a box (`minDistance`): spreads them over it."""
    corner_block_px: int = 3
    """Side of the window over which a corner's gradient matrix is summed (`blockSize`)."""
    inner_fraction: float = 0.8
    """Share of a box's width and height (around its centre) where corners are taken:
    the outer rim of a pedestrian's box is mostly background."""
    window_px: int = 15
    """Side of the LK window at each pyramid level (`winSize`, odd)."""
    pyramid_levels: int = 3
    """Pyramid levels above the full image (`maxLevel`): 3 tracks motions up to about
    window_px * 2**3 / 2 = 60 px between frames."""
    max_iterations: int = 20
    """LK iterations per level at most (termination criterion)."""
    epsilon_px: float = 0.03
    """LK stops at a level when the update is smaller than this (termination criterion)."""
    min_eigen_threshold: float = 1e-3
    """LK's texture test (`minEigThreshold`): the smaller eigenvalue of the window's
    gradient matrix over its pixel count (grey 0..255 scaled to 0..1) below which a point
    is not tracked; an absolute test where `quality_level` is relative to the crop, so a
    flat patch (sky, a wall) with sensor noise gives no points. OpenCV's default is 1e-4."""
    max_fb_error_px: float = 1.0
    """Forward-backward error (px) above which a point is dropped."""
    max_residual: float = 15.0
    """LK's residual (`err`: mean absolute grey difference, 0..255, between a point's
    window and where it was tracked to) above which a point is dropped, each way. On a
    region that changed (an occluder came in) LK often barely moves a point, forward and
    back, so it passes the forward-backward check; its residual gives it away: on a new
    random texture 0-8 of 30 points pass the forward-backward check, their residuals
    17-40, and none passes this (at 20, 1 point in 40 trials' boxes did). On KITTI raw
    (7 frame pairs, 50 boxes each) the points that pass the forward-backward check have
    residuals of 4.1 median, 12.3 at the 95th and 21.5 at the 99th percentile: 15 drops
    3% of them."""
    min_good_points: int = 3
    """Fewest good points for a box to have a velocity."""
    max_gap_s: float = 0.2
    """Frames further apart than this (s) are not compared (the tracker gets no flow): the
    pyramid follows about 60 px between frames (`pyramid_levels`), and half a second apart
    (nuScenes keyframes, 2 Hz) a pedestrian near a moving vehicle moves 100-300 px and turns,
    his limbs in other places. Measured (benchmarks/ablation.py, scene-0523 at IoU 0.3):
    flow at 2 Hz cost the YOLOv8 of the tests IDF1 0.573 -> 0.483 (identity switches 4 ->
    6), the bundled SSDLite 2 false track boxes; on the simulated 2 Hz logs (seeds 900-901)
    it helped the bundled SSDLite (tracks LAMR 43.1% -> 38.2%), whose rendered textures
    move rigidly: the real logs decide. 10 Hz and faster: unchanged."""

    def __post_init__(self) -> None:
        if self.window_px < 3 or self.window_px % 2 == 0:
            raise UsageError(f"FlowConfig.window_px must be odd and >= 3, got {self.window_px}")
        if not 0.0 < self.inner_fraction <= 1.0:
            raise UsageError(
                f"FlowConfig.inner_fraction must be in (0, 1], got {self.inner_fraction}"
            )
        if self.max_features_per_box < 1 or self.min_good_points < 1:
            raise UsageError(
                "FlowConfig.max_features_per_box and min_good_points must be >= 1, got "
                f"{self.max_features_per_box} and {self.min_good_points}"
            )


@dataclass(frozen=True)
class BoxDisplacements:
    """What `BoxFlow.displacements` measured for N boxes: `displacement_px` (N, 2) median
    (dx, dy) of the good points (0 where not valid), `good_points` (N,) how many points
    passed, `valid` (N,) whether that is at least `min_good_points`."""

    displacement_px: FloatArray
    good_points: IntArray
    valid: BoolArray


@dataclass
class _Frame:
    """One grey frame, kept for reuse as the next call's `prev`."""

    source: UInt8Array
    grey: UInt8Array


class BoxFlow:
    """Velocity of boxes between consecutive frames of one camera (one per camera: it
    caches the last frame's grey)."""

    def __init__(self, config: FlowConfig | None = None) -> None:
        self.config = config or FlowConfig()
        self._last: _Frame | None = None

    def velocities(
        self, prev: UInt8Array, cur: UInt8Array, boxes: FloatArray, dt_s: float
    ) -> tuple[FloatArray, BoolArray]:
        """(N, 2) velocity (px/s, +x right, +y down) and (N,) valid of boxes (N, 4) xyxy
        drawn in `prev`, between `prev` and `cur` ((H, W, 3) RGB or (H, W) grey) taken
        `dt_s` seconds apart."""
        if not (dt_s > 0 and math.isfinite(dt_s)):
            raise ValueError(f"BoxFlow.velocities needs dt_s > 0 (from the stamps), got {dt_s}")
        moved = self.displacements(prev, cur, boxes)
        return moved.displacement_px / dt_s, moved.valid

    def displacements(
        self, prev: UInt8Array, cur: UInt8Array, boxes: FloatArray
    ) -> BoxDisplacements:
        """Median displacement (px) of each box's good points from `prev` to `cur`."""
        xyxy = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
        n = len(xyxy)
        if prev.shape[:2] != cur.shape[:2]:
            raise ValueError(
                f"BoxFlow: frames differ in size ({prev.shape[:2]} vs {cur.shape[:2]})"
            )
        before = self._frame(prev, reuse=True)
        after = self._frame(cur, reuse=False)
        self._last = after
        points, owner = self._features(before.grey, xyxy)
        moved, good = self._track(before, after, points)
        return _medians(moved[good], owner[good], n, self.config)

    # -- steps ----------------------------------------------------------------------------

    def _frame(self, image: UInt8Array, *, reuse: bool) -> _Frame:
        """Grey of `image`; the cached one when it is the last call's `cur`."""
        if reuse and self._last is not None and self._last.source is image:
            return self._last
        return _Frame(image, _grey(image))

    @property
    def _window(self) -> tuple[int, int]:
        return (self.config.window_px, self.config.window_px)

    def _features(self, grey: UInt8Array, xyxy: FloatArray) -> tuple[Float32Array, IntArray]:
        """Corners (M, 2) float32 (x, y) of every box's crop and (M,) the box each belongs to."""
        cfg = self.config
        height, width = grey.shape
        found: list[Float32Array] = []
        owners: list[IntArray] = []
        for k, (c0, r0, c1, r1) in enumerate(_crops(xyxy, cfg.inner_fraction, width, height)):
            if c1 - c0 < cfg.corner_block_px or r1 - r0 < cfg.corner_block_px:
                continue
            corners = cv2.goodFeaturesToTrack(
                grey[r0:r1, c0:c1],
                maxCorners=cfg.max_features_per_box,
                qualityLevel=cfg.quality_level,
                minDistance=cfg.min_distance_px,
                blockSize=cfg.corner_block_px,
            )
            if corners is None:
                continue
            xy = corners.reshape(-1, 2) + np.array([c0, r0], dtype=np.float32)
            found.append(xy.astype(np.float32))
            owners.append(np.full(len(xy), k, dtype=np.int64))
        if not found:
            return np.zeros((0, 2), np.float32), np.zeros(0, np.int64)
        return np.concatenate(found), np.concatenate(owners)

    def _track(
        self, before: _Frame, after: _Frame, points: Float32Array
    ) -> tuple[FloatArray, BoolArray]:
        """(M, 2) forward displacements of the points and (M,) which of them pass LK both
        ways and the forward-backward check."""
        if len(points) == 0:
            return np.zeros((0, 2)), np.zeros(0, dtype=np.bool_)
        start = points.reshape(-1, 1, 2)
        ahead, ok_ahead = self._lk(before.grey, after.grey, start)
        back, ok_back = self._lk(after.grey, before.grey, ahead)
        fb_error = np.linalg.norm((back - start).reshape(-1, 2), axis=1)
        moved = (ahead - start).reshape(-1, 2).astype(np.float64)
        good = ok_ahead & ok_back & (fb_error <= self.config.max_fb_error_px)
        return moved, np.asarray(good, dtype=np.bool_)

    def _lk(
        self, frm: UInt8Array, to: UInt8Array, start: Float32Array
    ) -> tuple[Float32Array, BoolArray]:
        cfg = self.config
        criteria = (
            cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS,
            cfg.max_iterations,
            cfg.epsilon_px,
        )
        moved, status, residual = cv2.calcOpticalFlowPyrLK(
            frm,
            to,
            start,
            np.empty_like(start),
            winSize=self._window,
            maxLevel=cfg.pyramid_levels,
            criteria=criteria,
            minEigThreshold=cfg.min_eigen_threshold,
        )
        ok = (status.reshape(-1) == 1) & (residual.reshape(-1) <= cfg.max_residual)
        return np.asarray(moved, np.float32), np.asarray(
            ok & np.isfinite(moved).reshape(-1, 2).all(axis=1)
        )


def _grey(image: UInt8Array) -> UInt8Array:
    """(H, W) uint8 grey of an (H, W, 3) RGB or (H, W) grey image."""
    if image.ndim == 2:
        return np.ascontiguousarray(image, dtype=np.uint8)
    if image.ndim == 3 and image.shape[2] == _GREY_CHANNELS:
        return np.asarray(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY), dtype=np.uint8)
    raise ValueError(f"BoxFlow needs (H, W, 3) RGB or (H, W) grey images, got {image.shape}")


def _crops(
    xyxy: FloatArray, inner_fraction: float, width: int, height: int
) -> list[tuple[int, int, int, int]]:
    """(col0, row0, col1, row1) half-open pixel ranges of each box's central part, clipped
    to the image (pixels whose centres lie inside count; may be empty)."""
    centre = (xyxy[:, :2] + xyxy[:, 2:]) / 2
    half = (xyxy[:, 2:] - xyxy[:, :2]) * inner_fraction / 2
    low = np.ceil(centre - half - 0.5)
    high = np.floor(centre + half - 0.5) + 1
    limit = np.array([width, height], dtype=np.float64)
    low = np.clip(np.nan_to_num(low), 0, limit).astype(np.int64)
    high = np.clip(np.nan_to_num(high), 0, limit).astype(np.int64)
    return [(int(a), int(b), int(c), int(d)) for (a, b), (c, d) in zip(low, high, strict=True)]


def _medians(moved: FloatArray, owner: IntArray, n: int, cfg: FlowConfig) -> BoxDisplacements:
    """Per-box median displacement of the good points: `moved` (M, 2), `owner` (M,) box."""
    count = np.bincount(owner, minlength=n).astype(np.int64)
    displacement = np.zeros((n, 2), dtype=np.float64)
    valid = count >= cfg.min_good_points
    if owner.size:
        order = np.argsort(owner, kind="stable")
        groups = np.split(moved[order], np.cumsum(count)[:-1])
        for k in np.flatnonzero(valid):
            displacement[k] = np.median(groups[k], axis=0)
    return BoxDisplacements(displacement, count, np.asarray(valid, dtype=np.bool_))
