"""The band (`mcaptools.detect.band`): its rows from the camera's geometry, its strips packed
into the model's input, and boxes found there mapped back to the image."""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np
import pytest

from mcaptools.detect.band import (
    BandConfig,
    band_canvases,
    band_layout,
    band_rows,
    from_band,
    ground_height_m,
    near_range_m,
    whole_from_band,
)
from mcaptools.types import Boxes, CameraCalibration, UInt8Array

WIDTH, HEIGHT, FOCAL, CAMERA_HEIGHT_M = 1600, 900, 1200.0, 1.5


def level_camera(pitch_deg: float = 0.0) -> tuple[np.ndarray, CameraCalibration]:
    """A LiDAR frame with z up and x forward, the ground at z = -CAMERA_HEIGHT_M, and a
    camera at its origin looking along x (pitched down by `pitch_deg`)."""
    # camera axes: x right, y down, z forward
    to_camera = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    a = np.radians(pitch_deg)
    pitch = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(a), -np.sin(a)], [0.0, np.sin(a), np.cos(a)]])
    transform = np.eye(4)
    transform[:3, :3] = pitch @ to_camera
    K = np.array([[FOCAL, 0.0, WIDTH / 2], [0.0, FOCAL, HEIGHT / 2], [0.0, 0.0, 1.0]])
    calib = CameraCalibration("camera", WIDTH, HEIGHT, K, np.hstack([K, np.zeros((3, 1))]))
    return transform, calib


def row_of(distance_m: float, height_m: float) -> float:
    """The row of a point straight ahead of the level camera, `height_m` above the ground."""
    return HEIGHT / 2 + FOCAL * (CAMERA_HEIGHT_M - height_m) / distance_m


UP = np.array([0.0, 0.0, 1.0])


def test_the_band_holds_a_small_pedestrian_and_not_a_near_one() -> None:
    cfg = BandConfig(margin_px=0)
    transform, calib = level_camera()
    near_m = 15.0
    top, bottom = band_rows(transform, calib, UP, -CAMERA_HEIGHT_M, near_m, cfg) or (0, 0)
    # a pedestrian at the near range, straight ahead: his head and feet inside
    assert top <= row_of(near_m, cfg.top_m) and row_of(near_m, 0.0) <= bottom
    # the horizon is inside, and the band is no taller than the near range's head-to-feet
    # rows at the image's edge columns (the depth there is the range times cos(half FOV))
    assert top < HEIGHT / 2 < bottom
    half_fov = np.arctan(WIDTH / 2 / FOCAL)
    at_edge = near_m * np.cos(half_fov)
    assert bottom - top <= FOCAL * cfg.top_m / at_edge + 2
    # a pedestrian at half the near range has his feet below the band (the whole image sees him)
    assert row_of(near_m / 2, 0.0) > bottom


def test_a_camera_pitched_down_sees_the_band_higher() -> None:
    cfg = BandConfig()
    level = band_rows(*level_camera(), UP, -CAMERA_HEIGHT_M, 15.0, cfg)
    pitched = band_rows(*level_camera(pitch_deg=5.0), UP, -CAMERA_HEIGHT_M, 15.0, cfg)
    assert level is not None and pitched is not None
    shift = FOCAL * np.tan(np.radians(5.0))
    assert pitched[0] < level[0] - shift / 2 and pitched[1] < level[1] - shift / 2


def test_no_band_for_a_camera_looking_up() -> None:
    transform, calib = level_camera(pitch_deg=-80.0)
    assert band_rows(transform, calib, UP, -CAMERA_HEIGHT_M, 15.0, BandConfig()) is None


def test_the_ground_under_the_lidar() -> None:
    rng = np.random.default_rng(0)
    ground = np.column_stack([rng.uniform(-20, 20, (2000, 2)), np.full(2000, -1.8)])
    things = np.column_stack([rng.uniform(-20, 20, (500, 2)), rng.uniform(-1.8, 2.0, 500)])
    points = np.concatenate([ground, things]).astype(np.float32)
    assert ground_height_m(points, UP) == pytest.approx(-1.8, abs=0.01)
    assert ground_height_m(np.zeros((0, 3), np.float32), UP) is None


def test_the_near_range_is_where_a_pedestrian_turns_small() -> None:
    cfg = BandConfig(small_px=64.0, person_height_m=1.7)
    near = near_range_m(1200.0, 0.4, cfg)
    assert 0.4 * 1200.0 * 1.7 / near == pytest.approx(64.0)


def test_the_strips_cover_the_band_and_fit_the_canvases() -> None:
    cfg = BandConfig()
    layout = band_layout(WIDTH, HEIGHT, (400, 660), (640, 640), cfg)
    assert layout is not None
    assert layout.scale >= cfg.min_gain * 0.4 and layout.scale <= cfg.max_scale
    assert layout.canvases <= cfg.canvases
    xs = sorted((x0, x1) for x0, _, x1, _ in layout.strips)
    assert xs[0][0] == 0 and xs[-1][1] == WIDTH
    side = xs[0][1] - xs[0][0]
    for (_, end), (start, _) in itertools.pairwise(xs):
        assert end - start >= cfg.overlap * side - 1  # neighbours overlap
    assert all((y0, y1) == (400, 660) for _, y0, _, y1 in layout.strips)
    strip_h = round(260 * layout.scale)
    assert layout.whole_rows == 360  # the whole image heads the first canvas
    for k in range(layout.canvases):
        rows = sorted(r for c, r in layout.places if c == k)
        if not rows:
            continue  # the first canvas may hold the whole image alone
        assert rows[-1] + strip_h <= 640 and (k > 0 or rows[0] >= 360)
        assert all(b - a >= strip_h for a, b in itertools.pairwise(rows))


def test_no_layout_where_the_band_gains_nothing() -> None:
    # the whole image's height as the band: with the whole image heading the first canvas,
    # two canvases do not hold it at 1.5x the whole image's scale; without, one canvas
    # does not either, and two hold its halves at 0.7x (1.75x the whole's)
    assert band_layout(WIDTH, HEIGHT, (0, HEIGHT), (640, 640), BandConfig(canvases=2)) is None
    one = BandConfig(canvases=1)
    assert band_layout(WIDTH, HEIGHT, (0, HEIGHT), (640, 640), one, with_whole=False) is None
    two = BandConfig(canvases=2)
    halves = band_layout(WIDTH, HEIGHT, (0, HEIGHT), (640, 640), two, with_whole=False)
    assert halves is not None and len(halves.strips) == 2 and halves.scale >= 0.6


def bright_boxes(canvas: UInt8Array) -> Boxes:
    """A stand-in detector: the bounding box of each bright blob of a canvas."""
    import cv2

    mask = (canvas.min(axis=2) > 200).astype(np.uint8)
    count, _, stats, _ = cv2.connectedComponentsWithStats(mask)
    xyxy = [[x, y, x + w, y + h] for x, y, w, h, _ in stats[1:count]]
    return Boxes.create(np.array(xyxy, np.float64).reshape(-1, 4), np.full(len(xyxy), 0.9))


def detect_all(canvases: Sequence[UInt8Array]) -> list[Boxes]:
    return [bright_boxes(c) for c in canvases]


def test_a_box_in_the_band_comes_back_at_its_image_pixels() -> None:
    image = np.zeros((HEIGHT, WIDTH, 3), np.uint8)
    person = (1000, 470, 1030, 540)  # a small pedestrian inside the band's rows
    image[person[1] : person[3], person[0] : person[2]] = 255
    layout = band_layout(WIDTH, HEIGHT, (420, 600), (640, 640), BandConfig())
    assert layout is not None
    found = from_band(detect_all(band_canvases(image, layout)), layout, WIDTH, HEIGHT, 2.0)
    assert len(found) >= 1  # seen in each strip holding it whole
    tolerance = 1.5 / layout.scale
    assert np.all(np.abs(found.xyxy - np.array(person)) <= tolerance)


def test_boxes_cut_by_the_band_or_a_strip_are_dropped() -> None:
    image = np.zeros((HEIGHT, WIDTH, 3), np.uint8)
    image[380:560, 200:260] = 255  # a near pedestrian reaching above the band
    layout = band_layout(WIDTH, HEIGHT, (420, 600), (640, 640), BandConfig())
    assert layout is not None
    found = from_band(detect_all(band_canvases(image, layout)), layout, WIDTH, HEIGHT, 2.0)
    assert len(found) == 0
    # a box across two stacked strips of a canvas is no box of the image
    k, second = next(
        (k, r) for k, r in layout.places if sum(c == k for c, _ in layout.places) >= 2 and r > 0
    )
    across = Boxes.create(np.array([[10.0, second - 20.0, 40.0, second + 20.0]]), np.array([0.9]))
    found_in = [across if c == k else Boxes.empty() for c in range(layout.canvases)]
    assert len(from_band(found_in, layout, WIDTH, HEIGHT, 2.0)) == 0


def test_the_whole_image_heads_the_first_canvas() -> None:
    """The whole image at its letterbox scale on the first canvas's top rows, where the
    letterbox padded with grey; the strips below it; each comes back to its own boxes."""
    image = np.zeros((HEIGHT, WIDTH, 3), np.uint8)
    near = (300, 200, 420, 800)  # a near pedestrian, taller than the band
    small = (1000, 470, 1030, 540)  # a small one in the band
    for x0, y0, x1, y1 in (near, small):
        image[y0:y1, x0:x1] = 255
    layout = band_layout(WIDTH, HEIGHT, (420, 600), (640, 640), BandConfig())
    assert layout is not None and layout.whole_scale == pytest.approx(0.4)
    assert layout.whole_rows == 360 and min(r for k, r in layout.places if k == 0) > 360
    found = detect_all(band_canvases(image, layout))
    whole = whole_from_band(found, layout, WIDTH, HEIGHT)
    # the whole image sees both; every box of the strips lies below its rows
    assert len(whole) == 2
    for want in (near, small):
        assert np.abs(whole.xyxy - np.array(want)).max(axis=1).min() <= 1.5 / 0.4
    in_band = from_band(found, layout, WIDTH, HEIGHT, 2.0)
    assert len(in_band) >= 1 and np.all(
        np.abs(in_band.xyxy - np.array(small)) <= 1.5 / layout.scale
    )
    # without the whole image, the strips start at the top of the first canvas
    alone = band_layout(WIDTH, HEIGHT, (420, 600), (640, 640), BandConfig(), with_whole=False)
    assert alone is not None and alone.whole_scale is None and (0, 0) in alone.places
