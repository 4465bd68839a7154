"""One detector call for both sensors, and the naive fusion of their boxes.

The method's detection stage, by `depth_detector`:
- guided (the default; `detect_guided`): the LiDAR's person-shaped clusters are proposals;
  the detector runs once over the RGB image and its tiles (and, with
  `GuidedConfig.max_crops`, a crop around each proposal tall enough for the camera), and each
  proposal is confirmed by the camera or, where the camera sees no person, by its LiDAR shape
  score (`mcaptools.detect.guided`);
- image (`detect_both`, the paper's stacking): the RGB image x_r and the LiDAR depth image
  x_s (camera-sized) are stacked vertically into x = [x_r; x_s] (`stack="vertical"`) or
  passed as a batch of two (`stack="batch"`), the detector runs once over x (and, in the same
  call, over the tiles of x_r, and of x_s if `depth_tiles`), and the boxes are split by
  sensor: a box of the stacked image whose centre lies below the offset o = height of x_r is
  a depth box, moved up by o;
- geometric: the person-shaped clusters themselves are the depth boxes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np

from mcaptools import depth
from mcaptools.boxes import clip_to_image, iou_matrix, nms
from mcaptools.detect import Detector, Views, detect_views
from mcaptools.detect.band import band_canvases, band_layout, from_band, whole_from_band
from mcaptools.detect.guided import (
    GuidedConfig,
    Judgement,
    crops_for,
    from_crop,
    fused_boxes,
    judge,
    tiles_to_see,
)
from mcaptools.detect.tiling import Tile, TileConfig, crop, from_tile, merge
from mcaptools.types import Boxes, BoxSource, Float32Array, UInt8Array

Fusion = Literal["rgb", "naive", "kalman"]
Stack = Literal["vertical", "batch"]
DepthDetector = Literal["auto", "image", "geometric", "guided"]
DepthView = Literal["grey", "jet"]


@dataclass(frozen=True)
class FusionConfig:
    """How the detection stage runs.

    `fusion`: rgb (camera boxes only, no LiDAR needed), naive (RGB and depth boxes united,
    overlaps above `naive_iou` suppressed, no filter) or kalman (both sets go to the tracker,
    whose filters fuse them with optical flow; the detections channel holds what naive
    fusion gives: one box per pedestrian both sensors saw, not two).
    `stack`: vertical or batch (see the module docstring). `depth_detector`: guided (LiDAR
    clusters judged by a camera box or by their shape, `mcaptools.detect.guided`), image
    (the detector sees x_s), geometric (LiDAR clusters), or auto (`resolved_depth_detector`:
    guided). `depth_view`: how x_s is
    drawn for the detector (grey or jet over 0..`depth_view_range_m`, points thickened by
    `depth_dilate_px`).
    """

    fusion: Fusion = "kalman"
    stack: Stack = "vertical"
    depth_detector: DepthDetector = "auto"
    depth_view: DepthView = "grey"
    depth_view_range_m: float = 50.0
    depth_dilate_px: int = 2
    naive_iou: float = 0.5
    tile: TileConfig = field(default_factory=TileConfig)
    depth_tiles: bool = False
    """Also run the detector on tiles of x_s (not only on x in one piece). Off: measured on
    KITTI, nuScenes and simulated logs (benchmarks/detect.py), depth tiles found no
    pedestrian the camera missed and doubled the cost."""
    max_width_m: float = 1.5
    """A camera box wider than this at the LiDAR's range is not a pedestrian and is dropped
    (every fusion but rgb; `lidar_sized`): the tests' YOLOv8 boxed the side of the car
    beside the vehicle in KITTI raw, 1.75-2.95 m wide at 4 m, while every camera box on a
    pedestrian of the paper-table logs, the samples and the real sets measured at most 1.23 m
    (BENCHMARKS.md "The LiDAR measures the camera's boxes"). 0: off."""
    max_height_m: float = 2.4
    """A camera box taller than this at the LiDAR's range has its top taken down to this
    height above its bottom (`lidar_sized`): the YOLOv8's surest false box at night was a
    pedestrian's box 265 px tall, its top 70 px over his head, 2.7 m at his range; the camera
    boxes on pedestrians of the paper-table logs, the samples and the real sets measured at
    most 2.1 m (BENCHMARKS.md "The LiDAR measures the camera's boxes"). 0: off."""
    size_min_returns: int = 10
    """Fewest LiDAR returns in a box's central part (`depth.depth_in_box`) to measure it: a
    box with fewer is kept as it is (a far or dark pedestrian with 2 returns, both on the
    wall behind, measured 2.1 m wide)."""


@dataclass(frozen=True)
class FrameDetections:
    """The boxes of one camera frame: per sensor, and as fused."""

    rgb: Boxes
    depth: Boxes
    fused: Boxes
    weak_depth: Boxes = field(default_factory=Boxes.empty)
    """LiDAR-only boxes under the gate: for the tracker to keep tracks it has, never reported
    (`GuidedConfig.lidar_track_score`)."""


def resolved_depth_detector(choice: DepthDetector) -> DepthDetector:
    """What `--depth-detector auto` means: guided, for the bundled SSDLite and a model of your
    own alike (`GuidedConfig.resolved` sets the tiles for each). Measured
    (docs/history.md "Guided detection for a model of your own"; paper-table data, LAMR of the
    Kalman tracks): bundled SSDLite image 79.1% -> guided 72.2% (before later gains); the
    tests' YOLOv8 image 45.5% -> guided 42.9% (every tile, no crops, the pairs' boxes
    reaching the LiDAR's feet; by day 36.3% -> 31.6%, at night 47.1% -> 44.4%)."""
    if choice != "auto":
        return choice
    return "guided"


def depth_view(x_s: Float32Array, config: FusionConfig) -> UInt8Array:
    """x_s as the (H, W, 3) uint8 image the detector sees."""
    if config.depth_view == "jet":
        return depth.depth_to_jet(x_s, config.depth_view_range_m, dilate_px=config.depth_dilate_px)
    grey = depth.depth_to_grey(x_s, config.depth_view_range_m, dilate_px=config.depth_dilate_px)
    return np.asarray(cv2.cvtColor(grey, cv2.COLOR_GRAY2RGB), np.uint8)


def split_at_offset(boxes: Boxes, offset: int, height: int) -> tuple[Boxes, Boxes]:
    """Boxes of the stacked image [x_r; x_s] -> (RGB boxes, depth boxes moved up by `offset`).

    A box belongs to the half its centre lies in, and is clipped to that half.
    """
    centre_y = (boxes.xyxy[:, 1] + boxes.xyxy[:, 3]) / 2
    top = centre_y < offset
    width = float(np.max(boxes.xyxy[:, 2], initial=0.0)) + 1.0
    rgb = boxes.take(top)
    rgb = rgb.with_columns(xyxy=clip_to_image(rgb.xyxy, int(np.ceil(width)), offset))
    low = boxes.take(~top)
    moved = low.xyxy - np.array([0.0, offset, 0.0, offset])
    low = low.with_columns(xyxy=clip_to_image(moved, int(np.ceil(width)), height))
    return rgb, low


def _views(
    rgb: UInt8Array, x_s_view: UInt8Array, config: FusionConfig
) -> tuple[list[UInt8Array], list[tuple[str, Tile | None]]]:
    """The images of the one detector call, and what each is: the whole stacked image (or
    the two whole images), then the tiles of x_r and of x_s."""
    h, w = rgb.shape[:2]
    if config.stack == "vertical":
        images = [np.vstack([rgb, x_s_view])]
        owners: list[tuple[str, Tile | None]] = [("stacked", None)]
    else:
        images = [rgb, x_s_view]
        owners = [("rgb", None), ("depth", None)]
    for tile in config.tile.tiles_for(w, h):
        images.append(crop(rgb, tile))
        owners.append(("rgb", tile))
        if config.depth_tiles:
            images.append(crop(x_s_view, tile))
            owners.append(("depth", tile))
    return images, owners


def detect_both(
    detector: Detector, rgb: UInt8Array, x_s: Float32Array, config: FusionConfig
) -> tuple[Boxes, Boxes]:
    """RGB and depth boxes of one frame from ONE detector call (camera pixels, scores)."""
    return detect_views(detector, both_views(rgb, x_s, config))


def both_views(
    rgb: UInt8Array, x_s: Float32Array, config: FusionConfig
) -> Views[tuple[Boxes, Boxes]]:
    """`detect_both` as steps (`detect.Views`)."""
    h, w = rgb.shape[:2]
    images, owners = _views(rgb, depth_view(x_s, config), config)
    results = yield images
    parts: dict[str, list[Boxes]] = {"rgb": [], "depth": []}
    for (what, tile), boxes in zip(owners, results, strict=True):
        if what == "stacked":
            top, bottom = split_at_offset(boxes, h, h)
            parts["rgb"].append(top)
            parts["depth"].append(bottom)
        elif tile is None:
            parts[what].append(boxes)
        else:
            parts[what].append(from_tile(boxes, tile, w, h, config.tile.edge_px))
    rgb_boxes = merge(parts["rgb"], config.tile.merge_iou)
    depth_boxes = merge(parts["depth"], config.tile.merge_iou)
    return rgb_boxes.with_columns(source=BoxSource.RGB), depth_boxes.with_columns(
        source=BoxSource.DEPTH
    )


def detect_guided(
    detector: Detector,
    rgb: UInt8Array,
    proposals: Boxes,
    config: FusionConfig,
    guided: GuidedConfig,
    x_s: Float32Array | None = None,
    focal_px: tuple[float, float] | None = None,
    band: tuple[int, int] | None = None,
) -> Judgement:
    """Guided detection of one frame from ONE detector call (`guided_views`)."""
    views = guided_views(rgb, proposals, config, guided, x_s, focal_px, band, detector.input_size)
    return detect_views(detector, views)


def guided_views(
    rgb: UInt8Array,
    proposals: Boxes,
    config: FusionConfig,
    guided: GuidedConfig,
    x_s: Float32Array | None,
    focal_px: tuple[float, float] | None,
    band: tuple[int, int] | None,
    input_size: tuple[int, int],
) -> Views[Judgement]:
    """Guided detection of one frame, as steps (`detect.Views`): the whole image, its tiles
    (those `GuidedConfig.tiles` keeps; `x_s` the frame's depth image) or its band (tiles
    band: `band` its rows, `detect.band`), and a crop around each proposal tall enough for
    the camera, up to `GuidedConfig.max_crops` (`proposals`: the LiDAR's boxes in camera
    pixels, scored by shape). Camera boxes too wide for a pedestrian at their range
    (`lidar_sized`; `focal_px` the camera's (fx, fy)) neither count nor confirm; too tall
    ones have their tops taken down."""
    h, w = rgb.shape[:2]
    layout = None
    if guided.tiles == "band" and band is not None:
        layout = band_layout(w, h, band, input_size, guided.band)
    tiles = (
        []
        if layout is not None
        else tiles_to_see(config.tile.tiles_for(w, h), proposals, x_s, guided.tiles)
    )
    crops = crops_for(proposals, rgb, guided)
    if layout is not None:
        # the whole image heads the band's first canvas: no view of its own
        canvases = band_canvases(rgb, layout)
        results = yield [*canvases, *(c.image for c in crops)]
        in_band, in_crops = results[: len(canvases)], results[len(canvases) :]
        parts = [whole_from_band(in_band, layout, w, h)]
        parts.append(from_band(in_band, layout, w, h, config.tile.edge_px))
    else:
        results = yield [rgb, *(crop(rgb, t) for t in tiles), *(c.image for c in crops)]
        in_tiles, in_crops = results[1 : 1 + len(tiles)], results[1 + len(tiles) :]
        parts = [results[0]]
        parts += [
            from_tile(b, t, w, h, config.tile.edge_px) for t, b in zip(tiles, in_tiles, strict=True)
        ]
    camera = lidar_sized(merge(parts, config.tile.merge_iou), x_s, focal_px, config)
    crop_boxes = [
        lidar_sized(from_crop(b, c.window), x_s, focal_px, config)
        for c, b in zip(crops, in_crops, strict=True)
    ]
    return judge(proposals, crops, crop_boxes, camera, guided, config.tile.merge_iou)


SIZE_RANGE_PERCENTILE = 10.0
"""A box's range for `lidar_sized`: this percentile of the returns in its central part, the
nearest surface in it (the background seen between a pedestrian's legs is farther, and a
nearer occluder only makes the box narrower, so a pedestrian is never measured too wide)."""


def lidar_sized(
    boxes: Boxes,
    x_s: Float32Array | None,
    focal_px: tuple[float, float] | None,
    config: FusionConfig,
) -> Boxes:
    """The camera boxes no wider than `FusionConfig.max_width_m` at their range, as the depth
    image x_s measures it, and none taller than `max_height_m` (the top taken down; boxes
    with fewer than `size_min_returns` returns are kept as they are). `focal_px`: the
    camera's (fx, fy) (`depth.focal_lengths`): widths are measured with fx, heights with fy."""
    if x_s is None or focal_px is None or len(boxes) == 0:
        return boxes
    if config.max_width_m <= 0 and config.max_height_m <= 0:
        return boxes
    fx, fy = focal_px
    keep = np.ones(len(boxes), bool)
    xyxy = boxes.xyxy.copy()
    for i, (x0, y0, x1, y1) in enumerate(boxes.xyxy):
        returns = depth.depth_in_box(x_s, [x0, y0, x1, y1])
        if returns.size < config.size_min_returns:
            continue
        range_m = float(np.percentile(returns, SIZE_RANGE_PERCENTILE))
        if config.max_width_m > 0:
            keep[i] = x1 - x0 <= config.max_width_m * fx / range_m
        if config.max_height_m > 0:
            xyxy[i, 1] = max(y0, y1 - config.max_height_m * fy / range_m)
    return boxes.with_columns(xyxy=xyxy).take(keep)


def naive_fusion(rgb: Boxes, depth_boxes: Boxes, iou: float) -> Boxes:
    """RGB and depth boxes united, overlaps suppressed by NMS (no filter, no tracking).

    A kept box that suppressed a box of the other sensor is marked FUSED.
    """
    both = Boxes.concat([rgb, depth_boxes])
    keep = nms(both.xyxy, both.score, iou)
    fused = both.take(keep)
    if len(rgb) and len(depth_boxes) and len(fused):
        overlap = iou_matrix(fused.xyxy, both.xyxy) > iou
        other = both.source[None, :] != fused.source[:, None]
        source = np.where((overlap & other).any(axis=1), BoxSource.FUSED, fused.source)
        fused = fused.with_columns(source=source)
    return fused


def with_ranges(boxes: Boxes, x_s: Float32Array | None) -> Boxes:
    """Boxes with `range_m` from the LiDAR depth inside them, where they have none yet."""
    if x_s is None or len(boxes) == 0:
        return boxes
    ranges = boxes.range_m.copy()
    for i in np.flatnonzero(ranges <= 0):
        ranges[i] = depth.median_depth_in_box(x_s, boxes.xyxy[i].tolist())
    return boxes.with_columns(range_m=ranges)


def fuse(rgb: Boxes, depth_boxes: Boxes, config: FusionConfig) -> Boxes:
    """The frame's detections channel: the camera's boxes alone (rgb), else both sensors'
    united by naive fusion, kalman too (its tracker takes the two sets apart: a pair written
    as two boxes was one pedestrian counted twice, one of them false)."""
    if config.fusion == "rgb":
        return rgb
    return naive_fusion(rgb, depth_boxes, config.naive_iou)


def guided_detections(
    judgement: Judgement, x_s: Float32Array | None, config: FusionConfig
) -> FrameDetections:
    """The frame's detections from guided detection: the tracker gets a confirmed proposal's
    camera box and depth box (and fuses them); the detections channel, for naive and kalman
    fusion alike, each pair as one FUSED box with both scores combined
    (`mcaptools.detect.guided.fused_boxes`). On nuScenes scene-0523 (bundled, IoU 0.3)
    writing a pair's two boxes gave 22 true / 130 false detections, LAMR 84.7%; one FUSED box,
    22 / 115, 76.1% (the tracks the same)."""
    rgb, depth_boxes = with_ranges(judgement.rgb, x_s), with_ranges(judgement.depth, x_s)
    written = fused_boxes(Judgement(rgb, depth_boxes, judgement.pairs))
    if config.fusion == "naive":
        return FrameDetections(rgb, depth_boxes, written)
    return FrameDetections(rgb, depth_boxes, written, with_ranges(judgement.weak_depth, x_s))


def frame_detections(
    rgb: Boxes, depth_boxes: Boxes, x_s: Float32Array | None, config: FusionConfig
) -> FrameDetections:
    rgb, depth_boxes = with_ranges(rgb, x_s), with_ranges(depth_boxes, x_s)
    return FrameDetections(rgb, depth_boxes, fuse(rgb, depth_boxes, config))
