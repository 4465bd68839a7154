"""The commands as a user meets them: exit codes, one-line errors, no partial output, --help."""

from __future__ import annotations

import inspect
import json
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import typer
from mcap.reader import make_reader
from typer.testing import CliRunner

from mcaptools.cli import annotate_app, app
from mcaptools.cli.options import PIPELINE_GROUPS
from mcaptools.cli.tools import simulate
from mcaptools.sim import SimConfig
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


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--detector", "yolo.onnx"], "only for the bundled detector (--detector ssdlite)"),
        (["--device", "cuda"], "the int8 graph runs on CPU only; use --device cpu"),
    ],
)
def test_the_int8_engine_refuses_what_it_cannot_run_in_one_line(
    tmp_path: Path, args: list[str], message: str
) -> None:
    src = write_log(tmp_path / "in.mcap", frames=2)
    (tmp_path / "yolo.onnx").write_bytes(b"a model of your own")
    result = runner.invoke(
        annotate_app,
        [str(src), str(tmp_path / "out.mcap"), "--engine", "onnxruntime-int8", *args],
        catch_exceptions=False,
    )
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --engine onnxruntime-int8")
    assert message in lines[0]
    assert not (tmp_path / "out.mcap").exists()


def test_the_int8_engine_annotates(tmp_path: Path) -> None:
    src = write_log(tmp_path / "in.mcap", frames=2)
    out = tmp_path / "out.mcap"
    result = runner.invoke(
        annotate_app, [str(src), str(out), "--quiet", "--engine", "onnxruntime-int8"]
    )
    assert result.exit_code == 0, result.output
    assert out.exists()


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
    for command in ("simulate", "convert", "info", "layout"):
        assert command in top.output


def help_sections(text: str) -> dict[str, dict[str, str]]:
    """{section title: {option or argument: its help}} of a command's plain --help."""
    sections: dict[str, dict[str, str]] = {}
    entries: dict[str, str] = {}
    names: list[str] = []
    for line in text.splitlines():
        if re.fullmatch(r"[A-Z][\w ]*:", line):
            entries = sections.setdefault(line[:-1], {})
        elif line.startswith("  ") and not line.startswith("   ") and sections:
            name, _, rest = line.strip().partition("  ")
            names = re.findall(r"(?<![\w-])--?[a-z][\w-]*", name) or [name.split()[0]]
            for n in names:
                entries[n] = rest.strip()
        elif line.strip() and names:
            for n in names:
                entries[n] += " " + line.strip()
    return sections


def test_every_ped_annotate_option_is_in_a_named_group_in_order() -> None:
    result = runner.invoke(annotate_app, ["--help"])
    assert result.exit_code == 0
    sections = help_sections(result.output)
    assert list(sections) == ["Arguments", *PIPELINE_GROUPS], "the groups, in this order"
    grouped = {name for group in PIPELINE_GROUPS for name in sections[group]}
    command = typer.main.get_command(annotate_app)
    options = {opt for p in command.params if p.param_type_name == "option" for opt in p.opts}
    assert options and options | {"--help"} == grouped, "every option in one of the groups"
    assert "--stack" in sections["Fusion"] and "--track-lag" in sections["Tracking"]
    assert "Only with --depth-detector image" in sections["Fusion"]["--stack"]
    assert "[default: vertical]" in sections["Fusion"]["--stack"]


SCREEN_LINES = 64
"""The most lines a command's --help takes at 100 columns: a terminal screen."""
COMMANDS = [
    [],
    ["simulate"],
    ["detect"],
    ["calibrate"],
    ["quantize"],
    ["info"],
    ["eval"],
    ["export"],
    ["layout"],
    ["batch"],
    ["convert", "kitti"],
    ["convert", "nuscenes"],
    ["convert", "mot"],
]


def help_at(command: list[str], columns: int, monkeypatch: pytest.MonkeyPatch) -> str:
    """The --help of `mcaptools COMMAND...` (of ped-annotate for []) on a terminal `columns`
    wide (CliRunner would lay it out at 80)."""
    monkeypatch.setenv("COLUMNS", str(columns))
    cmd = typer.main.get_command(app if command else annotate_app)
    ctx = cmd.make_context("mcaptools" if command else "ped-annotate", [], resilient_parsing=True)
    for name in command:
        cmd = cmd.get_command(ctx, name)  # type: ignore[attr-defined]
        ctx = cmd.make_context(name, [], parent=ctx, resilient_parsing=True)
    return cmd.get_help(ctx)


@pytest.mark.parametrize("command", COMMANDS, ids=lambda c: " ".join(c) or "ped-annotate")
def test_every_commands_help_fits_a_screen(
    command: list[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    lines = help_at(command, 100, monkeypatch).splitlines()
    assert len(lines) <= SCREEN_LINES and max(map(len, lines)) <= 100


def test_calibrate_offers_no_detector_none_and_refuses_it_in_one_line(tmp_path: Path) -> None:
    sections = help_sections(runner.invoke(app, ["calibrate", "--help"]).output)
    offered = sections["Detection"]["--detector"]
    assert "ssdlite" in offered and "none" not in offered
    src, out = write_log(tmp_path / "in.mcap", frames=2), tmp_path / "cal.json"
    result = runner.invoke(app, ["calibrate", str(src), "--out", str(out), "--detector", "none"])
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --detector none: calibrating")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.mcap"]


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


@pytest.mark.parametrize(("max_skew_ms", "paired"), [("2.9", 0), ("3.1", 5), (None, 5)])
def test_info_pairs_the_frames_within_max_skew_ms(
    tmp_path: Path, max_skew_ms: str | None, paired: int
) -> None:
    """The test log's frames are 3 ms after their scans (the default limit is 50 ms)."""
    src = write_log(tmp_path / "in.mcap")
    args = [] if max_skew_ms is None else ["--max-skew-ms", max_skew_ms]
    result = runner.invoke(app, ["info", str(src), *args])
    assert result.exit_code == 0, result.output
    assert f"5 frames, {paired} paired, {5 - paired} unpaired" in result.output


SIMULATE: dict[str, tuple[list[str], Any]] = {
    # option: (on the command line, not its default; the value the log's record must hold)
    "seed": (["--seed", "7"], 7),
    "frames": (["--frames", "2"], 2),
    "rate_hz": (["--rate-hz", "2"], 2.0),
    "lighting": (["--lighting", "night"], "night"),
    "encoding": (["--encoding", "ros2"], "ros2"),
    "pedestrians": (["--pedestrians", "2"], 2),
    "width": (["--width", "96"], 96),
    "height": (["--height", "40"], 40),
    "hfov_deg": (["--hfov-deg", "60"], 60.0),
    "jpeg_quality": (["--jpeg-quality", "50"], 50),
}
SIMULATE_OPTIONS = [n for n in inspect.signature(simulate).parameters if n != "output_path"]


@pytest.fixture(scope="module")
def simulated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A log of mcaptools simulate given every option at once."""
    out = tmp_path_factory.mktemp("simulate") / "sim.mcap"
    args = [arg for name in SIMULATE_OPTIONS if name in SIMULATE for arg in SIMULATE[name][0]]
    result = runner.invoke(app, ["simulate", str(out), *args])
    assert result.exit_code == 0, result.output
    return out


@pytest.mark.parametrize("name", SIMULATE_OPTIONS)
def test_every_simulate_option_reaches_the_logs_record(name: str, simulated: Path) -> None:
    if name not in SIMULATE:
        pytest.fail(f"simulate's option {name!r} has no value in SIMULATE to test it with")
    _, value = SIMULATE[name]
    assert getattr(SimConfig(), name) != value
    with simulated.open("rb") as f:
        meta = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
    assert json.loads(meta["mcaptools.simulate"]["config"])[name] == value


def test_a_simulated_camera_has_the_size_and_field_of_view_asked_for(simulated: Path) -> None:
    """96 px across 60 degrees: fx = fy = 48 / tan(30 deg) = 83.1 px, in 2 frames."""
    result = runner.invoke(app, ["info", str(simulated)])
    assert result.exit_code == 0, result.output
    assert "96x40, fx 83.1 fy 83.1 cx 47.5 cy 19.5" in result.output
    assert "2 frames, 2 paired" in result.output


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


@pytest.mark.parametrize("rate", ["0", "150"])
def test_simulate_refuses_a_rate_out_of_range_in_one_line(tmp_path: Path, rate: str) -> None:
    out = tmp_path / "sim.mcap"
    result = runner.invoke(app, ["simulate", str(out), "--rate-hz", rate, "--frames", "1"])
    assert result.exit_code == 2, result.output
    assert "rate_hz must be in (0, 100.0]" in result.output
    assert "Traceback" not in result.output and not out.exists()
