"""Pedestrian detectors. Only this package imports torch or onnxruntime, and only lazily
(`runtime.py`: which engine, device and threads).

A `Detector` takes RGB images of any sizes and returns, per image, `Boxes` in that image's
pixels (score in [0, 1], source UNKNOWN: the caller knows which sensor an image came from).
One `detect` call is one batched forward pass.
"""

from __future__ import annotations

from collections.abc import Generator, Sequence
from dataclasses import dataclass
from typing import Protocol, TypeVar

from mcaptools.types import Boxes, UInt8Array

T = TypeVar("T")

NO_DETECTOR = "none"
"""`--detector none`: no detection stage (depth images only)."""


@dataclass(frozen=True)
class DetectorConfig:
    """`min_score`: boxes below it (the detector's own, raw score) are dropped. `nms_iou`:
    the detector's own NMS overlap. `device`: auto (CUDA when available), cpu or cuda.
    `calibration`: how raw scores become calibrated ones (`detect/calibration.py`): auto (the
    bundled detector's own; for a model file, `MODEL.calibration.json` beside it, else raw),
    none (raw scores), or the path of a calibration file. `engine`: what runs the bundled
    detector (`detect/runtime.py`): auto (onnxruntime on CPU, torch on CUDA), torch,
    onnxruntime, or onnxruntime-int8 (its int8 graph, CPU only); a model file runs on the
    engine its format needs (and refuses onnxruntime-int8). `model_layout`: how a model
    file's outputs are read (`loader.MODEL_LAYOUTS`): auto (recognised from the graph,
    refused where not for sure: `yolo.py`, `detr.py`) or the family named."""

    min_score: float = 0.3
    nms_iou: float = 0.6
    device: str = "auto"
    calibration: str = "auto"
    engine: str = "auto"
    model_layout: str = "auto"


class Detector(Protocol):
    """What the pipeline needs of a detector."""

    name: str
    input_size: tuple[int, int]
    """(width, height) the network sees; images are resized (or tiled) to it."""

    def detect(self, images: Sequence[UInt8Array]) -> list[Boxes]:
        """One batched forward pass over (H_i, W_i, 3) uint8 RGB images."""
        ...


Views = Generator[list[UInt8Array], list[Boxes], T]
"""A frame's detection written as steps: it yields the images of its one detector call, is
sent their boxes (one Boxes an image, in order), and returns what it makes of them. Written
so, the frames of one synchronized camera group go through the network together
(`detect_together`), as one frame's views do."""


def detect_views(detector: Detector, views: Views[T]) -> T:
    """One frame's steps run on `detector` (one call)."""
    (result,) = detect_together(detector, [views])
    return result


def detect_together(detector: Detector, views: Sequence[Views[T]]) -> list[T]:
    """Several frames' steps from ONE `detector.detect` call over all their images."""
    wanted = [next(v) for v in views]
    found = detector.detect([image for images in wanted for image in images])
    results = []
    start = 0
    for steps, images in zip(views, wanted, strict=True):
        try:
            steps.send(found[start : start + len(images)])
        except StopIteration as done:
            results.append(done.value)
        else:
            raise RuntimeError("a frame's detection asked for a second detector call")
        start += len(images)
    return results
