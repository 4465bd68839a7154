"""How wide and tall the camera's boxes are at the LiDAR's range, on pedestrians and not.

    python benchmarks/box_sizes.py [--detector ssdlite | PATH --person-class N]
        [--score-calibration auto | none | FILE] [--seeds 2] [--frames 30]

Every log goes through `annotate_log` with ped-annotate's defaults but the camera alone
(`--fusion rgb`: every box of `C/pedestrians/detections` is the camera's own; the default writes
a confirmed box as its pair's FUSED box, the camera's and the LiDAR's joined) and the LiDAR's
measure of the camera's boxes off (`FusionConfig.max_width_m` and `max_height_m` 0: this
measures what they would judge). Each camera (RGB) box is measured as
`mcaptools.fuse.lidar_sized` measures it: its range the `SIZE_RANGE_PERCENTILE` of the
returns of `C/depth` in its central part (`depth.depth_in_box`), its width and height in
metres that range over the camera's focal length; boxes with fewer than
`size_min_returns` returns are not measured. A box is on a pedestrian when its IoU with a
truth box (ignored ones included: a region a pedestrian is in) is at least 0.3, a looser
match than the evaluation's, so that a badly drawn box on a person counts as one.

Logs: the paper table's simulated logs (day and night, seeds 100..), KITTI object and nuScenes,
KITTI raw (no pedestrian) and the two committed samples.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import paper_table
from machine import machine_line

from mcaptools import depth
from mcaptools.boxes import iou_matrix
from mcaptools.detect import DetectorConfig
from mcaptools.detect.loader import load_detector
from mcaptools.eval.frames import _read
from mcaptools.eval.truth import IGNORE_SUFFIX, TRUTH_SUFFIX, read_boxes
from mcaptools.fuse import SIZE_RANGE_PERCENTILE, FusionConfig
from mcaptools.io.read import LogReader
from mcaptools.pipeline import PipelineConfig, annotate_log
from mcaptools.sensors import select_sensors
from mcaptools.types import BoxSource

DETECTIONS = "/pedestrians/detections"
ON_PEDESTRIAN_IOU = 0.3
SAMPLES = Path(__file__).resolve().parents[1] / "sample_logs"


@dataclass(frozen=True)
class Measured:
    log: str
    on_pedestrian: bool
    score: float
    height_px: float
    returns: int
    width_m: float
    height_m: float


def focal_lengths(path: Path) -> dict[str, tuple[float, float]]:
    """Per camera image topic, its focal lengths (fx, fy) in pixels."""
    reader = LogReader(path)
    survey = reader.survey()
    sensors = select_sensors(survey, (), None, True)
    return {
        camera: depth.focal_lengths(survey.calibrations[topic])
        for camera, topic in sensors.cameras.items()
        if topic is not None and topic in survey.calibrations
    }


def measure(name: str, path: Path, min_returns: int) -> list[Measured]:
    """The camera boxes of an annotated log, measured."""
    focal = focal_lengths(path)
    boxes = read_boxes(path, (TRUTH_SUFFIX, IGNORE_SUFFIX, DETECTIONS))
    found = boxes.channels[DETECTIONS]
    frames = _read(path, {cam: sorted(by) for cam, by in found.items()})
    out = []
    for cam, by in found.items():
        for stamp, b in by.items():
            x_s = frames[cam][stamp].depth
            if x_s is None or cam not in focal:
                continue
            truth = [
                boxes.channels[s].get(cam, {}).get(stamp) for s in (TRUTH_SUFFIX, IGNORE_SUFFIX)
            ]
            people = np.concatenate([t.xyxy for t in truth if t is not None] + [np.zeros((0, 4))])
            for i in np.flatnonzero(b.source == BoxSource.RGB):
                x0, y0, x1, y1 = b.xyxy[i]
                returns = depth.depth_in_box(x_s, [x0, y0, x1, y1])
                if returns.size < min_returns:
                    continue
                range_m = float(np.percentile(returns, SIZE_RANGE_PERCENTILE))
                fx, fy = focal[cam]
                iou = iou_matrix(b.xyxy[i : i + 1], people).max() if len(people) else 0.0
                out.append(
                    Measured(
                        name,
                        bool(iou >= ON_PEDESTRIAN_IOU),
                        float(b.score[i]),
                        float(y1 - y0),
                        int(returns.size),
                        float((x1 - x0) * range_m / fx),
                        float((y1 - y0) * range_m / fy),
                    )
                )
    return out


def summary(rows: list[Measured], what: str) -> str:
    values = np.array([getattr(r, what) for r in rows])
    if not len(values):
        return "-"
    p50, p90, p99 = np.percentile(values, [50, 90, 99])
    return f"{p50:.2f} / {p90:.2f} / {p99:.2f} / **{values.max():.2f}**"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--detector", default="ssdlite")
    parser.add_argument("--person-class", type=int, default=None)
    parser.add_argument("--score-calibration", default="auto")
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--frames", type=int, default=30)
    args = parser.parse_args()
    detector_config = DetectorConfig(device="cpu", calibration=args.score_calibration)
    detector = load_detector(args.detector, detector_config, args.person_class)
    unmeasured = FusionConfig(fusion="rgb", max_width_m=0, max_height_m=0)
    config = PipelineConfig(
        detector=args.detector,
        detector_config=detector_config,
        person_class=args.person_class,
        fusion=unmeasured,
    )
    min_returns = unmeasured.size_min_returns
    rows: list[Measured] = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        logs = {
            f"sim {lighting} {i}": p
            for lighting, paths in paper_table.simulated_logs(work, args.seeds, args.frames).items()
            for i, p in enumerate(paths)
        }
        if paper_table.DATA.exists():
            logs.update({p.stem: p for p in paper_table.real_logs(work)})
            from mcaptools.convert.kitti import convert_kitti

            convert_kitti(paper_table.DATA / "kitti-raw-2011_09_26", work / "kitti_raw.mcap")
            logs["kitti_raw"] = work / "kitti_raw.mcap"
        logs |= {p.stem: p for p in sorted(SAMPLES.glob("*.mcap"))}
        for name, path in logs.items():
            out = work / f"{path.stem}.measured.mcap"
            annotate_log(path, out, config, detector=detector)
            rows += measure(name, out, min_returns)
            paper_table.log(f"{name}: {len(rows)} camera boxes measured so far")
    print(f"\n{machine_line()}; {args.detector}; camera boxes with")
    print(f">= {min_returns} returns; percentiles 50 / 90 / 99 / max\n")
    print("| boxes | count | width (m) | height (m) |")
    print("|---|---:|---:|---:|")
    for label, on in (("on a pedestrian", True), ("on none", False)):
        part = [r for r in rows if r.on_pedestrian == on]
        print(
            f"| {label} | {len(part)} | {summary(part, 'width_m')} | {summary(part, 'height_m')} |"
        )
    print("\nwidest and tallest boxes on none / on a pedestrian:")
    for key in ("width_m", "height_m"):
        for on in (False, True):
            top = sorted((r for r in rows if r.on_pedestrian == on), key=lambda r: -getattr(r, key))
            for r in top[:5]:
                print(
                    f"  {key} {'on' if on else 'off'}: {getattr(r, key):.2f} m, {r.log}, "
                    f"{r.height_px:.0f} px tall, {r.returns} returns, score {r.score:.2f}"
                )


if __name__ == "__main__":
    main()
