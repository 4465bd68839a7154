"""Detection recall by pedestrian height, on simulated frames and on the real sets side by side.

    python benchmarks/recall_by_height.py [--seeds 11 12 13] [--sim-frames 20]
        [--detector ssdlite | PATH --person-class N] [--skip-real] [--skip-sim]

Every log goes through `annotate_log` with ped-annotate's defaults but `--fusion rgb` (the
camera detector alone, tiles as by default), and its `C/pedestrians/detections` are matched to
the truth one to one at IoU 0.5 (`mcaptools.eval.matching`). A truth box counts as in the
evaluation (`mcaptools.eval.truth.ignored`): at least 25 px tall and, where its visibility
is given, at least half visible; MOTChallenge distractors are ignored as `mcaptools eval` does.
Recall is given per truth-box height (pixels), so that a simulated pedestrian and a real one of
the same height in the image are compared: where the simulated curve lies far below the real
one, the simulator's people do not look like people to the detector yet (or are harder placed).

Simulated: `mcaptools simulate` with its defaults, day and night, the seeds given. Real (from
../shared/data, converted by `mcaptools convert`): KITTI object (label_2 pedestrians),
nuScenes (six cameras, 2D boxes of the 3D labels) and MOT17-mini (five sequences, gt.txt).
"""

from __future__ import annotations

import argparse
import itertools
import platform
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from realdata import DATA

from mcaptools.detect import DetectorConfig
from mcaptools.detect.loader import load_detector
from mcaptools.eval.matching import match_frame
from mcaptools.eval.truth import IGNORE_SUFFIX, TRUTH_SUFFIX, ignored, read_boxes
from mcaptools.fuse import FusionConfig
from mcaptools.pipeline import PipelineConfig, annotate_log
from mcaptools.types import Boxes

DETECTIONS = "/pedestrians/detections"
BINS_PX = (25.0, 50.0, 100.0, 200.0, float("inf"))
"""Edges of the truth-height bins: 25-50, 50-100, 100-200, 200+ px."""


@dataclass
class Tally:
    """Per height bin: truth boxes counted and those a detection matched; detections: TP, FP."""

    truths: np.ndarray = field(default_factory=lambda: np.zeros(len(BINS_PX) - 1, int))
    found: np.ndarray = field(default_factory=lambda: np.zeros(len(BINS_PX) - 1, int))
    tp: int = 0
    fp: int = 0
    images: int = 0

    def add(self, other: Tally) -> None:
        self.truths += other.truths
        self.found += other.found
        self.tp, self.fp = self.tp + other.tp, self.fp + other.fp
        self.images += other.images

    def cells(self) -> list[str]:
        out = []
        for n, k in zip(self.truths, self.found, strict=True):
            out.append(f"{k / n:.2f} ({k}/{n})" if n else "-")
        total, hit = int(self.truths.sum()), int(self.found.sum())
        out.append(f"{hit / total:.2f} ({hit}/{total})" if total else "-")
        out.append(f"{self.tp / (self.tp + self.fp):.2f}" if self.tp + self.fp else "-")
        return out


def tally_log(path: Path) -> Tally:
    """Recall by truth height and TP/FP of the detections channel of an annotated log."""
    logs = read_boxes(path, (TRUTH_SUFFIX, IGNORE_SUFFIX, DETECTIONS)).channels
    out = Tally()
    for camera, by_stamp in logs[TRUTH_SUFFIX].items():
        found = logs[DETECTIONS].get(camera, {})
        distractors = logs[IGNORE_SUFFIX].get(camera, {})
        for stamp, truth in by_stamp.items():
            d = distractors.get(stamp, Boxes.empty())
            mask = np.concatenate([ignored(truth), np.ones(len(d), bool)])
            match = match_frame(
                found.get(stamp, Boxes.empty()), Boxes.concat([truth, d]), ignore=mask
            )
            height = truth.xyxy[:, 3] - truth.xyxy[:, 1]
            counted = ~mask[: len(truth)]
            matched = np.zeros(len(truth), bool)
            matched[match.truth_of[match.truth_of >= 0]] = True
            bins = np.digitize(height, BINS_PX) - 1
            for b in range(len(BINS_PX) - 1):
                out.truths[b] += int(np.count_nonzero(counted & (bins == b)))
                out.found[b] += int(np.count_nonzero(counted & matched & (bins == b)))
            out.tp, out.fp = out.tp + match.tp, out.fp + match.fp
            out.images += 1
    return out


def real_logs(work: Path) -> Iterator[tuple[str, Path]]:
    from mcaptools.convert.kitti import convert_kitti
    from mcaptools.convert.mot import convert_mot
    from mcaptools.convert.nuscenes import convert_nuscenes

    if (DATA / "kitti-object").exists():
        convert_kitti(DATA / "kitti-object", work / "kitti_object.mcap")
        yield "KITTI object (3 frames, 1242x375)", work / "kitti_object.mcap"
    if (DATA / "nuscenes-demo").exists():
        convert_nuscenes(DATA / "nuscenes-demo", work / "nuscenes.mcap")
        yield "nuScenes (1 sample, 6 cameras, 1600x900)", work / "nuscenes.mcap"
    for seq in sorted((DATA / "mot17-mini").glob("MOT17-*")):
        convert_mot(seq, work / f"{seq.name}.mcap")
        yield f"MOT17-mini {seq.name[:8]}", work / f"{seq.name}.mcap"


def sim_logs(work: Path, seeds: list[int], frames: int) -> Iterator[tuple[str, Path]]:
    from mcaptools.sim import SimConfig, write_simulated_log

    for lighting in ("day", "night"):
        for seed in seeds:
            path = work / f"sim_{lighting}_{seed}.mcap"
            config = SimConfig(seed=seed, frames=frames, lighting=lighting)
            write_simulated_log(path, config)
            yield f"sim {lighting}, seed {seed} ({config.width}x{config.height})", path


HEADER = [
    "data",
    "images",
    *(f"{lo:.0f}-{hi:.0f} px" if hi < float("inf") else f"{lo:.0f}+ px"
      for lo, hi in itertools.pairwise(BINS_PX)),
    "all",
    "precision",
]  # fmt: skip


def row(name: str, t: Tally) -> str:
    return "| " + " | ".join([name, str(t.images), *t.cells()]) + " |"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--detector", default="ssdlite")
    parser.add_argument("--person-class", type=int, default=None)
    parser.add_argument("--seeds", type=int, nargs="+", default=[11, 12, 13])
    parser.add_argument("--sim-frames", type=int, default=20)
    parser.add_argument("--skip-real", action="store_true")
    parser.add_argument("--skip-sim", action="store_true")
    args = parser.parse_args()
    if not args.skip_real and not DATA.exists():
        sys.exit(f"real data not found at {DATA} (or pass --skip-real)")
    detector = load_detector(args.detector, DetectorConfig(device="cpu"), args.person_class)
    config = PipelineConfig(fusion=FusionConfig(fusion="rgb"))
    print(
        f"Machine: {platform.machine()}, Python {platform.python_version()}, "
        f"{time.strftime('%Y-%m-%d')}, detector {args.detector}, --fusion rgb, IoU 0.5; "
        "cells: recall (found/counted)\n"
    )
    print("| " + " | ".join(HEADER) + " |\n|---|" + "---:|" * (len(HEADER) - 1), flush=True)
    groups: list[tuple[str, Iterator[tuple[str, Path]]]] = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        if not args.skip_real:
            groups.append(("real, all", real_logs(work)))
        if not args.skip_sim:
            sims = sim_logs(work, args.seeds, args.sim_frames)
            groups.append(("sim, all", sims))
        for total_name, logs in groups:
            total = Tally()
            by_kind: dict[str, Tally] = {}
            for name, path in logs:
                out = work / "out.mcap"
                annotate_log(path, out, config, detector=detector)
                t = tally_log(out)
                print(row(name, t), flush=True)
                total.add(t)
                kind = name.split(",")[0]
                by_kind.setdefault(kind, Tally()).add(t)
                path.unlink()
            if total_name.startswith("sim"):
                for kind, t in by_kind.items():
                    print(row(f"**{kind}, all seeds**", t), flush=True)
            print(row(f"**{total_name}**", total), flush=True)


if __name__ == "__main__":
    main()
