"""Fuzz every decoder and whole-file reading at scale, without hypothesis's shrinking overhead.

    python benchmarks/fuzz.py [--cases 10000] [--seed 0] [--target all|decoders|file]
                              [--crash-dir DIR] [--hang-s 5] [--memory-gb 4]

The targets, mutations and properties are those of tests/test_fuzz.py (tests/fuzz_targets.py):
each decoder (encoding, schema) pair on mutated valid messages (byte- and field-level) and
random bytes; each small log variant (foxglove/ros2 x zstd/lz4/uncompressed/unchunked x
indexed or not) mutated and read by LogReader (survey, stream, decode, decode_header): its
bytes damaged (flips, inserts, deletes, truncations), or, in 30% of the cases, rewritten
soundly with some message payloads damaged (then nothing may be lost but those messages).
A *crash* is any exception that is not the allowed kind, or a malformed decoded value; a
*hang* a case over --hang-s seconds (interrupted by SIGALRM where Python code runs). The
address space is capped at --memory-gb above the start so a huge allocation fails (and is
reported) instead of swapping. The first few crash reproducers of each target go to
--crash-dir as <target>-<n>.bin (a message) or .mcap (a log), with a .txt saying why.
Prints a Markdown table: per target, cases, decoded (or read clean), crashes, hangs.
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

from tests.fuzz_targets import (  # noqa: E402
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


class Hang(BaseException):
    """Raised by the alarm inside a case that ran past its budget."""


@dataclass
class Tally:
    cases: int = 0
    passed: int = 0
    crashes: int = 0
    hangs: int = 0
    seconds: float = 0.0
    kinds: dict[str, int] = field(default_factory=dict)
    saved: int = 0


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


def _run_case(tally: Tally, hang_s: float, fn: Callable[[], object]) -> str | None:
    """Runs one case; the reason it crashed or hung, or None."""
    started = time.perf_counter()
    peak_kb = _vm_kb("VmPeak")
    signal.setitimer(signal.ITIMER_REAL, hang_s)
    reason = None
    try:
        if fn() is not False:
            tally.passed += 1
    except Hang:
        tally.hangs += 1
        reason = f"hang: over {hang_s} s"
    except FuzzError as err:
        tally.crashes += 1
        reason = str(err)
    except Exception as err:  # the harness itself (e.g. MemoryError outside a decoder)
        tally.crashes += 1
        reason = f"{type(err).__name__}: {err}"
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
    elapsed = time.perf_counter() - started
    tally.seconds += elapsed
    tally.cases += 1
    if reason is None and elapsed > hang_s:  # stuck in C code the alarm could not interrupt
        tally.hangs += 1
        reason = f"hang: {elapsed:.1f} s"
    grew_mb = (_vm_kb("VmPeak") - peak_kb) // 1024
    if reason is None and grew_mb > ALLOCATION_MB:  # reserved, if never touched (no RSS)
        tally.crashes += 1
        tally.passed -= 1 if tally.passed else 0
        reason = f"allocation: the peak address space grew {grew_mb} MB"
    if reason is not None:
        key = reason.split(":")[0][:60]
        tally.kinds[key] = tally.kinds.get(key, 0) + 1
    return reason


def _save(crash_dir: Path, name: str, tally: Tally, data: bytes, ext: str, reason: str) -> None:
    if tally.saved >= REPRODUCERS_PER_TARGET:
        return
    tally.saved += 1
    stem = crash_dir / f"{name.replace('/', '_').replace(':', '_')}-{tally.saved}"
    stem.with_suffix(ext).write_bytes(data)
    stem.with_suffix(".txt").write_text(reason + "\n")


def fuzz_decoders(
    cases: int, rng: random.Random, hang_s: float, crash_dir: Path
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
        reason = _run_case(tally, hang_s, lambda t=target, d=data: check_decoder(t, d))
        if reason is not None:
            _save(crash_dir, target.name, tally, data, ".bin", reason)
    return tallies


def fuzz_files(cases: int, rng: random.Random, hang_s: float, crash_dir: Path) -> dict[str, Tally]:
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
            reason = _run_case(tally, hang_s, read)
            if reason is not None:
                _save(crash_dir, f"file-{v.name}", tally, data, ".mcap", reason)
    return tallies


def _table(tallies: dict[str, Tally], wall_s: float) -> str:
    rows = [
        "| target | cases | decoded / read clean | crashes | hangs | ms/case |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    total = Tally()
    for name, t in tallies.items():
        ms = 1000 * t.seconds / max(t.cases, 1)
        rows.append(f"| {name} | {t.cases} | {t.passed} | {t.crashes} | {t.hangs} | {ms:.2f} |")
        total.cases += t.cases
        total.passed += t.passed
        total.crashes += t.crashes
        total.hangs += t.hangs
    rows.append(
        f"| **all** | {total.cases} | {total.passed} | {total.crashes} | {total.hangs} | "
        f"wall {wall_s:.1f} s |"
    )
    kinds: dict[str, int] = {}
    for t in tallies.values():
        for k, n in t.kinds.items():
            kinds[k] = kinds.get(k, 0) + n
    if kinds:
        rows.append("")
        rows.extend(f"- {n} x {k}" for k, n in sorted(kinds.items(), key=lambda kv: -kv[1]))
    return "\n".join(rows)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=10_000, help="cases in all (split evenly)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--target", choices=["all", "decoders", "file"], default="all")
    parser.add_argument("--crash-dir", type=Path, default=Path("fuzz-crashes"))
    parser.add_argument("--hang-s", type=float, default=5.0, help="per-case time budget")
    parser.add_argument("--memory-gb", type=float, default=4.0, help="address space cap (GiB)")
    args = parser.parse_args()
    args.crash_dir.mkdir(parents=True, exist_ok=True)
    signal.signal(signal.SIGALRM, _alarm)
    _cap_memory(args.memory_gb)
    rng = random.Random(args.seed)
    peak_before = _vm_kb("VmPeak")
    share = {"all": 0.5, "decoders": 1.0, "file": 0.0}[args.target]
    n_decoders = round(args.cases * share)
    started = time.perf_counter()
    tallies: dict[str, Tally] = {}
    with _quiet():
        if n_decoders:
            tallies.update(fuzz_decoders(n_decoders, rng, args.hang_s, args.crash_dir))
        if args.cases - n_decoders:
            tallies.update(fuzz_files(args.cases - n_decoders, rng, args.hang_s, args.crash_dir))
    wall = time.perf_counter() - started
    grew_mb = (_vm_kb("VmPeak") - peak_before) // 1024
    print(f"fuzz: seed {args.seed}, target {args.target}, hang budget {args.hang_s} s, "
          f"peak address space grew {grew_mb} MB (cap {args.memory_gb} GiB)\n")  # fmt: skip
    print(_table(tallies, wall))
    crashes = sum(t.crashes + t.hangs for t in tallies.values())
    if crashes:
        print(f"\nreproducers in {args.crash_dir}")
    return 1 if crashes else 0


if __name__ == "__main__":
    sys.exit(main())
