"""The comparisons golden tests rest on: each passes what another CPU's last-bit rounding
does and fails on a real change (tests/support/logcontent.py, digest.py, golden.py)."""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mcaptools.depth import depth_to_jet
from mcaptools.pipeline import PipelineConfig, annotate_log
from mcaptools.sim import SimConfig, SimFrame, simulate_frames, write_simulated_log
from tests.conftest import SAMPLE_LOGS
from tests.support import digest, golden
from tests.support.digest import BoxTolerance, compare_box_rows
from tests.support.logcontent import content_differences

SMALL = SimConfig(seed=5, frames=2, width=160, height=96, pedestrians=3, lidar_beams=8)


def _points(f: SimFrame, fn: Callable[[np.ndarray], np.ndarray]) -> SimFrame:
    return replace(f, scan=replace(f.scan, points=fn(f.scan.points).astype(np.float32)))


def _pixels(f: SimFrame, fn: Callable[[np.ndarray], np.ndarray]) -> SimFrame:
    rgb = np.clip(fn(f.image.rgb.astype(np.int16)), 0, 255).astype(np.uint8)
    return replace(f, image=replace(f.image, rgb=rgb))


def _truth(f: SimFrame, dx_px: float) -> SimFrame:
    boxes = f.truth.boxes.with_columns(xyxy=f.truth.boxes.xyxy + np.array([dx_px, 0, dx_px, 0]))
    return replace(f, truth=replace(f.truth, boxes=boxes))


def _one_pixel_up(rgb: np.ndarray) -> np.ndarray:
    out = rgb.copy()
    out[40, 80] += 1
    return out


ALTERATIONS: dict[str, tuple[Callable[[SimFrame], SimFrame], bool]] = {
    # what another CPU may do: the same content
    "points one float32 step": (lambda f: _points(f, lambda p: np.nextafter(p, np.inf)), True),
    "one pixel one level": (lambda f: _pixels(f, _one_pixel_up), True),
    # real changes
    "truth 0.01 px right": (lambda f: _truth(f, 0.01), False),
    "image 3 levels brighter": (lambda f: _pixels(f, lambda p: p + 3), False),
    "points 2 cm forward": (lambda f: _points(f, lambda p: p + np.array([0.02, 0, 0])), False),
    "camera stamp 1 ns later": (
        lambda f: replace(f, image=replace(f.image, stamp_ns=f.image.stamp_ns + 1)),
        False,
    ),
}


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[SimFrame]]:
    frames = list(simulate_frames(SMALL))
    path = tmp_path_factory.mktemp("ref") / "ref.mcap"
    write_simulated_log(path, SMALL, frames)
    return path, frames


@pytest.mark.parametrize("name", list(ALTERATIONS))
def test_log_content_passes_rounding_and_fails_real_changes(
    tmp_path: Path, reference: tuple[Path, list[SimFrame]], name: str
) -> None:
    alter, same = ALTERATIONS[name]
    path, frames = reference
    write_simulated_log(tmp_path / "x.mcap", SMALL, [alter(f) for f in frames])
    differences = content_differences(tmp_path / "x.mcap", path)
    assert (differences == []) == same, differences


def test_log_content_counts_messages(
    tmp_path: Path, reference: tuple[Path, list[SimFrame]]
) -> None:
    path, frames = reference
    write_simulated_log(tmp_path / "x.mcap", SMALL, frames[:1])
    assert any("message counts differ" in d for d in content_differences(tmp_path / "x.mcap", path))


ROW = [10.0, 20.0, 30.0, 60.0, 0.8, 3, 7, 12.5]
"""A box row: x_min, y_min, x_max, y_max, score, source, track id, range."""


def _rows(*boxes: list[Any]) -> list[dict[str, Any]]:
    return [{"stamp_ns": 5, "boxes": list(boxes)}]


def _moved(row: list[Any], **changes: float) -> list[Any]:
    out = list(row)
    for name, value in changes.items():
        index = {"x": 0, "score": 4, "source": 5, "track": 6, "range": 7}[name]
        out[index] = out[index] + value if name == "x" else value
        if name == "x":
            out[2] += value
    return out


@pytest.mark.parametrize(
    ("got", "same"),
    [
        (_rows(_moved(ROW, x=1e-3)), True),  # another CPU: 25x what torch's paths differ by
        (_rows(_moved(ROW, score=0.8 + 1e-5)), True),
        (_rows(_moved(ROW, x=1.0)), False),  # one pixel
        (_rows(_moved(ROW, x=0.1)), False),
        (_rows(_moved(ROW, score=0.7)), False),
        (_rows(_moved(ROW, source=4)), False),
        (_rows(_moved(ROW, track=8)), False),
        (_rows(_moved(ROW, range=12.6)), False),
        (_rows(), False),  # a box lost
        (_rows(ROW, _moved(ROW, x=200)), False),  # a box more
    ],
)
def test_box_rows_pass_rounding_and_fail_real_changes(
    got: list[dict[str, Any]], same: bool
) -> None:
    assert (compare_box_rows(got, _rows(ROW), BoxTolerance()) == []) == same


def test_boxes_pair_in_any_order() -> None:
    other = _moved(ROW, x=100)
    assert compare_box_rows(_rows(other, ROW), _rows(ROW, other)) == []


def test_regenerating_writes_the_file_and_fails(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(golden, "GOLDEN_DIR", tmp_path / "tests" / "golden")
    monkeypatch.setenv(golden.UPDATE_ENV, "1")
    with pytest.raises(pytest.fail.Exception, match="rerun without MCAPTOOLS_UPDATE_GOLDEN"):
        golden.check_golden("x.json", {"a": [1, 2]}, golden.equal)
    assert json.loads((tmp_path / "tests" / "golden" / "x.json").read_text()) == {"a": [1, 2]}
    monkeypatch.delenv(golden.UPDATE_ENV)
    golden.check_golden("x.json", {"a": [1, 2]}, golden.equal)
    with pytest.raises(pytest.fail.Exception, match=r"/a\[1\]: 3, golden 2"):
        golden.check_golden("x.json", {"a": [1, 3]}, golden.equal)


# -- image moments (tests/support/digest.py) on the real day sample's depth-only output ---------

DEPTH_TOPICS = ("/camera/front/image/depth", "/lidar/top/points/range_image")
COLOUR_TOPIC = "/camera/front/image/depth_color"


@pytest.fixture(scope="module")
def day_images(tmp_path_factory: pytest.TempPathFactory) -> digest.LogImages:
    out = tmp_path_factory.mktemp("day") / "out.mcap"
    annotate_log(SAMPLE_LOGS / "day_foxglove.mcap", out, PipelineConfig(detector="none"))
    return digest.read_images(out)


def _altered(log: digest.LogImages, topic: str, alter: Callable[[np.ndarray], np.ndarray]) -> Any:
    """The digest of `log` with every image of `topic` altered, the colour images made again
    from the camera's altered depth as ped-annotate makes them."""
    images = dict(log.images)
    images[topic] = [(t, alter(a.copy())) for t, a in log.images[topic]]
    if topic == DEPTH_TOPICS[0]:
        images[COLOUR_TOPIC] = [(t, depth_to_jet(a, log.max_range_m)) for t, a in images[topic]]
    return digest.moments_of(replace(log, images=images))


def _steps(direction: float) -> Callable[[np.ndarray], np.ndarray]:
    """Every depth one float32 step further (or nearer): the most another CPU's rounding does,
    to every pixel at once and in the same direction."""
    return lambda d: np.where(d > 0, np.nextafter(d, np.float32(direction)), d)


def _worst_pixel(d: np.ndarray) -> tuple[int, int]:
    """The farthest point of the image: it has the largest float32 step, and its block the
    largest bound (the hardest place to see a real change)."""
    flat = int(np.argmax(np.where(d > 0, d, 0)))
    return divmod(flat, d.shape[1])


def _lose_one_point(d: np.ndarray) -> np.ndarray:
    d[_worst_pixel(d)] = 0
    return d


def _one_cm_farther(d: np.ndarray) -> np.ndarray:
    d[_worst_pixel(d)] += np.float32(0.01)
    return d


IMAGE_ALTERATIONS: dict[str, tuple[Callable[[np.ndarray], np.ndarray], bool]] = {
    "every depth one float32 step farther": (_steps(np.inf), True),
    "every depth one float32 step nearer": (_steps(0.0), True),
    "one point lost": (_lose_one_point, False),
    "shifted by one pixel": (lambda d: np.roll(d, 1, axis=1), False),
    "the farthest depth 1 cm farther": (_one_cm_farther, False),
}


@pytest.mark.parametrize("topic", DEPTH_TOPICS)
@pytest.mark.parametrize("name", list(IMAGE_ALTERATIONS))
def test_image_moments_pass_rounding_and_fail_real_changes(
    day_images: digest.LogImages, topic: str, name: str
) -> None:
    alter, same = IMAGE_ALTERATIONS[name]
    want = json.loads((golden.GOLDEN_DIR / "day_foxglove.json").read_text())
    differences = digest.compare_image_moments(_altered(day_images, topic, alter), want)
    assert (differences == []) == same, differences[:5]


def test_a_colour_one_level_off_fails(day_images: digest.LogImages) -> None:
    def one_level(rgb: np.ndarray) -> np.ndarray:
        row, col = np.argwhere(rgb.any(axis=2))[0]
        rgb[row, col, 2] = rgb[row, col, 2] + 1 if rgb[row, col, 2] < 255 else 254
        return rgb

    want = json.loads((golden.GOLDEN_DIR / "day_foxglove.json").read_text())
    assert digest.compare_image_moments(_altered(day_images, COLOUR_TOPIC, one_level), want)


def test_every_depth_bound_of_the_goldens_is_far_below_a_centimetre() -> None:
    """What lets a 1 cm change show anywhere: each block's bound (its pixels' float32 steps)
    is under a fifth of it in both sample goldens."""
    for name in ("day_foxglove.json", "night_ros2.json"):
        moments = json.loads((golden.GOLDEN_DIR / name).read_text())["images"]
        bounds = [b[2] for t in DEPTH_TOPICS for row in moments[t] for b in row[3]]
        assert max(bounds) < 2.0, (name, max(bounds))


def test_a_depth_bound_is_one_float32_step_a_pixel() -> None:
    d = np.array([1.0, 20.0, 70.0], dtype=np.float32)
    steps_mm = [2**-23 * 1000, 2**-19 * 1000, 2**-17 * 1000]  # ulps of [1, 2), [16, 32), [64, 128)
    assert digest.depth_bound_mm(d) == pytest.approx(sum(steps_mm), rel=1e-12)


def test_the_code_path_of_this_run_is_in_effect(request: pytest.FixtureRequest) -> None:
    """`pytest --code-path` (tests/conftest.py) really changes the kernels: else a green pass
    on another code path would prove nothing."""
    import cv2
    import onnxruntime as ort

    from mcaptools.detect import runtime
    from mcaptools.detect.ssdlite import ONNX_PATH

    path = request.config.getoption("--code-path")
    assert cv2.useOptimized() == (path != "cv2-plain")
    session, _ = runtime.onnx_session(ONNX_PATH, "cpu", "the bundled detector")
    level = session.get_session_options().graph_optimization_level
    assert (level == ort.GraphOptimizationLevel.ORT_DISABLE_ALL) == (path == "ort-plain"), level


def test_numpy_runs_without_the_dispatch_targets_this_pass_disabled() -> None:
    """In `.ci/run`'s limited-dispatch passes NPY_DISABLE_CPU_FEATURES names what
    tests.support.cpu_features chose; numpy must then run none of it (unset: no target off)."""
    from tests.support.cpu_features import active_targets, disabled_targets

    off = set(os.environ.get("NPY_DISABLE_CPU_FEATURES", "").split())
    assert not off & set(active_targets())
    assert set(disabled_targets("no-avx512")) <= set(disabled_targets("no-avx2"))
    assert set(disabled_targets("no-avx2")) <= set(active_targets())
