"""Fuzz every decoder and whole-file reading at scale, without hypothesis's shrinking overhead.

    python benchmarks/fuzz.py [--cases 10000] [--seed 0 | --seeds 1,2,...] [--crash-dir DIR]
                              [--target all|decoders|file] [--hang-s 5] [--memory-gb 4]
                              [--resident-mb 256] [--slow-ms 1000]

The targets, mutations and properties are those of tests/test_fuzz.py
(tests/support/fuzz_targets.py): each decoder (encoding, schema) pair on mutated valid messages
(byte- and field-level, and for compressed images structure-aware edits from
tests/support/image_mutations.py: PNG chunk lengths and types, IHDR fields, IDAT cut or
duplicated; JPEG frame sizes and components, segment lengths, scan headers, cuts, extra scans;
WebP RIFF and chunk sizes) and random bytes; each small log variant (foxglove/ros2 x
zstd/lz4/uncompressed/unchunked x indexed or not) mutated and read by LogReader (survey,
stream, decode, decode_header): its bytes damaged (flips, inserts, deletes, truncations), or,
in 30% of the cases, rewritten soundly with some message payloads damaged
(then nothing may be lost but those messages).

A *crash* is an exception that is not the allowed kind, a malformed decoded value, or a case
that costs too much: its resident peak (VmHWM, reset before each case through
/proc/self/clear_refs) grows more than --resident-mb, it takes over --slow-ms (timed again,
and counted only if the second run is slow too: a busy machine is not a slow decoder), or it
raises the peak address space by more than ALLOCATION_MB. A *hang* is a case over --hang-s
(interrupted by SIGALRM where Python code runs). The address space is capped at --memory-gb
above the start, so a huge allocation fails (and is reported) instead of swapping. The first
few reproducers of each target go to --crash-dir as <target>-<n>.bin (a message) or .mcap (a
log), with a .txt saying why; its slowest and biggest cases (over 50 ms, 20 MB) as
<target>-slowest and -biggest.

Prints a Markdown table per seed: per target, cases, decoded (or read clean), crashes, hangs,
the worst resident growth (MB) and time (ms) of one case; with several --seeds, then the same
table over all seeds and a table of the seeds.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import random
import resource
import signal
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tests.support.fuzz_targets import (  # noqa: E402
    DecoderTarget,
    FuzzError,
    MessageMutation,
    check_damaged_messages,
    check_decoder,
    check_file,
    decoder_targets,
    log_variants,
    mutate_file,
    mutate_log_messages,
    mutate_message,
    write_small_log,
)

REPRODUCERS_PER_TARGET = 3
RANDOM_BYTES_SHARE = 0.1
"""Decoder cases that are pure random bytes (the rest mutate valid messages)."""
MAX_RANDOM_BYTES = 400
MESSAGE_MUTATION_SHARE = 0.3
"""File cases that rewrite a sound log with damaged messages (the rest damage the bytes)."""
GIB = 1 << 30
ALLOCATION_MB = 512
"""A case that raises the process's peak address space by more than this crashed: a lying
size field made something reserve memory (the peak only grows, so this flags each new
record, not every repeat)."""
RESIDENT_MB = 256
"""A case that grows the resident peak by more than this crashed (a message must not
cost more memory than this, whatever its header claims)."""
SLOW_MS = 1000.0
"""A case slower than this (twice) crashed (a message must not cost a second)."""
WORST_KEPT_MS = 50.0
WORST_KEPT_MB = 20.0
"""A target's slowest and biggest cases are kept in --crash-dir above these."""
CLEAR_REFS = Path("/proc/self/clear_refs")
RESET_PEAK = "5"
"""Written to clear_refs: the resident peak (VmHWM) becomes the current resident size."""


class Hang(BaseException):
    """Raised by the alarm inside a case that ran past its budget."""


@dataclass(frozen=True)
class Limits:
    hang_s: float
    resident_mb: float
    slow_ms: float


@dataclass
class Tally:
    cases: int = 0
    passed: int = 0
    crashes: int = 0
    hangs: int = 0
    seconds: float = 0.0
    kinds: dict[str, int] = field(default_factory=dict)
    saved: int = 0
    worst_mb: float = 0.0
    worst_ms: float = 0.0

    def add(self, other: Tally) -> None:
        self.cases += other.cases
        self.passed += other.passed
        self.crashes += other.crashes
        self.hangs += other.hangs
        self.seconds += other.seconds
        self.worst_mb = max(self.worst_mb, other.worst_mb)
        self.worst_ms = max(self.worst_ms, other.worst_ms)
        for k, n in other.kinds.items():
            self.kinds[k] = self.kinds.get(k, 0) + n


def _alarm(signum: int, frame: FrameType | None) -> None:
    raise Hang


@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    """libpng/libjpeg warnings on fd 2 and mcap_ros2's schema prints on stdout, silenced."""
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 2)
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


def _vm_kb(field: str) -> int:
    status = Path("/proc/self/status").read_text()
    return next(int(line.split()[1]) for line in status.splitlines() if line.startswith(field))


def _cap_memory(extra_gb: float) -> None:
    limit = _vm_kb("VmSize") * 1024 + int(extra_gb * GIB)
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))


@dataclass(frozen=True)
class Cost:
    """One run of a case: whether it decoded (or read clean), why it broke (None: it did
    not), its wall ms, the growth of its resident peak and of its address space (MB)."""

    decoded: bool
    reason: str | None
    ms: float
    resident_mb: float
    address_mb: float
    hung: bool = False


def _measure(fn: Callable[[], object], hang_s: float) -> Cost:
    CLEAR_REFS.write_text(RESET_PEAK)
    rss_kb, peak_kb = _vm_kb("VmRSS"), _vm_kb("VmPeak")
    started = time.perf_counter()
    signal.setitimer(signal.ITIMER_REAL, hang_s)
    decoded, reason, hung = False, None, False
    try:
        decoded = fn() is not False
    except Hang:
        hung, reason = True, f"hang: over {hang_s} s"
    except FuzzError as err:
        reason = str(err)
    except Exception as err:  # the harness itself (e.g. MemoryError outside a decoder)
        reason = f"{type(err).__name__}: {err}"
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
    ms = 1000 * (time.perf_counter() - started)
    if reason is None and ms > 1000 * hang_s:  # stuck in C code the alarm could not interrupt
        hung, reason = True, f"hang: {ms / 1000:.1f} s"
    resident_mb = (_vm_kb("VmHWM") - rss_kb) / 1024
    address_mb = (_vm_kb("VmPeak") - peak_kb) / 1024
    return Cost(decoded, reason, ms, resident_mb, address_mb, hung)


def _run_case(tally: Tally, limits: Limits, fn: Callable[[], object]) -> tuple[str | None, Cost]:
    """Runs one case (twice if it was slow); the reason it crashed or hung (or None), and
    what it cost."""
    cost = _measure(fn, limits.hang_s)
    if cost.reason is None and cost.ms > limits.slow_ms:
        again = _measure(fn, limits.hang_s)
        cost = again if again.ms < cost.ms else cost
    reason = cost.reason
    if reason is None and cost.resident_mb > limits.resident_mb:
        reason = f"resident: the resident peak grew {cost.resident_mb:.0f} MB"
    if reason is None and cost.ms > limits.slow_ms:
        reason = f"slow: {cost.ms:.0f} ms, twice"
    if reason is None and cost.address_mb > ALLOCATION_MB:  # reserved, if never touched
        reason = f"allocation: the peak address space grew {cost.address_mb:.0f} MB"
    tally.cases += 1
    tally.seconds += cost.ms / 1000
    if reason is None:
        tally.passed += cost.decoded
        return None, cost
    if cost.hung:
        tally.hangs += 1
    else:
        tally.crashes += 1
    key = reason.split(":")[0][:60]
    tally.kinds[key] = tally.kinds.get(key, 0) + 1
    return reason, cost


def _write(crash_dir: Path, stem: str, data: bytes, ext: str, why: str) -> None:
    stem = stem.replace("/", "_").replace(":", "_")
    (crash_dir / (stem + ext)).write_bytes(data)  # not with_suffix: target names hold dots
    (crash_dir / (stem + ".txt")).write_text(why + "\n")


def _record(
    crash_dir: Path,
    name: str,
    tally: Tally,
    case: tuple[bytes, str],
    outcome: tuple[str | None, Cost],
) -> None:
    """Keeps the first reproducers of a target's crashes, and its slowest and biggest cases
    (over WORST_KEPT_MS and WORST_KEPT_MB) to look at."""
    (data, ext), (reason, cost) = case, outcome
    if reason is not None and tally.saved < REPRODUCERS_PER_TARGET:
        tally.saved += 1
        _write(crash_dir, f"{name}-{tally.saved}", data, ext, reason)
    why = f"{cost.ms:.1f} ms, resident peak +{cost.resident_mb:.1f} MB: {reason or 'passed'}"
    if cost.ms > max(tally.worst_ms, WORST_KEPT_MS):
        _write(crash_dir, f"{name}-slowest", data, ext, why)
    if cost.resident_mb > max(tally.worst_mb, WORST_KEPT_MB):
        _write(crash_dir, f"{name}-biggest", data, ext, why)
    tally.worst_mb = max(tally.worst_mb, cost.resident_mb)
    tally.worst_ms = max(tally.worst_ms, cost.ms)


def fuzz_decoders(
    cases: int, rng: random.Random, limits: Limits, crash_dir: Path
) -> dict[str, Tally]:
    targets = decoder_targets()
    tallies = {t.name: Tally() for t in targets}
    for _ in range(cases):
        target: DecoderTarget = rng.choice(targets)
        if rng.random() < RANDOM_BYTES_SHARE:
            data = rng.randbytes(rng.randrange(MAX_RANDOM_BYTES))
        else:
            data = mutate_message(rng, target, rng.choice(target.seeds))
        tally = tallies[target.name]
        outcome = _run_case(tally, limits, lambda t=target, d=data: check_decoder(t, d))
        _record(crash_dir, target.name, tally, (data, ".bin"), outcome)
    return tallies


def fuzz_files(cases: int, rng: random.Random, limits: Limits, crash_dir: Path) -> dict[str, Tally]:
    variants = log_variants()
    targets = {t.name: t for t in decoder_targets()}
    tallies = {f"file:{v.name}": Tally() for v in variants}
    with tempfile.TemporaryDirectory(prefix="mcaptools-fuzz-") as tmp:
        folder = Path(tmp)
        logs = {
            v.name: write_small_log(folder / f"{v.name}.mcap", v).read_bytes() for v in variants
        }
        case_path = folder / "case.mcap"
        for _ in range(cases):
            v = rng.choice(variants)
            tally = tallies[f"file:{v.name}"]
            if rng.random() < MESSAGE_MUTATION_SHARE:
                case = mutate_log_messages(rng, logs[v.name], v, targets)
                data = case.data

                def read(path: Path = case_path, case: MessageMutation = case) -> bool:
                    outcome = check_file(path)
                    check_damaged_messages(outcome, case)
                    return outcome.decode_errors == 0

            else:
                data = mutate_file(rng, logs[v.name])

                def read(path: Path = case_path, case: MessageMutation | None = None) -> bool:
                    outcome = check_file(path)
                    clean = outcome.error is None and outcome.truncated is None
                    return clean and outcome.decode_errors == 0

            case_path.write_bytes(data)
            outcome = _run_case(tally, limits, read)
            _record(crash_dir, f"file-{v.name}", tally, (data, ".mcap"), outcome)
    return tallies


def _kinds(kinds: dict[str, int]) -> list[str]:
    return [f"- {n} x {k}" for k, n in sorted(kinds.items(), key=lambda kv: -kv[1])]


def _table(tallies: dict[str, Tally], wall_s: float) -> str:
    rows = [
        "| target | cases | decoded / read clean | crashes | hangs | ms/case | worst MB | "
        "worst ms |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    total = Tally()
    for name, t in tallies.items():
        ms = 1000 * t.seconds / max(t.cases, 1)
        rows.append(
            f"| {name} | {t.cases} | {t.passed} | {t.crashes} | {t.hangs} | {ms:.2f} | "
            f"{t.worst_mb:.1f} | {t.worst_ms:.0f} |"
        )
        total.add(t)
    rows.append(
        f"| **all** | {total.cases} | {total.passed} | {total.crashes} | {total.hangs} | "
        f"wall {wall_s:.1f} s | {total.worst_mb:.1f} | {total.worst_ms:.0f} |"
    )
    if total.kinds:
        rows.append("")
        rows.extend(_kinds(total.kinds))
    return "\n".join(rows)


def fuzz_seed(
    seed: int, args: argparse.Namespace, limits: Limits, crash_dir: Path
) -> tuple[dict[str, Tally], float]:
    """Runs --cases cases from `seed`, prints its table; the tallies and the wall seconds."""
    rng = random.Random(seed)
    share = {"all": 0.5, "decoders": 1.0, "file": 0.0}[args.target]
    n_decoders = round(args.cases * share)
    crash_dir.mkdir(parents=True, exist_ok=True)
    peak_before = _vm_kb("VmPeak")
    started = time.perf_counter()
    tallies: dict[str, Tally] = {}
    with _quiet():
        if n_decoders:
            tallies.update(fuzz_decoders(n_decoders, rng, limits, crash_dir))
        if args.cases - n_decoders:
            tallies.update(fuzz_files(args.cases - n_decoders, rng, limits, crash_dir))
    wall = time.perf_counter() - started
    grew_mb = (_vm_kb("VmPeak") - peak_before) // 1024
    print(f"fuzz: seed {seed}, target {args.target}, hang budget {limits.hang_s} s, "
          f"limits {limits.resident_mb:.0f} MB resident and {limits.slow_ms:.0f} ms a case, "
          f"peak address space grew {grew_mb} MB (cap {args.memory_gb} GiB)\n")  # fmt: skip
    print(_table(tallies, wall) + "\n", flush=True)
    if any(t.crashes + t.hangs for t in tallies.values()):
        print(f"reproducers in {crash_dir}\n")
    return tallies, wall


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=10_000, help="cases a seed (split evenly)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--seeds", help="comma-separated seeds, run in turn (overrides --seed)")
    parser.add_argument("--target", choices=["all", "decoders", "file"], default="all")
    parser.add_argument("--crash-dir", type=Path, default=Path("fuzz-crashes"))
    parser.add_argument("--hang-s", type=float, default=5.0, help="per-case time budget")
    parser.add_argument("--memory-gb", type=float, default=4.0, help="address space cap (GiB)")
    parser.add_argument("--resident-mb", type=float, default=RESIDENT_MB)
    parser.add_argument("--slow-ms", type=float, default=SLOW_MS)
    args = parser.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")] if args.seeds else [args.seed]
    limits = Limits(args.hang_s, args.resident_mb, args.slow_ms)
    signal.signal(signal.SIGALRM, _alarm)
    _cap_memory(args.memory_gb)
    rows = ["| seed | cases | crashes | hangs | worst MB | worst ms | wall s |",
            "|---:|---:|---:|---:|---:|---:|---:|"]  # fmt: skip
    everything = Tally()
    per_target: dict[str, Tally] = {}
    wall_s = 0.0
    for seed in seeds:
        crash_dir = args.crash_dir / f"seed-{seed}" if len(seeds) > 1 else args.crash_dir
        tallies, wall = fuzz_seed(seed, args, limits, crash_dir)
        wall_s += wall
        total = Tally()
        for name, t in tallies.items():
            total.add(t)
            per_target.setdefault(name, Tally()).add(t)
        everything.add(total)
        rows.append(
            f"| {seed} | {total.cases} | {total.crashes} | {total.hangs} | "
            f"{total.worst_mb:.1f} | {total.worst_ms:.0f} | {wall:.1f} |"
        )
    if len(seeds) > 1:
        rows.append(
            f"| **all** | {everything.cases} | {everything.crashes} | {everything.hangs} | "
            f"{everything.worst_mb:.1f} | {everything.worst_ms:.0f} | |"
        )
        print(f"all seeds ({', '.join(map(str, seeds))}), per target:\n")
        print(_table(per_target, wall_s) + "\n")
        print("\n".join([*rows, "", *_kinds(everything.kinds)]))
    return 1 if everything.crashes + everything.hangs else 0


if __name__ == "__main__":
    sys.exit(main())
