"""convert_nuscenes: the devkit layout (tables written here; scene-0523 from ../shared/data) and
the mmdetection3d info file of the demo sample (skipped when absent) -> six-camera logs."""

from __future__ import annotations

import json
import math
from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import Result
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory
from typer.testing import CliRunner

from mcaptools.cli import app
from mcaptools.convert.nuscenes import (
    LIDAR_FRAME,
    LIDAR_TOPIC,
    camera_frame,
    camera_topic,
    convert_nuscenes,
    stamp_ns,
)
from mcaptools.convert.nuscenes.truth import image_box
from mcaptools.depth import project_to_camera
from mcaptools.errors import InputError
from mcaptools.eval.truth import ignored, read_boxes
from mcaptools.io.read import Decoded, LogReader, RawMessage
from mcaptools.io.sync import TransformTree
from mcaptools.names import TRUTH, TRUTH_IGNORE
from mcaptools.pipeline import PipelineConfig, annotate_log
from mcaptools.types import (
    Boxes,
    BoxesMessage,
    BoxSource,
    CameraCalibration,
    CameraFrame,
    LidarScan,
    Transform,
)

from .conftest import shared_data

CAMERAS = (
    "CAM_FRONT",
    "CAM_FRONT_RIGHT",
    "CAM_FRONT_LEFT",
    "CAM_BACK",
    "CAM_BACK_LEFT",
    "CAM_BACK_RIGHT",
)


def read_log(path: Path) -> dict[str, list[Decoded]]:
    reader = LogReader(path)
    reader.survey()
    out: dict[str, list[Decoded]] = defaultdict(list)
    for item in reader.stream():
        if isinstance(item, RawMessage):
            channel = reader.channel(item.channel_id)
            decoded = reader.decode(item)
            assert channel is not None and decoded is not None
            out[channel.topic].append(decoded)
    return out


def test_stamps_are_whole_microseconds() -> None:
    assert stamp_ns(1532402927.612460) == 1532402927_612460_000


def test_a_folder_without_an_info_file_is_refused(tmp_path: Path) -> None:
    (tmp_path / "other.json").write_text("{}")
    with pytest.raises(InputError, match="exactly one info file, found none"):
        convert_nuscenes(tmp_path, tmp_path / "out.mcap")


def test_nuscenes_sample_gives_six_cameras_that_project_as_the_info_file_says(
    tmp_path: Path,
) -> None:
    src = shared_data("nuscenes-demo")
    info = json.loads(next(src.glob("*.info.json")).read_text())["data_list"][0]
    summary = convert_nuscenes(src, tmp_path / "nus.mcap")
    truth_counts = {c: sum(i["bbox_label"] == 7 for i in info["cam_instances"][c]) for c in CAMERAS}
    assert (summary.images, summary.scans, summary.pedestrians) == (
        6,
        1,
        sum(truth_counts.values()),
    )
    assert truth_counts["CAM_FRONT"] == 17  # as the data's MANIFEST counts them
    log = read_log(tmp_path / "nus.mcap")
    payloads = {}
    with (tmp_path / "nus.mcap").open("rb") as f:
        reader = make_reader(f, decoder_factories=[ProtobufDecoderFactory()])
        for _, channel, _, decoded in reader.iter_decoded_messages():
            if channel.topic.endswith("/image"):
                payloads[channel.topic] = (decoded.format, bytes(decoded.data))
    (scan,) = log[LIDAR_TOPIC]
    assert isinstance(scan, LidarScan)
    assert len(scan.points) == 34_688
    tree = TransformTree()
    for transforms in log["/tf_static"] + log["/tf"]:
        assert isinstance(transforms, list)
        for t in transforms:
            tree.add(t)
    for channel in CAMERAS:
        topic = camera_topic(channel)
        (image,) = log[topic]
        (calib,) = log[topic.replace("/image", "/camera_info")]
        (truth,) = log[f"{topic}/pedestrians/truth"]
        assert isinstance(image, CameraFrame) and isinstance(calib, CameraCalibration)
        assert isinstance(truth, BoxesMessage)
        assert image.rgb.shape == (900, 1600, 3)
        assert (calib.width, calib.height) == (1600, 900)  # from the JPEG header
        jpeg = (src / Path(info["images"][channel]["img_path"]).name).read_bytes()
        assert payloads[topic] == ("jpeg", jpeg)  # the sample's file, byte for byte
        assert image.stamp_ns == stamp_ns(info["images"][channel]["timestamp"])
        assert np.allclose(calib.K, info["images"][channel]["cam2img"])
        assert len(truth.boxes) == truth_counts[channel]
        T = tree.lookup(camera_frame(channel), LIDAR_FRAME)
        assert np.allclose(T, info["images"][channel]["lidar2cam"], atol=1e-5)
        ours = project_to_camera(scan.points, T, calib)
        reference = project_to_camera(
            scan.points, np.array(info["images"][channel]["lidar2cam"]), calib
        )
        assert np.mean((ours > 0) == (reference > 0)) > 0.9999
    report = annotate_log(
        tmp_path / "nus.mcap", tmp_path / "out.mcap", PipelineConfig(detector="none")
    )
    assert sorted(report.cameras) == sorted(camera_topic(c) for c in CAMERAS)
    assert all(stats.paired == 1 for stats in report.cameras.values())


# -- the devkit layout: tables, samples/ and sweeps/, written here --------------------------

W, H = 160, 90
K_FRONT = [[200.0, 0.0, 80.0], [0.0, 200.0, 45.0], [0.0, 0.0, 1.0]]
YAW_90 = [math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)]  # w, x, y, z about +z
CAMERA_TO_EGO = [0.5, -0.5, 0.5, -0.5]  # camera z forward = ego x, x right = -y, y down = -z
IDENTITY = [1.0, 0.0, 0.0, 0.0]
INSTANCES = ["inst-car", "inst-a", "inst-b", "inst-d", "inst-e"]  # track id: index + 1


def box_row(token: str, sample: str, instance: str, centre: list[float], **extra: object) -> dict:
    """A sample_annotation: 0.6 m wide, 0.8 m long, 1.8 m tall, its length along global +y."""
    row = {
        "token": token, "sample_token": sample, "instance_token": instance,
        "visibility_token": "4", "attribute_tokens": [], "translation": centre,
        "size": [0.6, 0.8, 1.8], "rotation": YAW_90, "num_lidar_pts": 12, "num_radar_pts": 0,
    }  # fmt: skip
    return row | extra


def data_row(token: str, sample: str, sensor: str, stamp_us: int, filename: str, key: bool) -> dict:
    return {
        "token": token, "sample_token": sample, "ego_pose_token": token,
        "calibrated_sensor_token": sensor, "timestamp": stamp_us, "is_key_frame": key,
        "filename": filename, "fileformat": filename.rsplit(".", 1)[-1], "prev": "", "next": "",
    }  # fmt: skip


def pose_row(token: str, translation: list[float], rotation: list[float], stamp_us: int) -> dict:
    return {"token": token, "translation": translation, "rotation": rotation, "timestamp": stamp_us}


def scene_row(name: str, description: str, samples: int) -> dict:
    return {
        "token": name, "name": name, "description": description, "log_token": "log-1",
        "nbr_samples": samples,
    }  # fmt: skip


def calibration_row(
    token: str, sensor: str, translation: list[float], rotation: list[float], K: list
) -> dict:
    return {
        "token": token, "sensor_token": sensor, "translation": translation,
        "rotation": rotation, "camera_intrinsic": K,
    }  # fmt: skip


def devkit_tables() -> dict[str, list[dict]]:
    """Two scenes. scene-a: samples s0 and s1 (CAM_FRONT 20 ms after LIDAR_TOP, each with its
    own ego pose: yaw 90 deg, the LiDAR's 1 m behind the camera's) and two CAM_FRONT sweeps
    after s0, the second of them not downloaded; scene-b: sample s2 at the origin."""
    cam, lidar = "cs-cam", "cs-lidar"
    data = [
        data_row("l0", "s0", lidar, 1_000_000, "samples/LIDAR_TOP/l0.pcd.bin", True),
        data_row("c0", "s0", cam, 1_020_000, "samples/CAM_FRONT/c0.jpg", True),
        data_row("w0", "s0", cam, 1_270_000, "sweeps/CAM_FRONT/w0.jpg", False),
        data_row("w1", "s0", cam, 1_370_000, "sweeps/CAM_FRONT/w1.jpg", False),  # absent
        data_row("l1", "s1", lidar, 1_500_000, "samples/LIDAR_TOP/l1.pcd.bin", True),
        data_row("c1", "s1", cam, 1_520_000, "samples/CAM_FRONT/c1.jpg", True),
        data_row("l2", "s2", lidar, 5_000_000, "samples/LIDAR_TOP/l2.pcd.bin", True),
        data_row("c2", "s2", cam, 5_020_000, "samples/CAM_FRONT/c2.jpg", True),
    ]
    poses = [
        pose_row("l0", [100.0, 199.0, 0.0], YAW_90, 1_000_000),
        pose_row("c0", [100.0, 200.0, 0.0], YAW_90, 1_020_000),
        pose_row("w0", [100.0, 200.5, 0.0], YAW_90, 1_270_000),
        pose_row("w1", [100.0, 200.7, 0.0], YAW_90, 1_370_000),
        pose_row("l1", [100.0, 200.0, 0.0], YAW_90, 1_500_000),
        pose_row("c1", [100.0, 201.0, 0.0], YAW_90, 1_520_000),
        pose_row("l2", [0.0, 0.0, 0.0], IDENTITY, 5_000_000),
        pose_row("c2", [0.0, 0.0, 0.0], IDENTITY, 5_020_000),
    ]
    boxes = [
        box_row("a0", "s0", "inst-a", [99.0, 211.5, 1.0]),  # ego (11.5, 1, 1): ahead, left
        box_row("b0", "s0", "inst-b", [101.0, 211.5, 1.0], num_lidar_pts=0),  # ahead, right
        box_row("car0", "s0", "inst-car", [100.0, 215.0, 1.0], size=[1.8, 4.5, 1.5]),
        box_row("d0", "s0", "inst-d", [100.0, 190.0, 1.0]),  # ego (-10, 0, 1): behind
        box_row("a1", "s1", "inst-a", [99.0, 212.5, 1.0], visibility_token="2"),
        box_row("e2", "s2", "inst-e", [11.5, 0.0, 1.0], rotation=IDENTITY),
    ]
    return {
        "scene": [
            scene_row("scene-a", "two samples", 2),
            scene_row("scene-b", "one sample", 1),
        ],
        "sample": [
            {"token": "s0", "timestamp": 1_000_000, "scene_token": "scene-a"},
            {"token": "s1", "timestamp": 1_500_000, "scene_token": "scene-a"},
            {"token": "s2", "timestamp": 5_000_000, "scene_token": "scene-b"},
        ],
        "sample_data": data,
        "ego_pose": poses,
        "sample_annotation": boxes,
        "instance": [
            {"token": t, "category_token": "cat-car" if t == "inst-car" else "cat-adult"}
            for t in INSTANCES
        ],
        "category": [
            {"token": "cat-car", "name": "vehicle.car"},
            {"token": "cat-adult", "name": "human.pedestrian.adult"},
        ],
        "sensor": [
            {"token": "sensor-cam", "channel": "CAM_FRONT", "modality": "camera"},
            {"token": "sensor-lidar", "channel": "LIDAR_TOP", "modality": "lidar"},
        ],
        "calibrated_sensor": [
            calibration_row(cam, "sensor-cam", [1.5, 0.0, 1.5], CAMERA_TO_EGO, K_FRONT),
            calibration_row(lidar, "sensor-lidar", [1.0, 0.0, 1.8], IDENTITY, []),
        ],
    }


OPTIONAL_TABLES = {
    "visibility": [
        {"token": str(i + 1), "level": level, "description": ""}
        for i, level in enumerate(["v0-40", "v40-60", "v60-80", "v80-100"])
    ],
    "log": [{"token": "log-1", "logfile": "n000-test", "vehicle": "n000", "location": "here"}],
}


def write_devkit(root: Path, optional: tuple[str, ...] = ()) -> Path:
    """The devkit layout under `root` (tables in v1.0-mini), with the files sample_data
    names but w1; `optional`: which of the visibility and log tables it has too."""
    tables = devkit_tables() | {name: OPTIONAL_TABLES[name] for name in optional}
    (root / "v1.0-mini").mkdir(parents=True)
    for name, rows in tables.items():
        (root / "v1.0-mini" / f"{name}.json").write_text(json.dumps(rows))
    for i, row in enumerate(tables["sample_data"]):
        path = root / row["filename"]
        if row["token"] == "w1":
            continue
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.suffix == ".jpg":
            _, jpeg = cv2.imencode(".jpg", np.full((H, W, 3), 30 * i, np.uint8))
            path.write_bytes(jpeg.tobytes())
        else:
            np.array([[5.0, 0.0, 0.0, 7.0, 1.0]] * (i + 1), "<f4").tofile(path)
    return root


def truth_of(path: Path) -> tuple[dict[int, Boxes], dict[int, Boxes]]:
    """CAM_FRONT's truth and ignore regions by stamp, as eval reads them."""
    channels = read_boxes(path, (TRUTH, TRUTH_IGNORE)).channels
    front = camera_topic("CAM_FRONT")
    return channels[TRUTH].get(front, {}), channels[TRUTH_IGNORE].get(front, {})


US = 1_000  # ns


@pytest.mark.parametrize("encoding", ["foxglove", "ros2"])
def test_devkit_box_projects_through_the_cameras_own_ego_pose(
    tmp_path: Path, encoding: str
) -> None:
    """Box a0 in the ego frame of c0: x 11.5 +- 0.4, y 1 +- 0.3, z 1 +- 0.9; the camera at
    (1.5, 0, 1.5) looking along x, so its corners are at depth 9.6 and 10.4, x_cam in
    [-1.3, -0.7], y_cam in [-0.4, 1.4]. u = 200 x / z + 80 + 0.5, v = 200 y / z + 45 + 0.5:
    [200 * -1.3 / 9.6, 200 * -0.4 / 9.6, 200 * -0.7 / 10.4, 200 * 1.4 / 9.6] + (80.5, 45.5).
    Through the LiDAR's ego pose (1 m behind) it would be 8.6 to 9.4 m away instead."""
    root = write_devkit(tmp_path / "nus")
    out = tmp_path / "a.mcap"
    summary = convert_nuscenes(root, out, encoding, scene="scene-a")
    truth, _ = truth_of(out)
    assert sorted(truth) == [1_020_000 * US, 1_520_000 * US]  # keyframes only, not w0
    expected = [80.5 - 260 / 9.6, 45.5 - 80 / 9.6, 80.5 - 140 / 10.4, 45.5 + 280 / 9.6]
    for stamp in truth:  # s1: the car 1 m further on, the pedestrian too
        (box,) = truth[stamp].xyxy
        assert box == pytest.approx(expected, abs=1e-3)
        assert truth[stamp].range_m[0] == pytest.approx(10.0)  # z-depth of the centre
        assert truth[stamp].source[0] == BoxSource.TRUTH
    assert (summary.images, summary.scans, summary.pedestrians) == (3, 2, 2)
    assert "1 ignore regions" in summary.notes and "1 sweeps, 1 absent" in summary.notes


def test_devkit_track_ids_are_the_instance_and_the_ignore_regions_lack_lidar_points(
    tmp_path: Path,
) -> None:
    out = tmp_path / "a.mcap"
    convert_nuscenes(write_devkit(tmp_path / "nus"), out, scene="scene-a")
    truth, ignore = truth_of(out)
    s0, s1 = sorted(truth)
    # inst-a is instance 1 (after the car): id 2 in both samples; the car is no pedestrian,
    # d0 is behind the camera
    assert [truth[s0].track_id.tolist(), truth[s1].track_id.tolist()] == [[2], [2]]
    (b0,) = ignore[s0].xyxy  # inst-b: no LiDAR point, ahead on the right
    assert ignore[s0].track_id.tolist() == [3]
    assert b0 == pytest.approx(
        [80.5 + 140 / 10.4, 45.5 - 80 / 9.6, 80.5 + 260 / 9.6, 45.5 + 280 / 9.6], abs=1e-3
    )
    assert len(ignore[s1]) == 0
    assert not ignored(truth[s0]).any()  # 37.5 px tall, visibility not given


def test_devkit_visibility_and_log_tables_are_optional(tmp_path: Path) -> None:
    without, with_them = tmp_path / "without.mcap", tmp_path / "with.mcap"
    convert_nuscenes(write_devkit(tmp_path / "a"), without, scene="scene-a")
    convert_nuscenes(
        write_devkit(tmp_path / "b", ("visibility", "log")), with_them, scene="scene-a"
    )
    plain, _ = truth_of(without)
    rich, _ = truth_of(with_them)
    assert [b.visibility.tolist() for _, b in sorted(plain.items())] == [[0.0], [0.0]]
    assert [b.visibility.tolist() for _, b in sorted(rich.items())] == [[0.9], [0.5]]
    meta = read_boxes(with_them, (TRUTH,)).metadata["nuscenes"]
    assert (meta["scene"], meta["log.location"], meta["sweeps_absent"]) == ("scene-a", "here", "1")


def test_devkit_log_holds_each_file_with_the_ego_pose_at_its_stamp(tmp_path: Path) -> None:
    root = write_devkit(tmp_path / "nus")
    out = tmp_path / "a.mcap"
    convert_nuscenes(root, out, scene="scene-a")
    log = read_log(out)
    tables = devkit_tables()
    written = [d for d in tables["sample_data"] if d["sample_token"] in ("s0", "s1")][:]
    written = [d for d in written if d["token"] != "w1"]
    poses = {p["token"]: p for p in tables["ego_pose"]}
    tf = [t for msg in log["/tf"] for t in msg]
    assert [t.stamp_ns for t in tf] == sorted(d["timestamp"] * US for d in written)
    for t in tf:
        (d,) = [d for d in written if d["timestamp"] * US == t.stamp_ns]
        assert (t.parent_frame, t.child_frame) == ("map", "base_link")
        assert t.translation.tolist() == poses[d["token"]]["translation"]
    static = {t.child_frame: t for msg in log["/tf_static"] for t in msg}
    assert set(static) == {"camera_front", LIDAR_FRAME}
    assert static[LIDAR_FRAME].translation.tolist() == [1.0, 0.0, 1.8]
    camera_to_ego = static["camera_front"].matrix()[:3, :3]
    assert camera_to_ego @ [0, 0, 1] == pytest.approx([1, 0, 0])  # optical axis: ego x
    images = log[camera_topic("CAM_FRONT")]
    assert [f.stamp_ns for f in images] == [1_020_000 * US, 1_270_000 * US, 1_520_000 * US]
    (calib, *_) = log["/camera/front/camera_info"]
    assert isinstance(calib, CameraCalibration)
    assert (calib.width, calib.height) == (W, H) and np.allclose(calib.K, K_FRONT)
    assert [len(s.points) for s in log[LIDAR_TOPIC]] == [1, 5]  # l0 and l1, by their files
    with out.open("rb") as f:
        reader = make_reader(f, decoder_factories=[ProtobufDecoderFactory()])
        first = next(m for *_, m in reader.iter_decoded_messages(["/camera/front/image"]))
    assert bytes(first.data) == (root / "samples/CAM_FRONT/c0.jpg").read_bytes()


def run_convert(*args: str) -> Result:
    return CliRunner().invoke(app, ["convert", "nuscenes", *args])


def test_devkit_scene_option_and_one_log_per_scene(tmp_path: Path) -> None:
    root = write_devkit(tmp_path / "nus")
    result = run_convert(str(root), str(tmp_path / "b.mcap"), "--scene", "scene-b")
    assert result.exit_code == 0, result.output
    truth, _ = truth_of(tmp_path / "b.mcap")
    assert list(truth) == [5_020_000 * US] and truth[5_020_000 * US].track_id.tolist() == [5]
    result = run_convert(str(root), str(tmp_path / "all"))
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in (tmp_path / "all").iterdir()) == ["scene-a.mcap", "scene-b.mcap"]
    assert "wrote" in result.output and "scene-a.mcap: nuscenes scene-a: 3 images" in result.output
    a, _ = truth_of(tmp_path / "all" / "scene-a.mcap")
    assert sorted(a) == [1_020_000 * US, 1_520_000 * US]
    # the tables itself as DIR, a scene whose files are absent skipped and said
    for name in ("c2.jpg", "../LIDAR_TOP/l2.pcd.bin"):
        (root / "samples/CAM_FRONT" / name).unlink()
    result = run_convert(str(root / "v1.0-mini"), str(tmp_path / "rest"))
    assert result.exit_code == 0, result.output
    assert [p.name for p in (tmp_path / "rest").iterdir()] == ["scene-a.mcap"]
    assert "skipped 1 scenes whose files are not in" in result.output


@pytest.mark.parametrize(
    ("setup", "args", "message"),
    [
        ("empty", [], "no v1.0-*/ folder with the nuScenes tables (scene.json, sample.json"),
        ("no ego_pose", [], "v1.0-mini: lacks ego_pose.json (nuScenes tables"),
        ("devkit", ["--scene", "scene-z"], "no scene 'scene-z'; its scenes (2): scene-a, scene-b"),
        ("devkit", [], "holds 2 scenes (scene-a, scene-b): give --scene NAME"),
        (
            "no keyframe",
            ["--scene", "scene-a"],
            "c1.jpg: not found (a keyframe file of scene-a): download",
        ),
    ],
)
def test_devkit_bad_layouts_exit_2_with_one_line_and_no_output(
    tmp_path: Path, setup: str, args: list[str], message: str
) -> None:
    root = tmp_path / "nus"
    if setup == "empty":
        (root / "samples").mkdir(parents=True)
        (root / "readme.txt").write_text("not nuScenes")
    else:
        write_devkit(root)
    if setup == "no ego_pose":
        (root / "v1.0-mini" / "ego_pose.json").unlink()
    if setup == "no keyframe":
        (root / "samples/CAM_FRONT/c1.jpg").unlink()
    out = tmp_path / "out.mcap"
    result = run_convert(str(root), str(out), *args)
    assert result.exit_code == 2, result.output
    assert message in result.output
    assert len(result.output.strip().splitlines()) == 1 and "Traceback" not in result.output
    assert not out.exists() and list(tmp_path.iterdir()) == [root]


# -- scene-0523 of the real devkit layout (../shared/data, skipped when absent) ---------------

SCENE_0523_BOXES = {  # measured: (truth, ignore regions) image boxes per camera, 40 keyframes
    "front": (13, 0),
    "front_left": (4, 5),
    "front_right": (9, 0),
    "back": (21, 4),
    "back_left": (23, 3),
    "back_right": (9, 1),
}
"""84 pedestrian boxes of 13 pedestrians (MANIFEST.txt); 8 of them in two cameras' views, 12
with no LiDAR point (their 13 image boxes are ignore regions); none under 25 px tall."""


def pose_of(t: object) -> np.ndarray:
    assert isinstance(t, Transform)
    return t.matrix()


def test_scene_0523_every_keyframe_of_six_cameras_and_its_pedestrians(tmp_path: Path) -> None:
    src = shared_data("nuscenes-scene-0523")
    tables = {
        name: json.loads((src / "v1.0-mini" / f"{name}.json").read_text())
        for name in ("sample_annotation", "instance", "category")
    }
    pedestrian = {c["token"] for c in tables["category"] if c["name"].startswith("human.ped")}
    category = {i["token"]: i["category_token"] for i in tables["instance"]}
    instances = [i["token"] for i in tables["instance"]]
    people = [a for a in tables["sample_annotation"] if category[a["instance_token"]] in pedestrian]
    assert (len(people), len({a["instance_token"] for a in people})) == (84, 13)
    summary = convert_nuscenes(src, tmp_path / "0523.mcap")  # the only scene: no --scene
    assert (summary.images, summary.scans) == (240, 40)
    channels = read_boxes(tmp_path / "0523.mcap", (TRUTH, TRUTH_IGNORE)).channels
    counts, ids, ignored_ids = {}, set(), set()
    for camera in SCENE_0523_BOXES:
        truth = channels[TRUTH][f"/camera/{camera}/image"]
        ignore = channels[TRUTH_IGNORE][f"/camera/{camera}/image"]
        assert len(truth) == len(ignore) == 40
        counts[camera] = (sum(map(len, truth.values())), sum(map(len, ignore.values())))
        ids |= {int(i) for b in truth.values() for i in b.track_id}
        ignored_ids |= {int(i) for b in ignore.values() for i in b.track_id}
        assert not any(ignored(b).any() for b in truth.values())
    assert counts == SCENE_0523_BOXES
    assert ids | ignored_ids == {instances.index(a["instance_token"]) + 1 for a in people}
    without_points = {
        instances.index(a["instance_token"]) + 1 for a in people if not a["num_lidar_pts"]
    }
    assert ignored_ids == without_points  # each of them in some camera's view


def test_scene_0523_lidar_points_of_each_box_land_in_its_truth_box(tmp_path: Path) -> None:
    """Independent of the converter's geometry: the LiDAR points inside each pedestrian's 3D
    box (as many as its num_lidar_pts), taken through the log's transforms (LiDAR -> map at the
    scan's stamp -> camera at the image's) and its K, fall inside that pedestrian's truth box."""
    src = shared_data("nuscenes-scene-0523")
    out = tmp_path / "0523.mcap"
    convert_nuscenes(src, out)
    log = read_log(out)
    boxes = json.loads((src / "v1.0-mini" / "sample_annotation.json").read_text())
    instances = [i["token"] for i in json.loads((src / "v1.0-mini/instance.json").read_text())]
    data = json.loads((src / "v1.0-mini" / "sample_data.json").read_text())
    sample_of = {d["timestamp"] * US: d["sample_token"] for d in data}
    ego = {t.stamp_ns: pose_of(t) for msg in log["/tf"] for t in msg}
    static = {t.child_frame: pose_of(t) for msg in log["/tf_static"] for t in msg}
    scans = {sample_of[s.stamp_ns]: s for s in log[LIDAR_TOPIC] if isinstance(s, LidarScan)}
    truths = read_boxes(out, (TRUTH,)).channels[TRUTH]
    checked = 0
    for channel in CAMERAS:
        (calib, *_) = log[camera_topic(channel).replace("/image", "/camera_info")]
        assert isinstance(calib, CameraCalibration)
        for stamp, truth in truths[camera_topic(channel)].items():
            scan = scans[sample_of[stamp]]
            lidar_to_map = ego[scan.stamp_ns] @ static[LIDAR_FRAME]
            map_to_camera = np.linalg.inv(ego[stamp] @ static[camera_frame(channel)])
            for xyxy, track_id in zip(truth.xyxy, truth.track_id, strict=True):
                (box,) = [
                    b
                    for b in boxes
                    if b["sample_token"] == sample_of[stamp]
                    and instances.index(b["instance_token"]) + 1 == track_id
                ]
                inside = points_in_box(
                    scan.points @ lidar_to_map[:3, :3].T + lidar_to_map[:3, 3], box
                )
                assert len(inside) == box["num_lidar_pts"]
                q = inside @ map_to_camera[:3, :3].T + map_to_camera[:3, 3]
                uv = (q @ calib.K.T)[:, :2] / q[:, 2:3] + 0.5
                seen = (uv >= 0).all(axis=1) & (uv < [calib.width, calib.height]).all(axis=1)
                assert (uv[seen] >= xyxy[:2] - 1e-3).all() and (uv[seen] <= xyxy[2:] + 1e-3).all()
                checked += int(seen.sum())
    assert checked > 300  # 30 boxes with 5 or more points


def points_in_box(points: np.ndarray, box: dict) -> np.ndarray:
    """The points (N, 3) in the global frame inside a sample_annotation's box."""
    w, x, y, z = box["rotation"]
    R = Transform("", "", 0, np.zeros(3), np.array([x, y, z, w])).matrix()[:3, :3]
    local = (points - np.asarray(box["translation"])) @ R
    width, length, height = box["size"]
    return points[(np.abs(local) <= [length / 2, width / 2, height / 2]).all(axis=1)]


NEAR_FACE = 100 / 9.5
"""Half the size in pixels of the near face of a 1 m cube 10 m away (at 9.5 m)."""


def cube(x: float, y: float, z: float, half: float = 0.5) -> np.ndarray:
    """(8, 3) corners of a cube centred at (x, y, z) in the camera frame (z forward)."""
    signs = np.array([[sx, sy, sz] for sx in (1, -1) for sy in (1, -1) for sz in (1, -1)])
    return np.array([x, y, z]) + half * signs


@pytest.mark.parametrize(
    ("corners", "expected"),
    [
        # 200 px focal length, centre (80, 45): x = 200 X / Z + 80.5 on a 160 x 90 image
        (cube(0, 0, 10), [80.5 - NEAR_FACE, 45.5 - NEAR_FACE, 80.5 + NEAR_FACE, 45.5 + NEAR_FACE]),
        (cube(4, 0, 10), [80.5 + 700 / 10.5, 45.5 - NEAR_FACE, 160.0, 45.5 + NEAR_FACE]),
        (cube(0, 0, -5), None),  # behind the camera
        (cube(20, 0, 10), None),  # in front, beside the image
        # across the near plane (z from -0.1 to 0.5, y from 0 down to 0.6): the part in front,
        # cut at 0.1 m, reaches out of the image on three sides; its top is y = 0
        (cube(0, 0.3, 0.2, 0.3), [0.0, 45.5, 160.0, 90.0]),
    ],
)
def test_image_box_is_the_part_in_front_of_the_camera_clipped_to_the_image(
    corners: np.ndarray, expected: list[float] | None
) -> None:
    box = image_box(corners, np.array(K_FRONT), W, H)
    if expected is None:
        assert np.isnan(box).all()
    else:
        assert box == pytest.approx(expected, abs=1e-9)
