"""MOTA, IDF1 and HOTA on small sequences whose figures are worked out by hand in each test.

Boxes are far apart unless a test says otherwise, so every IoU is 1 (same box) or 0.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mcaptools.errors import UsageError
from mcaptools.eval.mot import (
    HOTA_ALPHA_STEPS,
    MotMetrics,
    TrackFrame,
    combine,
    evaluate,
    metrics_dict,
    pair_by_stamp,
    remove_distractors,
)
from mcaptools.types import Boxes

A = [0.0, 0.0, 10.0, 20.0]
B = [100.0, 0.0, 110.0, 20.0]
C = [200.0, 0.0, 210.0, 20.0]


def boxes(*pairs: tuple[list[float], int]) -> Boxes:
    """Boxes from (xyxy, track_id) pairs."""
    return Boxes.create(
        np.array([p[0] for p in pairs], float).reshape(-1, 4), track_id=[p[1] for p in pairs]
    )


def single_track(n: int, predicted: dict[int, int]) -> list[TrackFrame]:
    """One truth track on box A over n frames; frame t predicted with id predicted[t]."""
    return [
        TrackFrame(boxes((A, 1)), boxes((A, predicted[t])) if t in predicted else boxes())
        for t in range(n)
    ]


def test_perfect_tracking_scores_one_everywhere() -> None:
    frames = [TrackFrame(boxes((A, 1), (B, 2)), boxes((A, 7), (B, 9))) for _ in range(5)]
    m = evaluate(frames)
    assert (m.clear.tp, m.clear.fp, m.clear.fn, m.clear.id_switches) == (10, 0, 0, 0)
    assert m.clear.mota == 1.0 and m.clear.motp == 1.0
    assert (m.identity.idf1, m.identity.idp, m.identity.idr) == (1.0, 1.0, 1.0)
    assert m.hota.hota == pytest.approx(1.0)
    assert (m.hota.deta, m.hota.assa, m.hota.loca) == pytest.approx((1.0, 1.0, 1.0))
    assert m.clear.mostly_tracked == 2 and m.clear.mostly_lost == 0


def test_one_id_switch() -> None:
    # 6 frames, id 1 for the first 3, id 2 for the last 3, boxes exact.
    m = evaluate(single_track(6, {t: 1 if t < 3 else 2 for t in range(6)}))
    assert m.clear.id_switches == 1
    assert m.clear.mota == pytest.approx(1 - 1 / 6)
    # identity: truth 1 <-> track 1 (3 frames); IDTP 3, IDFP 3 (track 2), IDFN 3
    assert (m.identity.idtp, m.identity.idfp, m.identity.idfn) == (3, 3, 3)
    assert m.identity.idf1 == pytest.approx(0.5)
    # HOTA: DetA 1; each TP's pair has 3 matches over a union of 6 + 3 - 3 -> A = 0.5
    assert m.hota.deta == pytest.approx(1.0)
    assert m.hota.assa == pytest.approx(0.5)
    assert m.hota.hota == pytest.approx(math.sqrt(0.5))


def test_half_tracked_with_one_id() -> None:
    # HOTA paper's motivating contrast: tracker A (this) finds half of the frames with one id,
    # tracker B (test_one_id_switch) finds all with two ids. MOTA and HOTA prefer B, IDF1 A.
    m = evaluate(single_track(6, {0: 1, 1: 1, 2: 1}))
    assert m.clear.mota == pytest.approx(0.5)
    assert m.identity.idf1 == pytest.approx(2 * 3 / (2 * 3 + 0 + 3))
    assert m.hota.deta == pytest.approx(0.5)
    assert m.hota.assa == pytest.approx(3 / (6 + 3 - 3))
    assert m.hota.hota == pytest.approx(0.5)
    b = evaluate(single_track(6, {t: 1 if t < 3 else 2 for t in range(6)}))
    assert b.clear.mota > m.clear.mota and b.hota.hota > m.hota.hota
    assert b.identity.idf1 < m.identity.idf1


def test_fragmented_track() -> None:
    # Same id on frames 0, 1, 4, 5; frames 2, 3 missed: no switch, one fragmentation.
    m = evaluate(single_track(6, {0: 5, 1: 5, 4: 5, 5: 5}))
    assert (m.clear.id_switches, m.clear.fragmentations, m.clear.fn) == (0, 1, 2)
    assert m.clear.mota == pytest.approx(1 - 2 / 6)
    assert m.identity.idf1 == pytest.approx(8 / 10)
    assert m.hota.deta == pytest.approx(4 / 6)
    assert m.hota.assa == pytest.approx(4 / (6 + 4 - 4))
    assert m.hota.hota == pytest.approx(4 / 6)


def test_all_false() -> None:
    frames = [TrackFrame(boxes((A, 1)), boxes((B, 3))) for _ in range(4)]
    m = evaluate(frames)
    assert (m.clear.tp, m.clear.fp, m.clear.fn) == (0, 4, 4)
    assert m.clear.mota == pytest.approx(1 - 8 / 4)
    assert (m.identity.idf1, m.hota.hota, m.hota.deta, m.hota.assa) == (0.0, 0.0, 0.0, 0.0)


def test_all_missed() -> None:
    m = evaluate(single_track(4, {}))
    assert (m.clear.tp, m.clear.fp, m.clear.fn) == (0, 0, 4)
    assert m.clear.mota == 0.0 and m.clear.mostly_lost == 1
    assert (m.identity.idf1, m.hota.hota) == (0.0, 0.0)


def test_swapped_identities_at_a_crossing() -> None:
    # Two truths; the tracks swap at frame 2: 2 switches; every truth-track pair 2 frames.
    frames = [
        TrackFrame(boxes((A, 1), (B, 2)), boxes((A, 1 if t < 2 else 2), (B, 2 if t < 2 else 1)))
        for t in range(4)
    ]
    m = evaluate(frames)
    assert m.clear.id_switches == 2
    assert m.clear.mota == pytest.approx(1 - 2 / 8)
    assert m.identity.idf1 == pytest.approx(0.5)
    assert m.hota.assa == pytest.approx(2 / (4 + 4 - 2))
    assert m.hota.hota == pytest.approx(math.sqrt(1 / 3))


def test_hota_alpha_sweep() -> None:
    # IoU 0.62 in every frame: a TP for the 12 alphas 0.05..0.60, FN + FP for the 7 above.
    low = [0.0, 0.0, 10.0, 6.2]
    frames = [TrackFrame(boxes(([0.0, 0.0, 10.0, 10.0], 1)), boxes((low, 4))) for _ in range(3)]
    m = evaluate(frames)
    assert HOTA_ALPHA_STEPS == 19
    assert m.hota.hota == pytest.approx(12 / 19)
    assert m.hota.deta == pytest.approx(12 / 19)
    assert m.hota.loca == pytest.approx(0.62)
    assert m.clear.motp == pytest.approx(0.62) and m.clear.mota == 1.0


def test_continuing_pair_is_kept_over_a_better_newcomer() -> None:
    # Frame 1: track 1 still overlaps truth 1 (IoU 0.6) while track 2 overlaps it better
    # (IoU 1): CLEAR MOT keeps the existing pair, no switch, track 2 is a false positive.
    near = [0.0, 0.0, 10.0, 12.0]  # IoU with A: 120 / 200 = 0.6
    frames = [
        TrackFrame(boxes((A, 1)), boxes((A, 1))),
        TrackFrame(boxes((A, 1)), boxes((near, 1), (A, 2))),
    ]
    m = evaluate(frames)
    assert (m.clear.id_switches, m.clear.fp, m.clear.tp) == (0, 1, 2)
    assert m.clear.motp == pytest.approx((1.0 + 0.6) / 2)


def test_distractors_remove_their_tracks_but_not_others() -> None:
    # Truth 1 on A (evaluated), truth 2 on B a distractor; tracks on A, B and C.
    frame = TrackFrame(
        boxes((A, 1), (B, 2)), boxes((A, 10), (B, 11), (C, 12)), np.array([False, True])
    )
    kept = remove_distractors(frame)
    assert kept.truth.track_id.tolist() == [1]
    assert kept.tracks.track_id.tolist() == [10, 12]
    m = evaluate([frame] * 3)
    assert m.removed_on_distractors == 3
    assert (m.clear.tp, m.clear.fp, m.clear.fn) == (3, 3, 0)
    # A track matched to an evaluated truth box is not removed by an overlapping distractor.
    overlapping = TrackFrame(boxes((A, 1), (A, 2)), boxes((A, 10)), np.array([False, True]))
    assert len(remove_distractors(overlapping).tracks) == 1


def test_pair_by_stamp_and_combine() -> None:
    truth = {20: boxes((A, 1)), 10: boxes((A, 1)), 30: boxes((A, 1))}
    tracks = {10: boxes((A, 3)), 20: boxes((A, 3))}  # nothing at 30: a miss
    frames = pair_by_stamp(truth, tracks, ignore={10: boxes((B, 9))})
    assert [len(f.truth) for f in frames] == [2, 1, 1]
    m = evaluate(frames)
    assert (m.clear.tp, m.clear.fn) == (2, 1)
    both = combine([m, evaluate(single_track(2, {0: 1, 1: 1}))])
    assert (both.clear.tp, both.clear.fn, both.identity.idtp) == (4, 1, 4)
    assert both.hota.deta == pytest.approx(4 / 5)
    assert set(metrics_dict(both)) >= {"MOTA", "IDF1", "HOTA", "HOTA_per_alpha"}


def test_ids_must_be_positive_and_unique() -> None:
    with pytest.raises(UsageError, match="track_id > 0"):
        evaluate([TrackFrame(boxes((A, 0)), boxes())])
    with pytest.raises(UsageError, match="repeat"):
        evaluate([TrackFrame(boxes((A, 1)), boxes((A, 2), (B, 2)))])


@st.composite
def sequences(draw: st.DrawFn) -> list[TrackFrame]:
    """Random truth tracks with random noisy, dropped, relabelled predictions."""
    n_frames = draw(st.integers(1, 6))
    rng = np.random.default_rng(draw(st.integers(0, 2**31)))
    frames = []
    for _ in range(n_frames):
        n = int(rng.integers(0, 4))
        ids = rng.choice(np.arange(1, 6), size=n, replace=False)
        xy = rng.uniform(0, 60, (n, 2))
        truth = Boxes.create(np.hstack([xy, xy + 20]), track_id=ids)
        keep = rng.random(n) < 0.8
        jitter = rng.normal(0, 3, (n, 4))
        tracks = Boxes.create(
            (truth.xyxy + jitter)[keep], track_id=rng.permutation(np.arange(1, 8))[: keep.sum()]
        )
        frames.append(TrackFrame(truth, tracks))
    return frames


def _relabel(frames: list[TrackFrame], offset: int) -> list[TrackFrame]:
    return [TrackFrame(f.truth, f.tracks.with_columns(track_id=f.tracks.track_id * 3 + offset))
            for f in frames]  # fmt: skip


def _figures(m: MotMetrics) -> list[float]:
    return [m.clear.mota, m.identity.idf1, m.hota.hota, m.hota.assa, m.hota.deta]


@settings(max_examples=40, deadline=None)
@given(sequences())
def test_properties_of_random_sequences(frames: list[TrackFrame]) -> None:
    m = evaluate(frames)
    truths = sum(len(f.truth) for f in frames)
    tracks = sum(len(f.tracks) for f in frames)
    assert m.clear.tp + m.clear.fn == truths and m.clear.tp + m.clear.fp == tracks
    assert m.identity.idtp <= min(truths, tracks)
    # Global identity matching can never beat the per-frame matching's TP count.
    assert m.identity.idtp <= m.clear.tp
    for value in (m.identity.idf1, m.hota.hota, m.hota.deta, m.hota.assa, m.hota.loca):
        assert 0.0 <= value <= 1.0 + 1e-12
    assert len(m.hota.hota_per_alpha) == HOTA_ALPHA_STEPS
    assert np.all(np.diff(m.hota.tp) <= 0)  # a stricter alpha never adds matches
    # Renaming the tracks' ids (a bijection) changes nothing.
    assert _figures(evaluate(_relabel(frames, 1))) == pytest.approx(_figures(m))
    # The truth as its own tracks is perfect wherever there is truth.
    if truths:
        perfect = evaluate([TrackFrame(f.truth, f.truth) for f in frames])
        assert _figures(perfect) == pytest.approx([1.0] * 5)
