"""Deliberate breaks of central lines, and the tests that catch each.

    python benchmarks/mutations.py [--only NAME ...] [--pytest-args '...']

Each mutation replaces one piece of the product's code in place (it must be found exactly once),
runs the test suite (by default all of it but the batch, fault and fuzz files, which test what
happens around the pipeline, not its lines), records which tests fail, and puts the file back,
also on Ctrl-C, SIGTERM or an error. Prints a Markdown table: the mutation, the tests that
failed, and whether a pipeline-level test (one that runs ped-annotate on a log) was among them.
A mutation no test catches is a hole in the suite; the script exits 1 if there is one. Run it
from a clean checkout: it refuses files with uncommitted changes, so it can never lose work.
"""

from __future__ import annotations

import argparse
import re
import shlex
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEFAULT_PYTEST_ARGS = (
    "-q -p no:cacheprovider --deselect tests/test_batch.py --deselect tests/test_faults.py "
    "--deselect tests/test_fuzz.py"
)
PIPELINE_TESTS = (
    "tests/test_pipeline_golden.py",
    "tests/test_sample_logs.py",
    "tests/test_pipeline.py",
    "tests/test_detection_end_to_end.py",
    "tests/test_eval.py",
    "tests/test_tracking_mot17.py",
    "tests/test_cli.py",
    "tests/test_bad_input.py",
    "tests/test_yolo.py",
    "tests/test_options.py",
    "tests/test_ros2_output.py",
)
"""Test files whose tests run ped-annotate (annotate_log or the CLI) on a whole log."""


@dataclass(frozen=True)
class Mutation:
    name: str
    what: str
    path: str
    old: str
    new: str


MUTATIONS = [
    Mutation(
        "rounds-swapped",
        "association: the low-score (ByteTrack) round runs before the high-score one",
        "mcaptools/track/tracker.py",
        """        steps = [Round("strong", rgb, True, cfg.min_iou)]
        if cfg.low_score_min_iou < 1.0:
            steps.append(Round("weak", rgb, False, cfg.low_score_min_iou))
""",
        """        steps = []
        if cfg.low_score_min_iou < 1.0:
            steps.append(Round("weak", rgb, True, cfg.low_score_min_iou))
        steps.append(Round("strong", rgb, False, cfg.min_iou))
""",
    ),
    Mutation(
        "weak-round-loose-iou",
        "association: the low-score round takes the high-score round's IoU floor",
        "mcaptools/track/tracker.py",
        'steps.append(Round("weak", rgb, False, cfg.low_score_min_iou))',
        'steps.append(Round("weak", rgb, False, cfg.min_iou))',
    ),
    Mutation(
        "no-mahalanobis-gate",
        "association: the Mahalanobis gate lets every box through",
        "mcaptools/track/tracker.py",
        "    if math.isinf(threshold):\n",
        "    if True:\n",
    ),
    Mutation(
        "birth-any-score",
        "association: every unmatched camera box starts a track (birth_score ignored)",
        "mcaptools/track/tracker.py",
        "            if score < cfg.birth_score:\n",
        "            if False:\n",
    ),
    Mutation(
        "flow-ignored",
        "flow: the tracker drops the optical-flow velocities",
        "mcaptools/track/tracker.py",
        "self._apply_flow(stamp_ns, flow or {})",
        "self._apply_flow(stamp_ns, {})",
    ),
    Mutation(
        "flow-axes-swapped",
        "flow: vx and vy of the measured flow are swapped on the way to the tracker",
        "mcaptools/track/camera.py",
        "flow = {i: (float(v[k, 0]), float(v[k, 1]))",
        "flow = {i: (float(v[k, 1]), float(v[k, 0]))",
    ),
    Mutation(
        "ground-gate-no-walk",
        "association: the ground round's gate does not grow with the time since the place",
        "mcaptools/track/tracker.py",
        "gate_m = cfg.ground_gate_m + cfg.ground_walk_mps * (now - t.spot_ns) / NS_PER_S",
        "gate_m = cfg.ground_gate_m",
    ),
    Mutation(
        "ground-size-ignored",
        "association: the ground round pairs boxes whatever their height at their range",
        "mcaptools/track/tracker.py",
        "if d_m <= gate_m and 1 / cfg.ground_size_ratio <= ratio <= cfg.ground_size_ratio:",
        "if d_m <= gate_m:",
    ),
    Mutation(
        "ground-in-lidar-frame",
        "association: a box's place is taken in the LiDAR's frame, not the world's",
        "mcaptools/track/camera.py",
        "world = lidar @ rotation.T + shift",
        "world = lidar",
    ),
    Mutation(
        "feet-any-gap",
        "tracking: the LiDAR's feet of the previous frame are kept however long ago it was",
        "mcaptools/track/tracker.py",
        "                and self._dt_s <= self.config.feet_max_gap_s\n",
        "",
    ),
    Mutation(
        "lag-feet-any-gap",
        "tracking: a held camera box is taken down to the next frame's feet however much later",
        "mcaptools/track/lag.py",
        "                if gap_s <= self.feet_max_gap_s:\n",
        "                if True:\n",
    ),
    Mutation(
        "flow-any-gap",
        "flow: frames however far apart are compared",
        "mcaptools/track/camera.py",
        "if 0 < dt_s <= self.flow.config.max_gap_s:",
        "if dt_s > 0:",
    ),
    Mutation(
        "depth-offset-plus-one",
        "fusion: depth boxes of the stacked image are moved up by o + 1 instead of o",
        "mcaptools/fuse.py",
        "moved = low.xyxy - np.array([0.0, offset, 0.0, offset])",
        "moved = low.xyxy - np.array([0.0, offset + 1, 0.0, offset + 1])",
    ),
    Mutation(
        "split-by-top-edge",
        "fusion: a stacked box belongs to the half its top edge (not its centre) lies in",
        "mcaptools/fuse.py",
        "top = centre_y < offset",
        "top = boxes.xyxy[:, 1] < offset",
    ),
    Mutation(
        "farthest-wins",
        "depth: the farthest point wins a pixel instead of the nearest",
        "mcaptools/depth.py",
        """    image[flat_index] = np.inf
    np.minimum.at(image, flat_index, value.astype(np.float32, copy=False))""",
        """    image[flat_index] = -np.inf
    np.maximum.at(image, flat_index, value.astype(np.float32, copy=False))""",
    ),
    Mutation(
        "projection-truncates",
        "depth: a point's column is truncated instead of rounded to the nearest pixel",
        "mcaptools/depth.py",
        "col = np.floor((q @ M[0, :3] + M[0, 3]) / w + 0.5)",
        "col = np.floor((q @ M[0, :3] + M[0, 3]) / w)",
    ),
    Mutation(
        "copy-publish-time",
        "copy: a copied message's publish time becomes its log time",
        "mcaptools/io/write.py",
        "_INPUT, channel_id, item.log_time_ns, item.publish_time_ns, item.sequence, item.data",
        "_INPUT, channel_id, item.log_time_ns, item.log_time_ns, item.sequence, item.data",
    ),
    Mutation(
        "copy-sequence",
        "copy: a copied message loses its sequence number",
        "mcaptools/io/write.py",
        "_INPUT, channel_id, item.log_time_ns, item.publish_time_ns, item.sequence, item.data",
        "_INPUT, channel_id, item.log_time_ns, item.publish_time_ns, 0, item.data",
    ),
    Mutation(
        "copy-no-metadata",
        "copy: the input's metadata records are not copied",
        "mcaptools/io/write.py",
        "            self._worker.submit(0, self._writer.add_metadata, item.name, item.metadata)",
        "            pass",
    ),
    Mutation(
        "copy-no-attachments",
        "copy: the input's attachments are not copied",
        "mcaptools/io/write.py",
        "        elif isinstance(item, RawAttachment):\n",
        "        elif isinstance(item, RawAttachment) and False:\n",
    ),
    Mutation(
        "max-skew-option-ignored",
        "options: ped-annotate --max-skew-ms is accepted but its default (50 ms) is used",
        "mcaptools/cli/options.py",
        "sync=SyncConfig(max_skew_ns=round(max_skew_ms * NS_PER_MS)),",
        "sync=SyncConfig(max_skew_ns=round(50.0 * NS_PER_MS)),",
    ),
    Mutation(
        "max-range-option-ignored",
        "options: ped-annotate --max-range is accepted but its default (80 m) is used",
        "mcaptools/cli/options.py",
        "depth_max_range_m=max_range,",
        "depth_max_range_m=80.0,",
    ),
    Mutation(
        "track-lag-option-ignored",
        "options: ped-annotate --track-lag is accepted but its default (2 frames) is used",
        "mcaptools/cli/options.py",
        "track_lag=track_lag,",
        "track_lag=2,",
    ),
    Mutation(
        "skew-ms-as-us",
        "options: --max-skew-ms is converted to ns with x1e3 instead of x1e6",
        "mcaptools/cli/options.py",
        "sync=SyncConfig(max_skew_ns=round(max_skew_ms * NS_PER_MS)),",
        "sync=SyncConfig(max_skew_ns=round(max_skew_ms * 1_000)),",
    ),
    Mutation(
        "tf-chain-order-swapped",
        "transforms: the links of a chain (lidar -> mount -> base_link) compose parent first",
        "mcaptools/io/sync.py",
        "            m = edge.matrix() @ m",
        "            m = m @ edge.matrix()",
    ),
    Mutation(
        "tf-lookup-order-swapped",
        "transforms: source -> common and common -> target compose in the wrong order",
        "mcaptools/io/sync.py",
        "return np.linalg.inv(target_to_common) @ source_to_common",
        "return source_to_common @ np.linalg.inv(target_to_common)",
    ),
    Mutation(
        "focal-fy-is-fx",
        "focal lengths: fy is read from P[0, 0] (fx) where metres per pixel are computed",
        "mcaptools/depth.py",
        "return float(P[0, 0]), float(P[1, 1])",
        "return float(P[0, 0]), float(P[0, 0])",
    ),
    Mutation(
        "box-height-by-fx",
        "fusion: a camera box's height at the LiDAR's range is measured with fx",
        "mcaptools/fuse.py",
        "xyxy[i, 1] = max(y0, y1 - config.max_height_m * fy / range_m)",
        "xyxy[i, 1] = max(y0, y1 - config.max_height_m * fx / range_m)",
    ),
    Mutation(
        "box-width-by-fy",
        "fusion: a camera box's width at the LiDAR's range is measured with fy",
        "mcaptools/fuse.py",
        "keep[i] = x1 - x0 <= config.max_width_m * fx / range_m",
        "keep[i] = x1 - x0 <= config.max_width_m * fy / range_m",
    ),
    Mutation(
        "pipeline-focal-swapped",
        "fusion: the pipeline hands lidar_sized (fy, fx) instead of (fx, fy)",
        "mcaptools/pipeline.py",
        "focal_px = depth.focal_lengths(view.calibration) if view is not None else None",
        "focal_px = depth.focal_lengths(view.calibration)[::-1] if view is not None else None",
    ),
    Mutation(
        "lidar-only-height-by-fx",
        "LiDAR-only tracks: a box's height in metres is its rows times its range over fx",
        "mcaptools/track/camera.py",
        "    _, fy = focal_lengths(calib)\n",
        "    fy, _ = focal_lengths(calib)\n",
    ),
    Mutation(
        "widen-by-fy",
        "guided: a proposal is widened to min_width_m by fy instead of fx",
        "mcaptools/detect/guided.py",
        "    fx, _ = focal_lengths(calib)\n",
        "    _, fx = focal_lengths(calib)\n",
    ),
    Mutation(
        "info-fx-fy-swapped",
        "info: a calibration's fx and fy are printed swapped",
        "mcaptools/info.py",
        "fx, fy, cx, cy = calib.K[0, 0], calib.K[1, 1], calib.K[0, 2], calib.K[1, 2]",
        "fx, fy, cx, cy = calib.K[1, 1], calib.K[0, 0], calib.K[0, 2], calib.K[1, 2]",
    ),
    Mutation(
        "cluster-points-gate-strict",
        "geometric: a cluster needs more than min_points points (not at least)",
        "mcaptools/detect/geometric.py",
        "    if len(members) < cfg.min_points:\n",
        "    if len(members) <= cfg.min_points:\n",
    ),
    Mutation(
        "candidate-points-gate-strict",
        "geometric: a component needs more than min_points points to be a candidate",
        "mcaptools/detect/geometric.py",
        "& (n >= cfg.min_points)",
        "& (n > cfg.min_points)",
    ),
    Mutation(
        "image-points-gate-strict",
        "geometric: a cluster needs more than min_points_in_image points in the image",
        "mcaptools/detect/geometric.py",
        "if np.count_nonzero(body) < cfg.min_points_in_image:",
        "if np.count_nonzero(body) <= cfg.min_points_in_image:",
    ),
    Mutation(
        "kalman-q-cross-term",
        "Kalman: the process noise's position-rate term is q dt^2 instead of q dt^2 / 2",
        "mcaptools/track/kalman.py",
        "out[idx, idx + BOX_DIM] = out[idx + BOX_DIM, idx] = q * dt_s**2 / 2",
        "out[idx, idx + BOX_DIM] = out[idx + BOX_DIM, idx] = q * dt_s**2",
    ),
    Mutation(
        "range-rows-cols-swapped",
        "range image: --range-rows sets the columns and --range-cols the rows",
        "mcaptools/pipeline.py",
        "rows=self.config.range_rows or fitted.rows,\n"
        "            cols=self.config.range_cols or fitted.cols,",
        "rows=self.config.range_cols or fitted.rows,\n"
        "            cols=self.config.range_rows or fitted.cols,",
    ),
    Mutation(
        "info-max-skew-ignored",
        "options: mcaptools info --max-skew-ms is accepted but 50 ms is used",
        "mcaptools/cli/tools.py",
        "SyncConfig(max_skew_ns=round(max_skew_ms * NS_PER_MS))",
        "SyncConfig(max_skew_ns=round(50.0 * NS_PER_MS))",
    ),
    Mutation(
        "simulate-hfov-ignored",
        "options: mcaptools simulate --hfov-deg is accepted but 81.4 is used",
        "mcaptools/cli/tools.py",
        "hfov_deg=hfov_deg,",
        "hfov_deg=81.4,",
    ),
    Mutation(
        "simulate-width-height-swapped",
        "options: mcaptools simulate --width sets the height and --height the width",
        "mcaptools/cli/tools.py",
        "            width=width,\n            height=height,",
        "            width=height,\n            height=width,",
    ),
    Mutation(
        "eval-truth-topic-ignored",
        "options: mcaptools eval --truth-topic is accepted but the default is used",
        "mcaptools/cli/tools.py",
        "truth_suffix=truth_topic,",
        'truth_suffix="/pedestrians/truth",',
    ),
    Mutation(
        "eval-aspect-ratio-ignored",
        "options: mcaptools eval --aspect-ratio is accepted but 0.41 is used",
        "mcaptools/cli/tools.py",
        "aspect_ratio=aspect_ratio or None",
        "aspect_ratio=0.41",
    ),
    Mutation(
        "export-camera-ignored",
        "options: mcaptools export --camera is accepted but every camera is exported",
        "mcaptools/cli/tools.py",
        "export_log(input_path, fmt.value, channel.value, cameras, output)",
        "export_log(input_path, fmt.value, channel.value, (), output)",
    ),
    Mutation(
        "export-rerun-camera-ignored",
        "options: mcaptools export --format rerun --camera exports every camera",
        "mcaptools/cli/tools.py",
        "export_rerun(input_path, output, cameras)",
        "export_rerun(input_path, output, ())",
    ),
    Mutation(
        "detect-min-score-ignored",
        "options: mcaptools detect --min-score is accepted but 0.3 is used",
        "mcaptools/cli/tools.py",
        "    config = DetectorConfig(\n        min_score=min_score,\n",
        "    config = DetectorConfig(\n        min_score=0.3,\n",
    ),
    Mutation(
        "detect-score-calibration-ignored",
        "options: mcaptools detect --score-calibration is accepted but auto is used",
        "mcaptools/cli/tools.py",
        "        calibration=score_calibration,\n",
        '        calibration="auto",\n',
    ),
    Mutation(
        "calibrate-min-score-ignored",
        "options: mcaptools calibrate --min-score is accepted but 0.3 is used",
        "mcaptools/cli/tools.py",
        "        detector_config=DetectorConfig(\n            min_score=min_score,\n",
        "        detector_config=DetectorConfig(\n            min_score=0.3,\n",
    ),
    Mutation(
        "calibrate-tile-ignored",
        "options: mcaptools calibrate --tile is accepted but auto is used",
        "mcaptools/cli/tools.py",
        "fusion=FusionConfig(tile=tile_config(tile)),",
        'fusion=FusionConfig(tile=tile_config("auto")),',
    ),
    Mutation(
        "marker-lifetime-in-ms",
        "ROS 2 scene: a marker's lifetime is split into sec/nanosec by 1e6 instead of 1e9",
        "mcaptools/io/encode/ros2.py",
        "sec, nanosec = divmod(lifetime_ns, NS_PER_S)",
        "sec, nanosec = divmod(lifetime_ns, 1_000_000)",
    ),
    Mutation(
        "steady-step-in-radians",
        "range image: the 2 degree step of a sweep is compared as 2 radians",
        "mcaptools/depth.py",
        "steps < math.radians(STEADY_STEP_DEG)",
        "steps < STEADY_STEP_DEG",
    ),
    Mutation(
        "depth-one-cm-farther",
        "depth: every point of the camera depth image 1 cm farther",
        "mcaptools/depth.py",
        "        depth=w[inside].astype(np.float32),",
        "        depth=(w[inside] + 0.01).astype(np.float32),",
    ),
    Mutation(
        "range-image-column-off-by-one",
        "depth: every point of the range image one column to the right",
        "mcaptools/depth.py",
        "col = ((start - theta) * (cfg.cols / _TWO_PI)).astype(np.int64) % cfg.cols",
        "col = ((start - theta) * (cfg.cols / _TWO_PI)).astype(np.int64) % cfg.cols + 1",
    ),
    Mutation(
        "grey-level-truncates",
        "depth: a colour depth pixel's grey level is truncated instead of rounded",
        "mcaptools/depth.py",
        "np.clip(np.rint(clamped * (255.0 / max_range_m)), 1, 255)",
        "np.clip(np.floor(clamped * (255.0 / max_range_m)), 1, 255)",
    ),
    Mutation(
        "eval-iou-ignored",
        "mcaptools eval: --iou accepted, matching stays at 0.5",
        "mcaptools/cli/tools.py",
        "        iou_threshold=iou,\n",
        "        iou_threshold=0.5,\n",
    ),
    Mutation(
        "cross-camera-ids-off",
        "identity: each camera writes its own tracker's ids (one pedestrian, two ids)",
        "mcaptools/track/identity.py",
        "        self.shared = len(cameras) > 1\n",
        "        self.shared = False\n",
    ),
]


def _dirty(path: Path) -> bool:
    status = subprocess.run(
        ["git", "status", "--porcelain", "--", str(path)],
        cwd=REPO,
        capture_output=True,
        text=True,
        check=True,
    )
    return bool(status.stdout.strip())


FAILED_LINE = re.compile(r"^(?:FAILED|ERROR) (tests/[^:\s]+)(::\S+)?", re.MULTILINE)


def run_mutation(m: Mutation, pytest_args: str) -> tuple[list[str], float]:
    """The failing test ids under mutation `m`, and the seconds the run took."""
    path = REPO / m.path
    original = path.read_text()
    if original.count(m.old) != 1:
        raise SystemExit(f"{m.name}: the code to mutate is not found exactly once in {m.path}")
    started = time.perf_counter()
    try:
        path.write_text(original.replace(m.old, m.new))
        result = subprocess.run(
            [sys.executable, "-m", "pytest", "-rfE", *shlex.split(pytest_args)],
            cwd=REPO,
            capture_output=True,
            text=True,
        )
    finally:
        path.write_text(original)
    failed = sorted({f"{f}{t}" for f, t in FAILED_LINE.findall(result.stdout)})
    if result.returncode not in (0, 1):  # 1: tests failed; else the run itself broke
        failed.append(f"(pytest exited {result.returncode})")
    return failed, time.perf_counter() - started


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="*", help="names of the mutations to run")
    parser.add_argument("--pytest-args", default=DEFAULT_PYTEST_ARGS)
    args = parser.parse_args()
    # SIGTERM as an exception too, so that the mutated file is put back (`finally`)
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(f"stopped by signal {signum}"))
    chosen = [m for m in MUTATIONS if not args.only or m.name in args.only]
    dirty = sorted({m.path for m in chosen if _dirty(REPO / m.path)})
    if dirty:
        raise SystemExit(f"uncommitted changes in {', '.join(dirty)}: commit or stash them first")
    print("| mutation | what it breaks | tests failing | pipeline-level | s |")
    print("|---|---|---|---|---:|")
    holes = 0
    for m in chosen:
        failed, seconds = run_mutation(m, args.pytest_args)
        files = sorted({f.split("::")[0] for f in failed})
        pipeline = [f for f in failed if f.split("::")[0] in PIPELINE_TESTS]
        holes += not failed
        named = "; ".join(f.removeprefix("tests/") for f in failed[:4])
        more = f" (+{len(failed) - 4} more)" if len(failed) > 4 else ""
        print(
            f"| {m.name} | {m.what} | {len(failed)} in {len(files)} files: {named}{more} | "
            f"{len(pipeline)} | {seconds:.0f} |",
            flush=True,
        )
    return 1 if holes else 0


if __name__ == "__main__":
    sys.exit(main())
