"""MR-FPPI and the log-average miss rate on hand-computed cases."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from mcaptools.eval.mrfppi import MISS_RATE_FLOOR, curve_from_scores, mr_fppi, reference_fppi
from mcaptools.types import Boxes

PEOPLE = np.array([[10.0, 10, 40, 90], [100, 20, 130, 100]])


def boxes(xyxy: np.ndarray, scores: list[float]) -> Boxes:
    return Boxes.create(np.asarray(xyxy, float).reshape(-1, 4), score=np.asarray(scores))


def test_reference_points_are_nine_log_spaced_from_1e_2_to_1() -> None:
    ref = reference_fppi()
    assert len(ref) == 9
    assert math.isclose(ref[0], 0.01) and math.isclose(ref[-1], 1.0)
    assert np.allclose(np.diff(np.log10(ref)), 0.25)


def test_perfect_detector_has_lamr_zero() -> None:
    frames = [(boxes(PEOPLE, [0.9, 0.8]), boxes(PEOPLE, [1, 1]), None) for _ in range(5)]
    curve = mr_fppi(frames)
    assert curve.truths == 10 and curve.images == 5
    assert np.all(curve.fppi == 0) and curve.miss_rate[-1] == 0
    assert math.isclose(curve.lamr, MISS_RATE_FLOOR)


def test_all_missed_and_all_false_give_lamr_one() -> None:
    truth = boxes(PEOPLE, [1, 1])
    nothing = [(Boxes.empty(), truth, None) for _ in range(4)]
    assert mr_fppi(nothing).lamr == 1.0
    elsewhere = boxes(np.array([[300.0, 10, 330, 90]]), [0.9])
    false = [(elsewhere, truth, None) for _ in range(4)]
    curve = mr_fppi(false)
    assert np.allclose(curve.fppi, [1.0]) and curve.lamr == 1.0


def test_known_curve_and_its_lamr_by_hand() -> None:
    # 8 images, 4 truth boxes; in decreasing score: TP FP TP FP FP TP
    curve = curve_from_scores(
        np.array([0.9, 0.8, 0.7, 0.6, 0.5, 0.4]),
        np.array([True, False, True, False, False, True]),
        truths=4,
        images=8,
    )
    assert np.allclose(curve.fppi, [0, 1 / 8, 1 / 8, 2 / 8, 3 / 8, 3 / 8])
    assert np.allclose(curve.miss_rate, [0.75, 0.75, 0.5, 0.5, 0.5, 0.25])
    # references 0.01 .. 0.1 (five) see only FPPI 0 -> 0.75; 0.178 and 0.316 reach FPPI
    # 0.125 and 0.25 -> 0.5; 0.562 and 1 reach FPPI 0.375 -> 0.25
    want = [0.75] * 5 + [0.5] * 2 + [0.25] * 2
    assert np.allclose(curve.miss_rate_at(reference_fppi()), want)
    by_hand = 0.75 ** (5 / 9) * 0.5 ** (2 / 9) * 0.25 ** (2 / 9)
    assert math.isclose(curve.lamr, by_hand)


def test_references_below_the_first_fppi_count_as_miss_rate_one() -> None:
    # one image: the top-scoring detection is a FP, so FPPI starts at 1 (Caltech: MR 1 below)
    curve = curve_from_scores(np.array([0.9, 0.5]), np.array([False, True]), truths=1, images=1)
    assert np.allclose(curve.miss_rate_at(reference_fppi()), [1.0] * 8 + [0.0])
    assert math.isclose(curve.lamr, MISS_RATE_FLOOR ** (1 / 9))


def test_fppi_is_false_positives_per_image_not_one_minus_precision() -> None:
    # 100 images, one person: a FP outscores the TP. Per image that is FPPI 0.01 for both
    # points, so the person is found at every reference (LAMR ~ 0); taking 1 - precision
    # (1.0, then 0.5) as the x axis would give miss rate 1 at every reference below 0.5.
    curve = curve_from_scores(np.array([0.9, 0.5]), np.array([False, True]), truths=1, images=100)
    assert np.allclose(curve.fppi, [0.01, 0.01])
    assert math.isclose(curve.lamr, MISS_RATE_FLOOR)
    precision = np.array([0 / 1, 1 / 2])
    wrong_x = 1 - precision
    assert not np.allclose(curve.fppi, wrong_x)


def test_ignored_truth_neither_counts_nor_penalises() -> None:
    truth = boxes(PEOPLE, [1, 1])
    on_ignored = boxes(PEOPLE[1:], [0.9])
    curve = mr_fppi([(on_ignored, truth, np.array([False, True]))])
    assert curve.truths == 1 and len(curve.fppi) == 0 and curve.lamr == 1.0


def test_tied_scores_give_one_point() -> None:
    curve = curve_from_scores(np.array([0.7, 0.7, 0.3]), np.array([True, False, True]), 2, 2)
    assert np.allclose(curve.thresholds, [0.7, 0.3])
    assert np.allclose(curve.fppi, [0.5, 0.5]) and np.allclose(curve.miss_rate, [0.5, 0.0])


@given(
    st.lists(st.tuples(st.floats(0.01, 1.0), st.booleans()), max_size=30),
    st.integers(1, 20),
)
def test_miss_rate_never_rises_with_fppi_and_lamr_in_range(
    dets: list[tuple[float, bool]], images: int
) -> None:
    scores = np.array([s for s, _ in dets], float)
    flags = np.array([f for _, f in dets], bool)
    truths = int(flags.sum()) + 1
    curve = curve_from_scores(scores, flags, truths, images)
    mr = curve.miss_rate_at(reference_fppi())
    assert np.all(np.diff(mr) <= 1e-12)
    assert MISS_RATE_FLOOR <= curve.lamr <= 1.0
