"""The band: where in a camera image a pedestrian too small for the whole-image view can stand,
packed into ONE view of the detector's input.

A model of your own sees a 1600x900 nuScenes image at 0.4x in its 640x640 input (a 60 px
pedestrian becomes 24 px), so it was shown every tile as well (nine views a frame). A small
pedestrian is a far one, and a far pedestrian stands on the ground near the horizon: his box
lies between the rows where a head `top_m` above the ground and the feet on it project, from
the range at which he turns small (`near_range_m`: his height in the whole-image view falls
below `small_px` model pixels) out to `far_m`. Those rows, found by projecting such points
all around the LiDAR (its `up` and the ground's height under it, `ground_height_m`) into the
camera, are the band (`band_rows`). The band, cut into overlapping strips as wide as the
model input (at `max_scale` at most), is stacked into one canvas of the model's input size
(`band_layout`, `band_canvas`); the boxes found in it are mapped back strip by strip, without
those cut by a strip's inner border (`from_band`: the whole image, or the neighbouring strip,
supplies the full box). At most three views a frame (`canvases`) instead of nine: BENCHMARKS.md,
"Six cameras".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from mcaptools.boxes import clip_to_image
from mcaptools.depth import projection_matrix
from mcaptools.detect.geometric import horizontal_basis
from mcaptools.detect.tiling import Tile, from_tile, tile_starts
from mcaptools.errors import UsageError
from mcaptools.types import Boxes, CameraCalibration, FloatArray, UInt8Array

GREY = 114
"""The canvas around and between the strips, as a YOLO letterbox pads."""


@dataclass(frozen=True)
class BandConfig:
    """What makes a pedestrian small, and how the band is packed (module docstring)."""

    small_px: float = 64.0
    """A pedestrian of `person_height_m` shorter than this in the whole-image view (model
    input pixels) is small, and is looked for in the band."""
    person_height_m: float = 1.7
    """The height the range at which a pedestrian turns small is worked out for."""
    top_m: float = 2.0
    """Heads are at most this above the ground."""
    far_m: float = 100.0
    """The farthest range a pedestrian is looked for at (the band's rows converge on the
    horizon beyond)."""
    margin_px: int = 16
    """Rows added above and below the projected band (a slope, a curb, the ground's
    estimate)."""
    overlap: float = 0.25
    """Least share of a strip shared with its neighbour."""
    gap_px: int = 4
    """Grey rows between two strips in a canvas."""
    canvases: int = 3
    """Most views of the model's input a frame is shown, the whole image's included (it
    heads the first; the strips fill the rest): 3 on nuScenes frames (the band at 1.19x;
    in 2 views it fits at 0.97x only, and the YOLOv8 of the tests found 47 of the 53 true
    boxes every tile gives instead of 52)."""
    max_scale: float = 1.25
    """The strips are never enlarged more than this (1.25: the YOLOv8 of the tests found
    52 of the 53 pedestrians every tile gives on nuScenes scene-0523; at 1.0, 48)."""
    min_gain: float = 1.5
    """The band is used only at a scale at least this times the whole image's (else the
    frame's tiles are shown, as without a band)."""

    def __post_init__(self) -> None:
        for name in ("small_px", "person_height_m", "top_m", "far_m", "max_scale", "min_gain"):
            if not getattr(self, name) > 0:
                raise UsageError(f"BandConfig.{name} must be > 0, got {getattr(self, name)}")
        if not 0.0 <= self.overlap < 1.0:
            raise UsageError(f"BandConfig.overlap must be in [0, 1), got {self.overlap}")
        if self.canvases < 1:
            raise UsageError(f"BandConfig.canvases must be >= 1, got {self.canvases}")
        if self.margin_px < 0 or self.gap_px < 0:
            raise UsageError("BandConfig.margin_px and gap_px must be >= 0")


@dataclass(frozen=True)
class BandLayout:
    """The band's strips (tiles of the image, each the band's full height), the canvas each
    lies in and the canvas row it starts at, all at `scale`, in canvases of `canvas`
    (width, height); with `whole_scale`, the whole image at that scale heads the first
    canvas (its rows 0..`whole_rows`), where a letterbox would have padded it with grey."""

    strips: tuple[Tile, ...]
    places: tuple[tuple[int, int], ...]
    """(canvas index, row) of each strip."""
    scale: float
    canvas: tuple[int, int]
    whole_scale: float | None = None
    whole_rows: int = 0

    @property
    def canvases(self) -> int:
        return 1 + max([k for k, _ in self.places] or [0])


def whole_scale(width: int, height: int, input_size: tuple[int, int]) -> float:
    """The scale the whole image is seen at in the model input (its aspect kept)."""
    return min(input_size[0] / width, input_size[1] / height)


def near_range_m(fy: float, scale: float, cfg: BandConfig) -> float:
    """The range beyond which a pedestrian of `person_height_m` is small in a view at `scale`
    of a camera of focal length `fy` (pixels)."""
    return scale * fy * cfg.person_height_m / cfg.small_px


def ground_height_m(
    points: npt.ArrayLike, up: FloatArray, near_m: float = 3.0, far_m: float = 30.0
) -> float | None:
    """The ground's height along `up` in the LiDAR frame: the 10th percentile of the heights
    of the returns `near_m`..`far_m` away horizontally (most of them are the ground; the
    lowest few are noise below it). None without such returns."""
    p = np.asarray(points, np.float64).reshape(-1, 3)
    unit = np.asarray(up, np.float64) / np.linalg.norm(up)
    height = p @ unit
    flat = np.linalg.norm(p - height[:, None] * unit, axis=1)
    near = height[(flat >= near_m) & (flat <= far_m)]
    return float(np.percentile(near, 10.0)) if near.size else None


def band_rows(
    lidar_to_camera: FloatArray,
    calib: CameraCalibration,
    up: FloatArray,
    ground_m: float,
    near_m: float,
    cfg: BandConfig,
) -> tuple[int, int] | None:
    """The rows (top, bottom) of the camera image in which a pedestrian `near_m`..`far_m`
    away, on the ground `ground_m` along `up` in the LiDAR frame, can appear (heads up to
    `top_m`), with `margin_px`; None when no such place is in view."""
    unit = np.asarray(up, np.float64) / np.linalg.norm(up)
    e1, e2 = horizontal_basis(unit)
    azimuth = np.radians(np.arange(0.0, 360.0, 1.0))
    around = np.cos(azimuth)[:, None] * e1 + np.sin(azimuth)[:, None] * e2
    points = [
        around * r + unit * (ground_m + z)
        for r in (near_m, max(near_m, cfg.far_m))
        for z in (0.0, cfg.top_m)
    ]
    p = np.concatenate(points)
    M = projection_matrix(lidar_to_camera, calib)
    w = p @ M[2, :3] + M[2, 3]
    front = w > 0.1
    col = (p[front] @ M[0, :3] + M[0, 3]) / w[front]
    row = (p[front] @ M[1, :3] + M[1, 3]) / w[front]
    seen = (col >= 0) & (col < calib.width)
    if not seen.any():
        return None
    top = max(0, math.floor(row[seen].min()) - cfg.margin_px)
    bottom = min(calib.height, math.ceil(row[seen].max()) + cfg.margin_px)
    return (top, bottom) if bottom > top else None


def band_layout(
    width: int,
    height: int,
    rows: tuple[int, int],
    input_size: tuple[int, int],
    cfg: BandConfig,
    with_whole: bool = True,
) -> BandLayout | None:
    """The strips of the band `rows` of a `width` x `height` image stacked into at most
    `canvases` canvases of `input_size` (the first headed by the whole image, `with_whole`),
    at the largest scale (<= `max_scale`) at which they fit; None when that scale is not
    `min_gain` times the whole image's (then the band gains nothing)."""
    in_w, in_h = input_size
    top, bottom = rows
    whole = whole_scale(width, height, input_size)
    whole_rows = min(in_h, math.ceil(height * whole)) if with_whole else 0
    scale = cfg.max_scale
    while scale >= cfg.min_gain * whole:
        side = min(width, math.floor(in_w / scale))
        starts = tile_starts(width, side, cfg.overlap)
        strip_h = math.ceil((bottom - top) * scale)
        places = _pack(len(starts), strip_h, in_h, whole_rows, cfg)
        if places is not None:
            strips = tuple((x, top, min(x + side, width), bottom) for x in starts)
            if not with_whole:
                return BandLayout(strips, places, scale, input_size)
            return BandLayout(strips, places, scale, input_size, whole, whole_rows)
        scale *= 0.95
    return None


def _pack(
    n: int, strip_h: int, in_h: int, whole_rows: int, cfg: BandConfig
) -> tuple[tuple[int, int], ...] | None:
    """(canvas, row) of `n` strips `strip_h` tall, stacked top-down `gap_px` apart in at
    most `canvases` canvases `in_h` tall, the first starting below `whole_rows`; None when
    they do not fit."""
    places = []
    canvas, row = 0, whole_rows + cfg.gap_px if whole_rows else 0
    for _ in range(n):
        if row + strip_h > in_h:
            canvas, row = canvas + 1, 0
        if canvas >= cfg.canvases or strip_h > in_h:
            return None
        places.append((canvas, row))
        row += strip_h + cfg.gap_px
    return tuple(places)


def band_canvases(image: UInt8Array, layout: BandLayout) -> list[UInt8Array]:
    """The canvases the detector sees: the whole image (`whole_scale`) and the strips of
    `image`, resized by `layout.scale`, at their places on grey."""
    in_w, in_h = layout.canvas
    canvases = [np.full((in_h, in_w, 3), GREY, np.uint8) for _ in range(layout.canvases)]
    pieces = [
        (strip, place, layout.scale)
        for strip, place in zip(layout.strips, layout.places, strict=True)
    ]
    if layout.whole_scale is not None:
        h, w = image.shape[:2]
        pieces.insert(0, ((0, 0, w, h), (0, 0), layout.whole_scale))
    for (x0, y0, x1, y1), (k, row), scale in pieces:
        w = min(in_w, round((x1 - x0) * scale))
        h = min(in_h - row, round((y1 - y0) * scale))
        strip = image[y0:y1, x0:x1]
        if (w, h) != (x1 - x0, y1 - y0):
            strip = np.asarray(cv2.resize(strip, (w, h), interpolation=cv2.INTER_AREA), np.uint8)
        canvases[k][row : row + h, :w] = strip
    return canvases


def whole_from_band(found: list[Boxes], layout: BandLayout, width: int, height: int) -> Boxes:
    """The boxes of the whole image heading the first canvas, in the image's pixels (those
    reaching below its rows belong to no image and are dropped)."""
    if layout.whole_scale is None or not found:
        return Boxes.empty()
    boxes = found[0]
    inside = boxes.xyxy[:, 3] <= layout.whole_rows + 1
    xyxy = clip_to_image(boxes.xyxy[inside] / layout.whole_scale, width, height)
    return Boxes.create(xyxy, boxes.score[inside])


def from_band(
    found: list[Boxes], layout: BandLayout, width: int, height: int, edge_px: float
) -> Boxes:
    """Boxes found in the canvases (`found`, one Boxes a canvas), in the image's pixels:
    each strip's own (the boxes lying in its rows of its canvas), without those cut by its
    inner borders (`tiling.from_tile`); a box across two strips of a canvas is no box of the
    image and is dropped."""
    parts = []
    s = layout.scale
    for strip, (k, row) in zip(layout.strips, layout.places, strict=True):
        x0, y0, x1, y1 = strip
        xyxy = found[k].xyxy
        inside = (xyxy[:, 1] >= row - edge_px) & (xyxy[:, 3] <= row + (y1 - y0) * s + edge_px)
        inside &= xyxy[:, 0] < (x1 - x0) * s
        if not inside.any():
            continue
        local = (xyxy[inside] - np.array([0.0, row, 0.0, row])) / s
        local = clip_to_image(local, x1 - x0, y1 - y0)
        parts.append(
            from_tile(Boxes.create(local, found[k].score[inside]), strip, width, height, edge_px)
        )
    return Boxes.concat(parts) if parts else Boxes.empty()
