"""Matching detections to truth, and the counts of the paper's Table I, on hand-made cases."""

from __future__ import annotations

import numpy as np
import pytest

from mcaptools.eval.matching import (
    ASPECT_RATIO,
    IGNORED,
    MIN_DETECTION_HEIGHT_PX,
    Counts,
    count,
    match_frame,
    standardised,
)
from mcaptools.types import Boxes

TRUTH = Boxes.create([[0, 0, 10, 20], [50, 0, 60, 20]])
AS_GIVEN = {"aspect_ratio": None, "min_detection_height_px": 0.0}
"""The greedy matching's own cases: boxes matched as given (no Caltech standardisation)."""


@pytest.mark.parametrize(
    ("detections", "scores", "tp", "fp", "fn"),
    [
        ([[0, 0, 10, 20], [50, 0, 60, 20]], [0.9, 0.8], 2, 0, 0),  # perfect
        ([], [], 0, 0, 2),  # all missed
        ([[100, 0, 110, 20]], [0.9], 0, 1, 2),  # all false
        ([[0, 0, 10, 20], [1, 0, 11, 20]], [0.9, 0.8], 1, 1, 1),  # a duplicate is a FP
        ([[0, 0, 10, 14]], [0.9], 1, 0, 1),  # IoU 0.7
        ([[0, 0, 10, 9]], [0.9], 0, 1, 2),  # IoU 0.45 < 0.5
    ],
)
def test_counts(
    detections: list[list[float]], scores: list[float], tp: int, fp: int, fn: int
) -> None:
    m = match_frame(Boxes.create(detections, scores), TRUTH, **AS_GIVEN)
    assert (m.tp, m.fp, m.fn) == (tp, fp, fn)


def test_the_higher_score_takes_the_truth_box() -> None:
    dets = Boxes.create([[1, 0, 11, 20], [0, 0, 10, 20]], [0.5, 0.9])
    m = match_frame(dets, TRUTH, **AS_GIVEN)
    assert m.truth_of.tolist() == [-1, 0]


def test_table_one_figures() -> None:
    """The paper's YOLOv5 row: FP 12, TP 105, FN 75 -> precision 0.897, recall 0.583 and
    accuracy 105/192 = 0.5469 (the paper prints 0.546, truncated)."""
    c = count([])
    assert (c.precision, c.recall, c.accuracy) == (0.0, 0.0, 0.0)
    c = Counts(tp=105, fp=12, fn=75, images=456)
    assert (round(c.accuracy, 3), round(c.precision, 3), round(c.recall, 3)) == (
        0.547,
        0.897,
        0.583,
    )


def test_ignored_truth_is_neither_missed_nor_a_false_positive() -> None:
    truth = Boxes.create([[0, 0, 10, 20], [50, 0, 60, 20]])
    dets = Boxes.create([[50, 0, 60, 20], [200, 0, 210, 20]], [0.9, 0.8])
    m = match_frame(dets, truth, ignore=np.array([False, True]), **AS_GIVEN)
    assert (m.tp, m.fp, m.fn) == (0, 1, 1)
    assert m.truth_of.tolist() == [IGNORED, -1]


def test_a_detection_inside_an_ignored_region_is_ignored_whatever_its_iou() -> None:
    """Caltech's ignore regions: a box of the visible part of an occluded pedestrian (IoU
    0.4 with his whole box, all of it inside) or two boxes on one ignored pedestrian are
    neither true nor false; a box mostly outside it is false."""
    truth = Boxes.create([[0, 0, 20, 50]])
    dets = Boxes.create([[0, 0, 20, 20], [5, 10, 15, 40], [10, 0, 40, 20]], [0.9, 0.8, 0.7])
    m = match_frame(dets, truth, ignore=np.array([True]), **AS_GIVEN)
    assert m.truth_of.tolist() == [IGNORED, IGNORED, -1]  # the third: 1/3 of it inside
    assert (m.tp, m.fp, m.fn) == (0, 1, 0)


def test_a_truth_box_not_ignored_is_matched_by_iou_only() -> None:
    truth = Boxes.create([[0, 0, 20, 50]])
    m = match_frame(Boxes.create([[0, 0, 20, 20]], [0.9]), truth, **AS_GIVEN)  # IoU 0.4
    assert (m.tp, m.fp, m.fn) == (0, 1, 1)


def test_standardised_boxes_keep_height_and_centre() -> None:
    out = standardised(np.array([[10.0, 5.0, 50.0, 105.0], [0.0, 0.0, 1.0, 10.0]]), 0.41)
    np.testing.assert_allclose(out, [[9.5, 5.0, 50.5, 105.0], [-1.55, 0.0, 2.55, 10.0]])


def test_a_wide_truth_box_matches_a_narrow_detection_once_standardised() -> None:
    """Caltech's dbEval: a labeller's box around a stride or a pram (40 px wide) and a
    detector's around the body (16 px), both 100 px tall on one centre, are one pedestrian
    (IoU 0.4 as given, 1 standardised to 0.41 of their height)."""
    truth = Boxes.create([[0, 0, 40, 100]])
    dets = Boxes.create([[12, 0, 28, 100]], [0.9])
    assert (match_frame(dets, truth, **AS_GIVEN).tp, match_frame(dets, truth).tp) == (0, 1)
    assert ASPECT_RATIO == 0.41


def test_a_box_off_the_pedestrians_centre_is_false_once_standardised() -> None:
    """A detection on one shoulder of a wide truth box: IoU 0.5 as given, 0.34 standardised."""
    truth = Boxes.create([[0, 0, 80, 100]])
    dets = Boxes.create([[40, 0, 80, 100]], [0.9])
    assert (match_frame(dets, truth, **AS_GIVEN).tp, match_frame(dets, truth).fp) == (1, 1)


def test_ignore_regions_keep_their_width() -> None:
    """An ignored group's box (60 x 30) stays a region: a detection at its right end is in it
    (standardised, [43.85, 56.15]); the region standardised would have missed it."""
    truth = Boxes.create([[0, 0, 60, 30]])
    m = match_frame(Boxes.create([[40, 0, 60, 30]], [0.9]), truth, ignore=np.array([True]))
    assert m.truth_of.tolist() == [IGNORED]


def test_detections_under_the_expanded_height_are_not_counted() -> None:
    """Caltech's expanded filtering: a detection shorter than the least truth height / 1.25
    (20 px) is neither true nor false, and takes no truth box; one 20 px tall is counted."""
    assert MIN_DETECTION_HEIGHT_PX == 20.0
    truth = Boxes.create([[0, 0, 8, 20]])
    dets = Boxes.create([[0, 1, 8, 20], [100, 0, 108, 20], [0, 0, 8, 20]], [0.9, 0.8, 0.7])
    m = match_frame(dets, truth)
    assert m.truth_of.tolist() == [IGNORED, -1, 0]
    assert (m.tp, m.fp, m.fn) == (1, 1, 0)
