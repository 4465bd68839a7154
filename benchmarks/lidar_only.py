"""LiDAR-only tracks: what the 3D checks let through, and what they keep out.

    python benchmarks/lidar_only.py [--detector ssdlite|PATH.onnx --person-class 0]
                                    [--score-calibration auto|none|FILE] [--seeds 2 --frames 30]

Each log runs through the whole pipeline (`annotate_log`, `--depth-detector guided`, the
default `--fusion kalman`) with LiDAR-only tracks on (the default `LidarOnlyConfig`) and off
(`enabled=False`: a track only the LiDAR saw is never reported), and with `--depth-detector
geometric`. The tracks channel is matched to the truth (IoU 0.5, the reasonable subset, as
`mcaptools eval`); DEPTH rows count the track boxes of source DEPTH alone (reported on the
LiDAR's word), true and false. Logs: the sample logs, simulated night logs (seeds 100-, the
paper table's), KITTI raw (no pedestrian: every box false; no odometry in the converted log,
so speeds are relative to the moving car), KITTI object and nuScenes (single frames: never
three in a row, so no LiDAR-only track can be confirmed there).
"""

from __future__ import annotations

import argparse
import platform
import sys
import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

from mcaptools.detect import DetectorConfig
from mcaptools.detect.loader import load_detector
from mcaptools.eval.matching import Counts, FrameMatch, count, match_frame
from mcaptools.eval.truth import IGNORE_SUFFIX, TRUTH_SUFFIX, ignored, read_boxes
from mcaptools.fuse import FusionConfig
from mcaptools.pipeline import PipelineConfig, annotate_log
from mcaptools.track.camera import LidarOnlyConfig
from mcaptools.types import Boxes, BoxSource

sys.path.insert(0, str(Path(__file__).parent))
from detect import DATA
from guided import REPO
from guided import logs as guided_logs

TRACKS = "/pedestrians/tracks"
REAL = {
    "KITTI raw (no pedestrians)": "KITTI raw",
    "KITTI object": "KITTI object",
    "nuScenes": "nuScenes",
}
"""Row name -> the key of `benchmarks/guided.py`'s `logs`."""


@dataclass
class Tally:
    tracks: list[FrameMatch] = field(default_factory=list)
    depth: list[FrameMatch] = field(default_factory=list)

    def row(self, data: str, variant: str) -> str:
        t, d = count(self.tracks), count(self.depth)
        return (
            f"| {data} | {variant} | {t.images} | {t.tp + t.fn} | {t.tp} | {t.fp} | "
            f"{t.recall:.3f} | {_precision(t)} | {d.tp} | {d.fp} |"
        )


def _precision(c: Counts) -> str:
    return f"{c.precision:.3f}" if c.tp + c.fp else "-"


HEADER = (
    "| data | variant | frames | pedestrians | tracks TP | tracks FP | recall | precision | "
    "DEPTH tracks true | DEPTH tracks false |\n|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"
)


def score(path: Path, tally: Tally) -> None:
    logs = read_boxes(path, (TRUTH_SUFFIX, IGNORE_SUFFIX, TRACKS)).channels
    truth = {(c, t): b for c, by in logs[TRUTH_SUFFIX].items() for t, b in by.items()}
    found = {(c, t): b for c, by in logs[TRACKS].items() for t, b in by.items()}
    for key in truth.keys() if truth else found.keys():
        t = truth.get(key, Boxes.empty())
        boxes = found.get(key, Boxes.empty())
        tally.tracks.append(match_frame(boxes, t, ignore=ignored(t)))
        depth_only = boxes.take(boxes.source == BoxSource.DEPTH)
        tally.depth.append(match_frame(depth_only, t, ignore=ignored(t)))


def datasets(work: Path, seeds: int, frames: int) -> dict[str, list[Path]]:
    from mcaptools.sim import SimConfig, write_simulated_log

    night = f"simulated night (seeds 100-{99 + seeds}, {frames} frames)"
    out: dict[str, list[Path]] = {
        "sample day": [REPO / "sample_logs" / "day_foxglove.mcap"],
        "sample night": [REPO / "sample_logs" / "night_ros2.mcap"],
        night: [],
    }
    for seed in range(100, 100 + seeds):
        path = work / f"night_{seed}.mcap"
        write_simulated_log(path, SimConfig(seed=seed, frames=frames, lighting="night"))
        out[night].append(path)
    if DATA.exists():  # the real logs as benchmarks/guided.py converts them
        real = guided_logs(work)
        for name, key in REAL.items():
            out[name] = [real[key][0]]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--detector", default="ssdlite")
    parser.add_argument("--person-class", type=int, default=None)
    parser.add_argument("--score-calibration", default="auto")
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--frames", type=int, default=30)
    args = parser.parse_args()
    started = time.perf_counter()
    detector_config = DetectorConfig(device="cpu", calibration=args.score_calibration)
    detector = load_detector(args.detector, detector_config, args.person_class)
    base = PipelineConfig(
        detector=args.detector, detector_config=detector_config, person_class=args.person_class
    )
    guided, geometric = (FusionConfig(depth_detector=d) for d in ("guided", "geometric"))
    variants = {
        "guided, LiDAR-only tracks on (default)": PipelineConfig(fusion=guided),
        "guided, LiDAR-only tracks off": PipelineConfig(
            fusion=guided, lidar_only=LidarOnlyConfig(enabled=False)
        ),
        "geometric, LiDAR-only tracks on": PipelineConfig(fusion=geometric),
    }
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for data, logs in datasets(work, args.seeds, args.frames).items():
            for name, config in variants.items():
                tally = Tally()
                for log in logs:
                    out = work / "out.mcap"
                    run = replace(base, fusion=config.fusion, lidar_only=config.lidar_only)
                    annotate_log(log, out, run, detector=detector)
                    score(out, tally)
                    out.unlink()
                rows.append(tally.row(data, name))
                print(rows[-1], file=sys.stderr, flush=True)
    print(
        f"Machine: {platform.machine()}, {platform.processor() or 'CPU'}, Python "
        f"{platform.python_version()}, {time.strftime('%Y-%m-%d')}, detector {args.detector} "
        f"(score calibration {args.score_calibration}), {time.perf_counter() - started:.0f} s"
        f"\n\n{HEADER}\n" + "\n".join(rows)
    )


if __name__ == "__main__":
    main()
