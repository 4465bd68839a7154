"""Tracking: this project's tracker against supervision's ByteTrack on the SAME detections.

    python benchmarks/track.py [--sim-frames 80] [--skip-sim] [--timing-frames 300]

Needs `pip install "supervision==0.26.1"` (the last releases with `sv.ByteTrack`; 0.27+ moved
it to the `trackers` package); supervision is never a dependency of the project.

1. MOT17-mini (../shared/data/mot17-mini, 5 sequences, 4-8 frames each): each sequence goes
   through `mcaptools convert mot` (truth and distractors read back from the log), the
   trackers get the public FRCNN detections of det/det.txt for the frames present, as RGB
   boxes (no depth: MOT is camera only), at the log's stamps.
2. Simulated day and night logs (`mcaptools.sim`, the frames `write_simulated_log` writes,
   truth with ids): the bundled SSDLite detector on the camera image (the pipeline's camera
   path, `detect_tiled` with the default tiling) gives the RGB boxes; no depth boxes.
3. Time per `update` with 10 and 50 pedestrians: synthetic boxes moving at constant velocity,
   detected with probability 0.9 and 2 px jitter, at 30 Hz.

Metrics: `mcaptools.eval.mot` (MOTA, IDF1, HOTA; MOTChallenge distractor removal on MOT17),
each sequence evaluated alone and the sequences combined (counts summed).
"""

from __future__ import annotations

import argparse
import platform
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from realdata import DATA

from mcaptools.convert.mot import CAMERA_TOPIC, convert_mot, read_detections
from mcaptools.eval.mot import MotMetrics, TrackFrame, combine, evaluate, pair_by_stamp
from mcaptools.eval.truth import read_boxes
from mcaptools.track.tracker import Tracker, TrackerConfig
from mcaptools.types import Boxes, BoxSource

MOT_SEQUENCES = ("MOT17-02-FRCNN", "MOT17-04-FRCNN", "MOT17-05-FRCNN", "MOT17-10-FRCNN",
                 "MOT17-11-FRCNN")  # fmt: skip
BYTETRACK_BUFFER_FRAMES = 30  # supervision's default lost_track_buffer
TIMING_RATE_HZ = 30.0
TIMING_DETECT_P = 0.9
TIMING_JITTER_PX = 2.0

#: (stamp_ns, rgb boxes) per frame, and truth / distractors by stamp.
Frames = list[tuple[int, Boxes]]


@dataclass(frozen=True)
class Case:
    name: str
    detections: Frames
    truth: dict[int, Boxes]
    ignore: dict[int, Boxes] | None
    rate_hz: float


# -- the two trackers ---------------------------------------------------------------------


def run_ours(case: Case) -> dict[int, Boxes]:
    tracker = Tracker(TrackerConfig())
    return {s: tracker.update(s, rgb, Boxes.empty()) for s, rgb in case.detections}


def run_bytetrack(case: Case) -> dict[int, Boxes]:
    import supervision as sv

    tracker = sv.ByteTrack(
        lost_track_buffer=BYTETRACK_BUFFER_FRAMES, frame_rate=round(case.rate_hz)
    )
    out = {}
    for stamp, rgb in case.detections:
        found = tracker.update_with_detections(
            sv.Detections(
                xyxy=rgb.xyxy.astype(np.float32).reshape(-1, 4),
                confidence=rgb.score.astype(np.float32),
                class_id=np.zeros(len(rgb), int),
            )
        )
        ids = np.asarray(found.tracker_id if found.tracker_id is not None else [], np.int64)
        out[stamp] = Boxes.create(found.xyxy, score=found.confidence, track_id=ids)
    return out


TRACKERS: dict[str, Callable[[Case], dict[int, Boxes]]] = {
    "mcaptools Tracker": run_ours,
    "supervision ByteTrack": run_bytetrack,
}


def score(case: Case, tracks: dict[int, Boxes]) -> MotMetrics:
    frames: list[TrackFrame] = pair_by_stamp(case.truth, tracks, case.ignore)
    return evaluate(frames)


# -- cases --------------------------------------------------------------------------------


def mot_cases(tmp: Path) -> Iterator[Case]:
    for name in MOT_SEQUENCES:
        seq = DATA / "mot17-mini" / name
        if not seq.is_dir():
            continue
        log = tmp / f"{name}.mcap"
        convert_mot(seq, log)
        suffixes = ("/pedestrians/truth", "/pedestrians/truth_ignore")
        boxes = read_boxes(log, suffixes).channels
        from mcaptools.convert.mot import find_sequence

        info = find_sequence(seq).info
        dets = read_detections(seq / "det" / "det.txt")
        frames = sorted(find_sequence(seq).images)
        detections = [
            (info.stamp_ns(k), dets.get(k, Boxes.empty()).with_columns(source=BoxSource.RGB))
            for k in frames
        ]
        yield Case(
            name,
            detections,
            boxes[suffixes[0]].get(CAMERA_TOPIC, {}),
            boxes[suffixes[1]].get(CAMERA_TOPIC, {}),
            info.frame_rate,
        )


def sim_cases(frames: int) -> Iterator[Case]:
    from mcaptools.detect import DetectorConfig
    from mcaptools.detect.loader import load_detector
    from mcaptools.detect.tiling import TileConfig, detect_tiled
    from mcaptools.sim import SimConfig, simulate_frames

    detector = load_detector("ssdlite", DetectorConfig())
    for lighting in ("day", "night"):
        config = SimConfig(seed=0, frames=frames, lighting=lighting, pedestrians=8)
        detections: Frames = []
        truth: dict[int, Boxes] = {}
        for f in simulate_frames(config):
            (rgb,) = detect_tiled(detector, [f.image.rgb], TileConfig())
            detections.append((f.image.stamp_ns, rgb.with_columns(source=BoxSource.RGB)))
            truth[f.truth.stamp_ns] = f.truth.boxes
        yield Case(f"sim {lighting} (seed 0, {frames} fr)", detections, truth, None,
                   config.rate_hz)  # fmt: skip


# -- timing -------------------------------------------------------------------------------


def moving_boxes(n: int, frames: int, seed: int = 0) -> Frames:
    rng = np.random.default_rng(seed)
    start = rng.uniform([0, 200], [1800, 700], (n, 2))
    velocity = rng.normal(0, 60, (n, 2))  # px/s
    size = np.column_stack([rng.uniform(30, 80, n), rng.uniform(80, 220, n)])
    out = []
    for k in range(frames):
        t = k / TIMING_RATE_HZ
        xy = start + velocity * t
        boxes = np.hstack([xy, xy + size]) + rng.normal(0, TIMING_JITTER_PX, (n, 4))
        seen = rng.random(n) < TIMING_DETECT_P
        scores = rng.uniform(0.5, 1.0, n)[seen]
        rgb = Boxes.create(boxes[seen], score=scores).with_columns(source=BoxSource.RGB)
        out.append((round(t * 1e9), rgb))
    return out


def time_per_frame(frames: Frames, run: Callable[[Case], dict[int, Boxes]]) -> float:
    case = Case("timing", frames, {}, None, TIMING_RATE_HZ)
    start = time.perf_counter()
    run(case)
    return (time.perf_counter() - start) / len(frames) * 1e3


# -- report -------------------------------------------------------------------------------

COLUMNS = ("MOTA", "IDF1", "HOTA", "DetA", "AssA", "IDSW", "FP", "FN")


def row(case: str, tracker: str, m: MotMetrics) -> str:
    s = m.summary()
    cells = [f"{s[c]:.3f}" if c in ("MOTA", "IDF1", "HOTA", "DetA", "AssA") else f"{s[c]:.0f}"
             for c in COLUMNS]  # fmt: skip
    return f"| {case} | {tracker} | " + " | ".join(cells) + " |"


def table(cases: list[Case], lines: list[str], title: str) -> None:
    lines += [f"### {title}", "", "| sequence | tracker | " + " | ".join(COLUMNS) + " |",
              "|---|---|" + "---:|" * len(COLUMNS)]  # fmt: skip
    totals: dict[str, list[MotMetrics]] = {name: [] for name in TRACKERS}
    for case in cases:
        for name, run in TRACKERS.items():
            m = score(case, run(case))
            totals[name].append(m)
            lines.append(row(case.name, name, m))
    for name, parts in totals.items():
        if parts:
            lines.append(row("**all**", name, combine(parts)))
    lines.append("")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sim-frames", type=int, default=80)
    parser.add_argument("--skip-sim", action="store_true")
    parser.add_argument("--timing-frames", type=int, default=300)
    args = parser.parse_args()
    import supervision

    lines = [f"Machine: {platform.processor() or platform.machine()}, Python "
             f"{platform.python_version()}, supervision {supervision.__version__}", ""]  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        table(list(mot_cases(Path(tmp))), lines, "MOT17-mini, public FRCNN detections (det.txt)")
    if not args.skip_sim:
        table(list(sim_cases(args.sim_frames)), lines, "Simulated logs, bundled SSDLite (RGB)")
    lines += [
        "### Time per update (ms), synthetic moving boxes",
        "",
        "| pedestrians | " + " | ".join(TRACKERS) + " |",
        "|---:|" + "---:|" * len(TRACKERS),
    ]
    for n in (10, 50):
        frames = moving_boxes(n, args.timing_frames)
        cells = [f"{time_per_frame(frames, run):.3f}" for run in TRACKERS.values()]
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
