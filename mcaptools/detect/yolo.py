"""Your own YOLO weights (`--detector PATH`): YOLOv5 and YOLOv8 (TorchScript or ONNX), YOLOX
(ONNX). The DETR family's ONNX exports are read by `detr.py`.

One `detect` call: letterbox every image into the model input (aspect kept, grey padding),
one forward pass over the batch, decode, keep the boxes whose best class is the person class,
NMS, and map the boxes back to each image's own pixels. The layouts of the one output, and
what each family is fed:

- YOLOv5 (`export.py` of ultralytics/yolov5; another anchor-based YOLO writing the same rows
  reads alike): (batch, N, 5 + C) rows of cx, cy, w, h, objectness, C class scores;
  score = objectness * person score. Fed RGB in [0, 1], letterboxed centred.
- YOLOv8 (Ultralytics, and its later YOLOs): (batch, 4 + C, N) columns of cx, cy, w, h, C
  class scores; score = person score. Fed as YOLOv5.
- YOLOX (Megvii's `tools/export_onnx.py`: input `images`, output `output`, no metadata):
  (batch, N, 5 + C) rows, one per cell of the grids of strides 8, 16 and 32 (8400 at 640 x
  640), grid after grid, row after row: the box centre as offsets in cells from the cell's
  corner, its width and height as logs of strides, then objectness and class scores (both
  sigmoided in the head); decoded as YOLOX's `demo_postprocess` does (centre = (offset +
  cell) * stride, size = exp(log) * stride), score = objectness * person score. Exported with
  `--decode_in_inference`, the boxes are already pixels. Fed BGR in 0..255, not scaled,
  letterboxed at the top-left corner, padded with 114 (YOLOX's `preproc`,
  demo/ONNXRuntime/onnx_inference.py).

Boxes are in model-input pixels (centre and size). Class names come from the model's
metadata: TorchScript's extra file `config.txt` (JSON: `names`, `shape` or `imgsz`,
`stride`), ONNX `metadata_props` (`names` as a Python dict literal, `imgsz`, `stride`).

The layout is recognised (`output_layout`) from the output of a probe pass at load time, its
shape, the metadata and the graph's names, and refused where that is not for sure:

1. features first, (batch, F, N) with F < N: YOLOv8; no other family lays boxes out so.
2. rows first, (batch, N, F), with class names in the metadata: YOLOv5. YOLOv5 and Ultralytics
   write them; YOLOX writes no metadata.
3. rows first without them, by the rows per image against the grids of the input (strides
   8, 16, 32, or 8 to 64 for the P6 models): three per cell is YOLOv5 (anchor-based); one
   per cell is anchor-free, YOLOX where the graph has the names YOLOX's exporter gives it,
   refused otherwise; any other count is refused.

`--model-layout` names the layout instead (its shape still has to fit). A YOLOX's boxes are
read as offsets or as pixels by where the probe's box centres lie (`yolox_grid`); and every
family here sigmoids its scores, so a probe whose scores leave [0, 1] is refused.
torch and onnxruntime are imported inside the loaders only.
"""

from __future__ import annotations

import ast
import itertools
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import cv2
import numpy as np
import numpy.typing as npt

from mcaptools.boxes import areas, clip_to_image, nms
from mcaptools.detect import DetectorConfig
from mcaptools.detect.runtime import onnx_session, torch_device
from mcaptools.errors import UsageError
from mcaptools.types import Boxes, FloatArray, UInt8Array

if TYPE_CHECKING:
    import torch

Float32Array = npt.NDArray[np.float32]

LETTERBOX_GREY = 114
"""Padding value around the resized image, as YOLOv5, YOLOv8 and YOLOX pad."""
DEFAULT_INPUT_SIDE = 640
"""Input side for models whose input size is neither fixed nor in their metadata."""
PERSON_NAMES = ("person", "pedestrian")
"""Class names (compared lower-case) taken as the person class."""
MAX_CANDIDATES = 3000
"""Highest-scoring boxes per image that enter NMS (its IoU matrix grows with the square)."""
MAX_DETECTIONS = 300
"""Boxes per image kept after NMS."""
MAX_NAMES_LISTED = 30
"""Class names shown in an error message before it says how many more there are."""
TORCHSCRIPT_CONFIG = "config.txt"
"""The extra file in which YOLOv5 (and Ultralytics) TorchScript exports keep their metadata."""
GRID_STRIDES = ((8, 16, 32), (8, 16, 32, 64))
"""The strides of a YOLO's output grids: P3-P5 models, and P3-P6 ones (YOLOv5's *6 models,
YOLOX's `p6` decode)."""
YOLOV5_ANCHORS = 3
"""Anchors per grid cell of a YOLOv5 (YOLOv3, YOLOv7 alike): 3 rows per cell. YOLOX is
anchor-free: one row per cell."""
CELL_REACH = 4.0
"""Cells from its own cell's centre within which a YOLOX row's box centre lies, median over
the rows of a blank probe: YOLOX trains a row on boxes whose centre is within 2.5 cells of it
(SimOTA's centre radius), and the margin covers rows no box trained."""
MAX_LOG_SIZE = math.log(1e4)
"""Largest YOLOX log size (in strides) decoded as it is; beyond it exp would only overflow,
and any box this size is clipped to the image anyway."""
SCORE_SLACK = 1e-3
"""How far outside [0, 1] a sigmoided score may lie (half-precision rounding)."""


# --- letterbox geometry ---------------------------------------------------------------------


@dataclass(frozen=True)
class Letterbox:
    """Where an image of `width` x `height` lies in the model input: resized to
    `scaled_width` x `scaled_height`, its top-left corner at (`left`, `top`)."""

    width: int
    height: int
    scaled_width: int
    scaled_height: int
    left: int
    top: int

    def to_image(self, xyxy: FloatArray) -> FloatArray:
        """(N, 4) boxes in model-input pixels -> the image's pixels, clipped to the image."""
        out = np.asarray(xyxy, np.float64).reshape(-1, 4).copy()
        out[:, 0::2] = (out[:, 0::2] - self.left) * (self.width / self.scaled_width)
        out[:, 1::2] = (out[:, 1::2] - self.top) * (self.height / self.scaled_height)
        return clip_to_image(out, self.width, self.height)


def letterbox_geometry(
    width: int, height: int, input_size: tuple[int, int], centred: bool = True
) -> Letterbox:
    """The largest aspect-keeping fit of a `width` x `height` image into `input_size` (w, h),
    centred (an odd pixel of padding goes right / below), or at the top-left corner."""
    in_w, in_h = input_size
    scale = min(in_w / width, in_h / height)
    scaled_w = min(in_w, max(1, round(width * scale)))
    scaled_h = min(in_h, max(1, round(height * scale)))
    if not centred:
        return Letterbox(width, height, scaled_w, scaled_h, 0, 0)
    return Letterbox(
        width, height, scaled_w, scaled_h, (in_w - scaled_w) // 2, (in_h - scaled_h) // 2
    )


def letterbox(
    image: UInt8Array, input_size: tuple[int, int], centred: bool = True
) -> tuple[UInt8Array, Letterbox]:
    """(H, W, 3) uint8 image -> (in_h, in_w, 3) model input and where the image lies in it."""
    height, width = image.shape[:2]
    geometry = letterbox_geometry(width, height, input_size, centred)
    scaled = (geometry.scaled_width, geometry.scaled_height)
    resized = image
    if scaled != (width, height):
        resized = np.asarray(cv2.resize(image, scaled, interpolation=cv2.INTER_LINEAR), np.uint8)
    canvas = np.full((input_size[1], input_size[0], 3), LETTERBOX_GREY, np.uint8)
    rows = slice(geometry.top, geometry.top + geometry.scaled_height)
    cols = slice(geometry.left, geometry.left + geometry.scaled_width)
    canvas[rows, cols] = resized
    return canvas, geometry


# --- pixels ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class PixelFormat:
    """How a model takes its (B, H, W, 3) uint8 RGB canvases: channels reversed to BGR or not,
    then each value / `divisor`, then (value - `mean`) / `std` per channel (in its order)."""

    bgr: bool = False
    divisor: float = 255.0
    mean: tuple[float, float, float] = (0.0, 0.0, 0.0)
    std: tuple[float, float, float] = (1.0, 1.0, 1.0)

    @property
    def normalises(self) -> bool:
        return self.mean != (0.0, 0.0, 0.0) or self.std != (1.0, 1.0, 1.0)

    def apply(self, canvases: UInt8Array) -> Float32Array:
        """(B, H, W, 3) uint8 RGB -> (B, 3, H, W) float32 as the model takes it."""
        if self.bgr:
            canvases = canvases[..., ::-1]
        x: Float32Array = canvases.transpose(0, 3, 1, 2).astype(np.float32)
        if self.divisor != 1.0:
            x = x / np.float32(self.divisor)
        if self.normalises:
            mean = np.asarray(self.mean, np.float32).reshape(1, 3, 1, 1)
            std = np.asarray(self.std, np.float32).reshape(1, 3, 1, 1)
            x = (x - mean) / std
        return x


YOLO_PIXELS = PixelFormat()
"""YOLOv5 and YOLOv8: RGB in [0, 1]."""
YOLOX_PIXELS = PixelFormat(bgr=True, divisor=1.0)
"""YOLOX (since 0.1.1; demo/ONNXRuntime/onnx_inference.py): BGR as OpenCV reads it, 0..255."""


# --- output layouts and decoding ------------------------------------------------------------


class Layout(Enum):
    """How a YOLO output tensor is laid out (see the module docstring)."""

    V5 = "yolov5"
    V8 = "yolov8"
    YOLOX = "yolox"

    @property
    def first_class(self) -> int:
        """Index of the first class score in a box's features."""
        return 4 if self is Layout.V8 else 5

    @property
    def pixels(self) -> PixelFormat:
        return YOLOX_PIXELS if self is Layout.YOLOX else YOLO_PIXELS

    @property
    def centred(self) -> bool:
        """Whether the letterbox is centred (YOLOX's sits at the top-left corner)."""
        return self is not Layout.YOLOX


@dataclass(frozen=True)
class GraphNames:
    """The names a model's graph gives its inputs and outputs (none for TorchScript)."""

    inputs: tuple[str, ...] = ()
    outputs: tuple[str, ...] = ()

    def __str__(self) -> str:
        return f"inputs {list(self.inputs)}, outputs {list(self.outputs)}"


YOLOX_NAMES = GraphNames(("images",), ("output",))
"""The names YOLOX's tools/export_onnx.py gives by default (`--input`, `--output`)."""
DEFAULT_INPUT = (DEFAULT_INPUT_SIDE, DEFAULT_INPUT_SIDE)
EXPECTED = (
    "expected (batch, 4 + C, N) as YOLOv8 writes, (batch, N, 5 + C) as YOLOv5 writes (class "
    "names in its metadata, or 3 rows per grid cell), or YOLOX's (batch, N, 5 + C) with one row "
    "per grid cell and YOLOX's names (input 'images', output 'output')"
)


def name_it(graph: GraphNames) -> str:
    """How to name the layout of a model file whose layout is not recognised (YOLOX: ONNX)."""
    choices = "yolov5, yolov8 or yolox" if graph.outputs else "yolov5 or yolov8"
    return f"; if you know which it is, pass --model-layout {choices}"


def grid_cells(input_size: tuple[int, int], strides: Sequence[int]) -> int:
    """Cells of the grids of `strides` over an input of `input_size` (w, h)."""
    width, height = input_size
    return sum((width // s) * (height // s) for s in strides)


def grid_strides(rows: int, input_size: tuple[int, int], per_cell: int) -> tuple[int, ...] | None:
    """The strides (`GRID_STRIDES`) whose grids give `rows` at `per_cell` rows a cell, if any."""
    for strides in GRID_STRIDES:
        if rows == per_cell * grid_cells(input_size, strides):
            return strides
    return None


def output_layout(
    shape: tuple[int, ...],
    num_classes: int | None,
    source: str,
    input_size: tuple[int, int] = DEFAULT_INPUT,
    graph: GraphNames = GraphNames(),
    named: Layout | None = None,
) -> tuple[Layout, int]:
    """The layout and class count of an output of `shape` (batch, d1, d2), by the rules of the
    module docstring, or the `named` one (`--model-layout`) where the shape fits it. With the
    class count known from the metadata, the shape must match it."""
    seen = f"{source}: output of shape {list(shape)}"
    if len(shape) != 3:
        raise UsageError(f"{seen}, not a YOLO's (batch, d1, d2); {EXPECTED}")
    if named is not None:
        return named, named_classes(named, shape, num_classes, input_size, seen)
    d1, d2 = shape[1], shape[2]
    if num_classes is not None:
        is_v5, is_v8 = d2 == 5 + num_classes, d1 == 4 + num_classes
        if is_v5 != is_v8:
            return (Layout.V5, num_classes) if is_v5 else (Layout.V8, num_classes)
        if not is_v5:
            raise UsageError(
                f"{seen} fits neither (batch, N, 5 + C) as YOLOv5 writes nor (batch, 4 + C, N) "
                f"as YOLOv8 does with the C = {num_classes} classes named in its metadata; "
                "export the model without NMS"
            )
    if d1 < d2 and d1 > Layout.V8.first_class:
        return Layout.V8, d1 - Layout.V8.first_class
    if d2 < d1 and d2 > Layout.V5.first_class:
        classes = d2 - Layout.V5.first_class
        if num_classes is not None:  # YOLOv5 and Ultralytics write names; YOLOX writes none
            return Layout.V5, classes
        return rows_first_layout(d1, input_size, graph, seen), classes
    raise UsageError(f"{seen}; {EXPECTED}{name_it(graph)}")


def rows_first_layout(
    rows: int, input_size: tuple[int, int], graph: GraphNames, seen: str
) -> Layout:
    """YOLOv5 or YOLOX, for an output of `rows` rows per image and no class names: by the rows
    per grid cell of the input (3: YOLOv5; 1: YOLOX, with YOLOX's exporter's names)."""
    size = f"{input_size[0]}x{input_size[1]}"
    if grid_strides(rows, input_size, YOLOV5_ANCHORS) is not None:
        return Layout.V5
    if grid_strides(rows, input_size, 1) is not None:
        if graph == YOLOX_NAMES:
            return Layout.YOLOX
        raise UsageError(
            f"{seen} and no metadata: {rows} rows, one per grid cell of its {size} input "
            f"(anchor-free, as YOLOX writes; a YOLOv5 writes 3 per cell), but not the names "
            f"YOLOX's exporter gives (input 'images', output 'output'; this graph: {graph}); "
            "if it is a YOLOX export, pass --model-layout yolox"
        )
    v5 = YOLOV5_ANCHORS * grid_cells(input_size, GRID_STRIDES[0])
    raise UsageError(
        f"{seen} and no class names in its metadata: {rows} rows per image are neither "
        f"YOLOv5's 3 per grid cell ({v5} at {size}) nor YOLOX's 1 per cell "
        f"({grid_cells(input_size, GRID_STRIDES[0])}){name_it(graph)}"
    )


def named_classes(
    layout: Layout,
    shape: tuple[int, ...],
    num_classes: int | None,
    input_size: tuple[int, int],
    seen: str,
) -> int:
    """The class count of an output of `shape` in the `layout` `--model-layout` names, or
    what does not fit it."""
    features = shape[1] if layout is Layout.V8 else shape[2]
    rows = shape[2] if layout is Layout.V8 else shape[1]
    classes = features - layout.first_class
    wanted = "(batch, 4 + C, N)" if layout is Layout.V8 else "(batch, N, 5 + C)"
    if classes < 1 or (num_classes is not None and classes != num_classes):
        of = "" if num_classes is None else f" with the C = {num_classes} classes it names"
        raise UsageError(f"{seen} is not {wanted}{of}, as --model-layout {layout.value} says")
    if layout is Layout.YOLOX and grid_strides(rows, input_size, 1) is None:
        cells = grid_cells(input_size, GRID_STRIDES[0])
        raise UsageError(
            f"{seen}: {rows} rows, not one per grid cell of its {input_size[0]}x"
            f"{input_size[1]} input ({cells}), as a YOLOX (--model-layout yolox) writes"
        )
    return classes


def check_scores(rows: Float32Array, layout: Layout, source: str) -> None:
    """Refuses a probe output (N, F) whose score columns leave [0, 1]: every YOLO sigmoids its
    scores, so these are not scores (another layout, or a graph of noise)."""
    scores = rows[:, 4:]  # objectness (YOLOv5, YOLOX) and class scores
    low, high = float(scores.min(initial=0.0)), float(scores.max(initial=0.0))
    if low < -SCORE_SLACK or high > 1 + SCORE_SLACK:
        raise UsageError(
            f"{source}: read as {layout.value}, its scores on a blank input run from {low:.3g} "
            f"to {high:.3g}, not within [0, 1] as a {layout.value} export's are; check that it "
            "is a detection export of that family (or name another with --model-layout)"
        )


def yolox_grid(rows: Float32Array, input_size: tuple[int, int], source: str) -> FloatArray | None:
    """(N, 3) cell column, cell row and stride of each YOLOX row, for rows (N, F) of a probe
    whose boxes are offsets; None when they are pixels already (`--decode_in_inference`). Read
    by where the box centres lie: within CELL_REACH cells of their own cell (median) read one
    way and not the other; else refused."""
    strides = grid_strides(len(rows), input_size, 1)
    assert strides is not None  # output_layout saw to it
    width, height = input_size
    cells = []
    for s in strides:
        xs, ys = np.meshgrid(np.arange(width // s), np.arange(height // s))
        cells.append(np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, s)], axis=1))
    grid = np.concatenate(cells).astype(np.float64)
    centres = rows[:, :2].astype(np.float64)
    as_offsets = float(np.median(np.abs(centres - 0.5).max(axis=1)))
    as_pixels = float(np.median(np.abs(centres / grid[:, 2:] - grid[:, :2] - 0.5).max(axis=1)))
    if (as_offsets <= CELL_REACH) != (as_pixels <= CELL_REACH):
        return grid if as_offsets <= CELL_REACH else None
    raise UsageError(
        f"{source}: read as YOLOX, its box centres on a blank input lie {as_offsets:.1f} cells "
        f"from their cells as offsets and {as_pixels:.1f} as pixels (median), not one of them "
        f"within {CELL_REACH:g} as a YOLOX's do; not a trained YOLOX detection export?"
    )


def yolox_boxes(rows: FloatArray, grid: FloatArray) -> FloatArray:
    """(N, 4) YOLOX offsets and log sizes of the rows of (N, 3) `grid` cells -> cx, cy, w, h
    in model-input pixels (YOLOX's demo_postprocess)."""
    stride = grid[:, 2:]
    centre = (rows[:, :2] + grid[:, :2]) * stride
    size = np.exp(np.minimum(rows[:, 2:4], MAX_LOG_SIZE)) * stride
    return np.concatenate([centre, size], axis=1)


def person_candidates(
    rows: Float32Array,
    layout: Layout,
    person_class: int,
    min_score: float,
    grid: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray]:
    """(N, F) boxes of one image -> (M, 4) xyxy and (M,) scores of those whose best class is
    the person class and whose score reaches `min_score`. `grid`: a YOLOX's cells, whose
    boxes are offsets (`yolox_grid`)."""
    values: FloatArray = rows.astype(np.float64)
    class_scores = values[:, layout.first_class :]
    score = class_scores[:, person_class]
    if layout is not Layout.V8:
        score = score * values[:, 4]
    keep = (np.argmax(class_scores, axis=1) == person_class) & (score >= min_score)
    boxes = values[keep, :4] if grid is None else yolox_boxes(values[keep, :4], grid[keep])
    cx, cy, w, h = boxes[:, 0], boxes[:, 1], boxes[:, 2], boxes[:, 3]
    xyxy = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1)
    return xyxy, np.clip(score[keep], 0.0, 1.0)


# --- metadata -------------------------------------------------------------------------------


@dataclass(frozen=True)
class ModelInfo:
    """What a model file says about itself. `names`: class index -> name (None when the
    metadata has none); `input_size`: (width, height) it is fed; `graph`: its names."""

    names: dict[int, str] | None
    input_size: tuple[int, int]
    graph: GraphNames = GraphNames()


def parse_names(value: object, source: str) -> dict[int, str] | None:
    """Class names from a list, a dict (keys int or digit strings) or a literal of either."""
    if value is None or value == "":
        return None
    if isinstance(value, str):
        text = value
        try:
            value = ast.literal_eval(text)
        except (ValueError, SyntaxError) as err:
            raise UsageError(
                f"{source}: its metadata 'names' ({text[:80]!r}) is not a list or dict of "
                "class names; pass --person-class INDEX and fix the metadata"
            ) from err
    if isinstance(value, list | tuple):
        return {i: str(name) for i, name in enumerate(value)}
    if isinstance(value, dict):
        try:
            return {int(k): str(v) for k, v in value.items()}
        except ValueError as err:
            raise UsageError(f"{source}: its metadata 'names' has non-integer keys") from err
    raise UsageError(f"{source}: its metadata 'names' is a {type(value).__name__}, not names")


def parse_size(value: object) -> tuple[int, int] | None:
    """(width, height) from an `imgsz` (an int, [h, w] or a literal of either) or a YOLOv5
    `shape` [batch, channels, h, w]; None when absent or unreadable."""
    if isinstance(value, str):
        try:
            value = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            return None
    if isinstance(value, int) and value > 0:
        return value, value
    if isinstance(value, list | tuple) and len(value) in (1, 2, 4):
        dims = [int(v) for v in value[-2:]]
        return (dims[-1], dims[0]) if all(d > 0 for d in dims) else None
    return None


def dynamic_input_size(stride: object) -> tuple[int, int]:
    """The default square input, rounded up to a multiple of the model's stride."""
    try:
        step = max(1, int(str(stride)))
    except ValueError:
        step = 1
    side = math.ceil(DEFAULT_INPUT_SIDE / step) * step
    return side, side


def model_info(
    metadata: dict[str, Any],
    fixed_size: tuple[int, int] | None,
    source: str,
    graph: GraphNames = GraphNames(),
) -> ModelInfo:
    """Metadata (TorchScript config JSON or ONNX metadata_props) -> ModelInfo. The input size
    is the model's fixed one, else the metadata's, else the default."""
    size = (
        fixed_size
        or parse_size(metadata.get("imgsz"))
        or parse_size(metadata.get("shape"))
        or dynamic_input_size(metadata.get("stride", 1))
    )
    return ModelInfo(parse_names(metadata.get("names"), source), size, graph)


def resolve_person_class(
    names: dict[int, str] | None, person_class: int | None, source: str
) -> int:
    """The person class: `person_class` when given (checked against the names), else the
    first class named person or pedestrian (any case)."""
    if person_class is not None:
        if person_class < 0 or (names is not None and person_class not in names):
            known = f" (classes 0..{max(names)})" if names else ""
            raise UsageError(f"{source}: --person-class {person_class} is not a class{known}")
        return person_class
    if names is None:
        raise UsageError(
            f"{source}: the model's metadata names no classes, so the person class is "
            "unknown; pass --person-class INDEX (0 for a YOLO trained on COCO)"
        )
    for index, name in sorted(names.items()):
        if name.strip().lower() in PERSON_NAMES:
            return index
    listed = ", ".join(f"{i}: {n!r}" for i, n in sorted(names.items())[:MAX_NAMES_LISTED])
    more = f" and {len(names) - MAX_NAMES_LISTED} more" if len(names) > MAX_NAMES_LISTED else ""
    raise UsageError(
        f"{source}: no class named {' or '.join(PERSON_NAMES)} among its classes "
        f"{{{listed}{more}}}; pass --person-class INDEX"
    )


# --- the detector ---------------------------------------------------------------------------


class Runner(Protocol):
    """One forward pass: (B, H, W, 3) uint8 letterboxed RGB, fed as `pixels` says -> the raw
    output, float32. `fixed_batch`: the only batch size the model takes, or None when it
    takes any."""

    fixed_batch: int | None

    def __call__(self, canvases: UInt8Array, pixels: PixelFormat) -> Float32Array: ...


def forward(runner: Runner, canvases: UInt8Array, pixels: PixelFormat) -> Float32Array:
    """One forward pass over the batch; a model exported with a fixed batch n runs in chunks
    of n instead (the last padded with blank inputs), as it takes nothing else."""
    n = runner.fixed_batch
    if n is None or n == len(canvases):
        return runner(canvases, pixels)
    chunks = []
    for start in range(0, len(canvases), n):
        chunk = canvases[start : start + n]
        padding = np.full((n - len(chunk), *chunk.shape[1:]), LETTERBOX_GREY, np.uint8)
        chunks.append(runner(np.concatenate([chunk, padding]), pixels)[: len(chunk)])
    return np.concatenate(chunks)


class YoloDetector:
    """A YOLO model behind the `Detector` protocol (see the module docstring)."""

    def __init__(
        self,
        path: Path,
        runner: Runner,
        info: ModelInfo,
        person_class: int | None,
        config: DetectorConfig,
    ) -> None:
        self.name = f"yolo:{path.name}"
        self.input_size = info.input_size
        self.runner = runner
        self.config = config
        self.person_class = resolve_person_class(info.names, person_class, str(path))
        num_classes = None if info.names is None else len(info.names)
        named = None if config.model_layout == "auto" else Layout(config.model_layout)
        # a blank probe is fed alike whatever the family's pixel format: the layout comes first
        blank = np.zeros((1, info.input_size[1], info.input_size[0], 3), np.uint8)
        probe = forward(runner, blank, YOLO_PIXELS)
        self.layout, self.num_classes = output_layout(
            probe.shape, num_classes, str(path), info.input_size, info.graph, named
        )
        rows = probe[0].T if self.layout is Layout.V8 else probe[0]
        check_scores(rows, self.layout, str(path))
        self.pixels = self.layout.pixels
        self.grid = (
            yolox_grid(rows, info.input_size, str(path)) if self.layout is Layout.YOLOX else None
        )
        if self.person_class >= self.num_classes:
            raise UsageError(
                f"{path}: --person-class {self.person_class} is not a class (the output has "
                f"{self.num_classes} classes, 0..{self.num_classes - 1})"
            )

    def detect(self, images: Sequence[UInt8Array]) -> list[Boxes]:
        """Boxes of the person class in each (H_i, W_i, 3) uint8 RGB image, in its pixels."""
        if not images:
            return []
        fitted = [letterbox(image, self.input_size, self.layout.centred) for image in images]
        output = forward(self.runner, np.stack([canvas for canvas, _ in fitted]), self.pixels)
        if self.layout is Layout.V8:
            output = output.transpose(0, 2, 1)
        return [
            self._image_boxes(rows, geometry)
            for rows, (_, geometry) in zip(output, fitted, strict=True)
        ]

    def inputs(self, images: Sequence[UInt8Array]) -> Float32Array:
        """(B, 3, H, W) float32: the images as the model takes them, letterboxed (as `detect`
        fits them) and fed as its family takes pixels (what `mcaptools quantize` calibrates
        on)."""
        fitted = [letterbox(image, self.input_size, self.layout.centred)[0] for image in images]
        return self.pixels.apply(np.stack(fitted))

    def _image_boxes(self, rows: Float32Array, geometry: Letterbox) -> Boxes:
        """(N, F) boxes of one image, in V5 feature order -> its person boxes after NMS."""
        xyxy, score = person_candidates(
            rows, self.layout, self.person_class, self.config.min_score, self.grid
        )
        top = np.argsort(-score, kind="stable")[:MAX_CANDIDATES]
        keep = top[nms(xyxy[top], score[top], self.config.nms_iou)][:MAX_DETECTIONS]
        image_xyxy = geometry.to_image(xyxy[keep])
        visible = areas(image_xyxy) > 0  # boxes lying wholly in the padding vanish when clipped
        return Boxes.create(image_xyxy[visible], score[keep][visible])


# --- TorchScript ----------------------------------------------------------------------------


class TorchScriptRunner:
    """A TorchScript module on a torch device. A trace may have baked its batch size in: when a
    batch fails, it runs one image at a time from then on (`fixed_batch` = 1)."""

    def __init__(self, module: torch.jit.ScriptModule, device: torch.device, source: str) -> None:
        import torch

        self.module = module
        self.device = device
        self.source = source
        first = next(itertools.chain(module.parameters(), module.buffers()), None)
        self.dtype = (
            first.dtype if first is not None and first.is_floating_point() else torch.float32
        )
        self.fixed_batch: int | None = None

    def __call__(self, canvases: UInt8Array, pixels: PixelFormat) -> Float32Array:
        try:
            return self._run(canvases, pixels)
        except RuntimeError as err:
            if len(canvases) == 1:
                raise UsageError(
                    f"{self.source}: the model failed on a {list(canvases.shape[1:3])} input: "
                    f"{str(err).splitlines()[0]}; check that it is a YOLO detection export"
                ) from err
        self.fixed_batch = 1
        return np.concatenate([self(canvases[i : i + 1], pixels) for i in range(len(canvases))])

    def _run(self, canvases: UInt8Array, pixels: PixelFormat) -> Float32Array:
        import torch

        with torch.inference_mode():
            x = torch.from_numpy(canvases).to(self.device).permute(0, 3, 1, 2)
            if pixels.bgr:
                x = x.flip(1)
            x = x.to(self.dtype).div_(pixels.divisor)
            if pixels.normalises:
                mean = torch.tensor(pixels.mean, dtype=self.dtype, device=self.device)
                std = torch.tensor(pixels.std, dtype=self.dtype, device=self.device)
                x = (x - mean.view(1, 3, 1, 1)) / std.view(1, 3, 1, 1)
            output = self.module(x)
        if isinstance(output, list | tuple):  # YOLOv5 returns (predictions, feature maps)
            output = output[0]
        result: Float32Array = output.float().cpu().numpy()
        return result


def load_torchscript_yolo(
    path: Path, config: DetectorConfig, person_class: int | None = None
) -> YoloDetector:
    """A YOLO TorchScript export (`export.py --include torchscript`) as a detector."""
    import torch

    device = torch_device(config.device)
    extra: dict[str, Any] = {TORCHSCRIPT_CONFIG: ""}
    try:
        module = torch.jit.load(  # type: ignore[no-untyped-call]
            str(path), map_location=device, _extra_files=extra
        )
    except (RuntimeError, ValueError) as err:
        raise UsageError(
            f"{path}: not a TorchScript module ({str(err).splitlines()[0][:120]}); a YOLOv5 "
            "checkpoint must be exported first: `python export.py --weights FILE.pt "
            "--include torchscript` (or onnx)"
        ) from err
    module.eval()
    if config.model_layout not in ("auto", Layout.V5.value, Layout.V8.value):
        raise UsageError(
            f"{path}: --model-layout {config.model_layout} is for ONNX exports; a TorchScript "
            "export is read as YOLOv5 or YOLOv8 (export other families to ONNX)"
        )
    info = model_info(_torchscript_metadata(extra[TORCHSCRIPT_CONFIG], path), None, str(path))
    return YoloDetector(
        path, TorchScriptRunner(module, device, str(path)), info, person_class, config
    )


def _torchscript_metadata(raw: str | bytes, path: Path) -> dict[str, Any]:
    """The JSON in a TorchScript export's config.txt ({} when there is none)."""
    text = raw.decode() if isinstance(raw, bytes) else raw
    if not text.strip():
        return {}
    try:
        metadata = json.loads(text)
    except json.JSONDecodeError as err:
        raise UsageError(f"{path}: its {TORCHSCRIPT_CONFIG} is not JSON ({err})") from err
    if not isinstance(metadata, dict):
        raise UsageError(f"{path}: its {TORCHSCRIPT_CONFIG} is not a JSON object")
    return metadata


# --- ONNX -----------------------------------------------------------------------------------


class OnnxRunner:
    """An onnxruntime session; its first input takes (B, 3, H, W) floats (`PixelFormat`)."""

    def __init__(self, session: Any, errors: tuple[type[Exception], ...], source: str) -> None:
        self.session = session
        self.errors = errors
        self.source = source
        model_input = session.get_inputs()[0]
        self.input_name: str = model_input.name
        self.dtype = np.float16 if model_input.type == "tensor(float16)" else np.float32
        batch = model_input.shape[0]
        self.fixed_batch: int | None = batch if isinstance(batch, int) and batch > 0 else None

    def __call__(self, canvases: UInt8Array, pixels: PixelFormat) -> Float32Array:
        x = pixels.apply(canvases).astype(self.dtype)
        try:
            output = self.session.run(None, {self.input_name: np.ascontiguousarray(x)})[0]
        except self.errors as err:
            raise UsageError(
                f"{self.source}: the model failed on a {list(x.shape)} input: "
                f"{str(err).splitlines()[0][:160]}; check that it is a YOLO detection export"
            ) from err
        return np.asarray(output, np.float32)


def load_onnx_yolo(
    path: Path,
    config: DetectorConfig,
    person_class: int | None = None,
    opened: tuple[Any, tuple[type[Exception], ...]] | None = None,
) -> YoloDetector:
    """A YOLOv5, YOLOv8 or YOLOX ONNX export as a detector, on onnxruntime
    (`runtime.onnx_session`: the same threads and options as the bundled detector's), or on
    the session and its exception types `opened` already."""
    session, errors = opened or onnx_session(
        path, config.device, str(path), "; give a YOLO or DETR-family ONNX export"
    )
    metadata = dict(session.get_modelmeta().custom_metadata_map)
    fixed = fixed_size(session.get_inputs()[0].shape)
    info = model_info(metadata, fixed, str(path), graph_names(session))
    return YoloDetector(path, OnnxRunner(session, errors, str(path)), info, person_class, config)


def fixed_size(shape: Sequence[object]) -> tuple[int, int] | None:
    """(width, height) of an (N, 3, H, W) input whose graph fixes them, else None."""
    height, width = (shape[2], shape[3]) if len(shape) == 4 else (None, None)
    if isinstance(width, int) and isinstance(height, int) and width > 0 and height > 0:
        return width, height
    return None


def graph_names(session: Any) -> GraphNames:
    """The names of a session's inputs and outputs."""
    return GraphNames(
        tuple(i.name for i in session.get_inputs()), tuple(o.name for o in session.get_outputs())
    )
