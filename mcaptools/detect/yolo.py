"""Your own YOLO weights (`--detector PATH`): YOLOv5 TorchScript, YOLOv5 and YOLOv8 ONNX.

One `detect` call: letterbox every image into the model input (aspect kept, grey padding),
one forward pass over the batch, decode, keep the boxes whose best class is the person class,
NMS, and map the boxes back to each image's own pixels. The output layout is read from the
output's shape (a probe pass at load time):

- YOLOv5: (batch, N, 5 + C) rows of cx, cy, w, h, objectness, C class scores;
  score = objectness * person score.
- YOLOv8: (batch, 4 + C, N) columns of cx, cy, w, h, C class scores; score = person score.

Boxes are in model-input pixels (centre and size). Class names come from the model's
metadata: TorchScript's extra file `config.txt` (JSON: `names`, `shape` or `imgsz`,
`stride`), ONNX `metadata_props` (`names` as a Python dict literal, `imgsz`, `stride`).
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
"""Padding value around the resized image, as YOLOv5 and YOLOv8 pad."""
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


def letterbox_geometry(width: int, height: int, input_size: tuple[int, int]) -> Letterbox:
    """The largest aspect-keeping fit of a `width` x `height` image into `input_size` (w, h),
    centred (an odd pixel of padding goes right / below)."""
    in_w, in_h = input_size
    scale = min(in_w / width, in_h / height)
    scaled_w = min(in_w, max(1, round(width * scale)))
    scaled_h = min(in_h, max(1, round(height * scale)))
    return Letterbox(
        width, height, scaled_w, scaled_h, (in_w - scaled_w) // 2, (in_h - scaled_h) // 2
    )


def letterbox(image: UInt8Array, input_size: tuple[int, int]) -> tuple[UInt8Array, Letterbox]:
    """(H, W, 3) uint8 image -> (in_h, in_w, 3) model input and where the image lies in it."""
    height, width = image.shape[:2]
    geometry = letterbox_geometry(width, height, input_size)
    scaled = (geometry.scaled_width, geometry.scaled_height)
    resized = image
    if scaled != (width, height):
        resized = np.asarray(cv2.resize(image, scaled, interpolation=cv2.INTER_LINEAR), np.uint8)
    canvas = np.full((input_size[1], input_size[0], 3), LETTERBOX_GREY, np.uint8)
    rows = slice(geometry.top, geometry.top + geometry.scaled_height)
    cols = slice(geometry.left, geometry.left + geometry.scaled_width)
    canvas[rows, cols] = resized
    return canvas, geometry


# --- output layouts and decoding ------------------------------------------------------------


class Layout(Enum):
    """How a YOLO output tensor is laid out (see the module docstring)."""

    V5 = "yolov5"
    V8 = "yolov8"

    @property
    def first_class(self) -> int:
        """Index of the first class score in a box's features."""
        return 5 if self is Layout.V5 else 4


def output_layout(
    shape: tuple[int, ...], num_classes: int | None, source: str
) -> tuple[Layout, int]:
    """The layout and class count of an output of `shape` (batch, d1, d2).

    With the class count known from the metadata, the shape must match it; without, the
    smaller of d1, d2 is taken as the features (N boxes outnumber 5 + C features)."""
    expected = "(batch, N, 5 + C) as YOLOv5 writes or (batch, 4 + C, N) as YOLOv8 does"
    if len(shape) != 3:
        raise UsageError(f"{source}: output of shape {list(shape)}, not {expected}")
    d1, d2 = shape[1], shape[2]
    if num_classes is not None:
        is_v5, is_v8 = d2 == 5 + num_classes, d1 == 4 + num_classes
        if is_v5 != is_v8:
            return (Layout.V5, num_classes) if is_v5 else (Layout.V8, num_classes)
        if not is_v5:
            raise UsageError(
                f"{source}: output of shape {list(shape)} fits neither {expected} with the "
                f"C = {num_classes} classes named in its metadata; export the model without NMS"
            )
    if d2 < d1 and d2 > Layout.V5.first_class:
        return Layout.V5, d2 - Layout.V5.first_class
    if d1 < d2 and d1 > Layout.V8.first_class:
        return Layout.V8, d1 - Layout.V8.first_class
    raise UsageError(f"{source}: output of shape {list(shape)}, not {expected}")


def person_candidates(
    rows: Float32Array, layout: Layout, person_class: int, min_score: float
) -> tuple[FloatArray, FloatArray]:
    """(N, F) boxes of one image -> (M, 4) xyxy and (M,) scores of those whose best class is
    the person class and whose score reaches `min_score`."""
    rows = rows.astype(np.float64)
    class_scores = rows[:, layout.first_class :]
    score = class_scores[:, person_class]
    if layout is Layout.V5:
        score = score * rows[:, 4]
    keep = (np.argmax(class_scores, axis=1) == person_class) & (score >= min_score)
    cx, cy, w, h = rows[keep, 0], rows[keep, 1], rows[keep, 2], rows[keep, 3]
    xyxy = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1)
    return xyxy, np.clip(score[keep], 0.0, 1.0)


# --- metadata -------------------------------------------------------------------------------


@dataclass(frozen=True)
class ModelInfo:
    """What a model file says about itself. `names`: class index -> name (None when the
    metadata has none); `input_size`: (width, height) it is fed."""

    names: dict[int, str] | None
    input_size: tuple[int, int]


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
    metadata: dict[str, Any], fixed_size: tuple[int, int] | None, source: str
) -> ModelInfo:
    """Metadata (TorchScript config JSON or ONNX metadata_props) -> ModelInfo. The input size
    is the model's fixed one, else the metadata's, else the default."""
    size = (
        fixed_size
        or parse_size(metadata.get("imgsz"))
        or parse_size(metadata.get("shape"))
        or dynamic_input_size(metadata.get("stride", 1))
    )
    return ModelInfo(parse_names(metadata.get("names"), source), size)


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
            "unknown; pass --person-class INDEX"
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
    """One forward pass: (B, H, W, 3) uint8 letterboxed RGB -> the raw output, float32.
    `fixed_batch`: the only batch size the model takes, or None when it takes any."""

    fixed_batch: int | None

    def __call__(self, canvases: UInt8Array) -> Float32Array: ...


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
        probe = self._forward(np.zeros((1, info.input_size[1], info.input_size[0], 3), np.uint8))
        self.layout, self.num_classes = output_layout(probe.shape, num_classes, str(path))
        if self.person_class >= self.num_classes:
            raise UsageError(
                f"{path}: --person-class {self.person_class} is not a class (the output has "
                f"{self.num_classes} classes, 0..{self.num_classes - 1})"
            )

    def detect(self, images: Sequence[UInt8Array]) -> list[Boxes]:
        """Boxes of the person class in each (H_i, W_i, 3) uint8 RGB image, in its pixels."""
        if not images:
            return []
        fitted = [letterbox(image, self.input_size) for image in images]
        output = self._forward(np.stack([canvas for canvas, _ in fitted]))
        if self.layout is Layout.V8:
            output = output.transpose(0, 2, 1)
        return [
            self._image_boxes(rows, geometry)
            for rows, (_, geometry) in zip(output, fitted, strict=True)
        ]

    def _forward(self, canvases: UInt8Array) -> Float32Array:
        """One forward pass over the batch; a model exported with a fixed batch n runs in
        chunks of n instead (the last padded with blank inputs), as it takes nothing else."""
        n = self.runner.fixed_batch
        if n is None or n == len(canvases):
            return self.runner(canvases)
        chunks = []
        for start in range(0, len(canvases), n):
            chunk = canvases[start : start + n]
            padding = np.full((n - len(chunk), *chunk.shape[1:]), LETTERBOX_GREY, np.uint8)
            chunks.append(self.runner(np.concatenate([chunk, padding]))[: len(chunk)])
        return np.concatenate(chunks)

    def _image_boxes(self, rows: Float32Array, geometry: Letterbox) -> Boxes:
        """(N, F) boxes of one image, in V5 feature order -> its person boxes after NMS."""
        xyxy, score = person_candidates(rows, self.layout, self.person_class, self.config.min_score)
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

    def __call__(self, canvases: UInt8Array) -> Float32Array:
        try:
            return self._run(canvases)
        except RuntimeError as err:
            if len(canvases) == 1:
                raise UsageError(
                    f"{self.source}: the model failed on a {list(canvases.shape[1:3])} input: "
                    f"{str(err).splitlines()[0]}; check that it is a YOLO detection export"
                ) from err
        self.fixed_batch = 1
        return np.concatenate([self(canvases[i : i + 1]) for i in range(len(canvases))])

    def _run(self, canvases: UInt8Array) -> Float32Array:
        import torch

        with torch.inference_mode():
            x = torch.from_numpy(canvases).to(self.device).permute(0, 3, 1, 2)
            output = self.module(x.to(self.dtype).div_(255.0))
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
    """An onnxruntime session; its first input takes (B, 3, H, W) floats in [0, 1]."""

    def __init__(self, session: Any, errors: tuple[type[Exception], ...], source: str) -> None:
        self.session = session
        self.errors = errors
        self.source = source
        model_input = session.get_inputs()[0]
        self.input_name: str = model_input.name
        self.dtype = np.float16 if model_input.type == "tensor(float16)" else np.float32
        batch = model_input.shape[0]
        self.fixed_batch: int | None = batch if isinstance(batch, int) and batch > 0 else None

    def __call__(self, canvases: UInt8Array) -> Float32Array:
        x = (canvases.transpose(0, 3, 1, 2).astype(np.float32) / 255.0).astype(self.dtype)
        try:
            output = self.session.run(None, {self.input_name: np.ascontiguousarray(x)})[0]
        except self.errors as err:
            raise UsageError(
                f"{self.source}: the model failed on a {list(x.shape)} input: "
                f"{str(err).splitlines()[0][:160]}; check that it is a YOLO detection export"
            ) from err
        return np.asarray(output, np.float32)


def load_onnx_yolo(
    path: Path, config: DetectorConfig, person_class: int | None = None
) -> YoloDetector:
    """A YOLOv5 or YOLOv8 ONNX export as a detector, on onnxruntime (`runtime.onnx_session`:
    the same threads and options as the bundled detector's)."""
    session, errors = onnx_session(
        path, config.device, str(path), "; give a YOLOv5 or YOLOv8 ONNX export"
    )
    shape = session.get_inputs()[0].shape
    fixed = (shape[3], shape[2]) if len(shape) == 4 and _all_ints(shape[2:]) else None
    metadata = dict(session.get_modelmeta().custom_metadata_map)
    info = model_info(metadata, fixed, str(path))
    return YoloDetector(path, OnnxRunner(session, errors, str(path)), info, person_class, config)


def _all_ints(dims: Sequence[object]) -> bool:
    return all(isinstance(d, int) and d > 0 for d in dims)
