"""A track's range and 3D position from the LiDAR points in its box, and its 3D velocity.

`box_position`, for one box of camera C:

1. **Central part.** The scan is projected into the camera (`mcaptools.depth.project_points`:
   z-depth, pixel centres at integers); the points whose pixels fall in the box's central
   `inner_fraction` (of its width and height) are kept. A person fills little of their
   box: around the head, between the legs and beside the torso the box shows what is
   behind; its centre is mostly torso (KITTI object frame 000000: 995 of the whole box's 1495
   points are the bushes and trees behind the pedestrian, 150 of the central half's 396).
   The centre also leaves out the ground at the feet, which lies at the person's depth.
2. **Nearest mode.** The central points' depths are binned (`bin_m`) from the nearest one;
   each bin's count is summed over `mode_window_bins` neighbouring bins. The first
   window, from the near side, that holds `min_points` points and `min_share` of the
   central points starts the mode; it climbs to the local maximum of the window counts
   just beyond. A lone nearer point (a twig, rain, a stray return) is not enough to start
   a mode, and the background behind (bushes, a wall) is never reached once the person is.
3. **Cluster.** The central points within `band_m` of the median depth of the mode's window
   are the cluster: `range_m` is their median z-depth (the convention of the depth images
   and of KITTI's labels, which give the z of the box centre), `centroid_lidar` their mean
   position in the LiDAR frame, `points` how many there are.

`box_positions` does it for several boxes with one projection of the scan (a 120k-point
KITTI scan: 1.5 ms to project, then ~70 us a box; 10 boxes 3.1 ms, 50 boxes 5.8 ms).

`VelocityEstimator`: the 3D velocity from successive positions, the least-squares slope
over the last `window_s` of samples, stamps taken as they come (irregular, dropped frames).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mcaptools.depth import project_points
from mcaptools.errors import UsageError
from mcaptools.types import BoolArray, CameraCalibration, Float32Array, FloatArray, IntArray
from mcaptools.units import NS_PER_S


@dataclass(frozen=True)
class PositionConfig:
    """Every parameter of `box_position` (the module docstring gives the steps)."""

    inner_fraction: float = 0.5
    """Share of the box's width and height, around its centre, whose points are used
    (as `mcaptools.depth.BOX_INNER_FRACTION`)."""
    bin_m: float = 0.2
    """Width of a depth-histogram bin."""
    mode_window_bins: int = 3
    """Bins summed to count a mode (3 x 0.2 = 0.6 m: a person's visible surface spans
    0.2-0.5 m in depth; KITTI 000000's pedestrian 8.11-8.91 m)."""
    min_points: int = 3
    """Fewest points in a mode's window, and in the cluster, for a position."""
    min_share: float = 0.1
    """Least share of the central points a mode's window must hold: a few points on a
    branch in front are not the person."""
    band_m: float = 0.5
    """Half-width of the depth band around the mode that makes the cluster."""
    max_depth_m: float = 80.0
    """Points farther than this (z-depth) are ignored."""
    occluder_gap_m: float = 1.0
    """`CameraTracking.locate`: in the box of a track the LiDAR saw this frame (FUSED or
    DEPTH, its range the cluster's), points nearer than that range by more than this are
    something in front of the pedestrian (a parked car over his legs), not him."""

    def __post_init__(self) -> None:
        if not 0.0 < self.inner_fraction <= 1.0:
            raise UsageError(
                f"PositionConfig.inner_fraction must be in (0, 1], got {self.inner_fraction}"
            )
        if not (self.bin_m > 0 and self.band_m > 0 and self.mode_window_bins >= 1):
            raise UsageError(
                "PositionConfig.bin_m and band_m must be > 0 and mode_window_bins >= 1, got "
                f"{self.bin_m}, {self.band_m}, {self.mode_window_bins}"
            )


@dataclass(frozen=True)
class Position3D:
    """Where a box's object is: `range_m` its z-depth in the camera (metres),
    `centroid_lidar` (3,) the mean of its points in the LiDAR frame, `points` how many."""

    range_m: float
    centroid_lidar: FloatArray
    points: int


def box_position(
    points_lidar: Float32Array,
    lidar_to_camera: FloatArray,
    calib: CameraCalibration,
    box_xyxy: Sequence[float] | FloatArray,
    config: PositionConfig | None = None,
) -> Position3D | None:
    """Range and 3D position of the nearest coherent cluster of LiDAR points (N, 3) in the
    central part of a box [x_min, y_min, x_max, y_max] (pixels) of camera `calib`; None
    when too few points fall there."""
    box = np.asarray(box_xyxy, dtype=np.float64).reshape(1, 4)
    return box_positions(points_lidar, lidar_to_camera, calib, box, config)[0]


def box_positions(
    points_lidar: Float32Array,
    lidar_to_camera: FloatArray,
    calib: CameraCalibration,
    boxes_xyxy: FloatArray,
    config: PositionConfig | None = None,
    min_depth_m: FloatArray | None = None,
) -> list[Position3D | None]:
    """`box_position` of each box (N, 4), the scan projected once for all of them;
    `min_depth_m` (N,): points nearer than this in each box are left out (0: none)."""
    cfg = config or PositionConfig()
    hit = project_points(points_lidar, lidar_to_camera, calib, max_depth_m=cfg.max_depth_m)
    xyz = np.asarray(points_lidar, dtype=np.float64).reshape(-1, 3)
    boxes = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4)
    nearest = np.zeros(len(boxes)) if min_depth_m is None else np.asarray(min_depth_m, float)
    found: list[Position3D | None] = []
    for box, near in zip(boxes, nearest, strict=True):
        central = _in_central_part(hit.col, hit.row, box, cfg.inner_fraction)
        inside = np.flatnonzero(central & (hit.depth >= near))
        found.append(_cluster(hit.depth[inside].astype(np.float64), xyz[hit.index[inside]], cfg))
    return found


def _cluster(depth: FloatArray, xyz: FloatArray, cfg: PositionConfig) -> Position3D | None:
    """The position of the points (M,) depths, (M, 3) LiDAR xyz near their nearest mode."""
    centre = _nearest_mode(depth, cfg)
    if centre is None:
        return None
    member = np.abs(depth - centre) <= cfg.band_m
    count = int(np.count_nonzero(member))
    if count < cfg.min_points:
        return None
    return Position3D(
        range_m=float(np.median(depth[member])),
        centroid_lidar=xyz[member].mean(axis=0),
        points=count,
    )


def _in_central_part(
    col: IntArray, row: IntArray, box_xyxy: Sequence[float] | FloatArray, fraction: float
) -> BoolArray:
    """Which pixels (col, row) have their centres inside the box's central `fraction`."""
    x_min, y_min, x_max, y_max = (float(v) for v in box_xyxy)
    cx, cy = (x_min + x_max) / 2, (y_min + y_max) / 2
    half_w, half_h = (x_max - x_min) * fraction / 2, (y_max - y_min) * fraction / 2
    u, v = col + 0.5, row + 0.5  # pixel centres in the corner convention of types.py
    return np.asarray(
        (u >= cx - half_w) & (u <= cx + half_w) & (v >= cy - half_h) & (v <= cy + half_h),
        dtype=np.bool_,
    )


def _nearest_mode(depth: FloatArray, cfg: PositionConfig) -> float | None:
    """Median depth of the nearest histogram mode with enough points (step 2), or None."""
    need = max(cfg.min_points, math.ceil(cfg.min_share * depth.size))
    if depth.size < need:
        return None
    near = float(depth.min())
    bins = np.floor((depth - near) / cfg.bin_m).astype(np.int64)
    counts = np.bincount(bins)
    windows = np.convolve(counts, np.ones(cfg.mode_window_bins, dtype=np.int64), mode="valid")
    if windows.size == 0:  # all points within fewer bins than one window
        windows = np.array([counts.sum()])
    enough = np.flatnonzero(windows >= need)
    if enough.size == 0:
        return None
    start = int(enough[0])
    while start + 1 < windows.size and windows[start + 1] > windows[start]:
        start += 1
    in_window = (bins >= start) & (bins < start + cfg.mode_window_bins)
    return float(np.median(depth[in_window]))


# -- velocity -----------------------------------------------------------------------------


@dataclass(frozen=True)
class VelocityConfig:
    """How `VelocityEstimator` smooths: a least-squares line through the recent positions."""

    window_s: float = 1.0
    """Positions older than this (before the newest) are forgotten. At 10 Hz with 0.1 m of
    position noise a 1 s window gives ~0.11 m/s of velocity noise (sigma / sqrt(sum of
    (t - mean t)^2)) and follows a change of pace within about half of it."""
    min_samples: int = 3
    """Fewest positions for a velocity (two give a raw difference, noisy)."""
    min_span_s: float = 0.15
    """Least time between the oldest and newest position used."""
    max_gap_s: float = 1.0
    """A position more than this after the previous one starts afresh (the track was
    lost and re-found, or its box jumped to another object)."""


class VelocityEstimator:
    """3D velocity (m/s, in the frame of the positions) of one track from its successive
    positions: keep one per track id."""

    def __init__(self, config: VelocityConfig | None = None) -> None:
        self.config = config or VelocityConfig()
        self._samples: deque[tuple[int, FloatArray]] = deque()

    def update(self, position_m: Sequence[float] | FloatArray, stamp_ns: int) -> FloatArray | None:
        """Adds a position (3,) at `stamp_ns`; returns the velocity (3,) or None (too few
        samples yet). A position at the newest stamp replaces it; an older one is refused."""
        p = np.asarray(position_m, dtype=np.float64).reshape(3)
        cfg = self.config
        if self._samples:
            last_ns = self._samples[-1][0]
            if stamp_ns < last_ns:
                raise ValueError(
                    f"VelocityEstimator: position at {stamp_ns} ns is older than the last one "
                    f"({last_ns} ns); feed positions in stamp order"
                )
            if stamp_ns == last_ns:
                self._samples.pop()
            elif (stamp_ns - last_ns) / NS_PER_S > cfg.max_gap_s:
                self._samples.clear()
        self._samples.append((stamp_ns, p))
        while (stamp_ns - self._samples[0][0]) / NS_PER_S > cfg.window_s:
            self._samples.popleft()
        return self.velocity_mps

    @property
    def velocity_mps(self) -> FloatArray | None:
        """The least-squares slope of the kept positions against time, or None."""
        if len(self._samples) < self.config.min_samples:
            return None
        t = np.array([s for s, _ in self._samples], dtype=np.float64)
        t = (t - t[-1]) / NS_PER_S
        if t[-1] - t[0] < self.config.min_span_s:
            return None
        p = np.stack([q for _, q in self._samples])
        dt = t - t.mean()
        return np.asarray(dt @ (p - p.mean(axis=0)) / float(dt @ dt), dtype=np.float64)
