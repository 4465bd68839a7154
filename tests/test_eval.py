"""`mcaptools eval` end to end: a log made here (figures by hand) and the day sample log
after ped-annotate (figures against the counts computed directly from the log's boxes)."""

from __future__ import annotations

import inspect
import itertools
import json
import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from typer.testing import CliRunner

from mcaptools.cli import app
from mcaptools.eval.frames import FrameConfig, choose_frames
from mcaptools.eval.matching import count, match_frame
from mcaptools.eval.mot import TrackFrame, evaluate
from mcaptools.eval.mrfppi import curve_from_scores
from mcaptools.eval.plots import PlotConfig, plot_mr_fppi
from mcaptools.eval.report import (
    FRAMES_DIR,
    PLOT_NAME,
    EvalConfig,
    _camera,
    _overall,
    by_source,
    by_source_line,
    evaluate_log,
    misses_line,
    table_rows,
    write_report,
)
from mcaptools.eval.truth import ignored
from mcaptools.fuse import FusionConfig
from mcaptools.io.sensorlog import SensorLogWriter
from mcaptools.pipeline import PipelineConfig, annotate_log
from mcaptools.track.tracker import TrackerConfig
from mcaptools.types import Boxes, BoxesMessage, BoxSource, CameraFrame, LidarScan, Transform
from tests.conftest import SAMPLE_LOGS
from tests.support.digest import boxes_messages
from tests.support.doubles import BlobDetector
from tests.support.logs import MS, OPTICAL, H, W, calibration, wall_points, write_log

runner = CliRunner(env={"COLUMNS": "200"})
CAM = "/camera/front/image"
FRAMES = 6
BLOBS = [(5, 5, 20, 40), (30, 5, 38, 40), (45, 5, 60, 40)]
"""A person the truth has, a false positive, and a box on a distractor."""
TRUTH = np.array([[5.0, 5, 20, 40], [22, 8, 28, 44], [50, 42, 56, 47]])
"""The person found, one missed, one too small to count (5 px tall)."""
DISTRACTOR = np.array([[45.0, 5, 60, 40]])
LIFT = np.array([0.0, 0, 1.8])


def write_input(path: Path, lidar: bool = True) -> Path:
    static = [
        Transform("base_link", "lidar_top", 0, LIFT, np.array([0.0, 0, 0, 1]), True),
        Transform("base_link", "camera_front", 0, LIFT, OPTICAL, True),
    ]
    with SensorLogWriter(path, "foxglove") as w:
        w.add_metadata("mcaptools.simulate", {"lighting": "night"})
        w.write_transforms("/tf_static", static, 0)
        w.write_calibration("/camera/front/camera_info", calibration(), 0, 0)
        for i in range(FRAMES):
            t = 1_000 * MS + i * 100 * MS
            if lidar:
                scan = LidarScan("/lidar/top/points", "lidar_top", t, t, wall_points(seed=i))
                w.write_scan(scan)
            rgb = np.full((H, W, 3), 10, np.uint8)
            for x0, y0, x1, y1 in BLOBS:
                rgb[y0:y1, x0:x1] = 255
            s = t + 3 * MS
            w.write_image(CameraFrame(CAM, "camera_front", s, s, rgb))
            truth = Boxes.create(TRUTH, track_id=[1, 2, 3])
            w.write_truth(BoxesMessage(f"{CAM}/pedestrians/truth", "camera_front", s, s, truth))
            d = Boxes.create(DISTRACTOR, track_id=[9])
            w.write_truth(BoxesMessage(f"{CAM}/pedestrians/truth_ignore", "camera_front", s, s, d))
    return path


@pytest.fixture(scope="module")
def blob_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    work = tmp_path_factory.mktemp("eval")
    out = work / "out.mcap"
    # every track waits for a second hit (no immediate reports of confident boxes), so that the
    # first frame shows a detection without its track; the blobs are 3.5 m tall on the wall,
    # so the LiDAR's measure of camera boxes (not what this tests) is off
    config = PipelineConfig(
        tracker=TrackerConfig(confirm_score=1.01),
        fusion=FusionConfig(max_width_m=0, max_height_m=0),
    )
    annotate_log(write_input(work / "in.mcap"), out, config, detector=BlobDetector())
    return out


def run_json(*args: str) -> dict[str, Any]:
    result = runner.invoke(app, ["eval", *args, "--json"])
    assert result.exit_code == 0, result.output
    found: dict[str, Any] = json.loads(result.output)
    return found


def test_detections_by_hand(blob_log: Path) -> None:
    m = run_json(str(blob_log))
    # per frame: the person is a TP, the second blob a FP, the blob on the distractor and
    # the 5 px person are ignored, the person without a blob a FN
    o = m["overall"]
    assert (o["images"], o["truths"], o["TP"], o["FP"], o["FN"]) == (6, 12, 6, 6, 6)
    assert math.isclose(o["accuracy"], 6 / 18) and math.isclose(o["precision"], 0.5)
    assert math.isclose(o["recall"], 0.5)
    # every score ties: one curve point at FPPI 1, MR 0.5; below it MR 1
    assert o["MR_FPPI"]["fppi"] == [1.0] and o["MR_FPPI"]["miss_rate"] == [0.5]
    assert math.isclose(o["LAMR"], 0.5 ** (1 / 9))
    assert m["cameras"][CAM] == o
    assert m["lighting"] == "night" and m["by_lighting"] == {"night": o}
    assert o["by_source"] == {"RGB": {"TP": 6, "FP": 6}}  # the blob detector is a camera's


def test_tracks_by_hand(blob_log: Path) -> None:
    m = run_json(str(blob_log), "--channel", "tracks")
    t = m["overall"]["tracking"]
    # tracks are confirmed at their second frame and, written 2 frames late (track_lag),
    # reported from their first: 6 TP on person 1, 6 FP on the second blob, the track on the
    # distractor removed; FN = 6 (person 2, who has no blob)
    assert (t["TP"], t["FP"], t["FN"], t["IDSW"]) == (6, 6, 6, 0)
    assert math.isclose(t["MOTA"], 1 - (6 + 6) / 12)
    assert math.isclose(t["IDF1"], 2 * 6 / (2 * 6 + 6 + 6))
    assert 0 < t["HOTA"] < 1


def test_true_and_false_boxes_are_counted_by_their_source() -> None:
    """Which sensor the false boxes are of: each scored box counts under its source; a box
    on an ignored truth box (the distractor) under none."""
    truth = Boxes.create(np.array([[0.0, 0, 41, 100], [200, 0, 241, 100], [400, 0, 441, 100]]))
    mask = np.array([False, False, True])
    found = Boxes.create(
        np.array([[x, 0.0, x + 41, 100] for x in (0, 600, 200, 800, 400)]),
        score=[0.9, 0.8, 0.7, 0.6, 0.5],
        source=[
            BoxSource.FUSED,
            BoxSource.DEPTH,
            BoxSource.PREDICTED,
            BoxSource.DEPTH,
            BoxSource.RGB,
        ],
    )
    result = _camera([(found, truth, mask)], EvalConfig())
    assert by_source(result) == {
        "DEPTH": {"TP": 0, "FP": 2},
        "FUSED": {"TP": 1, "FP": 0},
        "PREDICTED": {"TP": 1, "FP": 0},
    }
    assert by_source(_overall([result, result]))["DEPTH"] == {"TP": 0, "FP": 4}
    assert by_source_line(result) == (
        "true / false boxes by source: DEPTH 0 / 2, FUSED 1 / 0, PREDICTED 1 / 0"
    )


def test_the_tracks_misses_are_split_by_whether_a_detection_found_them() -> None:
    """Of the truth boxes the tracks miss, those the same image's detections matched: the
    tracker's share of the misses; a detection on a truth box the tracks found, a false
    detection, and a miss no one found do not count."""
    truth = Boxes.create(
        np.array([[x, 0.0, x + 41, 100] for x in (0, 200, 400, 600)]), track_id=[1, 2, 3, 4]
    )
    mask = np.zeros(4, bool)
    tracks = Boxes.create(np.array([[0.0, 0, 41, 100]]), track_id=[1])
    detections = Boxes.create(np.array([[x, 0.0, x + 41, 100] for x in (0, 200, 400, 900)]))
    result = _camera([(tracks, truth, mask)], EvalConfig(channel="tracks"), [detections])
    assert result.counts.fn == 3 and result.missed_detected == 2
    assert _overall([result, result]).missed_detected == 4
    assert misses_line(result) == (
        "of the 3 truth boxes the tracks miss, the detections found 2 (the tracker's share; "
        "no detection found the other 1)"
    )
    assert _camera([(tracks, truth, mask)], EvalConfig()).missed_detected is None


def test_tracks_report_the_misses_the_detections_found(blob_log: Path) -> None:
    # the person without a blob is missed by both channels; the detections find no more
    assert (
        run_json(str(blob_log), "--channel", "tracks")["overall"]["missed_found_by_detections"] == 0
    )
    assert "missed_found_by_detections" not in run_json(str(blob_log))["overall"]


def test_report_folder_and_table(blob_log: Path, tmp_path: Path) -> None:
    result = runner.invoke(app, ["eval", str(blob_log), "--report", str(tmp_path / "r")])
    assert result.exit_code == 0, result.output
    assert CAM in result.output and "overall" in result.output and "night" in result.output
    assert "overall true / false boxes by source: RGB 6 / 6" in result.output
    metrics = json.loads((tmp_path / "r" / "metrics.json").read_text())
    assert metrics["overall"]["TP"] == 6
    summary = (tmp_path / "r" / "summary.md").read_text()
    assert f"| {CAM} | 6 | 12 | 6 | 6 | 6 |" in summary


def test_unusable_inputs_fail_in_one_line(tmp_path: Path) -> None:
    not_mcap = tmp_path / "x.mcap"
    not_mcap.write_text("hello")
    no_truth = write_log(tmp_path / "plain.mcap", frames=2)
    not_annotated = write_input(tmp_path / "in.mcap")
    for path, words in (
        (not_mcap, "not an MCAP"),
        (no_truth, "no truth channel"),
        (not_annotated, "run ped-annotate"),
    ):
        result = runner.invoke(app, ["eval", str(path)])
        assert result.exit_code == 2, result.output
        assert result.output.count("\n") == 1 and words in result.output, result.output


def test_tracks_against_truth_without_ids_fail_in_one_line(tmp_path: Path) -> None:
    work = tmp_path / "in.mcap"
    with SensorLogWriter(work, "foxglove") as w:
        for channel, boxes in (("truth", Boxes.create(TRUTH)), ("tracks", Boxes.create(TRUTH))):
            message = BoxesMessage(f"{CAM}/pedestrians/{channel}", "camera_front", 1, 1, boxes)
            w.write_truth(message)
    result = runner.invoke(app, ["eval", str(work), "--channel", "tracks"])
    assert result.exit_code == 2, result.output
    assert result.output.count("\n") == 1 and f"camera {CAM}" in result.output, result.output


@pytest.mark.parametrize(
    ("args", "tp_fp_fn"),
    [
        # a pram's truth box (40 x 100) and a detection on the body (16 x 100): one pedestrian
        # once both are 0.41 of their height wide (the default), a miss and a false box as given
        ([], (1, 0, 0)),
        (["--aspect-ratio", "0"], (0, 1, 1)),
        # as given they overlap by IoU 0.4: a match at --iou 0.3
        (["--aspect-ratio", "0", "--iou", "0.3"], (1, 0, 0)),
        # the truth on another channel, a box on the body itself: found, boxes as given
        (["--truth-topic", "/pedestrians/labels", "--aspect-ratio", "0"], (1, 0, 0)),
    ],
)
def test_the_truth_channel_the_aspect_ratio_and_the_iou_are_options(
    tmp_path: Path, args: list[str], tp_fp_fn: tuple[int, int, int]
) -> None:
    log = tmp_path / "in.mcap"
    with SensorLogWriter(log, "foxglove") as w:
        for channel, xyxy in (
            ("truth", [0, 0, 40, 100]),
            ("labels", [12, 0, 28, 100]),
            ("detections", [12, 0, 28, 100]),
        ):
            boxes = Boxes.create([xyxy], [0.9], track_id=[1])
            w.write_truth(BoxesMessage(f"{CAM}/pedestrians/{channel}", "camera_front", 1, 1, boxes))
    o = run_json(str(log), *args)["overall"]
    assert (o["TP"], o["FP"], o["FN"]) == tp_fp_fn


def test_day_sample_log_figures_match_direct_counts(tmp_path: Path) -> None:
    out = tmp_path / "day.mcap"
    annotate_log(SAMPLE_LOGS / "day_foxglove.mcap", out, PipelineConfig())
    truth = {m.stamp_ns: m.boxes for m in boxes_messages(out, "/pedestrians/truth")}
    for channel in ("detections", "tracks"):
        found = {m.stamp_ns: m.boxes for m in boxes_messages(out, f"/pedestrians/{channel}")}
        frames = [(found.get(s, Boxes.empty()), truth[s]) for s in sorted(truth)]
        direct = count([match_frame(b, t, ignore=ignored(t)) for b, t in frames])
        m = run_json(str(out), "--channel", channel)
        o = m["overall"]
        assert (o["images"], o["TP"], o["FP"], o["FN"]) == (
            direct.images, direct.tp, direct.fp, direct.fn,
        )  # fmt: skip
        assert math.isclose(o["recall"], direct.recall)
        curve = o["MR_FPPI"]["miss_rate"]
        assert (1 - curve[-1] if curve else 0.0) == pytest.approx(direct.recall)
        assert m["lighting"] == "day"
        header, rows = table_rows(evaluate_log(out, EvalConfig(channel=channel)))
        printed = dict(zip(header, rows[-1], strict=True))
        assert rows[-1][0] == "overall"
        assert [printed[c] for c in ("TP", "FP", "FN")] == [str(o[c]) for c in ("TP", "FP", "FN")]
    tracks = {m.stamp_ns: m.boxes for m in boxes_messages(out, "/pedestrians/tracks")}
    mot = evaluate(
        [
            TrackFrame(truth[s], tracks.get(s, Boxes.empty()), ignored(truth[s]))
            for s in sorted(truth)
        ]
    )
    got = run_json(str(out), "--channel", "tracks")["overall"]["tracking"]
    assert math.isclose(got["MOTA"], mot.clear.mota) and math.isclose(
        got["IDF1"], mot.identity.idf1
    )
    assert math.isclose(got["HOTA"], mot.hota.hota)


# -- the report's pictures ------------------------------------------------------------------

GREEN, CYAN, YELLOW = (0, 255, 0), (0, 255, 255), (255, 255, 0)


def rgb_at(path: Path) -> np.ndarray:
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert bgr is not None, f"{path} is not a readable PNG"
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    return np.asarray(bgr[:, :, ::-1])


def test_report_frames_show_boxes_above_depth(blob_log: Path, tmp_path: Path) -> None:
    result = runner.invoke(app, ["eval", str(blob_log), "--report", str(tmp_path / "r")])
    assert result.exit_code == 0, result.output
    frames = sorted((tmp_path / "r" / FRAMES_DIR).glob("*.png"))
    # six frames with two counted truths each, picks >= min_gap frames apart: first and last
    report = evaluate_log(blob_log)
    stamps = sorted(report.truth[CAM])
    assert [p.name for p in frames] == [f"camera_front_image_{s}.png" for s in stamps[::5]]
    summary = (tmp_path / "r" / "summary.md").read_text()
    first, last = (rgb_at(p) for p in frames)
    for image, path in ((first, frames[0]), (last, frames[1])):
        assert image.shape == (2 * H, W, 3)
        assert f"]({FRAMES_DIR}/{path.name})" in summary
        # the missed person: truth only (thin yellow); the depth image of the wall below
        assert tuple(image[25, 22]) == YELLOW
        assert image[H:].any() and not image[H:].any(axis=2).all()
    # the false positive blob: a track in both (confirmed at its second frame, reported from
    # its first: track_lag), drawn over its detection
    assert tuple(first[25, 30]) == CYAN
    assert tuple(last[25, 30]) == CYAN


def test_report_frames_of_a_camera_only_log_have_no_depth_panel(tmp_path: Path) -> None:
    out = tmp_path / "out.mcap"
    log = write_input(tmp_path / "in.mcap", lidar=False)
    annotate_log(log, out, PipelineConfig(), detector=BlobDetector())
    result = runner.invoke(app, ["eval", str(out), "--report", str(tmp_path / "r")])
    assert result.exit_code == 0, result.output
    frames = sorted((tmp_path / "r" / FRAMES_DIR).glob("*.png"))
    assert frames
    for path in frames:
        image = rgb_at(path)
        assert image.shape == (H, W, 3)  # the camera image alone, no black half under it
        assert tuple(image[25, 22]) == YELLOW  # the missed person's truth box


def test_report_plot_and_its_curve(blob_log: Path, tmp_path: Path) -> None:
    pytest.importorskip("matplotlib", reason="the MR-FPPI plot needs the eval extra")
    out = tmp_path / "r"
    result = runner.invoke(app, ["eval", str(blob_log), "--report", str(out)])
    assert result.exit_code == 0, result.output
    config = PlotConfig()
    size = (round(config.height_in * config.dpi), round(config.width_in * config.dpi))
    assert rgb_at(out / PLOT_NAME).shape[:2] == size
    assert f"![MR-FPPI]({PLOT_NAME})" in (out / "summary.md").read_text()
    # another curve, another picture; the same curve, the same picture
    good = curve_from_scores(np.array([0.9, 0.8, 0.1]), np.array([True, True, False]), 3, 10)
    bad = curve_from_scores(np.array([0.9, 0.8, 0.1]), np.array([False, True, False]), 3, 10)
    paths = [plot_mr_fppi({"x": c}, tmp_path / f"{i}.png") for i, c in enumerate([good, bad, good])]
    a, b, c = (rgb_at(p) for p in paths)
    assert (a != b).any() and (a == c).all()


def test_report_without_matplotlib_says_how_to_get_the_plot(
    blob_log: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    note = "no MR-FPPI plot: matplotlib is not installed (pip install 'mcaptools[eval]')"
    for module in ("mcaptools.eval.report", "mcaptools.eval.plots"):
        monkeypatch.setattr(f"{module}.plot_unavailable", lambda: note)
    written = write_report(evaluate_log(blob_log), tmp_path / "r")
    assert not (tmp_path / "r" / PLOT_NAME).exists()
    assert (tmp_path / "r" / FRAMES_DIR).is_dir() and len(written) == 2 + 2
    assert note in (tmp_path / "r" / "summary.md").read_text()


@given(
    st.lists(st.integers(0, 4), min_size=0, max_size=30),
    st.integers(1, 5),
    st.integers(1, 6),
)
def test_chosen_frames_have_the_most_truth_and_are_apart(
    counts: list[int], per_camera: int, min_gap: int
) -> None:
    box = np.array([[0.0, 0.0, 10.0, 40.0]])
    truth = {10 * i: Boxes.create(np.repeat(box, n, axis=0)) for i, n in enumerate(counts)}
    config = FrameConfig(per_camera=per_camera, min_gap=min_gap)
    picks = choose_frames({CAM: truth}, config)[CAM]
    assert picks == sorted(picks) and len(picks) <= per_camera
    index = [s // 10 for s in picks]
    assert all(b - a >= min_gap for a, b in itertools.pairwise(index))
    assert all(counts[i] > 0 for i in index)
    if any(counts):
        assert max(counts[i] for i in index) == max(counts)
    # a frame left out is too close to a pick with at least as much truth, or picks are full
    for i, n in enumerate(counts):
        if i not in index and n > 0 and len(picks) < per_camera:
            assert any(abs(i - j) < min_gap and counts[j] >= n for j in index)


def test_boxes_are_standardised_to_caltechs_aspect_ratio_unless_told_not() -> None:
    """A wide truth box (a pram, 40 x 100) and a detection on the body (16 x 100): one
    pedestrian once both are 0.41 of their height wide, a miss and a false box as given;
    `mcaptools eval`'s default is the same ratio."""
    from mcaptools.cli.tools import eval_
    from mcaptools.eval.matching import ASPECT_RATIO
    from mcaptools.eval.report import EvalConfig, _camera

    frames = [
        (
            Boxes.create([[12, 0, 28, 100]], [0.9]),
            Boxes.create([[0, 0, 40, 100]]),
            np.zeros(1, bool),
        )
    ]
    standard, as_given = (
        _camera(frames, EvalConfig()),
        _camera(frames, EvalConfig(aspect_ratio=None)),
    )
    assert (standard.counts.tp, standard.counts.fp) == (1, 0)
    assert (as_given.counts.tp, as_given.counts.fp) == (0, 1)
    assert inspect.signature(eval_).parameters["aspect_ratio"].default == ASPECT_RATIO
