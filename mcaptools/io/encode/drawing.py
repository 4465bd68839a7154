"""What the annotation channels draw, whatever their encoding: the box styles on the camera
image, and the cube of a tracked pedestrian in 3D. `io/encode/foxglove.py` draws them as
foxglove.ImageAnnotations and foxglove.SceneUpdate, `io/encode/ros2.py` as
foxglove_msgs/ImageAnnotations and visualization_msgs/MarkerArray."""

from __future__ import annotations

from dataclasses import dataclass

from mcaptools.types import Boxes

RGBA = tuple[float, float, float, float]


@dataclass(frozen=True)
class BoxStyle:
    """How a set of boxes is drawn on the camera image: RGBA colour in [0, 1], line width in
    pixels, label font size in pixels."""

    color: RGBA
    thickness: float = 2.0
    font_size: float = 12.0


DETECTION_STYLE = BoxStyle((0.0, 1.0, 0.0, 1.0))
"""Detections: green."""
TRACK_STYLE = BoxStyle((0.0, 1.0, 1.0, 1.0), thickness=3.0)
"""Tracks: cyan."""
LABEL_BACKGROUND: RGBA = (0.0, 0.0, 0.0, 0.6)

Layer = tuple[Boxes, BoxStyle, list[str]]
"""Boxes drawn in one style, with one label per box ('' for none)."""


def corners(box: list[float]) -> list[tuple[float, float]]:
    """The 4 corners of an xyxy box, clockwise from the top left (a LINE_LOOP)."""
    x0, y0, x1, y1 = box
    return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]


def label_position(box: list[float], style: BoxStyle) -> tuple[float, float]:
    """Where a box's label starts: just above its top-left corner (text positions are the
    text's bottom left), kept inside the image."""
    return box[0], max(box[1] - 2.0, style.font_size)


@dataclass(frozen=True)
class Cube:
    """One tracked pedestrian in 3D: centre (x, y, z) in `frame_id` (metres), size (x, y, z)
    metres, and its label. `entity_id` names it in a foxglove.SceneUpdate; `namespace` and
    `track_id` in a visualization_msgs/Marker."""

    entity_id: str
    namespace: str
    track_id: int
    frame_id: str
    centre: tuple[float, float, float]
    size: tuple[float, float, float]
    label: str


TRACK_CUBE_COLOR: RGBA = (0.0, 1.0, 1.0, 0.5)
LABEL_LIFT_M = 0.3
"""How far above a cube its label floats."""
