"""Optical-flow box velocities (mcaptools.track.flow) as a specification.

Synthetic frames are a blurred random texture and its copy moved by a known sub-pixel
(dx, dy) with `cv2.warpAffine`; the expected velocity is that shift over dt, never a
number read off the code under test.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mcaptools.track.flow import BoxFlow, FlowConfig

from .conftest import shared_data

SHAPE = (300, 400)
TOLERANCE_PX = 0.2  # per frame, as the issue asks
BOXES = np.array([[40.0, 40.0, 140.0, 200.0], [220.0, 60.0, 330.0, 160.0]])


def texture(seed: int, shape: tuple[int, int] = SHAPE) -> np.ndarray:
    """(H, W) uint8 random texture blurred to a 1.5 px scale, stretched to 0..255."""
    rng = np.random.default_rng(seed)
    blurred = cv2.GaussianBlur(rng.random(shape).astype(np.float32), (0, 0), 1.5)
    return cv2.normalize(blurred, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)


def shifted(image: np.ndarray, dx: float, dy: float) -> np.ndarray:
    """`image` moved by (dx, dy) pixels (content at x goes to x + dx)."""
    move = np.float32([[1, 0, dx], [0, 1, dy]])
    h, w = image.shape[:2]
    return cv2.warpAffine(
        image, move, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT
    )


@settings(max_examples=25, deadline=None)
@given(
    dx=st.floats(-8.0, 8.0),
    dy=st.floats(-8.0, 8.0),
    seed=st.integers(0, 3),
    dt_s=st.sampled_from([0.05, 0.1, 1 / 12]),
)
def test_a_shifted_texture_gives_its_shift_over_dt(
    dx: float, dy: float, seed: int, dt_s: float
) -> None:
    prev = texture(seed)
    velocity, valid = BoxFlow().velocities(prev, shifted(prev, dx, dy), BOXES, dt_s)
    assert valid.all()
    np.testing.assert_allclose(velocity * dt_s, [[dx, dy]] * len(BOXES), atol=TOLERANCE_PX)


def test_rgb_and_grey_frames_give_the_same_velocity() -> None:
    grey = texture(1)
    rgb = np.repeat(grey[:, :, None], 3, axis=2)
    flow = BoxFlow()
    v_grey, _ = flow.velocities(grey, shifted(grey, 2.5, -1.0), BOXES, 0.1)
    v_rgb, _ = BoxFlow().velocities(rgb, shifted(rgb, 2.5, -1.0), BOXES, 0.1)
    np.testing.assert_allclose(v_rgb, v_grey, atol=1e-6)


def test_velocity_scales_with_one_over_dt() -> None:
    prev = texture(2)
    cur = shifted(prev, 3.0, 1.5)
    v10, _ = BoxFlow().velocities(prev, cur, BOXES, 0.1)
    v20, _ = BoxFlow().velocities(prev, cur, BOXES, 0.05)
    np.testing.assert_allclose(v20, 2 * v10, rtol=1e-9)
    np.testing.assert_allclose(v10, [[30.0, 15.0]] * 2, atol=TOLERANCE_PX / 0.1)


@pytest.mark.parametrize("dt_s", [0.0, -0.1, float("nan"), float("inf")])
def test_a_bad_dt_is_refused(dt_s: float) -> None:
    prev = texture(0)
    with pytest.raises(ValueError, match="dt_s"):
        BoxFlow().velocities(prev, prev, BOXES, dt_s)


@pytest.mark.parametrize("noise_sigma", [0.0, 2.0])
def test_a_box_on_a_flat_region_has_no_velocity(noise_sigma: float) -> None:
    """A grey patch (with sensor-like noise or without) has no corners LK can follow: its
    box is invalid while a box on the texture beside it still gets the shift."""
    rng = np.random.default_rng(7)
    prev = texture(3)
    prev[80:220, 180:340] = 128
    cur = shifted(prev, 2.0, 1.0)

    def noisy(image: np.ndarray) -> np.ndarray:
        noise = rng.normal(0.0, noise_sigma, image.shape) if noise_sigma else 0.0
        return np.clip(image + noise, 0, 255).astype(np.uint8)

    boxes = np.array([[200.0, 100.0, 320.0, 200.0], [20.0, 40.0, 140.0, 200.0]])
    velocity, valid = BoxFlow().velocities(noisy(prev), noisy(cur), boxes, 1.0)
    assert valid.tolist() == [False, True]
    np.testing.assert_array_equal(velocity[0], [0.0, 0.0])
    np.testing.assert_allclose(velocity[1], [2.0, 1.0], atol=TOLERANCE_PX)


@pytest.mark.parametrize("seed", range(5))
def test_a_changed_region_is_rejected(seed: int) -> None:
    """Where the box's content is replaced (an occluder, a different texture) no point
    is tracked both ways; a box half over it keeps the true shift from its other half."""
    prev = texture(0)
    cur = shifted(prev, 2.0, 1.0)
    cur[100:200, 150:250] = texture(100 + seed)[100:200, 150:250]
    boxes = np.array([[160.0, 110.0, 240.0, 190.0], [190.0, 110.0, 310.0, 190.0]])
    moved = BoxFlow().displacements(prev, cur, boxes)
    assert moved.good_points[0] == 0
    assert not moved.valid[0]
    assert moved.valid[1]
    np.testing.assert_allclose(moved.displacement_px[1], [2.0, 1.0], atol=TOLERANCE_PX)


def test_the_forward_backward_threshold_is_what_rejects_a_one_way_match() -> None:
    """A box whose content is flipped in `cur`: every point fails with the default
    threshold; with an absurd threshold and residual gate some would pass -- so the check
    is what rejects them, not a lack of corners."""
    prev = texture(4)
    cur = prev.copy()
    cur[100:200, 150:250] = np.fliplr(prev[100:200, 150:250])
    box = np.array([[160.0, 110.0, 240.0, 190.0]])
    strict = BoxFlow().displacements(prev, cur, box)
    lax = BoxFlow(FlowConfig(max_fb_error_px=1e6, max_residual=1e6)).displacements(prev, cur, box)
    assert strict.good_points[0] < FlowConfig().min_good_points
    assert lax.good_points[0] > strict.good_points[0]


def test_boxes_partly_or_wholly_outside_the_image() -> None:
    prev = texture(5)
    cur = shifted(prev, -1.5, 2.0)
    boxes = np.array(
        [[-60.0, -40.0, 80.0, 120.0], [500.0, 10.0, 600.0, 100.0], [300.0, 200.0, 300.0, 260.0]]
    )
    velocity, valid = BoxFlow().velocities(prev, cur, boxes, 1.0)
    assert valid.tolist() == [True, False, False]
    np.testing.assert_allclose(velocity[0], [-1.5, 2.0], atol=TOLERANCE_PX)


def test_no_boxes() -> None:
    prev = texture(0)
    velocity, valid = BoxFlow().velocities(prev, prev, np.zeros((0, 4)), 0.1)
    assert velocity.shape == (0, 2)
    assert valid.shape == (0,)


def test_the_previous_frame_is_reused_across_calls() -> None:
    """Calling with frames a->b then b->c (the same array object b) gives what a fresh
    BoxFlow gives for b->c."""
    a = texture(6)
    b = shifted(a, 1.0, 0.0)
    c = shifted(b, 0.0, 2.0)
    flow = BoxFlow()
    flow.velocities(a, b, BOXES, 0.1)
    again, _ = flow.velocities(b, c, BOXES, 0.1)
    fresh, _ = BoxFlow().velocities(b, c, BOXES, 0.1)
    np.testing.assert_array_equal(again, fresh)
    np.testing.assert_allclose(again * 0.1, [[0.0, 2.0]] * 2, atol=TOLERANCE_PX)


def test_frames_of_different_sizes_are_refused() -> None:
    with pytest.raises(ValueError, match="differ in size"):
        BoxFlow().velocities(texture(0), texture(0, (200, 400)), BOXES, 0.1)


# -- real frames -----------------------------------------------------------------------

KITTI_DT_S = 0.1  # KITTI raw is synced at 10 Hz
KITTI_CY = 172.854  # P_rect_02[1, 2] of calib_cam_to_cam.txt (2011_09_26)
STATIC_BOXES = np.array(
    [
        [0.0, 0.0, 120.0, 120.0],  # tree, top left
        [20.0, 0.0, 80.0, 40.0],  # tree top, top left corner
        [150.0, 100.0, 230.0, 160.0],  # trees behind the bridge's left end
        [60.0, 130.0, 115.0, 200.0],  # the bridge's left pier
        [440.0, 20.0, 500.0, 60.0],  # street lamp head and the bridge's railing
        [500.0, 80.0, 640.0, 150.0],  # trees under the bridge, near the centre
        [470.0, 280.0, 520.0, 320.0],  # a dashed lane marking on the road
    ]
)
AGREEMENT_PX = 0.5  # per frame, LK against dense Farneback flow
HORIZON_MARGIN_PX = 60  # the vertical-sign test skips boxes nearer the horizon than this


def test_kitti_static_background_moves_with_the_ego_motion() -> None:
    """KITTI raw 2011_09_26 frames 0 -> 1 (the car drives forward in slow traffic).

    What is asserted, and why:
    1. Every box on static background (trees, the bridge pier, a lamp, a lane marking,
       picked by eye) has a velocity: they are textured and do not change.
    2. Each velocity agrees within 0.5 px/frame with an independent estimate, the median
       of OpenCV's dense Farneback flow over the same box: both then measure the image
       motion there, not an artefact of sparse features.
    3. Forward ego motion expands the image away from the horizon: a static point above
       it moves up (dy < 0), one below it down (dy > 0), with |dy| growing as the point
       nears (dy = y_bar * t_z / Z). Yaw shifts dx by a near-constant amount (the scene
       moves left here even right of the centre), so dx carries no such sign test; the
       vertical sign is tested on the boxes at least 60 px from the horizon (the
       principal point's row), and the near lane marking must move more than the far
       trees above.
    """
    folder = shared_data("kitti-raw-2011_09_26", "image_02", "data")
    frames = [
        cv2.cvtColor(cv2.imread(str(folder / f"{i:010d}.png")), cv2.COLOR_BGR2RGB) for i in (0, 1)
    ]
    velocity, valid = BoxFlow().velocities(frames[0], frames[1], STATIC_BOXES, KITTI_DT_S)
    assert valid.all()
    per_frame = velocity * KITTI_DT_S

    grey = [cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in frames]
    dense = cv2.calcOpticalFlowFarneback(grey[0], grey[1], None, 0.5, 5, 15, 5, 7, 1.5, 0)
    for box, moved in zip(STATIC_BOXES.astype(int), per_frame, strict=True):
        reference = np.median(dense[box[1] : box[3], box[0] : box[2]].reshape(-1, 2), axis=0)
        np.testing.assert_allclose(moved, reference, atol=AGREEMENT_PX, err_msg=str(box))

    offset = (STATIC_BOXES[:, 1] + STATIC_BOXES[:, 3]) / 2 - KITTI_CY
    far_from_horizon = np.abs(offset) >= HORIZON_MARGIN_PX
    assert far_from_horizon.sum() >= 4
    np.testing.assert_array_equal(
        np.sign(per_frame[far_from_horizon, 1]), np.sign(offset[far_from_horizon])
    )
    lane, trees = per_frame[-1], per_frame[0]
    assert abs(lane[1]) > abs(trees[1])


def test_frames_further_apart_than_max_gap_s_are_not_compared() -> None:
    """At 10 Hz a camera's tracks get the flow between its frames; at 2 Hz (nuScenes
    keyframes, beyond `max_gap_s`) none is measured: a pedestrian moves past what the
    pyramid follows."""
    from mcaptools.fuse import FrameDetections
    from mcaptools.track.camera import CameraTracking
    from mcaptools.track.tracker import TrackerConfig
    from mcaptools.types import Boxes, BoxSource, CameraFrame

    image = np.zeros((120, 160, 3), np.uint8)
    found = FrameDetections(
        rgb=Boxes.create([[40.0, 20, 80, 100]], score=[0.9], source=[BoxSource.RGB]),
        depth=Boxes.empty(),
        fused=Boxes.empty(),
    )
    for gap_ns, compared in ((100_000_000, True), (500_000_000, False)):
        tracking = CameraTracking(TrackerConfig(), FlowConfig())
        calls: list[float] = []

        def velocities(
            prev: np.ndarray,
            cur: np.ndarray,
            boxes: np.ndarray,
            dt_s: float,
            calls: list[float] = calls,
        ) -> tuple[np.ndarray, np.ndarray]:
            calls.append(dt_s)
            return np.zeros((len(boxes), 2)), np.ones(len(boxes), bool)

        tracking.flow.velocities = velocities  # type: ignore[method-assign]
        for stamp in (0, gap_ns):
            tracking.track(CameraFrame("/cam", "cam", stamp, stamp, image), found)
        assert (calls == [gap_ns / 1e9]) == compared, (gap_ns, calls)
