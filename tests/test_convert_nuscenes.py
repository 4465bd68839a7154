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
