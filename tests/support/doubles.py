"""Test doubles for parts that the unit tests stand in for (never used by the product)."""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from mcaptools.types import Boxes, UInt8Array


class BlobDetector:
    """A detector that "sees" bright rectangles: the bounding box of each connected bright blob
    of every image it is given; it records the image sizes of each call. Boxes around bright
    blobs (>= `min_px` pixels); score = blob's mean brightness / 255."""

    name = "blobs"
    input_size = (300, 300)

    def __init__(self, min_px: int = 4) -> None:
        self.calls: list[list[tuple[int, int]]] = []
        self.min_px = min_px

    def detect(self, images: Sequence[UInt8Array]) -> list[Boxes]:
        self.calls.append([im.shape[:2] for im in images])
        out = []
        for im in images:
            grey = im.max(axis=2)
            _n, _, stats, _ = cv2.connectedComponentsWithStats((grey > 100).astype(np.uint8))
            boxes = [(x, y, x + w, y + h) for x, y, w, h, area in stats[1:] if area >= self.min_px]
            out.append(Boxes.create(boxes, np.full(len(boxes), 0.9)))
        return out
