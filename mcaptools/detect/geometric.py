"""A LiDAR-native pedestrian detector: ground removal, clustering, person-shaped clusters.

The `geometric` depth branch (`--depth-detector geometric`): no network, numpy and OpenCV.
Heights are along `up` (a unit vector in the LiDAR frame, z for KITTI and nuScenes);
"horizontal" is the plane across it, in which both bird's-eye-view (BEV) grids lie,
centred on the sensor and `max_range_m` wide each way.

1. **Noise floor.** Each cell of a coarse grid (`ground_cell_m`) takes its lowest point; a
   plane is fitted to those by trimmed least squares, and points more than
   `noise_below_plane_m` below it are dropped. They are reflections, seen below the
   road as in a mirror (KITTI raw 2011_09_26 frame 0: 92 points 1.3-12.8 m below it,
   median 3.4 m); left in, each would drag the ground down under whatever stands near
   it, and the things there would look taller than they are.
2. **Ground.** The cells' lowest points again, without the noise; their minimum over a
   `ground_window_cells` square (an erosion) is the local lower envelope. A cell whose own
   lowest point is within `ground_tolerance_m` of the envelope sees the ground itself and
   keeps its own lowest point as its ground height, so slopes and curbs are followed cell
   by cell; a cell whose lowest point is well above the envelope (a car's body, a
   person's knees, with the ground under them hidden) takes the envelope. Points less
   than `ground_clearance_m` above their cell's ground are ground; points more than
   `max_point_height_m` above it (canopies, bridges, gantries) are dropped too.
3. **Clusters.** The rest are marked in a fine occupancy grid (`cluster_cell_m`) and cut
   into 8-connected components (`cv2.connectedComponents`). Components whose top is not
   `min_height_m`..`max_height_m` above the ground, or whose lowest point is more than
   `max_bottom_m` above it (a person stands on the ground), are dropped at once.
4. **Groups.** A component longer than `typical_length_m` is tried as people standing
   together: the points in its top `split_band_m` are cut into components of their own
   in a `split_cell_m` grid (heads are apart when shoulders touch). When there are two or
   more and every one is head-sized (at most `max_head_length_m` long, at least
   `min_head_points` points), each point goes to the nearest head. Car roofs and wall
   tops make long components, distant clutter sparse ones, and the cluster stays whole
   (splitting on the dense components alone tripled the false boxes on KITTI raw).
5. **Person-shaped.** A cluster is kept when its height and bottom pass again, its BEV
   footprint (`cv2.minAreaRect`) is at most `max_length_m` x `max_width_m`, nothing stands
   over it closer than `min_headroom_m` (a point dropped in step 2 for its height, in one of
   its cells: where the beams are sparse a wall's corner, a pole or a trunk cut at
   `max_point_height_m` leaves a person-sized stump whose top is the last beam under the
   cut), and it has at least `min_points` points and a support of
   `min_support`..`max_support`. Support is
   the number of points over the number a whole person would get at that range:
   density * `person_area_m2` / range^2, with the density in points per steradian
   (`points_per_sr`, or measured on the scan by `scan_density`). KITTI's HDL-64E gives
   36,000-42,000 points/sr, nuScenes' HDL-32E 7,900; KITTI object frame 000000's pedestrian
   has a support of 0.9, the nuScenes sample's pedestrians 0.3-0.9, distant fragments of
   cars and posts 0.07-0.3 (and pieces of a van seen past other cars 2.2-2.5).
6. **Score** in [0, 1]: the geometric mean of three memberships, each 1 for a typical
   person and falling linearly to `edge_score` at its gate: height (1 for a top within
   `typical_height_m`), footprint (1 for a length up to `typical_length_m`) and support
   (1 within `typical_support`). A cluster at every gate scores `edge_score`.
7. **Boxes.** Each cluster's points, with their feet (the same points dropped onto the
   cluster's ground, as the lowest body points went with the ground), are projected into
   the camera with `mcaptools.depth.project_points`; the box spans the pixels hit
   (points behind the camera or outside the image do not count, so a box is clipped to
   the image; a cluster with fewer than `min_points_in_image` body points in the image
   gives none). `range_m` is the median z-depth of those points in the camera, as the
   KITTI and nuScenes labels give the z of the box centre. Source DEPTH, visibility 0.

`geometric_clusters` gives the clusters all around the sensor with their 3D facts
(centroid in the LiDAR frame, size, ground height, point indices) for a tracker;
`boxes_from_clusters` projects them into one camera; `detect_geometric` is both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np
import numpy.typing as npt

from mcaptools.depth import project_points
from mcaptools.errors import UsageError
from mcaptools.types import (
    Boxes,
    BoxSource,
    CameraCalibration,
    Float32Array,
    FloatArray,
    IntArray,
)

Z_UP: tuple[float, float, float] = (0.0, 0.0, 1.0)
"""Up in the LiDAR frame of KITTI's Velodyne and nuScenes' LIDAR_TOP."""
DENSITY_MIN_RANGE_M = 3.0
"""`scan_density` reads the elevation span on points at least this far (nearer ones are
skewed by the lasers' offsets from the sensor origin; see mcaptools.depth)."""
DENSITY_PERCENTILES = (0.1, 99.9)
"""Robust ends of the elevation distribution for `scan_density`."""
DENSITY_SAMPLE_STEP = 8
"""`scan_density` reads the elevation of every this-many-th point (the percentiles of a
sample are as good, and 8x cheaper)."""
MIN_SPAN_SIN = 1e-3
"""Least elevation span (as a difference of sines) `scan_density` divides by."""
_EMPTY = np.float32(np.inf)


@dataclass(frozen=True)
class GeometricConfig:
    """Every threshold of the geometric detector (the module docstring gives the steps)."""

    # -- extent -------------------------------------------------------------------------
    max_range_m: float = 40.0
    """Horizontal range of the BEV grids; farther points are ignored. At 40 m a whole
    person has ~18 HDL-64E points and ~4 HDL-32E points (`expected_points`)."""
    min_range_m: float = 1.0
    """Nearer points hit the vehicle or the sensor mount (nuScenes: 0.45-0.6 m)."""
    # -- noise floor and ground ---------------------------------------------------------
    ground_cell_m: float = 1.0
    """Cell size of the ground grid (lowest point per cell)."""
    noise_below_plane_m: float = 1.0
    """Points this far below the plane fitted to the cells' lowest points are noise; a
    hill's bend within `max_range_m` must stay inside it."""
    plane_bands_m: tuple[float, ...] = (1.0, 0.5, 0.3)
    """Inlier band of each pass of the trimmed plane fit (the first around the median)."""
    plane_min_cells: int = 10
    """Fewest occupied ground cells to fit the plane (else there is no noise floor)."""
    ground_window_cells: int = 5
    """Side (cells, odd) of the square whose lowest point is a cell's lower envelope: wide
    enough to reach past a parked car's body to the road beside it."""
    ground_tolerance_m: float = 0.3
    """A cell whose lowest point is within this of the envelope sees its own ground (a 10%
    slope rises 0.2-0.28 m over the envelope's reach of 2 cells)."""
    ground_clearance_m: float = 0.2
    """Points less than this above their cell's ground are ground (curbs, road noise)."""
    max_point_height_m: float = 2.5
    """Points higher than this above the ground are dropped (canopies, bridges)."""
    min_headroom_m: float = 1.2
    """Least free height over a person-shaped cluster: a point higher than
    `max_point_height_m` in one of its `cluster_cell_m` cells, less than this above its top,
    makes it the lower part of something taller (a wall's corner, a pole, a trunk) whose
    points above the cut were dropped; a person stands under open sky or a canopy. The next
    beam up is at most 1 m above a wall's cut at 40 m (32 beams over 40 degrees); 0 turns
    the check off."""
    # -- clustering ---------------------------------------------------------------------
    cluster_cell_m: float = 0.2
    """Cell size of the occupancy grid; 8-connected cells are one cluster."""
    # -- people standing together -------------------------------------------------------
    split_band_m: float = 0.35
    """A long cluster is split by the components of its points this far below its top:
    head and neck (0.3 m), above the shoulders that touch in a crowd."""
    split_cell_m: float = 0.1
    """Cell size of the head-level grid."""
    max_split_length_m: float = 4.0
    """Clusters longer than this are not tried as a group (walls, cars)."""
    max_head_length_m: float = 0.6
    """Each head-level component (a head, a raised hand, a shoulder) is at most this long."""
    min_head_points: int = 3
    """Each head-level component has at least this many points."""
    # -- person shape -------------------------------------------------------------------
    min_height_m: float = 1.0
    """Lowest top above the ground (a child; a crouching adult)."""
    max_height_m: float = 2.1
    """Highest top above the ground."""
    max_bottom_m: float = 0.8
    """The lowest point is at most this above the ground: the ground clearance plus the gap
    between beams (nuScenes' HDL-32E: 0.5 m at 20 m)."""
    max_length_m: float = 1.2
    """Longest side of the BEV footprint (arms, a bag, a stride)."""
    max_width_m: float = 0.9
    """Shortest side of the BEV footprint."""
    min_points: int = 5
    """Fewest points of a cluster."""
    person_area_m2: float = 0.75
    """Area a person shows the sensor above the ground clearance (1.5 m x 0.5 m)."""
    min_support: float = 0.3
    """Fewest points as a share of those a whole person would get at the cluster's range."""
    max_support: float = 2.0
    """Most points as a share of those: more is a piece of something bigger (KITTI raw: a
    van's fragments at 34 m, 2.2-2.5). A person should reach ~1.5 at most: the HDL-64E's upper
    beams are 1.26x denser than its mean, returns lost to the sky make the measured density
    ~10% low, and a big adult shows ~1.25x `person_area_m2`."""
    points_per_sr: float | None = None
    """The LiDAR's density (points per steradian); None: measured on each scan."""
    # -- score --------------------------------------------------------------------------
    typical_height_m: tuple[float, float] = (1.5, 1.95)
    """Tops in this range score 1 on height."""
    typical_length_m: float = 0.8
    """Footprints up to this long score 1 on length; longer clusters are tried as groups."""
    typical_support: tuple[float, float] = (0.6, 1.4)
    """Supports in this range score 1 on support."""
    edge_score: float = 0.2
    """What each membership falls to at its gate."""
    # -- boxes --------------------------------------------------------------------------
    min_points_in_image: int = 3
    """Fewest of a cluster's points that must land in the image for it to give a box."""

    def __post_init__(self) -> None:
        for name in ("max_range_m", "ground_cell_m", "cluster_cell_m", "split_cell_m"):
            if not getattr(self, name) > 0:
                raise UsageError(f"GeometricConfig.{name} must be > 0, got {getattr(self, name)}")
        if self.ground_window_cells < 1 or self.ground_window_cells % 2 == 0:
            raise UsageError(
                "GeometricConfig.ground_window_cells must be odd and >= 1, got "
                f"{self.ground_window_cells}"
            )
        if not self.min_height_m < self.max_height_m <= self.max_point_height_m:
            raise UsageError(
                "GeometricConfig needs min_height_m < max_height_m <= max_point_height_m, got "
                f"{self.min_height_m}, {self.max_height_m}, {self.max_point_height_m}"
            )
        if not 0 < self.min_support < self.max_support:
            raise UsageError(
                "GeometricConfig needs 0 < min_support < max_support, got "
                f"{self.min_support}, {self.max_support}"
            )
        if self.points_per_sr is not None and not self.points_per_sr > 0:
            raise UsageError(
                f"GeometricConfig.points_per_sr must be > 0 or None, got {self.points_per_sr}"
            )
        if not self.min_headroom_m >= 0:
            raise UsageError(
                f"GeometricConfig.min_headroom_m must be >= 0, got {self.min_headroom_m}"
            )
        if not 0.0 <= self.edge_score <= 1.0:
            raise UsageError(f"GeometricConfig.edge_score must be in [0, 1], got {self.edge_score}")

    def expected_points(self, range_m: float, points_per_sr: float) -> float:
        """Points a whole person gets at `range_m` from a LiDAR of that density."""
        return points_per_sr * self.person_area_m2 / max(range_m, self.min_range_m) ** 2


@dataclass(frozen=True)
class Cluster:
    """A person-shaped cluster of LiDAR points, in the LiDAR frame.

    `index` (M,) positions of its points in the input cloud; `centroid` (3,) their mean;
    `ground_m` the ground's height (along up) under it; `height_m` its top above that
    ground; `length_m` >= `width_m` its BEV footprint; `range_m` the distance of its
    centroid from the sensor; `support` its points over a whole person's at that range;
    `score` in [0, 1] (module docstring).
    """

    index: IntArray
    centroid: FloatArray
    ground_m: float
    height_m: float
    length_m: float
    width_m: float
    range_m: float
    support: float
    score: float

    def __len__(self) -> int:
        return len(self.index)


@dataclass(frozen=True)
class _Frame:
    """The points above the ground: `index` (M,) into the cloud, `bev` (2, M) horizontal
    coordinates in metres from the grids' corner, `above` (M,) height above their cell's
    ground, `ground` (M,) that ground's height along up."""

    index: IntArray
    bev: FloatArray
    above: FloatArray
    ground: FloatArray
    overhead: Float32Array
    """(side * side,) of the `cluster_cell_m` grid: the lowest height above the ground of
    the points higher than `max_point_height_m` in each cell; inf where none."""


def detect_geometric(
    points: Float32Array,
    lidar_to_camera: FloatArray,
    calib: CameraCalibration,
    up: npt.ArrayLike = Z_UP,
    config: GeometricConfig | None = None,
) -> Boxes:
    """Pedestrian boxes in the image of `calib` from a LiDAR scan (N, 3) in its own frame;
    `lidar_to_camera` (4, 4) maps LiDAR points into the camera."""
    cfg = config or GeometricConfig()
    clusters = geometric_clusters(points, up, cfg)
    return boxes_from_clusters(points, clusters, lidar_to_camera, calib, up, cfg)[0]


def geometric_clusters(
    points: Float32Array,
    up: npt.ArrayLike = Z_UP,
    config: GeometricConfig | None = None,
    within: IntArray | None = None,
) -> list[Cluster]:
    """The person-shaped clusters of a scan (N, 3), best first: all around the sensor, or
    of the points `within` (positions in `points`; the density is still the whole scan's,
    and the clusters' `index` is into `points`)."""
    cfg = config or GeometricConfig()
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    u = _unit(up)
    if cfg.points_per_sr is None:
        density = scan_density(p, u, cfg.min_range_m)
        if density <= 0:
            return []  # no point beyond min_range_m
        cfg = replace(cfg, points_per_sr=density)
    frame = _ground_frame(p, u, cfg, within)
    clusters: list[Cluster] = []
    for members in _components(frame, cfg):
        for part in _split(frame, members, cfg):
            cluster = _person(p, frame, part, cfg)
            if cluster is not None:
                clusters.append(cluster)
    clusters.sort(key=lambda c: -c.score)
    return clusters


def boxes_from_clusters(
    points: Float32Array,
    clusters: list[Cluster],
    lidar_to_camera: FloatArray,
    calib: CameraCalibration,
    up: npt.ArrayLike = Z_UP,
    config: GeometricConfig | None = None,
) -> tuple[Boxes, list[Cluster]]:
    """The boxes of the clusters that the camera sees, and those clusters (same order)."""
    cfg = config or GeometricConfig()
    cloud = np.asarray(points).reshape(-1, 3)
    u = _unit(up)
    rows: list[list[float]] = []
    seen: list[Cluster] = []
    for cluster in clusters:
        q = cloud[cluster.index].astype(np.float64)
        box = _box(q, cluster.ground_m, u, lidar_to_camera, calib, cfg)
        if box is not None:
            rows.append(box)
            seen.append(cluster)
    if not rows:
        return Boxes.empty(), []
    table = np.asarray(rows, dtype=np.float64)
    boxes = Boxes.create(
        table[:, :4],
        score=[c.score for c in seen],
        source=np.full(len(table), BoxSource.DEPTH),
        range_m=table[:, 4],
    )
    return boxes, seen


def scan_density(
    points: npt.ArrayLike, up: npt.ArrayLike = Z_UP, min_range_m: float = 1.0
) -> float:
    """Points per steradian of a scan (N, 3): the points beyond `min_range_m` over the
    solid angle of the band of elevations they fill, 2 pi (sin top - sin bottom), its
    ends read at robust percentiles of the points beyond `DENSITY_MIN_RANGE_M`. Returns
    that never came back (sky) make it an underestimate: KITTI's HDL-64E measures ~38,000
    (64 beams x ~2,000 points over 28 degrees would be 42,000)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    u = _unit(up)
    height = p @ u
    range2 = np.einsum("ij,ij->i", p, p)
    count = np.count_nonzero(range2 >= min_range_m**2)
    sample = np.flatnonzero(range2[::DENSITY_SAMPLE_STEP] >= DENSITY_MIN_RANGE_M**2)
    sample *= DENSITY_SAMPLE_STEP
    if count == 0 or sample.size < 2:
        return 0.0
    sine = height[sample] / np.sqrt(range2[sample])
    low, high = np.percentile(sine, DENSITY_PERCENTILES)
    return float(count / (2.0 * math.pi * max(float(high - low), MIN_SPAN_SIN)))


# -- ground -------------------------------------------------------------------------------


def _unit(up: npt.ArrayLike) -> FloatArray:
    u = np.asarray(up, dtype=np.float64).reshape(3)
    norm = float(np.linalg.norm(u))
    if not (norm > 0 and math.isfinite(norm)):
        raise ValueError(f"up must be a non-zero finite 3-vector, got {u.tolist()}")
    return u / norm


def horizontal_basis(up: FloatArray) -> FloatArray:
    """(2, 3) two unit vectors perpendicular to `up` and to each other."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(up, helper)
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(up, e1)])


def _ground_frame(
    p: FloatArray, up: FloatArray, cfg: GeometricConfig, within: IntArray | None = None
) -> _Frame:
    """The points within range (and `within`, where given) that are neither ground nor
    noise, with their heights above the local ground (steps 1 and 2 of the module
    docstring)."""
    q = p if within is None else np.take(p, within, axis=0)
    bev = horizontal_basis(up) @ q.T  # (2, N)
    r2 = bev[0] ** 2 + bev[1] ** 2
    keep = np.flatnonzero((r2 >= cfg.min_range_m**2) & (r2 < cfg.max_range_m**2))
    bev = np.take(bev, keep, axis=1) + cfg.max_range_m  # origin at the grids' corner
    h = (np.take(q, keep, axis=0) @ up).astype(np.float32)
    if within is not None:
        keep = within[keep]
    side = math.ceil(2 * cfg.max_range_m / cfg.ground_cell_m)
    cells = _cell_index(bev, cfg.ground_cell_m, side)
    lowest = _lowest(cells, h, side)
    floor = _noise_floor(lowest, side, cfg)
    if floor is not None:
        h = np.where(h >= floor[cells], h, np.float32(np.nan))  # NaN: never kept below
        lowest = _lowest(cells, np.where(np.isnan(h), _EMPTY, h), side)
    ground = _ground_grid(lowest, side, cfg)[cells]
    above = h - ground
    with np.errstate(invalid="ignore"):  # NaN (noise) compares False: dropped
        body = np.flatnonzero((above >= cfg.ground_clearance_m) & (above <= cfg.max_point_height_m))
        high = np.flatnonzero(above > cfg.max_point_height_m)
    fine_side = _cluster_side(cfg)
    overhead = _lowest(
        _cell_index(np.take(bev, high, axis=1), cfg.cluster_cell_m, fine_side),
        above[high],
        fine_side,
    )
    return _Frame(
        index=keep[body],
        bev=np.take(bev, body, axis=1),
        above=above[body].astype(np.float64),
        ground=ground[body].astype(np.float64),
        overhead=overhead,
    )


def _cluster_side(cfg: GeometricConfig) -> int:
    """Cells a side of the clusters' occupancy grid (`cluster_cell_m`)."""
    return math.ceil(2 * cfg.max_range_m / cfg.cluster_cell_m)


def _cell_index(bev: FloatArray, cell_m: float, side: int) -> IntArray:
    """Flat index (row-major, `side` x `side`) of each BEV point's cell."""
    ij = np.minimum((bev * (1.0 / cell_m)).astype(np.int64), side - 1)
    return np.asarray(ij[0] * side + ij[1], dtype=np.int64)


def _lowest(cells: IntArray, h: Float32Array, side: int) -> Float32Array:
    """(side * side,) lowest height per cell; inf where none."""
    lowest = np.full(side * side, _EMPTY, dtype=np.float32)
    np.minimum.at(lowest, cells, h)
    return lowest


def _noise_floor(lowest: Float32Array, side: int, cfg: GeometricConfig) -> Float32Array | None:
    """(side * side,) height per cell below which points are noise: the plane fitted to the
    cells' lowest points by trimmed least squares (from a level plane at their median,
    each pass refits the cells within its band of the last plane), lowered by
    `noise_below_plane_m`. None when too few cells are occupied."""
    full = np.flatnonzero(np.isfinite(lowest))
    if full.size < cfg.plane_min_cells:
        return None
    i, j = np.divmod(full, side)
    design = np.column_stack([i, j, np.ones(full.size)]).astype(np.float64)
    z = lowest[full].astype(np.float64)
    coef = np.array([0.0, 0.0, float(np.median(z))])
    for band in cfg.plane_bands_m:
        inlier = np.abs(design @ coef - z) <= band
        if np.count_nonzero(inlier) < cfg.plane_min_cells:
            break
        coef = np.linalg.lstsq(design[inlier], z[inlier], rcond=None)[0]
    steps = np.arange(side, dtype=np.float64)
    plane = coef[0] * steps[:, None] + coef[1] * steps[None, :] + coef[2]
    return np.asarray(plane - cfg.noise_below_plane_m, dtype=np.float32).reshape(-1)


def _ground_grid(lowest: Float32Array, side: int, cfg: GeometricConfig) -> Float32Array:
    """(side * side,) ground height per cell: its own lowest point where that is near the
    lower envelope, else the envelope; inf where the whole window is empty."""
    grid = lowest.reshape(side, side)
    window = np.ones((cfg.ground_window_cells, cfg.ground_window_cells), np.uint8)
    envelope = np.asarray(cv2.erode(grid, window, borderType=cv2.BORDER_REPLICATE), np.float32)
    with np.errstate(invalid="ignore"):  # inf - inf in empty cells: they take the envelope
        own = grid - envelope <= cfg.ground_tolerance_m
    return np.where(own, grid, envelope).reshape(-1)


# -- clusters -----------------------------------------------------------------------------


def _components(frame: _Frame, cfg: GeometricConfig) -> list[IntArray]:
    """Positions (into `frame`) of the points of each 8-connected occupancy component that
    may hold a person or a few (step 3)."""
    if frame.bev.shape[1] == 0:
        return []
    side = _cluster_side(cfg)
    cells = _cell_index(frame.bev, cfg.cluster_cell_m, side)
    occupancy = np.zeros(side * side, np.uint8)
    occupancy[cells] = 1
    count, labels = cv2.connectedComponents(occupancy.reshape(side, side), connectivity=8)
    label = np.asarray(labels, np.int64).reshape(-1)[cells]
    return _candidates(label, count, frame, cfg)


def _candidates(label: IntArray, count: int, frame: _Frame, cfg: GeometricConfig) -> list[IntArray]:
    """The components that pass the cheap per-label tests: top height, lowest point,
    point count and BEV bounding box; their members grouped."""
    n = np.bincount(label, minlength=count)
    top = np.full(count, -np.inf)
    np.maximum.at(top, label, frame.above)
    bottom = np.full(count, np.inf)
    np.minimum.at(bottom, label, frame.above)
    diagonal2 = np.zeros(count)
    for axis in (0, 1):
        high = np.full(count, -np.inf)
        low = np.full(count, np.inf)
        np.maximum.at(high, label, frame.bev[axis])
        np.minimum.at(low, label, frame.bev[axis])
        diagonal2 += (high - low) ** 2
    longest = max(cfg.max_split_length_m, cfg.max_length_m)
    candidate = (
        (top >= cfg.min_height_m)
        & (top <= cfg.max_height_m)
        & (bottom <= cfg.max_bottom_m)
        & (n >= cfg.min_points)
        & (diagonal2 <= 2.0 * longest**2)
    )
    candidate[0] = False  # background
    wanted = np.flatnonzero(candidate)
    if wanted.size == 0:
        return []
    chosen = np.flatnonzero(candidate[label])
    order = chosen[np.argsort(label[chosen], kind="stable")]
    return np.split(order, np.cumsum(n[wanted])[:-1])


def _footprint(bev: FloatArray) -> tuple[float, float]:
    """(length, width), length >= width, of the least-area rectangle around BEV points (2, M)."""
    if bev.shape[1] < 3:
        span = np.ptp(bev, axis=1)
        return float(span.max()), float(span.min())
    (_, _), (a, b), _ = cv2.minAreaRect(np.ascontiguousarray(bev.T, dtype=np.float32))
    return float(max(a, b)), float(min(a, b))


def _fine_components(bev: FloatArray, cell_m: float) -> list[IntArray]:
    """Positions (into the columns of `bev` (2, M)) of each 8-connected component of the
    points in a grid of `cell_m` cells laid over them."""
    origin = bev.min(axis=1, keepdims=True)
    ij = ((bev - origin) / cell_m).astype(np.int64)
    occupancy = np.zeros((int(ij[0].max()) + 1, int(ij[1].max()) + 1), np.uint8)
    occupancy[ij[0], ij[1]] = 1
    count, labels = cv2.connectedComponents(occupancy, connectivity=8)
    label = np.asarray(labels, np.int64)[ij[0], ij[1]]
    return [np.flatnonzero(label == k) for k in range(1, count)]


def _split(frame: _Frame, members: IntArray, cfg: GeometricConfig) -> list[IntArray]:
    """`members` cut into one group per head (the nearest in BEV), or as is when short,
    far too long, or when its top band is not a few head-sized components (step 4)."""
    length, _ = _footprint(frame.bev[:, members])
    if not cfg.typical_length_m < length <= cfg.max_split_length_m:
        return [members]
    above = frame.above[members]
    heads = members[above >= float(above.max()) - cfg.split_band_m]
    seeds = _head_seeds(frame.bev[:, heads], cfg)
    if len(seeds) < 2:
        return [members]
    d2 = ((frame.bev[:, members].T[:, None, :] - seeds[None, :, :]) ** 2).sum(axis=2)
    nearest = np.argmin(d2, axis=1)
    return [members[nearest == k] for k in range(len(seeds))]


def _head_seeds(bev: FloatArray, cfg: GeometricConfig) -> FloatArray:
    """(K, 2) centroids of the head-level components of BEV points (2, M), or (0, 2) when
    any of them is too long or too sparse for a head (a car's roof line, a wall's top)."""
    seeds = []
    for part in _fine_components(bev, cfg.split_cell_m):
        head = bev[:, part]
        if head.shape[1] < cfg.min_head_points or _footprint(head)[0] > cfg.max_head_length_m:
            return np.zeros((0, 2))
        seeds.append(head.mean(axis=1))
    return np.asarray(seeds, dtype=np.float64).reshape(-1, 2)


def _person(
    p: FloatArray, frame: _Frame, members: IntArray, cfg: GeometricConfig
) -> Cluster | None:
    """The cluster of `members` when shaped like a person (step 5), else None."""
    if len(members) < cfg.min_points:
        return None
    above = frame.above[members]
    top = float(above.max())
    if not (cfg.min_height_m <= top <= cfg.max_height_m and above.min() <= cfg.max_bottom_m):
        return None
    length, width = _footprint(frame.bev[:, members])
    if length > cfg.max_length_m or width > cfg.max_width_m:
        return None
    cells = _cell_index(frame.bev[:, members], cfg.cluster_cell_m, _cluster_side(cfg))
    if float(frame.overhead[cells].min()) - top < cfg.min_headroom_m:
        return None  # the lower part of something taller
    index = frame.index[members]
    centroid = p[index].mean(axis=0)
    range_m = float(np.linalg.norm(centroid))
    expected = cfg.expected_points(range_m, cfg.points_per_sr or 0.0)
    support = float(len(members) / expected) if expected > 0 else math.inf
    if not cfg.min_support <= support <= cfg.max_support:
        return None
    return Cluster(
        index=index,
        centroid=centroid,
        ground_m=float(np.median(frame.ground[members])),
        height_m=top,
        length_m=length,
        width_m=width,
        range_m=range_m,
        support=support,
        score=_score(top, length, support, cfg),
    )


def membership(x: float, one_at: float, edge_at: float, edge: float) -> float:
    """1 at `one_at` and beyond (away from `edge_at`), `edge` at `edge_at`, linear between;
    clipped to [edge, 1]."""
    if one_at == edge_at:
        return 1.0
    t = (x - edge_at) / (one_at - edge_at)
    return float(min(max(edge + (1.0 - edge) * t, edge), 1.0))


def _score(top: float, length: float, support: float, cfg: GeometricConfig) -> float:
    """Geometric mean of the height, footprint and support memberships (step 6), in [0, 1]."""
    e = cfg.edge_score
    low, high = cfg.typical_height_m
    height = min(
        membership(top, low, cfg.min_height_m, e), membership(top, high, cfg.max_height_m, e)
    )
    footprint = membership(length, cfg.typical_length_m, cfg.max_length_m, e)
    few, many = cfg.typical_support
    points = min(
        membership(support, few, cfg.min_support, e),
        membership(support, many, cfg.max_support, e),
    )
    return float((height * footprint * points) ** (1.0 / 3.0))


# -- boxes --------------------------------------------------------------------------------


def _box(
    q: FloatArray,
    ground_m: float,
    up: FloatArray,
    lidar_to_camera: FloatArray,
    calib: CameraCalibration,
    cfg: GeometricConfig,
) -> list[float] | None:
    """[x_min, y_min, x_max, y_max, range_m] of a cluster's points (M, 3) and their feet on
    the ground (step 7), or None when too few of its points land in the image."""
    feet = q - np.outer(q @ up - ground_m, up)
    hit = project_points(np.vstack([q, feet]), lidar_to_camera, calib)
    body = hit.index < len(q)
    if np.count_nonzero(body) < cfg.min_points_in_image:
        return None
    return [
        float(hit.col.min()),
        float(hit.row.min()),
        float(hit.col.max() + 1),
        float(hit.row.max() + 1),
        float(np.median(hit.depth[body])),
    ]
