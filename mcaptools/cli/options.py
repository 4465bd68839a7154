"""The options of the commands that run the pipeline, declared once.

`pipeline_config(...)` builds a `PipelineConfig` from the options of the command line, and its
signature IS their declaration: `@with_pipeline_options` puts its parameters (names, types,
defaults, help) into a command's signature in place of the command's keyword-only `config`
parameter, and hands the command the config they make. `ped-annotate` and `mcaptools batch`
take the same options that way; `mcaptools detect` takes the detector's ones one by one.
"""

from __future__ import annotations

import functools
import inspect
from collections.abc import Callable
from enum import Enum
from typing import TYPE_CHECKING, Annotated, Any, TypeVar

import typer

from mcaptools.units import NS_PER_MS

if TYPE_CHECKING:
    from mcaptools.detect.tiling import TileConfig
    from mcaptools.pipeline import PipelineConfig

F = TypeVar("F", bound=Callable[..., None])


class Device(str, Enum):
    auto = "auto"
    cpu = "cpu"
    cuda = "cuda"


class EngineChoice(str, Enum):
    auto = "auto"
    torch = "torch"
    onnxruntime = "onnxruntime"
    onnxruntime_int8 = "onnxruntime-int8"


class GuidedTilesChoice(str, Enum):
    auto = "auto"
    all = "all"
    seen = "seen"
    proposed = "proposed"
    band = "band"


class OutputEncodingChoice(str, Enum):
    auto = "auto"
    protobuf = "protobuf"
    ros2 = "ros2"


class FusionChoice(str, Enum):
    rgb = "rgb"
    naive = "naive"
    kalman = "kalman"


class StackChoice(str, Enum):
    vertical = "vertical"
    batch = "batch"


class ModelLayoutChoice(str, Enum):
    auto = "auto"
    yolov5 = "yolov5"
    yolov8 = "yolov8"
    yolox = "yolox"
    rtdetr = "rtdetr"
    rfdetr = "rfdetr"


class DepthDetectorChoice(str, Enum):
    auto = "auto"
    image = "image"
    geometric = "geometric"
    guided = "guided"


DetectorOpt = Annotated[
    str,
    typer.Option(
        "--detector",
        metavar="NAME|PATH",
        help="ssdlite: the bundled SSDLite-MobileNetV2 person detector; none: no detection "
        "(depth images only); or a path to your own weights: a YOLOv5/YOLOv8 TorchScript "
        "(.torchscript), or a YOLOv5, YOLOv8, YOLOX, RT-DETR, D-FINE or RF-DETR ONNX export "
        "(.onnx, on onnxruntime), its layout recognised from the graph (see --model-layout).",
    ),
]
DeviceOpt = Annotated[
    Device, typer.Option(help="Where the detector runs: auto (CUDA when available), cpu, cuda.")
]
EngineOpt = Annotated[
    EngineChoice,
    typer.Option(
        help="What runs the bundled detector: onnxruntime (FP32, the same boxes as torch, "
        "~2x faster on CPU), torch, auto (onnxruntime on CPU, torch on CUDA), or "
        "onnxruntime-int8 (its int8 graph, CPU only: faster than onnxruntime, at a cost in "
        'recall, BENCHMARKS.md "Int8"). A model file of your own runs on what its format '
        "needs (.onnx: onnxruntime, TorchScript: torch)."
    ),
]
MinScoreOpt = Annotated[
    float,
    typer.Option(
        metavar="SCORE",
        min=0.0,
        max=1.0,
        help="Detections whose raw score (before --score-calibration) is below this are dropped.",
    ),
]
ScoreCalibrationOpt = Annotated[
    str,
    typer.Option(
        metavar="auto|none|FILE",
        help="How the detector's scores become calibrated ones (the precision measured at "
        "each score, the scale the tracker's thresholds are set on): auto: the bundled "
        "detector's own, for a model file MODEL.calibration.json beside it (else raw); none: "
        "raw scores; FILE: a calibration from mcaptools calibrate.",
    ),
]
PersonClassOpt = Annotated[
    int | None,
    typer.Option(
        metavar="INDEX",
        help="Class index of people in your model file. Default: the class named person "
        "in the model's metadata (YOLOX and DETR exports name none: COCO-trained ones have "
        "person at 0, RF-DETR's at 1).",
    ),
]
ModelLayoutOpt = Annotated[
    ModelLayoutChoice,
    typer.Option(
        help="How your model file's outputs are read: auto: recognised from the graph (its "
        "outputs' shapes and names, its metadata), and refused where that is not for sure; "
        "or the family: yolov5, yolov8, yolox (Megvii's export, raw or decoded), rtdetr "
        "(RT-DETR and D-FINE: labels, boxes, scores), rfdetr (RF-DETR: dets, labels).",
    ),
]
TileOpt = Annotated[
    str,
    typer.Option(
        metavar="none|auto|PIXELS",
        help="none: the whole image resized to the detector input (as the original graph "
        "does); auto: square overlapping tiles of the image's height for wide images (at most "
        "600 px for big images), plus the whole image, in one batched pass; PIXELS: tiles of "
        "that side.",
    ),
]

GuidedTilesOpt = Annotated[
    GuidedTilesChoice,
    typer.Option(
        help="With guided detection, which tiles the detector sees beside the whole image: "
        "proposed (the fewest tiles that hold every LiDAR proposal whole; 1.45 views a "
        "KITTI-size frame, 2 a nuScenes one: BENCHMARKS.md), seen (those and the tiles "
        "holding any LiDAR return), all, or band (no tile: the rows where a pedestrian too "
        "small for the whole image can stand, cut "
        "into strips packed with the whole image into at most 3 views of the model's "
        "input); auto: proposed for the bundled detector, band for a model of your own "
        "(measured best for each: BENCHMARKS.md, Six cameras).",
    ),
]


def tile_config(value: str) -> TileConfig:
    from mcaptools.detect.tiling import TileConfig

    if value == "none":
        return TileConfig(tile_px=None)
    if value == "auto":
        return TileConfig(tile_px=0)
    if value.isdigit() and int(value) > 0:
        return TileConfig(tile_px=int(value))
    raise typer.BadParameter(
        f"{value!r}: use none, auto or a tile side in pixels", param_hint="--tile"
    )


CameraOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--camera",
        metavar="TOPIC",
        help="Camera image topic to process (repeatable). Default: every image "
        "topic that has a calibration topic in its namespace.",
    ),
]
LidarOpt = Annotated[
    str | None,
    typer.Option(
        metavar="TOPIC",
        help="LiDAR point-cloud topic. Default: the log's only point-cloud topic.",
    ),
]
MaxSkewOpt = Annotated[
    float,
    typer.Option(
        metavar="MS",
        help="Pair a camera frame with the LiDAR scan nearest in header stamp only if they "
        "are at most this far apart; frames with no scan that close are counted as unpaired.",
        min=0.0,
    ),
]
MaxRangeOpt = Annotated[
    float,
    typer.Option(
        "--max-range",
        metavar="M",
        help="Range in metres at the far (blue) end of the jet scale of C/depth_color; "
        "returns farther than this are left out of the range image.",
        min=0.1,
    ),
]
RangeRowsOpt = Annotated[
    int | None,
    typer.Option(
        metavar="N",
        help="Rows (elevation bins) of the range image. Default: fitted to the scanner.",
        min=1,
    ),
]
RangeColsOpt = Annotated[
    int | None,
    typer.Option(
        metavar="N",
        help="Columns (azimuth bins) of the range image. Default: fitted to the scanner.",
        min=1,
    ),
]
OnlyAnnotationsOpt = Annotated[
    bool,
    typer.Option(
        "--only-annotations",
        help="Write only the new channels (a sidecar to open beside IN in a viewer), not the "
        "copy of IN.",
    ),
]
OutputEncodingOpt = Annotated[
    OutputEncodingChoice,
    typer.Option(
        help="The new channels' encoding: ros2 (sensor_msgs/Image, "
        "foxglove_msgs/ImageAnnotations, visualization_msgs/MarkerArray, "
        "mcaptools/msg/PedestrianBoxes: the output stays a ROS 2 bag), protobuf (Foxglove's "
        "schemas), or auto: ros2 when IN's cameras are ROS 2 messages, else protobuf."
    ),
]
TrackLagOpt = Annotated[
    int,
    typer.Option(
        metavar="FRAMES",
        min=0,
        help="Frames a camera frame's tracks wait before they are written, so a track "
        "confirmed within them (a weak box's second hit, a LiDAR-only track's 3D checks) is "
        "reported from its first frame, and at the end of the log the tracks still waiting "
        "are reported at their own scores (a single-frame log's weak tracks too); 0 writes "
        "each frame as it is tracked.",
    ),
]
FusionOpt = Annotated[
    FusionChoice,
    typer.Option(
        help="kalman: a Kalman filter per pedestrian fuses camera boxes, LiDAR depth boxes "
        "and optical flow, and tracks it (C/pedestrians/tracks, /pedestrians/scene); naive: "
        "camera and depth detections united, overlaps suppressed (no filter); rgb: camera "
        "detections only. Logs without LiDAR are processed on the camera alone."
    ),
]
StackOpt = Annotated[
    StackChoice,
    typer.Option(
        help="How one detector call sees both sensors: vertical (the paper's: the camera "
        "image above the depth image, one image) or batch (the two as a batch of two)."
    ),
]
DepthDetectorOpt = Annotated[
    DepthDetectorChoice,
    typer.Option(
        help="guided: LiDAR clusters shaped like a person as proposals, each confirmed by "
        "a camera box or, where the camera sees no person, by its LiDAR shape score; "
        "geometric: those clusters, all kept; image: the detector also sees the "
        "LiDAR depth image (the paper's stacking); auto: guided (measured best with the "
        "bundled detector and with a YOLOv8 of your own: BENCHMARKS.md)."
    ),
]


def pipeline_config(
    camera: CameraOpt = None,
    lidar: LidarOpt = None,
    max_skew_ms: MaxSkewOpt = 50.0,
    max_range: MaxRangeOpt = 80.0,
    range_rows: RangeRowsOpt = None,
    range_cols: RangeColsOpt = None,
    only_annotations: OnlyAnnotationsOpt = False,
    output_encoding: OutputEncodingOpt = OutputEncodingChoice.auto,
    detector: DetectorOpt = "ssdlite",
    device: DeviceOpt = Device.auto,
    engine: EngineOpt = EngineChoice.auto,
    min_score: MinScoreOpt = 0.3,
    score_calibration: ScoreCalibrationOpt = "auto",
    person_class: PersonClassOpt = None,
    model_layout: ModelLayoutOpt = ModelLayoutChoice.auto,
    tile: TileOpt = "auto",
    fusion: FusionOpt = FusionChoice.kalman,
    stack: StackOpt = StackChoice.vertical,
    depth_detector: DepthDetectorOpt = DepthDetectorChoice.auto,
    guided_tiles: GuidedTilesOpt = GuidedTilesChoice.auto,
    track_lag: TrackLagOpt = 2,
) -> PipelineConfig:
    """The pipeline's config from the options of the command line."""
    from mcaptools.detect import DetectorConfig
    from mcaptools.detect.guided import GuidedConfig
    from mcaptools.fuse import FusionConfig
    from mcaptools.io.sync import SyncConfig
    from mcaptools.pipeline import PipelineConfig

    return PipelineConfig(
        detector=detector,
        detector_config=DetectorConfig(
            min_score=min_score,
            device=device.value,
            calibration=score_calibration,
            engine=engine.value,
            model_layout=model_layout.value,
        ),
        person_class=person_class,
        fusion=FusionConfig(
            fusion=fusion.value,
            stack=stack.value,
            depth_detector=depth_detector.value,
            tile=tile_config(tile),
        ),
        guided=GuidedConfig(tiles=guided_tiles.value),
        cameras=tuple(camera or ()),
        lidar=lidar,
        sync=SyncConfig(max_skew_ns=round(max_skew_ms * NS_PER_MS)),
        depth_max_range_m=max_range,
        range_rows=range_rows,
        range_cols=range_cols,
        only_annotations=only_annotations,
        output_encoding=output_encoding.value,
        track_lag=track_lag,
    )


QuietOpt = Annotated[
    bool, typer.Option("--quiet", "-q", help="No progress bar and no summary table.")
]

CONFIG_PARAMETER = "config"
"""The keyword-only parameter of a command that `with_pipeline_options` fills."""


def with_pipeline_options(command: F) -> F:
    """`command` with the options of `pipeline_config` in its signature where its keyword-only
    `config` parameter was; it is called with `config=pipeline_config(those options)`."""
    own = _parameters(command)
    options = _parameters(pipeline_config)
    if CONFIG_PARAMETER not in own or own[CONFIG_PARAMETER].kind != inspect.Parameter.KEYWORD_ONLY:
        raise TypeError(f"{command.__name__} needs a keyword-only parameter {CONFIG_PARAMETER!r}")
    params: list[inspect.Parameter] = []
    for name, param in own.items():
        if name == CONFIG_PARAMETER:
            params += [p.replace(kind=inspect.Parameter.KEYWORD_ONLY) for p in options.values()]
        else:
            params.append(param)

    @functools.wraps(command)
    def wrapper(**kwargs: Any) -> None:
        chosen = {name: kwargs.pop(name) for name in options}
        command(**kwargs, config=pipeline_config(**chosen))

    wrapper.__signature__ = inspect.Signature(params)  # type: ignore[attr-defined]
    wrapper.__annotations__ = {p.name: p.annotation for p in params}
    return wrapper  # type: ignore[return-value]


def _parameters(fn: Callable[..., Any]) -> dict[str, inspect.Parameter]:
    """`fn`'s parameters with their annotations evaluated (Typer reads the objects), but for
    `config`, whose class is imported only when a command runs."""
    out = {}
    for name, param in inspect.signature(fn).parameters.items():
        if name != CONFIG_PARAMETER and isinstance(param.annotation, str):
            param = param.replace(annotation=eval(param.annotation, fn.__globals__))
        out[name] = param
    return out
