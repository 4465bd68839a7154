"""LiDAR-guided detection: person-shaped LiDAR clusters proposed to the camera, each judged by
the sensor that can judge it (`--depth-detector guided`).

The geometric branch (`mcaptools.detect.geometric`) gives the proposals: clusters shaped like a
person, projected into the camera, each box widened to `min_width_m` at its range (`widened`:
a sparse cluster's points span less than the person). Each is then

1. **confirmed by the camera** when a camera box of the whole image or of a tile (those
   `tiles` keeps, in the frame's one detector call: `mcaptools.fuse.detect_guided`) overlaps
   it by `confirm_iou`. With `max_crops` > 0 (0 by default: measured, BENCHMARKS.md), a
   proposal at least `crop_min_height_px` tall is also shown to the camera in a square crop
   of `crop_context` times its box height (`crop_window`), the detector scaling it to its
   input, a dark crop (mean luma below `dark_luma`) contrast-normalised first
   (`normalise_contrast`); a bright crop in which the camera sees no person drops the
   proposal. Measured with truth boxes on MOT17-mini (benchmarks/guided.py, BENCHMARKS.md;
   crops of 1.5x the box height), SSDLite finds 42 of 80 pedestrians 100-200 px tall and 33
   of 40 taller ones, but 9 of 40 at 50-100 px and none under 50.
2. **judged by the LiDAR** otherwise (the camera saw no person there: too small, too dark,
   or not shown it): `shape_score`, the geometric detector's height, footprint and support
   memberships with two more, verticality and a person-like profile.

The outcome per proposal (`Judgement`):

- confirmed by the camera: a camera (RGB) box, the detection, scored by the detector, AND the
  proposal's depth box, scored by its shape score; a tracker given both fuses them (FUSED), and
  `fused_boxes` gives the pair as one FUSED box, the camera's geometry, scored
  1 - (1 - s_rgb)(1 - s_depth) (either sensor alone could be wrong; both rarely are);
- shown in a bright crop and not confirmed (the camera saw it well and saw no person):
  dropped;
- otherwise: a DEPTH box when its shape score is at least `lidar_min_score` (a weak one,
  `lidar_track_score`, may only keep a track), else dropped.

Scores (the lead's tracker thresholds read them): RGB boxes keep the detector's score (its
own calibration); DEPTH boxes carry the shape score, the geometric mean of five memberships in
[0, 1], 1 for a typical person and `GeometricConfig.edge_score` at every gate.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
import numpy.typing as npt

from mcaptools.boxes import either_right, iou_matrix, nms, pair_box
from mcaptools.depth import focal_lengths
from mcaptools.detect.band import BandConfig
from mcaptools.detect.calibration import ScoreCalibration
from mcaptools.detect.geometric import Cluster, GeometricConfig, horizontal_basis, membership
from mcaptools.detect.tiling import Tile
from mcaptools.errors import UsageError
from mcaptools.types import (
    Boxes,
    BoxSource,
    CameraCalibration,
    Float32Array,
    FloatArray,
    UInt8Array,
)

Contrast = Literal["none", "clahe", "stretch"]
TileChoice = Literal["auto", "all", "seen", "proposed", "band"]
CLAHE_CLIP = 3.0
"""CLAHE's clip limit on the crop's luma (OpenCV's default is 40, far too strong for 8x8
tiles of a small crop; 2-4 is the usual range)."""
CLAHE_GRID = 4
"""CLAHE's tiles per side of a crop."""
STRETCH_PERCENTILES = (1.0, 99.0)
"""The luma percentiles a percentile stretch maps to 0 and 255."""
WIDTH_PERCENTILES = (10.0, 90.0)
"""A band's width is read between these percentiles of its points along the long axis (not
their extremes: a shoulder's point at the bottom of the head band would make it as wide as the
body)."""
MIN_SIGMA_M = 0.02
"""Least horizontal spread (m) the verticality divides by."""


@dataclass(frozen=True)
class GuidedConfig:
    """Every threshold of LiDAR-guided detection (the module docstring gives the steps)."""

    crop_min_height_px: float = 100.0
    """Proposals at least this tall (camera pixels) are shown to the camera in a crop."""
    crop_context: float = 1.5
    """A crop's side over its proposal's box height."""
    max_crops: int = 0
    """Most crops a frame (the best-scoring proposals first): each costs one detector view.
    0 for every detector: the tests' YOLOv8 sees the mid-sized pedestrians in the tiles
    and its crop boxes were the night's surest false ones (docs/history.md "Guided detection
    for a model of your own"); the bundled SSDLite's 300 px input did need the zoom (4 crops
    were its default) until the headroom check took the false proposals away, after which
    its crops cost more true boxes than they found (docs/history.md "No crops for the bundled
    detector either": paper-table Kalman LAMR 64.9% -> 62.8%, and fewer views a frame)."""
    confirm_iou: float = 0.3
    """A camera box confirms a proposal when their IoU is at least this (a projected cluster
    is a looser box than the detector's: feet dropped to the ground, points past the body)."""
    contrast: Contrast = "clahe"
    """How a dark crop is normalised before the detector sees it: none, clahe (on luma) or
    stretch (luma percentiles `STRETCH_PERCENTILES` to 0..255)."""
    dark_luma: float = 60.0
    """A crop whose mean luma (0..255) is below this is dark: normalised by `contrast`, and a
    camera miss there does not reject the proposal (the LiDAR judges it)."""
    lidar_min_score: float = 0.85
    """Least shape score of a DEPTH box the camera could not judge."""
    lidar_track_score: float = 0.8
    """Least shape score of a LiDAR-only box under `lidar_min_score` that the tracker may use to
    keep a track it already has (`Judgement.weak_depth`, as ByteTrack's low-score round uses
    weak camera boxes): never a detection, never a track's first box. A far pedestrian's cluster
    scores under the gate in some scans, and each such scan broke the frames of 3D checks its
    LiDAR-only track needs (docs/history.md "Tracker rules as they came in": "The LiDAR's
    low-score round"). `lidar_min_score` or more: off."""
    lidar_calibration: str = "auto"
    """How a DEPTH box's shape score becomes a calibrated one, on the detectors' scale (the
    precision measured at it): auto (the bundled `weights/lidar_shape.calibration.json`,
    fitted by `tools/calibrate_bundled.py --lidar`), none (the raw shape score), or the path of
    a calibration file. `lidar_min_score` gates the raw score."""
    # -- the shape score's two memberships beyond the geometric detector's ----------------
    vertical_ratio: tuple[float, float] = (1.0, 2.0)
    """Verticality: the points' spread along up over their widest horizontal spread (standard
    deviations). A standing person ~3 (1.5 m of body over 0.5 m); a car's corner or a bush
    ~1. Membership `edge_score` at the first, 1 from the second."""
    profile_ratio: tuple[float, float] = (1.1, 0.75)
    """Profile: the width of the top `GeometricConfig.split_band_m` (a head) over the width of
    the middle of the body (a torso), along the cluster's long horizontal axis. A person
    ~0.5, a post or a box ~1, a tree or a sign > 1. Membership `edge_score` at the first, 1
    from the second."""
    torso_band: tuple[float, float] = (0.4, 0.75)
    """The middle of the body, as shares of the cluster's height above its ground."""
    min_width_m: float = 0.6
    """A proposal's box is widened (about its centre) to at least this width at its range: a
    sparse cluster's points span less than the person (simulated night log: the projected
    points span a median 0.69 of the truth box's width), and a detector's box, like a labeller's,
    holds the whole silhouette (about 0.4 of a person's height). 0: boxes as projected."""
    profile_min_points: int = 4
    """Fewest points in each of the two bands to read a profile (a sparse cluster's profile
    membership is 1: the other memberships judge it)."""
    view_margin_m: float = 6.0
    """A scan's clusters are made of its points within this many metres of the view of a
    camera paired with it (`depth.near_view`: sideways and behind), so that a cluster a
    camera sees is made whole: its occupancy component (split into people up to
    `GeometricConfig.max_split_length_m`, 4 m) and the ground window around it lie inside.
    KITTI raw's one camera: 0.61 of each scan's points are clustered (the margin holds many
    of the near ones), the same boxes at 0.66x the run's CPU time (docs/history.md "Speed").
    inf: the whole scan."""
    tiles: TileChoice = "auto"
    """Which of the frame's tiles the camera sees beside the whole image and the crops: all;
    seen (a tile with a LiDAR return in it, or one proposed would show; tiles the LiDAR does
    not cover at all are skipped); proposed (the fewest tiles that hold every proposal whole,
    `covering_tiles`: on nuScenes scene-0523, 234 tiles for 240 images where the tiles a
    proposal overlaps were 687, for 39.2 camera images/s against 26.8, the same detections'
    recall and tracks 21 true / 21 false against 22 / 24); band (no tile: the band
    where a pedestrian too small for the whole-image view can stand, packed with the whole
    image into at most 3 views, `detect.band`; every tile in a frame with no band: no scan
    or calibration, or a band that gains nothing at the model's input size); auto
    (`resolved`, measured: BENCHMARKS.md "Six cameras"): band for a model of your own (the
    YOLOv8 of the tests, on nuScenes scene-0523: 52 of the 53 true boxes every tile gives,
    in 3 views a frame instead of 9; tracks 50 true / 16 false against 46 / 18; lower LAMR
    on the simulated logs at 10 and 2 Hz), proposed for the bundled SSDLite (1.45 views a
    KITTI raw frame; its 300 px input holds the band of a KITTI-size frame at 0.6x only,
    where its tiles see it at 0.8x: on the day sample log the band's tracks found 19 of 43
    against 23, though on scene-0523 they were 23 true / 14 false against 22 / 24)."""
    band: BandConfig = field(default_factory=BandConfig)
    """What makes a pedestrian small, and how the band is packed (tiles band)."""

    def __post_init__(self) -> None:
        for name in ("crop_min_height_px", "crop_context"):
            if not getattr(self, name) > 0:
                raise UsageError(f"GuidedConfig.{name} must be > 0, got {getattr(self, name)}")
        if self.max_crops < 0:
            raise UsageError(f"GuidedConfig.max_crops must be >= 0, got {self.max_crops}")
        if not self.view_margin_m >= 0:
            raise UsageError(f"GuidedConfig.view_margin_m must be >= 0, got {self.view_margin_m}")
        if not self.min_width_m >= 0:
            raise UsageError(f"GuidedConfig.min_width_m must be >= 0, got {self.min_width_m}")
        for name in ("confirm_iou", "lidar_min_score", "lidar_track_score"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise UsageError(
                    f"GuidedConfig.{name} must be in [0, 1], got {getattr(self, name)}"
                )
        if self.tiles not in ("auto", "all", "seen", "proposed", "band"):
            raise UsageError(
                f"GuidedConfig.tiles must be auto, all, seen, proposed or band, got {self.tiles!r}"
            )
        if self.contrast not in ("none", "clahe", "stretch"):
            raise UsageError(
                f"GuidedConfig.contrast must be none, clahe or stretch, got {self.contrast!r}"
            )
        if not self.vertical_ratio[0] < self.vertical_ratio[1]:
            raise UsageError(f"GuidedConfig.vertical_ratio must rise, got {self.vertical_ratio}")
        if not self.profile_ratio[0] > self.profile_ratio[1]:
            raise UsageError(f"GuidedConfig.profile_ratio must fall, got {self.profile_ratio}")

    def resolved(self, bundled: bool) -> GuidedConfig:
        """The config with `tiles` set where it is auto: for the bundled detector (`bundled`)
        or a model of your own."""
        if self.tiles != "auto":
            return self
        return replace(self, tiles="proposed" if bundled else "band")


# -- the LiDAR's judgement ----------------------------------------------------------------


@dataclass(frozen=True)
class ShapeScore:
    """A cluster's memberships and their geometric mean `score`, all in [0, 1]: `cluster`
    (the geometric detector's mean of height, footprint and support, `Cluster.score`),
    `verticality` and `profile` (`GuidedConfig`)."""

    cluster: float
    verticality: float
    profile: float

    @property
    def score(self) -> float:
        return float((self.cluster**3 * self.verticality * self.profile) ** (1.0 / 5.0))


def shape_score(
    points: npt.ArrayLike,
    cluster: Cluster,
    up: FloatArray,
    geometric: GeometricConfig,
    config: GuidedConfig,
) -> ShapeScore:
    """How person-like a cluster is, from its points (the cloud (N, 3), in the LiDAR frame;
    `up` a unit vector)."""
    q = np.asarray(points).reshape(-1, 3)[cluster.index].astype(np.float64)
    height = q @ up
    flat = q @ horizontal_basis(up).T  # (M, 2)
    flat = flat - flat.mean(axis=0)
    cov = np.atleast_2d(np.cov(flat.T)) if len(q) > 1 else np.zeros((2, 2))
    eigen, axes = np.linalg.eigh(cov)
    sigma_h = math.sqrt(max(float(eigen[-1]), 0.0))
    sigma_up = float(np.std(height))
    e = geometric.edge_score
    low, high = config.vertical_ratio
    vertical = membership(sigma_up / max(sigma_h, MIN_SIGMA_M), high, low, e)
    along = flat @ axes[:, -1]  # the long horizontal axis
    top = float(height.max())
    ground = cluster.ground_m
    head = height >= top - geometric.split_band_m
    low_share, high_share = config.torso_band
    middle = (height >= ground + low_share * (top - ground)) & (
        height <= ground + high_share * (top - ground)
    )
    profile = 1.0
    if min(np.count_nonzero(head), np.count_nonzero(middle)) >= config.profile_min_points:
        ratio = _width(along[head]) / max(_width(along[middle]), MIN_SIGMA_M)
        wide, narrow = config.profile_ratio
        profile = membership(ratio, narrow, wide, e)
    return ShapeScore(cluster.score, vertical, profile)


def _width(along: FloatArray) -> float:
    low, high = np.percentile(along, WIDTH_PERCENTILES)
    return float(high - low)


def widened(boxes: Boxes, calib: CameraCalibration, min_width_m: float) -> Boxes:
    """Boxes in the image of `calib` at least `min_width_m` wide at their `range_m` (across
    the image: by the focal length fx), widened about their centres and cut to the image."""
    if len(boxes) == 0 or min_width_m <= 0:
        return boxes
    fx, _ = focal_lengths(calib)
    xyxy = boxes.xyxy.copy()
    want = np.where(boxes.range_m > 0, min_width_m * fx / np.maximum(boxes.range_m, 1e-6), 0)
    grow = np.maximum(want - (xyxy[:, 2] - xyxy[:, 0]), 0.0) / 2.0
    xyxy[:, 0] = np.maximum(xyxy[:, 0] - grow, 0.0)
    xyxy[:, 2] = np.minimum(xyxy[:, 2] + grow, float(calib.width))
    return boxes.with_columns(xyxy=xyxy)


# -- the camera's judgement: crops --------------------------------------------------------


def crop_window(box: npt.ArrayLike, width: int, height: int, context: float) -> Tile:
    """The square crop (x0, y0, x1, y1) of side `context` x the box's height around the box
    `box` [x_min, y_min, x_max, y_max], moved inside a `width` x `height` image (and cut to it
    where it is bigger)."""
    x_min, y_min, x_max, y_max = np.asarray(box, np.float64).reshape(4)
    side = context * max(y_max - y_min, x_max - x_min, 1.0)
    starts = []
    for low, high, size in ((x_min, x_max, width), (y_min, y_max, height)):
        start = (low + high) / 2.0 - side / 2.0
        starts.append(min(max(start, 0.0), max(size - side, 0.0)))
    x0, y0 = (round(s) for s in starts)
    x1, y1 = min(round(starts[0] + side), width), min(round(starts[1] + side), height)
    return int(x0), int(y0), int(x1), int(y1)


def mean_luma(image: UInt8Array) -> float:
    """Mean luma (Rec. 601, 0..255) of an RGB image."""
    rgb = image.reshape(-1, 3).astype(np.float64)
    return float((rgb @ np.array([0.299, 0.587, 0.114])).mean()) if len(rgb) else 0.0


def normalise_contrast(image: UInt8Array, how: Contrast) -> UInt8Array:
    """An RGB image with its luma spread by `how` (chroma kept): CLAHE or percentile stretch."""
    if how == "none":
        return image
    ycc = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2YCrCb)
    luma = ycc[:, :, 0]
    if how == "clahe":
        clahe = cv2.createCLAHE(clipLimit=CLAHE_CLIP, tileGridSize=(CLAHE_GRID, CLAHE_GRID))
        ycc[:, :, 0] = clahe.apply(luma)
    else:
        low, high = np.percentile(luma, STRETCH_PERCENTILES)
        scale = 255.0 / max(float(high - low), 1.0)
        ycc[:, :, 0] = np.clip((luma.astype(np.float64) - low) * scale, 0, 255).astype(np.uint8)
    return np.asarray(cv2.cvtColor(ycc, cv2.COLOR_YCrCb2RGB), np.uint8)


@dataclass(frozen=True)
class Crop:
    """What the camera is shown of proposal `proposal`: `window` in camera pixels, the pixels
    (contrast-normalised when `dark`)."""

    proposal: int
    window: Tile
    image: UInt8Array
    dark: bool


def crops_for(proposals: Boxes, rgb: UInt8Array, config: GuidedConfig) -> list[Crop]:
    """The crops of the proposals tall enough for the camera, best-scoring first, at most
    `max_crops`."""
    h, w = rgb.shape[:2]
    tall = (proposals.xyxy[:, 3] - proposals.xyxy[:, 1]) >= config.crop_min_height_px
    order = [int(i) for i in np.argsort(-proposals.score, kind="stable") if tall[i]]
    out = []
    for i in order[: config.max_crops]:
        window = crop_window(proposals.xyxy[i], w, h, config.crop_context)
        x0, y0, x1, y1 = window
        pixels = rgb[y0:y1, x0:x1]
        dark = mean_luma(pixels) < config.dark_luma
        if dark:
            pixels = normalise_contrast(pixels, config.contrast)
        out.append(Crop(i, window, pixels, dark))
    return out


def from_crop(boxes: Boxes, window: Tile) -> Boxes:
    """Boxes found in a crop (its pixels), in camera pixels."""
    x0, y0 = window[0], window[1]
    return boxes.with_columns(xyxy=boxes.xyxy + np.array([x0, y0, x0, y0], np.float64))


# -- the verdict ----------------------------------------------------------------------------


@dataclass(frozen=True)
class Judgement:
    """The boxes of one frame after guided detection: `rgb` the camera's (whole image, tiles,
    and the crop detections that confirmed a proposal), `depth` the proposals kept (scored by
    their shape score), `pairs` (K, 2) the (rgb, depth) rows of each confirmed proposal,
    `weak_depth` the LiDAR-only proposals under the gate the tracker may still use
    (`GuidedConfig.lidar_track_score`)."""

    rgb: Boxes
    depth: Boxes
    pairs: npt.NDArray[np.int64]
    weak_depth: Boxes = field(default_factory=Boxes.empty)


LIDAR_CALIBRATION = Path(__file__).parent / "weights" / "lidar_shape.calibration.json"
"""The bundled calibration of the LiDAR shape score of DEPTH boxes (its fitted_on says how)."""


def lidar_calibration(choice: str) -> ScoreCalibration | None:
    """The calibration `GuidedConfig.lidar_calibration` names (None: raw shape scores)."""
    if choice == "none":
        return None
    if choice == "auto":
        return ScoreCalibration.load(LIDAR_CALIBRATION) if LIDAR_CALIBRATION.is_file() else None
    return ScoreCalibration.load(Path(choice))


def calibrated(judgement: Judgement, calibration: ScoreCalibration | None) -> Judgement:
    """The judgement with the shape scores of its LiDAR-only DEPTH boxes (the proposals the
    camera could not judge) calibrated. The depth box of a pair the camera confirmed keeps
    its shape score: the calibration measured how often the LiDAR alone is right, and a
    proposal the camera saw too is right far more often."""
    if calibration is None:
        return judgement
    alone = np.ones(len(judgement.depth), bool)
    alone[judgement.pairs[:, 1]] = False
    scores = np.where(alone, calibration.apply(judgement.depth.score), judgement.depth.score)
    weak = judgement.weak_depth
    return replace(
        judgement,
        depth=judgement.depth.with_columns(score=scores),
        weak_depth=weak.with_columns(score=calibration.apply(weak.score)),
    )


def judge(
    proposals: Boxes,
    crops: Sequence[Crop],
    crop_boxes: Sequence[Boxes],
    camera: Boxes,
    config: GuidedConfig,
    merge_iou: float,
) -> Judgement:
    """Each proposal confirmed, kept or dropped (module docstring). `proposals` are scored by
    shape; `crop_boxes[k]` are the camera-pixel detections of `crops[k]`; `camera` the merged
    boxes of the whole image and its tiles."""
    crop_of = {c.proposal: (c, b) for c, b in zip(crops, crop_boxes, strict=True)}
    confirming: list[Boxes] = []
    kept_depth: list[int] = []
    weak: list[int] = []
    confirmed_by: list[int] = []  # per kept depth row: the row of `confirming`, or -1
    for i in range(len(proposals)):
        crop, found = crop_of.get(i, (None, Boxes.empty()))
        candidates = Boxes.concat([found, camera])
        best = _best_match(proposals.xyxy[i], candidates, config.confirm_iou)
        if best is not None:
            kept_depth.append(i)
            confirmed_by.append(len(confirming))
            confirming.append(candidates.take([best]))
        elif crop is not None and not crop.dark:
            continue  # the camera saw it well and saw no person
        elif proposals.score[i] >= config.lidar_min_score:
            kept_depth.append(i)
            confirmed_by.append(-1)
        elif proposals.score[i] >= config.lidar_track_score:
            weak.append(i)
    rgb = _merge_keeping(camera, confirming, merge_iou)
    depth = proposals.take(np.asarray(kept_depth, np.int64))
    pairs = [
        (rgb.row_of[k], d) for d, k in enumerate(confirmed_by) if k >= 0 and rgb.row_of[k] >= 0
    ]
    return Judgement(
        rgb.boxes.with_columns(source=BoxSource.RGB),
        depth.with_columns(source=BoxSource.DEPTH),
        np.asarray(pairs, np.int64).reshape(-1, 2),
        proposals.take(np.asarray(weak, np.int64)).with_columns(source=BoxSource.DEPTH),
    )


def _best_match(box: FloatArray, candidates: Boxes, min_iou: float) -> int | None:
    """The highest-scoring candidate overlapping `box` by at least `min_iou`, or None."""
    if len(candidates) == 0:
        return None
    iou = iou_matrix(box.reshape(1, 4), candidates.xyxy)[0]
    ok = np.flatnonzero(iou >= min_iou)
    if ok.size == 0:
        return None
    return int(ok[np.argmax(candidates.score[ok])])


@dataclass(frozen=True)
class _Merged:
    boxes: Boxes
    row_of: list[int]
    """Per confirming box: its row in `boxes`, or the row of the box that suppressed it."""


def _merge_keeping(camera: Boxes, confirming: list[Boxes], iou: float) -> _Merged:
    """The camera's boxes and the confirming ones, overlaps suppressed by NMS; where each
    confirming box went."""
    both = Boxes.concat([camera, *confirming])
    if len(both) == 0:
        return _Merged(both, [])
    keep = nms(both.xyxy, both.score, iou)
    kept = both.take(keep)
    overlap = iou_matrix(both.xyxy[len(camera) :], kept.xyxy)
    row_of = []
    for k in range(len(confirming)):
        rows = np.flatnonzero(keep == len(camera) + k)
        if rows.size:
            row_of.append(int(rows[0]))
        else:  # suppressed: by the kept box it overlaps most
            row_of.append(int(np.argmax(overlap[k])) if overlap.shape[1] else -1)
    return _Merged(kept, row_of)


def fused_boxes(judgement: Judgement) -> Boxes:
    """The frame's boxes with each confirmed pair as ONE FUSED box (the camera's box, scored
    `either_right` of both), then the unconfirmed camera and depth boxes."""
    rgb, depth, pairs = judgement.rgb, judgement.depth, judgement.pairs
    xyxy = rgb.xyxy.copy()
    score = rgb.score.copy()
    source = rgb.source.copy()
    range_m = rgb.range_m.copy()
    for r in np.unique(pairs[:, 0]):
        d = int(pairs[pairs[:, 0] == r, 1][np.argmax(depth.score[pairs[pairs[:, 0] == r, 1]])])
        xyxy[r] = pair_box(xyxy[r], depth.xyxy[d])
        score[r] = either_right(float(score[r]), float(depth.score[d]))  # the best proposal only
        source[r] = BoxSource.FUSED
        range_m[r] = depth.range_m[d]
    alone = np.setdiff1d(np.arange(len(depth)), pairs[:, 1])
    return Boxes.concat(
        [
            rgb.with_columns(xyxy=xyxy, score=score, source=source, range_m=range_m),
            depth.take(alone),
        ]
    )


def tiles_to_see(
    tiles: Sequence[Tile], proposals: Boxes, x_s: Float32Array | None, choice: TileChoice
) -> list[Tile]:
    """The tiles the camera is shown (`GuidedConfig.tiles`): all (band: a frame that has no
    band sees every tile); the fewest that hold every proposal whole (proposed,
    `covering_tiles`); those and the ones holding a LiDAR return, x_s > 0 (seen; all of them
    where there is no depth image to say). In the tiles' order."""
    if choice == "auto":
        raise UsageError("tiles_to_see needs GuidedConfig.resolved (tiles is auto)")
    if choice in ("all", "band") or (choice == "seen" and x_s is None):
        return list(tiles)
    kept = set(covering_tiles(tiles, proposals.xyxy))
    if choice == "seen" and x_s is not None:
        kept |= {(x0, y0, x1, y1) for x0, y0, x1, y1 in tiles if (x_s[y0:y1, x0:x1] > 0).any()}
    return [t for t in tiles if t in kept]


COVER_MARGIN_PX = 64.0
"""How far inside a tile's inner borders (those not on the image's edge) a proposal must lie for
the tile to hold it whole: the detector's box of the person may reach past the proposal's, and a
box cut by an inner border is dropped (`tiling.from_tile`). Measured on nuScenes scene-0523 and
simulated seeds 900-901 (BENCHMARKS.md "Six cameras"; docs/experiments.md): 16 px lost one more
true track box on each than 64 px (234 tiles for 240 images against 224)."""


def covering_tiles(tiles: Sequence[Tile], boxes: FloatArray) -> list[Tile]:
    """The fewest tiles (greedy set cover, in tile order on ties) such that each proposal box
    (K, 4) lies whole in one of them, `COVER_MARGIN_PX` inside its inner borders; a
    proposal no tile holds whole (wider or taller than a tile) is seen in every tile it
    overlaps. In the tiles' order."""
    if len(tiles) == 0 or len(boxes) == 0:
        return []
    t = np.asarray(tiles, np.float64)
    right, bottom = t[:, 2].max(), t[:, 3].max()
    m = COVER_MARGIN_PX
    lo_x = np.where(t[:, 0] > 0, t[:, 0] + m, -np.inf)
    lo_y = np.where(t[:, 1] > 0, t[:, 1] + m, -np.inf)
    hi_x = np.where(t[:, 2] < right, t[:, 2] - m, np.inf)
    hi_y = np.where(t[:, 3] < bottom, t[:, 3] - m, np.inf)
    b = boxes[:, None, :]
    holds = (b[..., 0] >= lo_x) & (b[..., 1] >= lo_y) & (b[..., 2] <= hi_x) & (b[..., 3] <= hi_y)
    overlaps = (
        (b[..., 0] < t[:, 2])
        & (b[..., 2] > t[:, 0])
        & (b[..., 1] < t[:, 3])
        & (b[..., 3] > t[:, 1])
    )
    chosen = np.asarray(overlaps[~holds.any(axis=1)].any(axis=0))  # where no tile holds one
    left = holds.any(axis=1) & ~(holds & chosen).any(axis=1)
    while left.any():
        best = int(np.argmax(holds[left].sum(axis=0)))
        chosen[best] = True
        left &= ~holds[:, best]
    return [tiles[int(i)] for i in np.flatnonzero(chosen)]
