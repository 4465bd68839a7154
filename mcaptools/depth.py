"""Depth images from LiDAR scans: the spherical range image and the projection into a camera.

Step 1 of the method (DESIGN.md): a scan becomes a range image (rows = elevation bins,
columns = azimuth bins, value = range r) and, for fusion, a camera-sized depth image x_s
(z-depth in metres, nearest point wins, 0 where no point falls). Both stay float32 metres;
`depth_to_grey` and `depth_to_jet` render them for viewing.

Every cell, pixel and grey level is computed in float64 and rounded once (to an index, a
float32 range or a uint8 level), so CPUs agree on them: their vector kernels (numpy's
AVX-512 or AVX2 arctan2, OpenBLAS's, OpenCV's) differ by ~1e-16 in float64, which moves a
point to the next cell only when it lies that close to a cell edge, and a value by at most
one float32 step. In float32 they did not: on the day sample log an AVX-512 CPU put one
point of 300k in the next column of the range image (float32 arctan2 differs by an ulp).

Conventions
-----------
* Range images are in the LiDAR's own frame, z up. Azimuth theta = atan2(y, x); the
  centre column is at theta = `center_azimuth_deg` (default 0: the sensor's +x, forward
  for KITTI's Velodyne) and columns run clockwise seen from above, so with x forward and
  y left: behind at column 0, left (+90 deg) at cols/4, forward at cols/2, right at
  3 cols/4. Read like a panorama from the driver's seat: left of the car on the left.
  nuScenes mounts LIDAR_TOP with x right and y forward: centre it with
  `center_azimuth_deg=90` (the base_link -> LiDAR transform tells).
* Elevation phi = atan2(z, hypot(x, y)); row 0 is the top (phi = elevation_max_deg).
* Camera projection (common.md): X_cam = lidar_to_camera @ X_lidar, X_rect = R @ X_cam,
  (u, v, w) = P @ [X_rect, 1], depth = w, column = floor(u / w + 0.5), row =
  floor(v / w + 0.5). Points with w <= min_depth_m never land in the image. An all-zero
  P means [K | 0].
* `depth_in_box` / `median_depth_in_box` read a box's depth from its central half (a
  person fills little of their box; see there).
* Nearest wins is `np.minimum.at` into an inf-filled image: measured 0.3 ms for 120k
  points on NumPy 2.4 (sorting by depth and assigning, or a lexsort, took 3-22 ms).

Range-image presets and how they were fitted (measured on ../shared/data)
-------------------------------------------------------------------------
Where the beams are evenly spaced (`hdl32e`, `for_points`) the rows are centred on them:
the span is the beam span widened by half a beam spacing at each end, so the extreme
beams sit mid-row instead of on an edge (where half their points would be dropped).

* `hdl64e()` (KITTI, Velodyne HDL-64E): 64 rows, 2048 columns, -23.25..+4.75 deg. The 64
  beams are not evenly spaced (about 0.35 deg above -8.5 deg, 0.5 deg below), so no span
  gives one beam per row; this one was picked by a 0.25 deg grid search to maximise the
  share of points that keep a cell of their own (nearest-wins drops the rest) over the 23
  KITTI raw/object scans: 80.5% on average (worst scan 79.2%), against 77.1% for the
  datasheet's -24.9..+2.0 and 78.9% for -25..+3. Far points (r > 10 m) reach only
  +2.2..+3.1 deg, but the top beams see nearby vehicles (2.7-4 m) at up to +6.4 deg, as
  the lasers sit above the sensor origin. The scans hold 1750-2070 points per beam, so
  2048 columns (0.176 deg).
* `hdl32e()` (nuScenes LIDAR_TOP, Velodyne HDL-32E): 32 rows, 1024 columns,
  -31.33..+11.33 deg. The nuScenes ring field puts the 32 beams at median elevations
  -30.6..+10.6 deg, 1.333 deg apart (the datasheet's -30.67..+10.67); widened by half a
  spacing each end, every point beyond 10 m lands in the row of its ring (checked by the
  tests; with -30.67..+10.67 the bottom and top rings straddle the edges). Nearer points
  are skewed by the lasers' offsets (at 3-5 m only 61% land in their ring's row). 1084
  points per beam -> 1024 columns.
* `for_points(points)` fits a cloud: the number of beams from the scan order when it
  can be read (see `detect_beams`), the span from the 0.1/99.9th percentiles of the
  elevation of points beyond `FIT_MIN_RANGE_M` (nearer points are skewed by the
  lasers' offsets from the sensor origin), columns the power of two nearest to the
  points per beam.
* All presets drop points nearer than 1 m: nuScenes has 8029 self-hits (23% of its
  points) at 0.45-0.6 m, on the sensor's own mount.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from mcaptools.errors import UsageError
from mcaptools.types import (
    BoolArray,
    CameraCalibration,
    Float32Array,
    FloatArray,
    IntArray,
    UInt8Array,
)

DEFAULT_MAX_RANGE_M = 120.0
"""Rated range of the Velodyne HDL-64E/HDL-32E; beyond it returns are noise."""
DEFAULT_MIN_RANGE_M = 1.0
"""Returns nearer than this hit the vehicle or the sensor mount (nuScenes: 0.45-0.6 m)."""
DEFAULT_MIN_DEPTH_M = 0.1
DEFAULT_MAX_DEPTH_M = DEFAULT_MAX_RANGE_M
BOX_INNER_FRACTION = 0.5
"""Share of a box's width and height, around its centre, that `median_depth_in_box` reads."""

FIT_MIN_RANGE_M = 3.0
"""`for_points` fits the elevation span on points at least this far away."""
FIT_PERCENTILES = (0.1, 99.9)
"""Robust ends of the elevation distribution used by `for_points`."""
MIN_FITTED_SPAN_DEG = 1.0
"""A cloud flatter than this (one beam, a wall) gets this span, centred on its elevations."""
FALLBACK_ROWS = 64
"""Rows `for_points` uses when the scan order does not tell the beam count."""
MIN_BEAMS, MAX_BEAMS = 4, 256
STEADY_STEP_DEG = 2.0
STEADY_FRACTION = 0.9
"""A scan is in scan order when this share of consecutive points is < STEADY_STEP_DEG apart."""
SAWTOOTH_MIN_JUMP_FRACTION = 0.5
"""A column-major scan's elevation jumps back by at least this share of its span per firing."""
SAWTOOTH_MIN_AGREEMENT = 0.5
"""The most common firing length must account for this share of firings to be trusted."""

_TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class RangeImageConfig:
    """Size and extent of a spherical range image (rows = elevation bins, cols = azimuth bins).

    Points outside [elevation_min_deg, elevation_max_deg), nearer than `min_range_m` or
    beyond `max_range_m` are dropped. The defaults are the HDL-64E (KITTI) preset.
    """

    rows: int = 64
    cols: int = 2048
    elevation_min_deg: float = -23.25
    elevation_max_deg: float = 4.75
    max_range_m: float = DEFAULT_MAX_RANGE_M
    min_range_m: float = DEFAULT_MIN_RANGE_M
    center_azimuth_deg: float = 0.0
    """Azimuth (sensor frame) of the centre column; the vehicle's forward, ideally."""

    def __post_init__(self) -> None:
        if self.rows < 1 or self.cols < 1:
            raise UsageError(
                f"RangeImageConfig rows and cols must be >= 1, got {self.rows}x{self.cols}"
            )
        if not self.elevation_min_deg < self.elevation_max_deg:
            raise UsageError(
                "RangeImageConfig elevation_min_deg must be below elevation_max_deg, got "
                f"{self.elevation_min_deg}..{self.elevation_max_deg}"
            )
        if not 0.0 <= self.min_range_m < self.max_range_m:
            raise UsageError(
                f"RangeImageConfig needs 0 <= min_range_m < max_range_m, got "
                f"{self.min_range_m}..{self.max_range_m}"
            )

    @staticmethod
    def hdl64e() -> RangeImageConfig:
        """Velodyne HDL-64E as mounted in KITTI (fitted; see the module docstring)."""
        return RangeImageConfig(
            rows=64, cols=2048, elevation_min_deg=-23.25, elevation_max_deg=4.75
        )

    @staticmethod
    def hdl32e() -> RangeImageConfig:
        """Velodyne HDL-32E as in nuScenes LIDAR_TOP: one row per beam."""
        return RangeImageConfig(
            rows=32,
            cols=1024,
            elevation_min_deg=-31.0 - 1.0 / 3.0,
            elevation_max_deg=11.0 + 1.0 / 3.0,
        )

    @staticmethod
    def for_points(
        points: Float32Array, *, max_range_m: float = DEFAULT_MAX_RANGE_M
    ) -> RangeImageConfig:
        """A configuration fitted to one scan (N, 3): beam count from the scan order, span from
        robust elevation percentiles widened by half a row, columns ~ points per beam."""
        rows = detect_beams(points) or FALLBACK_ROWS
        elevation = _elevation_deg(points)
        far = np.linalg.norm(np.asarray(points, np.float64), axis=1) >= FIT_MIN_RANGE_M
        sample = elevation[far] if np.count_nonzero(far) >= rows else elevation
        if sample.size < 2:
            return replace(RangeImageConfig(), rows=rows, max_range_m=max_range_m)
        low, high = (float(v) for v in np.percentile(sample, FIT_PERCENTILES))
        if high - low < MIN_FITTED_SPAN_DEG:
            low, high = low - MIN_FITTED_SPAN_DEG / 2, high + MIN_FITTED_SPAN_DEG / 2
        half_row = (high - low) / max(rows - 1, 1) / 2.0
        cols = 1 << max(round(math.log2(max(len(points) / rows, 1.0))), 0)
        return RangeImageConfig(
            rows=rows,
            cols=cols,
            elevation_min_deg=low - half_row,
            elevation_max_deg=high + half_row,
            max_range_m=max_range_m,
        )


def detect_beams(points: Float32Array) -> int | None:
    """The number of beams of a scan from its point order, or None when it cannot be told.

    Row-major clouds (KITTI: each beam's full sweep, beam after beam) turn once around per
    beam, so the beams are the turns of the unwrapped azimuth. Column-major clouds
    (nuScenes: all beams of a firing, firing after firing) turn once in all; their
    elevation runs along the beams and jumps back at each firing, so the beam count is the
    most common distance between big elevation jumps. A shuffled cloud gives None.
    """
    if len(points) < 2 * MIN_BEAMS:
        return None
    p = np.asarray(points, dtype=np.float64)
    azimuth = np.unwrap(np.arctan2(p[:, 1], p[:, 0]))
    steps = np.abs(np.diff(azimuth))
    steady = np.count_nonzero(steps < math.radians(STEADY_STEP_DEG)) >= STEADY_FRACTION * len(steps)
    turns = round(abs(float(azimuth[-1] - azimuth[0])) / _TWO_PI)
    if steady and MIN_BEAMS <= turns <= MAX_BEAMS:
        return turns
    return _beams_from_sawtooth(_elevation_deg(p))


def _beams_from_sawtooth(elevation: FloatArray) -> int | None:
    span = float(elevation.max() - elevation.min())
    jumps = np.flatnonzero(np.abs(np.diff(elevation)) > SAWTOOTH_MIN_JUMP_FRACTION * span)
    if len(jumps) < 2:
        return None
    lengths, counts = np.unique(np.diff(jumps), return_counts=True)
    best = int(np.argmax(counts))
    beams = int(lengths[best])
    trusted = counts[best] >= SAWTOOTH_MIN_AGREEMENT * (len(jumps) - 1)
    return beams if trusted and MIN_BEAMS <= beams <= MAX_BEAMS else None


def _elevation_deg(points: npt.NDArray[np.floating[Any]]) -> FloatArray:
    p = np.asarray(points, dtype=np.float64)
    return np.degrees(np.arctan2(p[:, 2], np.hypot(p[:, 0], p[:, 1])))


def range_image(points: Float32Array, cfg: RangeImageConfig | None = None) -> Float32Array:
    """Spherical range image (cfg.rows, cfg.cols) float32 metres of points (N, 3); 0 = empty.

    See the module docstring for the row/column convention; the nearest point wins a cell.
    """
    cfg = cfg or RangeImageConfig()
    rows, cols, r = range_image_cells(points, cfg)
    return _nearest_wins(rows * cfg.cols + cols, r, (cfg.rows, cfg.cols))


def range_image_cells(
    points: Float32Array, cfg: RangeImageConfig
) -> tuple[IntArray, IntArray, Float32Array]:
    """Row, column and range of each point kept by `cfg` (points dropped are left out)."""
    # float64 throughout (the module docstring says why); r = 0 and r = inf (an infinite
    # coordinate) are dropped below
    p = np.asarray(points, dtype=np.float32).reshape(-1, 3).astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        r = np.sqrt(np.einsum("ij,ij->i", p, p))
        phi = np.arcsin(np.clip(p[:, 2] / r, -1.0, 1.0))
    top = math.radians(cfg.elevation_max_deg)
    row_f = (top - phi) * (cfg.rows / (top - math.radians(cfg.elevation_min_deg)))
    keep = np.flatnonzero(
        (r >= cfg.min_range_m) & (r <= cfg.max_range_m) & (row_f >= 0.0) & (row_f < cfg.rows)
    )
    theta = np.arctan2(p[keep, 1], p[keep, 0])
    start = math.pi + math.radians(cfg.center_azimuth_deg)  # azimuth of column 0's left edge
    col = ((start - theta) * (cfg.cols / _TWO_PI)).astype(np.int64) % cfg.cols
    return row_f[keep].astype(np.int64), col, r[keep].astype(np.float32)


def _nearest_wins(
    flat_index: IntArray, value: Float32Array, shape: tuple[int, int]
) -> Float32Array:
    """(H, W) image of the least value falling in each cell; 0 where none (or only
    infinite ones) fall. Only the cells hit are touched: a camera image is mostly empty,
    and a zeroed allocation is free (1242x375 with 16k points: 2.2 ms -> 0.3 ms against
    filling the whole image with inf and clearing it again)."""
    image = np.zeros(shape[0] * shape[1], dtype=np.float32)
    image[flat_index] = np.inf
    np.minimum.at(image, flat_index, value.astype(np.float32, copy=False))
    hit = image[flat_index]
    image[flat_index] = np.where(np.isinf(hit), np.float32(0.0), hit)
    return image.reshape(shape)


@dataclass(frozen=True)
class ProjectedPoints:
    """Points that land in a camera image: `col` (M,) and `row` (M,) pixel indices, `depth`
    (M,) float32 z-depth in metres and `index` (M,) the points' positions in the input cloud
    (to look up their 3D coordinates, e.g. for a track's range)."""

    col: IntArray
    row: IntArray
    depth: Float32Array
    index: IntArray

    def __len__(self) -> int:
        return len(self.index)


def camera_projection(calib: CameraCalibration) -> FloatArray:
    """(3, 4) P of `calib`, or [K | 0] where P is all zero (foxglove.CameraCalibration may
    leave it empty)."""
    P = np.asarray(calib.P, dtype=np.float64).reshape(3, 4)
    if not P.any():
        P = np.hstack([np.asarray(calib.K, dtype=np.float64).reshape(3, 3), np.zeros((3, 1))])
    return P


def focal_lengths(calib: CameraCalibration) -> tuple[float, float]:
    """(fx, fy) in pixels of the projection into the camera's image (`camera_projection`):
    a length of L metres at z-depth d is L fx / d pixels across the image, L fy / d down it."""
    P = camera_projection(calib)
    return float(P[0, 0]), float(P[1, 1])


def projection_matrix(lidar_to_camera: FloatArray, calib: CameraCalibration) -> FloatArray:
    """(3, 4) P @ [R 0; 0 1] @ lidar_to_camera: homogeneous LiDAR points -> (u, v, w)."""
    P = camera_projection(calib)
    rect = np.eye(4)
    rect[:3, :3] = np.asarray(calib.R, dtype=np.float64).reshape(3, 3)
    return P @ rect @ np.asarray(lidar_to_camera, dtype=np.float64).reshape(4, 4)


def project_points(
    points: Float32Array,
    lidar_to_camera: FloatArray,
    calib: CameraCalibration,
    min_depth_m: float = DEFAULT_MIN_DEPTH_M,
    max_depth_m: float = DEFAULT_MAX_DEPTH_M,
) -> ProjectedPoints:
    """Pixels and depths of the points (N, 3) that land inside the image of `calib`."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    M = projection_matrix(lidar_to_camera, calib)
    w = p @ M[2, :3] + M[2, 3]  # depth first: u and v only for the points in front
    front = np.flatnonzero((w > min_depth_m) & (w <= max_depth_m))
    q, w = np.take(p, front, axis=0), w[front]  # np.take: 5x faster than p[front] here
    col = np.floor((q @ M[0, :3] + M[0, 3]) / w + 0.5)
    row = np.floor((q @ M[1, :3] + M[1, 3]) / w + 0.5)
    inside = np.flatnonzero((col >= 0) & (col < calib.width) & (row >= 0) & (row < calib.height))
    return ProjectedPoints(
        col=col[inside].astype(np.int64),
        row=row[inside].astype(np.int64),
        depth=w[inside].astype(np.float32),
        index=front[inside],
    )


def near_view(
    points: Float32Array,
    lidar_to_camera: FloatArray,
    calib: CameraCalibration,
    margin_m: float,
) -> BoolArray:
    """(N,) which points lie in the camera's horizontal field of view widened by `margin_m`
    metres on each side (and up to `margin_m` behind the camera), at any height: the left
    and right sides of the view moved outwards by `margin_m` along the camera's x axis."""
    M = projection_matrix(lidar_to_camera, calib)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    u = p @ M[0, :3] + M[0, 3]  # column x depth
    w = p @ M[2, :3] + M[2, 3]  # depth
    pad = abs(focal_lengths(calib)[0]) * margin_m
    return np.asarray((w > -margin_m) & (u >= -pad) & (u <= calib.width * w + pad), bool)


def project_to_camera(
    points: Float32Array,
    lidar_to_camera: FloatArray,
    calib: CameraCalibration,
    min_depth_m: float = DEFAULT_MIN_DEPTH_M,
    max_depth_m: float = DEFAULT_MAX_DEPTH_M,
) -> Float32Array:
    """Camera-sized depth image (H, W) float32 z-depth in metres (x_s); nearest wins, 0 = empty."""
    hit = project_points(points, lidar_to_camera, calib, min_depth_m, max_depth_m)
    return _nearest_wins(hit.row * calib.width + hit.col, hit.depth, (calib.height, calib.width))


def depth_in_box(
    depth: Float32Array, xyxy: Sequence[float], inner_fraction: float = BOX_INNER_FRACTION
) -> Float32Array:
    """The depth pixels (> 0) in the central part of a box [x_min, y_min, x_max, y_max]
    (pixels, corner convention of types.py): `inner_fraction` of its width and height around
    its centre; the pixels whose centres lie inside count. (M,) float32, maybe empty."""
    x_min, y_min, x_max, y_max = (float(v) for v in xyxy)
    cx, cy = (x_min + x_max) / 2, (y_min + y_max) / 2
    half_w, half_h = (x_max - x_min) * inner_fraction / 2, (y_max - y_min) * inner_fraction / 2
    height, width = depth.shape
    c0, c1 = max(math.ceil(cx - half_w - 0.5), 0), min(math.floor(cx + half_w - 0.5), width - 1)
    r0, r1 = max(math.ceil(cy - half_h - 0.5), 0), min(math.floor(cy + half_h - 0.5), height - 1)
    if c1 < c0 or r1 < r0:
        return np.zeros(0, dtype=np.float32)
    window = depth[r0 : r1 + 1, c0 : c1 + 1]
    return np.asarray(window[window > 0], dtype=np.float32)


def median_depth_in_box(
    depth: Float32Array, xyxy: Sequence[float], inner_fraction: float = BOX_INNER_FRACTION
) -> float:
    """Median of `depth_in_box` (metres), 0.0 when no depth pixel falls there.

    The central part, because a person fills little of their box: in KITTI object frame
    000000 the whole box's median is 12.2 m (2/3 of its points are the bushes behind, seen
    around and between the legs) while its central half gives 8.48 m, the label 8.41 m.
    """
    values = depth_in_box(depth, xyxy, inner_fraction)
    return float(np.median(values)) if values.size else 0.0


def dilate_nearest(depth: Float32Array, radius_px: int) -> Float32Array:
    """Spread each depth pixel over a (2r+1)^2 square, the nearest winning; for viewing only."""
    if radius_px <= 0:
        return depth
    filled = np.where(depth > 0, depth, np.inf).astype(np.float32)
    kernel = np.ones((2 * radius_px + 1, 2 * radius_px + 1), dtype=np.uint8)
    # replicate the border: the default constant border is FLT_MAX, not inf
    eroded = np.asarray(cv2.erode(filled, kernel, borderType=cv2.BORDER_REPLICATE), np.float32)
    eroded[np.isinf(eroded)] = 0.0
    return eroded


def depth_to_grey(depth: Float32Array, max_range_m: float, *, dilate_px: int = 0) -> UInt8Array:
    """(H, W) uint8: 0..255 over 0..max_range_m (rounded; beyond -> 255). Empty pixels
    (0 or NaN) are 0 and any point is at least 1, so a point very near the sensor stays
    visible. `dilate_px` > 0 thickens points for viewing (never for the data image)."""
    d = dilate_nearest(np.asarray(depth, dtype=np.float32), dilate_px)
    grey = np.zeros(d.shape, dtype=np.uint8)
    at, levels = _grey_levels(d, max_range_m)
    grey.ravel()[at] = levels
    return grey


def depth_to_jet(depth: Float32Array, max_range_m: float, *, dilate_px: int = 0) -> UInt8Array:
    """(H, W, 3) uint8 RGB, OpenCV's COLORMAP_JET with near = red and far = blue (as in the
    KITTI visualisations); empty pixels black. `dilate_px` > 0 thickens points for viewing.

    Only the pixels with a point are coloured (a scan fills a few percent of a camera
    image): a 1600x900 image with 6,000 points in 0.6 ms, against 6.5-7.2 ms for a look-up
    over every pixel (1242x375 with 20,000: 0.9 ms either way)."""
    d = dilate_nearest(np.asarray(depth, dtype=np.float32), dilate_px)
    jet = np.zeros((*d.shape, 3), dtype=np.uint8)
    at, levels = _grey_levels(d, max_range_m)
    jet.reshape(-1, 3)[at] = _jet_palette()[levels]
    return jet


def _grey_levels(depth: Float32Array, max_range_m: float) -> tuple[IntArray, UInt8Array]:
    """The flat indices of the pixels with a point (not 0 nor NaN) and their grey levels
    1..255 (`depth_to_grey`)."""
    if max_range_m <= 0:
        raise ValueError(f"depth_to_grey needs max_range_m > 0, got {max_range_m}")
    at = np.flatnonzero(depth > 0)
    # float64, on the pixels with a point only (the module docstring says why)
    clamped = np.minimum(depth.ravel()[at].astype(np.float64), max_range_m)  # inf -> max range
    levels = np.clip(np.rint(clamped * (255.0 / max_range_m)), 1, 255).astype(np.uint8)
    return at, levels


@lru_cache(maxsize=1)
def _jet_palette() -> UInt8Array:
    """(256, 3) RGB colour of each grey level: 0 (empty) black, 1 (near) red .. 255 (far) blue."""
    near_high = (256 - np.arange(256)).clip(0, 255).astype(np.uint8).reshape(1, 256)
    bgr = np.asarray(cv2.applyColorMap(near_high, cv2.COLORMAP_JET), dtype=np.uint8)
    palette = np.ascontiguousarray(bgr[0, :, ::-1])
    palette[0] = 0
    palette.setflags(write=False)
    return palette
