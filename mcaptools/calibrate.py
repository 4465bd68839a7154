"""`mcaptools calibrate`: a detector's score calibration, fitted on logs with ground truth.

Each log goes through the pipeline's detection stage with the detector's raw scores (camera
boxes only: `--fusion rgb`, the run's tiling), its detections are matched to the truth as
`mcaptools eval` matches them (IoU 0.5 of the boxes at Caltech's aspect ratio, the
reasonable subset; boxes on ignored truth and boxes under 20 px left out), and
`detect.calibration.fit_calibration` maps raw score -> the precision measured there.

`calibrate_lidar` does the same for the LiDAR shape score of guided detection's DEPTH boxes
(the proposals kept on the LiDAR's word, `--depth-detector guided`), so that they rank among
the camera's boxes by how often they are right.
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable, Iterator, Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from mcaptools.detect import NO_DETECTOR, Detector
from mcaptools.detect.calibration import ScoreCalibration, fit_calibration
from mcaptools.detect.loader import load_detector
from mcaptools.errors import UsageError
from mcaptools.eval.matching import IGNORED, match_frame
from mcaptools.eval.report import EvalConfig, evaluate_log
from mcaptools.eval.truth import TRUTH_SUFFIX, ignored, read_boxes
from mcaptools.fuse import FusionConfig
from mcaptools.names import DETECTIONS
from mcaptools.pipeline import PipelineConfig, annotate_log
from mcaptools.types import Boxes, BoxSource


def annotated(
    logs: Sequence[Path],
    config: PipelineConfig,
    detector: Detector | None,
    progress: Callable[[Path], None] | None,
) -> Iterator[tuple[Path, int]]:
    """Each log annotated with `config` (its output keeps the truth channels) into a temporary
    file: (the output, its camera frames), the file removed once the caller moves on."""
    config = replace(config, only_annotations=False)
    if detector is None:
        detector = load_detector(config.detector, config.detector_config, config.person_class)
    with tempfile.TemporaryDirectory(prefix="mcaptools-calibrate-") as work:
        for i, log in enumerate(logs):
            out = Path(work) / f"{i}.mcap"
            report = annotate_log(log, out, config, detector=detector)
            yield out, report.frames
            out.unlink()
            if progress is not None:
                progress(log)


def require_detector(spec: str) -> None:
    """UsageError for `--detector none`: a calibration is of a detector's scores."""
    if spec == NO_DETECTOR:
        raise UsageError(
            f"--detector {NO_DETECTOR}: calibrating fits a detector's scores, so it needs "
            "one; give ssdlite (the default) or your model file"
        )


def calibrate_detector(
    logs: Sequence[Path],
    config: PipelineConfig,
    progress: Callable[[Path], None] | None = None,
    detector: Detector | None = None,
) -> ScoreCalibration:
    """The calibration of `config.detector` (its options, tiling and device as `config` says)
    fitted on `logs`, each of which needs a truth channel. `detector` overrides the one the
    config names (it must give raw scores)."""
    if detector is None:
        require_detector(config.detector)
    config = replace(
        config,
        detector_config=replace(config.detector_config, calibration="none"),
        fusion=FusionConfig(fusion="rgb", tile=config.fusion.tile),
    )
    if detector is None:
        detector = load_detector(config.detector, config.detector_config, config.person_class)
    scores, hits, frames = [], [], 0
    for out, n in annotated(logs, config, detector, progress):
        frames += n
        result = evaluate_log(out, EvalConfig(channel="detections")).overall
        scores.append(result.scores)
        hits.append(result.is_tp)
    names = ", ".join(p.name for p in logs[:4])
    if len(logs) > 4:
        names += f" and {len(logs) - 4} more"
    return fit_calibration(
        np.concatenate(scores),
        np.concatenate(hits),
        detector.name,
        fitted_on=f"{len(logs)} logs, {frames} camera frames ({names}); "
        f"min_score {config.detector_config.min_score}, tile {config.fusion.tile.tile_px}",
    )


def calibrate_lidar(
    logs: Sequence[Path],
    config: PipelineConfig,
    progress: Callable[[Path], None] | None = None,
    detector: Detector | None = None,
) -> ScoreCalibration:
    """The calibration of the LiDAR shape score of guided detection's DEPTH boxes, fitted on
    `logs` (each with a truth channel) run with `config`'s detector (calibrated as it says:
    the camera decides which proposals are left to the LiDAR) and guided thresholds."""
    config = replace(
        config,
        guided=replace(config.guided, lidar_calibration="none"),
        fusion=FusionConfig(fusion="naive", depth_detector="guided", tile=config.fusion.tile),
    )
    scores: list[float] = []
    hits: list[bool] = []
    frames = 0
    for out, n in annotated(logs, config, detector, progress):
        frames += n
        channels = read_boxes(out, (TRUTH_SUFFIX, DETECTIONS)).channels
        for camera, by_stamp in channels[TRUTH_SUFFIX].items():
            found = channels[DETECTIONS].get(camera, {})
            for stamp, truth in by_stamp.items():
                boxes = found.get(stamp, Boxes.empty())
                lidar_only = boxes.take(boxes.source == BoxSource.DEPTH)
                match = match_frame(lidar_only, truth, ignore=ignored(truth))
                for score, truth_of in zip(lidar_only.score, match.truth_of, strict=True):
                    if truth_of != IGNORED:
                        scores.append(float(score))
                        hits.append(bool(truth_of >= 0))
    gate = config.guided.lidar_min_score
    return fit_calibration(
        np.asarray(scores),
        np.asarray(hits),
        "lidar shape score (guided DEPTH boxes)",
        fitted_on=f"{len(logs)} logs, {frames} camera frames; detector {config.detector}, "
        f"lidar_min_score {gate}",
    )
