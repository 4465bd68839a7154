"""The one-call stacking of RGB and depth (split at the offset), naive fusion, and the
LiDAR's measure of the camera's boxes.

The detector here is a test double (tests/support/doubles.py) that "sees" bright blobs.
"""

from __future__ import annotations

import numpy as np
import pytest

from mcaptools.detect.guided import GuidedConfig
from mcaptools.detect.tiling import TileConfig
from mcaptools.fuse import (
    FusionConfig,
    detect_both,
    detect_guided,
    lidar_sized,
    naive_fusion,
    split_at_offset,
)
from mcaptools.types import Boxes, BoxSource
from tests.support.doubles import BlobDetector


def test_split_at_offset_moves_depth_boxes_up() -> None:
    boxes = Boxes.create([[10, 20, 30, 60], [10, 120, 30, 160], [0, 90, 5, 130]])
    rgb, dep = split_at_offset(boxes, offset=100, height=100)
    assert rgb.xyxy.tolist() == [[10, 20, 30, 60]]
    assert dep.xyxy.tolist() == [[10, 20, 30, 60], [0, 0, 5, 30]]


@pytest.mark.parametrize("stack", ["vertical", "batch"])
@pytest.mark.parametrize("tile_px", [None, 0])
def test_a_box_drawn_in_the_depth_image_comes_back_in_camera_pixels(
    stack: str, tile_px: int | None
) -> None:
    h, w = 375, 1242
    rgb = np.zeros((h, w, 3), np.uint8)
    rgb[100:200, 600:650] = 255  # a pedestrian the camera sees
    x_s = np.zeros((h, w), np.float32)
    x_s[150:300, 200:240] = 1.0  # a near object only the LiDAR sees (jet: red, bright)
    config = FusionConfig(
        stack=stack,
        depth_view="jet",
        depth_dilate_px=0,  # type: ignore[arg-type]
        tile=TileConfig(tile_px=tile_px),
    )
    det = BlobDetector()
    rgb_boxes, depth_boxes = detect_both(det, rgb, x_s, config)
    assert len(det.calls) == 1, "one detector call for both sensors"
    assert rgb_boxes.xyxy.tolist() == [[600, 100, 650, 200]]
    assert depth_boxes.xyxy.tolist() == [[200, 150, 240, 300]]
    assert set(rgb_boxes.source) == {BoxSource.RGB}
    assert set(depth_boxes.source) == {BoxSource.DEPTH}
    if stack == "vertical":
        assert det.calls[0][0] == (2 * h, w), "x = [x_r; x_s] stacked vertically"


def test_naive_fusion_unites_and_marks_agreement() -> None:
    rgb = Boxes.create([[0, 0, 10, 20], [50, 0, 60, 20]], [0.9, 0.8], source=[1, 1])
    dep = Boxes.create([[1, 0, 11, 20], [100, 0, 110, 20]], [0.7, 0.6], source=[2, 2])
    fused = naive_fusion(rgb, dep, 0.5)
    assert fused.xyxy.tolist() == [[0, 0, 10, 20], [50, 0, 60, 20], [100, 0, 110, 20]]
    assert fused.source.tolist() == [BoxSource.FUSED, BoxSource.RGB, BoxSource.DEPTH]


FOCAL_PX = 700.0
SQUARE = (FOCAL_PX, FOCAL_PX)


def car_and_pedestrian() -> tuple[np.ndarray, np.ndarray]:
    """A 375 x 1242 frame: a car's side 400 px wide at 4 m (2.3 m), and a pedestrian 40 px
    wide at 10 m (0.57 m) with the wall behind him, at 30 m, seen between his legs."""
    rgb = np.zeros((375, 1242, 3), np.uint8)
    x_s = np.zeros((375, 1242), np.float32)
    rgb[170:375, 0:400] = 200
    x_s[180:370:4, 0:400:4] = 4.0
    rgb[100:200, 600:640] = 200
    x_s[100:200:4, 600:640:4] = 10.0
    x_s[148:200:4, 612:628:4] = 30.0  # between the legs
    return rgb, x_s


def test_a_camera_box_too_wide_for_a_person_at_its_range_is_dropped() -> None:
    _, x_s = car_and_pedestrian()
    boxes = Boxes.create([[0, 170, 400, 375], [600, 100, 640, 200]], [0.9, 0.9])
    kept = lidar_sized(boxes, x_s, SQUARE, FusionConfig())
    assert kept.xyxy.tolist() == [[600, 100, 640, 200]]
    # measured at the wall behind him, he would be 1.7 m wide
    assert FusionConfig().max_width_m < 40 * 30.0 / FOCAL_PX
    for off in (FusionConfig(max_width_m=0), FusionConfig(max_width_m=3.0)):
        assert len(lidar_sized(boxes, x_s, SQUARE, off)) == 2
    assert len(lidar_sized(boxes, None, SQUARE, FusionConfig())) == 2, "no LiDAR: kept"


def test_a_camera_box_too_tall_for_a_person_at_its_range_has_its_top_taken_down() -> None:
    _, x_s = car_and_pedestrian()
    # 100 px at 10 m is 1.43 m; 200 px (the box's top far over his head), 2.86 m
    boxes = Boxes.create([[600, 100, 640, 200], [600, 0, 640, 200]], [0.9, 0.8])
    got = lidar_sized(boxes, x_s, SQUARE, FusionConfig())
    assert got.xyxy[0].tolist() == [600, 100, 640, 200]
    top = 200 - FusionConfig().max_height_m * FOCAL_PX / 10.0
    np.testing.assert_allclose(got.xyxy[1], [600, top, 640, 200])
    assert got.score.tolist() == [0.9, 0.8]
    off = lidar_sized(boxes, x_s, SQUARE, FusionConfig(max_height_m=0))
    assert off.xyxy.tolist() == boxes.xyxy.tolist()


FX, FY = 700.0, 500.0
"""A camera whose pixels are not square: at 10 m a metre is 70 px across the image, 50 down."""


@pytest.mark.parametrize(
    ("box", "kept"),
    [
        # 90 px wide at 10 m: 1.29 m by fx, kept (by fy it would be 1.8 m)
        ([600, 100, 690, 200], [600, 100, 690, 200]),
        # 110 px wide: 1.57 m by fx, wider than max_width_m 1.5: dropped
        ([600, 100, 710, 200], None),
        # 150 px tall: 3 m by fy, its top taken down to max_height_m 2.4 m = 120 px above
        # its bottom (by fx 2.4 m would be 168 px, and the box kept as it is)
        ([600, 50, 640, 200], [600, 80, 640, 200]),
        # 110 px tall: 2.2 m by fy, kept
        ([600, 90, 640, 200], [600, 90, 640, 200]),
    ],
)
def test_widths_are_measured_with_fx_and_heights_with_fy(
    box: list[float], kept: list[float] | None
) -> None:
    x_s = np.zeros((375, 1242), np.float32)
    x_s[0:375:4, 500:800:4] = 10.0  # a wall 10 m away behind every box
    got = lidar_sized(Boxes.create([box], [0.9]), x_s, (FX, FY), FusionConfig())
    assert got.xyxy.tolist() == ([] if kept is None else [kept])


def test_a_camera_box_with_too_few_returns_is_not_measured() -> None:
    boxes = Boxes.create([[0, 170, 400, 375]], [0.9])
    sparse = np.zeros((375, 1242), np.float32)
    sparse[272, 100:300:25] = 4.0  # 8 returns in its central half
    assert len(lidar_sized(boxes, sparse, SQUARE, FusionConfig())) == 1
    assert len(lidar_sized(boxes, sparse, SQUARE, FusionConfig(size_min_returns=8))) == 0


def test_guided_detection_neither_keeps_nor_is_confirmed_by_a_box_too_wide() -> None:
    rgb, x_s = car_and_pedestrian()
    car_proposal = Boxes.create([[100, 175, 340, 375]], [0.95], range_m=[4.0])
    config, guided = FusionConfig(tile=TileConfig(tile_px=0)), GuidedConfig(tiles="all")
    judged = detect_guided(BlobDetector(), rgb, car_proposal, config, guided, x_s, SQUARE)
    assert judged.rgb.xyxy.tolist() == [[600, 100, 640, 200]]
    assert len(judged.pairs) == 0
    unmeasured = detect_guided(BlobDetector(), rgb, car_proposal, config, guided, x_s)
    assert len(unmeasured.rgb) == 2 and len(unmeasured.pairs) == 1


class _Big(BlobDetector):
    input_size = (640, 640)  # a model of your own's


def test_a_model_of_your_own_sees_the_whole_image_and_the_band_in_its_own_views() -> None:
    """tiles band: the frame's one call holds the band's canvases (the whole image heading
    the first) at the model's input size, not the image and its tiles; a near pedestrian and
    a small one come back at their pixels."""
    rgb = np.zeros((900, 1600, 3), np.uint8)
    near, small = (300, 200, 420, 800), (1000, 470, 1030, 540)
    for x0, y0, x1, y1 in (near, small):
        rgb[y0:y1, x0:x1] = 255
    detector = _Big()
    config, guided = FusionConfig(), GuidedConfig(tiles="band")
    judged = detect_guided(detector, rgb, Boxes.empty(), config, guided, band=(420, 600))
    (call,) = detector.calls
    assert 2 <= len(call) <= guided.band.canvases and set(call) == {(640, 640)}
    found = judged.rgb.xyxy
    for want in (near, small):
        assert np.abs(found - np.array(want)).max(axis=1).min() <= 4.0
    # without a band (no scan under the frame) the frame's tiles are shown instead
    plain = _Big()
    detect_guided(plain, rgb, Boxes.empty(), config, guided)
    (call,) = plain.calls
    assert call[0] == (900, 1600) and len(call) == 1 + len(config.tile.tiles_for(1600, 900))
