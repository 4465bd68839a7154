"""`mcaptools batch`: many logs, local workers or Ray; skips what is done, survives failures."""

from __future__ import annotations

import multiprocessing
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from typer.testing import CliRunner

from mcaptools.batch import (
    BatchReport,
    Job,
    LogResult,
    default_workers,
    expand_inputs,
    is_up_to_date,
    plan_jobs,
    run_batch,
)
from mcaptools.cli import annotate_app, app
from mcaptools.errors import UsageError
from mcaptools.io.record import RESULT_NAME, read_run_records
from mcaptools.pipeline import PipelineConfig
from tests.support.killed import killed_writer
from tests.support.logs import write_log

runner = CliRunner(env={"COLUMNS": "200"})
MCAPTOOLS = Path(sys.executable).parent / "mcaptools"
DEPTH_ONLY = PipelineConfig(detector="none")


def _logs(folder: Path, frames: tuple[int, ...] = (3, 4, 5)) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    return [write_log(folder / f"log{i}.mcap", frames=n) for i, n in enumerate(frames)]


def _batch(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(MCAPTOOLS), "batch", *args], capture_output=True, text=True, check=False
    )


def _temporary(out: Path) -> list[str]:
    return sorted(p.name for p in out.iterdir() if p.name.startswith("."))


def _start_batch(
    folder: Path, out: Path, workers: int, first: str, writing: int = 0
) -> subprocess.Popen[str]:
    """A depth-only batch over `folder` in its own process group, returned once the output
    of log `first` exists and `writing` logs have their temporary files (or after 60 s)."""
    options = ["--out-dir", str(out), "--workers", str(workers), "--detector", "none"]
    proc = subprocess.Popen(
        [str(MCAPTOOLS), "batch", str(folder), *options],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if (out / first).exists() and len(_temporary(out)) >= writing:
            break
        time.sleep(0.02)
    return proc


def _statuses(report: BatchReport) -> list[str]:
    return [r.status for r in report.results]


def test_expand_inputs_takes_paths_folders_and_globs_once_each(tmp_path: Path) -> None:
    a, b, c = _logs(tmp_path / "day", (2, 2, 2))
    (tmp_path / "day" / "notes.txt").write_text("not a log")
    deep = _logs(tmp_path / "day" / "sub", (2,))[0]
    assert expand_inputs([str(tmp_path / "day")]) == [a, b, c]
    assert expand_inputs([str(tmp_path / "day" / "**" / "*.mcap")]) == [a, b, c, deep]
    assert expand_inputs([str(b), str(tmp_path / "day" / "log*.mcap")]) == [b, a, c]
    with pytest.raises(UsageError, match="matches no file"):
        expand_inputs([str(tmp_path / "*.bag")])
    with pytest.raises(UsageError, match="no such file"):
        expand_inputs([str(tmp_path / "missing.mcap")])


def test_plan_names_outputs_after_inputs_and_refuses_clashes(tmp_path: Path) -> None:
    (tmp_path / "x").mkdir()
    (tmp_path / "y").mkdir()
    a = write_log(tmp_path / "x" / "drive.mcap")
    b = write_log(tmp_path / "y" / "drive.mcap")
    jobs = plan_jobs([a], tmp_path / "out" / "new")
    assert jobs == [Job(a, tmp_path / "out" / "new" / "drive.mcap")]
    assert (tmp_path / "out" / "new").is_dir()
    with pytest.raises(UsageError, match="would both write"):
        plan_jobs([a, b], tmp_path / "out")
    with pytest.raises(UsageError, match="own folder"):
        plan_jobs([a], tmp_path / "x")


def test_local_workers_annotate_like_ped_annotate_and_skip_what_is_done(
    tmp_path: Path,
) -> None:
    logs = _logs(tmp_path / "in")
    out = tmp_path / "out"
    first = _batch(*map(str, logs), "--out-dir", str(out), "--workers", "2", "--detector", "none")
    assert first.returncode == 0, first.stderr
    assert "Traceback" not in first.stderr
    for log in logs:
        single = tmp_path / f"single_{log.name}"
        result = runner.invoke(annotate_app, [str(log), str(single), "-q", "--detector", "none"])
        assert result.exit_code == 0, result.output
        assert (out / log.name).read_bytes() == single.read_bytes()
    assert "done" in first.stdout and "12" in first.stdout  # 3 + 4 + 5 frames in the table
    stamps = {p: p.stat().st_mtime_ns for p in out.iterdir()}

    again = _batch(str(tmp_path / "in"), "--out-dir", str(out), "--detector", "none")
    assert again.returncode == 0, again.stderr
    assert again.stderr.count("skipped:") == 3
    assert {p: p.stat().st_mtime_ns for p in out.iterdir()} == stamps

    forced = _batch(str(logs[0]), "--out-dir", str(out), "--detector", "none", "--force")
    assert forced.returncode == 0 and "done:" in forced.stderr
    assert (out / logs[0].name).stat().st_mtime_ns != stamps[out / logs[0].name]


def test_up_to_date_needs_same_input_options_and_version(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    log = write_log(tmp_path / "a.mcap", frames=3)
    job = Job(log, tmp_path / "out" / "a.mcap")
    (tmp_path / "out").mkdir()
    assert not is_up_to_date(job, DEPTH_ONLY)
    assert _statuses(run_batch([job], DEPTH_ONLY, workers=1)) == ["done"]
    assert is_up_to_date(job, DEPTH_ONLY)
    assert read_run_records(job.output_path)[RESULT_NAME] == {"status": "done", "lost": ""}
    assert not is_up_to_date(job, PipelineConfig(detector="none", depth_max_range_m=40.0))
    monkeypatch.setattr("mcaptools.io.record.__version__", "99.0")
    assert not is_up_to_date(job, DEPTH_ONLY)
    monkeypatch.undo()
    assert is_up_to_date(job, DEPTH_ONLY)
    write_log(log, frames=4)  # the same name, another recording
    assert not is_up_to_date(job, DEPTH_ONLY)
    job.output_path.write_bytes(b"not an mcap")  # a foreign file is redone, not trusted
    assert not is_up_to_date(job, DEPTH_ONLY)


def test_a_failing_log_is_reported_and_the_others_go_on(tmp_path: Path) -> None:
    good = _logs(tmp_path / "in", (3, 3))
    (tmp_path / "in" / "broken.mcap").write_text("hello")
    truncated = write_log(tmp_path / "in" / "short.mcap", frames=6, chunk_size=4096)
    data = truncated.read_bytes()
    truncated.write_bytes(data[: len(data) * 2 // 3])
    out = tmp_path / "out"
    result = _batch(str(tmp_path / "in"), "--out-dir", str(out), "--detector", "none")
    assert result.returncode == 1, result.stderr
    assert "Traceback" not in result.stderr
    assert f"error: {tmp_path / 'in' / 'broken.mcap'}: not an MCAP file" in result.stderr
    assert f"warning: {truncated}: unreadable after byte" in result.stderr
    assert "frames before the break were processed" in result.stderr
    assert sorted(p.name for p in out.iterdir()) == sorted([*(g.name for g in good), "short.mcap"])

    only_partial = _batch(str(truncated), "--out-dir", str(out), "--detector", "none", "--force")
    assert only_partial.returncode == 3, only_partial.stderr
    kept = _batch(str(truncated), "--out-dir", str(out), "--detector", "none")
    assert kept.returncode == 3, "a skipped partial output is still partial"
    assert "skipped:" in kept.stderr and "earlier run, which found: unreadable after byte" in (
        kept.stderr
    )


def test_a_dead_worker_fails_only_its_log(tmp_path: Path) -> None:
    """A worker killed mid-log (say by the OOM killer) costs that log, not the batch."""
    logs = _logs(tmp_path / "in", (60, 3, 3))
    jobs = plan_jobs(logs, tmp_path / "out")
    killed: list[int] = []

    def kill_first(index: int, done: int, total: int) -> None:
        if index == 0 and not killed and done < total:
            for child in multiprocessing.active_children():
                os.kill(child.pid or 0, signal.SIGKILL)
                killed.append(child.pid or 0)

    config = PipelineConfig(detector="none")
    report = run_batch(jobs, config, workers=1, on_frames=kill_first)
    assert killed, "the first log finished before it could be killed"
    assert _statuses(report) == ["failed", "done", "done"]
    assert "killed by signal 9" in report.results[0].message
    assert not jobs[0].output_path.exists()
    rerun = run_batch(jobs, config, workers=2)
    assert _statuses(rerun) == ["done", "skipped", "skipped"]
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == sorted(p.name for p in logs)


def test_interrupted_batch_resumes_with_what_is_left(tmp_path: Path) -> None:
    logs = _logs(tmp_path / "in", (3, 300, 300, 300))
    out = tmp_path / "out"
    proc = _start_batch(tmp_path / "in", out, 1, logs[0].name)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 1, stderr
    assert "interrupted after" in stderr and "rerun the same command" in stderr
    assert "Traceback" not in stderr
    done = sorted(p.name for p in out.iterdir())
    assert logs[0].name in done and len(done) < len(logs)
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temporary file

    rest = _batch(str(tmp_path / "in"), "--out-dir", str(out), "--detector", "none")
    assert rest.returncode == 0, rest.stderr
    assert rest.stderr.count("skipped:") == len(done)
    assert rest.stderr.count("done:") == len(logs) - len(done)


def test_a_batch_killed_outright_is_finished_by_a_rerun(tmp_path: Path) -> None:
    """SIGKILL of the batch and its workers (the OOM killer, a node lost): the rerun removes
    what the killed runs left, keeps what they finished, and does the rest, byte for byte."""
    logs = _logs(tmp_path / "in", (3, 600, 600, 600))
    out = tmp_path / "out"
    proc = _start_batch(tmp_path / "in", out, 2, logs[0].name, writing=2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.communicate()
    assert _temporary(out), "the kill landed while no worker was writing"
    finished = {p.name for p in out.iterdir() if not p.name.startswith(".")}
    assert logs[0].name in finished and len(finished) < len(logs)

    rest = _batch(str(tmp_path / "in"), "--out-dir", str(out), "--detector", "none")
    assert rest.returncode == 0, rest.stderr
    assert rest.stderr.count("skipped:") == len(finished)
    assert sorted(p.name for p in out.iterdir()) == sorted(log.name for log in logs)
    single = tmp_path / "single.mcap"
    result = runner.invoke(annotate_app, [str(logs[-1]), str(single), "-q", "--detector", "none"])
    assert result.exit_code == 0, result.output
    assert (out / logs[-1].name).read_bytes() == single.read_bytes()


def test_a_rerun_removes_what_a_killed_run_left_beside_a_log_it_skips(tmp_path: Path) -> None:
    """A killed `--force` rerun leaves a temporary file beside an output that is up to date:
    the next run, which skips that log, removes it all the same."""
    logs = _logs(tmp_path / "in")
    jobs = plan_jobs(logs, tmp_path / "out")
    assert _statuses(run_batch(jobs, DEPTH_ONLY, workers=1)) == ["done", "done", "done"]
    proc, partial = killed_writer(jobs[1].output_path)
    proc.wait()
    again = run_batch(jobs, DEPTH_ONLY, workers=1)
    assert _statuses(again) == ["skipped", "skipped", "skipped"]
    assert not partial.exists()
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [log.name for log in logs]


def test_batch_runs_the_detector_in_its_workers(tmp_path: Path) -> None:
    (tmp_path / "in").mkdir()
    log = write_log(tmp_path / "in" / "blob.mcap", frames=3, blob=(20, 10, 36, 44))
    loose = write_log(tmp_path / "in" / "no_tf.mcap", frames=2, with_transforms=False)
    jobs = plan_jobs([log, loose], tmp_path / "out")
    report = run_batch(jobs, PipelineConfig(), workers=1)
    assert _statuses(report) == ["done", "done"], report.results[0].message
    assert report.results[0].frames == 3 and report.results[0].warnings == ()
    (warning,) = report.results[1].warnings  # what ped-annotate would have warned
    assert "no transform from frame 'lidar_top'" in warning and "camera alone" in warning
    with jobs[0].output_path.open("rb") as f:
        topics = [c.topic for _, c, _ in make_reader(f).iter_messages()]
    assert topics.count("/camera/front/image/pedestrians/detections") == 3


def test_bad_usage_exits_2(tmp_path: Path) -> None:
    result = runner.invoke(app, ["batch", str(tmp_path / "*.mcap"), "--out-dir", str(tmp_path)])
    assert result.exit_code == 2
    assert result.output.strip().startswith("error: ") and "matches no file" in result.output


def test_ray_started_in_the_test_runs_one_task_per_log(tmp_path: Path) -> None:
    ray = pytest.importorskip("ray", reason="Ray is the cluster extra: pip install '.[cluster]'")
    logs = _logs(tmp_path / "in")
    (tmp_path / "in" / "broken.mcap").write_text("hello")
    jobs = plan_jobs(expand_inputs([str(tmp_path / "in")]), tmp_path / "out")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        frames: list[tuple[int, int, int]] = []
        report = run_batch(
            jobs, DEPTH_ONLY, ray_address="auto", on_frames=lambda *e: frames.append(e)
        )
        assert ray.is_initialized()  # the batch leaves a Ray it did not start running
    finally:
        ray.shutdown()
    assert _statuses(report) == ["failed", "done", "done", "done"]
    assert "not an MCAP" in report.results[0].message
    assert {(i, d) for i, d, t in frames if d == t} == {(1, 3), (2, 4), (3, 5)}
    local = run_batch(plan_jobs(logs, tmp_path / "local"), DEPTH_ONLY, workers=1)
    assert all(isinstance(r, LogResult) and r.status == "done" for r in local.results)
    for log in logs:
        assert (tmp_path / "out" / log.name).read_bytes() == (
            tmp_path / "local" / log.name
        ).read_bytes()


def test_cli_ray_local_starts_a_private_ray(tmp_path: Path) -> None:
    pytest.importorskip("ray", reason="Ray is the cluster extra: pip install '.[cluster]'")
    logs = _logs(tmp_path / "in", (3, 3))
    out = tmp_path / "out"
    args = ("--out-dir", str(out), "--detector", "none", "--ray", "local", "--workers", "2")
    result = _batch(str(tmp_path / "in"), *args)
    assert result.returncode == 0, result.stderr
    assert "Traceback" not in result.stderr
    assert sorted(p.name for p in out.iterdir()) == [log.name for log in logs]


def test_default_workers_fit_the_cores_and_the_free_memory(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1, 2, 3}, raising=False)
    monkeypatch.setattr("mcaptools.detect.runtime.cgroup_cpu_quota", lambda: None)
    monkeypatch.setattr("mcaptools.batch._available_memory", lambda: 64 << 30)
    assert default_workers(PipelineConfig(), jobs=100) == 4  # the cores
    assert default_workers(PipelineConfig(), jobs=3) == 3  # never more than the logs
    monkeypatch.setattr("mcaptools.batch._available_memory", lambda: 5 << 29)  # 2.5 GiB
    assert default_workers(PipelineConfig(), jobs=100) == 2  # 1 GiB a detecting worker
    assert default_workers(DEPTH_ONLY, jobs=100) == 4  # 0.5 GiB a depth-only worker
    monkeypatch.setattr("mcaptools.batch._available_memory", lambda: 1 << 28)
    assert default_workers(PipelineConfig(), jobs=100) == 1  # at least one


def test_a_rerun_with_nothing_to_do_starts_no_worker(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Done logs and a file that is not MCAP are settled in the parent: no worker process
    (a torch import, a detector load) for either, the broken file named."""
    logs = _logs(tmp_path / "in")
    first = run_batch(plan_jobs(logs, tmp_path / "out"), DEPTH_ONLY, workers=1)
    assert _statuses(first) == ["done", "done", "done"]
    broken = tmp_path / "in" / "notes.mcap"
    broken.write_text("not a log")

    def no_worker(*args: object) -> None:
        raise AssertionError("a worker was started")

    monkeypatch.setattr("mcaptools.batch._run_local", no_worker)
    jobs = plan_jobs([*logs, broken], tmp_path / "out")
    again = run_batch(jobs, DEPTH_ONLY)
    assert _statuses(again) == ["skipped", "skipped", "skipped", "failed"]
    assert f"{broken}: not an MCAP file" in again.results[3].message
