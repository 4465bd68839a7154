"""Engines: onnxruntime runs the bundled detector as torch does; threads and devices.

The ONNX graph (weights/ssdlite_person.onnx) is exported from the torch network
(tools/export_ssdlite_onnx.py) and its tensors are the weights file's own bytes. On real images
(the committed samples' camera frames, whole and tiled as the pipeline sees them; the photos
where ../shared/data is present) the two engines' boxes and scores agree within 1e-4, before
NMS (every anchor) and after.
"""

from __future__ import annotations

import json
import struct
import sys
from pathlib import Path

import numpy as np
import onnx
import pytest

from mcaptools.detect import DetectorConfig, runtime, ssdlite
from mcaptools.detect.tiling import TileConfig, crop
from mcaptools.errors import UsageError
from mcaptools.io.read import LogReader, RawMessage
from mcaptools.types import CameraFrame, UInt8Array
from tests.conftest import REPO, shared_data

TOLERANCE = 1e-4
"""The issue's bound for boxes (normalised coordinates) and scores between engines."""
SAMPLES = REPO / "sample_logs"
FRAMES_PER_LOG = 2


def sample_frames(name: str, count: int) -> list[UInt8Array]:
    """The first `count` camera frames of a committed sample log, decoded as the pipeline does."""
    reader = LogReader(SAMPLES / name)
    reader.survey()
    frames: list[UInt8Array] = []
    for item in reader.stream():
        if not isinstance(item, RawMessage):
            continue
        decoded = reader.decode(item)
        if isinstance(decoded, CameraFrame):
            frames.append(decoded.rgb)
            if len(frames) == count:
                break
    assert len(frames) == count
    return frames


def views(frames: list[UInt8Array]) -> list[UInt8Array]:
    """Each frame and its auto tiles: what the detector is given per frame."""
    out = []
    for rgb in frames:
        h, w = rgb.shape[:2]
        out += [rgb, *(crop(rgb, t) for t in TileConfig().tiles_for(w, h))]
    return out


@pytest.fixture(scope="module")
def engines() -> dict[str, ssdlite.SSDLiteDetector]:
    return {
        engine: ssdlite.SSDLiteDetector(DetectorConfig(device="cpu", engine=engine))
        for engine in ("onnxruntime", "torch")
    }


@pytest.fixture(scope="module")
def real_views() -> list[UInt8Array]:
    images = views(sample_frames("day_foxglove.mcap", FRAMES_PER_LOG))
    images += views(sample_frames("night_ros2.mcap", FRAMES_PER_LOG))
    photos = shared_data("photos")
    if photos.is_dir():  # real photos too, where the shared data is here
        import cv2

        for path in sorted(photos.glob("*.jpg")):
            bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
            images.append(np.ascontiguousarray(bgr[:, :, ::-1]))
    return images


def test_onnxruntime_equals_torch_before_nms(
    engines: dict[str, ssdlite.SSDLiteDetector], real_views: list[UInt8Array]
) -> None:
    boxes_ort, scores_ort = engines["onnxruntime"].raw(real_views)
    boxes_torch, scores_torch = engines["torch"].raw(real_views)
    assert boxes_ort.shape == boxes_torch.shape == (len(real_views), 1917, 4)
    assert np.abs(scores_ort - scores_torch).max() <= TOLERANCE
    assert np.abs(boxes_ort - boxes_torch).max() <= TOLERANCE


def test_onnxruntime_equals_torch_after_nms(
    engines: dict[str, ssdlite.SSDLiteDetector], real_views: list[UInt8Array]
) -> None:
    found_ort = engines["onnxruntime"].detect(real_views)
    found_torch = engines["torch"].detect(real_views)
    assert sum(len(b) for b in found_torch) > 0, "no detection to compare"
    for ort_boxes, torch_boxes, image in zip(found_ort, found_torch, real_views, strict=True):
        side = max(image.shape[:2])
        assert len(ort_boxes) == len(torch_boxes)
        np.testing.assert_allclose(ort_boxes.score, torch_boxes.score, atol=TOLERANCE, rtol=0)
        np.testing.assert_allclose(ort_boxes.xyxy, torch_boxes.xyxy, atol=TOLERANCE * side, rtol=0)


def test_the_onnx_graph_reads_its_tensors_from_the_weights_file() -> None:
    """One copy of the weights ships: the graph's tensors (all but the exporter's padded
    stride-2 kernels and shape constants) point into the safetensors file, at the bytes of the
    tensor of the same layer."""
    model = onnx.load(str(ssdlite.ONNX_PATH), load_external_data=False)
    raw = ssdlite.WEIGHTS_PATH.read_bytes()
    (header_len,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8 : 8 + header_len])
    spans = {
        (8 + header_len + e["data_offsets"][0], e["data_offsets"][1] - e["data_offsets"][0])
        for k, e in header.items()
        if k != "__metadata__"
    }
    external = [t for t in model.graph.initializer if t.data_location == onnx.TensorProto.EXTERNAL]
    inline = [t for t in model.graph.initializer if t.data_location != onnx.TensorProto.EXTERNAL]
    assert len(external) >= 160
    for tensor in external:
        entry = {e.key: e.value for e in tensor.external_data}
        assert entry["location"] == ssdlite.WEIGHTS_PATH.name
        assert (int(entry["offset"]), int(entry["length"])) in spans
    assert sum(len(t.raw_data) for t in inline) < 1_000_000
    assert ssdlite.ONNX_PATH.stat().st_size < 1_000_000


def test_engines_are_deterministic(engines: dict[str, ssdlite.SSDLiteDetector]) -> None:
    images = sample_frames("day_foxglove.mcap", 1)
    for detector in engines.values():
        first, again = detector.raw(images), detector.raw(images)
        for a, b in zip(first, again, strict=True):
            np.testing.assert_array_equal(a, b)


# --- choosing the engine, the device and the threads -------------------------------------------


def test_auto_is_onnxruntime_on_cpu_and_torch_on_cuda() -> None:
    assert runtime.resolve_engine("auto", "cpu") == "onnxruntime"
    assert runtime.resolve_engine("auto", "cuda") == "torch"
    assert runtime.resolve_engine("torch", "cpu") == "torch"
    with pytest.raises(UsageError, match="--engine torch"):
        runtime.resolve_engine("onnxruntime", "cuda")
    with pytest.raises(UsageError, match="--engine nope: use one of auto, torch, onnxruntime"):
        runtime.resolve_engine("nope", "cpu")


def test_auto_falls_back_to_torch_without_onnxruntime(monkeypatch: pytest.MonkeyPatch) -> None:
    real = runtime.importlib.import_module

    def no_onnxruntime(name: str) -> object:
        if name == "onnxruntime":
            raise ImportError(name)
        return real(name)

    monkeypatch.setattr(runtime.importlib, "import_module", no_onnxruntime)
    assert runtime.resolve_engine("auto", "cpu") == "torch"
    with pytest.raises(UsageError, match=r"pip install onnxruntime.*--engine torch"):
        runtime.resolve_engine("onnxruntime", "cpu")


def test_cuda_needs_a_device(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(runtime, "cuda_available", lambda: False)
    assert runtime.resolve_device("auto") == "cpu"
    with pytest.raises(UsageError, match="--device cuda: no CUDA device"):
        runtime.resolve_device("cuda")
    monkeypatch.setattr(runtime, "cuda_available", lambda: True)
    assert runtime.resolve_device("auto") == "cuda"
    assert runtime.resolve_device("cpu") == "cpu"


@pytest.mark.parametrize(
    ("text", "expected"),
    [("max 100000", None), ("200000 100000", 2.0), ("150000 100000", 1.5), ("junk", None)],
)
def test_cgroup_quota(tmp_path: Path, text: str, expected: float | None) -> None:
    path = tmp_path / "cpu.max"
    path.write_text(text + "\n")
    assert runtime.cgroup_cpu_quota(path) == expected
    assert runtime.cgroup_cpu_quota(tmp_path / "absent") is None


def test_threads_follow_the_cores_and_the_limit(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(runtime, "_thread_limit", None)
    monkeypatch.delitem(sys.modules, "torch", raising=False)  # leave torch's threads alone
    monkeypatch.setattr(runtime, "cgroup_cpu_quota", lambda: 1.5)
    monkeypatch.setattr(runtime.os, "sched_getaffinity", lambda _: {0, 1, 2, 3})
    assert runtime.usable_cores() == 2  # a 1.5-CPU quota rounds up, under the 4 cores
    assert runtime.thread_count() == 2
    runtime.limit_threads(1)
    assert runtime.thread_count() == 1
    session, _ = runtime.onnx_session(ssdlite.ONNX_PATH, "cpu", "test")
    assert session.get_session_options().intra_op_num_threads == 1
    runtime.limit_threads(0)
    assert runtime.thread_count() == 1


def test_a_broken_graph_says_what_failed(tmp_path: Path) -> None:
    bad = tmp_path / "ssdlite_person.onnx"
    bad.write_bytes(b"not a graph")
    with pytest.raises(UsageError, match="test: onnxruntime cannot load it"):
        runtime.onnx_session(bad, "cpu", "test")
