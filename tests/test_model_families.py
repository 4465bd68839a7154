"""Model files beside YOLOv5/YOLOv8 (`--detector PATH`): YOLOX, RT-DETR (and D-FINE, which
exports the same signature) and RF-DETR ONNX exports, and the refusal of a layout that is not
recognised for sure.

Their real weights cannot be fetched here, so each test builds a small ONNX graph with the
signature the family's exporter writes (input and output names, shapes, dtypes), whose outputs
put known boxes at known places: a person, a box of another class, a person below the score
floor, and a "probed" person whose score is computed from the mean of the input's first
channel, so that only the family's own preprocessing (colour order, scale, normalisation) of a
one-colour image gives the expected score.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from mcaptools.detect import DetectorConfig
from mcaptools.detect.detr import DetrDetector, Family, signature_family
from mcaptools.detect.loader import load_detector
from mcaptools.detect.yolo import (
    GraphNames,
    Layout,
    YoloDetector,
    output_layout,
    yolox_grid,
)
from mcaptools.errors import UsageError
from mcaptools.types import Boxes, UInt8Array
from tests.conftest import SAMPLE_LOGS

onnx = pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")
from onnx import TensorProto, helper, numpy_helper  # noqa: E402

OPSET, IR_VERSION = 17, 8
F32, I64 = TensorProto.FLOAT, TensorProto.INT64
CPU = DetectorConfig(device="cpu")
MIN_SCORE = CPU.min_score
RED, BLUE = (255, 0, 0), (0, 0, 255)


def one_colour(width: int, height: int, rgb: tuple[int, int, int]) -> UInt8Array:
    return np.full((height, width, 3), rgb, np.uint8)


def save(
    path: Path, nodes: list[Any], inputs: list[Any], outputs: list[Any], **consts: Any
) -> Path:
    """An ONNX model of `nodes`, its constants given as arrays by name."""
    init = [numpy_helper.from_array(np.asarray(v), k) for k, v in consts.items()]
    graph = helper.make_graph(nodes, path.stem, inputs, outputs, init)
    model = helper.make_model(
        graph, opset_imports=[helper.make_opsetid("", OPSET)], ir_version=IR_VERSION
    )
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def channel_mean(image: str, shape: list[int]) -> tuple[list[Any], dict[str, Any]]:
    """Nodes computing `stat`: the mean of channel 0 of `image`, per image, in `shape`."""
    nodes = [
        helper.make_node("Slice", [image, "c0", "c1", "c_axis"], ["first_channel"]),
        helper.make_node("ReduceMean", ["first_channel"], ["mean"], axes=[1, 2, 3]),
        helper.make_node("Reshape", ["mean", "stat_shape"], ["stat"]),
    ]
    consts = {
        "c0": np.array([0]),
        "c1": np.array([1]),
        "c_axis": np.array([1]),
        "stat_shape": np.array(shape),
    }
    return nodes, consts


# --- YOLOX ----------------------------------------------------------------------------------

YOLOX_INPUT = (640, 640)
CLASSES = 80
PERSON, CAR = 0, 2
YOLOX_STRIDES = (8, 16, 32)
# (model-input box, stride of its row, objectness, person score, car score)
YOLOX_PERSON = ((100.0, 200.0, 180.0, 400.0), 16, 0.95, 0.8, 0.0)
YOLOX_CAR = ((300.0, 300.0, 500.0, 420.0), 32, 1.0, 0.5, 0.9)  # person high, not its best
YOLOX_PROBED = ((400.0, 40.0, 440.0, 120.0), 8, 1.0, 0.0, 0.0)  # person = 0.9 * B / 255
PROBED_GAIN = 0.9
P_SCORE = 0.95 * 0.8


def cells(input_size: tuple[int, int]) -> list[tuple[int, int, int]]:
    """(column, row, stride) of each YOLOX row: grid after grid, row after row (YOLOX's
    demo_postprocess)."""
    width, height = input_size
    return [(x, y, s) for s in YOLOX_STRIDES for y in range(height // s) for x in range(width // s)]


def yolox_background(input_size: tuple[int, int], decoded: bool) -> np.ndarray:
    """(N, 85) rows of no object: each cell's box at its cell, one stride wide, as offsets
    (0.5, 0.5, log 1, log 1) or, `decoded`, in pixels."""
    grid = np.array(cells(input_size), np.float64)
    rows = np.zeros((len(grid), 5 + CLASSES))
    if decoded:
        rows[:, :2], rows[:, 2:4] = (grid[:, :2] + 0.5) * grid[:, 2:], grid[:, 2:]
    else:
        rows[:, :2] = 0.5
    return rows


def plant(
    rows: np.ndarray,
    input_size: tuple[int, int],
    planted: tuple[tuple[float, float, float, float], int, float, float, float],
    decoded: bool,
) -> int:
    """Writes a box of model-input pixels into the row of the cell of its centre (at its
    stride), as offsets and log sizes or, `decoded`, pixels; returns the row's index."""
    (x0, y0, x1, y1), stride, objectness, person, car = planted
    cx, cy, w, h = (x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0
    gx, gy = int(cx // stride), int(cy // stride)
    i = cells(input_size).index((gx, gy, stride))
    if decoded:
        rows[i, :4] = cx, cy, w, h
    else:
        rows[i, :4] = cx / stride - gx, cy / stride - gy, math.log(w / stride), math.log(h / stride)
    rows[i, 4], rows[i, 5 + PERSON], rows[i, 5 + CAR] = objectness, person, car
    return i


def yolox_rows(decoded: bool) -> tuple[np.ndarray, int]:
    """The rows of the 640x640 YOLOX: the person, the car and the probed person planted; and
    the probed row's index."""
    rows = yolox_background(YOLOX_INPUT, decoded)
    plant(rows, YOLOX_INPUT, YOLOX_PERSON, decoded)
    plant(rows, YOLOX_INPUT, YOLOX_CAR, decoded)
    return rows, plant(rows, YOLOX_INPUT, YOLOX_PROBED, decoded)


def yolox_graph(
    path: Path,
    rows: np.ndarray,
    probed: int | None = None,
    input_size: tuple[int, int] = YOLOX_INPUT,
    names: tuple[str, str] = ("images", "output"),
) -> Path:
    """A YOLOX export's signature: `images` (1, 3, H, W) -> `output` (1, N, 5 + C) = `rows`,
    the person score of row `probed` set to PROBED_GAIN * (mean of channel 0) / 255."""
    width, height = input_size
    gain = np.zeros((1, *rows.shape), np.float32)
    constant = rows[None].astype(np.float32)
    if probed is not None:
        gain[0, probed, 5 + PERSON] = PROBED_GAIN / 255
        constant[0, probed, 5 + PERSON] = 0.0
    stat, consts = channel_mean(names[0], [-1, 1, 1])
    nodes = [
        *stat,
        helper.make_node("Mul", ["gain", "stat"], ["probe"]),
        helper.make_node("Add", ["rows", "probe"], [names[1]]),
    ]
    inputs = [helper.make_tensor_value_info(names[0], F32, [1, 3, height, width])]
    outputs = [helper.make_tensor_value_info(names[1], F32, [1, *rows.shape])]
    return save(path, nodes, inputs, outputs, rows=constant, gain=gain, **consts)


def nearest(boxes: Boxes, box: tuple[float, ...]) -> int:
    return int(np.argmin(np.abs(boxes.xyxy - np.asarray(box)).sum(axis=1)))


@pytest.fixture(scope="module", params=["offsets", "decoded"])
def yolox(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> YoloDetector:
    """A YOLOX export as Megvii's exporter writes it, boxes as grid offsets (the default) or
    decoded to pixels (`--decode_in_inference`)."""
    rows, probed = yolox_rows(decoded=request.param == "decoded")
    path = yolox_graph(tmp_path_factory.mktemp("yolox") / "yolox_s.onnx", rows, probed)
    detector = load_detector(str(path), CPU, person_class=PERSON)
    assert isinstance(detector, YoloDetector)
    assert detector.layout is Layout.YOLOX
    assert (detector.grid is None) == (request.param == "decoded")
    return detector


@pytest.mark.parametrize(
    ("size", "scale"),
    [
        pytest.param((640, 640), 1.0, id="input-size"),
        pytest.param((960, 720), 1.5, id="landscape"),  # 640x480 at the top, not centred
        pytest.param((480, 960), 1.5, id="portrait"),  # 320x640 at the left, not centred
    ],
)
def test_yolox_boxes_come_back_in_image_pixels(
    yolox: YoloDetector, size: tuple[int, int], scale: float
) -> None:
    (boxes,) = yolox.detect([one_colour(*size, RED)])
    # the person; the car (person not its best class) and the probed row (no blue) are not
    assert len(boxes) == 1
    np.testing.assert_allclose(boxes.xyxy[0], np.array(YOLOX_PERSON[0]) * scale, atol=1e-3)
    assert boxes.score[0] == pytest.approx(P_SCORE, abs=1e-5)


def test_yolox_is_fed_bgr_unscaled(yolox: YoloDetector) -> None:
    """A blue image: channel 0 of the input is 255 only if it is BGR and not scaled to [0, 1]."""
    red, blue = yolox.detect([one_colour(640, 640, RED), one_colour(640, 640, BLUE)])
    assert len(red) == 1
    i = nearest(blue, YOLOX_PROBED[0])
    np.testing.assert_allclose(blue.xyxy[i], YOLOX_PROBED[0], atol=1e-3)
    assert blue.score[i] == pytest.approx(PROBED_GAIN, abs=1e-4)


# --- recognising YOLOv5 from YOLOX ----------------------------------------------------------

SMALL = (320, 320)
"""Input of the recognition graphs: 2100 cells at strides 8, 16, 32."""
YOLOX_GRAPH = GraphNames(("images",), ("output",))
V5_GRAPH = GraphNames(("images",), ("output0",))

LAYOUTS = [
    # (output shape, classes named in metadata, graph names, expected)
    pytest.param((1, 6300, 85), None, YOLOX_GRAPH, Layout.V5, id="3-per-cell-is-yolov5"),
    pytest.param((1, 6300, 85), None, V5_GRAPH, Layout.V5, id="3-per-cell-v7-names"),
    pytest.param((1, 2100, 85), None, YOLOX_GRAPH, Layout.YOLOX, id="1-per-cell-is-yolox"),
    pytest.param((1, 2100, 85), 80, YOLOX_GRAPH, Layout.V5, id="metadata-names-yolov5"),
    pytest.param((1, 8400, 85), None, YOLOX_GRAPH, UsageError, id="yolox-rows-of-640"),
    pytest.param((1, 2100, 85), None, V5_GRAPH, UsageError, id="1-per-cell-other-names"),
    pytest.param((1, 2000, 85), None, YOLOX_GRAPH, UsageError, id="per-cell-neither"),
    pytest.param((1, 84, 2100), None, V5_GRAPH, Layout.V8, id="features-first-yolov8"),
]


@pytest.mark.parametrize(("shape", "classes", "graph", "expected"), LAYOUTS)
def test_rows_first_outputs_by_rows_per_grid_cell(
    shape: tuple[int, ...], classes: int | None, graph: GraphNames, expected: object
) -> None:
    if expected is UsageError:
        with pytest.raises(UsageError, match=r"^m\.onnx: output of shape \[1, \d+, 85\].*"):
            output_layout(shape, classes, "m.onnx", SMALL, graph)
    else:
        assert output_layout(shape, classes, "m.onnx", SMALL, graph) == (expected, 80)


SAME_NAMES_PERSON = ((100.0, 90.0, 140.0, 150.0), 8, 1.0, 0.9, 0.0)
"""A person in the 320x320 input, where a 640x320 image lies in it both centred (rows 80 to
240, as YOLOv5 places it) and at the top (rows 0 to 160, as YOLOX does)."""


@pytest.mark.parametrize(
    ("per_cell", "layout", "in_image"),
    [
        (3, Layout.V5, (200.0, 20.0, 280.0, 140.0)),  # (y - 80) * 2
        (1, Layout.YOLOX, (200.0, 180.0, 280.0, 300.0)),  # y * 2
    ],
    ids=["yolov5", "yolox"],
)
def test_yolov5_and_yolox_under_the_same_names_load_as_themselves(
    tmp_path: Path, per_cell: int, layout: Layout, in_image: tuple[float, ...]
) -> None:
    """Old YOLOv5 exports name their output `output`, as YOLOX does, and carry no metadata:
    the rows per grid cell tell them apart, and each is decoded and placed as its own."""
    if layout is Layout.V5:
        rows = np.tile(yolox_background(SMALL, decoded=False), (per_cell, 1))
        (x0, y0, x1, y1), _, objectness, person, _ = SAME_NAMES_PERSON
        rows[0, :6] = (x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0, objectness, person
    else:
        rows = yolox_background(SMALL, decoded=False)
        plant(rows, SMALL, SAME_NAMES_PERSON, decoded=False)
    path = yolox_graph(tmp_path / "m.onnx", rows, input_size=SMALL)
    detector = load_detector(str(path), CPU, person_class=PERSON)
    assert isinstance(detector, YoloDetector) and detector.layout is layout
    (boxes,) = detector.detect([one_colour(640, 320, RED)])
    np.testing.assert_allclose(boxes.xyxy, [in_image], atol=1e-3)
    assert boxes.score[0] == pytest.approx(0.9, abs=1e-6)


def test_yolox_boxes_read_as_offsets_or_pixels_or_refused() -> None:
    offsets = yolox_background(SMALL, decoded=False)
    pixels = yolox_background(SMALL, decoded=True)
    assert yolox_grid(offsets.astype(np.float32), SMALL, "m.onnx") is not None
    assert yolox_grid(pixels.astype(np.float32), SMALL, "m.onnx") is None
    scattered = np.random.default_rng(0).uniform(0, 1e4, offsets.shape).astype(np.float32)
    with pytest.raises(UsageError, match=r"m\.onnx: read as YOLOX, its box centres"):
        yolox_grid(scattered, SMALL, "m.onnx")


# --- RT-DETR / D-FINE -----------------------------------------------------------------------

QUERIES = 300
# (normalised x_min, y_min, x_max, y_max, score, label) of the planted queries
RT_PERSON = (0.1, 0.2, 0.3, 0.9, 0.7, PERSON)
RT_CAR = (0.5, 0.5, 0.8, 0.7, 0.9, CAR)
RT_WEAK = (0.6, 0.1, 0.7, 0.4, 0.2, PERSON)  # below the score floor
RT_PROBED = (0.4, 0.3, 0.5, 0.8, 0.0, PERSON)  # score = 0.8 * mean of channel 0
RT_GAIN = 0.8


def rtdetr_graph(path: Path, input_size: tuple[int, int]) -> Path:
    """The signature of lyuwenyu's RT-DETR export (D-FINE's alike): `images` (N, 3, H, W) and
    `orig_target_sizes` (N, 2) int64 -> `labels` (N, Q) int64, `boxes` (N, Q, 4) xyxy scaled
    to the sizes, `scores` (N, Q)."""
    width, height = input_size
    planted = np.zeros((QUERIES, 6))
    planted[:4] = [RT_PERSON, RT_CAR, RT_WEAK, RT_PROBED]
    gain = np.zeros((1, QUERIES), np.float32)
    gain[0, 3] = RT_GAIN
    stat, consts = channel_mean("images", [-1, 1])
    nodes = [
        *stat,
        helper.make_node("Mul", ["gain", "stat"], ["probe"]),
        helper.make_node("Add", ["scores0", "probe"], ["scores"]),
        helper.make_node("Cast", ["orig_target_sizes"], ["sizes"], to=F32),
        helper.make_node("Tile", ["sizes", "twice"], ["sizes4"]),
        helper.make_node("Unsqueeze", ["sizes4", "query_axis"], ["scale"]),
        helper.make_node("Mul", ["boxes0", "scale"], ["boxes"]),
        helper.make_node("Shape", ["orig_target_sizes"], ["batch"], end=1),
        helper.make_node("Concat", ["batch", "queries"], ["labels_shape"], axis=0),
        helper.make_node("Expand", ["labels0", "labels_shape"], ["labels"]),
    ]
    inputs = [
        helper.make_tensor_value_info("images", F32, ["N", 3, height, width]),
        helper.make_tensor_value_info("orig_target_sizes", I64, ["N", 2]),
    ]
    outputs = [
        helper.make_tensor_value_info("labels", I64, ["N", QUERIES]),
        helper.make_tensor_value_info("boxes", F32, ["N", QUERIES, 4]),
        helper.make_tensor_value_info("scores", F32, ["N", QUERIES]),
    ]
    return save(
        path,
        nodes,
        inputs,
        outputs,
        boxes0=planted[None, :, :4].astype(np.float32),
        scores0=planted[None, :, 4].astype(np.float32),
        labels0=planted[None, :, 5].astype(np.int64),
        gain=gain,
        twice=np.array([1, 2]),
        query_axis=np.array([1]),
        queries=np.array([QUERIES]),
        **consts,
    )


def in_pixels(box: tuple[float, ...], width: int, height: int) -> np.ndarray:
    return np.array(box[:4]) * [width, height, width, height]


@pytest.mark.parametrize("input_size", [(640, 640), (640, 384)], ids=["640x640", "640x384"])
def test_rtdetr_boxes_come_back_in_image_pixels(
    tmp_path: Path, input_size: tuple[int, int]
) -> None:
    """Two images of other sizes in one pass: each image's boxes in its own pixels (resized
    without keeping the aspect), the person's only, at the graph's scores."""
    path = rtdetr_graph(tmp_path / "rtdetr_r18vd.onnx", input_size)
    detector = load_detector(str(path), CPU, person_class=PERSON)
    assert isinstance(detector, DetrDetector) and detector.family is Family.RTDETR
    assert detector.input_size == input_size
    red, blue = detector.detect([one_colour(1280, 720, RED), one_colour(500, 900, BLUE)])
    # red: channel 0 (R, in [0, 1]) is 1, the probed person scores 0.8; blue: 0, not found
    np.testing.assert_allclose(red.score, [RT_GAIN, RT_PERSON[4]], atol=1e-4)
    np.testing.assert_allclose(
        red.xyxy, [in_pixels(RT_PROBED, 1280, 720), in_pixels(RT_PERSON, 1280, 720)], atol=1e-3
    )
    np.testing.assert_allclose(blue.score, [RT_PERSON[4]], atol=1e-4)
    np.testing.assert_allclose(blue.xyxy, [in_pixels(RT_PERSON, 500, 900)], atol=1e-3)


# --- RF-DETR --------------------------------------------------------------------------------

RF_INPUT = 384
"""RF-DETR Nano's resolution."""
RF_CLASSES = 91
COCO_PERSON, COCO_CAR = 1, 3
RED_NORMALISED = (1.0 - 0.485) / 0.229
"""Channel 0 of a red image, normalised with ImageNet's mean and std, as RF-DETR takes it."""
# (normalised cx, cy, w, h) and person logit of the planted queries
RF_PERSON = ((0.2, 0.5, 0.1, 0.6), 1.5)
RF_CAR = ((0.6, 0.6, 0.3, 0.2), -5.0)  # car logit 4
RF_PROBED = ((0.7, 0.3, 0.1, 0.4), 2.0)  # logit 2 on a red image fed as RF-DETR takes it
RF_PROBE_SLOPE = 5.0 / (RED_NORMALISED - 1.0)
"""Logit per unit of the probed mean: 2 at RED_NORMALISED, -3 at 1.0 (not normalised)."""


def sigmoid(x: float) -> float:
    return 1.0 / (1.0 + math.exp(-x))


def rfdetr_graph(path: Path) -> Path:
    """The signature of roboflow's RF-DETR export: `input` (1, 3, R, R) -> `dets` (1, Q, 4)
    normalised cx, cy, w, h and `labels` (1, Q, 91) logits."""
    dets = np.zeros((1, QUERIES, 4), np.float32)
    logits = np.full((1, QUERIES, RF_CLASSES), -10.0, np.float32)
    gain = np.zeros_like(logits)
    for q, (box, logit) in enumerate((RF_PERSON, RF_CAR, RF_PROBED)):
        dets[0, q] = box
        logits[0, q, COCO_PERSON] = logit
    logits[0, 1, COCO_CAR] = 4.0
    logits[0, 2, COCO_PERSON] = RF_PROBED[1] - RF_PROBE_SLOPE * RED_NORMALISED
    gain[0, 2, COCO_PERSON] = RF_PROBE_SLOPE
    stat, consts = channel_mean("input", [-1, 1, 1])
    nodes = [
        *stat,
        helper.make_node("Mul", ["gain", "stat"], ["probe"]),
        helper.make_node("Add", ["logits", "probe"], ["labels"]),
        helper.make_node("Identity", ["dets0"], ["dets"]),
    ]
    inputs = [helper.make_tensor_value_info("input", F32, [1, 3, RF_INPUT, RF_INPUT])]
    outputs = [
        helper.make_tensor_value_info("dets", F32, [1, QUERIES, 4]),
        helper.make_tensor_value_info("labels", F32, [1, QUERIES, RF_CLASSES]),
    ]
    return save(path, nodes, inputs, outputs, dets0=dets, logits=logits, gain=gain, **consts)


def cxcywh_in_pixels(box: tuple[float, ...], width: int, height: int) -> np.ndarray:
    cx, cy, w, h = box
    corners = np.array([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2])
    return corners * [width, height, width, height]


def test_rfdetr_boxes_come_back_in_image_pixels(tmp_path: Path) -> None:
    """Fixed batch 1 (as RF-DETR exports): two images in two passes; ImageNet-normalised RGB
    is what gives the probed person its logit of 2."""
    detector = load_detector(str(rfdetr_graph(tmp_path / "rf-detr-nano.onnx")), CPU, COCO_PERSON)
    assert isinstance(detector, DetrDetector) and detector.family is Family.RFDETR
    assert detector.input_size == (RF_INPUT, RF_INPUT) and detector.runner.fixed_batch == 1
    red, blue = detector.detect([one_colour(1280, 720, RED), one_colour(640, 480, BLUE)])
    # the probed logit is 4 x a float32 mean over 147456 values: good to 1e-4, not the last bit
    np.testing.assert_allclose(red.score, [sigmoid(2.0), sigmoid(1.5)], atol=1e-3)
    expected = [cxcywh_in_pixels(box, 1280, 720) for box, _ in (RF_PROBED, RF_PERSON)]
    np.testing.assert_allclose(red.xyxy, expected, atol=1e-3)
    np.testing.assert_allclose(blue.score, [sigmoid(1.5)], atol=1e-5)
    np.testing.assert_allclose(blue.xyxy, [cxcywh_in_pixels(RF_PERSON[0], 640, 480)], atol=1e-3)


@pytest.mark.parametrize(
    ("graph", "expected"),
    [
        (GraphNames(("images", "orig_target_sizes"), ("labels", "boxes", "scores")), Family.RTDETR),
        (GraphNames(("orig_target_sizes", "images"), ("scores", "labels", "boxes")), Family.RTDETR),
        (GraphNames(("input",), ("dets", "labels")), Family.RFDETR),
        (GraphNames(("input",), ("dets", "labels", "masks")), Family.RFDETR),
        (GraphNames(("images",), ("labels", "boxes", "scores")), None),  # no sizes input
        (GraphNames(("input",), ("dets",)), None),
        (GraphNames(("images",), ("output",)), None),
    ],
)
def test_detr_signatures_by_their_names(graph: GraphNames, expected: Family | None) -> None:
    assert signature_family(graph) is expected


# --- refused --------------------------------------------------------------------------------


def noise_graph(path: Path, names: tuple[str, str], normal: bool = False) -> Path:
    """A YOLOX-shaped (1, 8400, 85) graph of random values: uniform in [0, 1] as a random
    head's sigmoids are, or normal (not scores at all)."""
    rng = np.random.default_rng(7)
    shape = (len(cells(YOLOX_INPUT)), 5 + CLASSES)
    rows = rng.standard_normal(shape) if normal else rng.uniform(0.0, 1.0, shape)
    return yolox_graph(path, rows, names=names)


REFUSED: list[tuple[str, Any, dict[str, Any], str]] = [
    (
        "yolox-shaped, not yolox's names",
        lambda tmp: noise_graph(tmp / "m.onnx", ("images", "output0")),
        {"person_class": PERSON},
        r"m\.onnx: output of shape \[1, 8400, 85\] and no metadata: 8400 rows, one per grid "
        r"cell .* pass --model-layout yolox$",
    ),
    (
        "yolox's names, not scores",
        lambda tmp: noise_graph(tmp / "m.onnx", ("images", "output"), normal=True),
        {"person_class": PERSON},
        r"m\.onnx: read as yolox, its scores on a blank input run from -",
    ),
    (
        "yolox named, rows not per cell",
        lambda tmp: yolox_graph(tmp / "m.onnx", np.zeros((2000, 85)), input_size=SMALL),
        {"person_class": PERSON, "model_layout": "yolox"},
        r"m\.onnx: output of shape \[1, 2000, 85\]: 2000 rows, not one per grid cell",
    ),
    (
        "rtdetr named, yolo graph",
        lambda tmp: noise_graph(tmp / "m.onnx", ("images", "output")),
        {"person_class": PERSON, "model_layout": "rtdetr"},
        r"m\.onnx: --model-layout rtdetr reads an export with inputs \['images', "
        r"'orig_target_sizes'\] and outputs \['labels', 'boxes', 'scores'\]",
    ),
    (
        "rtdetr, no person class",
        lambda tmp: rtdetr_graph(tmp / "m.onnx", (640, 640)),
        {},
        r"m\.onnx: an RT-DETR/D-FINE export .* pass --person-class INDEX \(0 for one trained",
    ),
    (
        "rfdetr, no person class",
        lambda tmp: rfdetr_graph(tmp / "m.onnx"),
        {},
        r"m\.onnx: an RF-DETR export .* pass --person-class INDEX \(1 for one trained",
    ),
    (
        "rfdetr, person class past its logits",
        lambda tmp: rfdetr_graph(tmp / "m.onnx"),
        {"person_class": 91},
        r"m\.onnx: --person-class 91 is not a class \(its labels output has 91 classes",
    ),
]


@pytest.mark.parametrize(
    ("make", "options", "message"), [r[1:] for r in REFUSED], ids=[r[0] for r in REFUSED]
)
def test_unrecognised_or_misnamed_models_are_refused(
    tmp_path: Path, make: Any, options: dict[str, Any], message: str
) -> None:
    path = make(tmp_path)
    layout = options.get("model_layout", "auto")
    config = DetectorConfig(device="cpu", model_layout=layout)
    with pytest.raises(UsageError, match=message):
        load_detector(str(path), config, options.get("person_class"))


def test_a_yolox_shaped_export_that_is_not_recognised_exits_2(tmp_path: Path) -> None:
    """What was taken for a YOLOv5 (832 camera detections of noise): a (1, 8400, 85) graph of
    random sigmoids under YOLOv5's names. ped-annotate refuses it in one line and writes
    nothing."""
    from mcaptools.cli import annotate_app

    model = noise_graph(tmp_path / "random.onnx", ("images", "output0"))
    out = tmp_path / "out.mcap"
    args = [str(SAMPLE_LOGS / "day_foxglove.mcap"), str(out), "--detector", str(model)]
    result = CliRunner().invoke(annotate_app, [*args, "--person-class", "0"])
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in result.output
    assert f"{model}: output of shape [1, 8400, 85]" in lines[0]
    assert "--model-layout yolox" in lines[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["random.onnx"]
