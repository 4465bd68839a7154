"""`mcaptools batch`: many logs through the ped-annotate pipeline, locally or on a Ray cluster.

Each input log gives one output of the same name in the output folder, written by
`pipeline.annotate_log` (atomically, so an interrupted batch leaves only finished outputs).
A log whose output already carries a matching `ped-annotate` record (same input name, size
and fingerprint, same options, same version) is skipped, so rerunning a batch after a crash
or Ctrl-C does only what is left (and removes the temporary files that killed runs left
beside the outputs, of skipped logs too). One log failing is a result, never the end of the
batch.

Local runs use worker processes (spawned, each loads the detector once and gets its share of
the cores); a worker that dies (killed, out of memory) fails only the log it held, and is
replaced. Ray runs submit one task per log (1 CPU, plus 1 GPU with --device cuda); the logs
and the output folder must then be on storage every node sees.
"""

from __future__ import annotations

import contextlib
import functools
import glob
import logging
import multiprocessing
import os
import signal
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from multiprocessing import connection
from multiprocessing.connection import Connection
from multiprocessing.context import SpawnContext, SpawnProcess
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from mcaptools import interrupt
from mcaptools.detect.runtime import limit_threads, usable_cores
from mcaptools.errors import InputError, McapToolsError, OutputError, UsageError
from mcaptools.io.atomic import remove_stale_partials
from mcaptools.io.decode.native import NativeStderr
from mcaptools.io.read import check_mcap
from mcaptools.io.record import METADATA_NAME, RESULT_NAME, read_run_records, run_record
from mcaptools.pipeline import PipelineConfig, annotate_log

if TYPE_CHECKING:
    from mcaptools.detect import Detector

Status = Literal["done", "partial", "skipped", "failed"]
FrameFn = Callable[[int, int, int], None]
"""on_frames(job index, frames done, frames in the log)."""
ResultFn = Callable[[int, "LogResult"], None]
"""on_result(job index, result)."""

GIB = 1 << 30
WORKER_MEMORY_DETECT = 1 * GIB
"""Memory a worker that runs the detector may need (measured peak ~0.5 GB on 640x360 logs,
more on bigger images); the default worker count keeps within the memory available."""
WORKER_MEMORY_DEPTH = GIB // 2
"""The same for a depth-only worker (measured peak ~0.17 GB)."""
PROGRESS_EVERY_S = 0.25
"""Least time between two frame-progress events of one log (they cross processes)."""
POLL_S = 0.1
"""How often the local scheduler looks for events and dead workers."""
JOIN_S = 30.0
"""How long a stopped worker may take to clean up its log before it is killed."""
LOCAL_RAY = "local"
"""--ray local: start a private Ray instance on this machine (for trying it out)."""


@dataclass(frozen=True)
class Job:
    input_path: Path
    output_path: Path


@dataclass(frozen=True)
class LogResult:
    """What became of one log."""

    input_path: Path
    output_path: Path
    status: Status
    frames: int = 0
    seconds: float = 0.0
    message: str = ""
    """Why it failed, or what part of the input was unreadable (partial, or skipped with an
    output that is partial)."""
    warnings: tuple[str, ...] = ()
    """What the run did without (a camera alone, late frames), as ped-annotate warns."""


@dataclass
class BatchReport:
    results: list[LogResult] = field(default_factory=list)
    wall_s: float = 0.0
    interrupted: bool = False

    def count(self, status: Status) -> int:
        return sum(r.status == status for r in self.results)

    @property
    def partial(self) -> bool:
        """Some output, made now or before, lacks part of its input (exit 3)."""
        return any(r.status in ("partial", "skipped") and r.message for r in self.results)

    @property
    def frames(self) -> int:
        return sum(r.frames for r in self.results)


# --- planning -----------------------------------------------------------------------------------


def expand_inputs(patterns: Sequence[str]) -> list[Path]:
    """Paths, folders (their *.mcap files) and globs (`**` recursive), in order, each once."""
    found: list[Path] = []
    for pattern in patterns:
        if glob.has_magic(pattern):
            matches = [Path(m) for m in sorted(glob.glob(pattern, recursive=True))]
            matches = [m for m in matches if m.is_file()]
            if not matches:
                raise UsageError(f"{pattern}: matches no file; check the pattern (quote it)")
            found.extend(matches)
        elif Path(pattern).is_dir():
            logs = sorted(Path(pattern).glob("*.mcap"))
            if not logs:
                raise UsageError(f"{pattern}: a folder with no .mcap file; give logs or a glob")
            found.extend(logs)
        elif Path(pattern).exists():
            found.append(Path(pattern))
        else:
            raise UsageError(f"{pattern}: no such file")
    seen: set[Path] = set()
    unique = []
    for path in found:
        key = path.resolve()
        if key not in seen:
            seen.add(key)
            unique.append(path)
    return unique


def plan_jobs(inputs: Sequence[Path], out_dir: Path) -> list[Job]:
    """One output per input, named after it, in `out_dir` (created if missing)."""
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OutputError(
            f"{out_dir}: cannot create the output folder ({err.strerror}); choose another --out-dir"
        ) from err
    by_name: dict[str, Path] = {}
    jobs = []
    for path in inputs:
        if path.name in by_name:
            raise UsageError(
                f"{by_name[path.name]} and {path} would both write {out_dir / path.name}; "
                "batch logs of the same name in separate runs with their own --out-dir"
            )
        by_name[path.name] = path
        out = out_dir / path.name
        if out.exists() and os.path.samefile(out, path):
            raise UsageError(f"{path}: --out-dir is the log's own folder; choose another")
        jobs.append(Job(path, out))
    return jobs


def is_up_to_date(job: Job, config: PipelineConfig) -> bool:
    """OUT exists with the record the same run would write (input, options, version)."""
    return up_to_date_result(job, config) is not None


def up_to_date_result(job: Job, config: PipelineConfig) -> dict[str, str] | None:
    """The result record of OUT (what its run lost; empty if it has none) when OUT is up
    to date; None when the log must be (re)done."""
    if not job.output_path.is_file():
        return None
    records = read_run_records(job.output_path)
    try:
        expected = run_record(job.input_path, job.input_path.stat().st_size, config.to_dict())
    except OSError:
        return None
    if records.get(METADATA_NAME) != expected:
        return None
    return records.get(RESULT_NAME, {})


def default_workers(config: PipelineConfig, jobs: int) -> int:
    """As many workers as cores, fewer when the memory available would not hold them."""
    cores = usable_cores()
    per_worker = WORKER_MEMORY_DETECT if config.detects else WORKER_MEMORY_DEPTH
    available = _available_memory()
    by_memory = available // per_worker if available is not None else cores
    return max(1, min(cores, by_memory, jobs))


def _available_memory() -> int | None:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


# --- one log ------------------------------------------------------------------------------------


def run_one(
    job: Job,
    config: PipelineConfig,
    on_frames: Callable[[int, int], None] | None = None,
) -> LogResult:
    """Annotates one log; every failure becomes a `failed` result (KeyboardInterrupt passes)."""
    start = time.perf_counter()
    try:
        detector = None
        if config.detects:
            detector = _cached_detector(
                config.detector, config.detector_config, config.person_class
            )
        with NativeStderr():  # libjpeg's complaints become the log's warnings
            report = annotate_log(job.input_path, job.output_path, config, on_frames, detector)
    except McapToolsError as err:
        return _failed(job, str(err), start)
    except Exception as err:  # a bug in one log must not end the batch
        return _failed(job, f"internal error: {type(err).__name__}: {err}", start)
    message = ""
    if report.partial:
        message = "; ".join(report.lost())
    return LogResult(
        job.input_path,
        job.output_path,
        "partial" if report.partial else "done",
        report.frames,
        time.perf_counter() - start,
        message,
        tuple(report.warnings),
    )


def _failed(job: Job, message: str, start: float) -> LogResult:
    return LogResult(
        job.input_path, job.output_path, "failed", 0, time.perf_counter() - start, message
    )


@functools.lru_cache(maxsize=1)
def _cached_detector(spec: str, detector_config: Any, person_class: int | None) -> Detector:
    """One detector per worker process, loaded at its first log."""
    from mcaptools.detect.loader import load_detector

    return load_detector(spec, detector_config, person_class)


class _Throttle:
    """Forwards (done, total) at most every PROGRESS_EVERY_S, and always the last frame."""

    def __init__(self, send: Callable[[int, int], None]) -> None:
        self._send = send
        self._last = 0.0

    def __call__(self, done: int, total: int) -> None:
        now = time.monotonic()
        if done >= total or now - self._last >= PROGRESS_EVERY_S:
            self._last = now
            self._send(done, total)


def _limit_threads(threads: int, config: PipelineConfig) -> None:
    """Each worker uses its share of the cores: W workers get usable_cores() // W threads
    each (at least 1) for OpenCV and for the detector's engine (onnxruntime or torch), so W
    workers never run more busy threads than the machine gives the batch."""
    import cv2

    cv2.setNumThreads(threads)
    if config.detects:
        limit_threads(threads)


# --- the batch ----------------------------------------------------------------------------------


def run_batch(
    jobs: Sequence[Job],
    config: PipelineConfig,
    *,
    workers: int | None = None,
    ray_address: str | None = None,
    force: bool = False,
    on_frames: FrameFn | None = None,
    on_result: ResultFn | None = None,
) -> BatchReport:
    """Runs every job not already up to date (all with `force`); results in job order. Inputs
    that are not MCAP files (missing, a folder, other magic) fail here, in the parent.

    On KeyboardInterrupt the running logs are stopped (their outputs are not written), and the
    report holds what finished, with `interrupted` set."""
    start = time.perf_counter()
    results: dict[int, LogResult] = {}

    def record(index: int, result: LogResult) -> None:
        results[index] = result
        if on_result is not None:
            on_result(index, result)

    todo: list[int] = []
    for index, job in enumerate(jobs):
        try:  # settled here, before any worker starts (a torch import, a detector load)
            check_mcap(job.input_path)
        except InputError as err:
            record(index, _failed(job, str(err), time.perf_counter()))
            continue
        done = None if force else up_to_date_result(job, config)
        if done is None:
            todo.append(index)
            continue
        remove_stale_partials(job.output_path)  # of a killed --force run: no redo removes them
        lost = done.get("lost", "") if done.get("status") == "partial" else ""
        said = f"up to date from an earlier run, which found: {lost}" if lost else ""
        record(index, LogResult(job.input_path, job.output_path, "skipped", message=said))
    frames = on_frames or (lambda i, d, t: None)
    report = BatchReport()
    try:
        if todo:
            count = workers or default_workers(config, len(todo))
            if ray_address is not None:
                _run_ray(jobs, todo, config, ray_address, count, frames, record)
            else:
                _run_local(jobs, todo, config, count, frames, record)
    except KeyboardInterrupt:
        report.interrupted = True
    report.results = [results[i] for i in sorted(results)]
    report.wall_s = time.perf_counter() - start
    return report


# local worker processes


@dataclass
class _Worker:
    """A worker process and its own two pipes: jobs in, events out. Pipes of its own, not a
    queue shared by all: a worker killed while writing could leave a shared queue locked."""

    process: SpawnProcess
    jobs: Connection
    events: Connection
    index: int | None = None
    """The job it holds, None when idle."""


def _worker_main(
    jobs: Connection, events: Connection, config: PipelineConfig, threads: int
) -> None:
    """A worker process: logs from `jobs` until None; events (frames, results) to `events`.

    Ctrl-C is the parent's to handle (it reaches the whole process group): a worker ignores
    SIGINT and is stopped by the parent's SIGTERM, which ends its log like an interrupt
    (the output's temporary file removed)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with interrupt.stop_on_signals((signal.SIGTERM,)):
            _limit_threads(threads, config)
            while (item := jobs.recv()) is not None:
                index, job = item
                progress = _Throttle(functools.partial(_send_frames, events, index))
                events.send(("result", index, run_one(job, config, progress)))
    except (KeyboardInterrupt, EOFError, BrokenPipeError):  # stopped, or the parent is gone
        pass


def _send_frames(events: Connection, index: int, done: int, total: int) -> None:
    events.send(("frames", index, done, total))


def _run_local(
    jobs: Sequence[Job],
    todo: list[int],
    config: PipelineConfig,
    count: int,
    on_frames: FrameFn,
    record: ResultFn,
) -> None:
    """`count` worker processes, a log at a time each; a dead worker fails its log only."""
    context = multiprocessing.get_context("spawn")
    threads = max(1, usable_cores() // count)
    pending = list(reversed(todo))
    pool: list[_Worker] = []
    try:
        while pending or pool:
            while pending and len(pool) < count:
                pool.append(_start_worker(context, config, threads))
            for worker in pool:
                if worker.index is None and pending:
                    worker.index = pending.pop()
                    worker.jobs.send((worker.index, jobs[worker.index]))
            interrupt.check()
            ready = set(connection.wait([w.events for w in pool], timeout=POLL_S))
            for worker in [w for w in pool if w.events in ready]:
                if not _receive(worker, on_frames, record):
                    if worker.index is not None:
                        worker.process.join(timeout=JOIN_S)
                        record(worker.index, _died(jobs[worker.index], worker.process.exitcode))
                    worker.index = None
                    pool.remove(worker)
            for worker in [w for w in pool if w.index is None and not pending]:
                _stop(worker)
                pool.remove(worker)
    finally:
        for worker in pool:
            if worker.index is not None and worker.process.is_alive():
                worker.process.terminate()
            _stop(worker)


def _start_worker(context: SpawnContext, config: PipelineConfig, threads: int) -> _Worker:
    jobs_out, jobs_in = context.Pipe(duplex=False)
    events_out, events_in = context.Pipe(duplex=False)
    process = context.Process(
        target=_worker_main, args=(jobs_out, events_in, config, threads), daemon=True
    )
    process.start()
    jobs_out.close()  # the worker's ends: closing ours lets its death read as end of file
    events_in.close()
    return _Worker(process, jobs_in, events_out)


def _receive(worker: _Worker, on_frames: FrameFn, record: ResultFn) -> bool:
    """Handles what the worker sent; False when it is gone (end of file: it died or quit)."""
    try:
        while worker.events.poll():
            event = worker.events.recv()
            if event[0] == "frames":
                on_frames(event[1], event[2], event[3])
            else:
                worker.index = None
                record(event[1], event[2])
    except (EOFError, OSError):
        return False
    return True


def _stop(worker: _Worker) -> None:
    """Asks an idle worker to quit (a terminated one is quitting) and waits for it."""
    with contextlib.suppress(OSError):  # BrokenPipeError: it is gone already
        worker.jobs.send(None)
    worker.process.join(timeout=JOIN_S)
    if worker.process.is_alive():
        worker.process.kill()
        worker.process.join()
    worker.jobs.close()
    worker.events.close()


def _died(job: Job, exitcode: int | None) -> LogResult:
    if exitcode is not None and exitcode < 0:
        how = f"killed by signal {-exitcode}"
    else:
        how = f"exit code {exitcode}"
    return LogResult(
        job.input_path,
        job.output_path,
        "failed",
        message=f"the worker process died ({how}; out of memory?); no output was written",
    )


# Ray


def _ray_task(
    job: Job, config: PipelineConfig, threads: int, progress: Any, index: int
) -> LogResult:
    """One log on a Ray worker; progress to a ray.util.queue.Queue."""
    _limit_threads(threads, config)
    send = _Throttle(lambda d, t: progress.put_nowait(("frames", index, d, t)))
    return run_one(job, config, send)


def _run_ray(
    jobs: Sequence[Job],
    todo: list[int],
    config: PipelineConfig,
    address: str,
    count: int,
    on_frames: FrameFn,
    record: ResultFn,
) -> None:
    ray = _import_ray()
    from ray.util.queue import Queue

    started = not ray.is_initialized()
    if started:
        _ray_init(ray, address, count)
    try:
        progress = Queue(actor_options={"num_cpus": 0})
        gpus = 1 if config.detector_config.device == "cuda" else 0
        task = ray.remote(_ray_task).options(num_cpus=1, num_gpus=gpus, max_retries=1)
        refs = {task.remote(jobs[i], config, 1, progress, i): i for i in todo}
        try:
            while refs:
                interrupt.check()
                ready, _ = ray.wait(list(refs), num_returns=1, timeout=POLL_S)
                for event in _ray_events(progress):
                    on_frames(event[1], event[2], event[3])
                for ref in ready:
                    index = refs.pop(ref)
                    record(index, _ray_result(ray, ref, jobs[index]))
        except KeyboardInterrupt:
            for ref in refs:
                ray.cancel(ref)
            raise
    finally:
        if started:
            ray.shutdown()


def _import_ray() -> Any:
    try:
        import ray
    except ImportError as err:
        raise UsageError(
            "--ray needs Ray: pip install 'mcaptools[cluster]' (on every node of the cluster)"
        ) from err
    return ray


def _ray_init(ray: Any, address: str, count: int) -> None:
    try:
        if address == LOCAL_RAY:
            ray.init(
                num_cpus=count,
                include_dashboard=False,
                log_to_driver=False,
                logging_level=logging.WARNING,
            )
        else:
            ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING)
    except (ConnectionError, RuntimeError, ValueError) as err:
        raise UsageError(
            f"--ray {address}: cannot connect ({err}); give the head's address "
            "(host:port, or auto on a cluster node), or local"
        ) from err


def _ray_events(progress: Any) -> Iterator[tuple[Any, ...]]:
    while not progress.empty():
        try:
            yield progress.get_nowait()
        except Exception:  # ray.util.queue.Empty: drained meanwhile
            return


def _ray_result(ray: Any, ref: Any, job: Job) -> LogResult:
    try:
        result = ray.get(ref)
    except ray.exceptions.RayError as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        return LogResult(job.input_path, job.output_path, "failed", message=f"Ray: {first}")
    assert isinstance(result, LogResult)
    return result


__all__ = [
    "BatchReport",
    "Job",
    "LogResult",
    "default_workers",
    "expand_inputs",
    "is_up_to_date",
    "plan_jobs",
    "run_batch",
    "run_one",
]
