"""LiDAR-only tracks: the 3D evidence that stands in for the camera."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mcaptools.errors import UsageError
from mcaptools.track.camera import LidarEvidence, LidarOnlyConfig, box_height_m
from mcaptools.track.position3d import VelocityConfig
from mcaptools.types import CameraCalibration

FRAME_NS = 100_000_000  # 10 Hz


def feed(
    heights: list[float],
    speed_mps: float,
    config: LidarOnlyConfig | None = None,
    frame_ns: int = FRAME_NS,
) -> list[bool]:
    """A thing moving along x at `speed_mps` (over the ground), one height per frame."""
    evidence = LidarEvidence(config or LidarOnlyConfig(), VelocityConfig())
    seconds = frame_ns / 1e9
    return [
        evidence.add(k * frame_ns, np.array([10.0 + speed_mps * k * seconds, 2.0, 0.9]), h)
        for k, h in enumerate(heights)
    ]


def test_a_walking_person_passes_after_min_frames() -> None:
    assert feed([1.70, 1.74, 1.68, 1.71, 1.72], 1.4) == [False, False, True, True, True]


def test_the_checks_span_a_time_not_a_count_of_frames() -> None:
    """At 2 Hz (nuScenes keyframes) two frames span half a second: a walking person passes
    at the second, where at 10 Hz he needs the third (the same 0.15 s or more)."""
    assert feed([1.70, 1.74, 1.68], 1.4, frame_ns=FRAME_NS * 5) == [False, True, True]
    at_20_hz = feed([1.70, 1.74, 1.68, 1.71, 1.72], 1.4, frame_ns=FRAME_NS // 2)
    assert at_20_hz[:3] == [False, False, False] and at_20_hz[-1]  # 0.2 s: past 0.15 s


def test_at_2_hz_a_car_or_a_growing_fragment_still_fails() -> None:
    slow = FRAME_NS * 5
    assert not any(feed([1.7] * 4, 8.0, frame_ns=slow))
    assert not any(feed([1.2, 1.9, 1.3, 2.0], 1.0, frame_ns=slow))


def test_a_standing_person_passes_too() -> None:
    assert feed([1.60] * 4, 0.0)[-1]


@pytest.mark.parametrize(
    ("heights", "speed", "why"),
    [
        ([1.7] * 6, 8.0, "a car's speed"),
        ([1.7] * 6, 3.5, "faster than a person runs for long"),
        ([2.6] * 6, 1.0, "too tall"),
        ([0.7] * 6, 1.0, "too short"),
        ([1.2, 1.9, 1.3, 2.0, 1.2, 1.9], 1.0, "grows and shrinks"),
    ],
)
def test_what_is_not_a_person_never_passes(heights: list[float], speed: float, why: str) -> None:
    assert not any(feed(heights, speed)), why


def test_a_height_out_of_range_resets_only_while_it_is_in_the_window() -> None:
    # one bad frame, then min_frames good ones: passes again
    assert feed([2.8, 1.7, 1.7, 1.7], 1.0) == [False, False, False, True]


@pytest.mark.parametrize(
    ("fx", "fy", "P_empty", "height_m"),
    [
        (500.0, 500.0, False, 1.7),
        # non-square pixels: 85 rows at 10 m are 1.7 m by fy (0.85 m by fx)
        (1000.0, 500.0, False, 1.7),
        (500.0, 1000.0, False, 0.85),
        # P left empty: the projection is [K | 0], and so is its fy
        (1000.0, 500.0, True, 1.7),
    ],
)
def test_a_box_is_as_tall_as_its_rows_times_its_range_over_fy(
    fx: float, fy: float, P_empty: bool, height_m: float
) -> None:
    K = np.array([[fx, 0, 320], [0, fy, 240], [0, 0, 1]])
    P = np.zeros((3, 4)) if P_empty else np.hstack([K, np.zeros((3, 1))])
    box = np.array([300.0, 100.0, 340.0, 185.0])  # 85 rows
    assert box_height_m(box, 10.0, CameraCalibration("cam", 640, 480, K, P)) == pytest.approx(
        height_m
    )


def test_config_is_checked() -> None:
    with pytest.raises(UsageError, match="min_frames must be >= 1"):
        LidarOnlyConfig(min_frames=0)
    with pytest.raises(UsageError, match="min_span_s must be >= 0"):
        LidarOnlyConfig(min_span_s=-0.1)


def test_on_the_night_sample_the_lidar_reports_pedestrians_the_camera_cannot_see(
    tmp_path: Path,
) -> None:
    """The default pipeline (guided detection with the bundled detector) on the committed
    night sample, with LiDAR-only tracks and without: the tracks it adds are DEPTH tracks, and
    some of them lie on a pedestrian of the truth channel."""
    from mcaptools.boxes import iou_matrix
    from mcaptools.detect import DetectorConfig
    from mcaptools.detect.loader import load_detector
    from mcaptools.eval.truth import read_boxes
    from mcaptools.pipeline import PipelineConfig, annotate_log
    from mcaptools.types import BoxSource

    log = Path(__file__).resolve().parents[1] / "sample_logs" / "night_ros2.mcap"
    detector = load_detector("ssdlite", DetectorConfig(device="cpu"))
    suffixes = ("/pedestrians/truth", "/pedestrians/tracks")
    runs = {}
    for name, lidar_only in (("on", LidarOnlyConfig()), ("off", LidarOnlyConfig(enabled=False))):
        out = tmp_path / f"{name}.mcap"
        annotate_log(log, out, PipelineConfig(lidar_only=lidar_only), detector=detector)
        runs[name] = read_boxes(out, suffixes).channels
    ((camera, truth),) = runs["on"]["/pedestrians/truth"].items()
    on, off = runs["on"]["/pedestrians/tracks"][camera], runs["off"]["/pedestrians/tracks"][camera]
    added = sum(len(on[t]) for t in on) - sum(len(off.get(t, ())) for t in on)
    assert added > 0
    on_people = 0
    for stamp, boxes in on.items():
        known = {int(i) for i in off.get(stamp, ()).track_id} if stamp in off else set()
        extra = boxes.take(np.array([int(i) not in known for i in boxes.track_id], bool))
        assert set(extra.source.tolist()) <= {BoxSource.DEPTH, BoxSource.PREDICTED}
        if len(extra) and len(truth[stamp]):
            on_people += int((iou_matrix(extra.xyxy, truth[stamp].xyxy).max(axis=1) >= 0.5).sum())
    assert on_people > 0


def test_the_ground_takes_a_box_back_to_where_its_lidar_point_stands_in_the_world() -> None:
    """A LiDAR point projected into the camera (the depth image's projection, a rotated
    camera off the LiDAR) and a box centred on its pixel at its z-depth: the box's spot is
    the point, in the world the vehicle's pose puts it in; a box without a range has none."""
    from mcaptools.depth import projection_matrix
    from mcaptools.track.camera import CameraTracking

    K = np.array([[1266.0, 0, 816], [0, 1266, 491], [0, 0, 1]])
    calib = CameraCalibration("cam", 1600, 900, K, np.hstack([K, np.zeros((3, 1))]))
    lidar_to_camera = np.eye(4)
    lidar_to_camera[:3, :3] = [[0, -1, 0], [0, 0, -1], [1, 0, 0]]  # x forward -> z
    lidar_to_camera[:3, 3] = [0.1, 0.3, -0.5]
    turn = np.deg2rad(30)
    world_from_lidar = np.eye(4)
    world_from_lidar[:3, :3] = [
        [np.cos(turn), -np.sin(turn), 0],
        [np.sin(turn), np.cos(turn), 0],
        [0, 0, 1],
    ]
    world_from_lidar[:3, 3] = [400.0, 1100.0, 0.5]
    point = np.array([14.0, 3.0, -0.6])
    u, v, w = projection_matrix(lidar_to_camera, calib) @ np.append(point, 1.0)
    u, v = u / w, v / w
    ground = CameraTracking.ground(lidar_to_camera, calib, world_from_lidar)
    boxes = np.array([[u - 20, v - 60, u + 20, v + 60], [0, 0, 10, 10]])
    spot, none = ground(boxes, np.array([w, 0.0]))
    assert spot is not None and none is None
    expected = world_from_lidar[:3, :3] @ point + world_from_lidar[:3, 3]
    np.testing.assert_allclose(spot.world_m, expected, atol=1e-6)  # a micrometre: no last bit
    assert spot.range_m == w
