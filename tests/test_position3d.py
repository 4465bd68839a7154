"""A track's 3D position from the LiDAR points in its box, and its 3D velocity, as a
specification. Synthetic scenes are built in a LiDAR frame (x forward, y left, z up) seen
by a pinhole camera whose boxes are computed here by hand from the pinhole formula."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mcaptools.convert.kitti import object_calibration, read_velodyne
from mcaptools.track.camera import CameraTracking
from mcaptools.track.flow import FlowConfig
from mcaptools.track.position3d import (
    PositionConfig,
    VelocityConfig,
    VelocityEstimator,
    box_position,
    box_positions,
)
from mcaptools.track.tracker import TrackerConfig
from mcaptools.types import Boxes, BoxSource, CameraCalibration

from .conftest import shared_data

F_PX, CX, CY, WIDTH, HEIGHT = 500.0, 320.0, 240.0, 640, 480
CALIB = CameraCalibration(
    frame_id="camera_front",
    width=WIDTH,
    height=HEIGHT,
    K=np.array([[F_PX, 0, CX], [0, F_PX, CY], [0, 0, 1]]),
    P=np.array([[F_PX, 0, CX, 0], [0, F_PX, CY, 0], [0, 0, 1, 0]]),
)
# camera (x right, y down, z forward) from LiDAR (x forward, y left, z up), same origin
T_CAM_LIDAR = np.array([[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1]], float)
PERSON_X_M = 8.0  # the person's front surface, metres ahead
PERSON_DEPTH_M = 0.3  # its body spans 8.0-8.3 m
WALL_X_M = 20.0


def pixel(x: float, y: float, z: float) -> tuple[float, float]:
    """Image (u, v) of a LiDAR point, by the pinhole formula (u = cx + f X / Z, ...)."""
    return CX + F_PX * (-y) / x, CY + F_PX * (-z) / x


def grid(
    x: tuple[float, float], y: tuple[float, float], z: tuple[float, float], step: float
) -> np.ndarray:
    xs, ys, zs = (
        np.arange(lo, hi + step / 2, step) if hi > lo else np.array([lo]) for lo, hi in (x, y, z)
    )
    return np.stack(np.meshgrid(xs, ys, zs, indexing="ij"), axis=-1).reshape(-1, 3)


def person(step: float = 0.03) -> np.ndarray:
    """What a LiDAR sees of a person 1.7 m tall (feet at z = -1.5): the front surfaces of
    legs, torso and head, each curved back from x = 8.0 m at its middle to 8.3 m at its
    sides (points `step` apart, as dense in the image as the wall's)."""
    parts = [
        ((-0.2, 0.2), (-0.7, 0.0)),  # torso
        ((-0.1, 0.1), (0.0, 0.2)),  # head
        ((0.06, 0.16), (-1.5, -0.7)),  # left leg
        ((-0.16, -0.06), (-1.5, -0.7)),  # right leg
    ]
    surfaces = []
    for (y0, y1), z in parts:
        front = grid((PERSON_X_M, PERSON_X_M), (y0, y1), z, step)
        across = (front[:, 1] - (y0 + y1) / 2) / ((y1 - y0) / 2)  # -1..1 over the part
        front[:, 0] += PERSON_DEPTH_M * np.clip(across, -1.0, 1.0) ** 2
        surfaces.append(front)
    return np.concatenate(surfaces).astype(np.float32)


def wall(step: float = 0.08) -> np.ndarray:
    return grid((WALL_X_M, WALL_X_M), (-6.0, 6.0), (-1.5, 3.0), step).astype(np.float32)


def person_box(pad_px: float = 4.0) -> list[float]:
    """The person's box: its extent (y +-0.2, z -1.5..0.2 at the front) projected, padded."""
    u0, v0 = pixel(PERSON_X_M, 0.2, 0.2)
    u1, v1 = pixel(PERSON_X_M, -0.2, -1.5)
    return [u0 - pad_px, v0 - pad_px, u1 + pad_px, v1 + pad_px]


def depths_in_box(points: np.ndarray, box: list[float]) -> np.ndarray:
    """The LiDAR x (= camera z-depth here) of the points whose pixels fall in the box."""
    u, v = pixel(points[:, 0], points[:, 1], points[:, 2])  # type: ignore[arg-type]
    inside = (u >= box[0]) & (u < box[2]) & (v >= box[1]) & (v < box[3])
    return np.asarray(points[inside, 0], np.float64)


def test_a_person_in_front_of_a_wall_is_at_the_persons_range() -> None:
    body, background = person(), wall()
    cloud = np.concatenate([background, body])
    box = person_box()
    behind = depths_in_box(cloud, box)
    # the trap is set: the box holds the wall, its mean depth is neither 8 m nor 20 m
    assert (behind > WALL_X_M - 1).sum() > 0.3 * behind.size
    assert 10.0 < behind.mean() < 18.0
    found = box_position(cloud, T_CAM_LIDAR, CALIB, box)
    assert found is not None
    assert PERSON_X_M <= found.range_m <= PERSON_X_M + PERSON_DEPTH_M
    torso_middle = [PERSON_X_M + PERSON_DEPTH_M / 2, 0.0, -0.65]
    np.testing.assert_allclose(found.centroid_lidar, torso_middle, atol=0.25)
    assert found.points >= PositionConfig().min_points


def test_an_empty_box_has_no_position() -> None:
    cloud = np.concatenate([wall(), person()])
    u, v = pixel(PERSON_X_M, 0.0, 5.0)  # above the wall's top: sky
    assert box_position(cloud, T_CAM_LIDAR, CALIB, [u - 10, v - 20, u + 10, v + 20]) is None
    assert box_position(np.zeros((0, 3), np.float32), T_CAM_LIDAR, CALIB, person_box()) is None


def test_points_behind_the_camera_do_not_count() -> None:
    mirrored = person() * np.float32([-1, 1, 1])  # the same person, behind the sensor
    assert box_position(mirrored, T_CAM_LIDAR, CALIB, person_box()) is None


def test_a_few_stray_points_in_front_do_not_make_a_mode() -> None:
    """Two returns (a twig, rain) at 3 m in front of the person are not the cluster."""
    cloud = np.concatenate([wall(), person(), np.float32([[3.0, 0.0, -0.4], [3.05, 0.02, -0.5]])])
    found = box_position(cloud, T_CAM_LIDAR, CALIB, person_box())
    assert found is not None
    assert PERSON_X_M <= found.range_m <= PERSON_X_M + PERSON_DEPTH_M


def test_the_nearest_of_two_people_is_taken() -> None:
    """A second person 3 m behind the first, filling the same box centre: the nearer wins."""
    near, far = person(), person() + np.float32([3.0, 0.0, 0.0])
    found = box_position(np.concatenate([far, near]), T_CAM_LIDAR, CALIB, person_box())
    assert found is not None
    assert PERSON_X_M <= found.range_m <= PERSON_X_M + PERSON_DEPTH_M


def test_an_occluder_nearer_than_the_range_the_lidar_gave_is_left_out() -> None:
    """A car's side 3 m in front of the person hides his legs: the nearest mode is the car,
    unless the box's points nearer than the range his own LiDAR cluster gave are left out."""
    car = grid((5.0, 5.0), (-1.0, 1.0), (-1.5, -0.3), 0.03).astype(np.float32)
    cloud = np.concatenate([wall(), person(), car])
    box = person_box()
    (hidden,) = box_positions(cloud, T_CAM_LIDAR, CALIB, np.array([box]))
    assert hidden is not None and hidden.range_m == pytest.approx(5.0, abs=0.05)  # the car
    cut = np.array([PERSON_X_M - PositionConfig().occluder_gap_m])
    (found,) = box_positions(cloud, T_CAM_LIDAR, CALIB, np.array([box]), min_depth_m=cut)
    assert found is not None
    assert PERSON_X_M <= found.range_m <= PERSON_X_M + PERSON_DEPTH_M


def test_a_track_the_lidar_saw_is_placed_behind_the_occluder_a_camera_track_in_front() -> None:
    """`CameraTracking.locate`: a FUSED track carries its LiDAR cluster's range and is placed
    there; a camera-only track's range is no cluster's, so its nearest mode is the car."""
    car = grid((5.0, 5.0), (-1.0, 1.0), (-1.5, -0.3), 0.03).astype(np.float32)
    cloud = np.concatenate([wall(), person(), car])
    tracking = CameraTracking(TrackerConfig(), FlowConfig())
    for source, where in ((BoxSource.FUSED, PERSON_X_M), (BoxSource.RGB, 5.0)):
        tracks = Boxes.create([person_box()], track_id=[1], source=[source], range_m=[8.1])
        located, places = tracking.locate(tracks, cloud, T_CAM_LIDAR, CALIB, 0)
        assert located.range_m[0] == pytest.approx(where, abs=0.35)
        assert len(places) == 1 and places[0].range_m == located.range_m[0]


@settings(max_examples=40, deadline=None)
@given(
    gap_m=st.floats(1.0, 40.0),
    count=st.integers(1, 3000),
    seed=st.integers(0, 2**16),
)
def test_background_behind_the_person_never_moves_the_result(
    gap_m: float, count: int, seed: int
) -> None:
    """Any points at least 1 m behind the person's back, however many, change nothing."""
    rng = np.random.default_rng(seed)
    body = person(0.05)
    box = person_box()
    alone = box_position(body, T_CAM_LIDAR, CALIB, box)
    x = PERSON_X_M + PERSON_DEPTH_M + gap_m + rng.uniform(0.0, 5.0, count)
    # points spread over the box's view cone at their depth
    u = rng.uniform(box[0], box[2], count)
    v = rng.uniform(box[1], box[3], count)
    clutter = np.stack([x, -(u - CX) * x / F_PX, -(v - CY) * x / F_PX], axis=1).astype(np.float32)
    mixed = box_position(np.concatenate([clutter, body]), T_CAM_LIDAR, CALIB, box)
    assert alone is not None and mixed is not None
    assert mixed.range_m == pytest.approx(alone.range_m)
    assert mixed.points == alone.points
    np.testing.assert_allclose(mixed.centroid_lidar, alone.centroid_lidar, atol=1e-9)


def test_box_positions_is_box_position_for_each_box() -> None:
    cloud = np.concatenate([wall(), person()])
    u, v = pixel(WALL_X_M, 3.0, 1.0)
    boxes = np.array([person_box(), [u - 15, v - 15, u + 15, v + 15], [0.0, 0.0, 5.0, 5.0]])
    together = box_positions(cloud, T_CAM_LIDAR, CALIB, boxes)
    one_by_one = [box_position(cloud, T_CAM_LIDAR, CALIB, b) for b in boxes]
    for a, b in zip(together, one_by_one, strict=True):
        assert (a is None) == (b is None)
        if a is not None and b is not None:
            assert (a.range_m, a.points) == (b.range_m, b.points)
            np.testing.assert_array_equal(a.centroid_lidar, b.centroid_lidar)
    assert together[1] is not None and together[1].range_m == pytest.approx(WALL_X_M)
    assert together[2] is None  # the top-left corner: above the wall


# -- real data: KITTI object frame 000000 --------------------------------------------------

KITTI_BOX = [712.40, 143.00, 810.73, 307.92]  # label_2/000000.txt, the Pedestrian
KITTI_IMAGE_SIZE = (1224, 370)


def test_kitti_object_000000_pedestrian_range_and_centroid() -> None:
    """The label gives z = 8.41 m and location (1.84, 1.47, 8.41), the *bottom* centre of a
    1.89 m tall box in the rectified camera frame; the points seen are the body, whose
    middle is half the height above that, so the centroid is compared with the box's
    centre (y - h / 2, y down), taken to the LiDAR frame with the inverse of
    lidar_to_camera = R0_rect @ Tr_velo_to_cam."""
    root = shared_data("kitti-object", "training")
    calib = object_calibration(root / "calib" / "000000.txt", *KITTI_IMAGE_SIZE)
    points, _ = read_velodyne(root / "velodyne" / "000000.bin")
    label = (root / "label_2" / "000000.txt").read_text().split()
    height_m = float(label[8])
    x, y, z = (float(v) for v in label[11:14])
    found = box_position(points, calib.lidar_to_camera, calib.camera, KITTI_BOX)
    assert found is not None
    assert found.range_m == pytest.approx(z, abs=0.3)
    centre_cam = np.array([x, y - height_m / 2, z, 1.0])
    centre_lidar = (np.linalg.inv(calib.lidar_to_camera) @ centre_cam)[:3]
    assert np.linalg.norm(found.centroid_lidar - centre_lidar) < 0.5
    assert found.points >= 50  # a pedestrian at 8 m: a few hundred HDL-64E returns


# -- velocity -------------------------------------------------------------------------------

NS = 1_000_000_000


@settings(max_examples=60, deadline=None)
@given(
    velocity=st.lists(st.floats(-15.0, 15.0), min_size=3, max_size=3),
    start=st.lists(st.floats(-50.0, 50.0), min_size=3, max_size=3),
    gaps_ms=st.lists(st.integers(20, 300), min_size=3, max_size=30),
)
def test_constant_velocity_is_recovered_from_irregular_stamps(
    velocity: list[float], start: list[float], gaps_ms: list[int]
) -> None:
    estimator = VelocityEstimator()
    stamps = np.cumsum([0, *gaps_ms]) * 1_000_000 + 5 * NS
    result = None
    for stamp in stamps:
        t = (stamp - stamps[0]) / NS
        result = estimator.update(np.array(start) + t * np.array(velocity), int(stamp))
    cfg = VelocityConfig()
    kept = stamps[(stamps[-1] - stamps) <= cfg.window_s * NS]  # the documented window
    defined = len(kept) >= cfg.min_samples and (kept[-1] - kept[0]) >= cfg.min_span_s * NS
    assert (result is not None) == defined
    if result is not None:
        np.testing.assert_allclose(result, velocity, atol=1e-6)


def test_noisy_positions_give_a_smoothed_velocity() -> None:
    """0.1 m of position noise at 10 Hz: raw differences are off by ~1.4 m/s, the
    estimator by about a tenth of that (window 1 s)."""
    rng = np.random.default_rng(3)
    truth = np.array([1.2, -0.4, 0.0])
    estimator = VelocityEstimator()
    errors = []
    for k in range(200):
        position = truth * k * 0.1 + rng.normal(0.0, 0.1, 3)
        v = estimator.update(position, k * NS // 10)
        if v is not None and k >= 10:
            errors.append(np.linalg.norm(v - truth))
    assert np.sqrt(np.mean(np.square(errors))) < 0.35


def test_too_few_samples_give_no_velocity() -> None:
    estimator = VelocityEstimator()
    assert estimator.update([0.0, 0.0, 0.0], 0) is None
    assert estimator.update([0.1, 0.0, 0.0], NS // 10) is None
    assert estimator.velocity_mps is None
    v = estimator.update([0.2, 0.0, 0.0], 2 * NS // 10)
    assert v is not None
    np.testing.assert_allclose(v, [1.0, 0.0, 0.0], atol=1e-9)


def test_a_long_gap_starts_afresh() -> None:
    estimator = VelocityEstimator()
    for k in range(5):
        estimator.update([0.5 * k, 0.0, 0.0], k * NS // 10)  # 5 m/s
    assert estimator.velocity_mps is not None
    later = 5 * NS  # 4.6 s later, beyond max_gap_s: the old positions are forgotten
    assert estimator.update([100.0, 0.0, 0.0], later) is None


def test_the_window_forgets_old_positions() -> None:
    """Walking at 1 m/s for 3 s then standing: after a window of standing it reads 0."""
    estimator = VelocityEstimator()
    v = None
    for k in range(60):
        x = min(k, 30) * 0.1
        v = estimator.update([x, 0.0, 0.0], k * NS // 10)
    assert v is not None
    np.testing.assert_allclose(v, [0.0, 0.0, 0.0], atol=1e-9)


def test_stamps_must_not_go_back() -> None:
    estimator = VelocityEstimator()
    estimator.update([0.0, 0.0, 0.0], NS)
    estimator.update([9.0, 0.0, 0.0], NS)  # the same stamp: replaces
    estimator.update([9.1, 0.0, 0.0], NS + NS // 10)
    v = estimator.update([9.2, 0.0, 0.0], NS + 2 * NS // 10)
    assert v is not None
    np.testing.assert_allclose(v, [1.0, 0.0, 0.0], atol=1e-9)
    with pytest.raises(ValueError, match="older than the last"):
        estimator.update([0.0, 0.0, 0.0], 0)
