"""Depth images: the camera projection and the spherical range image, as a specification.

The expected pixels, cells and depths are built by hand from K, P, R, T and the documented
row/column conventions (common.md, mcaptools/depth.py), never by calling the code under test.
"""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mcaptools.depth import (
    STEADY_STEP_DEG,
    RangeImageConfig,
    depth_in_box,
    depth_to_grey,
    depth_to_jet,
    detect_beams,
    dilate_nearest,
    focal_lengths,
    median_depth_in_box,
    near_view,
    project_points,
    project_to_camera,
    range_image,
)
from mcaptools.errors import UsageError
from mcaptools.types import CameraCalibration, Transform

from .conftest import shared_data

PROPERTY = settings(max_examples=120, deadline=None)

# -- camera geometry built by hand --------------------------------------------------------


@st.composite
def rigid_transforms(draw: st.DrawFn) -> np.ndarray:
    """A random lidar_to_camera (4, 4): unit quaternion rotation, translation within 5 m."""
    q = np.array(draw(st.lists(st.floats(-1, 1), min_size=4, max_size=4)))
    if np.linalg.norm(q) < 0.1:
        q = np.array([0.0, 0.0, 0.0, 1.0])
    t = draw(st.lists(st.floats(-5, 5), min_size=3, max_size=3))
    return Transform("cam", "lidar", 0, np.array(t), q / np.linalg.norm(q)).matrix()


@st.composite
def calibrations(draw: st.DrawFn) -> CameraCalibration:
    """Pinhole K, P = [K | t] (a stereo baseline and KITTI's small w offset) or all zero
    (= [K | 0]), R identity or a small rectifying rotation."""
    width, height = draw(st.integers(8, 400)), draw(st.integers(8, 300))
    fx, fy = draw(st.floats(50, 2000)), draw(st.floats(50, 2000))
    cx, cy = draw(st.floats(0, width)), draw(st.floats(0, height))
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    kind = draw(st.sampled_from(["K|0", "K|t", "zero"]))
    P = np.zeros((3, 4))
    if kind != "zero":
        P[:, :3] = K
    if kind == "K|t":
        P[:, 3] = [draw(st.floats(-400, 400)), draw(st.floats(-2, 2)), draw(st.floats(-0.01, 0.01))]
    angle = draw(st.floats(-0.05, 0.05))
    R = np.eye(3)
    R[:2, :2] = [[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]]
    return CameraCalibration("cam", width, height, K, P, R=R)


def effective_p(calib: CameraCalibration) -> np.ndarray:
    return calib.P if calib.P.any() else np.hstack([calib.K, np.zeros((3, 1))])


def lidar_point_for(
    calib: CameraCalibration, T: np.ndarray, u_px: float, v_px: float, w: float
) -> np.ndarray:
    """The LiDAR point that P @ R @ T sends to pixel position (u_px, v_px) at depth w."""
    P = effective_p(calib)
    (fx, _, cx, tx), (_, fy, cy, ty), (_, _, _, tz) = P
    z = w - tz
    x_rect = np.array([(u_px * w - cx * z - tx) / fx, (v_px * w - cy * z - ty) / fy, z])
    x_cam = calib.R.T @ x_rect
    return (np.linalg.inv(T) @ np.append(x_cam, 1.0))[:3]


@settings(max_examples=60, deadline=None)
@given(
    calib=calibrations(),
    T=rigid_transforms(),
    w=st.floats(1.0, 80.0),
    row=st.floats(-500.0, 2000.0),
    margin=st.floats(0.0, 10.0),
)
def test_near_view_is_the_view_widened_by_its_margin_on_each_side(
    calib: CameraCalibration, T: np.ndarray, w: float, row: float, margin: float
) -> None:
    fx = focal_lengths(calib)[0]
    pad = min(fx * 0.25 / w, calib.width / 4)  # a quarter metre sideways at w, or less
    edges = (0.5, calib.width / 2, calib.width - 0.5)
    inside = [lidar_point_for(calib, T, u, row, w) for u in edges]
    left = fx * margin / w
    near = [lidar_point_for(calib, T, u, row, w) for u in (-left + pad, calib.width + left - pad)]
    far = [lidar_point_for(calib, T, u, row, w) for u in (-left - pad, calib.width + left + pad)]
    kept = near_view(np.array(inside + near + far), T, calib, margin)
    assert kept.tolist() == [True] * 5 + [False] * 2  # at any height: row is not read


def test_near_view_keeps_what_is_behind_the_camera_up_to_its_margin() -> None:
    K = np.array([[500, 0, 320], [0, 500, 240], [0, 0, 1.0]])
    calib = CameraCalibration("c", 640, 480, K, np.hstack([K, np.zeros((3, 1))]))
    behind = np.array([[0.0, 0.0, -3.0], [0.0, 0.0, -5.0], [0.0, 0.0, 2.0]])
    assert near_view(behind, np.eye(4), calib, 4.0).tolist() == [True, False, True]


def w_of(calib: CameraCalibration, T: np.ndarray, lidar_points: np.ndarray) -> np.ndarray:
    """z-depth w of each LiDAR point, by the convention's formula."""
    cam = (T @ np.c_[lidar_points, np.ones(len(lidar_points))].T)[:3]
    rect = calib.R @ cam
    return np.asarray((effective_p(calib) @ np.vstack([rect, np.ones(rect.shape[1])]))[2])


# -- projection properties ----------------------------------------------------------------


@PROPERTY
@given(
    calib=calibrations(),
    T=rigid_transforms(),
    xy=st.lists(st.tuples(st.floats(-50, 50), st.floats(-50, 50)), min_size=1, max_size=40),
    behind=st.lists(st.floats(1e-6, 100.0), min_size=40, max_size=40),
)
def test_points_behind_the_camera_never_land_in_the_image(
    calib: CameraCalibration, T: np.ndarray, xy: list[tuple[float, float]], behind: list[float]
) -> None:
    min_depth = 0.1
    tz = effective_p(calib)[2, 3]
    rect = np.array([[x, y, min_depth - tz - b] for (x, y), b in zip(xy, behind, strict=False)])
    cam = (calib.R.T @ rect.T).T
    lidar = (np.linalg.inv(T) @ np.c_[cam, np.ones(len(cam))].T)[:3].T
    assert (w_of(calib, T, lidar) <= min_depth + 1e-9).all()
    assert len(project_points(lidar, T, calib, min_depth_m=min_depth)) == 0
    assert not project_to_camera(lidar, T, calib, min_depth_m=min_depth).any()


@PROPERTY
@given(
    calib=calibrations(),
    T=rigid_transforms(),
    data=st.data(),
    w=st.floats(0.5, 100.0),
    offset=st.tuples(st.floats(-0.45, 0.45), st.floats(-0.45, 0.45)),
)
def test_a_point_projects_onto_the_pixel_the_calibration_says(
    calib: CameraCalibration,
    T: np.ndarray,
    data: st.DataObject,
    w: float,
    offset: tuple[float, float],
) -> None:
    col = data.draw(st.integers(0, calib.width - 1))
    row = data.draw(st.integers(0, calib.height - 1))
    point = lidar_point_for(calib, T, col + offset[0], row + offset[1], w)
    cloud = point[None]
    hit = project_points(cloud, T, calib)
    assert (hit.col.tolist(), hit.row.tolist(), hit.index.tolist()) == ([col], [row], [0])
    assert hit.depth[0] == pytest.approx(w, rel=1e-5)
    image = project_to_camera(cloud, T, calib)
    assert image.shape == (calib.height, calib.width)
    assert image.dtype == np.float32
    assert image[row, col] == pytest.approx(w, rel=1e-5)
    assert np.count_nonzero(image) == 1


@PROPERTY
@given(
    calib=calibrations(),
    T=rigid_transforms(),
    data=st.data(),
    depths=st.lists(st.lists(st.floats(0.5, 90.0), min_size=1, max_size=5), min_size=1, max_size=6),
)
def test_nearest_point_wins_each_pixel(
    calib: CameraCalibration, T: np.ndarray, data: st.DataObject, depths: list[list[float]]
) -> None:
    expected: dict[tuple[int, int], float] = {}
    points = []
    for per_pixel in depths:
        col = data.draw(st.integers(0, calib.width - 1))
        row = data.draw(st.integers(0, calib.height - 1))
        for w in per_pixel:
            points.append(lidar_point_for(calib, T, col + 0.2, row - 0.2, w))
            expected[(row, col)] = min(expected.get((row, col), math.inf), w)
    order = data.draw(st.permutations(range(len(points))))
    image = project_to_camera(np.array(points)[order], T, calib)
    assert np.count_nonzero(image) == len(expected)
    for (row, col), w in expected.items():
        assert image[row, col] == pytest.approx(w, rel=1e-5)


def test_depth_range_limits_and_index_back_to_the_cloud() -> None:
    calib = CameraCalibration("cam", 100, 80, np.array([[100, 0, 50], [0, 100, 40], [0, 0, 1.0]]),
                              np.zeros((3, 4)))  # fmt: skip
    T = np.eye(4)
    cloud = np.array([[0, 0, 0.05], [0, 0, 5.0], [0, 0, 150.0], [1e3, 0, 10.0], [0, 0, 20.0]])
    hit = project_points(cloud, T, calib, min_depth_m=0.1, max_depth_m=100.0)
    assert hit.index.tolist() == [1, 4]  # too near, too far and off-image are left out
    assert np.allclose(cloud[hit.index, 2], hit.depth)
    assert project_to_camera(cloud, T, calib, max_depth_m=100.0)[40, 50] == pytest.approx(5.0)


# -- range image ----------------------------------------------------------------------------


@st.composite
def range_configs(draw: st.DrawFn) -> RangeImageConfig:
    low = draw(st.floats(-40.0, -1.0))
    return RangeImageConfig(
        rows=draw(st.integers(4, 128)),
        cols=draw(st.integers(8, 4096)),
        elevation_min_deg=low,
        elevation_max_deg=draw(st.floats(low + 5.0, 30.0)),
        max_range_m=draw(st.floats(20.0, 200.0)),
        min_range_m=draw(st.floats(0.0, 2.0)),
    )


def spherical(azimuth_rad: float, elevation_rad: float, r: float) -> list[float]:
    ce = math.cos(elevation_rad)
    return [
        r * ce * math.cos(azimuth_rad),
        r * ce * math.sin(azimuth_rad),
        r * math.sin(elevation_rad),
    ]


@PROPERTY
@given(
    cfg=range_configs(),
    data=st.data(),
    frac=st.tuples(st.floats(0.05, 0.95), st.floats(0.05, 0.95)),
)
def test_range_image_cell_of_a_point_at_known_azimuth_elevation_and_range(
    cfg: RangeImageConfig, data: st.DataObject, frac: tuple[float, float]
) -> None:
    row = data.draw(st.integers(0, cfg.rows - 1))
    col = data.draw(st.integers(0, cfg.cols - 1))
    r = data.draw(st.floats(cfg.min_range_m + 0.1, cfg.max_range_m - 0.1))
    row_deg = (cfg.elevation_max_deg - cfg.elevation_min_deg) / cfg.rows
    elevation = math.radians(cfg.elevation_max_deg - (row + frac[0]) * row_deg)
    azimuth = math.pi - (col + frac[1]) * 2 * math.pi / cfg.cols  # column 0 at +180, clockwise
    image = range_image(np.array([spherical(azimuth, elevation, r)], np.float32), cfg)
    assert image.shape == (cfg.rows, cfg.cols)
    assert image.dtype == np.float32
    assert np.flatnonzero(image).tolist() == [row * cfg.cols + col]
    assert image[row, col] == pytest.approx(r, rel=1e-5)


@pytest.mark.parametrize(
    ("center_deg", "azimuth_deg", "expected_col"),
    [
        (0.0, 179.9, 0),
        (0.0, 90.0, 512),
        (0.0, 0.0, 1024),
        (0.0, -90.0, 1536),
        (0.0, -179.9, 2047),
        (90.0, 90.0, 1024),  # nuScenes: y forward, centred
        (90.0, 0.0, 1536),  # its x (the vehicle's right) to the right
        (90.0, -89.9, 2047),
    ],
)
def test_range_image_columns_run_clockwise_from_behind(
    center_deg: float, azimuth_deg: float, expected_col: int
) -> None:
    cfg = RangeImageConfig(cols=2048, elevation_min_deg=-10.0, elevation_max_deg=10.0,
                           center_azimuth_deg=center_deg)  # fmt: skip
    point = spherical(math.radians(azimuth_deg - 0.05), 0.0, 10.0)  # a bit inside the column
    image = range_image(np.array([point], np.float32), cfg)
    assert np.nonzero(image)[1].tolist() == [expected_col]


@PROPERTY
@given(
    cfg=range_configs(),
    # 0, or a range float32 coordinates can give a direction at: at 1e-45 m they underflow
    # to a subnormal x alone, whose elevation is 0 whatever was asked
    r=st.one_of(st.just(0.0), st.floats(1e-3, 400.0)),
    elevation_deg=st.floats(-89.0, 89.0),
)
def test_range_image_drops_points_outside_its_span_and_keeps_the_rest(
    cfg: RangeImageConfig, r: float, elevation_deg: float
) -> None:
    image = range_image(np.array([spherical(0.3, math.radians(elevation_deg), r)], np.float32), cfg)
    margin = 1e-3  # float32 rounding at the very edges is not specified
    inside = cfg.elevation_min_deg + margin < elevation_deg < cfg.elevation_max_deg - margin
    in_range = cfg.min_range_m + margin < r < cfg.max_range_m - margin
    outside = not (cfg.elevation_min_deg - margin < elevation_deg < cfg.elevation_max_deg + margin)
    out_of_range = not (cfg.min_range_m - margin < r < cfg.max_range_m + margin)
    if inside and in_range:
        assert np.count_nonzero(image) == 1
    if outside or out_of_range:
        assert not image.any()


@PROPERTY
@given(
    # from just beyond min_range_m (1 m): a point at 1 m is kept or not as its float32
    # coordinates round
    depths=st.lists(st.floats(1.001, 100.0), min_size=2, max_size=8),
    data=st.data(),
)
def test_range_image_nearest_point_wins_a_cell(depths: list[float], data: st.DataObject) -> None:
    cfg = RangeImageConfig.hdl32e()
    # the middle of row 7 (2 deg was its top edge, where the float32 coordinates of points at
    # other ranges round to either side of it)
    span = cfg.elevation_max_deg - cfg.elevation_min_deg
    azimuth, elevation = 0.7, math.radians(cfg.elevation_max_deg - 7.5 * span / cfg.rows)
    order = data.draw(st.permutations(depths))
    cloud = np.array([spherical(azimuth, elevation, r) for r in order], np.float32)
    image = range_image(cloud, cfg)
    assert np.count_nonzero(image) == 1
    assert image.max() == pytest.approx(min(depths), rel=1e-5)


def test_range_config_rejects_impossible_spans() -> None:
    with pytest.raises(UsageError, match="elevation_min_deg"):
        RangeImageConfig(elevation_min_deg=5.0, elevation_max_deg=-5.0)
    with pytest.raises(UsageError, match="rows and cols"):
        RangeImageConfig(rows=0)


# -- beams of a scan ----------------------------------------------------------------------


def synthetic_scan(beams: int, per_beam: int, order: str, low: float = -25.0, high: float = 3.0):
    """A scanner with evenly spaced beams hitting a 30 m cylinder, in row- or column-major order."""
    elevation = np.radians(np.linspace(high, low, beams))
    azimuth = np.linspace(math.pi - 1e-3, -math.pi + 1e-3, per_beam)  # one sweep per beam
    el, az = np.meshgrid(elevation, azimuth, indexing="ij" if order == "rows" else "xy")
    r = 30.0 / np.cos(el)
    return np.stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)],
                    axis=-1).reshape(-1, 3).astype(np.float32)  # fmt: skip


@pytest.mark.parametrize("order", ["rows", "columns"])
@pytest.mark.parametrize("beams", [16, 32, 64])
def test_beams_are_read_from_the_scan_order_and_each_gets_its_row(order: str, beams: int) -> None:
    cloud = synthetic_scan(beams, 1800, order)
    assert detect_beams(cloud) == beams
    cfg = RangeImageConfig.for_points(cloud)
    assert (cfg.rows, cfg.cols) == (beams, 2048)
    rows = np.nonzero(range_image(cloud, cfg))[0]
    assert np.unique(rows).tolist() == list(range(beams))  # one beam, one row, none left out


@pytest.mark.parametrize(("share", "beams"), [(0.9, 16), (1.1, None)])
def test_a_sweep_is_points_less_than_the_steady_step_apart(share: float, beams: int | None) -> None:
    """Consecutive points of a beam 0.9 x STEADY_STEP_DEG (degrees) apart are a sweep, and
    the scan's beams are its turns; 1.1 x apart, its order is not read (beams unknown)."""
    cloud = synthetic_scan(16, round(360 / (share * STEADY_STEP_DEG)) + 1, "rows")
    assert detect_beams(cloud) == beams


def test_beams_unknown_for_an_unordered_cloud() -> None:
    cloud = np.random.default_rng(0).permutation(synthetic_scan(32, 500, "rows"))
    assert detect_beams(cloud) is None
    assert RangeImageConfig.for_points(cloud).rows == 64  # the documented fallback


# -- rendering ------------------------------------------------------------------------------


@PROPERTY
@given(
    depths=st.lists(
        st.floats(-10.0, 300.0) | st.just(0.0) | st.just(math.nan), min_size=1, max_size=60
    ),
    max_range=st.floats(1.0, 200.0),
)
def test_grey_spans_0_to_255_over_0_to_max_range_and_empty_is_0(
    depths: list[float], max_range: float
) -> None:
    d = np.array([depths], np.float32)
    grey = depth_to_grey(d, max_range)
    valid = d > 0
    assert grey.dtype == np.uint8
    assert ((grey == 0) == ~valid).all()
    expected = np.clip(np.round(np.where(valid, d, 0) / max_range * 255), 1, 255)
    assert (np.abs(grey[valid].astype(int) - expected[valid]) <= 1).all()
    order = np.argsort(d[valid])
    assert (np.diff(grey[valid][order].astype(int)) >= 0).all()  # monotone in depth


def test_jet_is_red_near_blue_far_and_black_where_empty() -> None:
    d = np.array([[0.0, 0.5, 40.0, 80.0, 500.0, math.nan]], np.float32)
    jet = depth_to_jet(d, 80.0)
    assert jet.shape == (1, 6, 3)
    assert jet.dtype == np.uint8
    r, g, b = (jet[0, :, i].astype(int) for i in range(3))
    assert not jet[0, [0, 5]].any()
    assert r[1] > 100 and b[1] == 0  # near: red
    assert g[2] > 200  # middle of the scale: green
    assert b[3] > 100 and r[3] == 0 and b[4] == b[3]  # far and beyond: blue


def test_jet_is_opencvs_colour_map_of_the_grey_levels_at_every_pixel() -> None:
    """The colour view is coloured at its points only: each pixel is COLORMAP_JET of its grey
    level (near = 255 of the map), black where it has none, with and without dilation."""
    rng = np.random.default_rng(3)
    d = np.zeros((40, 60), np.float32)
    at = rng.choice(d.size, 300, replace=False)
    d.flat[at] = rng.uniform(0.2, 120.0, 300)
    d.flat[at[:5]] = math.nan
    for dilate_px in (0, 2):
        grey = depth_to_grey(d, 80.0, dilate_px=dilate_px)
        jet = depth_to_jet(d, 80.0, dilate_px=dilate_px)
        near_high = np.clip(256 - grey.astype(np.int64), 0, 255).astype(np.uint8)
        expected = cv2.applyColorMap(near_high, cv2.COLORMAP_JET)[..., ::-1].copy()
        expected[grey == 0] = 0
        np.testing.assert_array_equal(jet, expected)


def test_dilation_spreads_points_nearest_first_and_only_within_the_radius() -> None:
    d = np.zeros((9, 9), np.float32)
    d[4, 4], d[4, 6] = 10.0, 5.0
    out = dilate_nearest(d, 1)
    assert out[4, 5] == 5.0  # between the two points the nearer wins
    assert out[3, 3] == 10.0
    assert out[4, 6] == 5.0
    assert out[4, 4] == 10.0  # a point keeps its own depth unless a nearer one is adjacent
    assert not out[:, :3].any()
    assert not out[:2].any()
    assert not out[-1, -1] and not out[0, 0]  # no border artefacts
    assert dilate_nearest(d, 0) is d
    assert np.count_nonzero(depth_to_grey(d, 80.0, dilate_px=1)) == np.count_nonzero(out)


K_700_500 = np.array([[700.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])


@pytest.mark.parametrize(
    ("P", "want"),
    [
        (np.hstack([K_700_500, np.zeros((3, 1))]), (700.0, 500.0)),
        # a rectified P's own focal lengths, not K's (KITTI's P differs from its K)
        (np.array([[720.0, 0, 320, -380], [0, 710.0, 240, 0], [0, 0, 1, 0]]), (720.0, 710.0)),
        # P left empty (foxglove.CameraCalibration may): the projection is [K | 0], so K's
        (np.zeros((3, 4)), (700.0, 500.0)),
    ],
    ids=["K|0", "P", "no-P"],
)
def test_focal_lengths_are_those_of_the_projection_fx_across_fy_down(
    P: np.ndarray, want: tuple[float, float]
) -> None:
    assert focal_lengths(CameraCalibration("cam", 640, 480, K_700_500, P)) == want


def test_depth_in_box_reads_the_pixels_whose_centres_lie_in_the_central_part() -> None:
    depth = np.zeros((60, 40), np.float32)
    depth[30, [14, 15, 24, 25]] = [1.0, 2.0, 3.0, 4.0]  # box x 10..30 -> centre half 15..25
    depth[[24, 25, 34, 35], 20] = [5.0, 6.0, 7.0, 8.0]  # box y 20..40 -> centre half 25..35
    box = [10.0, 20.0, 30.0, 40.0]
    assert sorted(depth_in_box(depth, box).tolist()) == [2.0, 3.0, 6.0, 7.0]
    assert median_depth_in_box(depth, box) == pytest.approx(4.5)
    assert sorted(depth_in_box(depth, box, 1.0).tolist()) == [1, 2, 3, 4, 5, 6, 7, 8]
    assert median_depth_in_box(depth, [-50.0, -50.0, -10.0, -10.0]) == 0.0  # off the image


# -- real scanners (../shared/data) --------------------------------------------------------


def test_nuscenes_hdl32e_preset_gives_each_ring_its_row() -> None:
    folder = shared_data("nuscenes-demo")
    raw = np.fromfile(next(folder.glob("*LIDAR_TOP*.pcd.bin")), np.float32).reshape(-1, 5)
    points, ring = raw[:, :3], raw[:, 4].astype(int)
    assert detect_beams(points) == 32
    cfg = RangeImageConfig.hdl32e()
    far = np.linalg.norm(points, axis=1) >= 10.0
    elevation = np.degrees(np.arctan2(points[:, 2], np.hypot(points[:, 0], points[:, 1])))
    row = np.floor(
        (cfg.elevation_max_deg - elevation)
        / (cfg.elevation_max_deg - cfg.elevation_min_deg)
        * cfg.rows
    )
    assert (row[far] == 31 - ring[far]).all()  # ring 0 is the bottom beam
    fitted = RangeImageConfig.for_points(points)
    assert (fitted.rows, fitted.cols) == (32, 1024)
    assert fitted.elevation_min_deg == pytest.approx(cfg.elevation_min_deg, abs=0.3)
    assert fitted.elevation_max_deg == pytest.approx(cfg.elevation_max_deg, abs=0.3)
    image = range_image(points, cfg)
    assert np.count_nonzero(image) > 0.7 * np.count_nonzero(far)


def test_kitti_hdl64e_preset_keeps_more_points_than_the_datasheet_span() -> None:
    scans = sorted(shared_data("kitti-object", "training", "velodyne").glob("*.bin"))
    datasheet = RangeImageConfig(rows=64, cols=2048, elevation_min_deg=-24.9, elevation_max_deg=2.0)
    for path in scans:
        points = np.fromfile(path, np.float32).reshape(-1, 4)[:, :3]
        assert detect_beams(points) == 64
        kept = np.count_nonzero(range_image(points, RangeImageConfig.hdl64e())) / len(points)
        assert kept > 0.78
        assert kept > np.count_nonzero(range_image(points, datasheet)) / len(points)


NUSCENES_PEDESTRIAN = 7
MIN_BOX_PIXELS = 5


def test_nuscenes_six_cameras_projected_from_their_calibration() -> None:
    folder = shared_data("nuscenes-demo")
    info = json.loads(next(folder.glob("*.info.json")).read_text())["data_list"][0]
    raw = np.fromfile(folder / info["lidar_points"]["lidar_path"], np.float32).reshape(-1, 5)
    errors = []
    for name, camera in info["images"].items():
        height, width = cv2.imread(str(folder / camera["img_path"])).shape[:2]
        K = np.array(camera["cam2img"])
        calib = CameraCalibration(name, width, height, K, np.zeros((3, 4)))  # P = [K | 0]
        depth = project_to_camera(raw[:, :3], np.array(camera["lidar2cam"]), calib)
        hits = depth[depth > 0]
        assert hits.size > 2500, name  # 3.1k-4.8k of the 34.7k points land in each camera
        assert 5.0 < float(np.median(hits)) < 30.0, name
        assert hits.max() < 105.0, name  # LIDAR_TOP's farthest return is 102.9 m
        for box in info["cam_instances"][name]:
            if box["bbox_label"] != NUSCENES_PEDESTRIAN:
                continue
            if depth_in_box(depth, box["bbox"]).size >= MIN_BOX_PIXELS:
                errors.append(abs(median_depth_in_box(depth, box["bbox"]) - box["depth"]))
    # 9 pedestrians have >= 5 depth pixels in their central half: 6 of them within 1 m of
    # their 3D centre's depth; the others are behind a truck or seen past (nuScenes keeps
    # occluded boxes), so most, not all.
    assert len(errors) >= 8
    assert np.mean(np.array(errors) < 1.0) >= 2 / 3
    assert np.median(errors) < 0.5
