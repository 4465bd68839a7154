"""Pipeline-level golden files: ped-annotate with the real bundled detector on the committed
sample logs (and on two MOT17-mini sequences: tests/test_tracking_mot17.py), and every box it
writes (detections and tracks: position, score, source, track id, range) and every 3D cube,
against tests/golden/pipeline/*.json.

Two pipelines per log: the default (the detector sees the camera image and the LiDAR depth image
in one call) and `--depth-detector geometric` (depth boxes from person-shaped LiDAR clusters);
between them their tracks are RGB, FUSED, DEPTH and PREDICTED: every kind of box the tracker
reports is checked end to end. Tolerances (tests/support/digest.py `BoxTolerance`): 0.05 px,
0.002 in score, 1 cm in range, 1 mm for cubes; ids and sources exactly.
`test_goldens_survive_another_cpus_rounding` shows that they hold when the detector's output and
the optical flow move by far more than another CPU's rounding moves them; tests/support/golden.py
says how to regenerate.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mcaptools.convert.mot import convert_mot
from mcaptools.detect import Detector, DetectorConfig
from mcaptools.detect.calibration import CalibratedDetector
from mcaptools.detect.loader import calibration_for, load_detector
from mcaptools.detect.ssdlite import SSDLiteDetector
from mcaptools.fuse import FusionConfig
from mcaptools.pipeline import PipelineConfig, annotate_log
from mcaptools.track.flow import BoxFlow
from mcaptools.types import BoxSource, Float32Array, FloatArray, UInt8Array
from tests.conftest import SAMPLE_LOGS, shared_data
from tests.support.digest import compare_pipeline_outputs, pipeline_outputs
from tests.support.golden import GOLDEN_DIR, check_golden, compare_with_golden, regenerating

LOGS = ("day_foxglove", "night_ros2")
PIPELINES = {
    "default": PipelineConfig(),
    "geometric": PipelineConfig(fusion=FusionConfig(depth_detector="geometric")),
}
RAW_BOX_JITTER = 2e-6
"""Jitter of the network's box corners (fractions of the image or tile: ~1e-3 px on the sample
logs' 375 px tiles), 25x the largest difference measured between two of torch's CPU code paths
(1 vs 2 threads, oneDNN off vs on: 4e-5 px, 1e-6 in score)."""
RAW_SCORE_JITTER = 2.5e-5
"""Relative jitter of the network's scores, 25x the same measurement."""
FLOW_JITTER_PX_S = 1e-3
"""Jitter of each optical-flow velocity (px/s); OpenCV's SIMD paths differ by less."""


def golden_name(log: str, pipeline: str) -> str:
    return f"pipeline/{log}-{pipeline}.json"


@pytest.fixture(scope="module")
def detector() -> Detector:
    """The bundled detector as ped-annotate loads it (its score calibration around it)."""
    return load_detector("ssdlite", DetectorConfig(device="cpu"))


@pytest.mark.parametrize("pipeline", sorted(PIPELINES))
@pytest.mark.parametrize("log", LOGS)
def test_pipeline_output_matches_golden(
    tmp_path: Path, log: str, pipeline: str, detector: Detector
) -> None:
    out = tmp_path / "out.mcap"
    annotate_log(SAMPLE_LOGS / f"{log}.mcap", out, PIPELINES[pipeline], detector=detector)
    check_golden(golden_name(log, pipeline), pipeline_outputs(out), compare_pipeline_outputs)


def test_the_goldens_hold_every_kind_of_track_box() -> None:
    """What the golden files cover (so a regeneration cannot quietly lose it): RGB, FUSED,
    DEPTH and PREDICTED track boxes, tracks that last several frames, DEPTH detections, over
    both pipelines (since the 1242x375 samples of 2026-12-18 the day log's PREDICTED boxes are
    in its default run, the DEPTH and FUSED ones in its geometric run)."""
    track_sources: dict[int, int] = {}
    depth_detections = 0
    lengths: dict[tuple[str, str, int], int] = {}
    for log in LOGS:
        for pipeline in PIPELINES:
            want = json.loads((GOLDEN_DIR / golden_name(log, pipeline)).read_text())
            for message in want["tracks"]:
                for box in message["boxes"]:
                    track_sources[box[5]] = track_sources.get(box[5], 0) + 1
                    key = (log, pipeline, box[6])
                    lengths[key] = lengths.get(key, 0) + 1
            depth_detections += sum(
                box[5] == BoxSource.DEPTH for m in want["detections"] for box in m["boxes"]
            )
    kinds = (BoxSource.RGB, BoxSource.FUSED, BoxSource.DEPTH, BoxSource.PREDICTED)
    assert all(track_sources.get(int(k), 0) >= 1 for k in kinds), track_sources
    assert max(lengths.values()) >= 5, lengths
    assert depth_detections >= 10


class _Jittered(SSDLiteDetector):
    """The real detector with its raw network output moved by noise of a stated size, before
    the score floor, NMS and everything downstream: what another CPU's rounding does, 25x."""

    def __init__(self, rng: np.random.Generator) -> None:
        super().__init__(DetectorConfig(device="cpu"))
        self.rng = rng

    def raw(self, images: Any) -> tuple[Float32Array, Float32Array]:
        boxes, scores = super().raw(images)
        box_noise = self.rng.uniform(-RAW_BOX_JITTER, RAW_BOX_JITTER, boxes.shape)
        score_noise = self.rng.uniform(-RAW_SCORE_JITTER, RAW_SCORE_JITTER, scores.shape)
        return (
            (boxes + box_noise).astype(np.float32),
            (scores * (1 + score_noise)).astype(np.float32),
        )


JITTERED = {
    "day_foxglove": "day_foxglove-geometric",
    "night_ros2": "night_ros2-geometric",
    "MOT17-10-FRCNN": "MOT17-10-FRCNN-default",
}
"""Logs run with jitter, and the golden file each is held to (MOT17's: test_tracking_mot17.py)."""


@pytest.mark.parametrize("log", sorted(JITTERED))
def test_goldens_survive_another_cpus_rounding(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, log: str
) -> None:
    if regenerating():
        pytest.skip("the golden files are being rewritten: nothing to hold them to")
    rng = np.random.default_rng(sorted(JITTERED).index(log))
    real_velocities = BoxFlow.velocities

    def jittered(
        self: BoxFlow, prev: UInt8Array, cur: UInt8Array, boxes: FloatArray, dt_s: float
    ) -> Any:
        v, ok = real_velocities(self, prev, cur, boxes, dt_s)
        return v + rng.uniform(-FLOW_JITTER_PX_S, FLOW_JITTER_PX_S, v.shape), ok

    monkeypatch.setattr(BoxFlow, "velocities", jittered)
    if log.startswith("MOT17"):
        src, config = tmp_path / "in.mcap", PIPELINES["default"]
        convert_mot(shared_data("mot17-mini", log), src)
    else:
        src, config = SAMPLE_LOGS / f"{log}.mcap", PIPELINES["geometric"]
    out = tmp_path / "out.mcap"
    calibration = calibration_for("ssdlite", "auto")  # what load_detector puts around it
    assert calibration is not None
    annotate_log(src, out, config, detector=CalibratedDetector(_Jittered(rng), calibration))
    golden = f"pipeline/{JITTERED[log]}.json"
    compare_with_golden(golden, pipeline_outputs(out), compare_pipeline_outputs)
