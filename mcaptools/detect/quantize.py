"""`mcaptools quantize`: a YOLO-family ONNX model of your own in int8, calibrated on the camera
images of your logs, for a CPU with int8 instructions (AVX-512 VNNI, AVX2).

onnxruntime's static quantization (`quantize_static`, QDQ): uint8 activations with a zero
point, int8 weights with one scale per output channel, each activation's range its extremes
over the calibration views. What comes after the graph's last convolution stays float32
(`float_tail`): a YOLOv8 head concatenates box coordinates (0..640) and class scores (0..1)
into one tensor, and one 8-bit scale for both left no score above the detection threshold
(the tests' YOLOv8: recall 0 on nuScenes scene-0523 with every op quantized). The extremes,
not the mean of each view's (as the bundled detector's graph is made): a person's class
logits are high in few views, and their mean range cut the best score on the day sample's
views to 0.27 where FP32 gives 0.67 (0.65 with the extremes; BENCHMARKS.md "Int8 for a model
of your own").

The calibration views are what the detector is shown: `frames` camera images spread evenly
over the logs, each whole and in its auto tiles, letterboxed to the model's input and fed as
its family takes pixels (`YoloDetector.inputs`). The int8 graph keeps the model's metadata
(class names, input size) and records how it was made ("mcaptools.quantization"); it loads
with `--detector OUT.onnx` as the FP32 model does. Its scores are not the FP32 model's: fit
its own calibration (`mcaptools calibrate --detector OUT.onnx`).

Needs the onnx package (`pip install 'mcaptools[quantize]'`): the quantizer imports it.
"""

from __future__ import annotations

import json
import logging
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mcaptools.detect import DetectorConfig
from mcaptools.detect.tiling import TileConfig, with_tiles
from mcaptools.errors import InputError, UsageError
from mcaptools.types import CameraFrame, Float32Array

METADATA_KEY = "mcaptools.quantization"
"""The graph's metadata entry that records the settings and the calibration (JSON)."""


@dataclass(frozen=True)
class Settings:
    """onnxruntime static quantization, QDQ, uint8 activations, int8 weights. `per_channel`:
    a weight scale per output channel, else per tensor. `reduce_range`: 7-bit weights (for
    CPUs without VNNI, where uint8 x int8 kernels may saturate). `mean_range`: an
    activation's range is the mean of the views' minima and maxima, else their extremes.
    `float_tail`: the nodes after the last convolution (`tail_nodes`) stay float32; every
    other op onnxruntime can quantize is."""

    per_channel: bool = True
    reduce_range: bool = False
    mean_range: bool = True
    float_tail: bool = False


MODEL_SETTINGS = Settings(mean_range=False, float_tail=True)
"""For a model of your own (the module docstring)."""


def tail_nodes(model: Any) -> list[str]:
    """The names of the nodes of an `onnx.ModelProto` after its last convolution, in the
    graph's order (topological, as ONNX keeps it)."""
    nodes = list(model.graph.node)
    last = max((i for i, n in enumerate(nodes) if n.op_type == "Conv"), default=len(nodes) - 1)
    return [n.name for n in nodes[last + 1 :]]


class Views:
    """Calibration views, one a batch, as onnxruntime's calibrator reads them (its
    `CalibrationDataReader` protocol)."""

    def __init__(self, views: Sequence[Float32Array], input_name: str) -> None:
        self.views = iter(views)
        self.input_name = input_name

    def get_next(self) -> dict[str, Float32Array] | None:
        view = next(self.views, None)
        return None if view is None else {self.input_name: view}


def quantize_graph(
    source: Path, views: Sequence[Float32Array], settings: Settings, excluded: Sequence[str] = ()
) -> Any:
    """The int8 graph (an `onnx.ModelProto`, for the caller to save) of the ONNX file
    `source`, calibrated on `views` ((1, 3, H, W) inputs), with the source's metadata (but an
    earlier quantization's `METADATA_KEY`). `excluded`: node names left in float32."""
    import onnx
    from onnxruntime.quantization import (
        CalibrationMethod,
        QuantFormat,
        QuantType,
        quantize_static,
    )

    graph = onnx.load(str(source), load_external_data=False)
    if settings.float_tail:
        excluded = [*excluded, *tail_nodes(graph)]
    root = logging.getLogger()
    level = root.level
    root.setLevel(logging.ERROR)  # its advice to pre-process (shape inference) goes to root
    try:
        with tempfile.TemporaryDirectory(prefix="mcaptools-quantize-") as tmp:
            quantized = Path(tmp) / "int8.onnx"
            quantize_static(
                str(source),
                str(quantized),
                Views(views, graph.graph.input[0].name),
                quant_format=QuantFormat.QDQ,
                activation_type=QuantType.QUInt8,
                weight_type=QuantType.QInt8,
                per_channel=settings.per_channel,
                reduce_range=settings.reduce_range,
                calibrate_method=CalibrationMethod.MinMax,
                nodes_to_exclude=list(excluded),
                extra_options={"CalibMovingAverage": settings.mean_range},
            )
            model = onnx.load(str(quantized))
    finally:
        root.setLevel(level)
    del model.metadata_props[:]
    model.metadata_props.extend(p for p in graph.metadata_props if p.key != METADATA_KEY)
    return model


def require_onnx() -> None:
    """UsageError when the quantizer's onnx package is missing."""
    try:
        import onnx  # noqa: F401
        import onnxruntime.quantization  # noqa: F401
    except ImportError as err:
        raise UsageError(
            f"quantizing needs the onnx package ({err}): pip install 'mcaptools[quantize]'"
        ) from err


def camera_images(logs: Sequence[Path], frames: int) -> Iterator[CameraFrame]:
    """`frames` camera images spread evenly over `logs` (all of them where they hold fewer),
    decoded as the pipeline decodes them."""
    from mcaptools.io.read import LogReader, RawMessage

    counts = []
    for path in logs:
        reader = LogReader(path)
        reader.survey()
        counts.append(
            sum(
                1
                for item in reader.stream()
                if isinstance(item, RawMessage) and reader.decode_header(item) is not None
            )
        )
    total = sum(counts)
    if total == 0:
        raise InputError(
            f"{', '.join(map(str, logs))}: no camera image to calibrate on; give a log with "
            "camera images (mcaptools info LOG lists its topics)"
        )
    picks = {round(k * total / min(frames, total)) for k in range(min(frames, total))}
    index = 0
    for path in logs:
        reader = LogReader(path)
        reader.survey()
        for item in reader.stream():
            if not isinstance(item, RawMessage) or reader.decode_header(item) is None:
                continue
            if index in picks:
                decoded = reader.decode(item)
                if isinstance(decoded, CameraFrame):
                    yield decoded
            index += 1


def quantize_model(
    model: Path,
    out: Path,
    logs: Sequence[Path],
    frames: int = 16,
    person_class: int | None = None,
    settings: Settings = MODEL_SETTINGS,
) -> int:
    """Writes the int8 graph of the YOLO-family ONNX export `model` to `out` (the module
    docstring), calibrated on `frames` camera images of `logs`; the number of views."""
    from mcaptools.detect.loader import load_detector
    from mcaptools.detect.yolo import YoloDetector

    if model.suffix.lower() != ".onnx":
        raise UsageError(f"{model}: quantize takes an ONNX export (.onnx) of a model of your own")
    if frames < 1:
        raise UsageError(f"--frames must be >= 1, got {frames}")
    detector = load_detector(
        str(model), DetectorConfig(device="cpu", calibration="none"), person_class
    )
    require_onnx()
    if not isinstance(detector, YoloDetector):
        raise UsageError(
            f"{model}: quantize takes YOLOv5, YOLOv8 and YOLOX exports (a DETR-family model "
            "is not quantized here); run it in FP32"
        )
    if getattr(detector.runner, "dtype", None) != np.float32:
        raise UsageError(f"{model}: its input is not float32; quantize an FP32 export")
    tiles = TileConfig()
    views = [
        detector.inputs([view])
        for frame in camera_images(logs, frames)
        for view in with_tiles(frame.rgb, tiles)
    ]
    quantized = quantize_graph(model, views, settings)
    entry = quantized.metadata_props.add()
    entry.key = METADATA_KEY
    entry.value = json.dumps(
        {
            **asdict(settings),
            "format": "QDQ, uint8 activations, int8 weights",
            "source": model.name,
            "calibrated_on": f"{', '.join(p.name for p in logs)}: {frames} camera frames at "
            f"most, whole and auto tiles, {len(views)} views",
        },
        sort_keys=True,
    )
    quantized.producer_name = "mcaptools quantize"
    import onnx

    onnx.save(quantized, str(out))
    return len(views)
