"""Detector scores that mean the same for every detector: the precision measured at each score.

A detector's raw score is its own scale: the bundled SSDLite gives a clear pedestrian 0.9, the
tests' YOLOv8 gives the same pedestrian 0.55 and tops out near 0.75. Thresholds fixed on
one scale (the tracker's birth and association scores) then fail on the other. A
`ScoreCalibration` maps a raw score to the fraction of the detector's boxes at that score that
were pedestrians (IoU >= 0.5 with a truth box) on labelled logs: isotonic regression (pool
adjacent violators) of hit / miss on the raw score, each pooled block shrunk toward 1/2 by one
pseudo-count of each, then made non-decreasing again.

The map is piecewise linear between the blocks' mean raw scores (flat beyond them), plus
`ORDER_SLOPE` x raw so that it is strictly increasing: boxes keep their order, so a detector's
own MR-FPPI curve and LAMR do not change; what changes is where its thresholds fall and how
its boxes rank against another sensor's.

`mcaptools calibrate` fits one from logs with ground truth (`mcaptools simulate` makes them);
the bundled detector ships with its own (`weights/ssdlite_person.calibration.json`), and a
YOLO file `model.onnx` uses `model.calibration.json` beside it when there is one.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mcaptools.detect import Detector
from mcaptools.errors import UsageError
from mcaptools.types import BoolArray, Boxes, FloatArray, UInt8Array

FORMAT = "mcaptools.score_calibration/1"
ORDER_SLOPE = 1e-3
"""Weight of the raw score added to the fitted map (keeps it strictly increasing)."""
SUFFIX = ".calibration.json"
"""A model file's calibration sits beside it: `model.onnx` -> `model.calibration.json`."""


@dataclass(frozen=True)
class ScoreCalibration:
    """raw score -> measured precision, as knots (`raw` increasing, `precision`
    non-decreasing), with what it was fitted on."""

    detector: str
    raw: tuple[float, ...]
    precision: tuple[float, ...]
    boxes: int
    """Detections the fit used."""
    hits: int
    """Of them, those that matched a truth box."""
    fitted_on: str
    """What the labelled logs were (free text: seeds, frames, the command)."""

    def __post_init__(self) -> None:
        raw, p = np.asarray(self.raw, float), np.asarray(self.precision, float)
        if len(raw) == 0 or len(raw) != len(p):
            raise UsageError(f"score calibration of {self.detector}: needs matching knots")
        if np.any(np.diff(raw) <= 0) or np.any(np.diff(p) < 0):
            raise UsageError(
                f"score calibration of {self.detector}: raw knots must increase and "
                "precisions must not decrease"
            )
        if raw.min() < 0 or raw.max() > 1 or p.min() < 0 or p.max() > 1:
            raise UsageError(f"score calibration of {self.detector}: knots must lie in [0, 1]")

    def apply(self, scores: FloatArray) -> FloatArray:
        """Calibrated scores in [0, 1], strictly increasing in the raw ones."""
        s = np.clip(np.asarray(scores, np.float64), 0.0, 1.0)
        fitted = np.interp(s, np.asarray(self.raw), np.asarray(self.precision))
        return np.asarray((1.0 - ORDER_SLOPE) * fitted + ORDER_SLOPE * s, np.float64)

    def to_json(self) -> str:
        return json.dumps({"format": FORMAT, **asdict(self)}, indent=1) + "\n"

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str) -> ScoreCalibration:
        if data.get("format") != FORMAT:
            raise UsageError(
                f"{where}: not a score calibration ({FORMAT}); make one with mcaptools calibrate"
            )
        try:
            return cls(
                detector=str(data["detector"]),
                raw=tuple(float(x) for x in data["raw"]),
                precision=tuple(float(x) for x in data["precision"]),
                boxes=int(data["boxes"]),
                hits=int(data["hits"]),
                fitted_on=str(data["fitted_on"]),
            )
        except (KeyError, TypeError, ValueError) as err:
            raise UsageError(f"{where}: damaged score calibration ({err}); refit it") from err

    @classmethod
    def load(cls, path: Path) -> ScoreCalibration:
        try:
            data = json.loads(path.read_text())
        except OSError as err:
            raise UsageError(f"{path}: cannot read the score calibration ({err.strerror})") from err
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise UsageError(f"{path}: not a score calibration (not JSON: {err})") from err
        if not isinstance(data, dict):
            raise UsageError(f"{path}: not a score calibration ({FORMAT})")
        return cls.from_dict(data, str(path))


def fit_calibration(
    scores: FloatArray, hits: BoolArray, detector: str, fitted_on: str
) -> ScoreCalibration:
    """Isotonic fit of `hits` (bool, matched a truth box) on raw `scores` (module docstring)."""
    s = np.asarray(scores, np.float64)
    y = np.asarray(hits, bool)
    if len(s) != len(y):
        raise ValueError("scores and hits differ in length")
    if len(s) < 2 or y.all() or not y.any():
        raise UsageError(
            f"calibrating {detector}: needs both true and false detections "
            f"({int(y.sum())} of {len(y)} matched a truth box); use more or harder logs"
        )
    order = np.argsort(s, kind="stable")
    blocks: list[list[float]] = []  # [sum of scores, hits, count]
    for i in order:
        blocks.append([s[i], float(y[i]), 1.0])
        # pool violators and ties alike: a run of misses (or of hits) is one block
        while len(blocks) > 1 and blocks[-2][1] / blocks[-2][2] >= blocks[-1][1] / blocks[-1][2]:
            top = blocks.pop()
            for k in range(3):
                blocks[-1][k] += top[k]
    raw = np.round(np.clip([b[0] / b[2] for b in blocks], 0.0, 1.0), 6)
    shrunk = np.round([(b[1] + 1.0) / (b[2] + 2.0) for b in blocks], 6)
    shrunk = np.maximum.accumulate(shrunk)
    keep = np.append(np.diff(raw) > 0, True)  # one knot per raw score: the last, highest
    return ScoreCalibration(
        detector=detector,
        raw=tuple(float(x) for x in raw[keep]),
        precision=tuple(float(x) for x in shrunk[keep]),
        boxes=len(s),
        hits=int(y.sum()),
        fitted_on=fitted_on,
    )


class CalibratedDetector:
    """A detector whose boxes carry calibrated scores (everything else is the inner one's)."""

    def __init__(self, inner: Detector, calibration: ScoreCalibration) -> None:
        self.inner = inner
        self.calibration = calibration
        self.name = inner.name
        self.input_size = inner.input_size

    def detect(self, images: Sequence[UInt8Array]) -> list[Boxes]:
        return [
            b.with_columns(score=self.calibration.apply(b.score)) if len(b) else b
            for b in self.inner.detect(images)
        ]
