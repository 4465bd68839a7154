"""Matching detections to truth, and the counts of the paper's Table I, on hand-made cases."""

from __future__ import annotations

import numpy as np
import pytest

from mcaptools.eval.matching import IGNORED, Counts, count, match_frame
from mcaptools.types import Boxes

TRUTH = Boxes.create([[0, 0, 10, 20], [50, 0, 60, 20]])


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
    m = match_frame(Boxes.create(detections, scores), TRUTH)
    assert (m.tp, m.fp, m.fn) == (tp, fp, fn)


def test_the_higher_score_takes_the_truth_box() -> None:
    dets = Boxes.create([[1, 0, 11, 20], [0, 0, 10, 20]], [0.5, 0.9])
    m = match_frame(dets, TRUTH)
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
    m = match_frame(dets, truth, ignore=np.array([False, True]))
    assert (m.tp, m.fp, m.fn) == (0, 1, 1)
    assert m.truth_of.tolist() == [IGNORED, -1]


def test_a_detection_inside_an_ignored_region_is_ignored_whatever_its_iou() -> None:
    """Caltech's ignore regions: a box of the visible part of an occluded pedestrian (IoU
    0.4 with his whole box, all of it inside) or two boxes on one ignored pedestrian are
    neither true nor false; a box mostly outside it is false."""
    truth = Boxes.create([[0, 0, 20, 50]])
    dets = Boxes.create([[0, 0, 20, 20], [5, 10, 15, 40], [10, 0, 40, 20]], [0.9, 0.8, 0.7])
    m = match_frame(dets, truth, ignore=np.array([True]))
    assert m.truth_of.tolist() == [IGNORED, IGNORED, -1]  # the third: 1/3 of it inside
    assert (m.tp, m.fp, m.fn) == (0, 1, 0)


def test_a_truth_box_not_ignored_is_matched_by_iou_only() -> None:
    truth = Boxes.create([[0, 0, 20, 50]])
    m = match_frame(Boxes.create([[0, 0, 20, 20]], [0.9]), truth)  # inside it, IoU 0.4
    assert (m.tp, m.fp, m.fn) == (0, 1, 1)
