"""Quantizes the bundled detector's ONNX graph to int8 (`--engine onnxruntime-int8`).

    python tools/quantize_ssdlite.py [--out mcaptools/detect/weights/ssdlite_person.int8.onnx]

Needs onnx (`pip install onnx`, in the test extra; never a dependency of mcaptools): the
quantizer, `onnxruntime.quantization`, imports it.

What it calibrates on: the camera frames of the committed sample logs (sample_logs/*.mcap,
made by `mcaptools simulate`, so the project's own synthetic images, which it may ship a
derivative of; the real sets of ../shared/data are non-commercial and are never used here),
16 day and 16 night frames of 1242x375, each as the pipeline shows it to the detector: the
whole image and its auto tiles (`TileConfig()`, 5 squares of the image height), 192 views,
each preprocessed by `SSDLiteDetector.preprocess` (the graph's resize, [-1, 1]).

The settings (`Settings`), onnxruntime's static quantization, chosen by measurement on
held-out simulated frames (`python benchmarks/int8.py --settings`, BENCHMARKS.md "Int8"):

- QDQ format; activations uint8 with a zero point; weights int8, symmetric.
- One weight scale per output channel: with one per tensor the scores move 4x as far from
  FP32's and the boxes double (the depthwise kernels' channels differ too much for one scale).
- Full 8-bit ranges: `reduce_range` (7-bit weights, which onnxruntime suggests for CPUs
  without VNNI, where its uint8 x int8 kernels may saturate) loses more than half of FP32's
  boxes.
- An activation's range is the mean over the views of each view's minimum and maximum
  (`CalibMovingAverage`, every view in one pass), not the extremes over all views (which
  keep fewer of FP32's boxes).
- Every op onnxruntime can quantize is quantized (Conv, Add, Reshape, Transpose, Concat; the
  ReLU6 clips fold into the ranges), the predictors (the heads' last 1x1 convolutions) too,
  so the logits come out on a grid (the held-out frames' 39 boxes have 15 distinct scores);
  kept float32 (`float_predictors`) they cost 7-32% more time (four runs) and gained no
  recall on any set.
- onnxruntime's quantization pre-processing (`quant_pre_process`) leaves this graph as it is,
  so it is not run.

The result holds all its tensors (3.6 MB; the int8 weights cannot point into the float32
safetensors file as the FP32 graph's do) and records the settings and the calibration in its
metadata ("mcaptools.quantization"). The same bytes on every run on one machine; another
CPU may round the calibration's float32 ranges, and so the scales, in their last bits.
tests/test_engines.py checks that the committed graph is this network's weights quantized
with these settings.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import onnx

from mcaptools.detect import DetectorConfig
from mcaptools.detect.quantize import METADATA_KEY, quantize_graph
from mcaptools.detect.quantize import Settings as QuantizeSettings
from mcaptools.detect.ssdlite import INT8_ONNX_PATH, ONNX_PATH, SSDLiteDetector
from mcaptools.detect.tiling import TileConfig, with_tiles
from mcaptools.io.read import decoded
from mcaptools.types import CameraFrame, Float32Array

REPO = Path(__file__).resolve().parents[1]
CALIBRATION_LOGS = ("sample_logs/day_foxglove.mcap", "sample_logs/night_ros2.mcap")
"""Relative to the repository: the logs whose camera frames calibrate the activations."""


@dataclass(frozen=True)
class Settings:
    """onnxruntime static quantization, QDQ, uint8 activations, int8 weights. `per_channel`:
    a weight scale per output channel, else per tensor. `reduce_range`: 7-bit weights.
    `mean_range`: an activation's range is the mean of the views' minima and maxima, else
    their extremes. `float_predictors`: the heads' last 1x1 convolutions (box encodings and
    logits) and the reshapes after them stay float32 (`predictor_nodes`)."""

    per_channel: bool = True
    reduce_range: bool = False
    mean_range: bool = True
    float_predictors: bool = False


SETTINGS = Settings()
"""What the committed graph is made with."""


PREDICTOR_WEIGHT = re.compile(r"(box|class)_heads\.\d+\.1\.conv\.weight")
"""The weights of the heads' last convolutions (`ssdlite_torch.SSDLiteNet`'s names)."""
OUTPUT_OPS = ("Transpose", "Reshape", "Concat")
"""What the graph does after them: NCHW -> (B, anchors, values), every map concatenated."""


def predictor_nodes(model: onnx.ModelProto) -> list[str]:
    """The nodes from the predictors' convolutions to the outputs."""
    return [
        node.name
        for node in model.graph.node
        if node.op_type in OUTPUT_OPS
        or (node.op_type == "Conv" and PREDICTOR_WEIGHT.fullmatch(node.input[1]))
    ]


def calibration_views(logs: list[Path]) -> list[Float32Array]:
    """Each frame of `logs` and its auto tiles, each a (1, 3, 300, 300) network input."""
    detector = SSDLiteDetector(DetectorConfig(device="cpu", engine="onnxruntime"))
    tiles = TileConfig()
    views = []
    for path in logs:
        for frame in decoded(path):
            if isinstance(frame, CameraFrame):
                for view in with_tiles(frame.rgb, tiles):
                    views.append(detector.preprocess([view]).copy())
    return views


def quantize(
    source: Path, out: Path, views: list[Float32Array], settings: Settings = SETTINGS
) -> None:
    """Writes the int8 graph of `source`, calibrated on `views`, to `out`."""
    graph = onnx.load(str(source), load_external_data=False)
    excluded = predictor_nodes(graph) if settings.float_predictors else []
    quantization = QuantizeSettings(
        per_channel=settings.per_channel,
        reduce_range=settings.reduce_range,
        mean_range=settings.mean_range,
    )
    model = quantize_graph(source, views, quantization, excluded)
    del model.metadata_props[:]
    entry = model.metadata_props.add()
    entry.key, entry.value = METADATA_KEY, json.dumps(record(settings, len(views)), sort_keys=True)
    model.producer_name = "mcaptools tools/quantize_ssdlite.py"
    model.doc_string = (
        f"{source.name} quantized to int8 (QDQ, uint8 activations, int8 weights), calibrated "
        f"on {len(views)} views of the sample logs' camera frames"
    )
    onnx.save(model, str(out))


def record(settings: Settings, views: int) -> dict[str, object]:
    """The graph's metadata: its settings and what calibrated it."""
    return {
        **asdict(settings),
        "format": "QDQ, uint8 activations, int8 weights",
        "calibrated_on": f"{', '.join(CALIBRATION_LOGS)}: camera frames, whole and auto tiles, "
        f"{views} views",
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--source", type=Path, default=ONNX_PATH, help="the FP32 graph")
    parser.add_argument("--out", type=Path, default=INT8_ONNX_PATH)
    args = parser.parse_args(argv)
    views = calibration_views([REPO / log for log in CALIBRATION_LOGS])
    quantize(args.source, args.out, views)
    size = args.out.stat().st_size
    print(f"{args.out}: {size / 1e6:.2f} MB, calibrated on {len(views)} views")
    return 0


if __name__ == "__main__":
    sys.exit(main())
