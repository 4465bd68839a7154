"""Fixed-lag reporting (`track.lag`): a track confirmed within `lag` frames of its first is
reported from that first frame; frames leave in order, `lag` behind, and all at the end."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest

from mcaptools.errors import UsageError
from mcaptools.eval.truth import read_boxes
from mcaptools.names import TRACKS
from mcaptools.pipeline import PipelineConfig, annotate_log
from mcaptools.track.lag import HeldFrame, LaggedTracks
from mcaptools.track.tracker import TrackerConfig
from mcaptools.types import Boxes, BoxSource
from tests.support.doubles import BlobDetector
from tests.support.logs import write_log


def boxes(ids: list[int], score: float = 0.4, x: float = 0.0) -> Boxes:
    return Boxes.create(
        [[x + 10.0 * i, 0.0, x + 10.0 * i + 5, 20.0] for i in ids],
        score=[score] * len(ids),
        track_id=ids,
        source=[BoxSource.DEPTH] * len(ids),
    )


def frame(
    t: int, reported: list[int], tentative: list[int], score: float = 0.72
) -> HeldFrame[None]:
    return HeldFrame(t, boxes(reported, score), boxes(tentative, x=t / 100), None)


def test_a_track_confirmed_later_is_reported_from_its_first_held_frame() -> None:
    lagged: LaggedTracks[None] = LaggedTracks(2)
    assert lagged.push(frame(0, [], [1])) == []
    assert lagged.push(frame(1, [], [1, 2])) == []
    assert lagged.oldest_log_time_ns == 0
    out = lagged.push(frame(2, [1], []))  # track 1 confirmed here
    assert [f.log_time_ns for f in out] == [0]
    assert out[0].tracks.track_id.tolist() == [1] and out[0].filled == 1
    np.testing.assert_allclose(out[0].tracks.score, [0.72])  # the confirmation's score
    np.testing.assert_allclose(out[0].tracks.xyxy, boxes([1], x=0.0).xyxy)  # its own box
    rest = lagged.flush()
    assert [f.log_time_ns for f in rest] == [1, 2]
    assert rest[0].tracks.track_id.tolist() == [1]  # track 2 never confirmed: not reported
    assert lagged.oldest_log_time_ns is None


def test_frames_beyond_the_lag_are_gone_and_reported_tracks_are_not_filled_twice() -> None:
    lagged: LaggedTracks[None] = LaggedTracks(1)
    assert lagged.push(frame(0, [], [1])) == []
    first = lagged.push(frame(1, [], [1]))
    assert first[0].tracks.track_id.tolist() == []  # released before track 1 was confirmed
    second = lagged.push(frame(2, [1], []))
    assert second[0].tracks.track_id.tolist() == [1]
    again = lagged.push(frame(3, [1], [1]))  # already reported: nothing to fill
    assert again[0].filled == 0


def one(track_id: int, xyxy: Sequence[float], source: BoxSource) -> Boxes:
    return Boxes.create([xyxy], score=[0.9], track_id=[track_id], source=[source])


def test_a_camera_box_reaches_the_feet_the_lidar_saw_in_the_next_frame() -> None:
    """The camera's box of a track's first frame stops at the knees (bottom 60); the next
    frame's FUSED box has the LiDAR's feet (bottom 90): the held box is taken down to them,
    its top and sides kept. Not for a box the LiDAR gave (DEPTH), not for another track's,
    not upwards, and not with the option off."""
    rgb, depth, fused = BoxSource.RGB, BoxSource.DEPTH, BoxSource.FUSED
    # track id: (its box in frame 0, its box in frame 1)
    tracks = {
        1: (([10, 0, 30, 60], rgb), ([11, 0, 31, 90], fused)),
        2: (([50, 0, 70, 60], rgb), ([51, 0, 71, 90], rgb)),
        3: (([90, 0, 110, 60], depth), ([91, 0, 111, 90], depth)),
        4: (([130, 0, 150, 95], rgb), ([131, 0, 151, 90], fused)),
    }
    for feet in (True, False):
        lagged: LaggedTracks[None] = LaggedTracks(2, feet_from_lidar=feet)
        first, second = (
            HeldFrame(
                k,
                Boxes.concat([one(t, *boxes[k]) for t, boxes in tracks.items()]),
                Boxes.empty(),
                None,
            )
            for k in (0, 1)
        )
        before = first.tracks.xyxy.copy()
        lagged.push(first)
        lagged.push(second)
        out = lagged.flush()[0].tracks
        bottoms = out.xyxy[:, 3].tolist()
        assert bottoms == ([90.0, 60.0, 60.0, 95.0] if feet else [60.0, 60.0, 60.0, 95.0])
        np.testing.assert_array_equal(out.xyxy[:, :3], before[:, :3])


def test_the_next_frames_feet_are_not_taken_from_half_a_second_later() -> None:
    """At 2 Hz the next frame is 0.5 s on, past `feet_max_gap_s` (0.2): the pedestrian has
    walked out of the feet of then, and his camera box stays as it is; 0.1 s on it is taken
    down to them."""
    for gap_ns, bottom in ((100_000_000, 90.0), (500_000_000, 60.0)):
        lagged: LaggedTracks[None] = LaggedTracks(2, feet_from_lidar=True, feet_max_gap_s=0.2)
        knees = one(1, [10, 0, 30, 60], BoxSource.RGB)
        lagged.push(HeldFrame(0, knees, Boxes.empty(), None))
        feet = one(1, [11, 0, 31, 90], BoxSource.FUSED)
        lagged.push(HeldFrame(gap_ns, feet, Boxes.empty(), None))
        assert lagged.flush()[0].tracks.xyxy[0, 3] == bottom, gap_ns


def test_a_tentative_box_reaches_the_next_feet_before_it_is_filled_in() -> None:
    """A weak camera box (tentative) in frame 0, the LiDAR's feet in frame 1 (still tentative),
    the track confirmed in frame 2: frame 0 reports it down to frame 1's feet."""
    lagged: LaggedTracks[None] = LaggedTracks(2, feet_from_lidar=True)
    lagged.push(HeldFrame(0, Boxes.empty(), one(1, [10, 0, 30, 60], BoxSource.RGB), None))
    lagged.push(HeldFrame(1, Boxes.empty(), one(1, [11, 0, 31, 90], BoxSource.FUSED), None))
    out = lagged.push(HeldFrame(2, one(1, [12, 0, 32, 91], BoxSource.FUSED), Boxes.empty(), None))
    assert out[0].tracks.xyxy.tolist() == [[10.0, 0.0, 30.0, 90.0]]


def test_the_feet_go_back_through_every_held_frame() -> None:
    """Two knee-cut camera boxes, then the LiDAR's feet: both held frames reach them, the
    older one through the newer (a camera box itself)."""
    lagged: LaggedTracks[None] = LaggedTracks(2, feet_from_lidar=True)
    lagged.push(HeldFrame(0, one(1, [10, 0, 30, 60], BoxSource.RGB), Boxes.empty(), None))
    lagged.push(HeldFrame(1, one(1, [11, 0, 31, 61], BoxSource.RGB), Boxes.empty(), None))
    out = lagged.push(HeldFrame(2, one(1, [12, 0, 32, 90], BoxSource.FUSED), Boxes.empty(), None))
    assert out[0].tracks.xyxy[:, 3].tolist() == [90.0]
    assert lagged.flush()[0].tracks.xyxy[:, 3].tolist() == [90.0]


def test_lag_zero_holds_nothing() -> None:
    lagged: LaggedTracks[None] = LaggedTracks(0)
    out = lagged.push(frame(0, [], [1]))
    assert len(out) == 1 and out[0].tracks.track_id.tolist() == []
    with pytest.raises(UsageError):
        LaggedTracks(-1)
    with pytest.raises(UsageError):
        PipelineConfig(track_lag=-1)


def test_the_pipeline_reports_a_weak_track_from_its_first_frame(tmp_path: Path) -> None:
    """Boxes too weak to be reported at once (0.9 under a confirm score of 0.95) wait for a
    second hit: with a lag the first frame gets its track too, and every frame is written."""
    src = write_log(tmp_path / "in.mcap", blob=(22, 10, 34, 40))
    got = {}
    for lag in (0, 2):
        out = tmp_path / f"lag{lag}.mcap"
        config = PipelineConfig(track_lag=lag, tracker=TrackerConfig(confirm_score=0.95))
        report = annotate_log(src, out, config, detector=BlobDetector())
        tracks = read_boxes(out, (TRACKS,)).channels[TRACKS]["/camera/front/image"]
        got[lag] = [len(tracks[s]) for s in sorted(tracks)]
        assert report.cameras["/camera/front/image"].longest_track == sum(got[lag])
    assert got[0] == [0, 1, 1, 1, 1]
    assert got[2] == [1, 1, 1, 1, 1]


def test_the_end_of_the_log_reports_the_tracks_it_left_waiting_at_their_own_scores() -> None:
    lagged: LaggedTracks[None] = LaggedTracks(2)
    lagged.push(frame(0, [1], [2]))
    lagged.push(frame(1, [1], [2, 3]))
    rest = lagged.flush(cut_short={1, 2})  # 1 is reported already; 3 is not cut short
    assert [f.tracks.track_id.tolist() for f in rest] == [[1, 2], [1, 2]]
    np.testing.assert_allclose([f.tracks.score[1] for f in rest], [0.4, 0.4])  # their own
    assert [f.filled for f in rest] == [1, 1]


def test_a_single_frame_log_gets_its_weak_tracks_too(tmp_path: Path) -> None:
    """One frame: no second hit can come, so a track too weak to be reported at once is
    reported at the end of the log, at its own score (with a lag; without, never)."""
    src = write_log(tmp_path / "in.mcap", frames=1, blob=(22, 10, 34, 40))
    got = {}
    for lag in (0, 2):
        out = tmp_path / f"lag{lag}.mcap"
        config = PipelineConfig(track_lag=lag, tracker=TrackerConfig(confirm_score=0.95))
        annotate_log(src, out, config, detector=BlobDetector())
        tracks = read_boxes(out, (TRACKS,)).channels[TRACKS]["/camera/front/image"]
        got[lag] = [t.score.tolist() for t in tracks.values()]
    assert got[0] == [[]]
    assert got[2] == [[pytest.approx(0.9)]]
