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


INPUT, DETECTION, FUSION, TRACKING, OUTPUT = "Input", "Detection", "Fusion", "Tracking", "Output"
PIPELINE_GROUPS = (INPUT, DETECTION, FUSION, TRACKING, OUTPUT)
"""The groups of the pipeline's options in --help (`rich_help_panel`), in the order shown."""

MODELS = "a YOLO or DETR export: .onnx, .torchscript"
"""The model files `--detector PATH` takes."""
DetectorOpt = Annotated[
    str,
    typer.Option(
        "--detector",
        metavar="NAME|PATH",
        rich_help_panel=DETECTION,
        help=f"ssdlite (bundled), none (depth images only), or a model file ({MODELS}).",
    ),
]
ModelOpt = Annotated[
    str,
    typer.Option(
        "--detector",
        metavar="NAME|PATH",
        rich_help_panel=DETECTION,
        help=f"ssdlite (bundled) or a model file ({MODELS}).",
    ),
]
"""`--detector` of the commands that need one (calibrate, detect): `none` is refused."""
DeviceOpt = Annotated[
    Device,
    typer.Option(rich_help_panel=DETECTION, help="Where the detector runs; auto: CUDA if any."),
]
EngineOpt = Annotated[
    EngineChoice,
    typer.Option(
        metavar="NAME",
        rich_help_panel=DETECTION,
        help="Only for ssdlite: auto (onnxruntime on CPU, torch on CUDA), onnxruntime, torch "
        "or onnxruntime-int8 (faster).",
    ),
]
MinScoreOpt = Annotated[
    float,
    typer.Option(
        metavar="SCORE",
        min=0.0,
        max=1.0,
        rich_help_panel=DETECTION,
        help="Drop detections scored (raw) below this.",
    ),
]
ScoreCalibrationOpt = Annotated[
    str,
    typer.Option(
        metavar="auto|none|FILE",
        rich_help_panel=DETECTION,
        help="Raw score -> precision: auto (ssdlite's; MODEL.calibration.json beside a "
        "model), none, or FILE (mcaptools calibrate).",
    ),
]
PersonClassOpt = Annotated[
    int | None,
    typer.Option(
        metavar="INDEX",
        rich_help_panel=DETECTION,
        help="Only for a model file: its person class. Default: from its metadata.",
    ),
]
ModelLayoutOpt = Annotated[
    ModelLayoutChoice,
    typer.Option(
        metavar="NAME",
        rich_help_panel=DETECTION,
        help="Only for a model file: its outputs' layout, auto (read from the graph), "
        "yolov5, yolov8, yolox, rtdetr or rfdetr.",
    ),
]
TileOpt = Annotated[
    str,
    typer.Option(
        metavar="none|auto|PIXELS",
        rich_help_panel=DETECTION,
        help="Tiles seen beside the whole image; auto: squares of a wide image's height.",
    ),
]

GuidedTilesOpt = Annotated[
    GuidedTilesChoice,
    typer.Option(
        metavar="NAME",
        rich_help_panel=FUSION,
        help="Only with --depth-detector guided: proposed (the fewest tiles that hold every "
        "LiDAR proposal whole), seen, all or band tiles; auto: proposed (ssdlite), band "
        "(model file).",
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
        rich_help_panel=INPUT,
        help="Camera image topic (repeatable). Default: every calibrated camera.",
    ),
]
LidarOpt = Annotated[
    str | None,
    typer.Option(
        metavar="TOPIC",
        rich_help_panel=INPUT,
        help="LiDAR point-cloud topic. Default: the log's only one.",
    ),
]
MaxSkewOpt = Annotated[
    float,
    typer.Option(
        metavar="MS",
        min=0.0,
        rich_help_panel=INPUT,
        help="Frames pair with the nearest scan this close.",
    ),
]
MaxRangeOpt = Annotated[
    float,
    typer.Option(
        "--max-range",
        metavar="M",
        min=0.1,
        rich_help_panel=OUTPUT,
        help="Metres at the far (blue) end of C/depth_color and of L/range_image.",
    ),
]
RangeRowsOpt = Annotated[
    int | None,
    typer.Option(
        metavar="N",
        min=1,
        rich_help_panel=OUTPUT,
        help="Rows of L/range_image. Default: fitted to the scanner.",
    ),
]
RangeColsOpt = Annotated[
    int | None,
    typer.Option(
        metavar="N",
        min=1,
        rich_help_panel=OUTPUT,
        help="Columns of L/range_image. Default: fitted to the scanner.",
    ),
]
OnlyAnnotationsOpt = Annotated[
    bool,
    typer.Option(
        "--only-annotations",
        rich_help_panel=OUTPUT,
        help="Only the new channels, no copy of IN (a sidecar to open beside IN).",
    ),
]
OutputEncodingOpt = Annotated[
    OutputEncodingChoice,
    typer.Option(
        metavar="NAME",
        rich_help_panel=OUTPUT,
        help="The new channels' messages, protobuf (Foxglove's) or ros2; auto: as IN's cameras.",
    ),
]
TrackLagOpt = Annotated[
    int,
    typer.Option(
        metavar="FRAMES",
        min=0,
        rich_help_panel=TRACKING,
        help="Only with --fusion kalman: frames tracks wait, so one confirmed meanwhile is "
        "reported from its first frame.",
    ),
]
FusionOpt = Annotated[
    FusionChoice,
    typer.Option(
        metavar="NAME",
        rich_help_panel=FUSION,
        help="kalman: a Kalman filter tracks each pedestrian; naive: both sensors' boxes "
        "united, no tracks; rgb: camera boxes only.",
    ),
]
StackOpt = Annotated[
    StackChoice,
    typer.Option(
        rich_help_panel=FUSION,
        help="Only with --depth-detector image: depth below the camera image in one image "
        "(the paper's) or the two as a batch.",
    ),
]
DepthDetectorOpt = Annotated[
    DepthDetectorChoice,
    typer.Option(
        metavar="NAME",
        rich_help_panel=FUSION,
        help="guided (auto): person-shaped LiDAR clusters the camera confirms; geometric: "
        "all such; image: the detector on depth.",
    ),
]


def pipeline_config(
    camera: CameraOpt = None,
    lidar: LidarOpt = None,
    max_skew_ms: MaxSkewOpt = 50.0,
    detector: DetectorOpt = "ssdlite",
    device: DeviceOpt = Device.auto,
    engine: EngineOpt = EngineChoice.auto,
    min_score: MinScoreOpt = 0.3,
    score_calibration: ScoreCalibrationOpt = "auto",
    person_class: PersonClassOpt = None,
    model_layout: ModelLayoutOpt = ModelLayoutChoice.auto,
    tile: TileOpt = "auto",
    depth_detector: DepthDetectorOpt = DepthDetectorChoice.auto,
    guided_tiles: GuidedTilesOpt = GuidedTilesChoice.auto,
    stack: StackOpt = StackChoice.vertical,
    fusion: FusionOpt = FusionChoice.kalman,
    track_lag: TrackLagOpt = 2,
    output_encoding: OutputEncodingOpt = OutputEncodingChoice.auto,
    only_annotations: OnlyAnnotationsOpt = False,
    max_range: MaxRangeOpt = 80.0,
    range_rows: RangeRowsOpt = None,
    range_cols: RangeColsOpt = None,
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
    bool,
    typer.Option(
        "--quiet", "-q", rich_help_panel=OUTPUT, help="No progress bar and no summary table."
    ),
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
