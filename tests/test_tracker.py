"""The tracker as a specification: scripted scenarios on plain arrays, and properties of the
assignment and of the filter."""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from mcaptools.errors import UsageError
from mcaptools.track.kalman import (
    BoxFilterFactory,
    KalmanConfig,
    process_noise,
    xyxy_to_z,
    z_to_xyxy,
)
from mcaptools.track.tracker import (
    CHI2_4DOF_99,
    Ground,
    Spot,
    Tracker,
    TrackerConfig,
    in_view,
    linear_assignment,
    same_pedestrian,
)
from mcaptools.types import Boxes, BoxSource, FloatArray

FPS = 30.0
FRAME_NS = int(1e9 / FPS)
NONE = Boxes.empty()


def box(cx: float, cy: float, w: float = 40.0, h: float = 100.0) -> list[float]:
    return [cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2]


def rgb(*boxes: list[float], score: float = 0.9, range_m: float = 0.0) -> Boxes:
    n = len(boxes)
    return Boxes.create(
        np.array(boxes).reshape(-1, 4),
        score=[score] * n,
        source=[BoxSource.RGB] * n,
        range_m=[range_m] * n,
    )


def depth(*boxes: list[float], range_m: float = 12.0) -> Boxes:
    n = len(boxes)
    return Boxes.create(
        np.array(boxes).reshape(-1, 4),
        score=[0.7] * n,
        source=[BoxSource.DEPTH] * n,
        range_m=[range_m] * n,
    )


def centre(b: FloatArray) -> FloatArray:
    return np.asarray((b[:2] + b[2:]) / 2)


def ids(out: Boxes) -> set[int]:
    return {int(i) for i in out.track_id}


def run(tracker: Tracker, frames: Iterator[tuple[Boxes, Boxes]]) -> list[Boxes]:
    return [tracker.update(k * FRAME_NS, r, d) for k, (r, d) in enumerate(frames)]


# --- scripted scenarios ---


def test_two_pedestrians_crossing_keep_their_ids() -> None:
    speed = 300.0 / FPS  # px per frame, opposite directions, crossing at frame 30
    frames = [
        (rgb(box(200 + speed * k, 300), box(800 - speed * k, 315, h=110)), NONE) for k in range(60)
    ]
    outs = run(Tracker(), iter(frames))
    assert all(len(o) == 2 for o in outs[2:])
    # Each pedestrian, told apart by its height, keeps one id through the crossing ...
    heights = [o.xyxy[:, 3] - o.xyxy[:, 1] for o in outs[2:]]
    tall = {int(o.track_id[np.argmax(h)]) for o, h in zip(outs[2:], heights, strict=True)}
    short = {int(o.track_id[np.argmin(h)]) for o, h in zip(outs[2:], heights, strict=True)}
    assert len(tall) == len(short) == 1 and tall != short
    # ... and the one that started on the left ends on the right.
    assert (
        outs[5].track_id[np.argmin(outs[5].xyxy[:, 0])]
        == outs[55].track_id[np.argmax(outs[55].xyxy[:, 0])]
    )


def walker(k: int) -> list[float]:
    return box(100 + 6.0 * k, 400 + 1.0 * k)


def test_pedestrian_unseen_for_fewer_than_max_age_frames_keeps_its_id() -> None:
    cfg = TrackerConfig(max_age_s=10 / FPS, max_reported_misses=None, max_reported_coast_s=None)
    gap = range(20, 28)  # 8 < max_age missed frames
    tracker = Tracker(cfg)
    outs = run(tracker, iter((NONE if k in gap else rgb(walker(k)), NONE) for k in range(40)))
    assert ids(outs[10]) == ids(outs[39]) == {1}
    for k in gap:  # coasting: reported, PREDICTED, and where the walker really is
        assert list(outs[k].source) == [BoxSource.PREDICTED]
        assert np.abs(outs[k].xyxy[0] - walker(k)).max() < 5.0
    assert list(outs[30].source) == [BoxSource.RGB]


def test_a_coasting_track_is_reported_only_a_few_frames_but_keeps_its_id() -> None:
    cfg = TrackerConfig(max_age_s=10 / FPS, max_reported_misses=3)
    gap = range(20, 28)
    outs = run(Tracker(cfg), iter((NONE if k in gap else rgb(walker(k)), NONE) for k in range(40)))
    assert [len(outs[k]) for k in gap] == [1, 1, 1, 0, 0, 0, 0, 0]
    assert ids(outs[28]) == ids(outs[39]) == {1}, "seen again: the same id"


@pytest.mark.parametrize(
    ("rate_hz", "reported", "alive"),
    [
        # one missed frame written at 10 Hz (0.1 s), none at 2 Hz (0.5 s); the track lives
        # 3 s either way: 30 missed frames at 10 Hz, 6 at 2 Hz
        (10.0, [1, 0, 0], 30),
        (2.0, [0, 0, 0], 6),
    ],
)
def test_coasting_is_written_and_kept_by_the_time_since_the_last_box(
    rate_hz: float, reported: list[int], alive: int
) -> None:
    period_ns = int(1e9 / rate_hz)
    cfg = TrackerConfig()
    tracker = Tracker(cfg)
    for k in range(5):
        tracker.update(k * period_ns, rgb(walker(k)), NONE)
    outs = [tracker.update((5 + k) * period_ns, NONE, NONE) for k in range(alive)]
    assert [len(o) for o in outs[:3]] == reported
    assert len(tracker.last_boxes()) == 1, f"alive after {alive} missed frames"
    tracker.update((5 + alive) * period_ns, NONE, NONE)
    assert not tracker.last_boxes(), "deleted once max_age_s has passed"


def test_pedestrian_unseen_for_longer_than_max_age_gets_a_new_id() -> None:
    cfg = TrackerConfig(max_age_s=5 / FPS, max_reported_misses=None, max_reported_coast_s=None)
    gap = range(20, 27)  # 7 > max_age missed frames
    outs = run(Tracker(cfg), iter((NONE if k in gap else rgb(walker(k)), NONE) for k in range(40)))
    assert ids(outs[19]) == {1}
    assert ids(outs[20 + 5 - 1]) == {1}  # still coasting at its last allowed frame
    assert len(outs[20 + 5 + 1]) == 0  # then deleted
    assert ids(outs[39]) == {2}


def test_a_lone_depth_box_never_becomes_a_confirmed_track() -> None:
    outs = run(Tracker(), iter((NONE, depth(walker(k))) for k in range(60)))
    assert all(len(o) == 0 for o in outs)


def test_a_depth_track_that_an_rgb_box_confirms_is_reported_with_its_depth_id() -> None:
    frames = [(NONE if k < 10 else rgb(walker(k)), depth(walker(k))) for k in range(20)]
    outs = run(Tracker(), iter(frames))
    assert all(len(o) == 0 for o in outs[:10])
    assert ids(outs[11]) == ids(outs[19]) == {1}  # the depth track, not a new one
    assert list(outs[19].source) == [BoxSource.FUSED]
    assert outs[19].range_m[0] == pytest.approx(12.0)


def test_a_depth_only_track_is_reported_once_the_caller_confirms_it() -> None:
    tracker, outs, offered = Tracker(), [], []
    for k in range(8):
        outs.append(tracker.update(k * FRAME_NS, NONE, depth(walker(k))))
        candidates = tracker.depth_only()
        offered.append(set(candidates))
        if k == 4:
            tracker.confirm(1)
            outs[-1] = tracker.report()
    assert offered[:5] == [{1}] * 5 and offered[5:] == [set()] * 3  # confirmed: not offered
    assert [len(o) for o in outs] == [0, 0, 0, 0, 1, 1, 1, 1]
    assert list(outs[-1].source) == [BoxSource.DEPTH]
    with pytest.raises(UsageError, match="track 7, which is not live"):
        tracker.confirm(7)


def test_a_track_an_rgb_box_updated_is_never_offered_for_lidar_confirmation() -> None:
    tracker = Tracker(TrackerConfig(confirm_score=1.01))  # weak: waits for a second hit
    tracker.update(0, rgb(walker(0)), depth(walker(0)))
    assert tracker.depth_only() == {}
    tracker.update(FRAME_NS, NONE, depth(walker(1)))
    assert tracker.depth_only() == {}


def test_both_sensors_update_the_filter_and_the_track_is_fused() -> None:
    # The depth box sits 6 px right of the RGB box: the fused estimate lies between them,
    # nearer the RGB box (smaller noise).
    frames = [(rgb(box(300, 300)), depth(box(306, 300))) for _ in range(10)]
    estimate = TrackerConfig(report_detection_box=False)
    outs = run(Tracker(estimate), iter(frames))
    assert list(outs[-1].source) == [BoxSource.FUSED]
    assert outs[-1].score[0] == pytest.approx(1 - (1 - 0.9) * (1 - 0.7))  # both sensors' say
    cx = centre(outs[-1].xyxy[0])[0]
    assert 300 < cx < 303
    rgb_only = run(Tracker(estimate), iter((r, NONE) for r, _ in frames))
    assert centre(rgb_only[-1].xyxy[0])[0] == pytest.approx(300, abs=1e-6)
    # by default a fused track is reported with its camera box, the filter's estimate aside
    reported = run(Tracker(), iter(frames))
    np.testing.assert_allclose(reported[-1].xyxy[0], box(300, 300))
    assert list(reported[-1].source) == [BoxSource.FUSED]


def test_a_fused_track_reports_the_cameras_box_down_to_the_lidars_feet() -> None:
    legs_cut = box(300, 290, h=80)  # the camera sees the lit upper body: 250..330
    whole = box(300, 300, h=100)  # the LiDAR's cluster, dropped onto the ground: 250..350
    out = Tracker().update(0, rgb(legs_cut), depth(whole))
    assert list(out.source) == [BoxSource.FUSED]
    np.testing.assert_allclose(out.xyxy[0], [*legs_cut[:3], whole[3]])
    alone = Tracker().update(0, rgb(legs_cut), NONE)  # no LiDAR box: the camera's as it is
    np.testing.assert_allclose(alone.xyxy[0], legs_cut)


def test_the_feet_the_lidar_saw_a_frame_ago_stay_when_the_camera_box_stops_at_the_knees() -> None:
    whole = box(300, 300, h=100)  # both sensors: 250..350
    knees = box(300, 285, h=70)  # next frame the camera alone, to the knees: 250..320
    dt = 100_000_000
    for feet, bottom in [(True, None), (False, knees[3])]:
        tracker = Tracker(TrackerConfig(feet_from_lidar=feet))
        tracker.update(0, rgb(whole), depth(whole))
        predicted = tracker.predict(dt)
        out = tracker.update(dt, rgb(knees), NONE)
        assert list(out.source) == [BoxSource.RGB]
        expected = [*knees[:3], bottom if bottom is not None else predicted[1][3]]
        np.testing.assert_allclose(out.xyxy[0], expected)
        assert out.xyxy[0][3] > knees[3] + 20 or not feet  # down near the feet: 350
    # a track only the camera ever saw keeps the camera's box
    tracker = Tracker()
    tracker.update(0, rgb(whole), NONE)
    out = tracker.update(dt, rgb(knees), NONE)
    np.testing.assert_allclose(out.xyxy[0], knees)
    # half a second on (2 Hz, more than feet_max_gap_s) the feet of then are not his now
    tracker = Tracker()
    tracker.update(0, rgb(whole), depth(whole))
    out = tracker.update(500_000_000, rgb(knees), NONE)
    np.testing.assert_allclose(out.xyxy[0], knees)


def test_track_boxes_that_left_the_image_are_not_reported_the_rest_are_clipped() -> None:
    tracks = Boxes.create(
        np.array([[100, 50, 140, 150], [620, 50, 660, 150], [630, 50, 670, 150]], float),
        score=[0.9, 0.8, 0.7],
        track_id=[1, 2, 3],
    )
    shown = in_view(tracks, 640, 480, 0.5)  # track 2 half inside, track 3 a quarter
    assert shown.track_id.tolist() == [1, 2]
    np.testing.assert_allclose(shown.xyxy[1], [620, 50, 640, 150])
    assert in_view(tracks, 640, 480, 0.0).track_id.tolist() == [1, 2, 3]  # off: clipped only
    gone = Boxes.create(np.array([[700, 50, 740, 150]], float), score=[0.9], track_id=[4])
    assert len(in_view(gone, 640, 480, 0.0)) == 0  # nothing left inside
    with pytest.raises(UsageError, match="min_in_view"):
        TrackerConfig(min_in_view=1.5)


def test_a_track_box_inside_a_better_one_at_its_range_is_a_repeat() -> None:
    whole = box(300, 300)  # the whole pedestrian, 12 m
    upper = box(302, 280, w=36, h=60)  # a second box on his upper body
    beside = box(345, 300)  # a neighbour overlapping him by half
    tracks = Boxes.create(
        np.array([upper, whole, beside]), score=[0.8, 0.9, 0.7], range_m=[12.3, 12.0, 12.1]
    )
    assert same_pedestrian(tracks, 0.75, 1.0).tolist() == [True, False, False]
    behind = tracks.with_columns(range_m=[20.0, 12.0, 12.1])  # a pedestrian behind him
    assert not same_pedestrian(behind, 0.75, 1.0).any()
    unknown = tracks.with_columns(range_m=[0.0, 12.0, 12.1])  # one range: the LiDAR saw him
    assert not same_pedestrian(unknown, 0.75, 1.0, without_range=True).any()
    camera_only = tracks.with_columns(range_m=[0.0, 0.0, 0.0])  # nothing tells them apart
    assert same_pedestrian(camera_only, 0.75, 1.0, without_range=True).tolist() == [
        True,
        False,
        False,
    ]
    assert not same_pedestrian(camera_only, 0.75, 1.0, without_range=False).any()
    better_upper = tracks.with_columns(score=[0.95, 0.9, 0.7])  # the better one stays
    assert same_pedestrian(better_upper, 0.75, 1.0).tolist() == [False, True, False]
    written_before = np.array([True, False, False])  # the upper body's track was written
    assert same_pedestrian(camera_only, 0.75, 1.0, True, written_before).tolist() == [
        False,
        True,
        False,
    ]  # without a range the one written before stays
    assert same_pedestrian(tracks, 0.75, 1.0, True, written_before).tolist() == [
        True,
        False,
        False,
    ]  # with ranges the better-scored does
    assert not same_pedestrian(tracks, 1.01, 1.0).any()  # off
    for bad in ({"repeat_overlap": 0.0}, {"repeat_range_gap_m": -1.0}):
        with pytest.raises(UsageError, match="repeat_"):
            TrackerConfig(**bad)  # type: ignore[arg-type]


def test_an_updated_track_reports_its_box_a_coasting_one_the_estimate() -> None:
    """A walker whose box jitters: the reported box is the frame's box while boxes come, the
    filter's prediction once they stop."""
    jitter = [3.0, -2.0, 4.0, -3.0, 1.0, -4.0, 2.0, 0.0]
    frames = [(rgb(box(100 + 6.0 * k + j, 400)), NONE) for k, j in enumerate(jitter)]
    tracker, outs = Tracker(), []
    for k, (r, d) in enumerate([*frames, (NONE, NONE)]):
        outs.append(tracker.update(k * FRAME_NS, r, d))
    for (r, _), out in zip(frames, outs, strict=False):
        np.testing.assert_allclose(out.xyxy[0], r.xyxy[0])
    assert list(outs[-1].source) == [BoxSource.PREDICTED]
    coast = centre(outs[-1].xyxy[0])[0]
    assert 100 + 6.0 * 8 - 3 < coast < 100 + 6.0 * 8 + 3  # where the walker would be


def test_a_track_scores_its_mean_when_the_frame_box_is_weaker() -> None:
    scores = [0.9, 0.9, 0.55, 0.95]
    frames = [(rgb(walker(k), score=s), NONE) for k, s in enumerate(scores)]
    outs = run(Tracker(), iter(frames))
    assert [float(o.score[0]) for o in outs] == pytest.approx([0.9, 0.9, 2.35 / 3, 0.95])


def test_flow_moves_a_coasting_box_in_the_direction_of_the_flow() -> None:
    coast = TrackerConfig(max_reported_misses=None, max_reported_coast_s=None)
    tracker, still = Tracker(coast), Tracker(coast)
    for k in range(10):  # a standing pedestrian
        for t in (tracker, still):
            t.update(k * FRAME_NS, rgb(box(300, 300)), NONE)
    track_id = next(iter(tracker.last_boxes()))
    for k in range(10, 16):  # the detector loses it; flow says it walks right-up
        out = tracker.update(k * FRAME_NS, NONE, NONE, {track_id: (150.0, -60.0)})
        still_out = still.update(k * FRAME_NS, NONE, NONE)
    moved = centre(out.xyxy[0]) - centre(still_out.xyxy[0])
    assert moved[0] > 5.0 and moved[1] < -2.0
    assert list(out.source) == [BoxSource.PREDICTED]


def test_irregular_frame_times_use_dt_from_the_stamps() -> None:
    rng = np.random.default_rng(7)
    stamps = np.cumsum(rng.uniform(0.02, 0.15, 40))  # 7-50 Hz, frames dropped at random
    velocity = np.array([120.0, -40.0])  # px/s

    def truth(t: float) -> list[float]:
        return box(*(np.array([200.0, 500.0]) + velocity * t))

    tracker = Tracker(TrackerConfig(max_reported_coast_s=None))  # default: not written at 0.5 s
    for t in stamps[:30]:
        tracker.update(int(t * 1e9), rgb(truth(t)), NONE)
    # After half a second with no detection, the prediction is where the walker is.
    t_gap = stamps[29] + 0.5
    out = tracker.update(int(t_gap * 1e9), NONE, NONE)
    assert np.abs(centre(out.xyxy[0]) - centre(np.array(truth(t_gap)))).max() < 3.0


def test_stamps_out_of_order_are_refused() -> None:
    tracker = Tracker()
    tracker.update(10 * FRAME_NS, rgb(box(100, 100)), NONE)
    with pytest.raises(UsageError, match="stamp order"):
        tracker.update(5 * FRAME_NS, rgb(box(100, 100)), NONE)


def test_flow_for_a_track_that_is_not_live_is_refused() -> None:
    with pytest.raises(UsageError, match="track 7"):
        Tracker().update(0, NONE, NONE, {7: (1.0, 0.0)})


def test_low_score_boxes_keep_a_track_but_never_start_one() -> None:
    cfg = TrackerConfig(tentative_max_age=0, max_age_s=2 / FPS)
    low = [rgb(walker(k), score=0.3) for k in range(10)]
    assert all(len(o) == 0 for o in run(Tracker(cfg), iter((b, NONE) for b in low)))
    frames = [(rgb(walker(k)), NONE) for k in range(5)] + [(b, NONE) for b in low[5:]]
    outs = run(Tracker(cfg), iter(frames))
    assert ids(outs[-1]) == {1} and list(outs[-1].source) == [BoxSource.RGB]


def test_a_strong_box_wins_its_track_over_a_weak_box_on_the_same_pedestrian() -> None:
    """The rounds' order: the high-score round first. A strong and a weak box on one walker
    (IoU 0.6 to each other) keep one id, and the track follows the strong box; were the weak
    round first, it would take the track and the strong box would start a second one."""
    frames = [(rgb(walker(k)), NONE) for k in range(5)]
    for k in range(5, 15):
        strong = rgb(walker(k), score=0.9)
        weak = rgb(np.add(walker(k), [0, 15, 0, 15]).tolist(), score=0.3)  # IoU 0.74 to strong
        frames.append((Boxes.concat([weak, strong]), NONE))
    outs = run(Tracker(), iter(frames))
    assert all(ids(o) == {1} for o in outs[1:]), [ids(o) for o in outs]
    np.testing.assert_allclose(outs[-1].xyxy[0], walker(14), atol=1.0)
    assert outs[-1].score[0] == pytest.approx(0.9)


def test_the_weak_round_keeps_a_track_only_within_its_stricter_iou() -> None:
    """A weak box (below high_score) updates an unmatched track only at IoU >= 0.5: at IoU
    0.23 (above the strong round's 0.2) the track coasts, PREDICTED; at 0.74 it is seen, RGB."""
    cfg = TrackerConfig(max_reported_misses=None, max_reported_coast_s=None)
    for shift_px, source in ((25.0, BoxSource.PREDICTED), (6.0, BoxSource.RGB)):
        frames = [(rgb(box(300, 300)), NONE) for _ in range(5)]
        frames.append((rgb(box(300 + shift_px, 300), score=0.3), NONE))
        outs = run(Tracker(cfg), iter(frames))
        assert ids(outs[-1]) == {1} and list(outs[-1].source) == [source], shift_px


def test_the_iou_floor_refuses_a_box_too_far_from_the_prediction() -> None:
    """A strong box at IoU 0.14 with the track's prediction (< min_iou 0.2) does not update
    it: the track coasts and the box starts a new id; at IoU 0.33 it updates the track (the
    buffered round off: the next test)."""
    cfg = TrackerConfig(
        max_reported_misses=None,
        max_reported_coast_s=None,
        min_hits=1,
        buffer=0.0,
        buffer_per_s=0.0,
    )
    for shift_px, expected in ((30.0, {1, 2}), (20.0, {1})):
        frames = [(rgb(box(300, 300)), NONE) for _ in range(5)]
        frames.append((rgb(box(300 + shift_px, 300)), NONE))
        outs = run(Tracker(cfg), iter(frames))
        assert ids(outs[-1]) == expected, shift_px


def test_the_buffered_round_keeps_a_young_track_on_its_pedestrian() -> None:
    """A pedestrian seen in one frame is 30 px on in the next (IoU 0.14 with his track's
    prediction, which has no velocity yet: under min_iou 0.2). The last round, both boxes
    grown by 0.3 of their size on each side (IoU 0.36), keeps his id, whether the camera or
    the LiDAR sees him now; without it the camera's box starts a second track and the
    LiDAR's is left to a tentative one. A box 60 px on (IoU 0.03 grown) is someone else."""
    born = (rgb(box(300, 300)), depth(box(300, 300)))
    for shift_px, buffer, by_camera, by_lidar in (
        (30.0, 0.3, {1: BoxSource.RGB}, {1: BoxSource.DEPTH}),
        (30.0, 0.0, {1: BoxSource.PREDICTED, 2: BoxSource.RGB}, {1: BoxSource.PREDICTED}),
        (60.0, 0.3, {1: BoxSource.PREDICTED, 2: BoxSource.RGB}, {1: BoxSource.PREDICTED}),
    ):
        moved = box(300 + shift_px, 300)
        for now, expected in (((rgb(moved), NONE), by_camera), ((NONE, depth(moved)), by_lidar)):
            cfg = TrackerConfig(buffer=buffer, buffer_per_s=0.0)
            out = run(Tracker(cfg), iter([born, now]))[-1]
            got = dict(zip(out.track_id.tolist(), out.source.tolist(), strict=True))
            assert got == expected, (shift_px, buffer, now)


@pytest.mark.parametrize(("rate_hz", "same_id"), [(2.0, True), (10.0, False)])
def test_the_buffered_round_grows_with_the_time_between_frames(
    rate_hz: float, same_id: bool
) -> None:
    """A pedestrian seen once, 60 px on in the next frame (no overlap with his track's
    prediction, which has no velocity yet): half a second later (2 Hz, nuScenes keyframes)
    that is a walk and the buffer, 2.5 x 0.5 s = 1.25 of the boxes' size, keeps his id; a
    tenth of a second later (10 Hz, buffer 0.3) it is someone else."""
    period_ns = int(1e9 / rate_hz)
    tracker = Tracker()
    tracker.update(0, rgb(box(300, 300)), NONE)
    out = tracker.update(period_ns, rgb(box(360, 300)), NONE)
    assert (ids(out) == {1}) == same_id, ids(out)


def test_the_rounds_are_the_configured_steps_in_order() -> None:
    """The association rounds as one list: at 2 Hz the buffered ones grow to 2.5 x 0.5 s;
    `low_score_min_iou` 1.0 and a zero buffer take their rounds out."""
    tracker = Tracker()
    tracker.update(0, NONE, NONE)
    tracker.update(500_000_000, NONE, NONE)
    steps = [(r.boxes, r.every_track, r.min_iou, r.buffer) for r in tracker.rounds()]
    assert steps == [
        ("strong", True, 0.2, 0.0),
        ("weak", False, 0.5, 0.0),
        ("depth", True, 0.2, 0.0),
        ("strong", False, 0.2, 1.25),
        ("depth", False, 0.2, 1.25),
        ("weak depth", False, 0.5, 0.0),
    ]
    fewer = Tracker(TrackerConfig(low_score_min_iou=1.0, buffer=0.0, buffer_per_s=0.0))
    assert [r.boxes for r in fewer.rounds()] == ["strong", "depth", "weak depth"]


def ground_from(camera_z_m: float) -> Ground:
    """A camera at (0, 0, `camera_z_m`) in the world looking along +z (f = 1000 px, centre
    (500, 500)): where a box's centre stands at its range."""

    def spots(boxes: FloatArray, ranges: FloatArray) -> list[Spot | None]:
        out: list[Spot | None] = []
        for b, r in zip(np.asarray(boxes).reshape(-1, 4), ranges, strict=True):
            x = ((b[0] + b[2]) / 2 - 500) * r / 1000
            out.append(None if r <= 0 else Spot(np.array([x, 0.0, r + camera_z_m]), float(r)))
        return out

    return spots


SEEN = box(800, 500, 40, 100)
"""A pedestrian 6 m to the side at 20 m, 1.8 m tall, from a camera at the world's origin."""


@pytest.mark.parametrize(
    ("second", "same_id"),
    [
        (box(951, 500, 60, 150), True),  # 6.7 m nearer (13.3 m): him, where he stood
        (box(951, 500, 80, 250), False),  # as far, but 2.5 m tall at his range
        (box(1071, 500, 60, 150), False),  # as tall at his range, but 1.6 m across
    ],
)
def test_the_ground_round_keeps_an_id_that_iou_loses_at_2_hz(
    second: list[float], same_id: bool
) -> None:
    """Half a second after a pedestrian is seen at 20 m, the vehicle has driven 6.7 m
    towards him: his box is 150 px tall and 151 px on, it overlaps his track's neither
    as it is nor buffered. Where the LiDAR puts both (the ground round) he has not moved:
    same id. A box whose height at its range is another's, or one 1.6 m away, is someone
    else; without the ground (a camera-only log) the new box is someone else."""
    for with_ground in (True, False):
        tracker = Tracker()
        first_ground = ground_from(0.0) if with_ground else None
        tracker.update(0, rgb(SEEN, range_m=20.0), NONE, ground=first_ground)
        now = ground_from(6.7) if with_ground else None
        out = tracker.update(500_000_000, rgb(second, range_m=13.3), NONE, ground=now)
        expected = {1} if same_id and with_ground else {2}
        assert ids(out) == expected, (with_ground, second)


def test_the_ground_gate_grows_with_the_time_since_the_place_was_measured() -> None:
    """1.2 m from where he was: a walk after 0.5 s (gate 0.5 + 1.5 x 0.5 = 1.25 m), someone
    else after 0.2 s (0.8 m); a place older than ground_max_gap_s takes no part (IoU
    rounds off: only the ground round can pair them)."""
    moved = box(860, 500, 40, 100)  # 60 px at 20 m: 1.2 m across
    cases = [(500_000_000, 1.0, True), (200_000_000, 1.0, False), (500_000_000, 0.4, False)]
    for dt_ns, max_gap_s, same_id in cases:
        config = TrackerConfig(ground_max_gap_s=max_gap_s, buffer=0.0, buffer_per_s=0.0)
        tracker = Tracker(config)
        tracker.update(0, rgb(SEEN, range_m=20.0), NONE, ground=ground_from(0.0))
        out = tracker.update(dt_ns, rgb(moved, range_m=20.0), NONE, ground=ground_from(0.0))
        assert (ids(out) == {1}) == same_id, (dt_ns, max_gap_s)


def test_a_depth_box_the_ground_round_gives_a_track_makes_it_fused() -> None:
    """The camera box the ground round gave a track takes the LiDAR box that overlaps it
    (round 3 again, on the moved track), so the pair stays one FUSED track, not a camera
    track beside a LiDAR one."""
    tracker = Tracker()
    pair = (rgb(SEEN, range_m=20.0), depth(SEEN, range_m=20.0))
    tracker.update(0, *pair, ground=ground_from(0.0))
    near = box(951, 500, 60, 150)
    pair = (rgb(near, range_m=13.3), depth(near, range_m=13.3))
    out = tracker.update(500_000_000, *pair, ground=ground_from(6.7))
    assert ids(out) == {1} and list(out.source) == [BoxSource.FUSED]


def test_the_mahalanobis_gate_refuses_a_box_of_the_wrong_size() -> None:
    """A box at IoU 0.5 with the track but half its height is many sigmas off: with the gate
    (CHI2_4DOF_99) it starts a new track, without it (the default) it updates the old one."""
    half = [280.0, 250.0, 320.0, 300.0]  # the top half of box(300, 300)
    frames = [(rgb(box(300, 300)), NONE) for _ in range(10)] + [(rgb(half), NONE)]
    gated = run(Tracker(TrackerConfig(mahalanobis_gate=CHI2_4DOF_99)), iter(frames))
    plain = run(Tracker(), iter(frames))
    assert ids(plain[-1]) == {1} and list(plain[-1].source) == [BoxSource.RGB]
    by_id = dict(zip(gated[-1].track_id.tolist(), gated[-1].source.tolist(), strict=True))
    assert by_id == {1: BoxSource.PREDICTED, 2: BoxSource.RGB}


def test_flow_keeps_the_id_of_a_pedestrian_who_walks_on_unseen() -> None:
    """Optical flow decides the id: a walker who stood still, then walks on unseen for 6
    frames (flow measures 150 px/s) and reappears 35 px right (IoU 0.07 with where the
    filter alone predicts him) keeps his id with flow, and gets a new one without (the
    buffered round, which would keep it too, off)."""
    speed_px_s = 150.0
    standing = [(rgb(box(300, 300)), NONE) for _ in range(10)]
    seen_again = rgb(box(300 + speed_px_s * 6 / FPS + speed_px_s / FPS, 300))
    for with_flow, expected in ((True, {1}), (False, {2})):
        tracker = Tracker(
            TrackerConfig(
                max_reported_misses=None,
                max_reported_coast_s=None,
                min_hits=1,
                buffer=0.0,
                buffer_per_s=0.0,
            )
        )
        run(tracker, iter(standing))
        for k in range(10, 16):
            flow = {1: (speed_px_s, 0.0)} if with_flow else None
            tracker.update(k * FRAME_NS, NONE, NONE, flow)
        flow = {1: (speed_px_s, 0.0)} if with_flow else None
        out = tracker.update(16 * FRAME_NS, seen_again, NONE, flow)
        assert ids(out.take(out.source == BoxSource.RGB)) == expected, with_flow


def test_a_strong_box_below_the_birth_score_updates_tracks_but_starts_none() -> None:
    """Between high_score (0.5) and a birth_score of 0.6 a box takes part in the first round, so
    it keeps a track, but alone it never starts one."""
    cfg = TrackerConfig(birth_score=0.6)
    middling = [(rgb(walker(k), score=0.55), NONE) for k in range(10)]
    assert all(len(o) == 0 for o in run(Tracker(cfg), iter(middling)))
    started = [(rgb(walker(k)), NONE) for k in range(3)] + middling[3:]
    outs = run(Tracker(cfg), iter(started))
    assert ids(outs[-1]) == {1} and list(outs[-1].source) == [BoxSource.RGB]
    assert outs[-1].score[0] == pytest.approx((3 * 0.9 + 7 * 0.55) / 10)  # its mean, higher


def test_a_confident_box_is_reported_from_its_first_frame_a_weaker_one_after_a_second_hit() -> None:
    """ByteTrack's activation: a box at or above confirm_score is a reported track at once (so a
    single-frame log gets tracks); one between birth_score and confirm_score waits for a
    second hit, and one that is not seen again is never reported."""
    cfg = TrackerConfig()
    strong = run(Tracker(cfg), iter([(rgb(walker(0), score=cfg.confirm_score), NONE)]))
    assert ids(strong[0]) == {1} and list(strong[0].source) == [BoxSource.RGB]
    weak_score = (cfg.birth_score + cfg.confirm_score) / 2
    weak = run(Tracker(cfg), iter((rgb(walker(k), score=weak_score), NONE) for k in range(3)))
    assert [len(o) for o in weak] == [0, 1, 1]
    once = run(Tracker(cfg), iter([(rgb(walker(0), score=weak_score), NONE), (NONE, NONE)]))
    assert [len(o) for o in once] == [0, 0]
    off = TrackerConfig(confirm_score=1.01)  # immediate reports off: every track waits
    assert len(run(Tracker(off), iter([(rgb(walker(0), score=0.99), NONE)]))[0]) == 0


def test_a_weak_camera_box_the_lidar_confirms_starts_a_track_reported_at_once() -> None:
    """A camera box under the birth score starts no track alone; with the depth box it
    overlaps, their combined score decides: reported from its first frame (FUSED) when that
    reaches the confirm score, and the depth box starts no second, depth-only track."""
    cfg = TrackerConfig()
    weak = (cfg.low_score + cfg.birth_score) / 2
    lidar = depth(walker(0)).with_columns(score=[0.9])
    out = run(Tracker(cfg), iter([(rgb(walker(0), score=weak), lidar)]))[0]
    assert ids(out) == {1} and list(out.source) == [BoxSource.FUSED]
    assert float(out.score[0]) == pytest.approx(1 - (1 - weak) * 0.1)
    tracker = Tracker(cfg)
    assert len(run(tracker, iter([(rgb(walker(0), score=weak), NONE)]))[0]) == 0
    assert tracker.tentative().track_id.size == 0  # nothing born
    # a pair too weak together: the camera box is dropped, the depth box waits alone
    tracker = Tracker(cfg)
    faint = depth(walker(0)).with_columns(score=[0.05])
    assert len(run(tracker, iter([(rgb(walker(0), score=0.2), faint)]))[0]) == 0
    assert list(tracker.tentative().source) == [BoxSource.DEPTH]
    # far apart, no pair: the weak camera box starts nothing, the depth box a depth-only track
    tracker = Tracker(cfg)
    run(tracker, iter([(rgb(walker(0), score=weak), lidar.with_columns(xyxy=[box(600, 300)]))]))
    assert list(tracker.tentative().source) == [BoxSource.DEPTH]


def test_weak_depth_boxes_keep_a_track_but_never_start_one() -> None:
    """As ByteTrack's low-score round, for the LiDAR: a weak depth box updates a track no box
    took this frame (it stays a depth-only track, offered for LiDAR confirmation), within
    the stricter IoU; alone it starts nothing."""
    cfg = TrackerConfig()
    tracker = Tracker(cfg)
    tracker.update(0, NONE, depth(walker(0)))
    tracker.update(FRAME_NS, NONE, NONE, weak_depth=depth(walker(1)).with_columns(score=0.2))
    assert list(tracker.depth_only()) == [1]  # seen by the LiDAR this frame: no miss
    assert list(tracker.tentative().source) == [BoxSource.DEPTH]
    far = depth(box(900, 100)).with_columns(score=0.2)
    tracker.update(2 * FRAME_NS, NONE, NONE, weak_depth=far)
    assert tracker.depth_only() == {}  # too far from the track: no update, no new track
    alone = Tracker(cfg)
    alone.update(0, NONE, NONE, weak_depth=depth(walker(0)))
    assert alone.last_boxes() == {}


def test_a_coasting_tracks_score_decays_with_each_missed_frame() -> None:
    cfg = TrackerConfig(coast_score_decay=0.5, max_reported_misses=None, max_reported_coast_s=None)
    frames = [(rgb(walker(k), score=0.9), NONE) for k in range(5)] + [(NONE, NONE)] * 3
    outs = run(Tracker(cfg), iter(frames))
    assert [float(o.score[0]) for o in outs[4:]] == pytest.approx([0.9, 0.45, 0.225, 0.1125])
    default = run(Tracker(TrackerConfig()), iter(frames[:6]))[5]  # a coasting box: unsure
    assert float(default.score[0]) == pytest.approx(0.9 * TrackerConfig().coast_score_decay)
    assert TrackerConfig().coast_score_decay < 0.5
    assert [o.source[0] for o in outs[5:]] == [BoxSource.PREDICTED] * 3
    with pytest.raises(UsageError, match="coast_score_decay"):
        TrackerConfig(coast_score_decay=1.5)


def test_ids_count_from_one_per_tracker_and_are_never_reused() -> None:
    for _ in range(2):  # a second tracker starts at 1 again: no shared counter
        tracker = Tracker(TrackerConfig(max_age_s=1 / FPS, min_hits=1))
        seen: list[int] = []
        for k in range(30):  # a pedestrian that appears 3 frames out of 6
            out = tracker.update(k * FRAME_NS, rgb(box(300, 300)) if k % 6 < 3 else NONE, NONE)
            seen += [int(i) for i in out.track_id if int(i) not in seen]
        assert seen == [1, 2, 3, 4, 5]


def test_predict_is_idempotent_and_last_boxes_are_the_previous_estimates() -> None:
    tracker = Tracker()
    for k in range(5):
        tracker.update(k * FRAME_NS, rgb(walker(k)), NONE)
    before = tracker.last_boxes()
    assert tracker.stamp_ns == 4 * FRAME_NS
    first = tracker.predict(5 * FRAME_NS)
    again = tracker.predict(5 * FRAME_NS)
    assert first.keys() == again.keys() == before.keys()
    for i in first:
        np.testing.assert_array_equal(first[i], again[i])
        np.testing.assert_array_equal(tracker.last_boxes()[i], before[i])
        assert first[i][0] > before[i][0]  # moving right


# --- the filter ---


def test_box_converters_round_trip() -> None:
    b = np.array([[10.0, 20.0, 50.0, 120.0], [0.0, 0.0, 1.0, 3.0]])
    np.testing.assert_allclose(xyxy_to_z(b), [[30, 70, 40, 100], [0.5, 1.5, 1, 3]])
    np.testing.assert_allclose(z_to_xyxy(xyxy_to_z(b)), b)


def test_factory_gives_each_track_its_own_filter() -> None:
    factory = BoxFilterFactory()
    a, b = factory.new(np.array(box(100, 100))), factory.new(np.array(box(100, 100)))
    a.predict(0.1)
    a.update_box(np.array(box(110, 100)), BoxSource.RGB)
    np.testing.assert_allclose(b.box(), box(100, 100))
    assert a.kf is not b.kf and a.kf.P is not b.kf.P


def test_depth_boxes_pull_the_state_less_than_rgb_boxes() -> None:
    factory = BoxFilterFactory()
    pulled = {}
    for source in (BoxSource.RGB, BoxSource.DEPTH):
        f = factory.new(np.array(box(100, 100)))
        f.predict(1 / FPS)
        f.update_box(np.array(box(110, 100)), source)
        pulled[source] = centre(f.box())[0] - 100
    assert 0 < pulled[BoxSource.DEPTH] < pulled[BoxSource.RGB]


def test_process_noise_grows_with_dt() -> None:
    cfg = KalmanConfig()
    traces = [np.trace(process_noise(dt, 100.0, cfg)) for dt in (0.0, 0.033, 0.1, 1.0)]
    assert traces[0] == 0 and traces == sorted(traces) and len(set(traces)) == 4


@pytest.mark.parametrize(("dt", "height_px"), [(0.1, 100.0), (0.5, 40.0), (1.0, 1.0)])
def test_process_noise_is_white_noise_acceleration_per_axis(dt: float, height_px: float) -> None:
    """Q(dt) for the state [cx, cy, w, h, vcx, vcy, vw, vh]: per axis a (position, rate)
    block q [[dt^3/3, dt^2/2], [dt^2/2, dt]], q = (walk * h)^2 (centre_walk_h for cx, cy,
    size_walk_h for w, h), and no term between axes."""
    cfg = KalmanConfig(centre_walk_h=0.8, size_walk_h=0.3)
    q = (np.array([0.8, 0.8, 0.3, 0.3]) * height_px) ** 2
    want = np.zeros((8, 8))
    for axis in range(4):
        position, rate = axis, axis + 4
        want[position, position] = q[axis] * dt**3 / 3
        want[position, rate] = want[rate, position] = q[axis] * dt**2 / 2
        want[rate, rate] = q[axis] * dt
    np.testing.assert_allclose(process_noise(dt, height_px, cfg), want, rtol=1e-12, atol=0)


def test_flow_updates_the_velocity_not_the_size() -> None:
    f = BoxFilterFactory().new(np.array(box(100, 100)))
    f.predict(1 / FPS)
    f.update_flow((200.0, 0.0))
    vx, vy = f.velocity_px_s()
    assert vx > 100 and abs(vy) < 1e-9
    np.testing.assert_allclose(f.kf.x[2:4, 0], [40, 100])


def test_a_flow_velocity_against_the_tracks_walk_is_not_used() -> None:
    """A track that walked right at ~300 px/s for ten frames: a flow of -370 px/s (features
    on what passes the box) is refused, and the filter keeps walking right; a flow near the
    walk is used; with the gate off the outlier turns the track around."""
    for gate, outlier_used in ((KalmanConfig().flow_gate, False), (math.inf, True)):
        f = BoxFilterFactory(KalmanConfig(flow_gate=gate)).new(np.array(box(100, 100)))
        for k in range(1, 11):
            f.predict(1 / FPS)
            f.update_box(np.array(box(100 + 10 * k, 100)), BoxSource.RGB)
        f.predict(1 / FPS)
        assert f.update_flow((-370.0, 0.0)) is outlier_used
        assert (f.velocity_px_s()[0] > 200) is not outlier_used
    f = BoxFilterFactory().new(np.array(box(100, 100)))
    for k in range(1, 11):
        f.predict(1 / FPS)
        f.update_box(np.array(box(100 + 10 * k, 100)), BoxSource.RGB)
    assert f.update_flow((330.0, 0.0))


# --- the assignment ---

costs = hnp.arrays(
    np.float64,
    st.tuples(st.integers(0, 4), st.integers(0, 4)),
    elements=st.one_of(
        st.floats(0, 1, allow_nan=False),
        st.just(np.inf),
    ),
)


def brute_force(cost: FloatArray, thresh: float) -> float:
    """Least sum(cost - thresh) over every partial matching of pairs with cost <= thresh."""
    n, m = cost.shape
    best = 0.0
    for k in range(1, min(n, m) + 1):
        for rows in itertools.combinations(range(n), k):
            for cols in itertools.permutations(range(m), k):
                pairs = [cost[r, c] for r, c in zip(rows, cols, strict=True)]
                if all(p <= thresh for p in pairs):
                    best = min(best, sum(p - thresh for p in pairs))
    return best


@settings(max_examples=300, deadline=None)
@given(cost=costs, thresh=st.floats(0, 1))
def test_assignment_never_matches_above_the_gate_and_is_one_to_one(
    cost: FloatArray, thresh: float
) -> None:
    matches, rows, cols = linear_assignment(cost, thresh)
    assert all(cost[r, c] <= thresh for r, c in matches)
    assert len(set(matches[:, 0])) == len(matches) == len(set(matches[:, 1]))
    assert sorted([*matches[:, 0], *rows]) == list(range(cost.shape[0]))
    assert sorted([*matches[:, 1], *cols]) == list(range(cost.shape[1]))


@settings(max_examples=300, deadline=None)
@given(cost=costs, thresh=st.floats(0, 1))
def test_assignment_is_optimal(cost: FloatArray, thresh: float) -> None:
    matches, _, _ = linear_assignment(cost, thresh)
    total = sum(cost[r, c] - thresh for r, c in matches)
    assert total == pytest.approx(brute_force(cost, thresh), abs=1e-9)
