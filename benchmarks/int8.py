"""Int8 against FP32 for the bundled detector (`--engine onnxruntime-int8` against `--engine
onnxruntime`), side by side in one run.

    python benchmarks/int8.py [--rounds 30] [--sim-frames 30] [--pipeline-runs 3]
        [--skip-detections] [--skip-pipeline] [--settings]

1. Forward pass: `SSDLiteDetector.network.run` on views already preprocessed (the day
   sample's first frame and its 5 auto tiles: batch 6 is what one 1242x375 frame costs),
   batch 1 and batch 6, median ms over `--rounds` rounds after 3 warm-up calls, the two
   engines alternating within each round (the machine may be shared: both see the same load).
2. Detections through the whole pipeline (`annotate_log`, the detector loaded once per
   engine), `--fusion rgb` and the default (guided detection, Kalman fusion), scored on the
   detections channel as `mcaptools eval OUT --channel detections` scores it: nuScenes
   scene-0523 (converted as `mcaptools convert nuscenes` does; 40 keyframes, 6 cameras; IoU
   0.3 with its ignore regions, as its projected 3D boxes call for: `--iou 0.3`), the
   nuScenes demo keyframe (IoU 0.3), KITTI object (3 frames, IoU 0.5), MOT17-mini (5
   sequences, camera only, IoU 0.5) from ../shared/data, each skipped with the reason when
   absent, and simulated logs (`mcaptools simulate`, seeds 900-901, day and night,
   `--sim-frames` frames at 10 Hz, IoU 0.5: seeds neither the sample logs the int8 graph is
   calibrated on (1-2) nor any tuning used).
3. Whole pipeline: wall time of `ped-annotate -q s0523.mcap out.mcap --engine E` (default
   options), each run a fresh process, `--pipeline-runs` runs per engine, alternating; median.
4. `--settings`: the quantization settings `tools/quantize_ssdlite.py` chose, against each
   one changed, on held-out simulated frames (seeds 500-501, day, dusk and night, 10 frames
   each, whole and auto tiles): every variant calibrated on the sample logs as the committed
   graph is, then its scores against FP32's (mean |difference| over the anchors either scores
   above 0.1; mean difference over those FP32 scores above 0.3), FP32's boxes (min score 0.3)
   it finds too (IoU >= 0.5), its own boxes and how many distinct scores they have (quantized
   logits fall on a grid), and its batch-6 forward pass. Needs onnx.

Progress goes to stderr, the tables (Markdown) to stdout.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from machine import machine_line
from paper_table import DATA, SEQUENCE_DIR, log, simulated_logs

from mcaptools.boxes import iou_matrix
from mcaptools.detect import Detector, DetectorConfig
from mcaptools.detect.loader import load_detector
from mcaptools.detect.runtime import INT8, OnnxEngine
from mcaptools.detect.ssdlite import SSDLiteDetector
from mcaptools.detect.tiling import TileConfig, with_tiles
from mcaptools.eval.matching import Counts
from mcaptools.eval.report import EvalConfig, _overall, evaluate_log
from mcaptools.fuse import FusionConfig
from mcaptools.io.read import decoded
from mcaptools.pipeline import PipelineConfig, annotate_log
from mcaptools.types import Boxes, CameraFrame, Float32Array, UInt8Array

REPO = Path(__file__).resolve().parents[1]
ENGINES = ("onnxruntime", INT8)
NAMES = {"onnxruntime": "FP32", INT8: "int8"}
FUSIONS = {"--fusion rgb": FusionConfig(fusion="rgb"), "default": FusionConfig()}
SIM_SEEDS = (900, 2)
"""First seed and seeds per lighting of the simulated logs scored."""
HELD_OUT_SEEDS = (500, 501)
HELD_OUT_LIGHTINGS = ("day", "dusk", "night")
HELD_OUT_FRAMES = 10
WARM_UP = 3
RULE = 0.01
"""int8 becomes the default only if it costs less recall than this on every set."""
SCORE_FLOOR = 0.1
"""`--settings`: anchors scored above this by either graph are compared."""
SURE = 0.3
"""`--settings`: the mean score shift over the anchors FP32 scores above this."""


@dataclass(frozen=True)
class DataSet:
    name: str
    logs: list[Path]
    iou: float


def camera_frames(path: Path) -> Iterator[UInt8Array]:
    return (m.rgb for m in decoded(path) if isinstance(m, CameraFrame))


def views(rgb: UInt8Array) -> list[UInt8Array]:
    """The image and its auto tiles, as the pipeline shows them to the detector."""
    return with_tiles(rgb, TileConfig())


def bundled(engine: str, min_score: float = 0.3) -> SSDLiteDetector:
    return SSDLiteDetector(DetectorConfig(min_score=min_score, device="cpu", engine=engine))


# --- 1. the forward pass ---------------------------------------------------------------------


def forward_rows(rounds: int) -> list[str]:
    first = next(camera_frames(REPO / "sample_logs" / "day_foxglove.mcap"))
    detectors = {engine: bundled(engine) for engine in ENGINES}
    batch = detectors[ENGINES[0]].preprocess(views(first)).copy()
    sizes = (1, len(batch))
    times: dict[tuple[str, int], list[float]] = {(e, n): [] for e in ENGINES for n in sizes}
    for detector in detectors.values():
        for n in sizes:
            for _ in range(WARM_UP):
                detector.network.run(batch[:n])
    for k in range(rounds):
        order = ENGINES if k % 2 == 0 else ENGINES[::-1]
        for engine in order:
            for n in sizes:
                start = time.perf_counter()
                detectors[engine].network.run(batch[:n])
                times[(engine, n)].append(time.perf_counter() - start)
    log(f"forward pass: {rounds} rounds")
    median = {key: 1000 * statistics.median(v) for key, v in times.items()}
    rows = []
    for engine in ENGINES:
        b1, b6 = (median[(engine, n)] for n in sizes)
        speedup = median[(ENGINES[0], sizes[1])] / b6
        rows.append(f"| {NAMES[engine]} ({engine}) | {b1:.1f} | {b6:.1f} | {speedup:.2f}x |")
    return rows


# --- 2. detections through the pipeline ----------------------------------------------------


def data_sets(work: Path, sim_frames: int) -> tuple[list[DataSet], list[str]]:
    """The sets present, converted; and a line for each one absent."""
    from mcaptools.convert.kitti import convert_kitti
    from mcaptools.convert.mot import convert_mot
    from mcaptools.convert.nuscenes import convert_nuscenes

    sets, skipped = [], []
    real: list[tuple[str, str, Callable[[Path, Path], object], float]] = [
        ("nuScenes scene-0523 (40 keyframes x 6 cameras)", SEQUENCE_DIR, convert_nuscenes, 0.3),
        ("nuScenes demo keyframe (6 cameras)", "nuscenes-demo", convert_nuscenes, 0.3),
        ("KITTI object (3 frames)", "kitti-object", convert_kitti, 0.5),
    ]
    for name, folder, convert, iou in real:
        if not (DATA / folder).is_dir():
            skipped.append(f"{name}: skipped, {DATA / folder} is absent")
            continue
        out = work / f"{folder}.mcap"
        convert(DATA / folder, out)
        sets.append(DataSet(name, [out], iou))
    sequences = sorted((DATA / "mot17-mini").glob("MOT17-*"))
    if sequences:
        logs = []
        for seq in sequences:
            convert_mot(seq, work / f"{seq.name}.mcap")
            logs.append(work / f"{seq.name}.mcap")
        sets.append(DataSet(f"MOT17-mini ({len(logs)} sequences, camera only)", logs, 0.5))
    else:
        skipped.append(f"MOT17-mini: skipped, {DATA / 'mot17-mini'} has no sequence")
    first, seeds = SIM_SEEDS
    for lighting, logs in simulated_logs(work, seeds, sim_frames, 10.0, first).items():
        seed_range = f"{first}-{first + seeds - 1}"
        name = f"simulated {lighting}, seeds {seed_range} ({sim_frames} frames each)"
        sets.append(DataSet(name, logs, 0.5))
    log(f"data: {[s.name for s in sets]}")
    return sets, skipped


def score(
    data: DataSet, detector: Detector, engine: str, fusion: FusionConfig, work: Path
) -> tuple[Counts, float]:
    """The detections channel's counts over the set's logs, and annotate_log's seconds."""
    config = PipelineConfig(detector_config=DetectorConfig(device="cpu", engine=engine))
    config = replace(config, fusion=fusion)
    parts, seconds = [], 0.0
    for path in data.logs:
        out = work / f"{path.stem}.annotated.mcap"
        seconds += annotate_log(path, out, config, detector=detector).wall_s
        evaluation = EvalConfig(channel="detections", iou_threshold=data.iou)
        parts.append(evaluate_log(out, evaluation).overall)
        out.unlink()
    return _overall(parts).counts, seconds


def detection_rows(work: Path, sim_frames: int) -> tuple[list[str], list[str], str]:
    sets, skipped = data_sets(work, sim_frames)
    detectors = {
        e: load_detector("ssdlite", DetectorConfig(device="cpu", engine=e)) for e in ENGINES
    }
    rows, costs = [], []
    for data in sets:
        for fusion_name, fusion in FUSIONS.items():
            counts = {}
            for engine in ENGINES:
                counts[engine], seconds = score(data, detectors[engine], engine, fusion, work)
                log(f"{data.name}, {fusion_name}, {NAMES[engine]}: {seconds:.1f} s")
            fp32, int8 = (counts[e] for e in ENGINES)
            costs.append((fp32.recall - int8.recall, f"{data.name}, {fusion_name}"))
            rows.append(
                f"| {data.name} | {data.iou:g} | {fusion_name} | {fp32.tp + fp32.fn} | "
                f"{fp32.tp} / {fp32.fp} | {int8.tp} / {int8.fp} | {fp32.recall:.3f} | "
                f"{int8.recall:.3f} | {int8.recall - fp32.recall:+.3f} | {fp32.precision:.3f} | "
                f"{int8.precision:.3f} |"
            )
    worst, where = max(costs)
    verdict = "int8 may be the default" if worst < RULE else "FP32 stays the default"
    summary = (
        f"Largest recall cost of int8: {worst:.3f} ({where}); the rule (int8 the default only "
        f"if it costs under {RULE} recall everywhere): {verdict}."
    )
    return rows, skipped, summary


# --- 3. the whole pipeline -------------------------------------------------------------------

RUN = (
    "import sys; from mcaptools.cli import ped_annotate_main; sys.argv[0] = 'ped-annotate'; "
    "ped_annotate_main()"
)


def pipeline_rows(work: Path, runs: int) -> list[str]:
    from mcaptools.convert.nuscenes import convert_nuscenes

    src = work / f"{SEQUENCE_DIR}.mcap"
    if not src.exists():
        convert_nuscenes(DATA / SEQUENCE_DIR, src)
    out = work / "timed.mcap"
    walls: dict[str, list[float]] = {e: [] for e in ENGINES}
    for k in range(runs):
        for engine in ENGINES if k % 2 == 0 else ENGINES[::-1]:
            command = [sys.executable, "-c", RUN, str(src), str(out), "-q", "--engine", engine]
            start = time.perf_counter()
            subprocess.run(command, check=True)
            walls[engine].append(time.perf_counter() - start)
            log(f"ped-annotate --engine {engine}: {walls[engine][-1]:.1f} s")
    base = statistics.median(walls[ENGINES[0]])
    rows = []
    for engine in ENGINES:
        wall = statistics.median(walls[engine])
        runs_s = ", ".join(f"{w:.1f}" for w in walls[engine])
        rows.append(f"| {NAMES[engine]} | {wall:.1f} | {runs_s} | {base / wall:.2f}x |")
    return rows


# --- 4. the quantization settings ----------------------------------------------------------


def settings_rows(work: Path) -> list[str]:
    sys.path.insert(0, str(REPO / "tools"))
    from quantize_ssdlite import (
        CALIBRATION_LOGS,
        SETTINGS,
        calibration_views,
        quantize,
    )

    from mcaptools.detect.ssdlite import ONNX_PATH
    from mcaptools.sim import SimConfig, write_simulated_log

    variants = {
        "committed (per channel, 8-bit, mean ranges, all quantized)": SETTINGS,
        "one weight scale per tensor": replace(SETTINGS, per_channel=False),
        "reduce_range (7-bit weights)": replace(SETTINGS, reduce_range=True),
        "ranges: extremes over the views": replace(SETTINGS, mean_range=False),
        "predictors float32": replace(SETTINGS, float_predictors=True),
    }
    images: list[UInt8Array] = []
    for seed in HELD_OUT_SEEDS:
        for lighting in HELD_OUT_LIGHTINGS:
            path = work / f"held_{lighting}_{seed}.mcap"
            sim = SimConfig(seed=seed, frames=HELD_OUT_FRAMES, lighting=lighting)  # type: ignore[arg-type]
            write_simulated_log(path, sim)
            images += [v for rgb in camera_frames(path) for v in views(rgb)]
    calibration = calibration_views([REPO / p for p in CALIBRATION_LOGS])
    detector = bundled("onnxruntime")
    fp32_scores = detector.raw(images)[1]
    fp32_boxes = detector.detect(images)
    batch = detector.preprocess(images[:6]).copy()
    rows = []
    for name, settings in variants.items():
        graph = work / "variant.int8.onnx"
        quantize(ONNX_PATH, graph, calibration, settings)
        detector.network = OnnxEngine(graph, "cpu", name)
        rows.append(f"| {name} | {compare(detector, images, fp32_scores, fp32_boxes, batch)} |")
        log(f"settings: {name}")
    log(f"held-out: {len(images)} views; committed settings {SETTINGS}")
    return rows


def compare(
    detector: SSDLiteDetector,
    images: list[UInt8Array],
    fp32_scores: Float32Array,
    fp32_boxes: list[Boxes],
    batch: Float32Array,
) -> str:
    """A variant's cells: score differences, FP32 boxes it finds, its boxes, batch-6 ms."""
    scores = detector.raw(images)[1]
    either = (scores > SCORE_FLOOR) | (fp32_scores > SCORE_FLOOR)
    sure = fp32_scores > SURE
    found, total, own, distinct = 0, 0, 0, set()
    for want, got in zip(fp32_boxes, detector.detect(images), strict=True):
        total += len(want)
        own += len(got)
        distinct |= {round(float(x), 6) for x in got.score}
        if len(want) and len(got):
            found += int((iou_matrix(want.xyxy, got.xyxy).max(1) >= 0.5).sum())
    times = []
    for k in range(WARM_UP + 15):
        start = time.perf_counter()
        detector.network.run(batch)
        if k >= WARM_UP:
            times.append(time.perf_counter() - start)
    return (
        f"{np.abs(scores - fp32_scores)[either].mean():.3f} | "
        f"{(scores - fp32_scores)[sure].mean():+.3f} | {found} of {total} | {own} | "
        f"{len(distinct)} | {1000 * statistics.median(times):.1f}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=30, help="forward-pass rounds")
    parser.add_argument("--sim-frames", type=int, default=30)
    parser.add_argument("--pipeline-runs", type=int, default=3)
    parser.add_argument("--skip-detections", action="store_true")
    parser.add_argument("--skip-pipeline", action="store_true")
    parser.add_argument("--settings", action="store_true", help="compare the settings")
    args = parser.parse_args()
    print(f"{machine_line()}; onnxruntime CPU, the project's session options.\n")
    print("| engine | batch 1 (ms) | batch 6 (ms) | x FP32 (batch 6) |\n|---|---:|---:|---:|")
    print("\n".join(forward_rows(args.rounds)) + "\n")
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        if not args.skip_detections:
            rows, skipped, summary = detection_rows(work, args.sim_frames)
            print(
                "| data | IoU | fusion | pedestrians | FP32 TP / FP | int8 TP / FP | "
                "FP32 recall | int8 recall | recall change | FP32 precision | int8 precision |\n"
                "|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|"
            )
            print("\n".join(rows) + "\n")
            for line in skipped:
                print(f"- {line}")
            print(summary)
        if not args.skip_pipeline:
            if (DATA / SEQUENCE_DIR).is_dir():
                print(
                    "\n| `ped-annotate -q s0523.mcap out.mcap` | wall s (median) | runs | "
                    "x FP32 |\n|---|---:|---|---:|"
                )
                print("\n".join(pipeline_rows(work, args.pipeline_runs)))
            else:
                print(f"\n- whole pipeline: skipped, {DATA / SEQUENCE_DIR} is absent")
        if args.settings:
            print(
                "\n| settings | mean abs score change | mean score change (FP32 > 0.3) | "
                "FP32 boxes found | int8 boxes | distinct scores | batch 6 (ms) |\n"
                "|---|---:|---:|---:|---:|---:|---:|"
            )
            print("\n".join(settings_rows(work)))


if __name__ == "__main__":
    main()
