"""`mcaptools detect`: the detector on image files."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TypedDict

import cv2
import numpy as np

from mcaptools.detect import DetectorConfig
from mcaptools.detect.tiling import TileConfig, detect_tiled
from mcaptools.errors import InputError
from mcaptools.types import UInt8Array


class BoxRecord(TypedDict):
    box: list[float]
    score: float


def read_rgb(path: Path) -> UInt8Array:
    """An image file as (H, W, 3) uint8 RGB; InputError when it is missing or not an image."""
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise InputError(f"{path}: not an image OpenCV can read (PNG, JPEG, ...)")
    return np.asarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), np.uint8)


def detect_image_files(
    paths: Sequence[Path],
    detector_spec: str,
    config: DetectorConfig,
    tile: TileConfig,
    person_class: int | None = None,
) -> dict[Path, list[BoxRecord]]:
    """Boxes (pixels) and scores per image, one detector call per image and its tiles."""
    from mcaptools.detect.loader import load_detector

    images = {path: read_rgb(path) for path in paths}
    detector = load_detector(detector_spec, config, person_class)
    out: dict[Path, list[BoxRecord]] = {}
    for path, image in images.items():
        (boxes,) = detect_tiled(detector, [image], tile)
        order = np.argsort(-boxes.score, kind="stable")
        out[path] = [
            {
                "box": [round(float(v), 2) for v in boxes.xyxy[i]],
                "score": round(float(boxes.score[i]), 4),
            }
            for i in order
            if boxes.score[i] >= config.min_score
        ]
    return out
