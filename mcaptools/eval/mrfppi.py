"""Miss rate against false positives per image (MR-FPPI) and the log-average miss rate (LAMR).

The Caltech pedestrian convention (Dollar et al. 2012, the `bbGt.compRoc` / `dbEval` code):

* The detections of every image are matched to the truth at IoU 0.5 (greedy in decreasing
  score, `mcaptools.eval.matching.match_frame`); a detection lying in an ignored truth box
  (half its area or more, Caltech's ignore regions) is dropped, neither a TP nor a FP.
  Greedy matching in score order makes the matches at any score threshold the prefix of the
  matches of all detections, so one matching gives the whole curve.
* Sweeping the score threshold down through the detections' distinct scores: FPPI =
  cumulative false positives / number of images, miss rate = 1 - cumulative true positives /
  truth boxes. Tied scores give one point (Caltech gives one per detection; the points
  inside a tie are not reachable by any threshold).
* LAMR: nine reference FPPIs evenly spaced in log space over [1e-2, 1e0]; the miss rate at a
  reference is that of the curve point with the largest FPPI not above it (the lowest
  threshold whose FPPI still fits). Where even the highest threshold exceeds the reference,
  the curve starts, as Caltech's does (it prepends FPPI -inf, recall 0), from "no
  detections": miss rate 1. LAMR = exp(mean(log(max(MR, 1e-10)))), so a perfect detector
  scores 1e-10, and a detector that finds nothing 1.

FPPI is *false positives per image*, not 1 - precision (a widely copied mistake): with many
images and few false positives the two differ by orders of magnitude.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mcaptools.eval.matching import IGNORED, IOU_THRESHOLD, match_frame
from mcaptools.types import BoolArray, Boxes, FloatArray

REFERENCE_FPPI_LOW = 1e-2
REFERENCE_FPPI_HIGH = 1e0
REFERENCE_POINTS = 9
MISS_RATE_FLOOR = 1e-10
"""Miss rates are clipped to this before the log (a perfect detector would give log 0)."""


def reference_fppi() -> FloatArray:
    """The nine reference FPPIs: 10 ** linspace(-2, 0, 9)."""
    return np.asarray(
        np.logspace(np.log10(REFERENCE_FPPI_LOW), np.log10(REFERENCE_FPPI_HIGH), REFERENCE_POINTS),
        np.float64,
    )


@dataclass(frozen=True)
class MrFppiCurve:
    """One point per distinct score threshold, in decreasing threshold (increasing FPPI)."""

    thresholds: FloatArray
    fppi: FloatArray
    miss_rate: FloatArray
    images: int
    truths: int

    def miss_rate_at(self, reference: FloatArray) -> FloatArray:
        """Miss rate of the largest-FPPI point with FPPI <= each reference (1 where none)."""
        # fppi is non-decreasing: the last point not above r is searchsorted(right) - 1
        if len(self.fppi) == 0:
            return np.ones(len(reference))
        index = np.searchsorted(self.fppi, reference, side="right") - 1
        found = np.where(index >= 0, self.miss_rate[np.maximum(index, 0)], 1.0)
        return np.asarray(found, np.float64)

    @property
    def lamr(self) -> float:
        """The log-average miss rate over `reference_fppi()` (NaN without truth boxes)."""
        if self.truths == 0:
            return float("nan")
        mr = np.maximum(self.miss_rate_at(reference_fppi()), MISS_RATE_FLOOR)
        return float(np.exp(np.mean(np.log(mr))))


def curve_from_scores(
    scores: FloatArray, is_tp: BoolArray, truths: int, images: int
) -> MrFppiCurve:
    """The curve from the scored detections of all images (ignored ones already dropped):
    `is_tp[i]` whether detection i matched a truth box, `truths` the truth boxes counted."""
    scores = np.asarray(scores, np.float64)
    tp_flags = np.asarray(is_tp, bool)
    order = np.argsort(-scores, kind="stable")
    scores, tp_flags = scores[order], tp_flags[order]
    tp = np.cumsum(tp_flags)
    fp = np.cumsum(~tp_flags)
    # one point per distinct threshold: the last detection of each run of equal scores
    last = np.append(scores[1:] != scores[:-1], True) if len(scores) else np.zeros(0, bool)
    recall = tp[last] / truths if truths else np.zeros(int(last.sum()))
    return MrFppiCurve(
        thresholds=scores[last],
        fppi=np.asarray(fp[last] / max(1, images), np.float64),
        miss_rate=np.asarray(1.0 - recall, np.float64),
        images=images,
        truths=truths,
    )


def mr_fppi(
    frames: Sequence[tuple[Boxes, Boxes, BoolArray | None]],
    iou_threshold: float = IOU_THRESHOLD,
) -> MrFppiCurve:
    """The curve of (detections, truth, ignore mask) per image, all images counted."""
    scores, flags = [np.zeros(0)], [np.zeros(0, bool)]
    truths = 0
    for detections, truth, ignore in frames:
        m = match_frame(detections, truth, iou_threshold, ignore)
        kept = m.truth_of != IGNORED
        scores.append(detections.score[kept])
        flags.append(m.truth_of[kept] >= 0)
        truths += m.truths
    return curve_from_scores(np.concatenate(scores), np.concatenate(flags), truths, len(frames))
