"""Peak memory of ped-annotate on a log and on one 10 times longer: independent of length?

    python benchmarks/memory.py [--frames 60] [--long 10] [--shuffle-s 1.5] [--work DIR]

Makes the logs with `mcaptools simulate` (same seed, --frames N and --frames 10N: the same
street driven 10 times as long, not a repetition), plus an out-of-order copy of each: the
same records with their order in the file shuffled within consecutive blocks of --shuffle-s
seconds of log time (log times unchanged): the reorder window (2 s) then holds up to that much
of the log, where an ordered indexed log is released chunk by chunk. Blocks longer than the
window leave some frames out of order, unpaired with their scan (fewer depth frames). Then
runs `ped-annotate -q` on each, with --detector none (depth only) and with the default
detector (the bundled SSDLite), each run in a fresh process that reports its own peak RSS
(VmHWM). Prints a Markdown table, 1x and 10x side by side, with the ratio (target: 10x within
20% of 1x).
"""

from __future__ import annotations

import argparse
import json
import platform
import random
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

TARGET_RATIO = 1.2
SEED = 0
SHUFFLE_SEED = 1

RUN = r"""
import json, sys, time
from mcaptools.cli import ped_annotate_main
sys.argv = ["ped-annotate", *sys.argv[1:]]
start = time.perf_counter()
code = 0
try:
    ped_annotate_main()
except SystemExit as exit:
    code = exit.code if isinstance(exit.code, int) else 1
seconds = time.perf_counter() - start
# VmHWM: this process's own peak (ru_maxrss of a child can include its parent's before exec)
rss = next(int(line.split()[1]) * 1024 for line in open("/proc/self/status")
           if line.startswith("VmHWM:"))
print(json.dumps({"seconds": seconds, "peak_rss": rss, "exit": code}))
"""


@dataclass(frozen=True)
class Result:
    seconds: float
    peak_rss: int
    exit: int
    frames: int
    """Camera frames paired with a scan (a depth image written)."""
    images: int
    """Camera frames (images copied)."""


def simulate(path: Path, frames: int) -> None:
    if path.exists():
        return
    start = time.perf_counter()
    subprocess.run(
        [
            sys.executable,
            "-c",
            "from mcaptools.cli import mcaptools_main; mcaptools_main()",
            "simulate",
            str(path),
            "--frames",
            str(frames),
            "--seed",
            str(SEED),
        ],
        check=True,
        capture_output=True,
    )
    print(f"simulated {path.name} in {time.perf_counter() - start:.0f} s", file=sys.stderr)


def shuffle_log(src: Path, dst: Path, block_s: float) -> None:
    """`src` with its messages' file order shuffled within blocks of `block_s` of log time."""
    from logcopy import copying_writer
    from mcap.reader import make_reader

    if dst.exists():
        return
    block_ns = int(block_s * 1e9)
    rng = random.Random(SHUFFLE_SEED)
    with src.open("rb") as f:
        reader = make_reader(f)
        messages = [(channel.id, m) for _, channel, m in reader.iter_messages()]
        with dst.open("wb") as out:
            w, channels = copying_writer(reader, out, "shuffled")
            start = messages[0][1].log_time if messages else 0
            blocks: dict[int, list[int]] = {}
            for i, (_, m) in enumerate(messages):
                blocks.setdefault((m.log_time - start) // block_ns, []).append(i)
            for block in sorted(blocks):
                order = blocks[block]
                rng.shuffle(order)
                for i in order:
                    cid, m = messages[i]
                    w.add_message(channels[cid], m.log_time, m.data, m.publish_time, m.sequence)
            w.finish()  # type: ignore[no-untyped-call]


def annotate(src: Path, dst: Path, detector: str) -> Result:
    out = subprocess.run(
        [sys.executable, "-c", RUN, str(src), str(dst), "-q", "--detector", detector],
        check=True,
        capture_output=True,
        text=True,
    )
    got = json.loads(out.stdout.strip().splitlines()[-1])
    return Result(
        got["seconds"], got["peak_rss"], got["exit"], count(dst, "/depth"), count(dst, "/image")
    )


def count(path: Path, suffix: str) -> int:
    """Messages on the topics of OUT ending with `suffix`, 0 without OUT."""
    from mcap.reader import make_reader

    if not path.exists():
        return 0
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    if summary is None or summary.statistics is None:
        return 0
    counts = summary.statistics.channel_message_counts
    return sum(
        counts.get(cid, 0) for cid, c in summary.channels.items() if c.topic.endswith(suffix)
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=60, help="frames of the 1x log")
    parser.add_argument("--long", type=int, default=10, help="how many times longer")
    parser.add_argument("--shuffle-s", type=float, default=1.5, help="shuffle block (s)")
    parser.add_argument(
        "--detectors", default="none,ssdlite", help="comma-separated --detector values"
    )
    parser.add_argument("--work", type=Path, help="keep the logs here (reused when present)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = args.work or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        sizes = {"1x": args.frames, f"{args.long}x": args.frames * args.long}
        logs: dict[tuple[str, str], Path] = {}
        for name, frames in sizes.items():
            ordered = work / f"sim_{frames}.mcap"
            simulate(ordered, frames)
            shuffled = work / f"sim_{frames}_shuffled_{args.shuffle_s:g}s.mcap"
            shuffle_log(ordered, shuffled, args.shuffle_s)
            logs[("in order", name)] = ordered
            logs[(f"shuffled in {args.shuffle_s:g} s blocks", name)] = shuffled
        results: dict[tuple[str, str, str], Result] = {}
        for detector in args.detectors.split(","):
            for (order, name), path in logs.items():
                r = annotate(path, work / "out.mcap", detector)
                (work / "out.mcap").unlink(missing_ok=True)
                results[(detector, order, name)] = r
                print(
                    f"{detector} {order} {name}: {r.frames}/{r.images} frames paired, "
                    f"{r.seconds:.1f} s, "
                    f"{r.peak_rss / 1e6:.0f} MB, exit {r.exit}",
                    file=sys.stderr,
                )
        in_mb = {name: logs[("in order", name)].stat().st_size / 1e6 for name in sizes}
    report(results, sizes, in_mb, args.long)


def report(
    results: dict[tuple[str, str, str], Result],
    sizes: dict[str, int],
    in_mb: dict[str, float],
    long: int,
) -> None:
    one, many = list(sizes)
    print(
        f"\nMachine: {platform.machine()}, {platform.processor() or '?'}, "
        f"Python {platform.python_version()}, {time.strftime('%Y-%m-%d')}; logs: mcaptools "
        f"simulate --seed {SEED} --frames {sizes[one]} ({in_mb[one]:.0f} MB) and --frames "
        f"{sizes[many]} ({in_mb[many]:.0f} MB)\n"
    )
    print(
        f"| detector | input order | frames paired {one} / {many} | seconds {one} / {many} | "
        f"peak RSS MB {one} | peak RSS MB {many} | {many} / {one} | exit |"
    )
    print("|---|---|---:|---:|---:|---:|---:|---|")
    worst = 0.0
    for detector, order in dict.fromkeys((d, o) for d, o, _ in results):
        a, b = results[(detector, order, one)], results[(detector, order, many)]
        ratio = b.peak_rss / a.peak_rss
        worst = max(worst, ratio)
        print(
            f"| {detector} | {order} | {a.frames}/{a.images} / {b.frames}/{b.images} | "
            f"{a.seconds:.1f} / "
            f"{b.seconds:.1f} | {a.peak_rss / 1e6:.0f} | {b.peak_rss / 1e6:.0f} | "
            f"{ratio:.2f} | {a.exit} / {b.exit} |"
        )
    verdict = "within" if worst <= TARGET_RATIO else "NOT within"
    print(f"\nworst ratio {worst:.2f}: {verdict} the target ({TARGET_RATIO:.2f}, {long}x log)")


if __name__ == "__main__":
    main()
