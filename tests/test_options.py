"""Every option of ped-annotate reaches the run: the `PipelineConfig` that `pipeline_config`
makes of it, the run record the output keeps (metadata "ped-annotate", the config as JSON),
and what the output holds (the sample log annotated through the command line)."""

from __future__ import annotations

import inspect
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from typer.testing import CliRunner

from mcaptools.cli import annotate_app
from mcaptools.cli.options import (
    DepthDetectorChoice,
    Device,
    EngineChoice,
    FusionChoice,
    GuidedTilesChoice,
    ModelLayoutChoice,
    OutputEncodingChoice,
    StackChoice,
    pipeline_config,
)
from mcaptools.io.decode import plain_image
from mcaptools.io.read import LogReader, RawMessage
from mcaptools.types import BoxesMessage, CameraFrame, ImageHeader, LidarScan
from tests.conftest import SAMPLE_LOGS
from tests.support.logs import write_log

DAY = SAMPLE_LOGS / "day_foxglove.mcap"
CAMERA = "/camera/front/image"
LIDAR = "/lidar/top/points"
MS = 1_000_000

OPTIONS: dict[str, tuple[list[str], Any, dict[str, Any]]] = {
    # option: (on the command line, as pipeline_config takes it, {field of the config as its
    # JSON record has it: the value it must hold}); every value is not the option's default
    "camera": (["--camera", CAMERA], [CAMERA], {"cameras": [CAMERA]}),
    "lidar": (["--lidar", LIDAR], LIDAR, {"lidar": LIDAR}),
    "max_skew_ms": (["--max-skew-ms", "12.5"], 12.5, {"sync.max_skew_ns": 12_500_000}),
    "max_range": (["--max-range", "30"], 30.0, {"depth_max_range_m": 30.0}),
    "range_rows": (["--range-rows", "16"], 16, {"range_rows": 16}),
    "range_cols": (["--range-cols", "256"], 256, {"range_cols": 256}),
    "only_annotations": (["--only-annotations"], True, {"only_annotations": True}),
    "output_encoding": (
        ["--output-encoding", "ros2"],
        OutputEncodingChoice.ros2,
        {"output_encoding": "ros2"},
    ),
    "detector": (["--detector", "none"], "none", {"detector": "none"}),
    "device": (["--device", "cpu"], Device.cpu, {"detector_config.device": "cpu"}),
    "engine": (["--engine", "torch"], EngineChoice.torch, {"detector_config.engine": "torch"}),
    "min_score": (["--min-score", "0.45"], 0.45, {"detector_config.min_score": 0.45}),
    "score_calibration": (
        ["--score-calibration", "none"],
        "none",
        {"detector_config.calibration": "none"},
    ),
    "person_class": (["--person-class", "3"], 3, {"person_class": 3}),
    "model_layout": (
        ["--model-layout", "yolox"],
        ModelLayoutChoice.yolox,
        {"detector_config.model_layout": "yolox"},
    ),
    "tile": (["--tile", "256"], "256", {"fusion.tile.tile_px": 256}),
    "fusion": (["--fusion", "naive"], FusionChoice.naive, {"fusion.fusion": "naive"}),
    "stack": (["--stack", "batch"], StackChoice.batch, {"fusion.stack": "batch"}),
    "depth_detector": (
        ["--depth-detector", "geometric"],
        DepthDetectorChoice.geometric,
        {"fusion.depth_detector": "geometric"},
    ),
    "guided_tiles": (
        ["--guided-tiles", "seen"],
        GuidedTilesChoice.seen,
        {"guided.tiles": "seen"},
    ),
    "track_lag": (["--track-lag", "0"], 0, {"track_lag": 0}),
}
PARAMETERS = list(inspect.signature(pipeline_config).parameters)
"""The options, from the signature that declares them: a new one is tested here at once."""

runner = CliRunner()


def flat(tree: Any, prefix: str = "") -> dict[str, Any]:
    """{dotted field path: value} of a config's JSON form."""
    if not isinstance(tree, dict):
        return {prefix: tree}
    out: dict[str, Any] = {}
    for key, value in tree.items():
        out |= flat(value, f"{prefix}{key}." if isinstance(value, dict) else f"{prefix}{key}")
    return out


def as_json(config: Any) -> dict[str, Any]:
    return flat(json.loads(json.dumps(config.to_dict())))


def run_record(path: Path) -> dict[str, Any]:
    with path.open("rb") as f:
        meta = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
    return flat(json.loads(meta["ped-annotate"]["config"]))


def annotate(src: Path, out: Path, *args: str) -> Path:
    result = runner.invoke(annotate_app, [str(src), str(out), "--quiet", *args])
    assert result.exit_code == 0, result.output
    return out


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """The run record of ped-annotate given every option at once, on a small log."""
    work = tmp_path_factory.mktemp("options")
    src = write_log(work / "in.mcap", frames=2)
    args = [arg for name in PARAMETERS if name in OPTIONS for arg in OPTIONS[name][0]]
    return run_record(annotate(src, work / "out.mcap", *args))


def test_every_option_has_a_value_to_test() -> None:
    assert sorted(OPTIONS) == sorted(PARAMETERS)


@pytest.mark.parametrize("name", PARAMETERS)
def test_an_option_reaches_the_config_and_the_run_record(
    name: str, recorded: dict[str, Any]
) -> None:
    if name not in OPTIONS:
        pytest.fail(f"pipeline_config's option {name!r} has no value in OPTIONS to test it with")
    _, value, want = OPTIONS[name]
    default, given = as_json(pipeline_config()), as_json(pipeline_config(**{name: value}))
    assert {k: v for k, v in given.items() if default.get(k) != v} == want
    assert {k: recorded[k] for k in want} == want


# -- what each option changes in what ped-annotate writes, on the day sample ----------------


def stamps(path: Path) -> dict[str, list[int]]:
    """The header stamps of the camera frames and of the scans of a log."""
    reader = LogReader(path)
    reader.survey()
    out: dict[str, list[int]] = {"camera": [], "lidar": []}
    for item in reader.stream():
        if isinstance(item, RawMessage):
            decoded = reader.decode(item)
            if isinstance(decoded, CameraFrame | ImageHeader):
                out["camera"].append(decoded.stamp_ns)
            elif isinstance(decoded, LidarScan):
                out["lidar"].append(decoded.stamp_ns)
    return out


def images(path: Path, topic: str) -> list[np.ndarray]:
    """The images of a new channel: depth ones as metres, colour ones as rgb."""
    out = []
    with path.open("rb") as f:
        for _, channel, message in make_reader(f).iter_messages(topics=[topic]):
            image = plain_image(channel.message_encoding, message.data)
            pixels = image.depth() if image.encoding == "32FC1" else image.rgb()
            assert pixels is not None
            out.append(pixels)
    return out


def tracks_by_frame(path: Path) -> list[set[int]]:
    """The track ids each frame's tracks message reports."""
    reader = LogReader(path)
    reader.survey()
    out = []
    for item in reader.stream():
        channel = reader.channel(item.channel_id) if isinstance(item, RawMessage) else None
        if channel is not None and channel.topic == f"{CAMERA}/pedestrians/tracks":
            decoded = reader.decode(item)
            assert isinstance(decoded, BoxesMessage)
            out.append({int(t) for t in decoded.boxes.track_id})
    return out


def test_max_skew_pairs_only_the_frames_with_a_scan_that_close(tmp_path: Path) -> None:
    """A frame gets a depth image only when a scan is stamped within --max-skew-ms of it: the
    day sample's skews are 0.1-6.4 ms, so 4 ms pairs some of its frames, not all."""
    max_skew_ms = 4.0
    sensors = stamps(DAY)
    paired = [
        min(abs(scan - cam) for scan in sensors["lidar"]) <= max_skew_ms * MS
        for cam in sensors["camera"]
    ]
    assert 0 < sum(paired) < len(paired), "the sample's skews straddle the limit"
    out = annotate(
        DAY, tmp_path / "out.mcap", "--detector", "none", "--max-skew-ms", str(max_skew_ms)
    )
    assert len(images(out, f"{CAMERA}/depth")) == sum(paired)


def test_max_range_leaves_farther_returns_out_of_the_range_image_and_rescales_the_colours(
    tmp_path: Path,
) -> None:
    """With --max-range 20 a range image keeps the cells whose nearest return is within 20 m
    (each with the same range) and loses the others; the camera's depth stays, coloured on
    a 20 m scale instead of 80 m."""
    far = annotate(DAY, tmp_path / "far.mcap", "--detector", "none")
    near = annotate(DAY, tmp_path / "near.mcap", "--detector", "none", "--max-range", "20")
    ranges = images(far, f"{LIDAR}/range_image")
    assert any((r > 20).any() for r in ranges), "the sample has returns beyond 20 m"
    for a, b in zip(ranges, images(near, f"{LIDAR}/range_image"), strict=True):
        np.testing.assert_array_equal(b, np.where(a <= 20, a, 0))
    depth_far, depth_near = images(far, f"{CAMERA}/depth"), images(near, f"{CAMERA}/depth")
    for a, b in zip(depth_far, depth_near, strict=True):
        np.testing.assert_array_equal(a, b)
    colour_far = images(far, f"{CAMERA}/depth_color")
    colour_near = images(near, f"{CAMERA}/depth_color")
    assert len(colour_far) == len(colour_near) == len(depth_far) > 0
    for a, b in zip(colour_far, colour_near, strict=True):
        assert not np.array_equal(a, b)


def test_range_rows_and_cols_size_the_range_image(tmp_path: Path) -> None:
    out = annotate(
        DAY,
        tmp_path / "out.mcap",
        "--detector",
        "none",
        "--range-rows",
        "16",
        "--range-cols",
        "256",
    )
    ranges = images(out, f"{LIDAR}/range_image")
    assert len(ranges) == 16 and {r.shape for r in ranges} == {(16, 256)}


def test_track_lag_reports_a_track_from_an_earlier_frame(tmp_path: Path) -> None:
    """With --track-lag 2 every track a frame reports without the lag is reported there too,
    and a track confirmed within two frames of its birth is reported from an earlier frame
    than without (the bundled detector on the day sample)."""
    lagged = tracks_by_frame(annotate(DAY, tmp_path / "lag2.mcap", "--track-lag", "2"))
    unlagged = tracks_by_frame(annotate(DAY, tmp_path / "lag0.mcap", "--track-lag", "0"))
    assert len(lagged) == len(unlagged) == 16
    assert all(a <= b for a, b in zip(unlagged, lagged, strict=True))

    def first_frames(frames: list[set[int]]) -> dict[int, int]:
        return {t: min(k for k, f in enumerate(frames) if t in f) for t in set().union(*frames)}

    first_lagged, first_unlagged = first_frames(lagged), first_frames(unlagged)
    assert first_lagged.keys() == first_unlagged.keys()
    assert any(first_lagged[t] < first_unlagged[t] for t in first_lagged)
