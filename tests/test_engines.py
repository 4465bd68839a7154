"""Engines: onnxruntime runs the bundled detector as torch does; threads and devices.

The ONNX graph (weights/ssdlite_person.onnx) is exported from the torch network
(tools/export_ssdlite_onnx.py) and its tensors are the weights file's own bytes. On real images
(the committed samples' camera frames, whole and tiled as the pipeline sees them; the photos
where ../shared/data is present) the two engines' boxes and scores agree within 1e-4, before
NMS (every anchor) and after. The int8 graph (weights/ssdlite_person.int8.onnx,
tools/quantize_ssdlite.py) is that network's weights quantized, and finds the pedestrians
FP32 is sure of in the same places.
"""

from __future__ import annotations

import itertools
import json
import struct
import sys
from pathlib import Path

import numpy as np
import onnx
import pytest

from mcaptools.detect import DetectorConfig, runtime, ssdlite
from mcaptools.detect.tiling import TileConfig, with_tiles
from mcaptools.errors import UsageError
from mcaptools.io.read import decoded
from mcaptools.types import CameraFrame, UInt8Array
from tests.conftest import REPO, shared_data

TOLERANCE = 1e-4
"""The issue's bound for boxes (normalised coordinates) and scores between engines."""
SAMPLES = REPO / "sample_logs"
FRAMES_PER_LOG = 2


def sample_frames(name: str, count: int) -> list[UInt8Array]:
    """The first `count` camera frames of a committed sample log, decoded as the pipeline does."""
    frames = (m.rgb for m in decoded(SAMPLES / name) if isinstance(m, CameraFrame))
    first = list(itertools.islice(frames, count))
    assert len(first) == count
    return first


def views(frames: list[UInt8Array]) -> list[UInt8Array]:
    """Each frame and its auto tiles: what the detector is given per frame."""
    return [view for rgb in frames for view in with_tiles(rgb, TileConfig())]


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
    assert runtime.resolve_engine("onnxruntime-int8", "cpu") == "onnxruntime-int8"
    with pytest.raises(UsageError, match="--engine torch"):
        runtime.resolve_engine("onnxruntime", "cuda")
    with pytest.raises(UsageError, match="CPU only"):
        runtime.resolve_engine("onnxruntime-int8", "cuda")
    with pytest.raises(
        UsageError, match="--engine nope: use one of auto, torch, onnxruntime, onnxruntime-int8"
    ):
        runtime.resolve_engine("nope", "cpu")


def test_int8_runs_on_cpu_whatever_cuda_there_is(monkeypatch: pytest.MonkeyPatch) -> None:
    """auto is CPU for it even where CUDA is; cuda is refused even where there is none."""
    for available in (True, False):
        monkeypatch.setattr(runtime, "cuda_available", lambda a=available: a)
        assert runtime.resolve_device("auto", "onnxruntime-int8") == "cpu"
        assert runtime.resolve_device("cpu", "onnxruntime-int8") == "cpu"
        with pytest.raises(UsageError, match=r"--engine onnxruntime-int8 --device cuda: .*CPU"):
            runtime.resolve_device("cuda", "onnxruntime-int8")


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


# --- the int8 graph ------------------------------------------------------------------------

INT8_SURE = 0.4
"""The FP32 boxes the int8 graph must find too: those FP32 scores at least this."""
INT8_MIN_SCORE = 0.1
"""The int8 detector's score floor here: its scores run lower than FP32's (0.05 less on
average, BENCHMARKS.md "Int8"), so FP32's boxes just over --min-score may fall under it."""
INT8_BOX_TOLERANCE_PX = 5.0
INT8_SCORE_TOLERANCE = 0.25


def initializers(model: onnx.ModelProto) -> dict[str, np.ndarray]:
    return {t.name: onnx.numpy_helper.to_array(t) for t in model.graph.initializer}


def conv_weights(model: onnx.ModelProto) -> dict[str, np.ndarray]:
    """Each Conv's weights by node name, dequantized where a DequantizeLinear gives them."""
    values = initializers(model)
    dequantize = {n.output[0]: n for n in model.graph.node if n.op_type == "DequantizeLinear"}
    out = {}
    for node in model.graph.node:
        if node.op_type != "Conv":
            continue
        source = dequantize.get(node.input[1])
        if source is None:
            out[node.name] = values[node.input[1]]
            continue
        q, scale, zero = (values[name] for name in source.input)
        assert q.dtype == np.int8 and not zero.any(), "symmetric int8 weights"
        assert scale.shape == (q.shape[0],), "one scale per output channel"
        out[node.name] = q.astype(np.float32) * scale[:, None, None, None]
    return out


def test_the_int8_graph_is_the_networks_weights_quantized() -> None:
    """QuantizeLinear/DequantizeLinear around every Conv, each weight within half a step of
    its scale of the FP32 graph's, the settings recorded."""
    fp32 = onnx.load(str(ssdlite.ONNX_PATH))
    int8 = onnx.load(str(ssdlite.INT8_ONNX_PATH))
    ops = [n.op_type for n in int8.graph.node]
    assert ops.count("QuantizeLinear") > 100 and ops.count("DequantizeLinear") > 200
    assert not [t for t in int8.graph.initializer if t.data_location == onnx.TensorProto.EXTERNAL]
    quantized, weights = 0, conv_weights(int8)
    assert len(weights) == 88
    for name, want in conv_weights(fp32).items():
        got = weights[name]
        step = np.abs(want).reshape(len(want), -1).max(1) / 127
        error = np.abs(got - want).reshape(len(want), -1).max(1)
        assert (error <= step / 2 + 1e-7).all()
        quantized += int(error.any())
    assert quantized == len(weights)
    record = json.loads({p.key: p.value for p in int8.metadata_props}["mcaptools.quantization"])
    assert record["per_channel"] and not record["reduce_range"] and record["mean_range"]
    assert "sample_logs/day_foxglove.mcap" in record["calibrated_on"]
    assert ssdlite.INT8_ONNX_PATH.stat().st_size < 5_000_000


@pytest.fixture(scope="module")
def int8() -> ssdlite.SSDLiteDetector:
    config = DetectorConfig(min_score=INT8_MIN_SCORE, device="cpu", engine="onnxruntime-int8")
    return ssdlite.SSDLiteDetector(config)


def test_int8_finds_the_pedestrians_fp32_is_sure_of(
    engines: dict[str, ssdlite.SSDLiteDetector], int8: ssdlite.SSDLiteDetector
) -> None:
    """The samples' frames (every other one) and their tiles: every FP32 box scored at least
    INT8_SURE has an int8 box within INT8_BOX_TOLERANCE_PX (each coordinate) and
    INT8_SCORE_TOLERANCE in score."""
    images = views(sample_frames("day_foxglove.mcap", 16)[1::2])  # every other frame
    images += views(sample_frames("night_ros2.mcap", 16)[1::2])
    sure = 0
    for want, got in zip(engines["onnxruntime"].detect(images), int8.detect(images), strict=True):
        for box, score in zip(want.xyxy, want.score, strict=True):
            if score < INT8_SURE:
                continue
            sure += 1
            near = np.abs(got.xyxy - box).max(1) <= INT8_BOX_TOLERANCE_PX
            assert near.any(), f"FP32's box {box.round(1)} ({score:.2f}) not found in int8"
            assert np.abs(got.score[near] - score).min() <= INT8_SCORE_TOLERANCE
    assert sure >= 12, "too few pedestrians to compare"


def test_int8_is_deterministic(int8: ssdlite.SSDLiteDetector) -> None:
    images = sample_frames("night_ros2.mcap", 1)
    for a, b in zip(int8.raw(images), int8.raw(images), strict=True):
        np.testing.assert_array_equal(a, b)
