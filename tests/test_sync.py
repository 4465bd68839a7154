"""Camera <-> LiDAR pairing by stamp, and the transform tree."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mcaptools.errors import InputError
from mcaptools.io.sync import ScanMatcher, SyncConfig, SyncedPair, TransformTree
from mcaptools.types import CameraFrame, LidarScan, Transform

MS = 1_000_000


def cam(stamp_ns: int, log_ns: int | None = None) -> CameraFrame:
    return CameraFrame(
        "/cam",
        "cam",
        stamp_ns,
        stamp_ns if log_ns is None else log_ns,
        np.zeros((2, 2, 3), np.uint8),
    )


def scan(stamp_ns: int, log_ns: int | None = None) -> LidarScan:
    return LidarScan(
        "/lidar",
        "lidar",
        stamp_ns,
        stamp_ns if log_ns is None else log_ns,
        np.zeros((0, 3), np.float32),
    )


def run(events: list[CameraFrame | LidarScan], config: SyncConfig) -> list[SyncedPair]:
    """Feeds events in log-time order, as the reader does."""
    m = ScanMatcher(config)
    out: list[SyncedPair] = []
    for e in sorted(events, key=lambda e: e.log_time_ns):
        out += m.add_camera(e) if isinstance(e, CameraFrame) else m.add_scan(e)
    return out + m.finish()


def test_pairs_with_the_nearest_scan() -> None:
    pairs = run([scan(0), cam(40 * MS), scan(100 * MS), cam(90 * MS)], SyncConfig())
    by_cam = {p.camera.stamp_ns: p for p in pairs}
    assert by_cam[40 * MS].scan is not None and by_cam[40 * MS].scan.stamp_ns == 0
    assert by_cam[90 * MS].skew_ns == 10 * MS


def test_frame_without_close_scan_is_unpaired_not_dropped() -> None:
    pairs = run([scan(0), cam(200 * MS), scan(400 * MS)], SyncConfig(max_skew_ns=50 * MS))
    assert len(pairs) == 1 and pairs[0].scan is None and pairs[0].skew_ns is None


def test_late_camera_messages_still_pair() -> None:
    # the camera's log time lags its stamp by 300 ms (a slow driver)
    events: list[CameraFrame | LidarScan] = [scan(t * 100 * MS) for t in range(10)]
    events += [cam(t * 100 * MS + 5 * MS, t * 100 * MS + 300 * MS) for t in range(8)]
    pairs = run(events, SyncConfig())
    assert len(pairs) == 8
    assert all(p.skew_ns == -5 * MS for p in pairs)


def test_frame_resolves_once_the_stream_moves_on() -> None:
    m = ScanMatcher(SyncConfig(max_wait_ns=500 * MS))
    assert m.add_camera(cam(0)) == []
    assert m.pending_log_time_ns == 0
    assert m.advance(400 * MS) == []
    (pair,) = m.advance(600 * MS)
    assert pair.scan is None and m.pending_log_time_ns is None


@settings(max_examples=200, deadline=None)
@given(
    cams=st.lists(st.integers(0, 2_000), max_size=30),
    scans=st.lists(st.integers(0, 2_000), max_size=30, unique=True),
    skew=st.integers(0, 200),
    latency=st.integers(0, 150),
)
def test_sync_properties(cams: list[int], scans: list[int], skew: int, latency: int) -> None:
    """Never pairs further apart than the tolerance; always the nearest scan; each frame once."""
    config = SyncConfig(max_skew_ns=skew * MS, keep_scans=64)
    events: list[CameraFrame | LidarScan] = [cam(c * MS, (c + latency) * MS) for c in cams]
    events += [scan(s * MS) for s in sorted(scans)]
    pairs = run(events, config)
    assert sorted(p.camera.stamp_ns for p in pairs) == sorted(c * MS for c in cams)
    for p in pairs:
        nearest = min((abs(s * MS - p.camera.stamp_ns) for s in scans), default=None)
        if p.scan is None:
            assert nearest is None or nearest > config.max_skew_ns
        else:
            assert abs(p.scan.stamp_ns - p.camera.stamp_ns) <= config.max_skew_ns
            assert abs(p.scan.stamp_ns - p.camera.stamp_ns) == nearest


def tf(
    parent: str,
    child: str,
    xyz: tuple[float, float, float],
    quat: tuple[float, float, float, float] = (0, 0, 0, 1),
    static: bool = True,
) -> Transform:
    return Transform(parent, child, 0, np.array(xyz, float), np.array(quat, float), static)


def test_transform_chain_composes() -> None:
    tree = TransformTree(
        [
            tf("base_link", "lidar", (1.0, 0.0, 2.0)),
            # camera optical frame: z forward (= base x), x right (= base -y), y down (= base -z)
            tf("base_link", "camera", (1.5, 0.0, 1.5), (-0.5, 0.5, -0.5, 0.5)),
        ]
    )
    lidar_to_cam = tree.lookup("camera", "lidar")
    point_in_lidar = np.array([10.0, 1.0, -0.5, 1.0])  # 10 m ahead, 1 m left, 0.5 m down
    p = lidar_to_cam @ point_in_lidar
    # in base: (11, 1, 1.5); relative to the camera: 9.5 ahead, 1 left, 0 up
    np.testing.assert_allclose(p[:3], [-1.0, 0.0, 9.5], atol=1e-9)
    np.testing.assert_allclose(tree.lookup("lidar", "camera") @ lidar_to_cam, np.eye(4), atol=1e-12)


def test_a_chain_of_two_links_composes_in_order() -> None:
    """lidar -> mount (rolled 90 deg about x, 0.1 m left, 0.2 m up) -> base_link (mount yawed
    90 deg about z, 1 m ahead, 1.5 m up) -> camera: links that do not commute, so each side
    of the lookup must compose them child first. Values by hand (R_z(90) (x, y, z) =
    (-y, x, z), R_x(90) (x, y, z) = (x, -z, y))."""
    s = math.sqrt(0.5)
    tree = TransformTree(
        [
            tf("base_link", "mount", (1.0, 0.0, 1.5), (0, 0, s, s)),
            tf("mount", "lidar", (0.0, 0.1, 0.2), (s, 0, 0, s)),
            tf("base_link", "camera", (1.5, 0.0, 1.2), (-0.5, 0.5, -0.5, 0.5)),
        ]
    )
    point_in_lidar = np.array([0.5, -0.7, 9.1, 1.0])
    # in mount: (0.5, -9.1, -0.7) + (0, 0.1, 0.2) = (0.5, -9.0, -0.5); in base_link:
    # (9.0, 0.5, -0.5) + (1, 0, 1.5) = (10, 0.5, 1.0); from the camera (x right, y down,
    # z forward): (-0.5, 0.2, 8.5)
    np.testing.assert_allclose(tree.lookup("base_link", "lidar") @ point_in_lidar, [10, 0.5, 1, 1])
    in_camera = tree.lookup("camera", "lidar") @ point_in_lidar
    np.testing.assert_allclose(in_camera, [-0.5, 0.2, 8.5, 1.0], atol=1e-12)
    np.testing.assert_allclose(tree.lookup("lidar", "camera") @ in_camera, point_in_lidar)


def test_lookup_at_a_stamp_takes_the_nearest_odometry() -> None:
    tree = TransformTree([tf("base_link", "lidar", (0.0, 0.0, 2.0))])
    for k in range(3):  # the vehicle 1 m further along x at each of stamps 0, 100, 200 ns
        pose = tf("odom", "base_link", (float(k), 0.0, 0.0), static=False)
        tree.add(Transform("odom", "base_link", 100 * k, pose.translation, pose.rotation))
    assert tree.root_of("lidar") == "odom"
    at = {stamp: tree.lookup("odom", "lidar", stamp)[:3, 3] for stamp in (0, 90, 140, 10**6)}
    np.testing.assert_allclose(at[0], [0.0, 0.0, 2.0])
    np.testing.assert_allclose(at[90], [1.0, 0.0, 2.0])  # nearest: 100
    np.testing.assert_allclose(at[140], [1.0, 0.0, 2.0])
    np.testing.assert_allclose(at[10**6], [2.0, 0.0, 2.0])
    np.testing.assert_allclose(tree.lookup("odom", "lidar")[:3, 3], [2.0, 0.0, 2.0])  # latest
    # static edges are the same at any stamp
    np.testing.assert_allclose(tree.lookup("base_link", "lidar", 0)[:3, 3], [0.0, 0.0, 2.0])


def _driving_tree(poses: dict[int, tuple[float, float]]) -> TransformTree:
    """lidar and camera on a vehicle whose base_link is at `poses` {stamp_ns: (x, yaw deg)}
    of map at those stamps."""
    tree = TransformTree(
        [
            tf("base_link", "lidar", (0.5, 0.0, 1.8)),
            tf("base_link", "camera", (1.5, 0.0, 1.5), (-0.5, 0.5, -0.5, 0.5)),
        ]
    )
    for stamp, (x, yaw) in poses.items():
        half = math.radians(yaw) / 2
        quat = np.array([0.0, 0.0, math.sin(half), math.cos(half)])
        tree.add(Transform("map", "base_link", stamp, np.array([x, 0.0, 0.0]), quat))
    return tree


def test_a_scan_is_seen_from_where_the_camera_stood_at_its_own_stamp() -> None:
    """The vehicle drives 0.4 m and turns 2 deg between the LiDAR's stamp (0) and the
    camera's (40 ms): a point fixed in the map is where the camera then sees it."""
    tree = _driving_tree({0: (0.0, 0.0), 40_000_000: (0.4, 2.0)})
    point_in_lidar = np.array([9.5, 1.0, -0.8, 1.0])  # in map at t=0: (10, 1, 1)
    got = tree.lookup("camera", "lidar", 40_000_000, 0) @ point_in_lidar
    # in base_link at 40 ms: R_z(-2 deg) ((10, 1, 1) - (0.4, 0, 0)); then from the camera
    c, s = math.cos(math.radians(2.0)), math.sin(math.radians(2.0))
    bx, by, bz = c * 9.6 + s * 1.0, -s * 9.6 + c * 1.0, 1.0
    np.testing.assert_allclose(got[:3], [-by, -(bz - 1.5), bx - 1.5], atol=1e-9)
    # one stamp for both: the vehicle did not move between them
    still = tree.lookup("camera", "lidar", 40_000_000) @ point_in_lidar
    np.testing.assert_allclose(still[:3], [-1.0, 0.5, 8.5], atol=1e-9)


@pytest.mark.parametrize(
    ("poses", "why"),
    [
        ({0: (0.0, 0.0)}, "one pose for both stamps"),
        ({0: (0.0, 0.0), 300_000_000: (3.0, 0.0)}, "the camera's pose 260 ms from its stamp"),
    ],
)
def test_no_motion_is_applied_without_a_pose_near_each_stamp(
    poses: dict[int, tuple[float, float]], why: str
) -> None:
    tree = _driving_tree(poses)
    moving = tree.lookup("camera", "lidar", 40_000_000, 0)
    np.testing.assert_array_equal(moving, tree.lookup("camera", "lidar"), err_msg=why)


def test_missing_transform_lists_frames() -> None:
    tree = TransformTree([tf("base_link", "lidar", (0, 0, 0))])
    with pytest.raises(InputError, match="no transform from frame 'lidar' to frame 'cam'"):
        tree.lookup("cam", "lidar")


def test_dynamic_transform_does_not_override_static() -> None:
    tree = TransformTree([tf("base_link", "lidar", (1, 0, 0))])
    tree.add(tf("base_link", "lidar", (5, 0, 0), static=False))
    assert tree.lookup("base_link", "lidar")[0, 3] == 1.0
    tree.add(tf("base_link", "cam", (2, 0, 0), static=False))
    tree.add(tf("base_link", "cam", (3, 0, 0), static=False))
    assert tree.lookup("base_link", "cam")[0, 3] == 3.0
