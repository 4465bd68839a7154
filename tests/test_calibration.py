"""Score calibration: the isotonic fit, its file, the detectors that carry it, and
`mcaptools calibrate` on a real simulated log with the real detector."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from mcaptools.cli import app
from mcaptools.detect import DetectorConfig
from mcaptools.detect.calibration import (
    FORMAT,
    ORDER_SLOPE,
    CalibratedDetector,
    ScoreCalibration,
    fit_calibration,
)
from mcaptools.detect.loader import BUNDLED_CALIBRATION, calibration_for, uncalibrated_warning
from mcaptools.errors import UsageError
from mcaptools.types import Boxes, UInt8Array

SAMPLES = Path(__file__).resolve().parents[1] / "sample_logs"


def test_the_fit_follows_the_measured_precision_and_keeps_the_order() -> None:
    rng = np.random.default_rng(0)
    raw = rng.uniform(0.3, 0.8, 4000)
    # a detector whose boxes are true with probability rising from 0 at 0.3 to 1 at 0.8
    hits = rng.uniform(size=raw.size) < (raw - 0.3) / 0.5
    cal = fit_calibration(raw, hits, "d", "synthetic")
    assert cal.boxes == 4000 and cal.hits == int(hits.sum())
    grid = np.linspace(0.35, 0.75, 9)
    assert np.abs(cal.apply(grid) - (grid - 0.3) / 0.5).max() < 0.08
    mapped = cal.apply(raw)
    assert np.all(np.diff(mapped[np.argsort(raw)]) > 0), "strictly increasing: order kept"
    assert mapped.min() >= 0.0 and mapped.max() <= 1.0


def test_a_detector_on_another_scale_maps_to_the_same_precisions() -> None:
    """Two detectors, one scoring like the other squeezed into [0.3, 0.65] (as the tests'
    YOLOv8 does): after calibration their scores agree where their precisions do."""
    rng = np.random.default_rng(1)
    p = rng.uniform(size=6000)
    hits = rng.uniform(size=p.size) < p
    wide = fit_calibration(p, hits, "wide", "synthetic")
    narrow = fit_calibration(0.3 + 0.35 * p, hits, "narrow", "synthetic")
    grid = np.linspace(0.1, 0.9, 9)
    assert np.abs(wide.apply(grid) - narrow.apply(0.3 + 0.35 * grid)).max() < 0.06


def test_a_fit_needs_true_and_false_detections() -> None:
    with pytest.raises(UsageError, match="both true and false"):
        fit_calibration(np.array([0.5, 0.6]), np.array([True, True]), "d", "x")
    with pytest.raises(UsageError, match="both true and false"):
        fit_calibration(np.array([0.5]), np.array([False]), "d", "x")


def test_the_file_round_trips_and_bad_files_are_usage_errors(tmp_path: Path) -> None:
    cal = ScoreCalibration("d", (0.3, 0.5, 0.7), (0.1, 0.5, 0.9), 10, 5, "by hand")
    path = tmp_path / "c.json"
    path.write_text(cal.to_json())
    assert ScoreCalibration.load(path) == cal
    assert json.loads(path.read_text())["format"] == FORMAT
    for text, match in (
        ("not json", "not JSON"),
        ("[1, 2]", "not a score calibration"),
        ('{"format": "other"}', "not a score calibration"),
        (json.dumps({"format": FORMAT, "detector": "d"}), "damaged"),
    ):
        path.write_text(text)
        with pytest.raises(UsageError, match=match):
            ScoreCalibration.load(path)
    with pytest.raises(UsageError, match="cannot read"):
        ScoreCalibration.load(tmp_path / "missing.json")
    with pytest.raises(UsageError, match="must increase"):
        ScoreCalibration("d", (0.5, 0.3), (0.1, 0.2), 1, 1, "")


class ScriptedDetector:
    """Returns the scripted boxes, one list per call."""

    name = "scripted"
    input_size = (300, 300)

    def __init__(self, calls: list[list[Boxes]]) -> None:
        self.calls = calls

    def detect(self, images: list[UInt8Array]) -> list[Boxes]:
        return self.calls.pop(0)


def test_a_calibrated_detector_maps_every_box_score() -> None:
    cal = ScoreCalibration("d", (0.3, 0.6), (0.2, 0.9), 10, 5, "by hand")
    boxes = Boxes.create(np.array([[0, 0, 10, 20], [5, 5, 15, 30.0]]), score=[0.3, 0.6])
    inner = ScriptedDetector([[boxes], [Boxes.empty()]])
    detector = CalibratedDetector(inner, cal)
    image: UInt8Array = np.zeros((40, 40, 3), np.uint8)
    (out,) = detector.detect([image])
    slope = ORDER_SLOPE
    assert out.score.tolist() == pytest.approx(
        [(1 - slope) * 0.2 + slope * 0.3, (1 - slope) * 0.9 + slope * 0.6]
    )
    assert np.array_equal(out.xyxy, boxes.xyxy)
    assert len(detector.detect([image])[0]) == 0


def test_which_calibration_a_detector_gets(tmp_path: Path) -> None:
    bundled = calibration_for("ssdlite", "auto")
    assert bundled is not None and bundled == ScoreCalibration.load(BUNDLED_CALIBRATION)
    assert calibration_for("ssdlite", "none") is None
    model = tmp_path / "mine.onnx"
    model.write_bytes(b"")
    assert calibration_for(str(model), "auto") is None
    warning = uncalibrated_warning(str(model), "auto")
    assert warning is not None and "mcaptools calibrate" in warning
    assert "mine.calibration.json" in warning
    cal = ScoreCalibration("mine", (0.3, 0.6), (0.2, 0.9), 10, 5, "by hand")
    (tmp_path / "mine.calibration.json").write_text(cal.to_json())
    assert calibration_for(str(model), "auto") == cal
    assert uncalibrated_warning(str(model), "auto") is None
    assert uncalibrated_warning(str(model), "none") is None  # raw scores asked for
    assert uncalibrated_warning("ssdlite", "auto") is None


def test_the_bundled_calibration_is_a_fit_of_the_bundled_detector() -> None:
    cal = ScoreCalibration.load(BUNDLED_CALIBRATION)
    assert cal.detector == "ssdlite"
    assert 0 < cal.hits < cal.boxes and "camera frames" in cal.fitted_on
    assert cal.apply(np.array([0.99]))[0] > cal.apply(np.array([0.3]))[0]


def test_mcaptools_calibrate_fits_the_real_detector_on_a_simulated_log(tmp_path: Path) -> None:
    log = SAMPLES / "day_foxglove.mcap"  # both true and false detections
    out = tmp_path / "ssdlite.calibration.json"
    result = CliRunner().invoke(app, ["calibrate", str(log), "--out", str(out)])
    assert result.exit_code == 0, result.output
    cal = ScoreCalibration.load(out)
    assert cal.detector == "ssdlite" and cal.boxes > cal.hits > 0
    assert (
        cal.fitted_on.startswith("1 logs, ")
        and "camera frames (day_foxglove.mcap)" in cal.fitted_on
    )
    assert f"{cal.boxes} detections, {cal.hits} true" in result.output
    before = log.read_bytes()
    again = CliRunner().invoke(app, ["calibrate", str(log), "--out", str(log)])
    assert again.exit_code == 2 and "day_foxglove.mcap" in again.output
    assert log.read_bytes() == before


def test_mcaptools_calibrate_fits_at_the_min_score_and_tiles_asked_for(tmp_path: Path) -> None:
    log = SAMPLES / "day_foxglove.mcap"
    fits = {}
    for name, args in (("default", []), ("asked", ["--min-score", "0.5", "--tile", "400"])):
        out = tmp_path / f"{name}.calibration.json"
        result = CliRunner().invoke(app, ["calibrate", str(log), "--out", str(out), *args])
        assert result.exit_code == 0, result.output
        fits[name] = ScoreCalibration.load(out)
    assert fits["default"].fitted_on.endswith("; min_score 0.3, tile 0")
    assert fits["asked"].fitted_on.endswith("; min_score 0.5, tile 400")
    # each knot of the fit is a mean of raw scores the detector kept
    assert min(fits["asked"].raw) >= 0.5 > min(fits["default"].raw)


def test_calibrate_lidar_fits_the_depth_boxes_of_guided_detection(tmp_path: Path) -> None:
    from mcaptools.calibrate import calibrate_lidar
    from mcaptools.detect.geometric import GeometricConfig
    from mcaptools.detect.guided import GuidedConfig
    from mcaptools.pipeline import PipelineConfig

    log = SAMPLES / "night_ros2.mcap"  # the camera is blind: the LiDAR judges, right and wrong
    # without the headroom check, which leaves the sample no false LiDAR-only box to fit
    config = PipelineConfig(
        detector_config=DetectorConfig(device="cpu"),
        geometric=GeometricConfig(min_headroom_m=0.0),
    )
    cal = calibrate_lidar([log], config)
    assert cal.detector.startswith("lidar shape score") and cal.boxes > cal.hits > 0
    assert cal.fitted_on.startswith("1 logs, 16 camera frames; detector ssdlite")
    assert min(cal.raw) >= GuidedConfig().lidar_min_score  # the gate: below it no box is kept
