"""Multi-pedestrian tracker of one camera: Kalman filters fusing RGB boxes, depth boxes and
optical flow; IoU association with Mahalanobis gating and Hungarian assignment.

Per frame (`Tracker.update`):
1. predict every live track to the frame's stamp (dt from the stamps);
2. optical flow, measured in each track's box of the previous frame, updates its velocity;
3. the association rounds (`Tracker.rounds`, one list of (boxes, tracks, IoU floor, buffer)
   steps as ByteTrack composes its costs): strong RGB boxes, weak RGB boxes, depth boxes
   (a track an RGB box updated can take a depth box too: both sensors update its filter,
   the track is FUSED), the strong RGB and depth boxes left on buffered IoU, weak depth
   boxes (LiDAR clusters under the detection gate: they keep a track, never start one);
   each matched track is updated with its box (Hungarian assignment, IoU cost, gated);
4. each RGB box no track took is paired with a free depth box it overlaps, and starts a track
   when its score, combined with its pair's, reaches `birth_score` (reported at once when it
   reaches `confirm_score`, else after `min_hits`); the other free depth boxes start
   depth-only tracks, reported once an RGB box confirms them or the caller does (`confirm`:
   `track.camera` weighs their 3D size and speed);
5. tracks that got no box coast (PREDICTED, their score decaying per missed frame) and are
   deleted after `max_age_s` without a box.

Call order for optical flow: `last_boxes()` (each live track's box in the previous frame:
where flow features are picked in the previous image) -> measure flow between the previous
and the current image -> `update(stamp_ns, rgb, depth, flow)`. `predict(stamp_ns)` may be
called first (it is idempotent per stamp) when the flow stage wants the predicted boxes of the
current frame (`predicted_boxes()`), e.g. to search around them. With `track.flow.BoxFlow`:

    boxes = tracker.last_boxes()                      # {track_id: (4,) xyxy}, previous frame
    ids = list(boxes)
    dt_s = (stamp_ns - tracker.stamp_ns) / NS_PER_S      # tracker.stamp_ns: None on frame one
    v, ok = box_flow.velocities(prev_rgb, rgb, np.array([boxes[i] for i in ids]), dt_s)
    flow = {i: (v[k, 0], v[k, 1]) for k, i in enumerate(ids) if ok[k]}
    tracks = tracker.update(stamp_ns, detections.rgb, detections.depth, flow)
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy.optimize import linear_sum_assignment  # type: ignore[import-untyped]

from mcaptools.boxes import (
    areas,
    clip_to_image,
    either_right,
    intersections,
    iou_matrix,
    pair_box,
)
from mcaptools.errors import UsageError
from mcaptools.track.kalman import BoxFilter, BoxFilterFactory, KalmanConfig
from mcaptools.types import BoolArray, Boxes, BoxSource, FloatArray, IntArray
from mcaptools.units import NS_PER_S

CHI2_4DOF_99 = 13.2767
"""99% quantile of chi-square with 4 degrees of freedom (a box observation)."""


@dataclass(frozen=True)
class TrackerConfig:
    """Every threshold of the tracker (frames are update calls; scores in [0, 1])."""

    high_score: float = 0.5
    """RGB boxes at or above this score take part in the first association round."""
    low_score: float = 0.1
    """RGB boxes in [low_score, high_score) take part only in the second (ByteTrack) round;
    below it they are dropped."""
    birth_score: float = 0.5
    """An unmatched RGB box starts a track only at or above this score (calibrated: 0.5 is
    every first-round box; 0.6 lost 0.003-0.007 of recall on the sweep below)."""
    confirm_score: float = 0.7
    """A track born of an RGB box at or above this score is reported at once, from its first
    frame (as ByteTrack activates confident boxes); a weaker one waits for `min_hits`. Scores
    are calibrated (`detect/calibration.py`: the precision measured at that score), so the same
    thresholds hold for every detector; 1.01 turns immediate reports off. Swept with
    `max_reported_coast_s` (then in frames) on simulated logs (seeds 300-301, day and night, 160
    frames; docs/history.md "Tracker rules as they came in": "Tracks that keep what detections
    find"): 0.7 keeps tracks recall at 0.98-1.02x the detections' for the bundled SSDLite and
    the tests' YOLOv8 alike, at a higher precision; 0.8 keeps 0.88-0.90x, 0.9 0.87-0.91x."""
    min_iou: float = 0.2
    """First round: a track and an RGB box are paired only if their IoU is at least this."""
    low_score_min_iou: float = 0.5
    """Second round (low-score RGB boxes): the stricter IoU floor; 1.0 disables the round
    (MOT17-mini: the round gains 4 true positives, IDF1 0.607 vs 0.601)."""
    depth_min_iou: float = 0.2
    """A track and a depth box are paired only if their IoU is at least this."""
    mahalanobis_gate: float = math.inf
    """Squared Mahalanobis distance above which a box cannot update a track (inf: no gate;
    `CHI2_4DOF_99` is the classic DeepSORT-like choice). Off by default: on MOT17-mini it
    changed nothing, and it splits a track when occlusion halves its box (the box is within
    the IoU floor but many sigmas away in height: the track coasts and a second id is born)."""
    min_hits: int = 2
    """Frames with an update a track not born confirmed (`confirm_score`) needs before it is
    reported. 1 scores higher on
    MOT17-mini (IDF1 0.68 vs 0.61: its 4-8 frame sequences make a track's first frame
    12-25% of it), but on the full MOT17 detection files a one-hit track then coasts
    `max_age_s` as PREDICTED: 2 costs one frame of latency and keeps those out."""
    min_rgb_hits: int = 1
    """Frames with an RGB update a track needs before it is reported: depth-only tracks stay
    tentative until the camera confirms them (a lone depth box is never a pedestrian)."""
    max_age_s: float = 3.0
    """Seconds a confirmed track coasts (reported PREDICTED while `max_reported_coast_s`
    allows) without a box before it is deleted: ByteTrack's track buffer of 30 frames, which
    it scales by the frame rate, here in time (1 s at 30 Hz there; 3 s as this tracker had
    at 10 Hz; not measurable on MOT17-mini)."""
    max_reported_misses: int | None = 1
    """A coasting track is reported (PREDICTED) for at most this many consecutive missed
    frames (and `max_reported_coast_s`), and kept alive (for re-association) up to
    `max_age_s`; None: reported throughout. Measured (benchmarks/track.py data): on the
    simulated day/night logs, whose detections are sparse, reporting throughout gave 266
    false positives and MOTA -0.332, 3 gives 35 and 0.007 (HOTA 0.069 -> 0.102); MOT17-mini
    is unchanged (IDF1 0.607 -> 0.605). With calibrated scores and `confirm_score` 0.7 (the
    sweep above), 1 instead of 3: tracks precision 0.725 -> 0.798 for the YOLOv8 and 0.794 ->
    0.830 for SSDLite, recall -0.003 and -0.019: a coasting box is seldom still on its
    pedestrian a second frame later. At 30 Hz too: on MOT17-mini (camera only, bundled
    SSDLite) four frames (0.15 s) instead of one gave tracks 233 TP / 74 FP against 230 / 66."""
    max_reported_coast_s: float | None = 0.15
    """...and for at most this many seconds since its last box: a coasting box's error grows
    with the time since it was last seen, and at 2 Hz (nuScenes keyframes) one missed frame
    is half a second, after which the box is seldom on its pedestrian (scene-0523, bundled
    SSDLite, IoU 0.3: 1 of 33 such boxes). 0.15 s keeps the one frame of 10 Hz logs whatever
    the stamps' jitter; None: no limit in time."""
    report_detection_box: bool = True
    """A track a box updated in this frame is reported with that box (the RGB one when both
    sensors saw it), not with the filter's estimate; a coasting track with the estimate.
    Measured (benchmarks/paper_table.py data, simulated seeds 100-101 day and night, KITTI
    object and nuScenes; docs/history.md "Tracker rules as they came in": "Track boxes and
    scores"): LAMR of the tracks 51.9% -> 47.9% with the tests' YOLOv8, 80.3% -> 79.5% with
    SSDLite (recall 0.604 -> 0.625 at precision 0.819 -> 0.843 for the YOLOv8): the estimate
    lags a walking pedestrian by a few pixels, and at IoU 0.5 a small one is lost by them."""
    coast_score_decay: float = 0.3
    """A coasting (PREDICTED) track is reported with its last score times this per missed
    frame: the longer nothing sees it, the less sure its box is. Calibrated as the detectors'
    scores are: on the calibration logs (simulated seeds 300-303, day and night, 40 frames),
    17 of 74 coasting boxes lay on a pedestrian (bundled SSDLite 13 of 42, the tests' YOLOv8 4
    of 32) after a mean last score of 0.81: 0.23 / 0.81 = 0.28, so 0.3 (0.8 before;
    paper-table LAMR of the tracks 69.5% -> 68.7% with SSDLite, 46.4% -> 45.7% with the
    YOLOv8, the same boxes: docs/history.md "Tracker rules as they came in": "Coasting scores,
    and pairs born together")."""
    tentative_max_age: int = 1
    """Missed frames a track not yet confirmed survives. ByteTrack's 0 kills a depth-only track
    at the first scan in which its far or sparse pedestrian makes no cluster, before the
    LiDAR-only checks can confirm it; 1 (docs/history.md "Tracker rules as they came in"):
    paper-table Kalman LAMR 71.9% -> 71.0% with the bundled detector (by day 65.9 -> 64.0,
    tracks precision 0.781 -> 0.792), unchanged with the YOLOv8 (46.9%), the samples and KITTI
    raw unchanged; 2 measured the same as 1."""
    repeat_overlap: float = 0.75
    """A reported track box that lies mostly (this share of the smaller box) in a better-scored
    one at the same range (`repeat_range_gap_m`) is the same pedestrian seen twice (a camera box
    of the upper body beside one of the whole person, each starting a track) and is not written
    (`same_pedestrian`; the track lives on). Measured on the paper-table logs (docs/history.md
    "Tracker rules as they came in": "A pair's box reaches the LiDAR's ground, one pedestrian
    one track"): night false track boxes 16 -> 12, no true one lost; 0.6 and 0.7 lose a true one
    on the day sample, 0.9 removes two of the four. 1.01: off."""
    repeat_range_gap_m: float = 1.0
    """Most range difference (m) of a repeat: the LiDAR tells a pedestrian behind another
    from the same one twice. 0.5-2.0 measured the same."""
    repeat_without_range: bool = True
    """Two boxes neither of which has a LiDAR range (camera-only logs; no return in either)
    are taken for one pedestrian when one lies in the other by `repeat_overlap`: nothing
    tells a pedestrian behind another from an upper-body box, and upper-body boxes are the
    more common. Of two such, the one written in the frame before stays written
    (`same_pedestrian`'s `first`). Measured on MOT17-mini (docs/history.md "Repeats where no
    LiDAR tells"): the bundled SSDLite's tracks MOTA 0.198 -> 0.281, false boxes 95 -> 66,
    true ones 238 -> 230 of 440 (pedestrians behind others), LAMR 80.5% -> 79.1%; the tests'
    YOLOv8 MOTA 0.560 -> 0.584, LAMR 68.0% -> 59.4%. False: a box without a range is
    never a repeat."""
    feet_from_lidar: bool = True
    """A track the LiDAR saw in the previous frame that only the camera sees now is reported
    with the camera's box taken down to the bottom the filter predicts (`pair_box`): where the
    LiDAR put the feet a frame ago, when the camera's box of this frame stops at the knees (dark
    legs; the scan made no cluster of him this time). Measured (docs/history.md "Tracker rules as
    they came in": "The feet the LiDAR saw a frame ago"): night Kalman LAMR 58.3% -> 57.4% with
    the bundled SSDLite, 40.7% -> 38.0% with the tests' YOLOv8; by day, the samples and KITTI
    raw unchanged. Tracks the LiDAR never saw (camera-only logs) are untouched. The pipeline's
    lag (`track.lag.LaggedTracks`) does the same a frame the other way: a held camera box is
    taken down to the feet the LiDAR gave the track in the next frame (docs/history.md "Tracker
    rules as they came in": "The feet the LiDAR sees a frame later; optical flow gated")."""
    feet_max_gap_s: float = 0.2
    """...and only where the previous frame is at most this long ago (s; the lag's feet of
    the next frame the same): the filter's bottom is where the feet were then, and half a
    second later (nuScenes keyframes, 2 Hz) the pedestrian has walked out of it. Measured
    (benchmarks/ablation.py, simulated seeds 900-901 at 2 Hz): tracks 49 TP / 7 FP with the
    limit, 49 / 9 without (bundled SSDLite), 74 / 2 and 73 / 5 (the YOLOv8); 10 Hz and
    scene-0523 unchanged."""
    min_in_view: float = 0.5
    """A track box with less than this share of its area inside the image is not reported
    (`in_view`: the pedestrian has left the view, and a coasting estimate runs on past the
    edge); the rest are clipped to the image. Measured (docs/history.md "Tracker rules as they
    came in": "Tracks that left the view"): 3 false track boxes fewer by day with either
    detector, no true one lost. 0: off (boxes still clipped)."""
    buffer: float = 0.3
    """A last association round, buffered IoU (Yang et al., "Hard to track objects with
    irregular motions...", C-BIoU, 2023): the tracks no box updated in this frame and the boxes
    left (strong camera boxes, then depth boxes) are paired on the IoU of both boxes grown by
    this share of their width and height on each side, at the same IoU floors. A track one frame
    old has no velocity yet and the flow often gives none (a dark or fast pedestrian: LK's
    points fail the forward-backward check), so its predicted box stays where it was born while
    the pedestrian walks on. Measured (docs/history.md "Tracker rules as they came in": "A last,
    buffered association round"): the night sample's tracks 8 -> 9 of 29 true boxes with the
    bundled SSDLite (a pedestrian leaving the image at 29 px a frame), 6 -> 3 false ones with
    the tests' YOLOv8; the bundled SSDLite's paper table unchanged, MOT17-mini MOTA 0.195 ->
    0.198. 0: off."""
    buffer_per_s: float = 2.5
    """...grown further where frames are far apart: the buffer is at least this times the
    seconds since the previous frame (0.3 at 10 Hz, as `buffer`; 1.5 at 2 Hz, where a
    pedestrian walks 0.7 m, 100-300 px near the camera, between nuScenes keyframes and a
    track's prediction has had half a second to drift). scene-0523 (bundled SSDLite, IoU
    0.3): tracks 19 TP / 18 FP -> 22 / 21, IDF1 0.103 -> 0.197, identity switches 10 -> 8;
    the 2 Hz simulated logs (seeds 100-101, day and night, 12 frames) 30 / 0 -> 29 / 1; 10 Hz
    and faster unchanged (2.5 x 0.1 s < 0.3). 0 (and `buffer` 0): the round off."""
    ground_gate_m: float = 0.5
    """The ground round (the last one, where the caller says where each box stands in the
    world: `Ground`): a track and a box whose places (each box's centre at its LiDAR range,
    through the log's odometry) are at most this far apart (m),
    plus `ground_walk_mps` times the seconds since the track's was measured, are the same
    pedestrian, when their boxes' heights at their ranges agree (`ground_size_ratio`). Image
    IoU is what frames far apart lose: at 2 Hz a pedestrian the vehicle drives towards grows
    from 114 to 338 px tall in four keyframes (nuScenes scene-0523), a new id each, while
    over the ground (the log's odometry) he has moved less than a metre. Measured
    (benchmarks/ablation.py; scene-0523 at IoU 0.3, simulated seeds 900-901 never tuned on):
    scene-0523's tracks with the bundled SSDLite 22 TP / 20 FP, IDF1 0.198, 8 identity
    switches without the rounds -> 22 / 24, 0.256, 2 with them; with the YOLOv8 of the
    tests 46 / 18, 0.503, 9 -> 46 / 18, 0.573, 4; simulated 2 Hz tracks LAMR 48.0% -> 43.1%
    (bundled), 7.8% -> 7.2% (YOLOv8), 10 Hz unchanged. 0 (and `ground_walk_mps` 0): off."""
    ground_walk_mps: float = 1.5
    """...plus this walking speed (m/s) times the time since the track's place was measured:
    a brisk walk."""
    ground_max_gap_s: float = 1.0
    """A track whose place is older than this (s) takes no part in the ground round: two
    nuScenes keyframes, one missed."""
    ground_size_ratio: float = 1.5
    """Most ratio of the box's height times its range to the track's (both the LiDAR's
    ranges): the same pedestrian has the same height in metres."""
    kalman: KalmanConfig = field(default_factory=KalmanConfig)

    def __post_init__(self) -> None:
        if not 0.0 <= self.low_score <= self.high_score:
            raise UsageError(
                f"TrackerConfig: need 0 <= low_score ({self.low_score}) <= "
                f"high_score ({self.high_score})"
            )
        if not 0.0 <= self.coast_score_decay <= 1.0:
            raise UsageError(
                f"TrackerConfig.coast_score_decay must be in [0, 1], got {self.coast_score_decay}"
            )
        if not 0.0 <= self.min_in_view <= 1.0:
            raise UsageError(f"TrackerConfig.min_in_view must be in [0, 1], got {self.min_in_view}")
        if not self.repeat_overlap > 0 or not self.repeat_range_gap_m >= 0:
            raise UsageError(
                "TrackerConfig needs repeat_overlap > 0 and repeat_range_gap_m >= 0, got "
                f"{self.repeat_overlap}, {self.repeat_range_gap_m}"
            )
        if not self.buffer >= 0:
            raise UsageError(f"TrackerConfig.buffer must be >= 0, got {self.buffer}")
        ground = (self.ground_gate_m, self.ground_walk_mps, self.ground_max_gap_s)
        if not (min(ground) >= 0 and self.ground_size_ratio >= 1):
            raise UsageError(
                "TrackerConfig needs ground_gate_m, ground_walk_mps, ground_max_gap_s >= 0 and "
                f"ground_size_ratio >= 1, got {ground} and {self.ground_size_ratio}"
            )
        if not self.max_age_s >= 0:
            raise UsageError(f"TrackerConfig.max_age_s must be >= 0, got {self.max_age_s}")
        for name in ("min_hits", "min_rgb_hits", "tentative_max_age"):
            if getattr(self, name) < 0:
                raise UsageError(f"TrackerConfig.{name} must be >= 0, got {getattr(self, name)}")


# --- cost functions (small and composable, as ByteTrack's matching module) ---


def same_pedestrian(
    tracks: Boxes,
    min_overlap: float,
    max_range_gap_m: float,
    without_range: bool = False,
    first: BoolArray | None = None,
) -> BoolArray:
    """Which of a frame's track boxes repeat a better one: most of the box (the
    intersection over the smaller box's area at least `min_overlap`) lies in it, and the
    LiDAR puts both at one range (both ranges known, at most `max_range_gap_m` apart) or,
    with `without_range`, neither has a range (a box with a range and one without are never
    repeats of each other). The better one is the better-scored (ties: the earlier row),
    but among boxes without a range a row of `first` (the tracks written in the previous
    frame) goes before the others: else the written one of two flips with their scores, an
    identity switch each time (MOT17-04: 4). Ranged boxes keep the score order (the
    previous frame's first cost the paper table's night one true track box)."""
    xyxy, rng = tracks.xyxy, tracks.range_m
    smaller = np.maximum(np.minimum.outer(areas(xyxy), areas(xyxy)), 1e-9)
    inside = intersections(xyxy, xyxy) >= min_overlap * smaller
    known = rng > 0
    near = np.outer(known, known) & (np.abs(np.subtract.outer(rng, rng)) <= max_range_gap_m)
    if without_range:
        near |= np.outer(~known, ~known)
    same = inside & near
    kept: list[int] = []
    repeat = np.zeros(len(tracks), bool)
    preferred = ~known & (np.zeros(len(tracks), bool) if first is None else np.asarray(first))
    for i in np.lexsort((np.arange(len(tracks)), -tracks.score, ~preferred)):
        if kept and same[i, kept].any():
            repeat[i] = True
        else:
            kept.append(int(i))
    return repeat


def in_view(tracks: Boxes, width: int, height: int, min_share: float) -> Boxes:
    """The track boxes with at least `min_share` of their area inside the `width` x
    `height` image, clipped to it."""
    if not len(tracks):
        return tracks
    clipped = clip_to_image(tracks.xyxy, width, height)
    inside = areas(clipped)
    keep = (inside >= min_share * np.maximum(areas(tracks.xyxy), 1e-9)) & (inside > 0)
    return tracks.with_columns(xyxy=clipped).take(keep)


def iou_cost(a: FloatArray, b: FloatArray) -> FloatArray:
    """(N, M) 1 - IoU of boxes a (N, 4) and b (M, 4), xyxy."""
    return 1.0 - iou_matrix(a, b)


def buffered(xyxy: FloatArray, buffer: float) -> FloatArray:
    """(N, 4) boxes grown by `buffer` times their width and height on each side."""
    b = np.asarray(xyxy, np.float64).reshape(-1, 4)
    if buffer == 0:
        return b
    grow = (b[:, 2:] - b[:, :2]) * buffer
    return np.hstack([b[:, :2] - grow, b[:, 2:] + grow])


def gate(cost: FloatArray, allowed: np.ndarray) -> FloatArray:
    """`cost` with the pairs not `allowed` (bool, same shape) set to +inf."""
    return np.where(allowed, cost, np.inf)


def mahalanobis_allowed(
    filters: list[BoxFilter], boxes: FloatArray, source: BoxSource, threshold: float
) -> np.ndarray:
    """(N, M) bool: box j is within the squared-Mahalanobis `threshold` of filter i."""
    if math.isinf(threshold):
        return np.ones((len(filters), len(boxes)), bool)
    d2 = [f.box_distances(boxes, source) for f in filters]
    return np.asarray(d2, np.float64).reshape(len(filters), len(boxes)) <= threshold


def linear_assignment(cost: FloatArray, thresh: float) -> tuple[IntArray, IntArray, IntArray]:
    """Optimal assignment among the pairs with cost <= `thresh` (inf/nan: never).

    Minimises sum(cost - thresh) over the matched pairs: a pair is worth matching only while
    its cost is below the threshold, and no pair above it is ever matched. Returns matches
    (K, 2) [row, col], the unmatched rows and the unmatched columns.
    """
    cost = np.asarray(cost, np.float64)
    n, m = cost.shape
    allowed = np.isfinite(cost) & (cost <= thresh)
    matches = np.zeros((0, 2), np.int64)
    if n and m and allowed.any():
        # Pairs not allowed cost 0, as leaving both unmatched does: a full assignment of this
        # matrix, minus those pairs, is an optimal partial one.
        gain = np.where(allowed, cost - thresh, 0.0)
        rows, cols = linear_sum_assignment(gain)
        keep = allowed[rows, cols]
        matches = np.stack([rows[keep], cols[keep]], axis=1).astype(np.int64)
    unmatched_rows = np.setdiff1d(np.arange(n), matches[:, 0]).astype(np.int64)
    unmatched_cols = np.setdiff1d(np.arange(m), matches[:, 1]).astype(np.int64)
    return matches, unmatched_rows, unmatched_cols


# --- tracks ---


@dataclass
class Track:
    """One pedestrian hypothesis: its filter and its bookkeeping (mutable, tracker-private)."""

    track_id: int
    filter: BoxFilter
    last_box: FloatArray
    hits: int = 0
    rgb_hits: int = 0
    depth_hits: int = 0
    misses: int = 0
    confirmed: bool = False
    born_confirmed: bool = False
    """Born of a box strong enough to be reported at once (`TrackerConfig.confirm_score`)."""
    score: float = 0.0
    """The score of the frame's box; both sensors' (FUSED): `either_right` of theirs. A frame
    with no box keeps the last one (reported decayed)."""
    range_m: float = 0.0
    observed_box: FloatArray | None = None
    score_sum: float = 0.0
    """The sum of the frame scores of every update (for the track's mean score)."""
    score_floor: float = 0.0
    """Least score reported (`Tracker.confirm`: what the evidence that confirmed it is worth)."""
    seen_by: frozenset[BoxSource] = frozenset()
    """Sensors whose box updated the track in the current frame."""
    lidar_before: bool = False
    """A depth box updated the track in the previous frame (its filter holds the feet)."""
    seen_ns: int = 0
    """The stamp of the latest frame a box updated the track in (its birth's at first)."""
    spot: Spot | None = None
    """Where the LiDAR last put the track (`Ground`), measured at `spot_ns`."""
    spot_ns: int = 0
    spot_height_px: float = 0.0
    """The height of the box the spot was measured in."""
    ranged: bool = False
    """A box of the current frame with a LiDAR range updated the track."""

    def observe(self, box: FloatArray, source: BoxSource, score: float, range_m: float) -> None:
        """One box of the frame (the RGB one, if any, comes first; a depth box after it takes
        the reported box down to its feet, `pair_box`)."""
        self.filter.update_box(box, source)
        if not self.seen_by:
            self.observed_box = np.asarray(box, np.float64)
        elif source == BoxSource.DEPTH and self.observed_box is not None:
            self.observed_box = pair_box(self.observed_box, box)  # the camera's, to the feet
        if self.seen_by:
            self.score = either_right(self.score, score)
        else:
            self.score = score
        self.seen_by = self.seen_by | {source}
        if range_m > 0:
            self.range_m = range_m
            self.ranged = True

    @property
    def source(self) -> BoxSource:
        """FUSED / RGB / DEPTH by the sensors of this frame; PREDICTED when none saw it."""
        if len(self.seen_by) == 2:
            return BoxSource.FUSED
        if self.seen_by:
            return next(iter(self.seen_by))
        return BoxSource.PREDICTED


@dataclass(frozen=True)
class Spot:
    """Where what stands in a box is: the box's centre taken back to its LiDAR range, in the
    world (m), and that range (z-depth in the camera, m)."""

    world_m: FloatArray
    range_m: float


Ground = Callable[[FloatArray, FloatArray], list[Spot | None]]
"""Where each box (N, 4) xyxy of the frame at its range (N,) stands (None: no range, 0)."""


@dataclass(frozen=True)
class Round:
    """One association round of `Tracker.update`: the boxes of a pool still free, paired
    with the tracks no box of `source` has updated in this frame (`every_track`: also those
    a box of the other sensor has; else only those no box has) on IoU of boxes grown by
    `buffer` (`buffered`), at least `min_iou`, or on their places (`ground`)."""

    boxes: Literal["strong", "weak", "depth", "weak depth"]
    source: BoxSource
    every_track: bool
    min_iou: float
    buffer: float = 0.0
    ground: bool = False
    """Paired on their places in the world instead of IoU (`Tracker._associate_ground`)."""


class Pool:
    """The boxes of one kind in a frame, and which of them no round has taken yet."""

    def __init__(self, boxes: Boxes) -> None:
        self.boxes = boxes
        self.free = np.arange(len(boxes), dtype=np.int64)

    def left(self) -> Boxes:
        return self.boxes.take(self.free)


class Tracker:
    """Tracks the pedestrians of one camera. Ids count from 1 per instance, never reused."""

    def __init__(self, config: TrackerConfig | None = None) -> None:
        self.config = config or TrackerConfig()
        self._factory = BoxFilterFactory(self.config.kalman)
        self._tracks: list[Track] = []
        self._next_id = 1
        self._stamp_ns: int | None = None
        self._dt_s = 0.0
        """Seconds between the latest frame and the one before it."""
        self._ground: Ground | None = None
        """Where the latest frame's boxes stand (`update`'s `ground`)."""

    # --- the public calls, in frame order ---

    @property
    def stamp_ns(self) -> int | None:
        """The stamp of the latest frame (`predict` or `update`); None before the first."""
        return self._stamp_ns

    def last_boxes(self) -> dict[int, FloatArray]:
        """Each live track's (4,) xyxy estimate at the previous frame (not yet predicted)."""
        return {t.track_id: t.last_box.copy() for t in self._tracks}

    def predict(self, stamp_ns: int) -> dict[int, FloatArray]:
        """Advance every live track to `stamp_ns` (idempotent per stamp); the predicted boxes."""
        self._predict(stamp_ns)
        return self.predicted_boxes()

    def predicted_boxes(self) -> dict[int, FloatArray]:
        """Each live track's (4,) xyxy box at the latest `predict`/`update` stamp."""
        return {t.track_id: t.filter.box() for t in self._tracks}

    def update(
        self,
        stamp_ns: int,
        rgb: Boxes,
        depth: Boxes,
        flow: Mapping[int, tuple[float, float]] | None = None,
        weak_depth: Boxes | None = None,
        ground: Ground | None = None,
    ) -> Boxes:
        """One camera frame: RGB and depth boxes (xyxy, score, range_m), optional optical
        flow {track_id: (vx, vy) px/s}, weak depth boxes (the last round) and where the
        frame's boxes stand in the world (`Ground`: the ground rounds). Returns the confirmed
        tracks' boxes (track_id, xyxy, score, source FUSED/RGB/DEPTH/PREDICTED, range_m)."""
        cfg = self.config
        self._ground = ground
        self._predict(stamp_ns)
        for t in self._tracks:
            t.seen_by, t.ranged = frozenset(), False
        self._apply_flow(stamp_ns, flow or {})

        rgb = rgb.take(rgb.score >= cfg.low_score)
        high = rgb.score >= cfg.high_score
        pools = {
            "strong": Pool(rgb.take(high)),
            "weak": Pool(rgb.take(~high)),
            "depth": Pool(depth),
            "weak depth": Pool(weak_depth if weak_depth is not None else Boxes.empty()),
        }
        for step in self.rounds():
            pool = pools[step.boxes]
            tracks = [
                t
                for t in self._tracks
                if step.source not in t.seen_by and (step.every_track or not t.seen_by)
            ]
            if step.ground and ground is not None:
                left = self._associate_ground(tracks, pool.left(), step.source, ground)
            else:
                left = self._associate(tracks, pool.left(), step.source, step.min_iou, step.buffer)
            pool.free = pool.free[left]
        free_rgb = Boxes.concat([pools["strong"].left(), pools["weak"].left()])
        free_depth = pools["depth"].left()
        used = self._birth_rgb(free_rgb, free_depth)
        self._birth(free_depth.take(np.delete(np.arange(len(free_depth)), used)), BoxSource.DEPTH)
        if ground is not None:
            self._measure_spots(ground)

        self._count_hits_and_misses()
        self._prune()
        return self.report()

    def rounds(self) -> list[Round]:
        """The association rounds of a frame, in order (ByteTrack's composition of costs):
        1. strong RGB boxes (`high_score`) with every track, IoU >= `min_iou`;
        2. weak RGB boxes with the tracks left, IoU >= `low_score_min_iou` (1.0: no round);
        3. depth boxes with every track (a track an RGB box took can take one too: both
           sensors update its filter, FUSED), IoU >= `depth_min_iou`;
        4. and 5. the strong RGB, then the depth boxes left with the tracks left, on IoU of
           both grown by the buffer (`buffer`, at least `buffer_per_s` x the seconds since
           the previous frame; 0: no rounds);
        6. to 8. where the frame has a `Ground`: the strong RGB boxes left with the tracks
           left on their places in the world (`_associate_ground`); the depth boxes left
           with the tracks those moved (every track no depth box took: round 3 again); the
           depth boxes left with the tracks left, on their places;
        9. weak depth boxes (LiDAR clusters under the detection gate) with the tracks left,
           IoU >= `low_score_min_iou`: they keep a track, never start one."""
        cfg = self.config
        rgb, dep = BoxSource.RGB, BoxSource.DEPTH
        buffer = max(cfg.buffer, cfg.buffer_per_s * self._dt_s)
        steps = [Round("strong", rgb, True, cfg.min_iou)]
        if cfg.low_score_min_iou < 1.0:
            steps.append(Round("weak", rgb, False, cfg.low_score_min_iou))
        steps.append(Round("depth", dep, True, cfg.depth_min_iou))
        if buffer > 0:
            steps.append(Round("strong", rgb, False, cfg.min_iou, buffer))
            steps.append(Round("depth", dep, False, cfg.depth_min_iou, buffer))
        if self._ground is not None and cfg.ground_gate_m + cfg.ground_walk_mps > 0:
            steps.append(Round("strong", rgb, False, 0.0, ground=True))
            steps.append(Round("depth", dep, True, cfg.depth_min_iou))
            steps.append(Round("depth", dep, False, 0.0, ground=True))
        steps.append(Round("weak depth", dep, False, cfg.low_score_min_iou))
        return steps

    # --- the steps ---

    def _predict(self, stamp_ns: int) -> None:
        if self._stamp_ns is not None and stamp_ns < self._stamp_ns:
            raise UsageError(
                f"tracker: frame stamp {stamp_ns} ns is before the previous frame's "
                f"{self._stamp_ns} ns; feed each camera's frames in stamp order"
            )
        dt_s = 0.0 if self._stamp_ns is None else (stamp_ns - self._stamp_ns) / NS_PER_S
        if stamp_ns != self._stamp_ns:
            self._dt_s = dt_s
        for t in self._tracks:
            t.filter.predict(dt_s)
        self._stamp_ns = stamp_ns

    def _apply_flow(self, stamp_ns: int, flow: Mapping[int, tuple[float, float]]) -> None:
        by_id = {t.track_id: t for t in self._tracks}
        for track_id, velocity in flow.items():
            if track_id not in by_id:
                raise UsageError(
                    f"tracker: optical flow at {stamp_ns} ns for track {track_id}, which is "
                    f"not live (live: {sorted(by_id)}); measure flow in last_boxes()"
                )
            by_id[track_id].filter.update_flow(velocity)

    def _associate(
        self,
        tracks: list[Track],
        boxes: Boxes,
        source: BoxSource,
        min_iou: float,
        buffer: float = 0.0,
    ) -> IntArray:
        """Assign `boxes` to `tracks` and update the matched ones; the unmatched box indices."""
        if not tracks or not len(boxes):
            return np.arange(len(boxes), dtype=np.int64)
        predicted = np.array([t.filter.box() for t in tracks])
        allowed = mahalanobis_allowed(
            [t.filter for t in tracks], boxes.xyxy, source, self.config.mahalanobis_gate
        )
        cost = gate(iou_cost(buffered(predicted, buffer), buffered(boxes.xyxy, buffer)), allowed)
        matches, _, unmatched = linear_assignment(cost, 1.0 - min_iou)
        for i, j in matches:
            track = tracks[i]
            feet = (
                self.config.feet_from_lidar
                and self._dt_s <= self.config.feet_max_gap_s
                and track.lidar_before
                and not track.seen_by
            )
            track.observe(boxes.xyxy[j], source, float(boxes.score[j]), float(boxes.range_m[j]))
            if feet and source == BoxSource.RGB and track.observed_box is not None:
                # predicted[i]: the filter's prior, the track not yet updated in this frame
                track.observed_box = pair_box(track.observed_box, predicted[i])
        return unmatched

    def _associate_ground(
        self, tracks: list[Track], boxes: Boxes, source: BoxSource, ground: Ground
    ) -> IntArray:
        """Assign `boxes` to `tracks` on where the LiDAR puts both in the world: the tracks
        whose place is at most `ground_max_gap_s` old, a box whose place is within
        `ground_gate_m` + `ground_walk_mps` x that age of it and whose height times its
        range is within `ground_size_ratio` of the track's (cost: the distance over that
        gate); the unmatched box indices."""
        cfg, now = self.config, self._stamp_ns or 0
        tracks = [
            t
            for t in tracks
            if t.spot is not None and (now - t.spot_ns) / NS_PER_S <= cfg.ground_max_gap_s
        ]
        if not tracks or not len(boxes):
            return np.arange(len(boxes), dtype=np.int64)
        spots = ground(boxes.xyxy, boxes.range_m)
        heights = boxes.xyxy[:, 3] - boxes.xyxy[:, 1]
        cost = np.full((len(tracks), len(boxes)), np.inf)
        for i, t in enumerate(tracks):
            assert t.spot is not None
            gate_m = cfg.ground_gate_m + cfg.ground_walk_mps * (now - t.spot_ns) / NS_PER_S
            size = max(t.spot_height_px * t.spot.range_m, 1e-9)
            for j, spot in enumerate(spots):
                if spot is None or gate_m <= 0:
                    continue
                ratio = heights[j] * spot.range_m / size
                d_m = float(np.linalg.norm(spot.world_m - t.spot.world_m))
                if d_m <= gate_m and 1 / cfg.ground_size_ratio <= ratio <= cfg.ground_size_ratio:
                    cost[i, j] = d_m / gate_m
        matches, _, unmatched = linear_assignment(cost, 1.0)
        for i, j in matches:
            score, range_m = float(boxes.score[j]), float(boxes.range_m[j])
            tracks[i].observe(boxes.xyxy[j], source, score, range_m)
        return unmatched

    def _measure_spots(self, ground: Ground) -> None:
        """Where the LiDAR puts each track a box with a range updated (or started) in this
        frame."""
        seen = [t for t in self._tracks if t.ranged and t.observed_box is not None]
        if not seen:
            return
        boxes = np.array([t.observed_box for t in seen]).reshape(-1, 4)
        ranges = np.array([t.range_m for t in seen])
        for t, box, spot in zip(seen, boxes, ground(boxes, ranges), strict=True):
            if spot is not None:
                t.spot, t.spot_ns, t.spot_height_px = spot, self._stamp_ns or 0, box[3] - box[1]

    def _birth_rgb(self, rgb: Boxes, depth: Boxes) -> IntArray:
        """Starts tracks from the RGB boxes no track took, each with the free depth box it
        overlaps most (IoU >= `depth_min_iou`), if any: a box starts a track when its score,
        combined with its pair's (`either_right`), reaches `birth_score`, and the track is
        reported at once when that reaches `confirm_score`: a weak camera box the LiDAR confirms
        is a strong detection (the bundled detector's FUSED boxes are right as often as their
        combined score says, docs/history.md "Tracker rules as they came in": "More tracker
        variants"). Measured (the same table: "Coasting scores, and pairs born together"): the
        night sample's tracks 7 -> 8 of 29 true boxes (a pedestrian at the image's edge, camera
        0.50, LiDAR 0.93, in his only frame). Returns the indices of the depth boxes used."""
        cfg = self.config
        pairs = np.zeros((0, 2), np.int64)
        if len(rgb) and len(depth):
            pairs, _, _ = linear_assignment(iou_cost(rgb.xyxy, depth.xyxy), 1.0 - cfg.depth_min_iou)
        partner = dict(zip(pairs[:, 0].tolist(), pairs[:, 1].tolist(), strict=True))
        used = []
        for i in range(len(rgb)):
            j = partner.get(i)
            score = float(rgb.score[i])
            if j is not None:
                score = either_right(score, float(depth.score[j]))
            if score < cfg.birth_score:
                continue
            self._birth(rgb.take(np.array([i])), BoxSource.RGB)
            track = self._tracks[-1]
            if j is not None:
                track.observe(
                    depth.xyxy[j], BoxSource.DEPTH, float(depth.score[j]), float(depth.range_m[j])
                )
                track.born_confirmed = track.score >= cfg.confirm_score
                used.append(j)
        return np.array(used, np.int64)

    def _birth(self, boxes: Boxes, source: BoxSource) -> None:
        for j in range(len(boxes)):
            track = Track(self._next_id, self._factory.new(boxes.xyxy[j], source), boxes.xyxy[j])
            self._next_id += 1
            # The birth box is already in the filter: count it, do not update twice.
            track.seen_by = frozenset({source})
            track.observed_box = np.asarray(boxes.xyxy[j], np.float64)
            track.score = float(boxes.score[j])
            track.range_m = float(boxes.range_m[j])
            track.ranged = track.range_m > 0
            track.born_confirmed = (
                source == BoxSource.RGB and track.score >= self.config.confirm_score
            )
            self._tracks.append(track)

    def _count_hits_and_misses(self) -> None:
        cfg = self.config
        for t in self._tracks:
            t.last_box = t.filter.box()
            t.lidar_before = BoxSource.DEPTH in t.seen_by
            if not t.seen_by:
                t.misses += 1
                continue
            t.misses = 0
            t.seen_ns = self._stamp_ns or 0
            t.hits += 1
            t.score_sum += t.score
            t.rgb_hits += BoxSource.RGB in t.seen_by
            t.depth_hits += BoxSource.DEPTH in t.seen_by
            hits = t.hits >= cfg.min_hits or t.born_confirmed
            by_rgb = hits and t.rgb_hits >= cfg.min_rgb_hits
            t.confirmed = t.confirmed or by_rgb

    def _prune(self) -> None:
        cfg = self.config
        self._tracks = [
            t
            for t in self._tracks
            if (
                self._unseen_s(t) <= cfg.max_age_s
                if t.confirmed
                else t.misses <= cfg.tentative_max_age
            )
        ]

    def _unseen_s(self, t: Track) -> float:
        """Seconds since a box last updated `t` (0 in a frame one did)."""
        return ((self._stamp_ns or 0) - t.seen_ns) / NS_PER_S

    @staticmethod
    def _score(t: Track) -> float:
        """The frame's score, or the mean over the track's updates where that is higher: a
        causal Seq-NMS rescoring (Han et al., 2016), so a pedestrian seen strongly before and
        weakly now ranks with its history, and a lone weak box does not rise. LAMR of the
        tracks (the data of `TrackerConfig.report_detection_box`): YOLOv8 47.9% -> 46.9%,
        SSDLite 79.5% -> 79.1%; with `confirm_score` 0.5, 47.1% -> 46.1% and 78.0% -> 77.6%."""
        mean = t.score_sum / t.hits if t.hits else t.score
        return max(t.score, mean, t.score_floor)

    def cut_short(self) -> set[int]:
        """The live tracks a camera box started or updated that are still tentative: at the
        end of the log, those one more frame could have confirmed (a single-frame log's every
        camera track)."""
        return {t.track_id for t in self._tracks if not t.confirmed and t.rgb_hits > 0}

    def depth_only(self) -> dict[int, FloatArray]:
        """The tracks no RGB box has updated, not yet confirmed, that a depth box updated in
        this frame: {track_id: (4,) xyxy}. Their 3D evidence is the caller's to weigh
        (`confirm`): the tracker sees only boxes."""
        return {
            t.track_id: t.last_box.copy()
            for t in self._tracks
            if not t.confirmed and t.rgb_hits == 0 and BoxSource.DEPTH in t.seen_by
        }

    def tentative(self) -> Boxes:
        """The tracks not confirmed (not reported) that a box updated in this frame, each
        with that box, score, source and range: what `track.lag` reports for this frame if
        a later frame confirms them."""
        seen = [
            t for t in self._tracks if not t.confirmed and t.seen_by and t.observed_box is not None
        ]
        return Boxes.create(
            np.array([t.observed_box for t in seen]).reshape(-1, 4),
            score=[t.score for t in seen],
            track_id=[t.track_id for t in seen],
            source=[t.source for t in seen],
            range_m=[t.range_m for t in seen],
        )

    def confirm(self, track_id: int, score: float = 0.0) -> None:
        """Confirms a live track on other evidence than the camera's (a LiDAR-only track that
        kept a person's size and a walking speed): reported from this frame on, scored at
        least `score` (how often such evidence is right)."""
        for t in self._tracks:
            if t.track_id == track_id:
                t.confirmed = True
                t.score_floor = score
                return
        raise UsageError(f"tracker: cannot confirm track {track_id}, which is not live")

    def report(self) -> Boxes:
        """The confirmed tracks of the latest frame, as `update` returns them (with the
        tracks `confirm`ed since)."""
        frames, seconds = self.config.max_reported_misses, self.config.max_reported_coast_s
        shown = [
            t
            for t in self._tracks
            if t.confirmed
            and (frames is None or t.misses <= frames)
            and (seconds is None or self._unseen_s(t) <= seconds)
        ]

        def box(t: Track) -> FloatArray:
            if self.config.report_detection_box and t.seen_by and t.observed_box is not None:
                return t.observed_box
            return t.last_box

        return Boxes.create(
            np.array([box(t) for t in shown]).reshape(-1, 4),
            score=[self._score(t) * self.config.coast_score_decay**t.misses for t in shown],
            track_id=[t.track_id for t in shown],
            source=[t.source for t in shown],
            range_m=[t.range_m for t in shown],
        )
