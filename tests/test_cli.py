"""The commands as a user meets them: exit codes, one-line errors, no partial output, --help."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from mcaptools.cli import annotate_app, app
from mcaptools.types import CameraCalibration
from tests.support.logs import H, W, write_log

runner = CliRunner(env={"COLUMNS": "200"})


def test_ped_annotate_writes_output_and_summary(tmp_path: Path) -> None:
    src = write_log(tmp_path / "in.mcap")
    result = runner.invoke(
        annotate_app, [str(src), str(tmp_path / "out.mcap"), "--detector", "none"]
    )
    assert result.exit_code == 0, result.output
    assert (tmp_path / "out.mcap").exists()
    assert "5 frames" in result.output and "/camera/front/image" in result.output


def test_quiet_prints_nothing(tmp_path: Path) -> None:
    src = write_log(tmp_path / "in.mcap")
    result = runner.invoke(
        annotate_app, [str(src), str(tmp_path / "out.mcap"), "--quiet", "--detector", "none"]
    )
    assert result.exit_code == 0
    assert result.output == ""


@pytest.mark.parametrize(
    ("make", "args", "message"),
    [
        ("missing", [], "no such file"),
        ("empty", [], "empty"),
        ("text", [], "not an MCAP file"),
        ("log", ["--lidar", "/nope"], "--lidar /nope is not a point-cloud topic"),
        ("same", [], "output is the input"),
    ],
)
def test_bad_input_exits_2_with_one_line(
    tmp_path: Path, make: str, args: list[str], message: str
) -> None:
    src = tmp_path / "in.mcap"
    if make == "empty":
        src.write_bytes(b"")
    elif make == "text":
        src.write_text("hello")
    elif make in ("log", "same"):
        write_log(src)
    out = src if make == "same" else tmp_path / "out.mcap"
    before = src.read_bytes() if src.exists() else None
    result = runner.invoke(annotate_app, [str(src), str(out), "--detector", "none", *args])
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0]
    assert "Traceback" not in result.output
    assert (src.read_bytes() if src.exists() else None) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == (["in.mcap"] if src.exists() else [])


def test_truncated_log_gives_frames_before_the_break_and_exit_3(tmp_path: Path) -> None:
    src = write_log(tmp_path / "in.mcap", frames=30, use_summary=False, chunk_size=1 << 14)
    data = src.read_bytes()
    src.write_bytes(data[: int(len(data) * 0.6)])
    out = tmp_path / "out.mcap"
    result = runner.invoke(annotate_app, [str(src), str(out), "--detector", "none"])
    assert result.exit_code == 3, result.output
    assert "unreadable after byte" in result.output
    frames = int(result.output.split(" frames,")[0].split()[-1])
    assert 15 <= frames < 30, "the frames before the break are processed"


def test_help_explains_every_option() -> None:
    result = runner.invoke(annotate_app, ["--help"])
    assert result.exit_code == 0
    for option in (
        "--camera",
        "--lidar",
        "--max-skew-ms",
        "--max-range",
        "--range-rows",
        "--range-cols",
        "--only-annotations",
        "--quiet",
    ):
        assert option in result.output
    top = runner.invoke(app, ["--help"])
    for command in ("simulate", "convert", "info"):
        assert command in top.output


def test_info_command(tmp_path: Path) -> None:
    src = write_log(tmp_path / "in.mcap")
    result = runner.invoke(app, ["info", str(src)])
    assert result.exit_code == 0, result.output
    assert "5 paired" in result.output and "/tf_static" in result.output


def test_info_gives_each_calibrations_focal_lengths_and_principal_point(tmp_path: Path) -> None:
    def calibrate(frame_id: str) -> CameraCalibration:
        K = np.array([[120.0, 0, 31.5], [0, 80.0, 23.5], [0, 0, 1]])
        return CameraCalibration(frame_id, W, H, K, np.hstack([K, np.zeros((3, 1))]))

    src = write_log(tmp_path / "in.mcap", calibrate=calibrate)
    result = runner.invoke(app, ["info", str(src)])
    assert result.exit_code == 0, result.output
    assert (
        "calibration /camera/front/camera_info: frame camera_front, 64x48, fx 120.0 fy 80.0 "
        "cx 31.5 cy 23.5" in result.output
    )


def test_console_scripts_run() -> None:
    bindir = Path(sys.executable).parent
    result = subprocess.run(
        [str(bindir / "ped-annotate"), "/nonexistent.mcap", "/tmp/x.mcap"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert result.returncode == 2
    assert result.stderr.strip() == "error: /nonexistent.mcap: no such file"
