"""Throughput and memory of ped-annotate: the whole pipeline per engine, and depth-only I/O
against a bare MCAP copy loop.

    python benchmarks/throughput.py [--kitti DIR] [--repeat 3] [--long 10] [--what all|pipeline|io]

Pipeline (`--what pipeline`): the KITTI raw drive played 4 times (80 frames, 1242x375 PNG +
HDL-64E) through the default pipeline (`--depth-detector auto` = guided, Kalman fusion) and
camera-only (`--fusion rgb`), on each engine (torch, onnxruntime, onnxruntime-int8), each run
in a fresh process, start-up excluded (imports, detector load and one warm-up call happen
before the clock starts);
then the default on onnxruntime again beside one busy CPU-bound process (a Python loop), as a
laptop user running anything else has it. Runs alternate; figures are medians.

Converts the KITTI raw drive in ../shared/data (20 frames, 1242x375 PNG + HDL-64E scans) to
MCAP, then runs, side by side in one run, each in a fresh process (peak RSS = that process's VmHWM):
  - copy: the bare read-and-rewrite loop with the mcap library (read every message in log-time
    order, write it to a 1 MiB zstd chunked file), the floor any faithful copy pays;
  - ped-annotate: the whole pipeline (copy + decode + sync + range image + projection + jet);
and the same on a log N times longer (the drive repeated with shifted times) for peak memory.
Prints a Markdown table (frames/s, MB/s, ratio, peak RSS) to paste into BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from statistics import median

from realdata import DATA

REPO = Path(__file__).resolve().parents[1]
KITTI_RAW = DATA / "kitti-raw-2011_09_26"

COPY_LOOP = r"""
import json, sys, time
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
src, dst = sys.argv[1], sys.argv[2]
start = time.perf_counter()
with open(src, "rb") as f, open(dst, "wb") as out:
    reader = make_reader(f)
    summary = reader.get_summary()
    w = Writer(out, chunk_size=1 << 20, compression=CompressionType.ZSTD)
    w.start(profile=reader.get_header().profile, library="bare-copy")
    schemas = {s.id: w.register_schema(s.name, s.encoding, s.data)
               for s in summary.schemas.values()}
    channels = {c.id: w.register_channel(c.topic, c.message_encoding,
                                         schemas.get(c.schema_id, 0), c.metadata)
                for c in summary.channels.values()}
    for _, channel, m in reader.iter_messages(log_time_order=True):
        w.add_message(channels[channel.id], m.log_time, m.data, m.publish_time, m.sequence)
    w.finish()
seconds = time.perf_counter() - start
# VmHWM: this process's own peak (ru_maxrss would include the parent's before exec)
rss = next(int(line.split()[1]) * 1024 for line in open("/proc/self/status")
           if line.startswith("VmHWM:"))
print(json.dumps({"seconds": seconds, "cpu": time.process_time(), "peak_rss": rss}))
"""

ANNOTATE = r"""
import json, sys, time
from pathlib import Path
from mcaptools.pipeline import PipelineConfig, annotate_log
start = time.perf_counter()
report = annotate_log(Path(sys.argv[1]), Path(sys.argv[2]), PipelineConfig(detector="none"))
seconds = time.perf_counter() - start
# VmHWM: this process's own peak (ru_maxrss would include the parent's before exec)
rss = next(int(line.split()[1]) * 1024 for line in open("/proc/self/status")
           if line.startswith("VmHWM:"))
print(json.dumps({"seconds": seconds, "cpu": time.process_time(), "peak_rss": rss,
                  "frames": report.frames,
                  "stages": report.stage_s}))
"""


PIPELINE = r"""
import json, sys, time
from pathlib import Path
import numpy as np
from mcaptools.detect import DetectorConfig
from mcaptools.detect.loader import load_detector
from mcaptools.fuse import FusionConfig
from mcaptools.pipeline import PipelineConfig, annotate_log
src, dst, engine, fusion = sys.argv[1:5]
config = PipelineConfig(detector_config=DetectorConfig(engine=engine),
                        fusion=FusionConfig(fusion=fusion))
detector = load_detector(config.detector, config.detector_config)
detector.detect([np.zeros((375, 375, 3), np.uint8)] * 6)  # warm-up, outside the clock
start, cpu = time.perf_counter(), time.process_time()
report = annotate_log(Path(src), Path(dst), config, detector=detector)
seconds = time.perf_counter() - start
rss = next(int(line.split()[1]) * 1024 for line in open("/proc/self/status")
           if line.startswith("VmHWM:"))
print(json.dumps({"seconds": seconds, "cpu": time.process_time() - cpu, "peak_rss": rss,
                  "frames": report.frames, "stages": report.stage_s,
                  "torch": "torch" in sys.modules}))
"""
BUSY = "while True: pass"
"""One CPU-bound process beside the pipeline."""
PIPELINE_RUNS = (
    ("default (guided, kalman)", "torch", "kalman", False),
    ("default (guided, kalman)", "onnxruntime", "kalman", False),
    ("default (guided, kalman)", "onnxruntime-int8", "kalman", False),
    ("camera-only (--fusion rgb)", "torch", "rgb", False),
    ("camera-only (--fusion rgb)", "onnxruntime", "rgb", False),
    ("camera-only (--fusion rgb)", "onnxruntime-int8", "rgb", False),
    ("default (guided, kalman)", "torch", "kalman", True),
    ("default (guided, kalman)", "onnxruntime", "kalman", True),
)


def run(code: str, src: Path, dst: Path, *args: str) -> dict[str, float]:
    out = subprocess.run(
        [sys.executable, "-c", code, str(src), str(dst), *args],
        check=True,
        capture_output=True,
        text=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])  # type: ignore[no-any-return]


def beside_busy(code: str, src: Path, dst: Path, *args: str) -> dict[str, float]:
    """`run` while one busy process spins beside it."""
    busy = subprocess.Popen([sys.executable, "-c", BUSY])
    try:
        time.sleep(0.5)
        return run(code, src, dst, *args)
    finally:
        busy.kill()
        busy.wait()


def measure_pipeline(src: Path, work: Path, repeat: int) -> None:
    """The pipeline table: frames/s per engine, alone and beside a busy process."""
    results: dict[int, list[dict[str, float]]] = {i: [] for i in range(len(PIPELINE_RUNS))}
    for _ in range(repeat):  # alternating, so drift on a shared VM hits every row alike
        for i, (_, engine, fusion, busy) in enumerate(PIPELINE_RUNS):
            measure_one = beside_busy if busy else run
            results[i].append(measure_one(PIPELINE, src, work / "p.mcap", engine, fusion))
    print(
        "\n| run | engine | beside a busy process | frames | frames/s (median) | runs | "
        "CPU s | peak RSS MB | torch imported |"
    )
    print("|---|---|---|---:|---:|---|---:|---:|---|")
    for i, (label, engine, _, busy) in enumerate(PIPELINE_RUNS):
        runs = results[i]
        frames = int(runs[0]["frames"])
        fps = [frames / r["seconds"] for r in runs]
        print(
            f"| {label} | {engine} | {'yes' if busy else 'no'} | {frames} | {median(fps):.2f} | "
            f"{', '.join(f'{f:.2f}' for f in fps)} | {median(r['cpu'] for r in runs):.1f} | "
            f"{max(r['peak_rss'] for r in runs) / 1e6:.0f} | {bool(runs[0]['torch'])} |"
        )
    stages = results[1][0]["stages"]  # the default on onnxruntime
    print(f"\nstages of the default on onnxruntime (seconds, first run): {json.dumps(stages)}")


def repeat_log(src: Path, dst: Path, times: int) -> None:
    """`src` played `times` times in a row (times shifted by the log's length)."""
    from logcopy import copying_writer
    from mcap.reader import make_reader

    with src.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        span = summary.statistics.message_end_time - summary.statistics.message_start_time
        period = span + 100_000_000
        with dst.open("wb") as out:
            w, channels = copying_writer(reader, out, "repeat")
            for k in range(times):
                for schema, channel, m in reader.iter_messages():
                    static = channel.topic == "/tf_static"
                    if static and k > 0:
                        continue
                    shift = 0 if static else k * period
                    data = shift_stamp(m.data, schema.name if schema else "", shift)
                    w.add_message(
                        channels[channel.id],
                        m.log_time + shift,
                        data,
                        m.publish_time + shift,
                        m.sequence,
                    )
            w.finish()


def shift_stamp(data: bytes, schema_name: str, shift_ns: int) -> bytes:
    """The message with its header stamp moved by `shift_ns` (Foxglove sensor messages)."""
    from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

    classes = {
        "foxglove.RawImage": RawImage,
        "foxglove.CompressedImage": CompressedImage,
        "foxglove.PointCloud": PointCloud,
        "foxglove.CameraCalibration": CameraCalibration,
    }
    cls = classes.get(schema_name)
    if shift_ns == 0 or cls is None:
        return data
    msg = cls.FromString(data)
    msg.timestamp.FromNanoseconds(msg.timestamp.ToNanoseconds() + shift_ns)
    return msg.SerializeToString()  # type: ignore[no-any-return]


def measure(label: str, src: Path, work: Path, repeat: int) -> list[dict[str, object]]:
    frames = None
    rows: list[dict[str, object]] = []
    for name, code in (("bare mcap copy loop", COPY_LOOP), ("ped-annotate (depth only)", ANNOTATE)):
        results = [run(code, src, work / f"{name[:4]}.mcap") for _ in range(repeat)]
        seconds = median(r["seconds"] for r in results)
        peak = max(r["peak_rss"] for r in results)
        if "frames" in results[0]:
            frames = results[0]["frames"]
        rows.append(
            {
                "log": label,
                "what": name,
                "seconds": seconds,
                "cpu": median(r["cpu"] for r in results),
                "peak_rss": peak,
                "stages": results[0].get("stages"),
            }
        )
    for r in rows:
        r["frames"] = frames
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kitti", type=Path, default=KITTI_RAW)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--long", type=int, default=10)
    parser.add_argument("--what", choices=("all", "pipeline", "io"), default="all")
    args = parser.parse_args()
    if not args.kitti.exists():
        sys.exit(f"KITTI raw data not found at {args.kitti}")
    from mcaptools.convert.kitti import convert_kitti

    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        one = work / "kitti_raw.mcap"
        t0 = time.perf_counter()
        convert_kitti(args.kitti, one, "foxglove")
        print(
            f"converted {args.kitti} in {time.perf_counter() - t0:.1f} s: "
            f"{one.stat().st_size / 1e6:.1f} MB",
            file=sys.stderr,
        )
        from machine import machine_line

        print("\n" + machine_line())
        if args.what in ("all", "pipeline"):
            four = work / "kitti_raw_x4.mcap"
            repeat_log(one, four, 4)
            measure_pipeline(four, work, args.repeat)
        if args.what == "pipeline":
            return
        longer = work / f"kitti_raw_x{args.long}.mcap"
        repeat_log(one, longer, args.long)
        rows = measure("KITTI raw 1x", one, work, args.repeat)
        rows += measure(f"KITTI raw {args.long}x", longer, work, 1)
        sizes = {
            "KITTI raw 1x": one.stat().st_size,
            f"KITTI raw {args.long}x": longer.stat().st_size,
        }

    print(
        "\n| log | run | frames | seconds | frames/s | MB/s (input) | x bare copy | CPU s "
        "(incl. imports) | peak RSS MB |"
    )
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|")
    for log in dict.fromkeys(r["log"] for r in rows):
        pair = [r for r in rows if r["log"] == log]
        base = float(pair[0]["seconds"])  # type: ignore[arg-type]
        for r in pair:
            s = float(r["seconds"])  # type: ignore[arg-type]
            frames = int(r["frames"] or 0)  # type: ignore[call-overload]
            print(
                f"| {log} | {r['what']} | {frames} | {s:.2f} | {frames / s:.1f} | "
                f"{sizes[str(log)] / 1e6 / s:.1f} | {s / base:.2f} | "
                f"{float(r['cpu']):.2f} | {float(r['peak_rss']) / 1e6:.0f} |"  # type: ignore[arg-type]
            )  # type: ignore[arg-type]
    stages = rows[1]["stages"]
    print(f"\nped-annotate stages on the 1x log (seconds): {json.dumps(stages)}")


if __name__ == "__main__":
    main()
