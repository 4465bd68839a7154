"""The one-call stacking of RGB and depth (split at the offset), and naive fusion.

The detector here is a test double (tests/support/doubles.py) that "sees" bright blobs.
"""

from __future__ import annotations

import numpy as np
import pytest

from mcaptools.detect.tiling import TileConfig
from mcaptools.fuse import FusionConfig, detect_both, naive_fusion, split_at_offset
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
