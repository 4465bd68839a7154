"""Command line: `ped-annotate` and `mcaptools`. The only module that prints or picks exit codes.

Exit codes (DESIGN.md): 0 done; 2 bad usage or unusable input (one line, no traceback);
3 done, but part of the input was unreadable; 1 anything else.
"""

from __future__ import annotations

import os
import sys
import traceback
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from enum import Enum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, NoReturn, TypeVar

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TaskID,
    TextColumn,
    TimeRemainingColumn,
)
from rich.table import Table

from mcaptools import __version__
from mcaptools.errors import InputError, McapToolsError, OutputError, UsageError
from mcaptools.interrupt import stop_on_signals

if TYPE_CHECKING:
    from mcaptools.batch import BatchReport, LogResult
    from mcaptools.detect.tiling import TileConfig
    from mcaptools.pipeline import PipelineConfig

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_PARTIAL = 0, 1, 2, 3
T = TypeVar("T")


def _err() -> Console:
    return Console(stderr=True, highlight=False, soft_wrap=True)


PIPE_WIDTH = 160
"""Width of tables written to a file or pipe (no terminal to fit), unless COLUMNS says."""


def _out() -> Console:
    width = None if sys.stdout.isatty() or os.environ.get("COLUMNS") else PIPE_WIDTH
    return Console(highlight=False, width=width)


def _fail(message: str, code: int) -> NoReturn:
    _err().print(f"error: {message}", markup=False, soft_wrap=True)
    raise typer.Exit(code)


def _guarded(work: Callable[[], T]) -> T:
    """Runs `work`, turning our errors into one line and an exit code, never a traceback."""
    try:
        return work()
    except (UsageError, InputError, OutputError) as err:
        _fail(str(err), EXIT_BAD_INPUT)
    except McapToolsError as err:
        _fail(str(err), EXIT_FAILED)
    except KeyboardInterrupt:
        _fail("interrupted; no output was written", EXIT_FAILED)
    except typer.Exit:
        raise
    except Exception as err:  # a bug: still one line, the traceback only on request
        if os.environ.get("MCAPTOOLS_DEBUG"):
            traceback.print_exc()
        _fail(
            f"internal error: {type(err).__name__}: {err} "
            "(set MCAPTOOLS_DEBUG=1 for the traceback and report it)",
            EXIT_FAILED,
        )


@contextmanager
def _progress(quiet: bool, what: str) -> Iterator[Callable[[int, int], None]]:
    """A rich progress bar on a terminal (frames, frames/s, ETA); nothing otherwise."""
    if quiet or not _err().is_terminal:
        yield lambda done, total: None
        return
    columns = (
        TextColumn(f"[bold]{what}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[rate]}"),
        TimeRemainingColumn(),
    )
    with Progress(*columns, console=_err(), transient=True) as bar:
        task = bar.add_task(what, total=None, rate="")

        def update(done: int, total: int) -> None:
            elapsed = bar.tasks[0].elapsed or 0.0
            rate = f"{done / elapsed:.1f} frames/s" if elapsed > 0 else ""
            bar.update(task, completed=done, total=max(total, done), rate=rate)

        yield update


# --- options shared by the commands that detect ------------------------------------------------


class Device(str, Enum):
    auto = "auto"
    cpu = "cpu"
    cuda = "cuda"


class FusionChoice(str, Enum):
    rgb = "rgb"
    naive = "naive"
    kalman = "kalman"


class StackChoice(str, Enum):
    vertical = "vertical"
    batch = "batch"


class DepthDetectorChoice(str, Enum):
    image = "image"
    geometric = "geometric"


DetectorOpt = Annotated[
    str,
    typer.Option(
        "--detector",
        metavar="NAME|PATH",
        help="ssdlite: the bundled SSDLite-MobileNetV2 person detector; none: no detection "
        "(depth images only); or a path to your own weights: YOLOv5 TorchScript (.torchscript) "
        "or YOLOv5/YOLOv8 ONNX (.onnx, needs the onnx extra: pip install 'mcaptools[onnx]').",
    ),
]
DeviceOpt = Annotated[
    Device, typer.Option(help="Where the detector runs: auto (CUDA when available), cpu, cuda.")
]
MinScoreOpt = Annotated[
    float,
    typer.Option(
        metavar="SCORE", min=0.0, max=1.0, help="Detections scored below this are dropped."
    ),
]
PersonClassOpt = Annotated[
    int | None,
    typer.Option(
        metavar="INDEX",
        help="Class index of people in your YOLO model. Default: the class named person "
        "in the model's metadata.",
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


def _tile_config(value: str) -> TileConfig:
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


# --- ped-annotate -----------------------------------------------------------------------------

annotate_app = typer.Typer(
    add_completion=False, pretty_exceptions_enable=False, rich_markup_mode=None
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
        help="Write only the new channels (a sidecar to open beside IN in Foxglove); use it "
        "for ROS 2 bags, which must not mix encodings.",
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
        help="image: the detector also sees the LiDAR depth image (the paper's); "
        "geometric: LiDAR clusters shaped like a person, projected into the camera."
    ),
]
QuietOpt = Annotated[
    bool, typer.Option("--quiet", "-q", help="No progress bar and no summary table.")
]


def _pipeline_config(
    camera: list[str] | None,
    lidar: str | None,
    max_skew_ms: float,
    max_range: float,
    range_rows: int | None,
    range_cols: int | None,
    only_annotations: bool,
    detector: str,
    device: Device,
    min_score: float,
    person_class: int | None,
    tile: str,
    fusion: FusionChoice,
    stack: StackChoice,
    depth_detector: DepthDetectorChoice,
) -> PipelineConfig:
    """The pipeline's options from those of the command line (ped-annotate and batch)."""
    from mcaptools.detect import DetectorConfig
    from mcaptools.fuse import FusionConfig
    from mcaptools.io.sync import SyncConfig
    from mcaptools.pipeline import PipelineConfig

    return PipelineConfig(
        detector=detector,
        detector_config=DetectorConfig(min_score=min_score, device=device.value),
        person_class=person_class,
        fusion=FusionConfig(
            fusion=fusion.value,
            stack=stack.value,
            depth_detector=depth_detector.value,
            tile=_tile_config(tile),
        ),
        cameras=tuple(camera or ()),
        lidar=lidar,
        sync=SyncConfig(max_skew_ns=round(max_skew_ms * 1e6)),
        depth_max_range_m=max_range,
        range_rows=range_rows,
        range_cols=range_cols,
        only_annotations=only_annotations,
    )


@annotate_app.command(
    help=(
        "Annotate a drive log with pedestrians. Reads IN (MCAP with camera images, their "
        "calibration, LiDAR scans and transforms), writes OUT: every record of IN unchanged plus "
        "LiDAR depth images projected into each camera (C/depth, C/depth_color), the spherical "
        "range image of each scan (L/range_image), the pedestrians detected on both sensors by "
        "one detector call (C/pedestrians/detections) and their Kalman tracks "
        "(C/pedestrians/tracks; drawn on C/pedestrians; 3D cubes on /pedestrians/scene). OUT is "
        "written atomically; exit 0 done, 2 bad usage or input, 3 part of IN unreadable."
    )
)
def ped_annotate(
    input_path: Annotated[Path, typer.Argument(metavar="IN", help="Input MCAP drive log.")],
    output_path: Annotated[Path, typer.Argument(metavar="OUT", help="Output MCAP (not IN).")],
    camera: CameraOpt = None,
    lidar: LidarOpt = None,
    max_skew_ms: MaxSkewOpt = 50.0,
    max_range: MaxRangeOpt = 80.0,
    range_rows: RangeRowsOpt = None,
    range_cols: RangeColsOpt = None,
    only_annotations: OnlyAnnotationsOpt = False,
    detector: DetectorOpt = "ssdlite",
    device: DeviceOpt = Device.auto,
    min_score: MinScoreOpt = 0.3,
    person_class: PersonClassOpt = None,
    tile: TileOpt = "auto",
    fusion: FusionOpt = FusionChoice.kalman,
    stack: StackOpt = StackChoice.vertical,
    depth_detector: DepthDetectorOpt = DepthDetectorChoice.image,
    quiet: QuietOpt = False,
) -> None:
    from mcaptools.pipeline import annotate_log

    config = _pipeline_config(
        camera,
        lidar,
        max_skew_ms,
        max_range,
        range_rows,
        range_cols,
        only_annotations,
        detector,
        device,
        min_score,
        person_class,
        tile,
        fusion,
        stack,
        depth_detector,
    )
    with _progress(quiet, "ped-annotate") as progress, stop_on_signals():
        report = _guarded(lambda: annotate_log(input_path, output_path, config, progress))
    if not quiet:
        _print_report(report)
        if report.mixed_encodings:
            _err().print(
                f"note: {input_path} is a ROS 2 bag; {output_path} adds protobuf channels to it, "
                "which `ros2 bag play` refuses; --only-annotations writes a sidecar instead",
                markup=False,
            )
    for warning in report.warnings:
        _err().print(f"warning: {warning}", markup=False)
    if report.partial:
        _err().print(f"warning: {input_path}: " + "; ".join(report.lost()), markup=False)
        raise typer.Exit(EXIT_PARTIAL)


def _print_report(report: object) -> None:
    from mcaptools.pipeline import RunReport

    assert isinstance(report, RunReport)
    table = Table(title=f"ped-annotate {report.input_path.name} -> {report.output_path.name}")
    table.add_column("camera", no_wrap=True)
    for col in ("frames", "paired", "unpaired", "median skew ms", "worst skew ms"):
        table.add_column(col, justify="right")
    for topic, stats in report.cameras.items():
        median_ns, worst_ns = stats.skew.median_ns, stats.skew.worst_ns
        table.add_row(
            topic,
            str(stats.frames),
            str(stats.paired),
            str(stats.unpaired),
            f"{median_ns / 1e6:.1f}" if median_ns is not None else "-",
            f"{worst_ns / 1e6:.1f}" if worst_ns is not None else "-",
        )
    _out().print(table)
    stages = Table(title="time per stage")
    for col in ("stage", "seconds", "share"):
        stages.add_column(col, justify="left" if col == "stage" else "right")
    total = sum(report.stage_s.values()) or 1.0
    for name, seconds in sorted(report.stage_s.items(), key=lambda kv: -kv[1]):
        stages.add_row(name, f"{seconds:.2f}", f"{100 * seconds / total:.0f}%")
    _out().print(stages)
    rate = report.frames / report.wall_s if report.wall_s > 0 else 0.0
    _out().print(
        f"{report.frames} frames, {report.scans} scans of {report.sensors.lidar} in "
        f"{report.wall_s:.2f} s ({rate:.1f} frames/s); {report.input_bytes / 1e6:.1f} MB in, "
        f"{report.output_bytes / 1e6:.1f} MB out",
        markup=False,
        soft_wrap=True,
    )


# --- mcaptools ----------------------------------------------------------------------------------

app = typer.Typer(
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
    no_args_is_help=True,
    help="mcaptools: the toolkit around ped-annotate.",
)
convert_app = typer.Typer(no_args_is_help=True, help="Convert datasets into MCAP drive logs.")
app.add_typer(convert_app, name="convert")


class Lighting(str, Enum):
    day = "day"
    dusk = "dusk"
    night = "night"


class Encoding(str, Enum):
    foxglove = "foxglove"
    ros2 = "ros2"


@app.command(help="Write a synthetic drive log with ground truth (deterministic by --seed).")
def simulate(
    output_path: Annotated[Path, typer.Argument(metavar="OUT", help="Output MCAP.")],
    seed: Annotated[int, typer.Option(help="Random seed: same seed, same bytes.")] = 0,
    frames: Annotated[int, typer.Option(help="Camera frames (and LiDAR scans).", min=1)] = 40,
    lighting: Annotated[
        Lighting, typer.Option(help="day, dusk, or night (dark, noisy, lit by the headlights).")
    ] = Lighting.day,
    encoding: Annotated[
        Encoding, typer.Option(help="foxglove (protobuf) or ros2 (CDR) messages.")
    ] = Encoding.foxglove,
    pedestrians: Annotated[int, typer.Option(help="Pedestrians in the street.", min=0)] = 6,
    width: Annotated[int, typer.Option(help="Image width in pixels.", min=16)] = 640,
    height: Annotated[int, typer.Option(help="Image height in pixels.", min=16)] = 360,
) -> None:
    from mcaptools.sim import SimConfig, write_simulated_log

    config = SimConfig(
        seed=seed,
        frames=frames,
        lighting=lighting.value,
        encoding=encoding.value,
        pedestrians=pedestrians,
        width=width,
        height=height,
    )
    summary = _guarded(lambda: _atomic(output_path, lambda p: write_simulated_log(p, config)))
    _out().print(f"wrote {output_path}: {summary}", markup=False)


@convert_app.command(
    "kitti",
    help=(
        "Convert a KITTI raw drive (image_02 + velodyne_points + calib files) or KITTI object "
        "folder (image_2, velodyne, calib, label_2: pedestrian labels become ground truth)."
    ),
)
def convert_kitti(
    source: Annotated[Path, typer.Argument(metavar="DIR", help="KITTI folder.")],
    output_path: Annotated[Path, typer.Argument(metavar="OUT", help="Output MCAP.")],
    encoding: Annotated[Encoding, typer.Option(help="foxglove or ros2.")] = Encoding.foxglove,
) -> None:
    from mcaptools.convert.kitti import convert_kitti as convert

    _convert(convert, source, output_path, encoding)


@convert_app.command(
    "mot",
    help=(
        "Convert one MOTChallenge sequence folder (seqinfo.ini, img1/*.jpg, gt/gt.txt) into a "
        "camera-only log: JPEG images as they are, class-1 pedestrians as ground truth, "
        "distractors on .../pedestrians/truth_ignore."
    ),
)
def convert_mot(
    source: Annotated[Path, typer.Argument(metavar="DIR", help="MOTChallenge sequence folder.")],
    output_path: Annotated[Path, typer.Argument(metavar="OUT", help="Output MCAP.")],
    encoding: Annotated[Encoding, typer.Option(help="foxglove or ros2.")] = Encoding.foxglove,
) -> None:
    from mcaptools.convert.mot import convert_mot as convert

    _convert(convert, source, output_path, encoding)


@convert_app.command(
    "nuscenes",
    help=(
        "Convert nuScenes samples described by an mmdetection3d info file (.json) in DIR: six "
        "cameras, LIDAR_TOP, calibration, and pedestrian 2D boxes as ground truth."
    ),
)
def convert_nuscenes(
    source: Annotated[Path, typer.Argument(metavar="DIR", help="Folder with the info file.")],
    output_path: Annotated[Path, typer.Argument(metavar="OUT", help="Output MCAP.")],
    encoding: Annotated[Encoding, typer.Option(help="foxglove or ros2.")] = Encoding.foxglove,
) -> None:
    from mcaptools.convert.nuscenes import convert_nuscenes as convert

    _convert(convert, source, output_path, encoding)


def _convert(
    convert: Callable[[Path, Path, str], object],
    source: Path,
    output_path: Path,
    encoding: Encoding,
) -> None:
    """Runs a dataset converter onto OUT atomically and says what it wrote."""
    summary = _guarded(lambda: _atomic(output_path, lambda p: convert(source, p, encoding.value)))
    _out().print(f"wrote {output_path}: {summary}", markup=False)


def _atomic(out: Path, write: Callable[[Path], T]) -> T:
    """Runs a writer of a whole file on a temporary path, renamed onto `out` when done."""
    from mcaptools.io.write import atomic_path

    with atomic_path(out) as tmp:
        return write(tmp)


@app.command(help="Detect pedestrians in image files (for debugging and scripting).")
def detect(
    images: Annotated[list[Path], typer.Argument(metavar="IMAGE...", help="Image files.")],
    detector: DetectorOpt = "ssdlite",
    tile: TileOpt = "auto",
    min_score: MinScoreOpt = 0.3,
    device: DeviceOpt = Device.auto,
    person_class: PersonClassOpt = None,
    as_json: Annotated[
        bool,
        typer.Option(
            "--json",
            help='Print {"IMAGE": [{"box": [x_min, y_min, x_max, y_max], "score": s}, ...]} '
            "in image pixels.",
        ),
    ] = False,
) -> None:
    import json

    from mcaptools.detect import DetectorConfig
    from mcaptools.detect.images import detect_image_files

    config = DetectorConfig(min_score=min_score, device=device.value)
    found = _guarded(
        lambda: detect_image_files(images, detector, config, _tile_config(tile), person_class)
    )
    if as_json:
        print(json.dumps({str(path): boxes for path, boxes in found.items()}, indent=1))
        return
    for path, boxes in found.items():
        table = Table(title=f"{path}: {len(boxes)} pedestrians")
        for col in ("x_min", "y_min", "x_max", "y_max", "score"):
            table.add_column(col, justify="right")
        for b in boxes:
            table.add_row(*(f"{v:.1f}" for v in b["box"]), f"{b['score']:.3f}")
        _out().print(table)


@app.command(help="Topics, counts, the sensors and calibrations found, and sync statistics.")
def info(
    input_path: Annotated[Path, typer.Argument(metavar="IN", help="MCAP drive log.")],
    max_skew_ms: Annotated[
        float, typer.Option(help="Sync tolerance, as in ped-annotate.", min=0.0)
    ] = 50.0,
) -> None:
    from mcaptools.io.sync import SyncConfig
    from mcaptools.pipeline import inspect_log

    log = _guarded(
        lambda: inspect_log(input_path, SyncConfig(max_skew_ns=round(max_skew_ms * 1e6)))
    )
    survey = log.survey
    table = Table(
        title=f"{input_path} ({survey.size_bytes / 1e6:.1f} MB, "
        f"{'indexed' if survey.indexed else 'not indexed'}"
        f"{', profile ' + survey.profile if survey.profile else ''})"
    )
    for col in ("topic", "schema", "encoding", "messages", "kind"):
        table.add_column(col, justify="right" if col == "messages" else "left")
    names = {s.id: s.name for s in survey.schemas}
    for ch in survey.channels:
        table.add_row(
            ch.topic,
            names.get(ch.schema_id, "-"),
            ch.message_encoding,
            str(survey.message_counts.get(ch.id, 0)),
            ch.kind or "-",
        )
    _out().print(table)
    for line in log.lines():
        _out().print(line, markup=False)


class EvalChannel(str, Enum):
    detections = "detections"
    tracks = "tracks"


@app.command(
    name="eval",
    help=(
        "Compare an annotated log's detections or tracks with its ground truth "
        "(C/pedestrians/truth): TP, FP, FN, accuracy, precision, recall at IoU 0.5, MR-FPPI "
        "and LAMR, and for tracks MOTA, IDF1 and HOTA; per camera and overall."
    ),
)
def eval_(
    input_path: Annotated[Path, typer.Argument(metavar="OUT", help="Annotated MCAP log.")],
    truth_topic: Annotated[
        str,
        typer.Option(
            metavar="SUFFIX", help="Topic suffix of the truth channels, after the camera topic."
        ),
    ] = "/pedestrians/truth",
    channel: Annotated[
        EvalChannel, typer.Option(help="Which boxes: C/pedestrians/detections or .../tracks.")
    ] = EvalChannel.detections,
    report: Annotated[
        Path | None,
        typer.Option(
            metavar="DIR",
            help="Also write DIR/metrics.json, DIR/summary.md, the MR-FPPI plot "
            "(DIR/mr_fppi.png, needs the eval extra) and example frames (DIR/frames/*.png).",
        ),
    ] = None,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print the metrics as JSON instead of a table.")
    ] = False,
) -> None:
    import json

    from mcaptools.eval.report import (
        EvalConfig,
        evaluate_log,
        report_dict,
        table_rows,
        write_report,
    )

    config = EvalConfig(truth_suffix=truth_topic, channel=channel.value)
    result = _guarded(lambda: evaluate_log(input_path, config))
    if report is not None:
        from mcaptools.eval.plots import plot_unavailable

        out_dir = report
        _guarded(lambda: write_report(result, out_dir))
        note = plot_unavailable()
        if note:
            _err().print(f"note: {note}", markup=False)
    if as_json:
        print(json.dumps(report_dict(result), indent=1))
        return
    header, rows = table_rows(result)
    lighting = f", lighting {result.lighting}" if result.lighting else ""
    table = Table(title=f"{input_path}: {channel.value} against truth{lighting}")
    for i, col in enumerate(header):
        table.add_column(col, justify="left" if i == 0 else "right")
    for row in rows:
        table.add_row(*row)
    _out().print(table)


class ExportFormat(str, Enum):
    mot = "mot"
    coco = "coco"


class ExportChannel(str, Enum):
    tracks = "tracks"
    detections = "detections"
    truth = "truth"


@app.command(
    help=(
        "Export a boxes channel (C/pedestrians/tracks, detections or truth) of a log as "
        "MOTChallenge txt (frame,id,x,y,w,h,conf,-1,-1,-1; frames and pixels from 1; one file "
        "per camera) or COCO json (bbox [x, y, w, h] from 0; all cameras in one file)."
    )
)
def export(
    input_path: Annotated[Path, typer.Argument(metavar="OUT", help="Annotated MCAP log.")],
    fmt: Annotated[ExportFormat, typer.Option("--format", help="mot or coco.")],
    channel: Annotated[
        ExportChannel, typer.Option(help="Which boxes: tracks, detections or truth.")
    ] = ExportChannel.tracks,
    camera: Annotated[
        list[str] | None,
        typer.Option(
            metavar="TOPIC", help="Camera image topic (repeatable). Default: every camera."
        ),
    ] = None,
    output: Annotated[
        Path | None,
        typer.Option(
            metavar="PATH",
            help="File to write (a folder for mot with several cameras). Default: beside OUT, "
            "OUT_<channel>.txt, OUT_<channel>.json or OUT_<channel>_mot/.",
        ),
    ] = None,
) -> None:
    from mcaptools.export import export_log

    summary = _guarded(
        lambda: export_log(input_path, fmt.value, channel.value, tuple(camera or ()), output)
    )
    _out().print(f"wrote {summary}", markup=False, soft_wrap=True)


@app.command(
    help="Annotate many logs: each of INPUTS through the ped-annotate pipeline (same options), "
    "its output of the same name in --out-dir. Local worker processes (--workers) or a Ray "
    "cluster (--ray). A log whose output already exists from the same input, options and "
    "version is skipped (--force redoes it), so rerunning after a crash or Ctrl-C does only "
    "what is left; a log that fails is reported and the others go on. Exit 0 all done or "
    "skipped, 3 some logs partly unreadable, 1 some logs failed or interrupted, 2 bad usage."
)
def batch(
    inputs: Annotated[
        list[str],
        typer.Argument(
            metavar="INPUTS",
            help="Logs, folders (their *.mcap files) or globs such as 'logs/**/*.mcap' "
            "(quoted, so that the shell leaves ** to mcaptools).",
        ),
    ],
    out_dir: Annotated[
        Path,
        typer.Option(
            "--out-dir", metavar="DIR", help="Folder of the outputs (created if missing)."
        ),
    ],
    workers: Annotated[
        int | None,
        typer.Option(
            metavar="N",
            min=1,
            help="Logs processed at once: local worker processes, or Ray tasks for --ray "
            "local. Default: the machine's cores, fewer if its free memory would not hold "
            "them (about 1 GB a worker with a detector, 0.5 GB without).",
        ),
    ] = None,
    ray: Annotated[
        str | None,
        typer.Option(
            "--ray",
            metavar="ADDRESS",
            help="Run on a Ray cluster: its head's address (host:port, or auto on a node of "
            "the cluster), or local to start a private Ray on this machine. One task per log "
            "(1 CPU, and 1 GPU with --device cuda); the logs and DIR must be on storage every "
            "node sees. Needs pip install 'mcaptools[cluster]'.",
        ),
    ] = None,
    force: Annotated[
        bool, typer.Option("--force", help="Redo logs whose output is already up to date.")
    ] = False,
    camera: CameraOpt = None,
    lidar: LidarOpt = None,
    max_skew_ms: MaxSkewOpt = 50.0,
    max_range: MaxRangeOpt = 80.0,
    range_rows: RangeRowsOpt = None,
    range_cols: RangeColsOpt = None,
    only_annotations: OnlyAnnotationsOpt = False,
    detector: DetectorOpt = "ssdlite",
    device: DeviceOpt = Device.auto,
    min_score: MinScoreOpt = 0.3,
    person_class: PersonClassOpt = None,
    tile: TileOpt = "auto",
    fusion: FusionOpt = FusionChoice.kalman,
    stack: StackOpt = StackChoice.vertical,
    depth_detector: DepthDetectorOpt = DepthDetectorChoice.image,
    quiet: QuietOpt = False,
) -> None:
    from mcaptools.batch import expand_inputs, plan_jobs, run_batch

    config = _pipeline_config(
        camera,
        lidar,
        max_skew_ms,
        max_range,
        range_rows,
        range_cols,
        only_annotations,
        detector,
        device,
        min_score,
        person_class,
        tile,
        fusion,
        stack,
        depth_detector,
    )
    jobs = _guarded(lambda: plan_jobs(expand_inputs(inputs), out_dir))
    with (
        _batch_progress(quiet, [j.input_path.name for j in jobs]) as (on_frames, on_result),
        stop_on_signals(),
    ):
        report = _guarded(
            lambda: run_batch(
                jobs,
                config,
                workers=workers,
                ray_address=ray,
                force=force,
                on_frames=on_frames,
                on_result=on_result,
            )
        )
    if not quiet:
        _print_batch(report, out_dir)
    for result in report.results:
        for warning in result.warnings:
            _err().print(f"warning: {warning}", markup=False)
        if result.status in ("failed", "partial") or result.message:
            what = "error" if result.status == "failed" else "warning"
            where = (
                ""
                if result.message.startswith(str(result.input_path))
                else (f"{result.input_path}: ")
            )
            _err().print(f"{what}: {where}{result.message}", markup=False, soft_wrap=True)
    if report.interrupted:
        _fail(
            f"interrupted after {len(report.results)} of {len(jobs)} logs; no partial output "
            "was written; rerun the same command to do the rest",
            EXIT_FAILED,
        )
    if report.count("failed"):
        raise typer.Exit(EXIT_FAILED)
    if report.partial:
        raise typer.Exit(EXIT_PARTIAL)


@contextmanager
def _batch_progress(
    quiet: bool, names: list[str]
) -> Iterator[tuple[Callable[[int, int, int], None], Callable[[int, LogResult], None]]]:
    """Bars over logs and each running log's frames on a terminal; else a line per log."""
    if quiet:
        yield (lambda i, d, t: None), (lambda i, r: None)
        return
    if not _err().is_terminal:

        def line(index: int, result: LogResult) -> None:
            if result.status == "skipped":
                how = "up to date"
            elif result.status == "failed":
                how = f"{result.seconds:.1f} s"
            else:
                how = f"{result.frames} frames, {result.seconds:.1f} s"
            _err().print(f"{result.status}: {result.input_path} ({how})", markup=False)

        yield (lambda i, d, t: None), line
        return
    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
    )
    with Progress(*columns, console=_err(), transient=True) as bar:
        overall = bar.add_task("[bold]logs", total=len(names))
        running: dict[int, TaskID] = {}

        def frames(index: int, done: int, total: int) -> None:
            if index not in running:
                running[index] = bar.add_task(f"  {escape(names[index])}", total=total)
            bar.update(running[index], completed=done, total=max(total, done))

        def finished(index: int, result: LogResult) -> None:
            if index in running:
                bar.remove_task(running.pop(index))
            bar.advance(overall)

        yield frames, finished


def _print_batch(report: BatchReport, out_dir: Path) -> None:
    table = Table(title=f"mcaptools batch -> {out_dir}")
    columns = ("done", "partial", "skipped", "failed", "frames", "time s", "logs/min")
    for col in columns:
        table.add_column(col, justify="right")
    worked = len(report.results) - report.count("skipped")
    per_min = 60 * worked / report.wall_s if report.wall_s > 0 else 0.0
    table.add_row(
        *(str(report.count(s)) for s in ("done", "partial", "skipped", "failed")),
        str(report.frames),
        f"{report.wall_s:.1f}",
        f"{per_min:.1f}",
    )
    _out().print(table)


@app.callback(invoke_without_command=True)
def _main(
    version: Annotated[bool, typer.Option("--version", help="Print the version.")] = False,
) -> None:
    if version:
        _out().print(f"mcaptools {__version__}")
        raise typer.Exit(0)


def ped_annotate_main() -> None:
    annotate_app(prog_name="ped-annotate")


def mcaptools_main() -> None:
    app(prog_name="mcaptools")


if __name__ == "__main__":  # pragma: no cover
    mcaptools_main()
