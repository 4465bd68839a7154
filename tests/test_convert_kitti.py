"""`convert kitti`: KITTI raw and object folders -> drive logs, read back and depth-projected.

Synthetic KITTI folders (written here, a few pixels and points) pin the mapping exactly:
calibration, transform direction, stamps, label -> truth. The real frames in ../shared/data
(skipped when absent) check that what comes out lines the LiDAR up with the camera.
"""

from __future__ import annotations

import calendar
import math
from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np
import pytest
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory
from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory

from mcaptools.convert.kitti import (
    CALIBRATION_TOPIC,
    CAMERA_FRAME,
    CAMERA_TOPIC,
    FALLBACK_EPOCH_NS,
    LIDAR_FRAME,
    LIDAR_TOPIC,
    TRUTH_TOPIC,
    convert_kitti,
)
from mcaptools.depth import median_depth_in_box, project_to_camera
from mcaptools.errors import InputError
from mcaptools.io.read import Decoded, LogReader, RawMessage
from mcaptools.io.sync import TransformTree
from mcaptools.pipeline import PipelineConfig, annotate_log
from mcaptools.types import BoxesMessage, BoxSource, CameraCalibration, CameraFrame, LidarScan

from .conftest import shared_data

MS = 1_000_000
W, H = 64, 48
P2 = np.array([[50.0, 0, 32, 2.0], [0, 50.0, 24, 0.0], [0, 0, 1, 0.0]])
# KITTI's Velodyne -> camera axes: x_cam = -y_velo, y_cam = -z_velo, z_cam = x_velo, 0.3 m ahead
TR_VELO_TO_CAM = np.array([[0.0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, -0.3]])
LABELS = """\
Pedestrian 0.00 0 -0.20 10.0 5.0 20.0 40.0 1.89 0.48 1.20 1.84 1.47 8.41 0.01
Pedestrian 0.50 1 -0.20 30.0 6.0 40.0 30.0 1.70 0.50 0.90 -1.00 1.50 12.00 0.00
Pedestrian 0.00 2 0.10 1.0 2.0 3.0 4.0 1.70 0.50 0.90 1.00 1.50 20.00 0.00
Pedestrian 0.00 3 0.10 5.0 6.0 7.0 8.0 1.70 0.50 0.90 1.00 1.50 30.00 0.00
Person_sitting 0.00 0 0.10 5.0 6.0 7.0 8.0 1.20 0.50 0.90 1.00 1.50 9.00 0.00
Car 0.00 0 1.85 38.0 18.0 42.0 20.0 1.67 1.87 3.69 -16.53 2.39 58.49 1.57
DontCare -1 -1 -10 50.0 16.0 59.0 19.0 -1 -1 -1 -1000 -1000 -1000 -10
"""
EXPECTED_TRUTH = [  # xyxy, range_m = z, visibility = table[occluded] * (1 - truncated)
    ([10.0, 5.0, 20.0, 40.0], 8.41, 1.0),
    ([30.0, 6.0, 40.0, 30.0], 12.0, 0.35),
    ([1.0, 2.0, 3.0, 4.0], 20.0, 0.4),
    ([5.0, 6.0, 7.0, 8.0], 30.0, 0.0),
]


def matrix_line(key: str, m: np.ndarray) -> str:
    return f"{key}: " + " ".join(f"{v:.12e}" for v in np.asarray(m).ravel()) + "\n"


def write_png(path: Path, seed: int, size: tuple[int, int] = (W, H)) -> np.ndarray:
    rgb = np.random.default_rng(seed).integers(0, 256, (size[1], size[0], 3), dtype=np.uint8)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), rgb[:, :, ::-1])
    return rgb


def write_velodyne(path: Path, points: list[list[float]]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    np.asarray(points, dtype="<f4").tofile(path)


def object_folder(root: Path, frames: int = 2) -> Path:
    """A KITTI object training folder; frame k's P2 has focal length 50 + 10 k, image width
    64 + 8 k, and only frame 0 has labels."""
    for k in range(frames):
        stem = f"{k:06d}"
        write_png(root / "training" / "image_2" / f"{stem}.png", k, (W + 8 * k, H))
        write_velodyne(
            root / "training" / "velodyne" / f"{stem}.bin",
            [[10.3, 0, 0, 0.5], [20.3, 2.0, 1.2, 0.9]],
        )
        P = P2.copy()
        P[0, 0] = P[1, 1] = 50.0 + 10 * k
        calib = "".join(matrix_line(f"P{i}", P) for i in range(4))
        calib += matrix_line("R0_rect", np.eye(3)) + matrix_line("Tr_velo_to_cam", TR_VELO_TO_CAM)
        calib += matrix_line("Tr_imu_to_velo", np.hstack([np.eye(3), np.zeros((3, 1))]))
        (root / "training" / "calib").mkdir(parents=True, exist_ok=True)
        (root / "training" / "calib" / f"{stem}.txt").write_text(calib)
    (root / "training" / "label_2").mkdir(parents=True, exist_ok=True)
    (root / "training" / "label_2" / "000000.txt").write_text(LABELS)
    return root


def read_log(path: Path) -> dict[str, list[Decoded]]:
    """Every decoded message of a log by topic, in log-time order."""
    reader = LogReader(path)
    reader.survey()
    out: dict[str, list[Decoded]] = defaultdict(list)
    for item in reader.stream():
        if isinstance(item, RawMessage):
            channel = reader.channel(item.channel_id)
            decoded = reader.decode(item)
            assert channel is not None
            assert decoded is not None, f"{channel.topic} did not decode"
            out[channel.topic].append(decoded)
    return out


def typed(messages: list[Decoded], kind: type) -> list:
    assert all(isinstance(m, kind) for m in messages)
    return list(messages)


def image_payloads(path: Path, encoding: str = "foxglove") -> list[tuple[str, str, bytes]]:
    """(schema, format, data) of every message on CAMERA_TOPIC, by the reference decoders."""
    factory = Ros2DecoderFactory() if encoding == "ros2" else ProtobufDecoderFactory()
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[factory])
        return [
            (schema.name, getattr(decoded, "format", ""), bytes(decoded.data))
            for schema, _, _, decoded in reader.iter_decoded_messages(topics=[CAMERA_TOPIC])
        ]


def projection_of(log: dict[str, list[Decoded]], frame: int, tree: TransformTree) -> np.ndarray:
    scan = typed(log[LIDAR_TOPIC], LidarScan)[frame]
    calib = typed(log[CALIBRATION_TOPIC], CameraCalibration)[frame]
    return project_to_camera(scan.points, tree.lookup(CAMERA_FRAME, LIDAR_FRAME), calib)


# -- synthetic folders: the mapping, exactly ------------------------------------------------


@pytest.mark.parametrize("encoding", ["foxglove", "ros2"])
def test_object_folder_gives_per_frame_calibration_transforms_and_truth(
    tmp_path: Path, encoding: str
) -> None:
    summary = convert_kitti(object_folder(tmp_path / "kitti"), tmp_path / "out.mcap", encoding)
    assert (summary.layout, summary.images, summary.scans, summary.pedestrians) == (
        "kitti-object",
        2,
        2,
        4,
    )
    log = read_log(tmp_path / "out.mcap")
    stamps = [FALLBACK_EPOCH_NS, FALLBACK_EPOCH_NS + 100 * MS]
    images = typed(log[CAMERA_TOPIC], CameraFrame)
    assert [i.stamp_ns for i in images] == stamps
    assert [i.rgb.shape for i in images] == [(H, W, 3), (H, W + 8, 3)]
    assert np.array_equal(images[0].rgb, write_png(tmp_path / "again.png", 0))  # lossless
    calibs = typed(log[CALIBRATION_TOPIC], CameraCalibration)
    assert [(c.width, c.height, c.P[0, 0]) for c in calibs] == [(W, H, 50.0), (W + 8, H, 60.0)]
    assert all(c.frame_id == CAMERA_FRAME and np.allclose(c.R, np.eye(3)) for c in calibs)
    transforms = log["/tf"]
    assert len(transforms) == 2 and "/tf_static" not in log
    assert [t[0].stamp_ns for t in transforms] == stamps  # type: ignore[index]
    truth = typed(log[TRUTH_TOPIC], BoxesMessage)
    assert len(truth) == 1  # only frame 0 is labelled
    boxes = truth[0].boxes
    assert (truth[0].frame_id, truth[0].stamp_ns) == (CAMERA_FRAME, stamps[0])
    assert boxes.xyxy.tolist() == [xyxy for xyxy, _, _ in EXPECTED_TRUTH]
    assert boxes.range_m.tolist() == pytest.approx([r for _, r, _ in EXPECTED_TRUTH])
    assert boxes.visibility.tolist() == pytest.approx([v for _, _, v in EXPECTED_TRUTH])
    assert set(boxes.source.tolist()) == {BoxSource.TRUTH}
    assert set(boxes.track_id.tolist()) == {0}


def test_object_transform_maps_velodyne_points_where_the_calib_file_says(tmp_path: Path) -> None:
    convert_kitti(object_folder(tmp_path / "kitti"), tmp_path / "out.mcap")
    log = read_log(tmp_path / "out.mcap")
    for frame in (0, 1):
        tree = TransformTree(log["/tf"][frame])  # type: ignore[arg-type]
        depth = projection_of(log, frame, tree)
        f = 50.0 + 10 * frame
        # (10.3, 0, 0) in the Velodyne frame is 10 m ahead of the camera, on its axis: pixel
        # (cx + 2 / 10, cy) with P2's baseline column; (20.3, 2, 1.2) is at x = -2, y = -1.2.
        assert depth[24, 32] == pytest.approx(10.0, abs=1e-5)
        row = math.floor(24 - f * 1.2 / 20.0 + 0.5)
        col = math.floor(32 + (-2.0 * f + 2.0) / 20.0 + 0.5)
        assert depth[row, col] == pytest.approx(20.0, abs=1e-5)
        assert np.count_nonzero(depth) == 2


def test_raw_folder_with_timestamps_and_calib_in_the_parent(tmp_path: Path) -> None:
    day = tmp_path / "2011_09_26"
    drive = day / "2011_09_26_drive_0001_sync"
    images = [write_png(drive / "image_02" / "data" / f"{i:010d}.png", i) for i in range(3)]
    for i in range(3):
        write_velodyne(drive / "velodyne_points" / "data" / f"{i:010d}.bin", [[10.0, 0, 0, 1.0]])
    (drive / "image_02" / "timestamps.txt").write_text(
        "2011-09-26 13:02:25.964389445\n2011-09-26 13:02:26.0744\n2011-09-26 13:02:26.18\n"
    )
    day.joinpath("calib_cam_to_cam.txt").write_text(
        "calib_time: 09-Jan-2012 13:57:47\n"
        + matrix_line("R_rect_00", np.eye(3))
        + matrix_line("P_rect_02", P2)
    )
    day.joinpath("calib_velo_to_cam.txt").write_text(
        matrix_line("R", TR_VELO_TO_CAM[:, :3]) + matrix_line("T", TR_VELO_TO_CAM[:, 3])
    )
    summary = convert_kitti(drive, tmp_path / "raw.mcap")
    assert (summary.layout, summary.images, summary.timestamps) == (
        "kitti-raw",
        3,
        "timestamps.txt",
    )
    log = read_log(tmp_path / "raw.mcap")
    base = calendar.timegm((2011, 9, 26, 13, 2, 25)) * 1_000_000_000
    expected = [base + 964_389_445, base + 1_074_400_000, base + 1_180_000_000]
    assert [f.stamp_ns for f in typed(log[CAMERA_TOPIC], CameraFrame)] == expected
    assert [s.stamp_ns for s in typed(log[LIDAR_TOPIC], LidarScan)] == expected  # shared
    assert np.array_equal(typed(log[CAMERA_TOPIC], CameraFrame)[2].rgb, images[2])
    static = log["/tf_static"]
    assert len(static) == 1 and "/tf" not in log
    depth = projection_of(log, 0, TransformTree(static[0]))  # type: ignore[arg-type]
    assert depth[24, 32] == pytest.approx(9.7, abs=1e-5)  # 10 m minus the 0.3 m offset


def test_without_timestamps_frames_are_10_hz_by_index(tmp_path: Path) -> None:
    drive = tmp_path / "drive"
    for i in (0, 1, 3):  # frame 2 is missing: a gap in time, not a shift
        write_png(drive / "image_02" / "data" / f"{i:010d}.png", i)
        write_velodyne(drive / "velodyne_points" / "data" / f"{i:010d}.bin", [[5.0, 0, 0, 1.0]])
    (drive / "calib").mkdir()
    (drive / "calib" / "calib_cam_to_cam.txt").write_text(
        matrix_line("R_rect_00", np.eye(3)) + matrix_line("P_rect_02", P2)
    )
    (drive / "calib" / "calib_velo_to_cam.txt").write_text(
        matrix_line("R", TR_VELO_TO_CAM[:, :3]) + matrix_line("T", TR_VELO_TO_CAM[:, 3])
    )
    convert_kitti(drive, tmp_path / "a.mcap")
    convert_kitti(drive, tmp_path / "b.mcap")
    log = read_log(tmp_path / "a.mcap")
    stamps = [f.stamp_ns - FALLBACK_EPOCH_NS for f in typed(log[CAMERA_TOPIC], CameraFrame)]
    assert stamps == [0, 100 * MS, 300 * MS]
    assert (tmp_path / "a.mcap").read_bytes() == (tmp_path / "b.mcap").read_bytes()


@pytest.mark.parametrize("encoding", ["foxglove", "ros2"])
def test_kitti_pngs_pass_through_byte_for_byte(tmp_path: Path, encoding: str) -> None:
    root = object_folder(tmp_path / "kitti")
    files = sorted((root / "training" / "image_2").glob("*.png"))
    for f in files:  # stored uncompressed: not the bytes OpenCV's default PNG encoding writes
        bgr = cv2.imread(str(f))
        cv2.imwrite(str(f), bgr, [cv2.IMWRITE_PNG_COMPRESSION, 0])
        assert f.read_bytes() != cv2.imencode(".png", bgr)[1].tobytes()
    convert_kitti(root, tmp_path / "out.mcap", encoding)
    schema = "sensor_msgs/msg/CompressedImage" if encoding == "ros2" else "foxglove.CompressedImage"
    assert image_payloads(tmp_path / "out.mcap", encoding) == [
        (schema, "png", f.read_bytes()) for f in files
    ]


def opencv_jpeg(rgb: np.ndarray) -> np.ndarray:
    """What OpenCV's default JPEG encoding gives back of `rgb` once decoded."""
    ok, jpeg = cv2.imencode(".jpg", np.ascontiguousarray(rgb[:, :, ::-1]))
    assert ok
    return cv2.imdecode(jpeg, cv2.IMREAD_COLOR)[:, :, ::-1]


@pytest.mark.parametrize(
    ("image_format", "schema", "fmt"),
    [("raw", "foxglove.RawImage", ""), ("jpeg", "foxglove.CompressedImage", "jpeg")],
)
def test_other_image_formats_decode_the_pngs_and_re_encode_them(
    tmp_path: Path, image_format: str, schema: str, fmt: str
) -> None:
    root = object_folder(tmp_path / "kitti")
    convert_kitti(root, tmp_path / "out.mcap", image_format=image_format)  # type: ignore[arg-type]
    assert [(s, f) for s, f, _ in image_payloads(tmp_path / "out.mcap")] == [(schema, fmt)] * 2
    log = read_log(tmp_path / "out.mcap")
    pixels = write_png(tmp_path / "again.png", 0)
    expected = pixels if image_format == "raw" else opencv_jpeg(pixels)
    assert np.array_equal(typed(log[CAMERA_TOPIC], CameraFrame)[0].rgb, expected)
    calibs = typed(log[CALIBRATION_TOPIC], CameraCalibration)
    assert [(c.width, c.height) for c in calibs] == [(W, H), (W + 8, H)]


def test_images_are_told_apart_by_their_bytes_not_their_names(tmp_path: Path) -> None:
    """A JPEG saved as .png is re-encoded to the PNG asked for, not mislabelled."""
    root = object_folder(tmp_path / "kitti")
    first = root / "training" / "image_2" / "000000.png"
    rgb = cv2.imread(str(first))
    ok, jpeg = cv2.imencode(".jpg", rgb)
    assert ok
    first.write_bytes(jpeg.tobytes())
    convert_kitti(root, tmp_path / "out.mcap")
    payloads = image_payloads(tmp_path / "out.mcap")
    assert [f for _, f, _ in payloads] == ["png", "png"]
    assert payloads[0][2].startswith(b"\x89PNG") and payloads[0][2] != first.read_bytes()
    decoded = cv2.imdecode(np.frombuffer(payloads[0][2], np.uint8), cv2.IMREAD_COLOR)
    assert np.array_equal(decoded, cv2.imdecode(jpeg, cv2.IMREAD_COLOR))  # the JPEG's pixels


# -- errors name the folder and what was expected --------------------------------------------


def test_a_folder_of_neither_layout_is_refused_with_what_was_expected(tmp_path: Path) -> None:
    (tmp_path / "image_2").mkdir()
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(InputError) as err:
        convert_kitti(tmp_path, tmp_path / "out.mcap")
    message = str(err.value)
    assert str(tmp_path) in message
    assert "image_02/data" in message and "velodyne/" in message
    assert "found: image_2/, notes.txt" in message
    with pytest.raises(InputError, match="not a folder"):
        convert_kitti(tmp_path / "missing", tmp_path / "out.mcap")


@pytest.mark.parametrize(
    ("breakage", "match"),
    [
        ("no calib", "calib_cam_to_cam.txt"),
        ("bad timestamp", r"timestamps.txt:2: 'yesterday'"),
        ("short timestamps", "1 timestamps for frames up to 1"),
        ("bad P_rect_02", "P_rect_02 must have 12 numbers"),
    ],
)
def test_broken_raw_folders_are_refused_naming_the_file(
    tmp_path: Path, breakage: str, match: str
) -> None:
    drive = tmp_path / "drive"
    for i in range(2):
        write_png(drive / "image_02" / "data" / f"{i:010d}.png", i)
        write_velodyne(drive / "velodyne_points" / "data" / f"{i:010d}.bin", [[5.0, 0, 0, 1.0]])
    if breakage != "no calib":
        P = "P_rect_02: 1 2 3\n" if breakage == "bad P_rect_02" else matrix_line("P_rect_02", P2)
        (drive / "calib_cam_to_cam.txt").write_text(matrix_line("R_rect_00", np.eye(3)) + P)
        (drive / "calib_velo_to_cam.txt").write_text(
            matrix_line("R", np.eye(3)) + matrix_line("T", np.zeros(3))
        )
    stamps = {
        "bad timestamp": "2011-09-26 13:02:25.9\nyesterday\n",
        "short timestamps": "2011-09-26 13:02:25.9\n",
    }
    if breakage in stamps:
        (drive / "image_02" / "timestamps.txt").write_text(stamps[breakage])
    with pytest.raises(InputError, match=match):
        convert_kitti(drive, tmp_path / "out.mcap")


def test_broken_object_frames_are_refused_naming_the_file(tmp_path: Path) -> None:
    root = object_folder(tmp_path / "kitti")
    (root / "training" / "label_2" / "000000.txt").write_text("Pedestrian 0.0 zero\n")
    with pytest.raises(InputError, match=r"000000.txt:1: not a KITTI label line"):
        convert_kitti(root, tmp_path / "out.mcap")
    (root / "training" / "label_2" / "000000.txt").write_text(LABELS)
    (root / "training" / "calib" / "000001.txt").unlink()
    with pytest.raises(InputError, match=r"000001.txt: missing"):
        convert_kitti(root, tmp_path / "out.mcap")


def test_an_image_that_is_no_image_is_refused_naming_the_file(tmp_path: Path) -> None:
    root = object_folder(tmp_path / "kitti")
    (root / "training" / "image_2" / "000001.png").write_bytes(b"not a picture")
    with pytest.raises(InputError, match=r"000001.png: not a readable image"):
        convert_kitti(root, tmp_path / "out.mcap")


# -- real KITTI frames (../shared/data) ------------------------------------------------------


def depth_images(path: Path, topic: str) -> list[np.ndarray]:
    with path.open("rb") as f:
        out = []
        for _, _, message in make_reader(f).iter_messages(topics=[topic]):
            image = RawImage()
            image.ParseFromString(message.data)
            out.append(np.frombuffer(image.data, np.float32).reshape(image.height, image.width))
        return out


def test_kitti_object_pedestrian_depth_matches_its_label_and_frames_keep_their_calibration(
    tmp_path: Path,
) -> None:
    src = shared_data("kitti-object")
    summary = convert_kitti(src, tmp_path / "object.mcap")
    assert (summary.images, summary.scans, summary.pedestrians) == (3, 3, 1)
    log = read_log(tmp_path / "object.mcap")
    truth = typed(log[TRUTH_TOPIC], BoxesMessage)
    assert [len(t.boxes) for t in truth] == [1, 0, 0]
    (pedestrian,) = truth[0].boxes.xyxy
    label_m = truth[0].boxes.range_m[0]
    assert label_m == pytest.approx(8.41)
    projections = [projection_of(log, k, TransformTree(log["/tf"][k])) for k in range(3)]  # type: ignore[arg-type]
    assert abs(median_depth_in_box(projections[0], pedestrian) - label_m) < 0.5
    assert [p.shape for p in projections] == [(370, 1224), (375, 1242), (375, 1242)]
    # ped-annotate projects every frame with that frame's own calibration and transform
    annotate_log(
        tmp_path / "object.mcap", tmp_path / "annotated.mcap", PipelineConfig(detector="none")
    )
    written = depth_images(tmp_path / "annotated.mcap", f"{CAMERA_TOPIC}/depth")
    for ours, theirs in zip(projections, written, strict=True):
        assert ours.shape == theirs.shape
        assert np.mean((ours > 0) == (theirs > 0)) > 0.9999
        both = (ours > 0) & (theirs > 0)
        assert np.median(np.abs(ours[both] - theirs[both])) < 1e-4


def test_kitti_raw_slice_converts_reads_back_and_projects(tmp_path: Path) -> None:
    src = shared_data("kitti-raw-2011_09_26")
    summary = convert_kitti(src, tmp_path / "raw.mcap", max_frames=4)
    assert (summary.layout, summary.images, summary.scans) == ("kitti-raw", 4, 4)
    files = sorted((src / "image_02" / "data").glob("*.png"))[:4]
    assert [data for _, _, data in image_payloads(tmp_path / "raw.mcap")] == [
        f.read_bytes() for f in files
    ]
    log = read_log(tmp_path / "raw.mcap")
    scans = typed(log[LIDAR_TOPIC], LidarScan)
    original = np.fromfile(src / "velodyne_points" / "data" / "0000000003.bin", "<f4").reshape(
        -1, 4
    )
    assert np.array_equal(scans[3].points, original[:, :3])
    assert np.array_equal(scans[3].intensity, original[:, 3])
    calib = typed(log[CALIBRATION_TOPIC], CameraCalibration)[0]
    assert (calib.width, calib.height) == (1242, 375)
    assert calib.P[0, 3] == pytest.approx(44.85728)  # P_rect_02, camera 2's baseline column
    tree = TransformTree(log["/tf_static"][0])  # type: ignore[arg-type]
    depth = projection_of(log, 0, tree)
    hits = depth[depth > 0]
    assert hits.size > 15_000  # about 16k of the 114k points are in camera 2's view
    assert 5.0 < float(np.median(hits)) < 40.0
    assert hits.max() <= 80.5  # the HDL-64E's data stops at 80 m
