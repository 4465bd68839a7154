"""LiDAR-guided detection: the shape score, crops and their mapping back, the verdicts, and the
mode through the pipeline on real logs."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from mcaptools.boxes import iou_matrix
from mcaptools.detect import Detector, DetectorConfig
from mcaptools.detect.calibration import ScoreCalibration
from mcaptools.detect.geometric import GeometricConfig, geometric_clusters
from mcaptools.detect.guided import (
    LIDAR_CALIBRATION,
    Crop,
    GuidedConfig,
    calibrated,
    crop_window,
    crops_for,
    from_crop,
    fused_boxes,
    judge,
    lidar_calibration,
    mean_luma,
    normalise_contrast,
    shape_score,
    tiles_to_see,
    widened,
)
from mcaptools.errors import UsageError
from mcaptools.eval.truth import read_boxes
from mcaptools.fuse import FusionConfig
from mcaptools.pipeline import PipelineConfig, annotate_log
from mcaptools.types import Boxes, BoxSource, CameraCalibration

from .conftest import SAMPLE_LOGS, shared_data
from .test_geometric import CALIB, CONFIG, Block, Ground, Post, person, scan

UP = np.array([0.0, 0.0, 1.0])
GUIDED = GuidedConfig()


# -- the shape score ----------------------------------------------------------------------


def scored(*shapes: object, config: GeometricConfig = CONFIG) -> list[float]:
    points = scan(Ground(), *shapes)  # type: ignore[arg-type]
    clusters = geometric_clusters(points, UP, config)
    return [shape_score(points, c, UP, config, GUIDED).score for c in clusters]


def test_a_standing_person_scores_near_one_on_every_membership() -> None:
    points = scan(Ground(), person(8.0, 0.0))
    (cluster,) = geometric_clusters(points, UP, CONFIG)
    s = shape_score(points, cluster, UP, CONFIG, GUIDED)
    assert s.verticality == 1.0 and s.profile == 1.0
    assert s.score == pytest.approx(s.cluster ** (3 / 5)) and s.score > 0.85


def test_a_crate_a_person_s_size_is_not_vertical() -> None:
    # 0.9 x 0.8 x 1.1 m: passes the geometric gates, but it is as wide as it is tall
    points = scan(Ground(), Block((8.0, -0.45, -1.73), (8.8, 0.45, -0.63)))
    clusters = geometric_clusters(points, UP, CONFIG)
    assert clusters, "the geometric branch proposes it"
    s = shape_score(points, clusters[0], UP, CONFIG, GUIDED)
    assert s.verticality < 0.6
    assert s.score < GUIDED.lidar_min_score


def test_a_post_with_a_sign_on_top_has_no_person_s_profile() -> None:
    # a 0.1 m post, 1.8 m, and a 0.6 m wide sign over its top 0.3 m
    sign = Block((8.0, -0.3, -1.73 + 1.5), (8.05, 0.3, -1.73 + 1.8))
    pole = Post(8.0, 0.0, 0.05, -1.73, -1.73 + 1.5)
    points = scan(Ground(), pole, sign)
    clusters = geometric_clusters(points, UP, CONFIG)
    assert clusters
    s = shape_score(points, clusters[0], UP, CONFIG, GUIDED)
    assert s.profile < 0.5
    assert s.score < scored(person(8.0, 0.0))[0]


def test_the_shape_score_is_in_zero_one() -> None:
    for shapes in ((person(5.0, 1.0),), (person(20.0, -3.0),), (person(30.0, 4.0, height=1.2),)):
        for value in scored(*shapes):
            assert 0.0 <= value <= 1.0


# -- crops ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("box", "context", "window"),
    [
        ((500, 100, 540, 220), 1.5, (430, 70, 610, 250)),  # 1.5 x 120 = 180, centred
        ((500, 100, 540, 220), 3.0, (280, 0, 640, 360)),  # 360: moved up and left into it
        ((5, 100, 45, 220), 1.5, (0, 70, 180, 250)),  # at the left edge: moved right
        ((600, 200, 640, 320), 1.5, (460, 170, 640, 350)),  # at the right edge: moved left
        ((300, 0, 400, 360), 1.5, (80, 0, 620, 360)),  # taller than the image: cut to it
    ],
)
def test_a_crop_is_square_around_its_proposal_and_inside_the_image(
    box: tuple[float, ...], context: float, window: tuple[int, ...]
) -> None:
    assert crop_window(box, 640, 360, context) == window


def test_a_box_found_in_a_crop_comes_back_in_camera_pixels() -> None:
    window = (430, 70, 610, 250)
    found = Boxes.create([[20.0, 25.0, 60.0, 150.0]], score=[0.8])
    back = from_crop(found, window)
    np.testing.assert_allclose(back.xyxy, [[450.0, 95.0, 490.0, 220.0]])
    assert back.score.tolist() == [0.8]


def test_crops_go_to_tall_proposals_only_best_first_at_most_max_crops() -> None:
    rgb = np.full((360, 640, 3), 128, np.uint8)
    proposals = Boxes.create(
        [[10, 10, 40, 60], [100, 50, 150, 200], [300, 40, 360, 220], [500, 60, 540, 180]],
        score=[0.99, 0.7, 0.9, 0.8],
    )
    crops = crops_for(proposals, rgb, GuidedConfig(max_crops=2))
    assert [c.proposal for c in crops] == [2, 3]  # 50 px is too small; 0.7 is third
    assert all(not c.dark for c in crops)


def test_a_dark_crop_is_normalised_and_flagged() -> None:
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 30, (360, 640, 3)).astype(np.uint8)
    proposals = Boxes.create([[300, 40, 360, 220]], score=[0.9])
    (plain,) = crops_for(proposals, rgb, GuidedConfig(contrast="none", max_crops=1))
    (clahe,) = crops_for(proposals, rgb, GuidedConfig(contrast="clahe", max_crops=1))
    assert plain.dark and clahe.dark
    assert mean_luma(clahe.image) > mean_luma(plain.image) + 20


@pytest.mark.parametrize("how", ["clahe", "stretch"])
def test_contrast_normalisation_spreads_a_dark_image_s_luma(how: str) -> None:
    ramp = np.tile(np.linspace(5, 40, 64).astype(np.uint8)[None, :, None], (64, 1, 3))
    out = normalise_contrast(ramp, how)  # type: ignore[arg-type]
    assert out.shape == ramp.shape and out.dtype == np.uint8
    assert np.ptp(out) > 1.5 * np.ptp(ramp)
    assert normalise_contrast(ramp, "none") is ramp


# -- the verdicts ---------------------------------------------------------------------------


def crop(i: int, dark: bool = False) -> Crop:
    return Crop(i, (0, 0, 300, 300), np.zeros((300, 300, 3), np.uint8), dark)


PERSON = [100.0, 50.0, 150.0, 200.0]
THERE = Boxes.create([[102.0, 55.0, 148.0, 198.0]], score=[0.9])


@pytest.mark.parametrize(
    ("lidar_score", "crops", "crop_found", "camera", "rgb", "depth"),
    [
        # confirmed by its crop: a camera box and the depth box, paired
        (0.5, [crop(0)], [THERE], Boxes.empty(), 1, 1),
        # confirmed by the whole image or a tile, without a crop
        (0.5, [], [], THERE, 1, 1),
        # tall, bright, and the camera saw no person: dropped, whatever its shape
        (0.99, [crop(0)], [Boxes.empty()], Boxes.empty(), 0, 0),
        # tall but dark: the LiDAR judges it
        (0.99, [crop(0, dark=True)], [Boxes.empty()], Boxes.empty(), 0, 1),
        (0.5, [crop(0, dark=True)], [Boxes.empty()], Boxes.empty(), 0, 0),
        # too small for the camera: the LiDAR judges it
        (0.99, [], [], Boxes.empty(), 0, 1),
        (0.5, [], [], Boxes.empty(), 0, 0),
    ],
)
def test_each_proposal_is_judged_by_the_sensor_that_can(
    lidar_score: float,
    crops: list[Crop],
    crop_found: list[Boxes],
    camera: Boxes,
    rgb: int,
    depth: int,
) -> None:
    proposals = Boxes.create([PERSON], score=[lidar_score], source=[BoxSource.DEPTH])
    verdict = judge(proposals, crops, crop_found, camera, GUIDED, merge_iou=0.5)
    assert (len(verdict.rgb), len(verdict.depth)) == (rgb, depth)
    assert len(verdict.pairs) == min(rgb, depth)
    assert set(verdict.rgb.source) <= {BoxSource.RGB}
    assert set(verdict.depth.source) <= {BoxSource.DEPTH}


def test_a_lidar_only_proposal_under_the_gate_is_kept_for_the_tracker_only() -> None:
    """Between `lidar_track_score` and `lidar_min_score`: no detection, a weak depth box (as
    ByteTrack's low-score boxes); under both, or judged by a bright crop: nothing."""
    between = (GUIDED.lidar_track_score + GUIDED.lidar_min_score) / 2
    proposals = Boxes.create([PERSON], score=[between], source=[BoxSource.DEPTH])
    verdict = judge(proposals, [], [], Boxes.empty(), GUIDED, merge_iou=0.5)
    assert (len(verdict.rgb), len(verdict.depth), len(verdict.weak_depth)) == (0, 0, 1)
    assert verdict.weak_depth.source.tolist() == [BoxSource.DEPTH]
    cal = ScoreCalibration("lidar", (0.5, 1.0), (0.2, 0.7), boxes=10, hits=4, fitted_on="test")
    assert calibrated(verdict, cal).weak_depth.score[0] == pytest.approx(
        cal.apply(np.array([between]))[0]
    )
    under = proposals.with_columns(score=GUIDED.lidar_track_score - 0.01)
    assert len(judge(under, [], [], Boxes.empty(), GUIDED, merge_iou=0.5).weak_depth) == 0
    seen = judge(proposals, [crop(0)], [Boxes.empty()], Boxes.empty(), GUIDED, merge_iou=0.5)
    assert len(seen.weak_depth) == 0  # the camera saw it well and saw no person
    off = replace(GUIDED, lidar_track_score=GUIDED.lidar_min_score)
    assert len(judge(proposals, [], [], Boxes.empty(), off, merge_iou=0.5).weak_depth) == 0


def test_a_crop_detection_away_from_its_proposal_does_not_confirm_it() -> None:
    proposals = Boxes.create([PERSON], score=[0.5])
    elsewhere = Boxes.create([[200.0, 50.0, 250.0, 200.0]], score=[0.9])
    verdict = judge(proposals, [crop(0)], [elsewhere], Boxes.empty(), GUIDED, merge_iou=0.5)
    assert (len(verdict.rgb), len(verdict.depth)) == (0, 0)


def test_a_camera_box_away_from_every_proposal_stays_a_camera_box() -> None:
    other = Boxes.create([[400.0, 50.0, 450.0, 200.0]], score=[0.7])
    verdict = judge(Boxes.empty(), [], [], other, GUIDED, merge_iou=0.5)
    assert len(verdict.rgb) == 1 and len(verdict.depth) == 0 and len(verdict.pairs) == 0


def test_a_pair_both_sensors_confirm_is_one_fused_box_scored_by_both() -> None:
    proposals = Boxes.create([PERSON, [400, 60, 430, 140]], score=[0.6, 0.9], range_m=[9.0, 30])
    verdict = judge(proposals, [crop(0)], [THERE], Boxes.empty(), GUIDED, merge_iou=0.5)
    fused = fused_boxes(verdict)
    assert fused.source.tolist() == [BoxSource.FUSED, BoxSource.DEPTH]
    assert fused.score.tolist() == pytest.approx([1 - 0.1 * 0.4, 0.9])
    # the camera's geometry, down to the LiDAR's feet where those are lower
    np.testing.assert_allclose(fused.xyxy[0, :3], THERE.xyxy[0, :3])
    assert fused.xyxy[0, 3] == max(THERE.xyxy[0, 3], PERSON[3]) > THERE.xyxy[0, 3]
    assert fused.range_m[0] == 9.0  # the LiDAR's range


def test_depth_boxes_get_calibrated_scores_and_camera_boxes_keep_theirs(tmp_path: Path) -> None:
    proposals = Boxes.create([PERSON, [400, 60, 430, 140]], score=[0.6, 0.9], range_m=[9.0, 30])
    verdict = judge(proposals, [crop(0)], [THERE], Boxes.empty(), GUIDED, merge_iou=0.5)
    cal = ScoreCalibration("lidar", (0.5, 1.0), (0.2, 0.7), boxes=10, hits=4, fitted_on="test")
    mapped = calibrated(verdict, cal)
    assert verdict.pairs.tolist() == [[0, 0]]  # proposal 0 confirmed by the camera, 1 alone
    assert mapped.depth.score[0] == verdict.depth.score[0]  # a pair keeps its shape score
    assert mapped.depth.score[1] == pytest.approx(cal.apply(verdict.depth.score[1:])[0])
    assert mapped.depth.score[1] < 0.7 < verdict.depth.score[1]  # 0.9 raw: right 6 in 10
    assert mapped.rgb.score.tolist() == verdict.rgb.score.tolist()
    assert calibrated(verdict, None) is verdict
    assert lidar_calibration("none") is None
    path = tmp_path / "lidar.calibration.json"
    path.write_text(cal.to_json())
    assert lidar_calibration(str(path)) == cal
    with pytest.raises(UsageError, match="cannot read the score calibration"):
        lidar_calibration(str(tmp_path / "missing.json"))


def test_the_bundled_lidar_calibration_is_a_fit_of_guided_depth_boxes() -> None:
    cal = lidar_calibration("auto")
    assert cal is not None and cal == ScoreCalibration.load(LIDAR_CALIBRATION)
    assert cal.detector.startswith("lidar shape score") and 0 < cal.hits < cal.boxes
    assert f"lidar_min_score {GUIDED.lidar_min_score}" in cal.fitted_on  # fitted at the gate


@pytest.mark.parametrize(
    "bad",
    [
        {"crop_context": 0.0},
        {"crop_min_height_px": -1.0},
        {"max_crops": -1},
        {"confirm_iou": 1.5},
        {"lidar_min_score": -0.1},
        {"contrast": "gamma"},
        {"vertical_ratio": (2.0, 1.0)},
        {"profile_ratio": (0.5, 1.0)},
        {"min_width_m": -0.1},
        {"view_margin_m": -1.0},
    ],
)
def test_bad_config_values_are_refused(bad: dict[str, object]) -> None:
    with pytest.raises(UsageError, match=next(iter(bad))):
        GuidedConfig(**bad)  # type: ignore[arg-type]


# -- the mode through the pipeline, on real logs -------------------------------------------


@pytest.fixture(scope="module")
def kitti_raw_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from mcaptools.convert.kitti import convert_kitti

    out = tmp_path_factory.mktemp("guided") / "kitti_raw.mcap"
    convert_kitti(shared_data("kitti-raw-2011_09_26"), out)
    return out


@pytest.fixture(scope="module")
def ssdlite() -> Detector:
    from mcaptools.detect.ssdlite import SSDLiteDetector

    return SSDLiteDetector(DetectorConfig(device="cpu"))


def detections(path: Path) -> dict[int, Boxes]:
    """The /pedestrians/detections boxes of a one-camera log by stamp."""
    (by_stamp,) = (
        read_boxes(path, ("/pedestrians/detections",)).channels["/pedestrians/detections"].values()
    )
    return by_stamp


GUIDED_NAIVE = PipelineConfig(fusion=FusionConfig(fusion="naive", depth_detector="guided"))


def test_on_kitti_raw_guided_adds_at_most_one_false_box_per_ten_frames(
    kitti_raw_log: Path, ssdlite: Detector, tmp_path: Path
) -> None:
    # KITTI raw 2011_09_26 has no pedestrian in view: every box is false. The geometric branch
    # alone gives 13 there (docs/experiments.md); guided keeps what the camera finds and adds
    # LiDAR-only boxes only where the shape score is high (measured: 2 in 20 frames).
    camera = tmp_path / "camera.mcap"
    annotate_log(
        kitti_raw_log, camera, PipelineConfig(fusion=FusionConfig(fusion="rgb")), detector=ssdlite
    )
    guided = tmp_path / "guided.mcap"
    report = annotate_log(kitti_raw_log, guided, GUIDED_NAIVE, detector=ssdlite)
    assert report.frames == 20
    found = detections(guided)
    camera_only = sum(len(b) for b in detections(camera).values())
    depth_only = sum(int(np.count_nonzero(b.source == BoxSource.DEPTH)) for b in found.values())
    assert depth_only <= report.frames // 10
    assert sum(len(b) for b in found.values()) <= camera_only + report.frames // 10


def test_clustering_only_near_the_camera_s_view_changes_no_box(
    ssdlite: Detector, tmp_path: Path
) -> None:
    # the day sample's camera sees about a quarter of the scan around it: its clusters made of
    # the points near its view are the whole scan's there, so every box is the same
    sample = SAMPLE_LOGS / "day_foxglove.mcap"
    whole = replace(PipelineConfig(), guided=GuidedConfig(view_margin_m=math.inf))
    outputs = []
    for name, config in (("near", PipelineConfig()), ("whole", whole)):
        out = tmp_path / f"{name}.mcap"
        annotate_log(sample, out, config, detector=ssdlite)
        boxes = read_boxes(out, ("/pedestrians/detections", "/pedestrians/tracks"))
        outputs.append(
            {
                (suffix, stamp): (b.xyxy.tolist(), b.score.tolist(), b.track_id.tolist())
                for suffix, by_camera in boxes.channels.items()
                for by_stamp in by_camera.values()
                for stamp, b in by_stamp.items()
            }
        )
    assert sum(len(v[0]) for v in outputs[0].values()) > 0
    assert outputs[0] == outputs[1]


def test_a_scan_s_clusters_are_made_again_when_another_camera_joins_it() -> None:
    # a frame of a scan that comes in a later batch (its camera late) must get the clusters
    # near its own view; the same camera's next frame on the same scan (a camera faster than
    # the LiDAR) keeps them
    from mcaptools.pipeline import _ScanMemo
    from mcaptools.rig import CameraView

    front = CameraView(CALIB, np.eye(4))
    back = CameraView(CALIB, np.diag([-1.0, 1.0, -1.0, 1.0]))
    memo = _ScanMemo(("/lidar", 1, 1))
    memo.see({"/front": front})
    memo.clusters = ([], [])
    memo.see({"/front": CameraView(CALIB, np.eye(4))})
    assert memo.clusters == ([], [])
    memo.see({"/back": back, "/front": front})
    assert memo.clusters is None
    assert list(memo.views) == ["/front", "/back"] and memo.views["/back"] is back


def test_the_kitti_object_pedestrian_is_confirmed_by_both_sensors(
    ssdlite: Detector, tmp_path: Path
) -> None:
    from mcaptools.convert.kitti import convert_kitti

    log = tmp_path / "kitti_object.mcap"
    convert_kitti(shared_data("kitti-object"), log)
    out = tmp_path / "out.mcap"
    annotate_log(log, out, GUIDED_NAIVE, detector=ssdlite)
    truth = read_boxes(log, ("/pedestrians/truth",)).channels["/pedestrians/truth"]
    ((stamp, people),) = [(t, b) for by in truth.values() for t, b in by.items() if len(b)]
    boxes = detections(out)[stamp]
    fused = boxes.take(boxes.source == BoxSource.FUSED)
    assert len(fused) == 1
    assert iou_matrix(fused.xyxy, people.xyxy).max() >= 0.5
    assert 0.9 < fused.score[0] <= 1.0  # both sensors are sure: 1 - (1 - s_rgb)(1 - s_depth)
    assert fused.range_m[0] == pytest.approx(8.4, abs=0.5)


def test_the_mode_is_an_option_of_the_command_line() -> None:
    from mcaptools.cli.options import DepthDetectorChoice, pipeline_config

    config = pipeline_config(depth_detector=DepthDetectorChoice.guided)
    assert config.fusion.depth_detector == "guided"
    assert config.guided == GuidedConfig()


def test_a_narrow_proposal_is_widened_to_a_person_s_width_at_its_range() -> None:
    # fx = 500 px (fy = 250: the width is across the image): 0.6 m at 10 m is 30 px; at
    # 5 m, 60 px (cut at the image's right edge)
    K = np.array([[500.0, 0, 320], [0, 250.0, 240], [0, 0, 1]])
    calib = CameraCalibration("cam", 640, 480, K, np.hstack([K, np.zeros((3, 1))]))
    boxes = Boxes.create(
        [[100, 50, 110, 150], [200, 50, 260, 150], [620, 50, 630, 150]], range_m=[10, 10, 5]
    )
    out = widened(boxes, calib, 0.6)
    np.testing.assert_allclose(
        out.xyxy, [[90, 50, 120, 150], [200, 50, 260, 150], [595, 50, 640, 150]]
    )
    assert widened(boxes, calib, 0.0) is boxes


# --- which tiles the camera sees --------------------------------------------------------------

TILES = [(0, 0, 375, 375), (289, 0, 664, 375), (578, 0, 953, 375), (867, 0, 1242, 375)]


def test_a_proposal_no_tile_holds_whole_is_seen_in_every_tile_it_overlaps() -> None:
    # in tiles 1 and 2, within the margin of the inner border of each
    proposal = Boxes.create([[600.0, 150.0, 640.0, 260.0]], [0.9])
    assert tiles_to_see(TILES, proposal, None, "proposed") == TILES[1:3]
    assert tiles_to_see(TILES, Boxes.empty(), None, "proposed") == []
    assert tiles_to_see(TILES, Boxes.empty(), None, "all") == TILES


# 1600 x 900 in 600 px tiles, as nuScenes frames are cut: two rows of four
GRID = [(x, y, x + 600, y + 600) for y in (0, 300) for x in (0, 333, 667, 1000)]


def test_covering_tiles_show_each_proposal_whole_in_the_fewest_tiles() -> None:
    # in the overlap of all four left tiles (x 333-600, y 300-600): one tile holds both
    two = Boxes.create([[400.0, 330.0, 440.0, 450.0], [480.0, 340.0, 520.0, 460.0]], [0.9, 0.9])
    assert tiles_to_see(GRID, two, None, "proposed") == [GRID[0]]
    # one at each end of the image: a tile each, in the tiles' order
    ends = Boxes.create([[1500.0, 700.0, 1540.0, 850.0], [20.0, 20.0, 60.0, 150.0]], [0.9, 0.9])
    assert tiles_to_see(GRID, ends, None, "proposed") == [GRID[0], GRID[7]]
    # 10 px from tile 0's inner right border (600), within its margin: held by tile 1
    near_edge = Boxes.create([[550.0, 100.0, 590.0, 200.0]], [0.9])
    assert tiles_to_see(GRID, near_edge, None, "proposed") == [GRID[1]]
    # the image's own edge is no inner border: a box touching it is held
    at_edge = Boxes.create([[0.0, 0.0, 40.0, 120.0]], [0.9])
    assert tiles_to_see(GRID, at_edge, None, "proposed") == [GRID[0]]
    # taller than a tile: every tile it overlaps, and a tile that holds another one too
    tall = Boxes.create([[100.0, 50.0, 160.0, 880.0], [200.0, 100.0, 240.0, 220.0]], [0.9, 0.9])
    assert tiles_to_see(GRID, tall, None, "proposed") == [GRID[0], GRID[4]]
    assert tiles_to_see(GRID, Boxes.empty(), None, "proposed") == []


def test_tiles_to_see_skips_tiles_without_lidar_returns_when_seen() -> None:
    x_s = np.zeros((375, 1242), np.float32)
    x_s[200, 100] = 12.0  # one return, in tile 0 only
    proposal = Boxes.create([[1000.0, 150.0, 1040.0, 260.0]], [0.9])  # in tile 3
    assert tiles_to_see(TILES, proposal, x_s, "seen") == [TILES[0], TILES[3]]
    # no depth image: nothing says a tile is blind, so every tile is seen
    assert tiles_to_see(TILES, Boxes.empty(), None, "seen") == TILES


def test_guided_tiles_must_be_known() -> None:
    with pytest.raises(
        UsageError, match=r"GuidedConfig\.tiles must be auto, all, seen, proposed or band"
    ):
        GuidedConfig(tiles="some")  # type: ignore[arg-type]


def test_auto_tiles_are_set_for_the_detector_and_no_crops_by_default() -> None:
    bundled, own = GuidedConfig().resolved(bundled=True), GuidedConfig().resolved(bundled=False)
    assert (bundled.tiles, bundled.max_crops) == ("proposed", 0)
    assert (own.tiles, own.max_crops) == ("band", 0)  # a model of your own sees the band
    chosen = GuidedConfig(tiles="seen", max_crops=2)
    assert chosen.resolved(bundled=True) == chosen  # what the user chose stays
    # an unresolved auto never reaches the views: a run always resolves it first
    with pytest.raises(UsageError, match="resolved"):
        tiles_to_see(TILES, Boxes.empty(), None, "auto")
