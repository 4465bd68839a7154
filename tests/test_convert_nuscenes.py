"""convert_nuscenes: the demo sample (../shared/data, skipped when absent) -> a six-camera log."""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory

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
from mcaptools.io.read import Decoded, LogReader, RawMessage
from mcaptools.io.sync import TransformTree
from mcaptools.pipeline import PipelineConfig, annotate_log
from mcaptools.types import BoxesMessage, CameraCalibration, CameraFrame, LidarScan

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


# -- nuScenes 3D boxes -> image boxes --------------------------------------------------------

W, H = 160, 90
K_FRONT = [[200.0, 0.0, 80.0], [0.0, 200.0, 45.0], [0.0, 0.0, 1.0]]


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
