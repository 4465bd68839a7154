"""Tiles of wide images (mcaptools/detect/tiling.py): the grid, and one batched call whose boxes
come back in image pixels. The detector is a test double (tests/support/doubles.py)."""

from __future__ import annotations

import itertools

import numpy as np

from mcaptools.detect.tiling import TileConfig, detect_tiled, tile_grid
from tests.support.doubles import BlobDetector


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
