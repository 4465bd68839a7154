"""Box geometry (mcaptools/boxes.py): IoU and NMS, as properties and known cases."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from mcaptools.boxes import iou_matrix, nms, pair_box

box_st = st.tuples(st.floats(0, 100), st.floats(0, 100), st.floats(0, 50), st.floats(0, 50)).map(
    lambda t: (t[0], t[1], t[0] + t[2], t[1] + t[3])
)


@settings(max_examples=200, deadline=None)
@given(a=st.lists(box_st, max_size=6), b=st.lists(box_st, max_size=6))
def test_iou_is_symmetric_and_in_unit_interval(
    a: list[tuple[float, ...]], b: list[tuple[float, ...]]
) -> None:
    m = iou_matrix(np.array(a).reshape(-1, 4), np.array(b).reshape(-1, 4))
    assert m.shape == (len(a), len(b))
    assert np.all((m >= 0) & (m <= 1))
    np.testing.assert_allclose(
        m, iou_matrix(np.array(b).reshape(-1, 4), np.array(a).reshape(-1, 4)).T
    )


def test_iou_of_known_boxes() -> None:
    m = iou_matrix(
        np.array([[0, 0, 10, 10]]), np.array([[5, 0, 15, 10], [0, 0, 10, 10], [20, 20, 30, 30]])
    )
    np.testing.assert_allclose(m, [[50 / 150, 1.0, 0.0]])


@settings(max_examples=100, deadline=None)
@given(boxes=st.lists(box_st, min_size=1, max_size=12), thr=st.floats(0.1, 0.9))
def test_nms_keeps_no_overlapping_pair(boxes: list[tuple[float, ...]], thr: float) -> None:
    xyxy = np.array(boxes)
    scores = np.linspace(1, 0.1, len(boxes))
    keep = nms(xyxy, scores, thr)
    kept = iou_matrix(xyxy[keep], xyxy[keep])
    np.fill_diagonal(kept, 0)
    assert np.all(kept <= thr)
    assert keep[0] == 0, "the best box is always kept"


def test_a_pair_box_is_the_cameras_reaching_down_to_the_lidars_feet() -> None:
    camera = [100.0, 50.0, 140.0, 150.0]  # a camera box that stops above the feet
    lidar = [95.0, 80.0, 150.0, 190.0]  # a sparse cluster: no head, wider, on the ground
    assert pair_box(camera, lidar).tolist() == [100.0, 50.0, 140.0, 190.0]
    higher = [95.0, 80.0, 150.0, 120.0]  # a LiDAR box ending above the camera's stays out
    assert pair_box(camera, higher).tolist() == camera
    assert camera == [100.0, 50.0, 140.0, 150.0]  # the input is not changed
