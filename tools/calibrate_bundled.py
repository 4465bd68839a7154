"""Fit the bundled detector's score calibration (or any detector's) on simulated logs.

    python tools/calibrate_bundled.py   # -> detect/weights/ssdlite_person.calibration.json
    python tools/calibrate_bundled.py --detector m.onnx --person-class 0 --out m.calibration.json
    python tools/calibrate_bundled.py --lidar   # -> detect/weights/lidar_shape.calibration.json

Simulates `--seeds` day and night logs of `--frames` frames each (seeds from 300: neither the
sample logs' 1-2 nor benchmarks/paper_table.py's 100-104, so no benchmark scores a detector on
the frames its calibration was fitted on), then runs `mcaptools calibrate` on them. Refit after
any change to the simulator's defaults or to the detector; the file records what it was fitted
on. The same bytes on every run on one machine. `--lidar` fits the LiDAR shape score of guided
detection's DEPTH boxes instead (`mcaptools.calibrate.calibrate_lidar`, with the bundled
detector and its calibration); refit it after a change to the geometric or guided thresholds.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from mcaptools.calibrate import calibrate_detector, calibrate_lidar
from mcaptools.detect import DetectorConfig
from mcaptools.detect.guided import LIDAR_CALIBRATION
from mcaptools.detect.loader import BUNDLED, BUNDLED_CALIBRATION
from mcaptools.pipeline import PipelineConfig
from mcaptools.sim import SimConfig, write_simulated_log

FIRST_SEED = 300


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--detector", default=BUNDLED)
    parser.add_argument("--person-class", type=int, default=None)
    parser.add_argument("--seeds", type=int, default=4, help="logs per lighting")
    parser.add_argument("--frames", type=int, default=40, help="frames per log")
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--lidar", action="store_true", help="the LiDAR shape score's map")
    args = parser.parse_args()
    out = args.out or (LIDAR_CALIBRATION if args.lidar else BUNDLED_CALIBRATION)
    config = PipelineConfig(
        detector=args.detector,
        detector_config=DetectorConfig(device="cpu"),
        person_class=args.person_class,
    )
    with tempfile.TemporaryDirectory() as tmp:
        logs = []
        for lighting in ("day", "night"):
            for seed in range(FIRST_SEED, FIRST_SEED + args.seeds):
                path = Path(tmp) / f"cal_{lighting}_{seed}.mcap"
                sim = SimConfig(seed=seed, frames=args.frames, lighting=lighting)
                write_simulated_log(path, sim)
                logs.append(path)
        fit = calibrate_lidar if args.lidar else calibrate_detector
        calibration = fit(logs, config, lambda log: print(f"{log.name}: done"))
    out.write_text(calibration.to_json())
    print(f"{out}: {calibration.boxes} detections, {calibration.hits} true")


if __name__ == "__main__":
    main()
