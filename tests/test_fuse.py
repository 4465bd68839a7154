"""Box geometry, tiling, the one-call stacking of RGB and depth, and naive fusion.

The detector here is a test double (tests/doubles.py) that "sees" bright blobs.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mcaptools.boxes import iou_matrix, nms
from mcaptools.detect.tiling import TileConfig, detect_tiled, tile_grid
from mcaptools.fuse import FusionConfig, detect_both, naive_fusion, split_at_offset
from mcaptools.types import Boxes, BoxSource
from tests.doubles import BlobDetector

box_st = st.tuples(st.floats(0, 100), st.floats(0, 100), st.floats(0, 50), st.floats(0, 50)).map(
    lambda t: (t[0], t[1], t[0] + t[2], t[1] + t[3])
)


@settings(max_examples=200, deadline=None)
@given(a=st.lists(box_st, max_size=6), b=st.lists(box_st, max_size=6))
def test_iou_is_symmetric_and_in_unit_interval(
    a: list[tuple[float, ...]], b: list[tuple[float, ...]]
) -> None:
    m = iou_matrix(np.array(a).reshape(-1, 4), np.array(b).reshape(-1, 4))
    assert m.shape == (len(a), len(b))
    assert np.all((m >= 0) & (m <= 1))
    np.testing.assert_allclose(
        m, iou_matrix(np.array(b).reshape(-1, 4), np.array(a).reshape(-1, 4)).T
    )


def test_iou_of_known_boxes() -> None:
    m = iou_matrix(
        np.array([[0, 0, 10, 10]]), np.array([[5, 0, 15, 10], [0, 0, 10, 10], [20, 20, 30, 30]])
    )
    np.testing.assert_allclose(m, [[50 / 150, 1.0, 0.0]])


@settings(max_examples=100, deadline=None)
@given(boxes=st.lists(box_st, min_size=1, max_size=12), thr=st.floats(0.1, 0.9))
def test_nms_keeps_no_overlapping_pair(boxes: list[tuple[float, ...]], thr: float) -> None:
    xyxy = np.array(boxes)
    scores = np.linspace(1, 0.1, len(boxes))
    keep = nms(xyxy, scores, thr)
    kept = iou_matrix(xyxy[keep], xyxy[keep])
    np.fill_diagonal(kept, 0)
    assert np.all(kept <= thr)
    assert keep[0] == 0, "the best box is always kept"


def test_tile_grid_covers_the_image_with_overlap() -> None:
    tiles = tile_grid(1242, 375, 375, 0.25)
    assert all(y0 == 0 and y1 == 375 and x1 - x0 == 375 for x0, y0, x1, y1 in tiles)
    assert tiles[0][0] == 0 and tiles[-1][2] == 1242
    for (_a0, _, a1, _), (b0, _, _, _) in itertools.pairwise(tiles):
        assert a1 - b0 >= 0.25 * 375 - 1
    assert TileConfig(tile_px=None).tiles_for(1242, 375) == []
    assert TileConfig().tiles_for(640, 480) == [], "auto tiles only wide images"
    assert len(TileConfig().tiles_for(1242, 375)) == len(tiles)


def test_tiled_detection_is_one_call_and_maps_boxes_back() -> None:
    image = np.zeros((375, 1242, 3), np.uint8)
    image[100:160, 1000:1020] = 255  # a small blob near the right edge
    image[50:300, 300:400] = 200  # a big one across a tile border
    det = BlobDetector()
    (boxes,) = detect_tiled(det, [image], TileConfig())
    assert len(det.calls) == 1 and len(det.calls[0]) == 1 + len(TileConfig().tiles_for(1242, 375))
    got = sorted(map(tuple, boxes.xyxy.tolist()))
    assert got == [(300, 50, 400, 300), (1000, 100, 1020, 160)]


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
