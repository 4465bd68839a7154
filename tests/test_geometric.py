"""The geometric (LiDAR-native) pedestrian detector, as a specification.

Synthetic scans are ray-cast here from a 64-beam spinning LiDAR 1.73 m above a ground
(KITTI's Velodyne height) against boxes and vertical cylinders, so point density, beam
gaps and occlusion behave as on a real sensor. The expected boxes come from projecting
each object's own surface (sampled densely) by hand, never from the code under test.
Real frames (../shared/data) check the KITTI pedestrian, the false positives on 20
pedestrian-free KITTI raw frames and the sparse nuScenes pedestrians.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st

from mcaptools.boxes import iou_matrix
from mcaptools.convert.kitti import (
    object_calibration,
    raw_calibration,
    read_pedestrian_labels,
    read_velodyne,
)
from mcaptools.detect.geometric import (
    Cluster,
    GeometricConfig,
    boxes_from_clusters,
    detect_geometric,
    geometric_clusters,
    scan_density,
)
from mcaptools.errors import UsageError
from mcaptools.types import BoxSource, CameraCalibration

from .conftest import shared_data

# -- a ray-cast LiDAR ---------------------------------------------------------------------

SENSOR_HEIGHT_M = 1.73
BEAMS, COLUMNS = 64, 1024
ELEVATION_DEG = (-24.0, 3.0)
RANGE_NOISE_M = 0.01


def ray_directions() -> np.ndarray:
    """(BEAMS * COLUMNS, 3) unit rays, beam after beam, as a spinning LiDAR fires them."""
    elevation = np.radians(np.linspace(*ELEVATION_DEG, BEAMS))
    azimuth = np.arange(COLUMNS) * (2 * math.pi / COLUMNS)
    el, az = np.meshgrid(elevation, azimuth, indexing="ij")
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1).reshape(
        -1, 3
    )


RAYS = ray_directions()
RAY_STEP_RAD = 2 * math.pi / COLUMNS
BEAM_STEP_RAD = math.radians(np.ptp(ELEVATION_DEG) / (BEAMS - 1))
# the sensor's true density: rays per steradian of the band they sweep
POINTS_PER_SR = BEAMS * COLUMNS / (2 * math.pi * np.ptp(np.sin(np.radians(ELEVATION_DEG))))
CONFIG = GeometricConfig(points_per_sr=POINTS_PER_SR)


@dataclass(frozen=True)
class Ground:
    """z = -SENSOR_HEIGHT_M + slope_x * x + slope_y * y."""

    slope_x: float = 0.0
    slope_y: float = 0.0

    def z(self, x: float, y: float) -> float:
        return -SENSOR_HEIGHT_M + self.slope_x * x + self.slope_y * y

    def hit(self, d: np.ndarray) -> np.ndarray:
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -SENSOR_HEIGHT_M / (d[:, 2] - self.slope_x * d[:, 0] - self.slope_y * d[:, 1])
        return np.where(t > 0, t, np.inf)


@dataclass(frozen=True)
class Block:
    """An axis-aligned box from corner `low` to corner `high` (a wall, a car, a bush)."""

    low: tuple[float, float, float]
    high: tuple[float, float, float]

    def hit(self, d: np.ndarray) -> np.ndarray:
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = np.array(self.low) / d, np.array(self.high) / d
        near = np.nanmax(np.minimum(t1, t2), axis=1)
        far = np.nanmin(np.maximum(t1, t2), axis=1)
        return np.where((far >= near) & (near > 0), near, np.inf)

    def surface(self) -> np.ndarray:
        grid = np.stack(
            np.meshgrid(*[np.linspace(a, b, 12) for a, b in zip(self.low, self.high, strict=True)]),
            -1,
        )
        return grid.reshape(-1, 3)


@dataclass(frozen=True)
class Post:
    """A vertical cylinder (a person, a pole): centre (x, y), radius, from z0 to z1."""

    x: float
    y: float
    radius: float
    z0: float
    z1: float

    def hit(self, d: np.ndarray) -> np.ndarray:
        a = d[:, 0] ** 2 + d[:, 1] ** 2
        b = -2 * (d[:, 0] * self.x + d[:, 1] * self.y)
        c = self.x**2 + self.y**2 - self.radius**2
        disc = b * b - 4 * a * c
        with np.errstate(invalid="ignore", divide="ignore"):
            t = (-b - np.sqrt(disc)) / (2 * a)
        z = t * d[:, 2]
        return np.where((disc >= 0) & (t > 0) & (z >= self.z0) & (z <= self.z1), t, np.inf)

    def surface(self) -> np.ndarray:
        angle, z = np.meshgrid(np.linspace(0, 2 * math.pi, 72), np.linspace(self.z0, self.z1, 40))
        return np.stack(
            [self.x + self.radius * np.cos(angle), self.y + self.radius * np.sin(angle), z], -1
        ).reshape(-1, 3)


@dataclass(frozen=True)
class Person:
    """An adult: a 0.44 m wide body and a 0.2 m wide head and neck (its top 0.3 m)."""

    body: Post
    head: Post

    @property
    def x(self) -> float:
        return self.body.x

    @property
    def y(self) -> float:
        return self.body.y

    @property
    def radius(self) -> float:
        return self.body.radius

    def hit(self, d: np.ndarray) -> np.ndarray:
        return np.asarray(np.minimum(self.body.hit(d), self.head.hit(d)))

    def surface(self) -> np.ndarray:
        return np.vstack([self.body.surface(), self.head.surface()])


Shape = Ground | Block | Post | Person
HEAD_M = 0.3


def person(
    x: float, y: float, ground: Ground | None = None, height: float = 1.75, z0: float | None = None
) -> Person:
    """A person standing on the ground at (x, y), or on whatever is at height `z0` there."""
    z0 = (ground or Ground()).z(x, y) if z0 is None else z0
    neck = z0 + height - HEAD_M
    return Person(Post(x, y, 0.22, z0, neck), Post(x, y, 0.1, neck, z0 + height))


def scan(*shapes: Shape, seed: int = 0) -> np.ndarray:
    """(N, 3) float32 points: the nearest hit of each ray, with a little range noise."""
    t = np.full(len(RAYS), np.inf)
    for shape in shapes:
        t = np.minimum(t, shape.hit(RAYS))
    hit = np.isfinite(t) & (t < 100.0)
    noise = np.random.default_rng(seed).normal(0.0, RANGE_NOISE_M, np.count_nonzero(hit))
    return np.asarray((t[hit] + noise)[:, None] * RAYS[hit], dtype=np.float32)


# -- a camera looking along the LiDAR's x axis --------------------------------------------

WIDTH, HEIGHT, FOCAL = 1242, 375, 720.0
# optical frame: x right (= -y of the LiDAR), y down (= -z), z forward (= x)
T_CAM_LIDAR = np.array([[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1.0]])
K = np.array([[FOCAL, 0, WIDTH / 2], [0, FOCAL, HEIGHT / 2], [0, 0, 1.0]])
CALIB = CameraCalibration("camera", WIDTH, HEIGHT, K, np.hstack([K, np.zeros((3, 1))]))


def true_box(shape: Block | Post | Person, clip: bool = True) -> np.ndarray:
    """[x_min, y_min, x_max, y_max] of a shape's surface in CALIB by the pinhole formula,
    clipped to the image unless told not to. A point at u lands in pixel floor(u + 0.5),
    which spans u + 0.5 +- 0.5 in box coordinates: the edges are at u + 0.5."""
    surface = shape.surface()
    cam = (T_CAM_LIDAR @ np.c_[surface, np.ones(len(surface))].T)[:3]
    u, v = FOCAL * cam[0] / cam[2] + WIDTH / 2, FOCAL * cam[1] / cam[2] + HEIGHT / 2
    box = np.array([u.min() + 0.5, v.min() + 0.5, u.max() + 0.5, v.max() + 0.5])
    if clip:
        box[0::2] = np.clip(box[0::2], 0, WIDTH)
        box[1::2] = np.clip(box[1::2], 0, HEIGHT)
    return box


def detect(
    points: np.ndarray, config: GeometricConfig = CONFIG
) -> tuple[np.ndarray, list[Cluster]]:
    clusters = geometric_clusters(points, config=config)
    boxes, seen = boxes_from_clusters(points, clusters, T_CAM_LIDAR, CALIB, config=config)
    return boxes.xyxy, seen


def step_px(offset_px: float, step_rad: float, focal: float = FOCAL) -> float:
    """Pixels that one angular step of the rays spans at `offset_px` from the principal
    point: the pinhole puts an angle t off its axis at focal * tan(t), so a step widens as
    1 / cos(t)^2 off the centre (1.5x at 35 degrees). The larger of the steps on either
    side of the point (tan is convex)."""
    t = math.atan(abs(offset_px) / focal)
    return focal * (math.tan(t + step_rad) - math.tan(t))


def matches(found: np.ndarray, shape: Person) -> bool:
    """Whether one of the boxes (N, 4) is the person's. The rays sample the silhouette, so
    each side may fall short of the truth by one ray spacing (plus the pixel its edge
    point falls in) and the top by one beam spacing. The feet are put back on the ground
    as judged from the lowest points around, which may be a shin as much as a beam
    spacing above it; where the image cuts the feet off, the bottom is the lowest beam in
    the image. A spacing is measured in pixels where the edge is: off the image's centre a
    ray step spans more of them, and a beam step too, by 1 / cos(azimuth) more again (a
    point off to the side at elevation e is at v = cy - FOCAL tan(e) / cos(azimuth))."""
    expected = true_box(shape)
    cx, cy = WIDTH / 2, HEIGHT / 2
    azimuth = max(abs(math.atan((u - cx) / FOCAL)) for u in expected[0::2])
    beam_focal = FOCAL / math.cos(azimuth)
    tolerance = np.array(
        [
            step_px(expected[0] - cx, RAY_STEP_RAD) + 1,
            step_px(expected[1] - cy, BEAM_STEP_RAD, beam_focal) + 1,
            step_px(expected[2] - cx, RAY_STEP_RAD) + 1,
            step_px(expected[3] - cy, BEAM_STEP_RAD, beam_focal) + 1,
        ]
    )
    return bool((np.abs(found - expected) <= tolerance).all(axis=1).any())


# -- one person ---------------------------------------------------------------------------


def test_a_person_gives_one_box_over_its_silhouette_with_its_range() -> None:
    walker = person(10.0, 1.5)
    points = scan(Ground(), walker)
    boxes = detect_geometric(points, T_CAM_LIDAR, CALIB, config=CONFIG)
    assert len(boxes) == 1
    assert matches(boxes.xyxy, walker), (boxes.xyxy, true_box(walker))
    # z-depth of the visible half of the cylinder: between its front and its axis
    assert walker.x - walker.radius <= boxes.range_m[0] <= walker.x
    assert boxes.source.tolist() == [BoxSource.DEPTH]
    assert 0.5 < boxes.score[0] <= 1.0
    assert boxes.visibility.tolist() == [0.0]
    assert boxes.track_id.tolist() == [0]


def test_the_cluster_holds_the_person_s_3d_facts() -> None:
    walker = person(12.0, -2.0, height=1.8)
    points = scan(Ground(), walker)
    (cluster,) = geometric_clusters(points, config=CONFIG)
    assert np.hypot(cluster.centroid[0] - 12.0, cluster.centroid[1] + 2.0) < walker.radius
    assert cluster.ground_m == pytest.approx(-SENSOR_HEIGHT_M, abs=0.05)
    assert cluster.height_m == pytest.approx(1.8, abs=0.15)  # beams are 0.43 deg apart
    assert cluster.length_m <= 2 * walker.radius + 0.05
    assert cluster.range_m == pytest.approx(np.linalg.norm(cluster.centroid))
    # the body shows 0.44 m x 1.25 m above the ground clearance, the head 0.2 m x 0.3 m:
    # 0.61 m2 of the 0.75 m2 a whole person is expected to show, 0.82 in all
    assert 0.6 < cluster.support < 1.0
    # every point of the cluster is on the person
    on = points[cluster.index]
    assert (np.hypot(on[:, 0] - 12.0, on[:, 1] + 2.0) < walker.radius + 0.05).all()


def test_clusters_of_some_points_are_those_of_the_whole_scan_there() -> None:
    # the pipeline clusters only the points near the cameras' views: a person there is the
    # same cluster (its points indexed in the whole cloud), one elsewhere is left out
    ahead, behind = person(12.0, -2.0), person(-10.0, 3.0)
    points = scan(Ground(), ahead, behind)
    whole = geometric_clusters(points, config=CONFIG)
    assert len(whole) == 2
    front = np.flatnonzero(points[:, 0] > 0)
    (cluster,) = geometric_clusters(points, config=CONFIG, within=front)
    (same,) = [c for c in whole if c.centroid[0] > 0]
    assert cluster.index.tolist() == same.index.tolist()
    assert cluster.score == same.score and cluster.support == same.support
    assert np.all(points[cluster.index, 0] > 0)


@pytest.mark.parametrize(
    ("gate", "more", "found"),
    [
        ("min_points", 0, True),
        ("min_points", 1, False),
        ("min_points_in_image", 0, True),
        ("min_points_in_image", 1, False),
    ],
)
def test_a_cluster_with_exactly_a_gates_points_passes_it_one_more_does_not(
    gate: str, more: int, found: bool
) -> None:
    """The point gates are "at least": a person whose cluster holds n points (all of them
    in the image) is a cluster, and a box, with the gate at n, and neither with it at n + 1."""
    walker = person(10.0, 1.5)
    points = scan(Ground(), walker)
    (cluster,) = geometric_clusters(points, config=CONFIG)
    n = len(cluster.index)
    assert n > max(CONFIG.min_points, CONFIG.min_points_in_image)
    boxes, _ = detect(points, replace(CONFIG, **{gate: n + more}))
    assert len(boxes) == (1 if found else 0)


def test_the_scan_density_is_measured_when_not_given() -> None:
    walker = person(9.0, 0.0)
    points = scan(Ground(), walker, Block((-30, 20, -2), (30, 21, 6)))  # a building behind
    boxes = detect_geometric(points, T_CAM_LIDAR, CALIB)  # default config: density measured
    assert len(boxes) == 1
    assert matches(boxes.xyxy, walker)


def test_scan_density_of_a_scan_that_returns_every_ray() -> None:
    # every ray comes back from a drum of radius 30 m around the sensor
    drum = RAYS * (30.0 / np.hypot(RAYS[:, 0], RAYS[:, 1]))[:, None]
    assert scan_density(drum.astype(np.float32)) == pytest.approx(POINTS_PER_SR, rel=0.02)
    assert scan_density(np.zeros((0, 3), np.float32)) == 0.0


# -- what is not a person -----------------------------------------------------------------

NOT_PEOPLE: dict[str, Block | Post] = {
    "wall 6 m long, 1.8 m high": Block((12.0, 1.0, -1.73), (12.3, 7.0, 0.07)),
    "car": Block((10.0, 0.5, -1.73), (14.5, 2.3, -0.23)),
    "car seen from behind": Block((10.0, -0.9, -1.73), (14.5, 0.9, -0.23)),
    "van seen from behind, its roof above the sensor": Block(
        (10.0, -0.9, -1.73), (14.5, 0.9, 0.27)
    ),
    "pole 4 m": Post(11.0, 2.0, 0.06, -1.73, 2.27),
    "thin post 1.7 m": Post(11.0, 2.0, 0.05, -1.73, -0.03),
    "bush 0.8 m high": Block((10.5, 1.5, -1.73), (11.5, 2.5, -0.93)),
    "box 1.4 m cube": Block((10.5, 1.5, -1.73), (11.9, 2.9, -0.33)),
}


@pytest.mark.parametrize("name", NOT_PEOPLE)
def test_a_thing_that_is_not_person_shaped_gives_no_box(name: str) -> None:
    thing = NOT_PEOPLE[name]
    walker = person(16.0, -4.0)  # in the same scan, so the scan is not merely empty
    boxes, seen = detect(scan(Ground(), thing, walker))
    assert len(boxes) == 1, name
    assert matches(boxes, walker), name
    assert np.hypot(seen[0].centroid[0] - 16.0, seen[0].centroid[1] + 4.0) < 0.3


def test_a_child_and_a_tall_adult_are_people_a_giant_is_not() -> None:
    for height, found in [(1.2, True), (2.0, True), (2.4, False)]:
        clusters = geometric_clusters(
            scan(Ground(), person(8.0, -1.0, height=height)), config=CONFIG
        )
        assert (len(clusters) == 1) is found, height


def test_something_floating_above_the_ground_is_not_a_person() -> None:
    sign = Post(9.0, 1.0, 0.22, -0.4, 0.3)  # person-sized, but 1.3 m above the road
    assert geometric_clusters(scan(Ground(), sign), config=CONFIG) == []


def beam_gap(points: np.ndarray, low_m: float, high_m: float) -> np.ndarray:
    """The points without those `low_m`..`high_m` above the flat ground: what a sparse
    LiDAR (32 beams over 40 degrees: 0.6 m apart at 26 m) leaves of a tall thing there."""
    above = points[:, 2] + SENSOR_HEIGHT_M
    return points[(above < low_m) | (above > high_m)]


def test_the_stump_of_something_taller_under_a_beam_gap_is_not_a_person() -> None:
    pillar = Post(25.0, 2.0, 0.2, -SENSOR_HEIGHT_M, 6.0)  # a wall corner, a trunk
    walker = person(16.0, -4.0)
    points = beam_gap(scan(Ground(), pillar, walker), 1.9, 2.6)  # its stump: 1.9 m tall
    boxes, _ = detect(points)
    assert len(boxes) == 1 and matches(boxes, walker)
    off = replace(CONFIG, min_headroom_m=0.0)  # without the check the stump is a person
    assert len(geometric_clusters(points, config=off)) == 2


def test_a_person_under_a_canopy_is_a_person_one_under_a_low_ceiling_is_not() -> None:
    walker = person(12.0, 1.0, height=1.75)
    grid = np.stack(np.meshgrid(np.arange(11.0, 13.0, 0.1), np.arange(0.0, 2.0, 0.1)), -1)
    for canopy_m, found in [(3.2, True), (2.7, False)]:
        # its returns over him (this LiDAR's top beam, 3 degrees up, passes under it)
        canopy = np.c_[grid.reshape(-1, 2), np.full(grid.size // 2, canopy_m - SENSOR_HEIGHT_M)]
        points = np.vstack([scan(Ground(), walker), canopy.astype(np.float32)])
        clusters = geometric_clusters(points, config=CONFIG)
        assert (len(clusters) == 1) is found, canopy_m


# -- several people -----------------------------------------------------------------------


def test_two_people_1_5_m_apart_give_two_boxes() -> None:
    a, b = person(11.0, 0.75), person(11.0, -0.75)
    boxes, _ = detect(scan(Ground(), a, b))
    assert len(boxes) == 2
    assert matches(boxes, a)
    assert matches(boxes, b)


def test_people_shoulder_to_shoulder_are_split_at_head_height() -> None:
    # 0.5 m centre to centre: their 0.44 m bodies nearly touch and share one component
    a, b = person(9.0, 0.25, height=1.8), person(9.0, -0.25, height=1.7)
    points = scan(Ground(), a, b)
    clusters = geometric_clusters(points, config=CONFIG)
    assert len(clusters) == 2
    centres = sorted(float(c.centroid[1]) for c in clusters)
    assert centres[0] == pytest.approx(-0.25, abs=0.15)
    assert centres[1] == pytest.approx(0.25, abs=0.15)


# -- where the camera is ------------------------------------------------------------------


def test_a_person_behind_the_camera_is_a_cluster_but_no_box() -> None:
    points = scan(Ground(), person(-10.0, 0.5))
    clusters = geometric_clusters(points, config=CONFIG)
    assert len(clusters) == 1
    assert clusters[0].centroid[0] == pytest.approx(-10.0, abs=0.3)
    assert len(detect_geometric(points, T_CAM_LIDAR, CALIB, config=CONFIG)) == 0


def test_a_person_at_the_image_edge_gives_a_box_clipped_to_the_image() -> None:
    # the image spans +-40.8 deg; a person at 40.5 deg and 10 m is cut by its right edge
    a = math.radians(40.5)
    walker = person(10.0 * math.cos(a), -10.0 * math.sin(a))
    assert true_box(walker, clip=False)[2] > WIDTH
    boxes = detect_geometric(scan(Ground(), walker), T_CAM_LIDAR, CALIB, config=CONFIG)
    assert len(boxes) == 1
    x_min, y_min, x_max, y_max = boxes.xyxy[0]
    assert 0 <= x_min < x_max <= WIDTH
    assert x_max >= WIDTH - FOCAL * RAY_STEP_RAD * 2  # the last ray in the image, or near
    assert 0 <= y_min < y_max <= HEIGHT


@settings(max_examples=25, deadline=None)
@example(azimuth_deg=34.5, range_m=13.0, height=1.5)  # a ray step spans 6.6 px there, not 4.4
@example(azimuth_deg=-35.0, range_m=23.0, height=1.9)  # a beam step 6.6 px, not 5.4
@given(
    azimuth_deg=st.floats(-180.0, 180.0),
    range_m=st.floats(5.0, 25.0),
    height=st.floats(1.5, 1.9),
)
def test_a_person_anywhere_around_is_found_and_boxed_only_when_in_view(
    azimuth_deg: float, range_m: float, height: float
) -> None:
    half_fov = math.degrees(math.atan(WIDTH / 2 / FOCAL))
    assume(abs(abs(azimuth_deg) - half_fov) > 5.0)  # not cut by the image edge
    a = math.radians(azimuth_deg)
    walker = person(range_m * math.cos(a), range_m * math.sin(a), height=height)
    # not cut by the image bottom either: there the box ends where the lowest beam meets the
    # person or the ground estimate near it, measured up to two beam spacings short (a gap
    # noted in the issue, not covered by this property)
    assume(abs(azimuth_deg) >= half_fov or true_box(walker)[3] < HEIGHT - 1)
    boxes, _ = detect(scan(Ground(), walker))
    clusters = geometric_clusters(scan(Ground(), walker), config=CONFIG)
    assert len(clusters) == 1
    assert np.hypot(clusters[0].centroid[0] - walker.x, clusters[0].centroid[1] - walker.y) < 0.3
    if abs(azimuth_deg) < half_fov:
        assert len(boxes) == 1
        assert matches(boxes, walker), (boxes, true_box(walker))
    else:
        assert len(boxes) == 0
    assert ((boxes[:, 0::2] >= 0) & (boxes[:, 0::2] <= WIDTH)).all()
    assert ((boxes[:, 1::2] >= 0) & (boxes[:, 1::2] <= HEIGHT)).all()


# -- ground -------------------------------------------------------------------------------


# uphill, the LiDAR's top beam (+3 deg) must still reach a head: slope_x up to ~0.04
@pytest.mark.parametrize(("slope_x", "slope_y"), [(0.04, 0.0), (-0.08, 0.03), (0.0, 0.1)])
def test_sloped_ground_is_removed_and_heights_are_measured_from_it(
    slope_x: float, slope_y: float
) -> None:
    road = Ground(slope_x, slope_y)
    walker = person(14.0, 2.0, ground=road, height=1.75)
    points = scan(road, walker)
    clusters = geometric_clusters(points, config=CONFIG)
    assert len(clusters) == 1  # the slope itself gives nothing
    # a 1 m ground cell's lowest point is on its downhill side: up to 0.1 m low on a 10% slope
    assert clusters[0].ground_m == pytest.approx(road.z(14.0, 2.0), abs=0.12)
    assert clusters[0].height_m == pytest.approx(1.75, abs=0.2)


def test_a_person_on_a_raised_sidewalk_behind_a_curb() -> None:
    sidewalk = Block((-30.0, 4.0, -1.73), (30.0, 8.0, -1.58))  # 15 cm curb at y = 4 m
    walker = person(12.0, 5.5, z0=-1.58)
    boxes, seen = detect(scan(Ground(), sidewalk, walker))
    assert len(boxes) == 1
    assert matches(boxes, walker)
    assert seen[0].ground_m == pytest.approx(-1.58, abs=0.05)
    assert seen[0].height_m == pytest.approx(1.75, abs=0.15)


def test_reflections_below_the_road_do_not_lower_the_ground() -> None:
    walker = person(10.0, 0.0)
    clean = scan(Ground(), walker)
    rng = np.random.default_rng(1)
    # a mirror image seen through a window: 80 points 1.5-4 m under the road around him
    mirror = np.c_[
        rng.uniform(9.0, 13.0, 80), rng.uniform(-2.0, 2.0, 80), rng.uniform(-5.7, -3.2, 80)
    ].astype(np.float32)
    (with_noise,) = geometric_clusters(np.vstack([clean, mirror]), config=CONFIG)
    (without,) = geometric_clusters(clean, config=CONFIG)
    assert with_noise.height_m == pytest.approx(without.height_m, abs=0.02)
    assert with_noise.ground_m == pytest.approx(-SENSOR_HEIGHT_M, abs=0.05)


@pytest.mark.parametrize("roll_deg", [0.0, 90.0, 30.0])
def test_up_need_not_be_z(roll_deg: float) -> None:
    # the same scan with the LiDAR mounted rolled about its x axis: up is no longer z
    r = math.radians(roll_deg)
    R = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    walker = person(10.0, -1.0)
    points = scan(Ground(), walker)
    rolled = (points.astype(np.float64) @ R.T).astype(np.float32)
    T = T_CAM_LIDAR.copy()
    T[:3, :3] = T_CAM_LIDAR[:3, :3] @ R.T
    boxes = detect_geometric(rolled, T, CALIB, up=R @ np.array([0, 0, 1.0]), config=CONFIG)
    assert len(boxes) == 1
    assert matches(boxes.xyxy, walker)


def test_an_empty_or_flat_scan_gives_nothing() -> None:
    empty = np.zeros((0, 3), np.float32)
    assert len(detect_geometric(empty, T_CAM_LIDAR, CALIB)) == 0
    assert geometric_clusters(scan(Ground())) == []


@pytest.mark.parametrize(
    "bad",
    [
        {"max_range_m": 0.0},
        {"ground_window_cells": 4},
        {"min_height_m": 2.2},
        {"max_height_m": 3.0},
        {"min_support": 3.0},
        {"points_per_sr": 0.0},
        {"edge_score": 1.5},
        {"min_headroom_m": -1.0},
    ],
)
def test_bad_config_values_are_refused(bad: dict[str, float]) -> None:
    with pytest.raises(UsageError, match="GeometricConfig"):
        GeometricConfig(**bad)  # type: ignore[arg-type]


# -- real frames (../shared/data) ---------------------------------------------------------


def kitti_object(frame: str) -> tuple[np.ndarray, np.ndarray, CameraCalibration, Path]:
    root = shared_data("kitti-object", "training")
    image = cv2.imread(str(root / "image_2" / f"{frame}.png"))
    assert image is not None
    height, width = image.shape[:2]
    calib = object_calibration(root / "calib" / f"{frame}.txt", width, height)
    points, _ = read_velodyne(root / "velodyne" / f"{frame}.bin")
    return points, calib.lidar_to_camera, calib.camera, root / "label_2" / f"{frame}.txt"


def test_kitti_object_pedestrian_is_found_with_its_range() -> None:
    points, T, camera, labels = kitti_object("000000")
    truth = read_pedestrian_labels(labels)  # 712,143-811,308 at z = 8.41 m
    boxes = detect_geometric(points, T, camera)
    iou = iou_matrix(boxes.xyxy, truth.xyxy)[:, 0]
    best = int(np.argmax(iou))
    assert iou[best] >= 0.5  # measured 0.82: 718,149-804,313
    assert abs(boxes.range_m[best] - truth.range_m[0]) < 0.5  # measured 8.34 m
    assert boxes.score[best] > 0.5
    # two other boxes measured: a tree trunk behind the pedestrian (18 m), a shrub (20 m)
    assert len(boxes) - 1 <= 3


def test_kitti_raw_frames_without_pedestrians_give_few_boxes() -> None:
    drive = shared_data("kitti-raw-2011_09_26")
    calib = raw_calibration(
        drive / "calib" / "calib_cam_to_cam.txt",
        drive / "calib" / "calib_velo_to_cam.txt",
        1242,
        375,
    )
    scans = sorted((drive / "velodyne_points" / "data").glob("*.bin"))
    assert len(scans) == 20
    counts = []
    for path in scans:
        points, _ = read_velodyne(path)
        counts.append(len(detect_geometric(points, calib.lidar_to_camera, calib.camera)))
    # measured 9 boxes in 20 frames (0.45 a frame): a post in the grass on the left at 28 m
    # (6 frames), distant fragments of vehicles at 34-38 m
    assert sum(counts) / len(counts) <= 1.0, counts
    assert max(counts) <= 3, counts


NUSCENES_PEDESTRIAN = 7
NUSCENES_MIN_POINTS = 5


def nuscenes() -> tuple[dict[str, Any], np.ndarray]:
    folder = shared_data("nuscenes-demo")
    info: dict[str, Any] = json.loads(next(folder.glob("*.info.json")).read_text())
    sample = info["data_list"][0]
    path = folder / sample["lidar_points"]["lidar_path"]
    return sample, np.fromfile(path, np.float32).reshape(-1, 5)[:, :3].copy()


def test_nuscenes_pedestrians_with_points_become_clusters() -> None:
    sample, points = nuscenes()
    peds = np.array(
        [
            i["bbox_3d"]
            for i in sample["instances"]
            if i["bbox_label_3d"] == NUSCENES_PEDESTRIAN
            and i["num_lidar_pts"] >= NUSCENES_MIN_POINTS
        ],
        dtype=np.float64,
    )
    near = peds[np.hypot(peds[:, 0], peds[:, 1]) < GeometricConfig().max_range_m]
    assert len(near) == 9  # of the 30 pedestrians, 9 within 40 m have 5 points or more
    clusters = geometric_clusters(points)
    centroids = np.array([c.centroid[:2] for c in clusters])
    distance = np.hypot(*(near[:, None, :2] - centroids[None]).transpose(2, 0, 1))
    # measured 7 of 9, at 0.02-0.17 m. Missed: one against an object of an unlabelled
    # class (0.8 x 0.6 x 1.3 m) beside him, one whose 3 points above the ground reach 0.67 m
    assert np.count_nonzero(distance.min(axis=1) < 0.5) >= 6


def test_nuscenes_front_camera_boxes_lie_in_the_image_at_their_cluster_s_depth() -> None:
    sample, points = nuscenes()
    camera = sample["images"]["CAM_FRONT"]
    K = np.array(camera["cam2img"], dtype=np.float64)
    calib = CameraCalibration("CAM_FRONT", 1600, 900, K, np.zeros((3, 4)))  # P = [K | 0]
    T = np.array(camera["lidar2cam"], dtype=np.float64)
    boxes, seen = boxes_from_clusters(points, geometric_clusters(points), T, calib)
    # the 17 CAM_FRONT pedestrians are 12-67 m away with 0-13 points; recall is measured,
    # not asserted (0/17 at IoU 0.5 and 0.3: the one with 13 points is the one merged)
    assert len(boxes) >= 1  # measured 2, neither on a pedestrian
    assert ((boxes.xyxy[:, 0::2] >= 0) & (boxes.xyxy[:, 0::2] <= 1600)).all()
    assert ((boxes.xyxy[:, 1::2] >= 0) & (boxes.xyxy[:, 1::2] <= 900)).all()
    centre_depth = [(T @ np.append(c.centroid, 1.0))[2] for c in seen]
    np.testing.assert_allclose(boxes.range_m, centre_depth, atol=0.3)
