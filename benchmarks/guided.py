"""LiDAR-guided detection (`--depth-detector guided`) against camera-only and geometric.

    python benchmarks/guided.py [--detector ssdlite|PATH.onnx --person-class 0]
                                [--skip-crops] [--skip-logs] [--skip-speed]

1. Truth-guided crops on MOT17-mini (no LiDAR there: the crop a proposal would get, placed on
   each truth box): found / crops by box height, for crop context factors 1.5, 2 and 3, and
   with the crop darkened (pixels x 0.25, as a night street) and contrast-normalised (none,
   CLAHE, percentile stretch). A crop "finds" its pedestrian when a detection in it overlaps
   the truth box by IoU >= 0.5 (camera pixels).
2. Through the whole pipeline (`annotate_log`, --fusion naive so that a pair the two sensors
   confirm is one FUSED box) on converted real logs and the sample logs: camera-only
   (--fusion rgb), geometric, guided with its default and variants. Detections against truth
   at IoU 0.5, the "reasonable" subset (benchmarks/detect.py); KITTI raw has no pedestrians,
   so every box there is false.
3. Time per frame of guided against camera-only on KITTI raw (runs alternating, median of 3).
"""

from __future__ import annotations

import argparse
import platform
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from mcaptools.boxes import iou_matrix
from mcaptools.detect import Detector, DetectorConfig
from mcaptools.detect.guided import GuidedConfig, crop_window, from_crop, normalise_contrast
from mcaptools.detect.loader import load_detector
from mcaptools.detect.tiling import TileConfig
from mcaptools.eval.matching import Counts, count, match_frame
from mcaptools.eval.truth import ignored, read_boxes
from mcaptools.fuse import FusionConfig
from mcaptools.pipeline import PipelineConfig, annotate_log
from mcaptools.types import Boxes

sys.path.insert(0, str(Path(__file__).parent))
from detect import DATA, mot_frames

REPO = Path(__file__).resolve().parents[1]
HEIGHT_BINS = ((25, 50), (50, 100), (100, 150), (150, 200), (200, 10_000))
CONTEXTS = (1.5, 2.0, 3.0)
DARKEN = 0.25
"""Darkened crops: pixels times this (a lit street at night is 4-8x darker than by day)."""
CROPS_PER_BIN = 40
"""Crops measured per height bin (the first in the sequences' order)."""
TRUTH, DETECTIONS = "/pedestrians/truth", "/pedestrians/detections"


# --- 1. truth-guided crops --------------------------------------------------------------------


def crop_rows(detector: Detector) -> list[str]:
    """Found / crops per height bin, per context and contrast treatment."""
    samples = []
    per_bin = np.zeros(len(HEIGHT_BINS), int)
    for _, rgb, truth, ignore in mot_frames():
        for box in truth.xyxy[~ignore]:
            h = box[3] - box[1]
            b = next((i for i, (lo, hi) in enumerate(HEIGHT_BINS) if lo <= h < hi), None)
            if b is not None and per_bin[b] < CROPS_PER_BIN:
                per_bin[b] += 1
                samples.append((rgb, box))
    variants: list[tuple[str, float, float, str]] = [
        (f"context {c}x", c, 1.0, "none") for c in CONTEXTS
    ]
    variants += [
        (f"context 1.5x, darkened x{DARKEN}, {how}", 1.5, DARKEN, how)
        for how in ("none", "clahe", "stretch")
    ]
    lines = [
        "| crops | "
        + " | ".join(f"{lo}-{hi if hi < 10_000 else ''} px" for lo, hi in HEIGHT_BINS)
        + " | ms/crop |",
        "|---|" + "---:|" * (len(HEIGHT_BINS) + 1),
    ]
    for name, context, gain, how in variants:
        found = np.zeros(len(HEIGHT_BINS), int)
        total = np.zeros(len(HEIGHT_BINS), int)
        images, windows, boxes, bins = [], [], [], []
        for rgb, box in samples:
            h = box[3] - box[1]
            b = next((i for i, (lo, hi) in enumerate(HEIGHT_BINS) if lo <= h < hi), None)
            if b is None:
                continue
            window = crop_window(box, rgb.shape[1], rgb.shape[0], context)
            x0, y0, x1, y1 = window
            pixels = rgb[y0:y1, x0:x1]
            if gain != 1.0:
                pixels = (pixels.astype(np.float64) * gain).astype(np.uint8)
            images.append(normalise_contrast(pixels, how))  # type: ignore[arg-type]
            windows.append(window)
            boxes.append(box)
            bins.append(b)
        start = time.perf_counter()
        results = []
        for i in range(0, len(images), 16):
            results += detector.detect(images[i : i + 16])
        ms = 1000 * (time.perf_counter() - start) / max(len(images), 1)
        for found_in, window, box, b in zip(results, windows, boxes, bins, strict=True):
            total[b] += 1
            mapped = from_crop(found_in, window)
            if len(mapped) and iou_matrix(box.reshape(1, 4), mapped.xyxy).max() >= 0.5:
                found[b] += 1
        cells = " | ".join(f"{f}/{t}" for f, t in zip(found, total, strict=True))
        lines.append(f"| {name} | {cells} | {ms:.1f} |")
    return lines


# --- 2. the pipeline on logs -------------------------------------------------------------------


@dataclass(frozen=True)
class Row:
    data: str
    variant: str
    counts: Counts
    ms_per_frame: float

    def markdown(self) -> str:
        c = self.counts
        return (
            f"| {self.data} | {self.variant} | {c.images} | {c.tp + c.fn} | {c.tp} | {c.fp} | "
            f"{c.fn} | {c.recall:.3f} | {c.precision:.3f} | {c.fp / max(c.images, 1):.2f} | "
            f"{self.ms_per_frame:.0f} |"
        )


HEADER = (
    "| data | variant | images | pedestrians | TP | FP | FN | recall | precision | FP/frame | "
    "ms/frame |\n|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
)


def evaluate(path: Path, camera: str | None = None) -> Counts:
    """Counts over the frames of `path` (of one camera topic, if given) with truth; a log
    without truth counts every detection as false."""
    logs = read_boxes(path, (TRUTH, DETECTIONS)).channels
    truth = {(c, t): b for c, by in logs[TRUTH].items() for t, b in by.items()}
    found = {(c, t): b for c, by in logs[DETECTIONS].items() for t, b in by.items()}
    matches = []
    for key in truth.keys() if truth else found.keys():
        if camera is not None and key[0] != camera:
            continue
        t = truth.get(key, Boxes.empty())
        matches.append(match_frame(found.get(key, Boxes.empty()), t, ignore=ignored(t)))
    return count(matches)


def variants() -> dict[str, PipelineConfig]:
    """The variants measured on 2026-12-18 (those not kept: docs/experiments.md): the default,
    then one change at a time from the default as it was before the widening (`min_width_m` 0,
    contrast none)."""
    guided = FusionConfig(fusion="naive", depth_detector="guided")
    before = GuidedConfig(min_width_m=0.0, contrast="none")
    one_change = {
        "context 2x": replace(before, crop_context=2.0),
        "context 3x": replace(before, crop_context=3.0),
        "CLAHE on dark crops": replace(before, contrast="clahe"),
        "camera judges from 50 px": replace(before, crop_min_height_px=50),
        "lidar_min_score 1.0": replace(before, lidar_min_score=1.0),
    }
    out = {
        "camera-only (--fusion rgb)": PipelineConfig(fusion=FusionConfig(fusion="rgb")),
        "camera-only, --tile none": PipelineConfig(
            fusion=FusionConfig(fusion="rgb", tile=TileConfig(tile_px=None))
        ),
        "geometric (naive)": PipelineConfig(
            fusion=FusionConfig(fusion="naive", depth_detector="geometric")
        ),
        "guided (naive), default": PipelineConfig(fusion=guided),
        "guided, before widening (min_width_m 0, contrast none)": PipelineConfig(
            fusion=guided, guided=before
        ),
    }
    out |= {
        f"  ... {name}": PipelineConfig(fusion=guided, guided=g) for name, g in one_change.items()
    }
    out["  ... --tile none"] = PipelineConfig(
        fusion=replace(guided, tile=TileConfig(tile_px=None)), guided=before
    )
    return out


def logs(work: Path) -> dict[str, tuple[Path, dict[str, str | None]]]:
    from mcaptools.convert.kitti import convert_kitti
    from mcaptools.convert.nuscenes import convert_nuscenes

    convert_kitti(DATA / "kitti-raw-2011_09_26", work / "kitti_raw.mcap")
    convert_kitti(DATA / "kitti-object", work / "kitti_object.mcap")
    convert_nuscenes(DATA / "nuscenes-demo", work / "nuscenes.mcap")
    return {
        "KITTI raw": (work / "kitti_raw.mcap", {"KITTI raw (no pedestrians)": None}),
        "KITTI object": (work / "kitti_object.mcap", {"KITTI object": None}),
        "nuScenes": (
            work / "nuscenes.mcap",
            {"nuScenes, 6 cameras": None, "nuScenes, CAM_FRONT": "/camera/front/image"},
        ),
        "day": (REPO / "sample_logs" / "day_foxglove.mcap", {"sample day_foxglove": None}),
        "night": (REPO / "sample_logs" / "night_ros2.mcap", {"sample night_ros2": None}),
    }


def log_rows(detector: Detector, work: Path, only: set[str]) -> list[Row]:
    rows = []
    for log, views in logs(work).values():
        for name, config in variants().items():
            if only and name not in only:
                continue
            out = work / "out.mcap"
            report = annotate_log(log, out, config, detector=detector)
            ms = 1000 * report.wall_s / max(report.frames, 1)
            for data, camera in views.items():
                rows.append(Row(data, name, evaluate(out, camera), ms))
                print(rows[-1].markdown(), flush=True)
    return rows


# --- 3. speed ----------------------------------------------------------------------------------

SPEED_REPEATS = 3


def speed_rows(detector: Detector, work: Path) -> list[str]:
    """Wall and CPU time per frame (the process's, so that other work on a shared machine
    counts less; run with OMP_NUM_THREADS=1 for a one-core figure), runs alternating, the
    median of SPEED_REPEATS."""
    log = work / "kitti_raw.mcap"
    chosen = {
        "camera-only (--fusion rgb)": PipelineConfig(fusion=FusionConfig(fusion="rgb")),
        "default (--fusion kalman, depth image)": PipelineConfig(),
        "geometric (--fusion kalman)": PipelineConfig(
            fusion=FusionConfig(depth_detector="geometric")
        ),
        "guided (--fusion kalman)": PipelineConfig(fusion=FusionConfig(depth_detector="guided")),
        "guided (--fusion kalman), --tile none": PipelineConfig(
            fusion=FusionConfig(depth_detector="guided", tile=TileConfig(tile_px=None))
        ),
    }
    wall: dict[str, list[float]] = {name: [] for name in chosen}
    cpu: dict[str, list[float]] = {name: [] for name in chosen}
    frames = 1
    for _ in range(SPEED_REPEATS):
        for name, config in chosen.items():
            start = time.process_time()
            report = annotate_log(log, work / "speed.mcap", config, detector=detector)
            cpu[name].append(time.process_time() - start)
            wall[name].append(report.wall_s)
            frames = max(report.frames, 1)
    base_wall = float(np.median(wall["camera-only (--fusion rgb)"]))
    base_cpu = float(np.median(cpu["camera-only (--fusion rgb)"]))
    lines = [
        "| variant | wall ms/frame | x camera-only | CPU ms/frame | x camera-only |",
        "|---|---:|---:|---:|---:|",
    ]
    for name in chosen:
        w, c = float(np.median(wall[name])), float(np.median(cpu[name]))
        lines.append(
            f"| {name} | {1000 * w / frames:.0f} | {w / base_wall:.2f} | "
            f"{1000 * c / frames:.0f} | {c / base_cpu:.2f} |"
        )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--detector", default="ssdlite")
    parser.add_argument("--person-class", type=int, default=None)
    parser.add_argument("--skip-crops", action="store_true")
    parser.add_argument("--skip-logs", action="store_true")
    parser.add_argument("--skip-speed", action="store_true")
    parser.add_argument("--only", action="append", default=[], help="variant names to run")
    args = parser.parse_args()
    if not DATA.exists():
        sys.exit(f"real data not found at {DATA}")
    cpu = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
    model = next((ln.split(":", 1)[1].strip() for ln in cpu.splitlines() if "Model name" in ln), "")
    print(
        f"Machine: {model}, {platform.python_version()}, {time.strftime('%Y-%m-%d')}, "
        f"detector {args.detector}, CPU\n"
    )
    detector = load_detector(
        args.detector, DetectorConfig(min_score=0.3, device="cpu"), args.person_class
    )
    if not args.skip_crops:
        print("Truth-guided crops, MOT17-mini (found / crops):\n")
        print("\n".join(crop_rows(detector)), flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        if not args.skip_logs:
            print("\nThe pipeline on logs (--fusion naive unless said):\n\n" + HEADER, flush=True)
            log_rows(detector, Path(tmp), set(args.only))
        if not args.skip_speed:
            if args.skip_logs:
                logs(Path(tmp))
            print("\nTime per frame on KITTI raw (1242x375, 20 frames):\n")
            print("\n".join(speed_rows(detector, Path(tmp))), flush=True)


if __name__ == "__main__":
    main()
