"""Detection measurements behind the defaults of the detection stage, side by side in one run.

    python benchmarks/detect.py [--sim-frames 30] [--skip-mot] [--skip-fusion]
        [--engines onnxruntime,torch] [--tilings none,auto,300,450,600,750]

1. Tiling (recall against time), RGB only, on real frames with truth: the MOT17-mini sequences
   (1920x1080 and 640x480, 814 pedestrian boxes): --tile none | auto | PIXELS, on each engine
   (the same detections are expected of both; the largest score difference between their
   matched boxes is printed).
2. The depth branch and the stacking, through the whole pipeline (`annotate_log`) on converted
   logs with truth: KITTI object, nuScenes, and simulated day and night logs: --fusion rgb,
   naive with the image depth branch (vertical and batch stacking), naive with the geometric
   depth branch.

Truth counted ("reasonable" subset, as in the Caltech protocol): boxes at least 25 px tall and,
where visibility is given, at least half visible; MOT17 boxes of class 1 with flag 1. Other
truth boxes are ignored (a detection on them is neither a TP nor a FP). Matches at IoU 0.5.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from machine import machine_line
from realdata import DATA

from mcaptools.detect import DetectorConfig
from mcaptools.detect.loader import load_detector
from mcaptools.detect.tiling import TileConfig, detect_tiled
from mcaptools.eval.matching import Counts, FrameMatch, count, match_frame
from mcaptools.eval.truth import ignored, read_boxes
from mcaptools.fuse import FusionConfig
from mcaptools.pipeline import PipelineConfig, annotate_log
from mcaptools.types import Boxes

MOT_EVALUATED_CLASS = 1
TILINGS = {"none": TileConfig(tile_px=None), "auto": TileConfig(tile_px=0)} | {
    str(px): TileConfig(tile_px=px) for px in (300, 450, 600, 750)
}


@dataclass(frozen=True)
class Row:
    data: str
    variant: str
    counts: Counts
    seconds_per_frame: float

    def markdown(self) -> str:
        c = self.counts
        return (
            f"| {self.data} | {self.variant} | {c.images} | {c.tp + c.fn} | {c.tp} | {c.fp} | "
            f"{c.fn} | {c.recall:.3f} | {c.precision:.3f} | {1000 * self.seconds_per_frame:.0f} |"
        )


HEADER = (
    "| data | variant | images | pedestrians | TP | FP | FN | recall | precision | "
    "ms/frame |\n|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"
)


# --- 1. tiling on image datasets ------------------------------------------------------------


def mot_frames() -> Iterator[tuple[str, np.ndarray, Boxes, np.ndarray]]:
    """(sequence, RGB image, truth boxes, ignore mask) per MOT17-mini frame."""
    for seq in sorted((DATA / "mot17-mini").glob("MOT17-*")):
        gt = np.loadtxt(seq / "gt" / "gt.txt", delimiter=",", ndmin=2)
        for image_path in sorted((seq / "img1").glob("*.jpg")):
            frame = int(image_path.stem)
            rows = gt[gt[:, 0] == frame]
            x, y, w, h = rows[:, 2], rows[:, 3], rows[:, 4], rows[:, 5]
            truth = Boxes.create(np.stack([x, y, x + w, y + h], axis=1))
            evaluated = (rows[:, 7] == MOT_EVALUATED_CLASS) & (rows[:, 6] == 1)
            rgb = cv2.cvtColor(cv2.imread(str(image_path)), cv2.COLOR_BGR2RGB)
            yield seq.name, rgb, truth, ~evaluated | ignored(truth)


def tiling_rows(
    detector_spec: str, engine: str, tilings: list[str], found: dict[tuple[str, int], Boxes]
) -> list[Row]:
    """Rows per tiling on one engine; every frame's boxes go into `found` (keyed by tiling
    and engine-independent frame index) for the comparison between engines."""
    config = DetectorConfig(min_score=0.3, device="cpu", engine=engine)
    detector = load_detector(detector_spec, config)
    frames = list(mot_frames())
    rows = []
    for name in tilings:
        tiles = TILINGS[name]
        detect_tiled(detector, [frames[0][1]], tiles)  # warm up
        matches: list[FrameMatch] = []
        start = time.perf_counter()
        for i, (_, rgb, truth, ignore) in enumerate(frames):
            (boxes,) = detect_tiled(detector, [rgb], tiles)
            matches.append(match_frame(boxes, truth, ignore=ignore))
            found[(f"{name} {engine}", i)] = boxes
        seconds = (time.perf_counter() - start) / len(frames)
        variant = f"RGB, --tile {name}, --engine {engine}"
        rows.append(Row("MOT17-mini (5 seq.)", variant, count(matches), seconds))
    return rows


def engine_differences(found: dict[tuple[str, int], Boxes], engines: list[str]) -> list[str]:
    """Per tiling, whether the engines found as many boxes in every frame, and the largest
    score and coordinate differences between their boxes (both lists sorted by score)."""
    lines = []
    tilings = sorted({key.rsplit(" ", 1)[0] for key, _ in found})
    for tiling in tilings:
        first, *others = engines
        for other in others:
            frames = sorted(i for key, i in found if key == f"{tiling} {first}")
            same_count, score_diff, box_diff = True, 0.0, 0.0
            for i in frames:
                a, b = found[(f"{tiling} {first}", i)], found[(f"{tiling} {other}", i)]
                if len(a) != len(b):
                    same_count = False
                    continue
                if len(a):
                    score_diff = max(score_diff, float(np.abs(a.score - b.score).max()))
                    box_diff = max(box_diff, float(np.abs(a.xyxy - b.xyxy).max()))
            lines.append(
                f"--tile {tiling}: {first} vs {other}: same box count in every frame: "
                f"{same_count}; largest score difference {score_diff:.1e}, largest coordinate "
                f"difference {box_diff:.1e} px"
            )
    return lines


# --- 2. fusion through the pipeline on converted logs ---------------------------------------


TRUTH, DETECTIONS = "/pedestrians/truth", "/pedestrians/detections"


def evaluate_log(path: Path) -> Counts:
    """Counts over the frames with truth; a log without truth (KITTI raw: no pedestrians in
    view) counts every detection as a false positive."""
    logs = read_boxes(path, (TRUTH, DETECTIONS)).channels
    truth = {(c, t): b for c, by in logs[TRUTH].items() for t, b in by.items()}
    found = {(c, t): b for c, by in logs[DETECTIONS].items() for t, b in by.items()}
    matches = []
    for key in truth.keys() if truth else found.keys():
        t = truth.get(key, Boxes.empty())
        matches.append(match_frame(found.get(key, Boxes.empty()), t, ignore=ignored(t)))
    return count(matches)


FUSIONS = {
    "rgb": FusionConfig(fusion="rgb"),
    "naive, depth image, vertical": FusionConfig(fusion="naive", stack="vertical"),
    "naive, depth image, batch": FusionConfig(fusion="naive", stack="batch"),
    "naive, geometric": FusionConfig(fusion="naive", depth_detector="geometric"),
}


def fusion_rows(logs: dict[str, Path], detector_spec: str, work: Path) -> list[Row]:
    detector = load_detector(detector_spec, DetectorConfig(min_score=0.3, device="cpu"))
    rows = []
    for data, log in logs.items():
        for variant, fusion in FUSIONS.items():
            config = PipelineConfig(fusion=fusion)
            out = work / f"{log.stem}-{len(rows)}.mcap"
            report = annotate_log(log, out, config, detector=detector)
            frames = max(report.frames, 1)
            rows.append(Row(data, variant, evaluate_log(out), report.wall_s / frames))
            out.unlink()
    return rows


SPEED_REPEATS = 3


def speed_rows(log: Path, detector_spec: str, work: Path) -> list[str]:
    """Frames/s of the whole default pipeline against --fusion rgb on one log: the runs
    alternate, SPEED_REPEATS times, and the median of each is reported."""
    detector = load_detector(detector_spec, DetectorConfig(min_score=0.3, device="cpu"))
    variants = {
        "default: --fusion kalman (tracking, flow, 3D)": FusionConfig(),
        "--fusion naive": FusionConfig(fusion="naive"),
        "--fusion rgb": FusionConfig(fusion="rgb"),
        "--fusion kalman --tile none": FusionConfig(tile=TileConfig(tile_px=None)),
    }
    seconds: dict[str, list[float]] = {name: [] for name in variants}
    frames = 0
    for _ in range(SPEED_REPEATS):
        for name, fusion in variants.items():
            report = annotate_log(
                log, work / "speed.mcap", PipelineConfig(fusion=fusion), detector=detector
            )
            seconds[name].append(report.wall_s)
            frames = report.frames
    base = float(np.median(seconds["--fusion rgb"]))
    lines = [
        "| variant | frames | seconds (median of 3) | frames/s | x --fusion rgb |",
        "|---|---:|---:|---:|---:|",
    ]
    for name, values in seconds.items():
        s = float(np.median(values))
        lines.append(f"| {name} | {frames} | {s:.2f} | {frames / s:.1f} | {s / base:.3f} |")
    return lines


def converted_logs(work: Path, sim_frames: int) -> dict[str, Path]:
    from mcaptools.convert.kitti import convert_kitti
    from mcaptools.convert.nuscenes import convert_nuscenes
    from mcaptools.sim import SimConfig, write_simulated_log

    logs: dict[str, Path] = {}
    if (DATA / "kitti-raw-2011_09_26").exists():
        convert_kitti(DATA / "kitti-raw-2011_09_26", work / "kitti_raw.mcap")
        logs["KITTI raw (20 frames, no pedestrians)"] = work / "kitti_raw.mcap"
    if (DATA / "kitti-object").exists():
        convert_kitti(DATA / "kitti-object", work / "kitti_object.mcap")
        logs["KITTI object (3 frames)"] = work / "kitti_object.mcap"
    if (DATA / "nuscenes-demo").exists():
        convert_nuscenes(DATA / "nuscenes-demo", work / "nuscenes.mcap")
        logs["nuScenes (6 cameras)"] = work / "nuscenes.mcap"
    for lighting in ("day", "night"):
        for seed in (11, 12):
            path = work / f"sim_{lighting}_{seed}.mcap"
            write_simulated_log(path, SimConfig(seed=seed, frames=sim_frames, lighting=lighting))
            logs[f"sim {lighting} seed {seed} ({sim_frames} frames)"] = path
    return logs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--detector", default="ssdlite")
    parser.add_argument("--sim-frames", type=int, default=30)
    parser.add_argument("--skip-mot", action="store_true")
    parser.add_argument("--skip-fusion", action="store_true")
    parser.add_argument("--engines", default="onnxruntime,torch")
    parser.add_argument("--tilings", default=",".join(TILINGS))
    args = parser.parse_args()
    if not DATA.exists():
        sys.exit(f"real data not found at {DATA}")
    print(f"{machine_line()}, detector {args.detector}, CPU\n")
    if not args.skip_mot:
        print("Tiling, RGB only:\n\n" + HEADER)
        engines, tilings = args.engines.split(","), args.tilings.split(",")
        found: dict[tuple[str, int], Boxes] = {}
        for engine in engines:
            for row in tiling_rows(args.detector, engine, tilings, found):
                print(row.markdown(), flush=True)
        print("\n" + "\n".join(engine_differences(found, engines)), flush=True)
    if not args.skip_fusion:
        with tempfile.TemporaryDirectory() as tmp:
            logs = converted_logs(Path(tmp), args.sim_frames)
            kitti_raw = next((p for name, p in logs.items() if name.startswith("KITTI raw")), None)
            if kitti_raw is not None:
                print(
                    "\nSpeed of the whole pipeline on KITTI raw (1242x375, 20 frames, "
                    "detector loaded once, CPU):\n"
                )
                print("\n".join(speed_rows(kitti_raw, args.detector, Path(tmp))), flush=True)
            print("\nDepth branch and stacking, whole pipeline, --tile auto:\n\n" + HEADER)
            for row in fusion_rows(logs, args.detector, Path(tmp)):
                print(row.markdown(), flush=True)


if __name__ == "__main__":
    main()
