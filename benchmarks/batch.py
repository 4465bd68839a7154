"""Logs per minute of `mcaptools batch`: 1, 2 and all local workers, and Ray, side by side.

    python benchmarks/batch.py [--logs 8] [--detector ssdlite|none] [--no-ray]

The logs are copies of the committed sample logs (sample_logs/day_foxglove.mcap and
night_ros2.mcap, 16 frames of 1242x375 JPEG + a 32-beam LiDAR each), alternating, so every
run does the same work. Each configuration writes into a fresh output folder (nothing is
skipped) through `mcaptools.batch.run_batch`, the code behind `mcaptools batch`:
  - local workers 1, 2 and all (the cores this process may use);
  - Ray on this machine (a private instance with all cores, started once; its start-up is
    timed separately and left out of the rate, as a cluster is started once for many batches).
Prints a Markdown table (wall s, logs/min, frames/s, speed-up over 1 worker) for BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import functools
import os
import platform
import resource
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from mcaptools.batch import BatchReport, default_workers, plan_jobs, run_batch  # noqa: E402
from mcaptools.pipeline import PipelineConfig  # noqa: E402

SAMPLES = (REPO / "sample_logs" / "day_foxglove.mcap", REPO / "sample_logs" / "night_ros2.mcap")


def make_logs(folder: Path, count: int) -> list[Path]:
    folder.mkdir(parents=True)
    logs = []
    for i in range(count):
        path = folder / f"drive_{i:03d}.mcap"
        shutil.copyfile(SAMPLES[i % len(SAMPLES)], path)
        logs.append(path)
    return logs


@dataclass(frozen=True)
class Row:
    name: str
    wall: float
    logs: int
    frames: int
    cpu: float | None
    """CPU seconds of this process and its worker processes (None: Ray's are not ours)."""


def _cpu_s() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)  # joined workers
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def timed(name: str, run: Callable[[], BatchReport], ours: bool = True) -> Row:
    start, cpu = time.perf_counter(), _cpu_s()
    report = run()
    wall = time.perf_counter() - start
    cpu = _cpu_s() - cpu
    statuses = {r.status for r in report.results}
    if statuses != {"done"}:
        raise SystemExit(f"{name}: not every log was done: {[r.message for r in report.results]}")
    return Row(name, wall, len(report.results), report.frames, cpu if ours else None)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--logs", type=int, default=8, help="logs in the batch (default 8)")
    parser.add_argument("--detector", default="ssdlite", help="ssdlite (default) or none")
    parser.add_argument("--no-ray", action="store_true", help="leave Ray out")
    args = parser.parse_args()

    config = PipelineConfig(detector=args.detector)
    cores = len(os.sched_getaffinity(0))
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        logs = make_logs(root / "in", args.logs)
        rows = []
        for workers in sorted({1, 2, cores}):
            out = root / f"local{workers}"
            jobs = plan_jobs(logs, out)
            rows.append(
                timed(
                    f"local, {workers} worker{'s' if workers > 1 else ''}",
                    functools.partial(run_batch, jobs, config, workers=workers),
                )
            )
        ray_start = None
        if not args.no_ray:
            import ray

            start = time.perf_counter()
            ray.init(num_cpus=cores, include_dashboard=False, log_to_driver=False)
            ray_start = time.perf_counter() - start
            jobs = plan_jobs(logs, root / "ray")
            rows.append(
                timed(
                    f"Ray (local, {cores} CPUs)",
                    functools.partial(run_batch, jobs, config, ray_address="auto"),
                    ours=False,
                )
            )
            ray.shutdown()

    base = rows[0].wall
    frames_per_log = rows[0].frames // max(rows[0].logs, 1)
    print(
        f"machine: {platform.processor() or platform.machine()}, {cores} cores, "
        f"Python {platform.python_version()}; {args.logs} logs x {frames_per_log} frames, "
        f"--detector {args.detector}; default --workers here: "
        f"{default_workers(config, args.logs)}; date {time.strftime('%Y-%m-%d')}"
    )
    print()
    print("| run | wall s | logs/min | frames/s | speed-up vs 1 worker | CPU s | cores busy |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for row in rows:
        cpu = f"{row.cpu:.1f} | {row.cpu / row.wall:.2f}" if row.cpu is not None else "- | -"
        print(
            f"| {row.name} | {row.wall:.1f} | {60 * row.logs / row.wall:.1f} "
            f"| {row.frames / row.wall:.1f} | {base / row.wall:.2f}x | {cpu} |"
        )
    if ray_start is not None:
        print(f"\nRay start-up (ray.init of a local instance), not in the rows: {ray_start:.1f} s")


if __name__ == "__main__":
    main()
