"""The DETR family's ONNX exports (`--detector PATH`): RT-DETR, D-FINE, RF-DETR.

A DETR answers a fixed number of queries Q (300 in these exports), one box each, matched one
to one with the objects in training: no NMS. Each image is resized to the model input without
keeping its aspect (as these models are trained and their demos feed them), one forward pass
runs over the batch, and the boxes of the person class that reach the score floor are mapped
back to the image's pixels. The two export signatures, recognised by the graph's names (the
exporters' own; a graph that has other names is not one of them):

- `rtdetr` (lyuwenyu's RT-DETRv2 `tools/export_onnx.py` and its postprocessor's deploy mode,
  read with `references/deploy/rtdetrv2_onnxruntime.py`; D-FINE's export and
  `tools/inference/onnx_inf.py` have the same signature): inputs `images` (N, 3, H, W), RGB
  in [0, 1], and `orig_target_sizes` (N, 2) int64, each image's (width, height); outputs
  `labels` (N, Q) int64, `boxes` (N, Q, 4) x_min, y_min, x_max, y_max scaled to
  `orig_target_sizes`, `scores` (N, Q), sigmoided: the model's postprocessor is in the graph
  (the top Q of all query x class pairs). Trained on COCO, the labels are its 80 classes in
  order (the deploy mode returns before any remap to category ids): person 0. This module
  passes the input's own size, so the boxes come in input pixels. (PaddleDetection's RT-DETR,
  exported by paddle2onnx, has other inputs and outputs, and is not this.)
- `rfdetr` (roboflow's RF-DETR `rfdetr/deploy/export.py`): input `input` (1, 3, H, W), RGB in
  [0, 1] normalised with ImageNet's mean and std; outputs `dets` (1, Q, 4) cx, cy, w, h as
  fractions of the input (`LWDETR.forward_export`), and `labels` (1, Q, C) class logits (its
  PostProcess sigmoids them). A further `masks` output (a segmentation model) is left unread.
  Trained on COCO, C = 91, indexed by COCO category id (`rfdetr/util/coco_classes.py`):
  person 1. Fed as its export's sample input is made (`make_infer_image`).

Neither writes class names, so the person class is given with `--person-class`. The score of a
box is its person score (`rtdetr`: the pair's score, for the pairs labelled person; `rfdetr`:
the sigmoid of the query's person logit).
"""

from __future__ import annotations

from collections.abc import Sequence
from enum import Enum
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from mcaptools.boxes import areas
from mcaptools.detect import DetectorConfig
from mcaptools.detect.yolo import (
    MAX_DETECTIONS,
    Float32Array,
    GraphNames,
    Letterbox,
    PixelFormat,
    fixed_size,
    forward,
    graph_names,
)
from mcaptools.errors import UsageError
from mcaptools.types import Boxes, FloatArray, UInt8Array

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
DEFAULT_INPUT = (640, 640)
"""Input (width, height) of an export whose graph leaves it open: RT-DETR's and D-FINE's."""
SIZE_DTYPES = {"tensor(int64)": np.int64, "tensor(int32)": np.int32, "tensor(float)": np.float32}
"""What an `orig_target_sizes` input may be declared as, and the array it is fed."""
BOX_FEATURES = 4


class Family(Enum):
    """The DETR export signatures (see the module docstring)."""

    RTDETR = "rtdetr"
    RFDETR = "rfdetr"

    @property
    def signature(self) -> tuple[tuple[str, ...], tuple[str, ...]]:
        """Its input names, and the output names it must have (in the order read)."""
        if self is Family.RTDETR:
            return ("images", "orig_target_sizes"), ("labels", "boxes", "scores")
        return ("input",), ("dets", "labels")

    @property
    def shapes(self) -> str:
        """Its outputs' shapes, in words."""
        if self is Family.RTDETR:
            return "labels (N, Q), boxes (N, Q, 4), scores (N, Q)"
        return "dets (N, Q, 4), labels (N, Q, C)"

    @property
    def image_input(self) -> str:
        return self.signature[0][0]

    @property
    def pixels(self) -> PixelFormat:
        if self is Family.RTDETR:
            return PixelFormat()
        return PixelFormat(mean=IMAGENET_MEAN, std=IMAGENET_STD)

    @property
    def title(self) -> str:
        return "RT-DETR/D-FINE" if self is Family.RTDETR else "RF-DETR"

    @property
    def person_hint(self) -> str:
        """The person class of the family's COCO-trained exports, in words."""
        if self is Family.RTDETR:
            return "0 for one trained on COCO, whose labels are its 80 classes in order"
        return "1 for one trained on COCO, whose logits are indexed by COCO category id"


def signature_family(graph: GraphNames) -> Family | None:
    """The family whose export signature the graph's names are, if any (`rfdetr`: `masks`
    may come beside its outputs)."""
    for family in Family:
        inputs, outputs = family.signature
        if sorted(graph.inputs) == sorted(inputs) and set(outputs) <= set(graph.outputs):
            extra = set(graph.outputs) - set(outputs)
            if not extra or (family is Family.RFDETR and extra == {"masks"}):
                return family
    return None


def detr_family(graph: GraphNames, model_layout: str, source: str) -> Family | None:
    """The family of a graph: the one its names are the signature of (auto), or the one
    `--model-layout` names, refused where the names are not its signature; None: not a DETR
    (a YOLO layout is named, or none is recognised here)."""
    found = signature_family(graph)
    if model_layout not in {f.value for f in Family}:
        return found if model_layout == "auto" else None
    named = Family(model_layout)
    if found is not named:
        inputs, outputs = named.signature
        raise UsageError(
            f"{source}: --model-layout {named.value} reads an export with inputs "
            f"{list(inputs)} and outputs {list(outputs)}, as its exporter names them; this "
            f"graph has {graph}"
        )
    return named


class DetrRunner:
    """An onnxruntime session of a DETR export: (B, H, W, 3) uint8 RGB canvases -> its outputs
    packed as (B, Q, F) float32 rows, per query `rtdetr`: x_min, y_min, x_max, y_max (input
    pixels), score, label; `rfdetr`: cx, cy, w, h (fractions of the input), then the C class
    logits. `fixed_batch`: the batch its image input fixes, or None; `input_size`: the
    (width, height) it fixes, else DEFAULT_INPUT."""

    def __init__(
        self, session: Any, errors: tuple[type[Exception], ...], family: Family, source: str
    ) -> None:
        self.session = session
        self.errors = errors
        self.family = family
        self.source = source
        inputs = {i.name: i for i in session.get_inputs()}
        image = inputs[family.image_input]
        self.dtype = np.float16 if image.type == "tensor(float16)" else np.float32
        batch = image.shape[0]
        self.fixed_batch: int | None = batch if isinstance(batch, int) and batch > 0 else None
        self.input_size = fixed_size(image.shape) or DEFAULT_INPUT
        sizes = inputs.get("orig_target_sizes")
        self.size_dtype = None if sizes is None else SIZE_DTYPES.get(sizes.type, np.int64)
        self.outputs = list(family.signature[1])

    def __call__(self, canvases: UInt8Array, pixels: PixelFormat) -> Float32Array:
        batch, height, width = canvases.shape[:3]
        feed = {self.family.image_input: pixels.apply(canvases).astype(self.dtype)}
        if self.size_dtype is not None:  # the input's own size: boxes in input pixels
            feed["orig_target_sizes"] = np.tile([[width, height]], (batch, 1)).astype(
                self.size_dtype
            )
        try:
            outputs = self.session.run(self.outputs, feed)
        except self.errors as err:
            raise UsageError(
                f"{self.source}: the model failed on a {[batch, 3, height, width]} input: "
                f"{str(err).splitlines()[0][:160]}; check that it is a {self.family.value} "
                "detection export"
            ) from err
        return self.pack([np.asarray(o) for o in outputs], batch)

    def pack(self, outputs: list[np.ndarray], batch: int) -> Float32Array:
        """The outputs (in `Family.signature` order) of a batch -> (B, Q, F) rows, or what
        shapes they have instead of the family's."""
        rows = pack_rtdetr(*outputs) if self.family is Family.RTDETR else pack_rfdetr(*outputs)
        if rows is not None and rows.shape[0] == batch:
            return rows
        named = zip(self.outputs, outputs, strict=True)
        shapes = ", ".join(f"{name} {list(o.shape)}" for name, o in named)
        raise UsageError(
            f"{self.source}: outputs {shapes} for a batch of {batch}, not what "
            f"{self.family.value} writes: {self.family.shapes}"
        )


def pack_rtdetr(labels: np.ndarray, boxes: np.ndarray, scores: np.ndarray) -> Float32Array | None:
    """labels (B, Q), boxes (B, Q, 4), scores (B, Q) -> (B, Q, 6) rows, or None if not so."""
    if boxes.ndim != 3 or boxes.shape[2] != BOX_FEATURES:
        return None
    if labels.shape != boxes.shape[:2] or scores.shape != boxes.shape[:2]:
        return None
    rows = np.concatenate([boxes, scores[..., None], labels[..., None]], axis=2)
    return rows.astype(np.float32)


def pack_rfdetr(dets: np.ndarray, logits: np.ndarray) -> Float32Array | None:
    """dets (B, Q, 4), labels (B, Q, C) -> (B, Q, 4 + C) rows, or None if not so."""
    if dets.ndim != 3 or dets.shape[2] != BOX_FEATURES or logits.ndim != 3:
        return None
    if logits.shape[:2] != dets.shape[:2]:
        return None
    return np.concatenate([dets, logits], axis=2).astype(np.float32)


def stretch(image: UInt8Array, input_size: tuple[int, int]) -> tuple[UInt8Array, Letterbox]:
    """(H, W, 3) uint8 image -> (in_h, in_w, 3) resized without keeping its aspect, and its
    place in the input (all of it)."""
    height, width = image.shape[:2]
    in_w, in_h = input_size
    resized = image
    if (width, height) != (in_w, in_h):
        resized = np.asarray(cv2.resize(image, (in_w, in_h), interpolation=cv2.INTER_LINEAR))
    return resized.astype(np.uint8, copy=False), Letterbox(width, height, in_w, in_h, 0, 0)


def sigmoid(x: FloatArray) -> FloatArray:
    """The logistic function, without overflow for large |x|."""
    return np.asarray(0.5 * (1.0 + np.tanh(0.5 * x)), np.float64)


def person_queries(
    rows: Float32Array,
    family: Family,
    person_class: int,
    min_score: float,
    input_size: tuple[int, int],
) -> tuple[FloatArray, FloatArray]:
    """(Q, F) rows of one image -> (M, 4) xyxy in input pixels and (M,) scores of the person
    boxes that reach `min_score`."""
    values: FloatArray = rows.astype(np.float64)
    if family is Family.RTDETR:
        score = values[:, 4]
        keep = (np.rint(values[:, 5]) == person_class) & (score >= min_score)
        return values[keep, :4], np.clip(score[keep], 0.0, 1.0)
    score = sigmoid(values[:, BOX_FEATURES + person_class])
    keep = score >= min_score
    width, height = input_size
    cx, cy = values[keep, 0] * width, values[keep, 1] * height
    w, h = values[keep, 2] * width, values[keep, 3] * height
    xyxy = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1)
    return xyxy, score[keep]


class DetrDetector:
    """A DETR-family ONNX export behind the `Detector` protocol (see the module docstring)."""

    def __init__(
        self,
        path: Path,
        runner: DetrRunner,
        input_size: tuple[int, int],
        person_class: int | None,
        config: DetectorConfig,
    ) -> None:
        self.family = runner.family
        self.name = f"{self.family.value}:{path.name}"
        self.input_size = input_size
        self.runner = runner
        self.config = config
        self.pixels = self.family.pixels
        if person_class is None or person_class < 0:
            given = "" if person_class is None else f", not {person_class}"
            raise UsageError(
                f"{path}: an {self.family.title} export (--model-layout {self.family.value}) "
                "names no classes, so the person class is unknown; pass --person-class "
                f"INDEX{given} ({self.family.person_hint})"
            )
        self.person_class = person_class
        blank = np.zeros((1, input_size[1], input_size[0], 3), np.uint8)
        probe = forward(runner, blank, self.pixels)
        self.queries = probe.shape[1]
        classes = probe.shape[2] - BOX_FEATURES if self.family is Family.RFDETR else None
        if classes is not None and person_class >= classes:
            raise UsageError(
                f"{path}: --person-class {person_class} is not a class (its labels output has "
                f"{classes} classes, 0..{classes - 1}); pass {self.family.person_hint}"
            )

    def detect(self, images: Sequence[UInt8Array]) -> list[Boxes]:
        """Boxes of the person class in each (H_i, W_i, 3) uint8 RGB image, in its pixels."""
        if not images:
            return []
        fitted = [stretch(image, self.input_size) for image in images]
        output = forward(self.runner, np.stack([canvas for canvas, _ in fitted]), self.pixels)
        return [
            self._image_boxes(rows, geometry)
            for rows, (_, geometry) in zip(output, fitted, strict=True)
        ]

    def _image_boxes(self, rows: Float32Array, geometry: Letterbox) -> Boxes:
        """(Q, F) rows of one image -> its person boxes, highest score first."""
        xyxy, score = person_queries(
            rows, self.family, self.person_class, self.config.min_score, self.input_size
        )
        order = np.argsort(-score, kind="stable")[:MAX_DETECTIONS]
        image_xyxy = geometry.to_image(xyxy[order])
        visible = areas(image_xyxy) > 0
        return Boxes.create(image_xyxy[visible], score[order][visible])


def load_onnx_detr(
    path: Path,
    opened: tuple[Any, tuple[type[Exception], ...]],
    family: Family,
    config: DetectorConfig,
    person_class: int | None,
) -> DetrDetector:
    """A DETR-family export, on its onnxruntime session and the session's exception types
    (`runtime.onnx_session`), as a detector."""
    session, errors = opened
    runner = DetrRunner(session, errors, family, str(path))
    return DetrDetector(path, runner, runner.input_size, person_class, config)


def onnx_family(session: Any, model_layout: str, source: str) -> Family | None:
    """`detr_family` of a session's graph."""
    return detr_family(graph_names(session), model_layout, source)
