"""`mcaptools quantize`: a YOLO-family ONNX model of your own in int8, calibrated on a log."""

from __future__ import annotations

import json
from pathlib import Path

import onnx
import pytest
import torch
from typer.testing import CliRunner

from mcaptools.boxes import iou_matrix
from mcaptools.cli import app
from mcaptools.detect import DetectorConfig
from mcaptools.detect.loader import load_detector
from mcaptools.detect.quantize import METADATA_KEY, quantize_model
from mcaptools.detect.tiling import TileConfig, with_tiles
from mcaptools.detect.yolo import Layout
from mcaptools.errors import InputError, UsageError
from mcaptools.io.read import decoded
from mcaptools.types import CameraFrame
from tests.support.logs import write_log
from tests.test_yolo import (
    INPUT_H,
    INPUT_W,
    PERSON_CLASS,
    PlantedYolo,
    export_torchscript,
    fall_detection,  # noqa: F401  (a fixture)
    onnx_metadata,
    with_square,
)

REPO = Path(__file__).resolve().parents[1]
DAY = REPO / "sample_logs" / "day_foxglove.mcap"
runner = CliRunner(env={"COLUMNS": "200"})


class ConvPlanted(torch.nn.Module):
    """A convolution (the identity, so the planted model's bright square stays bright) in
    front of `PlantedYolo`: something for the quantizer to quantize."""

    def __init__(self) -> None:
        super().__init__()
        self.conv = torch.nn.Conv2d(3, 3, 1)
        with torch.no_grad():
            self.conv.weight.copy_(torch.eye(3).reshape(3, 3, 1, 1))
            self.conv.bias.zero_()
        self.head = PlantedYolo(Layout.V8)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.conv(x))  # type: ignore[no-any-return]


def conv_model(path: Path) -> Path:
    torch.onnx.export(
        ConvPlanted().eval(),
        (torch.zeros(1, 3, INPUT_H, INPUT_W),),
        str(path),
        dynamo=False,
        input_names=["images"],
        output_names=["output0"],
        dynamic_axes={"images": {0: "batch"}, "output0": {0: "batch"}},
        opset_version=17,
    )
    model = onnx.load(str(path))
    for key, value in onnx_metadata(imgsz=f"[{INPUT_H}, {INPUT_W}]").items():
        prop = model.metadata_props.add()
        prop.key, prop.value = key, value
    onnx.save(model, str(path))
    return path


def test_the_int8_graph_is_the_convolutions_quantized_and_keeps_the_metadata(
    tmp_path: Path,
) -> None:
    source = conv_model(tmp_path / "m.onnx")
    out = tmp_path / "m.int8.onnx"
    views = quantize_model(source, out, [DAY], frames=3)
    assert views == 3 * 6  # each 1242x375 frame whole and in its 5 auto tiles
    model = onnx.load(str(out))
    ops = [n.op_type for n in model.graph.node]
    assert ops.count("QuantizeLinear") >= 2 and ops.count("DequantizeLinear") >= 2
    conv = next(n for n in model.graph.node if n.op_type == "Conv")
    dequantized = {n.output[0] for n in model.graph.node if n.op_type == "DequantizeLinear"}
    assert conv.input[0] in dequantized and conv.input[1] in dequantized  # input and weight
    meta = {p.key: p.value for p in model.metadata_props}
    assert meta["names"] == onnx_metadata()["names"]  # the class names come along
    record = json.loads(meta[METADATA_KEY])
    assert record["float_tail"] and not record["mean_range"] and record["source"] == "m.onnx"
    assert "day_foxglove.mcap" in record["calibrated_on"]


def test_the_int8_model_loads_and_finds_what_the_fp32_model_finds(tmp_path: Path) -> None:
    source = conv_model(tmp_path / "m.onnx")
    out = tmp_path / "m.int8.onnx"
    quantize_model(source, out, [DAY], frames=2)
    config = DetectorConfig(device="cpu", calibration="none")
    image = with_square(INPUT_W * 2, INPUT_H * 2, (100, 60, 140, 150))
    fp32, int8 = (load_detector(str(p), config).detect([image])[0] for p in (source, out))
    assert len(fp32) and len(int8) == len(fp32)
    assert iou_matrix(fp32.xyxy, int8.xyxy).max(axis=1).min() > 0.95


def test_what_quantize_refuses(tmp_path: Path) -> None:
    onnx_model = conv_model(tmp_path / "m.onnx")
    with pytest.raises(UsageError, match="takes an ONNX export"):
        quantize_model(export_torchscript(tmp_path / "m.torchscript"), tmp_path / "o.onnx", [DAY])
    with pytest.raises(UsageError, match="frames must be >= 1"):
        quantize_model(onnx_model, tmp_path / "o.onnx", [DAY], frames=0)
    empty = write_log(tmp_path / "lidar_only.mcap", frames=2, cameras=())
    with pytest.raises(InputError, match="no camera image to calibrate on"):
        quantize_model(onnx_model, tmp_path / "o.onnx", [empty])
    assert not (tmp_path / "o.onnx").exists()


def test_the_command_writes_the_model_and_says_what_next(tmp_path: Path) -> None:
    source = conv_model(tmp_path / "m.onnx")
    out = tmp_path / "m.int8.onnx"
    result = runner.invoke(
        app, ["quantize", str(source), str(out), "--log", str(DAY), "--frames", "2"]
    )
    assert result.exit_code == 0, result.output
    assert "wrote" in result.output and "mcaptools calibrate --detector" in result.output
    assert "WARNING" not in result.output
    assert out.is_file()
    same = runner.invoke(app, ["quantize", str(source), str(source), "--log", str(DAY)])
    assert same.exit_code == 2 and "Traceback" not in same.output
    assert onnx.load(str(source)).graph.node[0].op_type == "Conv"  # the model untouched


def test_the_real_yolo_in_int8_finds_the_pedestrians_fp32_is_sure_of(
    fall_detection: Path,  # noqa: F811
    tmp_path: Path,
) -> None:
    """The tests' YOLOv8 quantized on 4 frames of the day sample log, run on 5 others, each
    whole and in its tiles (as the pipeline shows them): of the boxes FP32 scores 0.5 or more
    (raw), int8 finds nearly all at the same place."""
    out = tmp_path / "fall.int8.onnx"
    quantize_model(fall_detection, out, [DAY], frames=4, person_class=PERSON_CLASS)
    config = DetectorConfig(device="cpu", calibration="none")
    fp32 = load_detector(str(fall_detection), config, PERSON_CLASS)
    int8 = load_detector(str(out), config, PERSON_CLASS)
    frames = [m.rgb for m in decoded(DAY) if isinstance(m, CameraFrame)][1::3][:5]
    views = [view for frame in frames for view in with_tiles(frame, TileConfig())]
    sure = found = 0
    for want, got in zip(fp32.detect(views), int8.detect(views), strict=True):
        keep = want.score >= 0.5
        sure += int(keep.sum())
        if keep.any() and len(got):
            found += int((iou_matrix(want.xyxy[keep], got.xyxy).max(axis=1) >= 0.7).sum())
    assert sure >= 10
    assert found >= 0.85 * sure
