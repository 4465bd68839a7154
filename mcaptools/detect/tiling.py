"""Tiling: overlapping square tiles of each image (plus the whole image), one batched forward
pass over all of them, boxes mapped back and merged.

A 300x300 detector sees a 1242x375 frame squeezed 4x horizontally, and loses small, far
pedestrians; square tiles of the image's height keep them at 1.25x. Boxes that touch a tile
border inside the image are cut by that border: they are dropped, and the whole-image pass or
the neighbouring tile (they overlap) supplies the full box.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from mcaptools.boxes import nms
from mcaptools.detect import Detector, Views, detect_views
from mcaptools.errors import UsageError
from mcaptools.types import Boxes, FloatArray, UInt8Array

Tile = tuple[int, int, int, int]
"""x0, y0, x1, y1 in image pixels."""


@dataclass(frozen=True)
class TileConfig:
    """`tile_px`: side of the square tiles; None = no tiling (the whole image resized to the
    detector's input, as the original graph does); 0 = auto (the image's shorter side, for
    images at least `auto_min_aspect` times wider than tall, else no tiling).
    `overlap`: least share of a tile shared with its neighbour. `merge_iou`: NMS overlap when
    merging tiles. `edge_px`: a box this close to an inner tile border counts as cut by it.

    Auto, measured with benchmarks/detect.py (BENCHMARKS.md): tiles of the image height
    for KITTI-size frames (1242x375: 5 tiles, 1.25x downscale into 300x300), at most
    `auto_max_px` for big frames (MOT17 1920x1080: recall 0.24 with 1080-px tiles at 63 ms,
    0.37 with 600-px tiles at 204 ms, 0.44 with 300-px tiles at 899 ms a frame)."""

    tile_px: int | None = 0
    overlap: float = 0.25
    merge_iou: float = 0.5
    edge_px: float = 2.0
    auto_min_aspect: float = 1.5
    auto_max_px: int = 600

    def __post_init__(self) -> None:
        if self.tile_px is not None and self.tile_px < 0:
            raise UsageError(
                f"TileConfig.tile_px must be None, 0 (auto) or > 0, got {self.tile_px}"
            )
        if not 0.0 <= self.overlap < 1.0:
            raise UsageError(f"TileConfig.overlap must be in [0, 1), got {self.overlap}")

    def side_for(self, width: int, height: int) -> int | None:
        """The tile side for an image of this size, or None for no tiling."""
        if self.tile_px is None:
            return None
        if self.tile_px == 0:
            short, long = min(width, height), max(width, height)
            if short > self.auto_max_px:
                return self.auto_max_px
            return short if long >= self.auto_min_aspect * short else None
        return self.tile_px if self.tile_px < max(width, height) else None

    def tiles_for(self, width: int, height: int) -> list[Tile]:
        """The tiles of an image of this size (none when it is not tiled)."""
        side = self.side_for(width, height)
        return [] if side is None else tile_grid(width, height, side, self.overlap)


def tile_starts(length: int, side: int, overlap: float) -> list[int]:
    """Evenly spaced tile starts covering [0, length] with at least `overlap` shared."""
    if side >= length:
        return [0]
    n = math.ceil((length - side) / (side * (1.0 - overlap))) + 1
    step = (length - side) / (n - 1)
    return [round(i * step) for i in range(n)]


def tile_grid(width: int, height: int, side: int, overlap: float) -> list[Tile]:
    """Square tiles of `side` (clipped to the image) covering the whole image."""
    return [
        (x, y, min(x + side, width), min(y + side, height))
        for y in tile_starts(height, side, overlap)
        for x in tile_starts(width, side, overlap)
    ]


def _cut_by_inner_border(
    xyxy: FloatArray, tile: Tile, width: int, height: int, edge_px: float
) -> npt.NDArray[np.bool_]:
    x0, y0, x1, y1 = tile
    cut = np.zeros(len(xyxy), bool)
    if x0 > 0:
        cut |= xyxy[:, 0] <= x0 + edge_px
    if y0 > 0:
        cut |= xyxy[:, 1] <= y0 + edge_px
    if x1 < width:
        cut |= xyxy[:, 2] >= x1 - edge_px
    if y1 < height:
        cut |= xyxy[:, 3] >= y1 - edge_px
    return cut


def detect_tiled(
    detector: Detector, images: Sequence[UInt8Array], config: TileConfig
) -> list[Boxes]:
    """Boxes of each image from ONE `detector.detect` call over every image and its tiles."""
    return detect_views(detector, tiled_views(images, config))


def tiled_views(images: Sequence[UInt8Array], config: TileConfig) -> Views[list[Boxes]]:
    """`detect_tiled` as steps (`detect.Views`)."""
    crops: list[UInt8Array] = []
    owners: list[tuple[int, Tile | None]] = []  # image index, tile (None = the whole image)
    for i, image in enumerate(images):
        h, w = image.shape[:2]
        crops.append(image)
        owners.append((i, None))
        for tile in config.tiles_for(w, h):
            crops.append(crop(image, tile))
            owners.append((i, tile))
    results = yield crops
    per_image: list[list[Boxes]] = [[] for _ in images]
    for (i, where), boxes in zip(owners, results, strict=True):
        if where is None:
            per_image[i].append(boxes)
        else:
            h, w = images[i].shape[:2]
            per_image[i].append(from_tile(boxes, where, w, h, config.edge_px))
    return [merge(parts, config.merge_iou) for parts in per_image]


def with_tiles(image: UInt8Array, config: TileConfig) -> list[UInt8Array]:
    """The image and its tiles, as `detect_tiled` shows them to the detector."""
    h, w = image.shape[:2]
    return [image, *(crop(image, tile) for tile in config.tiles_for(w, h))]


def crop(image: UInt8Array, tile: Tile) -> UInt8Array:
    x0, y0, x1, y1 = tile
    return image[y0:y1, x0:x1]


def from_tile(boxes: Boxes, tile: Tile, width: int, height: int, edge_px: float) -> Boxes:
    """Boxes found in a tile, in the image's pixels, without those cut by an inner border."""
    if len(boxes) == 0:
        return boxes
    xyxy = boxes.xyxy + np.array([tile[0], tile[1], tile[0], tile[1]], np.float64)
    keep = ~_cut_by_inner_border(xyxy, tile, width, height, edge_px)
    return Boxes.create(xyxy[keep], boxes.score[keep])


def merge(parts: Sequence[Boxes], iou: float) -> Boxes:
    """The union of several sets of boxes of one image, overlaps suppressed by NMS."""
    if len(parts) == 1:
        return parts[0]
    if not parts:
        return Boxes.empty()
    xyxy = np.concatenate([p.xyxy for p in parts])
    score = np.concatenate([p.score for p in parts])
    keep = nms(xyxy, score, iou)
    return Boxes.create(xyxy[keep], score[keep])
