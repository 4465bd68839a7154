"""Ground-truth pedestrian boxes of a rendered camera frame.

The box of a pedestrian is the exact image extent of its body: the union of the tangent
rectangles of its ellipsoids' projected outlines (each ellipsoid projects to a conic; the dual
conic C* = K (M - c c^T) K^T gives its vertical and horizontal tangents), each clipped to the
image.
An ellipsoid that reaches behind the near plane uses its clipped bounding box instead. Boxes
are in pixel-edge coordinates ((0, 0) is the top-left corner of the top-left pixel, so a
projected u maps to x = u + 0.5).

Visibility is measured from the renderer: pixels that show the pedestrian in the final image
over the pixels it would cover in the image with nothing else there. Truncation by the image
border is not occlusion. `range_m` is the distance from the camera's optical centre to the
pedestrian's torso centre.

Boxes and ranges are rounded to `TRUTH_DECIMALS` places: the geometry behind them (norms,
matrix products, conic roots) rounds its last bit differently on other CPUs (an AMD EPYC gave
17.347221520448713 m where an Intel Xeon gave 17.34722152044871), and truth is what every
evaluation counts against, so it must be the same on any machine.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mcaptools.sim.camera import CameraModel, RenderResult, projected_extent
from mcaptools.sim.geometry import Primitive, ellipsoid_matrix
from mcaptools.sim.pedestrian import PosedPedestrian
from mcaptools.types import Boxes, BoxSource, FloatArray

#: Pixel-centre projection coordinates (u) sit half a pixel left of box coordinates (x).
PIXEL_CENTRE_OFFSET = 0.5
TRUTH_DECIMALS = 3
"""Decimal places of truth boxes (pixels) and ranges (metres): a thousandth of a pixel and a
millimetre, far below what any detector or LiDAR resolves, and far above the 1e-13 by which
two CPUs' arithmetic differ (so a value lands on the other side of a rounding step with a
chance of about 1e-10)."""


@dataclass(frozen=True)
class TruthConfig:
    """Which pedestrians get a truth box: at least `min_visibility` of them visible."""

    min_visibility: float = 0.05


def ellipsoid_extent(
    prim: Primitive, camera: CameraModel, world_from_camera: FloatArray
) -> tuple[float, float, float, float] | None:
    """(u_min, u_max, v_min, v_max) of an ellipsoid's projection (pixel-centre coordinates)."""
    rot, origin = world_from_camera[:3, :3], world_from_camera[:3, 3]
    c = rot.T @ (prim.center - origin)
    M = rot.T @ ellipsoid_matrix(prim) @ rot
    if c[2] - np.sqrt(M[2, 2]) <= camera.near_m:
        return projected_extent((prim.corners() - origin) @ rot, camera)
    K = camera.intrinsics()
    C = K @ (M - np.outer(c, c)) @ K.T
    u = _tangents(C[0, 0], C[0, 2], C[2, 2])
    v = _tangents(C[1, 1], C[1, 2], C[2, 2])
    return u[0], u[1], v[0], v[1]


def _tangents(c_aa: float, c_a2: float, c_22: float) -> tuple[float, float]:
    """Both roots of c_aa - 2 x c_a2 + x^2 c_22 = 0 (the dual conic's tangent lines)."""
    root = np.sqrt(max(c_a2 * c_a2 - c_aa * c_22, 0.0))
    a, b = (c_a2 - root) / c_22, (c_a2 + root) / c_22
    return float(min(a, b)), float(max(a, b))


def pedestrian_box(
    ped: PosedPedestrian, camera: CameraModel, world_from_camera: FloatArray
) -> FloatArray | None:
    """(4,) [x_min, y_min, x_max, y_max] of the pedestrian's body in the image, or None.

    Each body part's extent is clipped to the image before the union, so a pedestrian cut by
    the image border gets the box of what is inside the image.
    """
    boxes = []
    for part in ped.parts:
        extent = ellipsoid_extent(part, camera, world_from_camera)
        if extent is None:
            continue
        u0, u1, v0, v1 = (e + PIXEL_CENTRE_OFFSET for e in extent)
        box = np.clip([u0, v0, u1, v1], 0.0, [camera.width, camera.height] * 2)
        if box[2] > box[0] and box[3] > box[1]:
            boxes.append(box)
    if not boxes:
        return None
    arr = np.array(boxes)
    return np.array([arr[:, 0].min(), arr[:, 1].min(), arr[:, 2].max(), arr[:, 3].max()])


def truth_boxes(
    pedestrians: Sequence[PosedPedestrian],
    rendered: RenderResult,
    camera: CameraModel,
    world_from_camera: FloatArray,
    config: TruthConfig,
) -> Boxes:
    """Truth boxes (source TRUTH, track id = pedestrian id) of the pedestrians in view."""
    rows: list[tuple[FloatArray, int, float, float]] = []
    origin = world_from_camera[:3, 3]
    for ped in pedestrians:
        own = rendered.own_pixels.get(ped.ped_id, 0)
        if own == 0:
            continue
        visibility = rendered.visible_pixels(ped.ped_id) / own
        box = pedestrian_box(ped, camera, world_from_camera)
        if box is None or visibility < config.min_visibility:
            continue
        range_m = round(float(np.linalg.norm(ped.centre - origin)), TRUTH_DECIMALS)
        rows.append((np.round(box, TRUTH_DECIMALS), ped.ped_id, visibility, range_m))
    if not rows:
        return Boxes.empty()
    return Boxes.create(
        np.array([r[0] for r in rows]),
        score=np.ones(len(rows)),
        track_id=[r[1] for r in rows],
        source=np.full(len(rows), BoxSource.TRUTH),
        range_m=[r[3] for r in rows],
        visibility=[r[2] for r in rows],
    )
