"""Faults: runs killed (SIGKILL, SIGTERM, SIGINT) at random points, reruns, runs at once on
one OUT, and memory that does not grow with the log (reorder window, writer queue, report)."""

from __future__ import annotations

import contextlib
import heapq
import os
import random
import signal
import subprocess
import sys
import time
import tracemalloc
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader

from mcaptools.info import inspect_log
from mcaptools.io import read as read_module
from mcaptools.io import write as write_module
from mcaptools.io.atomic import atomic_path, host_tag, remove_stale_partials
from mcaptools.io.read import ReorderConfig
from mcaptools.io.sensorlog import SensorLogWriter
from mcaptools.io.sync import SyncConfig
from mcaptools.pipeline import PipelineConfig, annotate_log
from mcaptools.types import CameraFrame, LidarScan, Transform
from tests.conftest import SAMPLE_LOGS
from tests.support.doubles import BlobDetector
from tests.support.killed import killed_writer, process_state
from tests.support.logs import MS, OPTICAL, H, W, calibration, wall_points, write_log

PED_ANNOTATE = str(Path(sys.executable).parent / "ped-annotate")
DAY = SAMPLE_LOGS / "day_foxglove.mcap"
SEED = 6
KILLS = 4
"""SIGKILL points per depth-only kill test (each a fresh run killed mid-write)."""
WAIT_S = 120.0


def ped_annotate(src: Path, out: Path, *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [PED_ANNOTATE, str(src), str(out), "--quiet", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def run_ok(src: Path, out: Path, *args: str) -> bytes:
    proc = ped_annotate(src, out, *args)
    _, err = proc.communicate(timeout=WAIT_S)
    assert proc.returncode == 0, err
    return out.read_bytes()


def partials(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".partial"))


def own_partial(out: Path, proc: subprocess.Popen[str]) -> Path | None:
    """The temporary file of the run `proc` (its name holds the host and the run's pid)."""
    found = sorted(out.parent.glob(f".{out.name}.{host_tag()}.{proc.pid}.*.partial"))
    return found[0] if found else None


def wait_for_partial(out: Path, proc: subprocess.Popen[str]) -> Path | None:
    """Waits until the run has its temporary file (it is writing); None if it ended first."""
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        tmp = own_partial(out, proc)
        if tmp is not None or proc.poll() is not None:
            return tmp
        time.sleep(0.002)
    raise AssertionError("the run never started writing")


MISSES = 4
"""Timed kills that may land after a run finished (on a loaded machine), before giving up."""


def interrupt(src: Path, out: Path, sig: int, delay_s: float, *args: str) -> bool:
    """Starts a run, sends `sig` `delay_s` after its temporary file appears; whether the
    signal reached the run while it was writing."""
    proc = ped_annotate(src, out, *args)
    writing = wait_for_partial(out, proc) is not None
    time.sleep(delay_s)
    hit = writing and proc.poll() is None
    proc.send_signal(sig)
    proc.communicate(timeout=WAIT_S)
    return hit


def signal_at_size(src: Path, out: Path, size: int, *args: str, sig: int = signal.SIGKILL) -> bool:
    """Starts a run and sends it `sig` once its temporary file holds `size` bytes (at once
    when `size` is 0): a kill point in the output, whatever the machine's speed. Whether the
    signal reached the run while it was writing."""
    proc = ped_annotate(src, out, *args)
    tmp = wait_for_partial(out, proc)
    deadline = time.monotonic() + WAIT_S
    while tmp is not None and proc.poll() is None and time.monotonic() < deadline:
        with contextlib.suppress(FileNotFoundError):  # renamed onto OUT: the run is done
            if tmp.stat().st_size >= size:
                break
        time.sleep(0.001)
    hit = tmp is not None and proc.poll() is None
    proc.send_signal(sig)
    proc.communicate(timeout=WAIT_S)
    return hit


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A short simulated log with pedestrians, for the bundled detector."""
    from mcaptools.sim import SimConfig, write_simulated_log

    path = tmp_path_factory.mktemp("sim") / "sim.mcap"
    write_simulated_log(path, SimConfig(seed=3, frames=8, width=320, height=180))
    return path


@dataclass(frozen=True)
class Reference:
    out: dict[str, bytes]
    """Uninterrupted single-run outputs: "none" (depth only on the day sample log) and
    "ssdlite" (the bundled detector on the simulated log)."""
    write_s: dict[str, float]
    """How long each wrote (from its temporary file's appearance to its exit)."""


def run_timed(src: Path, out: Path, *args: str) -> tuple[bytes, float]:
    proc = ped_annotate(src, out, *args)
    assert wait_for_partial(out, proc) is not None
    start = time.monotonic()
    _, err = proc.communicate(timeout=WAIT_S)
    assert proc.returncode == 0, err
    return out.read_bytes(), time.monotonic() - start


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory, sim_log: Path) -> Reference:
    folder = tmp_path_factory.mktemp("reference")
    none, none_s = run_timed(DAY, folder / "none.mcap", "--detector", "none")
    ssdlite, ssdlite_s = run_timed(sim_log, folder / "ssdlite.mcap")
    return Reference({"none": none, "ssdlite": ssdlite}, {"none": none_s, "ssdlite": ssdlite_s})


def assert_valid_mcap(path: Path) -> None:
    """A complete MCAP: summary with statistics, every message readable."""
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert sum(1 for _ in reader.iter_messages()) == summary.statistics.message_count


# --- determinism ---------------------------------------------------------------------------


def test_two_uninterrupted_runs_give_the_same_bytes(tmp_path: Path, reference: Reference) -> None:
    """(With the bundled detector: the rerun in `test_sigkill_with_the_bundled_detector`.)"""
    again = run_ok(DAY, tmp_path / "out.mcap", "--detector", "none")
    assert again == reference.out["none"]
    assert_valid_mcap(tmp_path / "out.mcap")


# --- SIGKILL -------------------------------------------------------------------------------


def test_sigkill_at_random_points_leaves_no_out_and_a_rerun_is_identical(
    tmp_path: Path, reference: Reference
) -> None:
    out = tmp_path / "out.mcap"
    rng = random.Random(SEED)
    # kill points: as the temporary file appears, then at random sizes of the output
    sizes = [0, *sorted(rng.randrange(len(reference.out["none"]) * 9 // 10) for _ in range(KILLS))]
    for size in sizes:
        assert signal_at_size(DAY, out, size, "--detector", "none"), f"kill at {size} B"
        assert not out.exists()
    left = partials(tmp_path)
    assert left, "SIGKILL leaves the temporary file (nothing can remove it)"
    assert all(name.startswith(f".out.mcap.{host_tag()}.") for name in left), left
    assert run_ok(DAY, out, "--detector", "none") == reference.out["none"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.mcap"], (
        "the rerun removes the partial files of the killed runs"
    )


def test_sigkill_leaves_an_earlier_out_as_it_was(tmp_path: Path, reference: Reference) -> None:
    out = tmp_path / "out.mcap"
    out.write_bytes(b"an earlier OUT")
    assert signal_at_size(DAY, out, len(reference.out["none"]) // 2, "--detector", "none")
    assert out.read_bytes() == b"an earlier OUT"


def test_sigkill_with_the_bundled_detector(
    tmp_path: Path, reference: Reference, sim_log: Path
) -> None:
    out = tmp_path / "out.mcap"
    rng = random.Random(SEED)
    # a random point of the detection run (kills are timed: its output is one small chunk)
    delay_s = rng.uniform(0.1, 0.6) * reference.write_s["ssdlite"]
    for _ in range(MISSES):
        killed_writing = interrupt(sim_log, out, signal.SIGKILL, delay_s)
        if not (out.exists() and not partials(tmp_path)):
            break
        # a loaded machine finished the run (renamed OUT, exiting) before the timed kill: no
        # kill point of the run; try an earlier one
        out.unlink()
        delay_s /= 2
    assert killed_writing
    assert not out.exists() and len(partials(tmp_path)) == 1
    rerun = run_ok(sim_log, out)
    assert rerun == reference.out["ssdlite"], "an uninterrupted run gives the same bytes again"
    assert_valid_mcap(out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.mcap"]


# --- SIGTERM, SIGINT -------------------------------------------------------------------------


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_sigterm_and_sigint_exit_1_and_leave_nothing(
    tmp_path: Path, reference: Reference, sig: int
) -> None:
    out = tmp_path / "out.mcap"
    proc = ped_annotate(DAY, out, "--detector", "none")
    tmp = wait_for_partial(out, proc)
    assert tmp is not None
    while proc.poll() is None and tmp.stat().st_size < len(reference.out["none"]) // 3:
        time.sleep(0.001)  # well into writing
    assert proc.poll() is None
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=WAIT_S)
    assert proc.returncode == 1, err
    assert err.strip() == "error: interrupted; no output was written"
    assert list(tmp_path.iterdir()) == [], "no OUT and no temporary file"


# --- stale partial files ---------------------------------------------------------------------


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_only_partials_of_dead_processes_of_this_host_are_removed(tmp_path: Path) -> None:
    out = tmp_path / "out.mcap"
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        time.sleep(0.1)
        dead = _dead_pid()
        names = {
            "dead": f".out.mcap.{host_tag()}.{dead}.abc123.partial",
            "live": f".out.mcap.{host_tag()}.{live.pid}.abc123.partial",
            "mine": f".out.mcap.{host_tag()}.{os.getpid()}.abc123.partial",
            "reused": f".out.mcap.{host_tag()}.{live.pid}.old999.partial",
            "other host": f".out.mcap.someotherhost.{dead}.abc123.partial",
            "other pid namespace": f".out.mcap.{host_tag().rsplit('-', 1)[0]}-1.{dead}.a1.partial",
            "other out": f".other.mcap.{host_tag()}.{dead}.abc123.partial",
            "not ours": f".out.mcap.{dead}.partial",
            "out": "out.mcap",
        }
        for name in names.values():
            (tmp_path / name).write_bytes(b"x")
        # a file last written long before its pid's process started: the pid was reused
        past = time.time() - 3600
        os.utime(tmp_path / names["reused"], (past, past))
        removed = remove_stale_partials(out)
        assert sorted(p.name for p in removed) == sorted([names["dead"], names["reused"]])
        kept = {k for k, n in names.items() if (tmp_path / n).exists()}
        assert kept == {
            "live",
            "mine",
            "other host",
            "other pid namespace",
            "other out",
            "not ours",
            "out",
        }
    finally:
        live.kill()
        live.wait()


def test_the_partial_of_a_killed_writer_not_yet_reaped_is_removed(tmp_path: Path) -> None:
    """A SIGKILLed batch's workers are orphans: zombies (their pids still there) until pid 1
    reaps them, seconds later on some machines, never in some containers. A zombie writes
    nothing: its partial is stale."""
    out = tmp_path / "out.mcap"
    proc, partial = killed_writer(out)
    try:
        assert process_state(proc.pid) == "Z"
        assert remove_stale_partials(out) == [partial]
        assert list(tmp_path.iterdir()) == []
    finally:
        proc.wait()


def test_the_temporary_file_names_this_host_and_process(tmp_path: Path) -> None:
    out = tmp_path / "out.mcap"
    with atomic_path(out) as tmp:
        fields = tmp.name.removeprefix(".out.mcap.").removesuffix(".partial").split(".")
        assert fields[:2] == [host_tag(), str(os.getpid())] and len(fields) == 3
        tmp.write_bytes(b"done")
    assert out.read_bytes() == b"done" and partials(tmp_path) == []


# --- two runs onto one OUT at once -------------------------------------------------------------


def _run_together(jobs: list[tuple[Path, Path]]) -> list[subprocess.CompletedProcess[str]]:
    procs = [ped_annotate(src, out, "--detector", "none") for src, out in jobs]
    done = []
    for proc in procs:
        stdout, stderr = proc.communicate(timeout=WAIT_S)
        done.append(subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr))
    return done


def test_two_runs_onto_one_out_at_once_give_one_complete_output(
    tmp_path: Path, reference: Reference
) -> None:
    out = tmp_path / "out.mcap"
    for _ in range(2):
        results = _run_together([(DAY, out), (DAY, out)])
        assert [r.returncode for r in results] == [0, 0], [r.stderr for r in results]
        assert out.read_bytes() == reference.out["none"]
        assert partials(tmp_path) == []


def test_runs_of_two_inputs_onto_one_out_give_exactly_one_of_them(
    tmp_path: Path, reference: Reference
) -> None:
    other = write_log(tmp_path / "other.mcap", frames=20)
    folder = tmp_path / "out"
    folder.mkdir()
    other_alone = run_ok(other, folder / "alone.mcap", "--detector", "none")
    (folder / "alone.mcap").unlink()
    out = folder / "out.mcap"
    for order in ([(DAY, out), (other, out)], [(other, out), (DAY, out)]):
        results = _run_together(order)
        assert [r.returncode for r in results] == [0, 0], [r.stderr for r in results]
        got = out.read_bytes()
        assert got in (reference.out["none"], other_alone)
        assert sorted(p.name for p in folder.iterdir()) == ["out.mcap"]
    assert_valid_mcap(out)


# --- memory that does not grow with the log ----------------------------------------------------


def read_messages(path: Path) -> list[Any]:
    with path.open("rb") as f:
        return list(make_reader(f).iter_messages(log_time_order=False))


class _HeapSpy:
    """Stands in for `heapq` in one module: records the largest heap and its message bytes."""

    def __init__(self, size_of: Callable[[Any], int]) -> None:
        self.size_of = size_of
        self.peak = 0
        self.peak_bytes = 0
        self.heappop = heapq.heappop

    def heappush(self, heap: list[Any], item: Any) -> None:
        heapq.heappush(heap, item)
        self.peak = max(self.peak, len(heap))
        self.peak_bytes = max(self.peak_bytes, sum(self.size_of(e) for e in heap))


def write_shuffled_log(path: Path, frames: int, late_every: int, late_ns: int) -> Path:
    """A 10 Hz camera + LiDAR log whose every `late_every`-th scan and image are written
    `late_ns` late (file order), unindexed: log times out of order by more than a window."""
    sensors: list[tuple[int, LidarScan | CameraFrame]] = []
    for i in range(frames):
        t = 1_000 * MS + i * 100 * MS
        stamp = t + 3 * MS
        scan = LidarScan("/lidar/top/points", "lidar_top", t, t, wall_points(500, seed=i))
        rgb = np.full((H, W, 3), 10 * i % 256, np.uint8)
        image = CameraFrame("/camera/front/image", "camera_front", stamp, stamp, rgb)
        at = t + (late_ns if i % late_every == late_every - 1 else 0)
        sensors += [(at, scan), (at + 1, image)]
    with SensorLogWriter(path, "foxglove", use_summary=False, chunk_size=1 << 14) as w:
        static = np.array([0.0, 0, 1.8])
        w.write_transforms(
            "/tf_static",
            [
                Transform("base_link", "lidar_top", 0, static, np.array([0.0, 0, 0, 1]), True),
                Transform("base_link", "camera_front", 0, static, OPTICAL, True),
            ],
            0,
        )
        w.write_calibration("/camera/front/camera_info", calibration(), 0, 0)
        for _, message in sorted(sensors, key=lambda s: s[0]):
            if isinstance(message, LidarScan):
                w.write_scan(message)
            else:
                w.write_image(message)
    return path


@pytest.fixture
def spies(monkeypatch: pytest.MonkeyPatch) -> SimpleNamespace:
    reorder = _HeapSpy(lambda entry: len(entry[2].data))
    writer = _HeapSpy(lambda entry: len(entry[6]))
    monkeypatch.setattr(read_module, "heapq", reorder)
    monkeypatch.setattr(write_module, "heapq", writer)
    return SimpleNamespace(reorder=reorder, writer=writer)


def test_disorder_beyond_the_reorder_window_completes_within_its_bounds(
    tmp_path: Path, spies: SimpleNamespace
) -> None:
    reorder = ReorderConfig(window_ns=300 * MS, max_messages=12, max_bytes=1 << 30)
    late_ns = 2 * reorder.window_ns
    peaks = []
    for frames in (20, 60):
        src = write_shuffled_log(tmp_path / f"in{frames}.mcap", frames, 4, late_ns)
        spies.reorder.peak = spies.writer.peak = 0
        report = annotate_log(
            src, tmp_path / f"out{frames}.mcap", PipelineConfig(detector="none", reorder=reorder)
        )
        assert report.frames == frames and not report.partial
        assert spies.reorder.peak <= reorder.max_messages + 1
        peaks.append((spies.reorder.peak, spies.writer.peak))
        with (tmp_path / f"out{frames}.mcap").open("rb") as f:
            summary = make_reader(f).get_summary()
        assert summary is not None and summary.statistics is not None
        counts = {
            c.topic: summary.statistics.channel_message_counts[i]
            for i, c in summary.channels.items()
        }
        assert counts["/camera/front/image"] == counts["/camera/front/image/depth"] == frames
        times = [m.log_time for _, _, m in read_messages(tmp_path / f"out{frames}.mcap")]
        assert times != sorted(times), "disordered beyond the window: it stays so, and completes"
    assert peaks[0] == peaks[1], "what is held does not grow with the log's length"
    assert 0 < peaks[1][1] < 60, "the writer holds a bounded window, not the log"


def test_frames_out_of_order_beyond_the_window_are_detected_not_tracked(tmp_path: Path) -> None:
    reorder = ReorderConfig(window_ns=300 * MS)
    src = write_shuffled_log(tmp_path / "in.mcap", 40, 4, 2 * reorder.window_ns)
    out = tmp_path / "out.mcap"
    report = annotate_log(src, out, PipelineConfig(reorder=reorder), detector=BlobDetector())
    stats = report.cameras["/camera/front/image"]
    assert stats.frames == 40 and 0 < stats.late < 40
    assert any("not tracked" in w for w in report.warnings)
    with out.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    counts = {
        c.topic: summary.statistics.channel_message_counts.get(i, 0)
        for i, c in summary.channels.items()
    }
    assert counts["/camera/front/image/pedestrians/detections"] == 40
    assert counts["/camera/front/image/pedestrians/tracks"] == 40 - stats.late


def test_the_reorder_window_holds_at_most_its_bytes(tmp_path: Path, spies: SimpleNamespace) -> None:
    src = write_shuffled_log(tmp_path / "in.mcap", 30, 3, 1_000 * MS)
    image_bytes = W * H * 3
    reorder = ReorderConfig(max_bytes=4 * image_bytes)
    report = annotate_log(
        src, tmp_path / "out.mcap", PipelineConfig(detector="none", reorder=reorder)
    )
    assert report.frames == 30
    largest = image_bytes + 1024  # an image message: its pixels and a header
    assert 0 < spies.reorder.peak_bytes <= reorder.max_bytes + largest


def traced_peak(work: Callable[[], object]) -> int:
    """Peak bytes allocated by Python (and numpy) while `work` runs."""
    tracemalloc.start()
    try:
        work()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


@pytest.fixture(scope="module")
def short_and_long(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """Logs of 40 and 160 frames in small chunks (so chunks do not dominate the memory)."""
    folder = tmp_path_factory.mktemp("lengths")
    return (
        write_log(folder / "short.mcap", frames=40, chunk_size=1 << 14),
        write_log(folder / "long.mcap", frames=160, chunk_size=1 << 14),
    )


def test_info_memory_does_not_grow_with_the_log(short_and_long: tuple[Path, Path]) -> None:
    short, long = short_and_long
    inspect_log(short, SyncConfig())  # imports and caches, outside the measure
    peaks = [traced_peak(partial(inspect_log, p, SyncConfig())) for p in (short, long)]
    assert peaks[1] < 1.25 * peaks[0], f"{peaks}: a 4x log takes no more memory"


def test_annotate_memory_does_not_grow_with_the_log(
    tmp_path: Path, short_and_long: tuple[Path, Path]
) -> None:
    short, long = short_and_long
    config = PipelineConfig(detector="none")
    annotate_log(short, tmp_path / "warm.mcap", config)
    peaks = [
        traced_peak(partial(annotate_log, p, tmp_path / f"{p.stem}.out.mcap", config))
        for p in (short, long)
    ]
    # what may differ: how full the output chunk being built is
    assert peaks[1] - peaks[0] < write_module.CHUNK_SIZE, f"{peaks}: a 4x log, the same"


def test_repeated_static_transforms_are_kept_once(tmp_path: Path) -> None:
    src = tmp_path / "in.mcap"
    static = [
        Transform(
            "base_link", "lidar_top", 0, np.array([0.0, 0, 1.8]), np.array([0.0, 0, 0, 1]), True
        )
    ]
    with SensorLogWriter(src, "foxglove") as w:
        for i in range(50):
            w.write_transforms("/tf_static", static, i * 100 * MS)
    survey = read_module.LogReader(src).survey()
    assert len(survey.transforms) == 1
