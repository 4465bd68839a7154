"""Detections against ground truth: one-to-one matching at an IoU threshold.

The PASCAL/Caltech convention: detections are taken in decreasing score, each matched to the
still unmatched truth box it overlaps most, if that IoU is at least `iou_threshold`; a
detection with no such truth box is a false positive, a truth box no detection matched a miss.
A truth box marked ignore is a region, as in the Caltech toolbox's `bbGt evalRes` (Dollar et
al., 2012): a detection no other truth box took is neither true nor false when at least
`iou_threshold` of its own area lies in it (any part of an occluded or too small pedestrian,
and as many detections as fall there), not by IoU.

Boxes are standardised first, as Caltech's `dbEval` does before `evalRes`: every detection and
every truth box not ignored keeps its height and centre and takes the width `ASPECT_RATIO`
times its height (a labeller's box around a stride, open arms or a pram, and a detector's
around a far silhouette, differ in width more than a person does; ignore regions keep theirs),
and detections shorter than `MIN_DETECTION_HEIGHT_PX` (the reasonable subset's least height
over Caltech's 1.25 "expanded filtering") are dropped: they are neither true nor false.
`aspect_ratio=None` and `min_detection_height_px=0` match the boxes as given.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mcaptools.boxes import areas, intersections, iou_matrix
from mcaptools.eval.truth import MIN_HEIGHT_PX
from mcaptools.types import BoolArray, Boxes, FloatArray, IntArray

IOU_THRESHOLD = 0.5
"""The paper's (and PASCAL's) match threshold."""
ASPECT_RATIO = 0.41
"""Width over height every matched box is standardised to (Caltech's `dbEval`)."""
EXPANDED_FILTER = 1.25
"""Caltech's expanded filtering: detections down to the least truth height over this count."""
MIN_DETECTION_HEIGHT_PX = MIN_HEIGHT_PX / EXPANDED_FILTER


IGNORED = -2
"""`truth_of` value of a detection that matched only an ignored truth box (neither TP nor FP)."""


@dataclass(frozen=True)
class FrameMatch:
    """One image: `truth_of[i]` is the truth box detection i matched (-1: a false positive,
    IGNORED: it fell on a truth box marked ignore); `truths`: truth boxes not ignored."""

    truth_of: IntArray
    truths: int

    @property
    def tp(self) -> int:
        return int(np.count_nonzero(self.truth_of >= 0))

    @property
    def fp(self) -> int:
        return int(np.count_nonzero(self.truth_of == -1))

    @property
    def fn(self) -> int:
        return self.truths - self.tp


def match_frame(
    detections: Boxes,
    truth: Boxes,
    iou_threshold: float = IOU_THRESHOLD,
    ignore: BoolArray | None = None,
    aspect_ratio: float | None = ASPECT_RATIO,
    min_detection_height_px: float = MIN_DETECTION_HEIGHT_PX,
) -> FrameMatch:
    """Greedy one-to-one matching in decreasing detection score (ties: lower index first), of
    the boxes standardised to `aspect_ratio` (the module docstring).

    Truth boxes marked in `ignore` (too small, too occluded, or not of the evaluated class)
    are not counted as misses, and a detection that matched nothing else and lies in one of
    them by `iou_threshold` of its own area is not counted as a false positive. Detections
    shorter than `min_detection_height_px` are not counted at all (IGNORED).
    """
    ignored = np.zeros(len(truth), bool) if ignore is None else np.asarray(ignore, bool)
    found, truth_xyxy = detections.xyxy, truth.xyxy
    if aspect_ratio is not None:
        found = standardised(found, aspect_ratio)
        truth_xyxy = np.where(ignored[:, None], truth_xyxy, standardised(truth_xyxy, aspect_ratio))
    short = (found[:, 3] - found[:, 1]) < min_detection_height_px
    truth_of = np.where(short, IGNORED, -1).astype(np.int64)
    if len(detections) and len(truth):
        iou = iou_matrix(found, truth_xyxy)
        inside = intersections(found, truth_xyxy[ignored])
        inside = inside / np.maximum(areas(found), 1e-9)[:, None]
        taken = ignored.copy()
        for i in np.lexsort((np.arange(len(detections)), -detections.score)):
            if short[i]:
                continue
            candidates = np.where(taken, -1.0, iou[i])
            j = int(np.argmax(candidates))
            if candidates[j] >= iou_threshold:
                truth_of[i] = j
                taken[j] = True
            elif np.any(inside[i] >= iou_threshold):
                truth_of[i] = IGNORED
    return FrameMatch(truth_of, int(np.count_nonzero(~ignored)))


def standardised(xyxy: FloatArray, aspect_ratio: float) -> FloatArray:
    """Boxes (N, 4) with their height and centre kept and `aspect_ratio` times their height
    as their width."""
    xyxy = np.asarray(xyxy, np.float64).reshape(-1, 4)
    centre = (xyxy[:, 0] + xyxy[:, 2]) / 2.0
    half = aspect_ratio * (xyxy[:, 3] - xyxy[:, 1]) / 2.0
    return np.stack([centre - half, xyxy[:, 1], centre + half, xyxy[:, 3]], axis=1)


@dataclass(frozen=True)
class Counts:
    """TP, FP and FN summed over images, and what the paper's Table I derives from them."""

    tp: int
    fp: int
    fn: int
    images: int

    @property
    def precision(self) -> float:
        return self.tp / (self.tp + self.fp) if self.tp + self.fp else 0.0

    @property
    def recall(self) -> float:
        return self.tp / (self.tp + self.fn) if self.tp + self.fn else 0.0

    @property
    def accuracy(self) -> float:
        """TP / (TP + FP + FN), as the paper defines it."""
        total = self.tp + self.fp + self.fn
        return self.tp / total if total else 0.0


def count(matches: list[FrameMatch]) -> Counts:
    return Counts(
        tp=sum(m.tp for m in matches),
        fp=sum(m.fp for m in matches),
        fn=sum(m.fn for m in matches),
        images=len(matches),
    )
